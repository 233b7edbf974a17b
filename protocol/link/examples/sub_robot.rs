//! Watch a robot: subscribe to its state and stereo frames, and print once a second the rates,
//! the neck pose and one decoded frame's size. Uses only kubi-link and kubi-protocol.
//!
//! ```sh
//! kubi robot --sim &    # listens on tcp/127.0.0.1:7447, robot name "sim"
//! cargo run -p kubi-link --example sub_robot -- --connect tcp/127.0.0.1:7447 --robot sim
//! ```

mod common;

use std::time::{Duration, Instant};

use anyhow::Result;
use kubi_link::Delivery;
use kubi_protocol::jpeg::{DecodeLimits, JpegCodec};
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{RobotState, StereoFrame};

#[derive(Debug, clap::Parser)]
struct Cli {
    #[command(flatten)]
    net: common::Net,
    /// How long to watch, seconds.
    #[arg(long, default_value_t = 5)]
    seconds: u32,
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = <Cli as clap::Parser>::parse();
    let seconds = args.seconds;
    let link = args.net.open().await?;
    let keys = RobotKeys::new(&args.net.robot)?;
    // State: the newest sample is all a viewer needs; frames likewise (decode the latest only).
    let states = link
        .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
        .await?;
    let frames = link
        .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Latest)
        .await?;
    println!("subscribed to {} and {}", keys.state(), keys.stereo());

    let (mut n_states, mut n_frames, mut t) = (0, 0, Instant::now());
    for _ in 0..seconds {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let dt = t.elapsed().as_secs_f64();
        t = Instant::now();
        let (s, f) = (states.stats().received(), frames.stats().received());
        let (state_hz, frame_hz) = ((s - n_states) as f64 / dt, (f - n_frames) as f64 / dt);
        (n_states, n_frames) = (s, f);
        let state = states.try_recv();
        let neck = state.as_ref().map_or_else(
            || "no state yet".to_owned(),
            |s| {
                format!(
                    "neck yaw {:+.3} pitch {:+.3} rad",
                    s.msg.neck.yaw, s.msg.neck.pitch
                )
            },
        );
        let frame = match frames.try_recv() {
            Some(f) => {
                let img = JpegCodec::decode_rgb(&f.msg.left_jpeg, DecodeLimits::default())?;
                format!(
                    "left eye {}×{} ({} B RGB from {} B JPEG), arrived {:.1} ms after capture",
                    img.width,
                    img.height,
                    img.data.len(),
                    f.msg.left_jpeg.len(),
                    f.recv_ns.saturating_sub(f.header.stamp_ns) as f64 / 1e6
                )
            }
            None => "no frame yet".to_owned(),
        };
        println!("state {state_hz:5.1} Hz  frames {frame_hz:4.1} Hz  {neck}  {frame}");
    }
    let missed = states.stats().missed() + frames.stats().missed();
    println!("received {n_states} states, {n_frames} frames; {missed} lost on the way");
    Ok(())
}
