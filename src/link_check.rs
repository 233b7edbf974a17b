//! `kubi link-check`: two Zenoh sessions on loopback exchange real 1280×720 stereo frames
//! (encode → Zenoh → decode) and the latency is measured.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use kubi_link::{Delivery, Link, LinkConfig};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::test_scene;
use kubi_protocol::time::now_ns;
use kubi_protocol::{NeckPose, StereoFrame};

#[derive(Debug, Clone, clap::Args)]
pub struct LinkCheckArgs {
    /// Number of frames to exchange.
    #[arg(long, default_value_t = 90)]
    pub frames: usize,
}

/// What the check measured.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkCheckReport {
    /// Where the robot-side session listened.
    pub locators: Vec<String>,
    pub width: u32,
    pub height: u32,
    /// Frames that arrived and decoded to the size sent.
    pub frames: usize,
    /// Encode → Zenoh → decode latency, ms: (p50, p99).
    pub latency_ms: (f64, f64),
    pub dropped_by_receiver: u64,
    pub missed_in_transit: u64,
}

pub async fn run(a: &LinkCheckArgs) -> Result<LinkCheckReport> {
    let frames = a.frames.max(1);
    let robot = Link::loopback()
        .await
        .context("opening the robot-side session")?;
    let locators = robot.locators().await;
    let operator = Link::open(&LinkConfig::loopback_connect(&locators))
        .await
        .context("opening the operator-side session")?;
    if !operator.wait_for_peers(1, Duration::from_secs(10)).await {
        bail!("the two loopback sessions did not connect (robot at {locators:?})");
    }
    let keys = RobotKeys::new("demo")?;
    let sub = operator
        .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Fifo(frames))
        .await?;
    let publisher = robot.publisher::<StereoFrame>(&keys.stereo()).await?;
    let (w, h) = (1280, 720);
    let (l, r) = test_scene::stereo_pair(w, h);
    let codec = JpegCodec::default();
    let mut latencies = Vec::with_capacity(frames);
    let mut waited = 0;
    let mut sent = 0u64;
    while latencies.len() < frames {
        let t0 = now_ns();
        let (lj, rj) = codec.encode_stereo(&l, &r, w, h)?;
        let frame = StereoFrame {
            width: w,
            height: h,
            intrinsics: Intrinsics::zed_mini(w, h),
            baseline_m: kubi_protocol::geometry::STEREO_BASELINE_M,
            neck: NeckPose::new(0.0, 0.5),
            left_jpeg: lj,
            right_jpeg: rj,
        };
        publisher.put_stamped(&frame, t0).await?;
        sent += 1;
        match tokio::time::timeout(Duration::from_millis(200), sub.recv()).await {
            Ok(Some(got)) => {
                let img = JpegCodec::decode_rgb(&got.msg.left_jpeg, Default::default())?;
                if (img.width, img.height) != (w, h) {
                    bail!("decoded {}×{}, sent {w}×{h}", img.width, img.height);
                }
                latencies.push((now_ns() - got.header.stamp_ns) as f64 / 1e6);
            }
            // Subscriptions take a moment to propagate; the first frames may not be matched.
            _ => {
                waited += 1;
                if waited > 50 {
                    bail!("no frame arrived after {sent} sent");
                }
            }
        }
    }
    latencies.sort_by(f64::total_cmp);
    let p = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    let report = LinkCheckReport {
        locators,
        width: w,
        height: h,
        frames: latencies.len(),
        latency_ms: (p(0.5), p(0.99)),
        dropped_by_receiver: sub.stats().drops.total(),
        missed_in_transit: sub.stats().missed(),
    };
    operator.close().await?;
    robot.close().await?;
    Ok(report)
}
