//! `kubi` — the command line of the kubi system.
//!
//! Thin by design: every subcommand parses its arguments and calls into the crates
//! (`kubi-protocol`, `kubi-link`, `kubi-robot`, `kubi-operator`, `kubi-models`); no logic that a
//! crate should own lives here.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use kubi_link::{Delivery, Link, LinkConfig};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::{JpegCodec, testimage};
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::time::now_ns;
use kubi_protocol::{NeckPose, StereoFrame};

const STATUS: &str = "\
Built so far:
  protocol      messages, versioned envelope, bincode codec, keys, JPEG stereo codec, math
  link          typed Zenoh link (loopback peers, per-kind QoS, drop counters, queries, liveliness)
  robot         robot agent, safety layer, MuJoCo simulated robot (`kubi robot --sim`);
                real UR5 / Dynamixel / UVC drivers are not built yet
Not built yet (arrive with their issues; no subcommand pretends otherwise):
  operator      decoupled-projection HMD view, tracking, scripted expert (`kubi operator`)
  record        MCAP recording, replay, dataset tools                    (`kubi record|replay|dataset`)
  models        training, ONNX export, inference server, policy runs    (`kubi serve|collect|run`)";

#[derive(Debug, Parser)]
#[command(name = "kubi", version, about = "Teach a robot with an active neck over Zenoh, then let it act on its own.", after_help = STATUS)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job. Until the simulated robot and operator exist, it checks the link: two
    /// Zenoh sessions on loopback exchange real 1280×720 stereo frames, and it prints latency and
    /// what is built and what is not.
    Demo {
        /// Number of frames to exchange.
        #[arg(long, default_value_t = 90)]
        frames: usize,
    },
    /// Run the robot agent. Only the simulated robot exists so far (`--sim`); real UR5 /
    /// Dynamixel / UVC drivers are not built yet.
    Robot {
        /// Use the MuJoCo simulated robot (the only backend built so far).
        #[arg(long)]
        sim: bool,
        /// Real time (default).
        #[arg(long, conflicts_with = "lockstep")]
        paced: bool,
        /// As fast as it goes, deterministic (simulation only).
        #[arg(long)]
        lockstep: bool,
        /// TOML configuration (robot name, rates, resolution, endpoints); see docs/robot.md.
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Stop after this many seconds of (simulated) time.
        #[arg(long)]
        duration: Option<f64>,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .init();
    let cli = Cli::parse();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    match cli.command {
        Command::Demo { frames } => rt.block_on(demo(frames)),
        Command::Robot {
            sim,
            paced: _,
            lockstep,
            config,
            duration,
        } => rt.block_on(robot(sim, lockstep, config, duration)),
    }
}

async fn robot(
    sim: bool,
    lockstep: bool,
    config: Option<std::path::PathBuf>,
    duration: Option<f64>,
) -> Result<()> {
    use kubi_robot::config::{RobotConfig, TimeSetting};
    if !sim {
        bail!(
            "only the simulated robot is built so far: run `kubi robot --sim` (real drivers are not built yet)"
        );
    }
    let mut cfg = match &config {
        Some(p) => RobotConfig::from_file(p)?,
        None => RobotConfig::default(),
    };
    if lockstep {
        cfg.time = TimeSetting::Lockstep;
    }
    let sim = kubi_robot::sim::Sim::load(now_ns())?;
    let desk_top = kubi_robot::scene::DESK_TOP_Z;
    let limits = kubi_robot::scene::task_limits()?;
    let mut agent_cfg = cfg.agent(desk_top, limits);
    if let Some(d) = duration {
        agent_cfg.max_ticks = Some((d * agent_cfg.state_hz).ceil() as u64);
    }
    let link = Link::open(&cfg.link())
        .await
        .context("opening the Zenoh session")?;
    let hw = sim.hardware(kubi_robot::sim::SimCameraConfig {
        width: cfg.width,
        height: cfg.height,
    });
    let agent = kubi_robot::agent::start(agent_cfg, &link, hw).await?;
    println!(
        "kubi robot: simulated robot {:?} on {} ({:?} time, camera {}×{} at {} Hz, state {} Hz). Ctrl-C stops.",
        cfg.robot,
        link.locators().await.join(", "),
        cfg.time,
        cfg.width,
        cfg.height,
        cfg.camera_hz,
        cfg.state_hz
    );
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            _ = tokio::time::sleep(Duration::from_millis(100)) => {
                if agent.finished() { break; }
            }
        }
    }
    let stats = &agent.stats;
    println!(
        "stopped: {} ticks, {} states, {} frames published, {} camera errors, {} overruns",
        stats.ticks.load(std::sync::atomic::Ordering::Relaxed),
        stats
            .states_published
            .load(std::sync::atomic::Ordering::Relaxed),
        stats
            .frames_published
            .load(std::sync::atomic::Ordering::Relaxed),
        stats
            .camera_errors
            .load(std::sync::atomic::Ordering::Relaxed),
        stats.overruns.load(std::sync::atomic::Ordering::Relaxed),
    );
    agent.stop()?;
    link.close().await?;
    Ok(())
}

async fn demo(frames: usize) -> Result<()> {
    println!("kubi demo: the simulated pick-and-place is not built yet.\n{STATUS}\n");
    println!("Link check: two Zenoh peers on tcp/127.0.0.1, multicast scouting off.");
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
    println!("  robot session listens on {}", locators.join(", "));

    let keys = RobotKeys::new("demo")?;
    let sub = operator
        .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Fifo(frames.max(1)))
        .await?;
    let publisher = robot.publisher::<StereoFrame>(&keys.stereo()).await?;
    let (w, h) = (1280, 720);
    let (l, r) = testimage::stereo_pair(w, h);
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
    println!(
        "  {} stereo frames 1280×720 (encode → Zenoh → decode): p50 {:.1} ms, p99 {:.1} ms; \
         {} dropped by the receiver, {} missed in transit",
        latencies.len(),
        p(0.5),
        p(0.99),
        sub.stats().drops.total(),
        sub.stats().missed()
    );
    operator.close().await?;
    robot.close().await?;
    println!("Link check passed.");
    Ok(())
}
