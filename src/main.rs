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
  operator      scripted expert operator (used by `kubi demo`)
Not built yet (arrive with their issues; no subcommand pretends otherwise):
  operator      decoupled-projection HMD view, OpenXR/mouse tracking, leader arm (`kubi operator`)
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
    /// The main job: in one process on loopback Zenoh, the simulated robot (paced, real time)
    /// and the scripted expert operator teleoperate one pick-and-place with active neck motion.
    /// Prints the outcome, rates and camera-to-operator latency; writes the frames the operator
    /// received as PNGs. (The decoupled-projection HMD renderer is not built yet: the PNGs are
    /// the camera views the operator received, not HMD frames.)
    Demo {
        /// Grid position of the apple (0..44; 0–3 are out of view at the neck's rest pose).
        #[arg(long, default_value_t = 2)]
        position: usize,
        /// Keep the neck at rest (the paper's no-neck baseline).
        #[arg(long)]
        no_neck: bool,
        /// Per-eye camera size (this 2-core machine renders 320×180 stereo at 30 Hz).
        #[arg(long, default_value_t = 320)]
        width: u32,
        #[arg(long, default_value_t = 180)]
        height: u32,
        /// Folder for the frames the operator saw.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 90.0)]
        timeout: f64,
    },
    /// Quick self-test of the link: two Zenoh sessions on loopback exchange real 1280×720
    /// stereo frames; prints the latency.
    LinkCheck {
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
        Command::Demo {
            position,
            no_neck,
            width,
            height,
            out,
            timeout,
        } => rt.block_on(demo(DemoArgs {
            position,
            no_neck,
            width,
            height,
            out,
            timeout,
        })),
        Command::LinkCheck { frames } => rt.block_on(link_check(frames)),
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

struct DemoArgs {
    position: usize,
    no_neck: bool,
    width: u32,
    height: u32,
    out: std::path::PathBuf,
    timeout: f64,
}

async fn demo(a: DemoArgs) -> Result<()> {
    use kubi_operator::expert::{ExpertConfig, NeckMode};
    use kubi_robot::scene;
    let cell = *scene::GRID
        .get(a.position)
        .with_context(|| format!("--position must be below {}", scene::GRID.len()))?;
    let out_of_view = scene::out_of_view(&scene::NECK_REST).contains(&a.position);
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    println!(
        "kubi demo: simulated robot + scripted expert over loopback Zenoh; apple at grid {} \
         (row {}, column {}: {} at the rest pose), neck {}, camera {}×{} per eye.",
        a.position,
        cell.row,
        cell.column,
        if out_of_view {
            "OUT of view"
        } else {
            "in view"
        },
        if a.no_neck { "fixed" } else { "active" },
        a.width,
        a.height
    );

    let sim = kubi_robot::sim::Sim::load(now_ns())?;
    let apple0 = cell.apple_centre();
    sim.world().set_apple(apple0);
    let robot_link = Link::loopback()
        .await
        .context("opening the robot's session")?;
    let operator_link = Link::open(&LinkConfig::loopback_connect(&robot_link.locators().await))
        .await
        .context("opening the operator's session")?;
    if !operator_link
        .wait_for_peers(1, Duration::from_secs(10))
        .await
    {
        bail!("the robot and operator sessions did not connect on loopback");
    }
    let rcfg = kubi_robot::config::RobotConfig {
        robot: "demo".to_owned(),
        width: a.width,
        height: a.height,
        ..Default::default()
    };
    let agent = kubi_robot::agent::start(
        rcfg.agent(scene::DESK_TOP_Z, scene::task_limits()?),
        &robot_link,
        sim.hardware(kubi_robot::sim::SimCameraConfig {
            width: a.width,
            height: a.height,
        }),
    )
    .await?;

    let truth = sim.clone();
    let apple = move || truth.world().apple_position();
    let mut saved = 0usize;
    let mut write_err = None;
    let out_dir = a.out.clone();
    let mut on_frame = |f: &kubi_link::Received<StereoFrame>| {
        // Every 10th frame the operator received, left eye.
        if !f.header.seq.is_multiple_of(10) || write_err.is_some() {
            return;
        }
        let path = out_dir.join(format!("frame_{:05}_left.png", f.header.seq));
        match save_png(&path, &f.msg.left_jpeg) {
            Ok(()) => saved += 1,
            Err(e) => write_err = Some(e),
        }
    };
    let report = kubi_operator::session::run_scripted(
        &operator_link,
        kubi_operator::session::SessionConfig {
            robot: "demo".to_owned(),
            expert: ExpertConfig {
                neck: if a.no_neck {
                    NeckMode::Fixed
                } else {
                    NeckMode::Active
                },
                ..Default::default()
            },
            ur5: sim.arm_model(),
            rate_hz: 50.0,
            timeout: Duration::from_secs_f64(a.timeout),
        },
        &apple,
        &mut on_frame,
    )
    .await?;
    if let Some(e) = write_err {
        return Err(e.context("writing the operator's frames"));
    }
    let stats = &agent.stats;
    let state_count = stats
        .states_published
        .load(std::sync::atomic::Ordering::Relaxed);
    let frame_count = stats
        .frames_published
        .load(std::sync::atomic::Ordering::Relaxed);
    agent.stop()?;

    let apple_end = sim.world().apple_position();
    let plate = sim.world().plate_position();
    let off = (apple_end.xy() - plate.xy()).norm();
    let on_plate = off < scene::PLATE_RADIUS - scene::APPLE_RADIUS * 0.5
        && apple_end.z > scene::DESK_TOP_Z + scene::APPLE_RADIUS
        && apple_end.z < scene::DESK_TOP_Z + scene::PLATE_THICKNESS + 2.5 * scene::APPLE_RADIUS;
    let secs = report.duration_s;
    println!(
        "outcome: apple {} (centre {:.3} m from the plate's centre, z {:.3} m; started at {:.3}, {:.3})",
        if on_plate {
            "ON THE PLATE"
        } else {
            "NOT on the plate"
        },
        off,
        apple_end.z,
        apple0.x,
        apple0.y
    );
    println!(
        "robot: {state_count} states ({:.1} Hz), {frame_count} stereo frames ({:.1} Hz) published",
        state_count as f64 / secs,
        frame_count as f64 / secs
    );
    println!(
        "operator: {} frames received ({:.1} Hz; {} superseded by newer, {} missed), {} commands sent ({:.1} Hz) in {:.1} s",
        report.frames,
        report.frames as f64 / secs,
        report.frames_superseded,
        report.frames_missed,
        report.commands,
        report.commands as f64 / secs,
        secs
    );
    println!(
        "camera-to-operator latency (exposure stamp → frame received, before any HMD rendering): p50 {:.1} ms, p99 {:.1} ms",
        report.frame_latency_ms.0, report.frame_latency_ms.1
    );
    println!(
        "operator's view: {saved} PNGs (left eye, every 10th frame) in {}",
        a.out.display()
    );
    println!(
        "not built yet: the decoupled-projection HMD renderer, so no camera-to-photon number."
    );
    if !report.finished {
        bail!("the expert did not finish within {} s", a.timeout);
    }
    if !on_plate {
        bail!("the apple did not end on the plate");
    }
    Ok(())
}

fn save_png(path: &std::path::Path, jpeg: &[u8]) -> Result<()> {
    let img = JpegCodec::decode_rgb(jpeg, Default::default())?;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img.data)?;
    Ok(())
}

async fn link_check(frames: usize) -> Result<()> {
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
