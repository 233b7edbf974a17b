//! `kubi` — the command line of the kubi system.
//!
//! Thin by design: every subcommand parses its arguments and calls into the crates
//! (`kubi-protocol`, `kubi-link`, `kubi-robot`, `kubi-operator`, `kubi-models`); no logic that a
//! crate should own lives here.

mod collect_cli;
mod policy_cli;
mod record_cli;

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
  operator      decoupled-projection HMD view (wgpu: headless, window), mouse/scripted head and
                eye sources, scripted expert (`kubi demo`), `kubi operator --window`;
                leader arm: scripted, Dynamixel (feature `dynamixel`, never run on hardware);
                OpenXR (feature `openxr`): compiles, never run on a headset, not wired here
  record        MCAP recording (Foxglove schemas), replay, episode control, dataset info/repair
                (`kubi record|replay|episode|dataset`)
  policy        inference server batching several robots (`kubi serve`), the sim robot under a
                policy (`kubi run --sim`), its success rate over the grid (`kubi eval --sim`)
  models        PyTorch nets + ONNX export in models/train; training from MCAP recordings
                (`python -m kubi_train.train --data DIR`); scripted demonstrations on the sim
                robot (`kubi collect`); Rust ort pipeline
Not built yet (arrive with their issues; no subcommand pretends otherwise):
  robot         real UR5 / Dynamixel / UVC drivers
  operator      OpenXR in `kubi operator` (the module exists, never run on a headset)";

#[derive(Debug, Parser)]
#[command(name = "kubi", version, about = "Teach a robot with an active neck over Zenoh, then let it act on its own.", after_help = STATUS)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job: in one process on loopback Zenoh, the simulated robot (paced, real time),
    /// the operator app rendering the HMD view headless (decoupled projection, 90 Hz) and the
    /// scripted expert teleoperate one pick-and-place with active neck motion. Prints the
    /// outcome, rates, camera-to-photon and head-to-photon latency; writes what the operator saw
    /// (HMD frames, both eyes side by side) as PNGs.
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
        /// HMD size per eye, rendered headless with the Vive Pro Eye's field of view. The real
        /// 1440×1600 takes ~19 ms per stereo frame on lavapipe (2 cores), too slow for 90 Hz
        /// next to the simulator; 720×800 takes ~2.6 ms. Use 1440×1600 where a GPU is present.
        #[arg(long, default_value_t = 720)]
        hmd_width: u32,
        #[arg(long, default_value_t = 800)]
        hmd_height: u32,
        /// Display rate, Hz (the Vive Pro Eye: 90).
        #[arg(long, default_value_t = 90.0)]
        hz: f64,
        /// The conventional head-locked view instead of decoupled projection (for comparison).
        #[arg(long)]
        head_locked: bool,
        /// Show the live HMD view in a desktop window (needs a display) instead of rendering
        /// offscreen; no PNGs are written then.
        #[arg(long)]
        window: bool,
        /// Save every n-th HMD frame as a PNG.
        #[arg(long, default_value_t = 30)]
        png_every: u64,
        /// Folder for the frames the operator saw.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 90.0)]
        timeout: f64,
    },
    /// The operator app (the teaching system) for a robot reachable over Zenoh: receives its
    /// stereo frames, shows the HMD view with decoupled projection, sends neck commands from the
    /// head and arm commands from the leader arm, and publishes gaze and head pose. Head and eyes
    /// come from the mouse in a desktop window (`--window`); the OpenXR HMD path is behind the
    /// `openxr` feature and was never run on hardware.
    Operator(OperatorArgs),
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
    /// Record scripted demonstrations on the simulated robot: per episode a fresh simulated
    /// robot with the apple at a grid position, the scripted expert through the operator app
    /// (real time, the same data path as a person), one MCAP file, outcome from the sim's
    /// ground truth. The training set for `python -m kubi_train.train --data DIR`.
    Collect(collect_cli::CollectArgs),
    #[command(flatten)]
    Recording(record_cli::RecordCommand),
    #[command(flatten)]
    Policy(policy_cli::PolicyCommand),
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
        Command::Recording(c) => rt.block_on(record_cli::run(c)),
        Command::Policy(c) => rt.block_on(policy_cli::run(c)),
        Command::Collect(a) => rt.block_on(collect_cli::run(a)),
        Command::Demo {
            position,
            no_neck,
            width,
            height,
            hmd_width,
            hmd_height,
            hz,
            head_locked,
            window,
            png_every,
            out,
            timeout,
        } => rt.block_on(demo(DemoArgs {
            window,
            position,
            no_neck,
            width,
            height,
            hmd_width,
            hmd_height,
            hz,
            head_locked,
            png_every,
            out,
            timeout,
        })),
        Command::LinkCheck { frames } => rt.block_on(link_check(frames)),
        Command::Operator(args) => rt.block_on(operator(args)),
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
    hmd_width: u32,
    hmd_height: u32,
    hz: f64,
    head_locked: bool,
    window: bool,
    png_every: u64,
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
    let apple = Box::new(move || truth.world().apple_position());
    // PNGs are written on their own thread so the 90 Hz display loop never waits on the disk.
    let (png_tx, png_rx) =
        std::sync::mpsc::sync_channel::<(u64, kubi_operator::render::HmdFrame)>(8);
    let out_dir = a.out.clone();
    let writer = std::thread::spawn(move || -> Result<usize> {
        let mut saved = 0;
        for (index, frame) in png_rx {
            let path = out_dir.join(format!("hmd_{index:05}.png"));
            frame
                .write_png(&path)
                .with_context(|| format!("writing {}", path.display()))?;
            saved += 1;
        }
        Ok(saved)
    });
    let mut skipped_pngs = 0u64;
    let mut on_frame = |info: &kubi_operator::app::StepInfo,
                        px: Option<&kubi_operator::render::HmdFrame>| {
        if let Some(px) = px
            && png_tx.try_send((info.index, px.clone())).is_err()
        {
            skipped_pngs += 1;
        }
    };
    let display =
        kubi_operator::projection::EyeDisplay::vive_pro_eye_sized(a.hmd_width, a.hmd_height);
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
            display,
            view: if a.head_locked {
                kubi_operator::projection::ViewMode::HeadLocked
            } else {
                kubi_operator::projection::ViewMode::Decoupled
            },
            display_hz: a.hz,
            read_back_every: Some(a.png_every.max(1)),
            timeout: Duration::from_secs_f64(a.timeout),
            window: a.window,
        },
        apple,
        &mut on_frame,
    )
    .await?;
    drop(png_tx);
    let saved = writer
        .join()
        .map_err(|_| anyhow::anyhow!("the PNG writer thread panicked"))??;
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
    let check = scene::plate_check(&apple_end, &plate);
    let secs = report.duration_s;
    println!(
        "outcome: {check}; started at {:.3}, {:.3}",
        apple0.x, apple0.y
    );
    println!(
        "robot: {state_count} states ({:.1} Hz), {frame_count} stereo frames ({:.1} Hz) published",
        state_count as f64 / secs,
        frame_count as f64 / secs
    );
    let r = &report.app;
    println!(
        "operator: {} frames received ({:.1} Hz; {} superseded by newer, {} missed, {} undecodable), {} shown",
        r.frames_received,
        r.frames_received as f64 / secs,
        r.frames_superseded,
        r.frames_missed,
        r.decode_errors,
        r.frames_shown
    );
    println!(
        "HMD: {} frames at {}×{} per eye on {} ({:.1} Hz; period p50 {:.2} ms, p99 {:.2} ms; render p50 {:.2} ms, p99 {:.2} ms), {} view",
        r.display_frames,
        a.hmd_width,
        a.hmd_height,
        report.gpu,
        r.display_frames as f64 / secs,
        r.display_period_ms.0,
        r.display_period_ms.1,
        r.render_ms.0,
        r.render_ms.1,
        if a.head_locked {
            "head-locked"
        } else {
            "decoupled"
        }
    );
    println!(
        "commands: {} teleop commands ({:.1} Hz), {} gaze samples, {} head poses in {:.1} s",
        r.commands,
        r.commands as f64 / secs,
        r.gaze,
        r.heads,
        secs
    );
    println!(
        "camera-to-photon (exposure stamp → first finished HMD frame showing it): p50 {:.1} ms, p99 {:.1} ms",
        r.camera_to_photon_ms.0, r.camera_to_photon_ms.1
    );
    println!(
        "head-to-photon (head sample → finished HMD frame drawn with it): p50 {:.2} ms, p99 {:.2} ms \
         (an HMD's compositor and scan-out would add to both)",
        r.head_to_photon_ms.0, r.head_to_photon_ms.1
    );
    println!(
        "what the operator saw: {saved} HMD frames (both eyes side by side, every {} display frames) in {}{}",
        a.png_every.max(1),
        a.out.display(),
        if skipped_pngs > 0 {
            format!(" ({skipped_pngs} skipped: the disk was slower than the display)")
        } else {
            String::new()
        }
    );
    if !report.finished {
        bail!("the expert did not finish within {} s", a.timeout);
    }
    if !check.on_plate {
        bail!("the apple did not end on the plate");
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
struct OperatorArgs {
    /// Robot name (keys under kubi/<robot>/).
    #[arg(long, default_value = "kubi")]
    robot: String,
    /// Zenoh endpoints to connect to, e.g. tcp/10.0.0.2:7447 (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoints to listen on (default: an ephemeral port on 127.0.0.1).
    #[arg(long)]
    listen: Vec<String>,
    /// Talk through a Zenoh router (client mode) instead of peer to peer.
    #[arg(long)]
    client: bool,
    /// Show the HMD view in a desktop window; mouse drag = head, cursor = gaze.
    #[arg(long)]
    window: bool,
    /// The conventional head-locked view instead of decoupled projection.
    #[arg(long)]
    head_locked: bool,
    /// Keep the neck where it is (the paper's no-neck baseline).
    #[arg(long)]
    no_neck: bool,
    /// A scripted leader arm: a TOML file of waypoints (see docs/operator.md).
    #[arg(long, conflicts_with = "dynamixel")]
    leader_script: Option<std::path::PathBuf>,
    /// A Dynamixel (GELLO-style) leader arm on this serial port (feature `dynamixel`).
    #[arg(long, requires = "calibration")]
    dynamixel: Option<String>,
    /// Baud rate of the Dynamixel bus.
    #[arg(long, default_value_t = 57_600)]
    baud: u32,
    /// Leader calibration TOML (see docs/operator.md).
    #[arg(long)]
    calibration: Option<std::path::PathBuf>,
    /// Per-eye view size and display rate.
    #[arg(long, default_value_t = 720)]
    hmd_width: u32,
    #[arg(long, default_value_t = 800)]
    hmd_height: u32,
    #[arg(long, default_value_t = 90.0)]
    hz: f64,
    /// Stop after this many seconds (default: until the window closes).
    #[arg(long)]
    duration: Option<f64>,
    /// Record episodes into this folder from this process (as `kubi record` would): the
    /// window's keys E (start), S (success), F (failure) start and end them.
    #[arg(long, value_name = "DIR")]
    record: Option<std::path::PathBuf>,
}

fn leader_from_args(a: &OperatorArgs) -> Result<Box<dyn kubi_operator::leader::LeaderArm + Send>> {
    use kubi_operator::leader;
    if let Some(path) = &a.leader_script {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let script = leader::scripted::ScriptedLeader::from_toml_str(&text)
            .with_context(|| format!("leader script {}", path.display()))?;
        return Ok(Box::new(script));
    }
    if let Some(port) = &a.dynamixel {
        #[cfg(feature = "dynamixel")]
        {
            let path = a
                .calibration
                .as_ref()
                .context("--dynamixel needs --calibration")?;
            let calibration = leader::LeaderCalibration::load(path)?;
            let bus = leader::dynamixel::DynamixelBusConfig {
                port: port.clone(),
                baud: a.baud,
                ..Default::default()
            };
            return Ok(Box::new(leader::dynamixel::DynamixelLeader::open(
                &bus,
                calibration,
            )?));
        }
        #[cfg(not(feature = "dynamixel"))]
        bail!(
            "--dynamixel {port} (baud {}, calibration {:?}): this build has no serial-port support; rebuild with `--features dynamixel`",
            a.baud,
            a.calibration
        );
    }
    Ok(Box::new(leader::NoLeader))
}

async fn operator(a: OperatorArgs) -> Result<()> {
    if !a.window {
        bail!(
            "kubi operator needs a head tracker: --window (mouse and keyboard). The OpenXR HMD \
             path (feature `openxr`) is not wired to this command yet."
        );
    }
    let leader = leader_from_args(&a)?;
    let config = LinkConfig {
        mode: if a.client {
            kubi_link::SessionMode::Client
        } else {
            kubi_link::SessionMode::Peer
        },
        listen: if a.listen.is_empty() && !a.client {
            vec!["tcp/127.0.0.1:0".to_owned()]
        } else {
            a.listen.clone()
        },
        connect: a.connect.clone(),
        multicast_scouting: false,
    };
    let link = Link::open(&config)
        .await
        .context("opening the Zenoh session")?;
    println!(
        "kubi operator: robot {:?}, listening on {:?}",
        a.robot,
        link.locators().await
    );
    // The recorder shares the operator's session: it receives the robot's streams and this
    // session's own commands, gaze and head poses, and follows the window's episode keys.
    let recorder = match &a.record {
        Some(dir) => {
            let r = kubi_operator::record::Recorder::start(
                &link,
                kubi_operator::record::RecorderConfig::new(&a.robot, dir),
            )
            .await
            .context("starting the recorder")?;
            println!(
                "recording into {}: E starts an episode, S / F end it as success / failure",
                dir.display()
            );
            Some(r)
        }
        None => None,
    };
    #[cfg(feature = "window")]
    {
        use kubi_operator::app::{AppConfig, OperatorApp, Sources};
        use kubi_operator::window::{MouseInput, WindowRun, run};
        let mut cfg = AppConfig::new(&a.robot);
        cfg.drive_neck = !a.no_neck;
        if a.head_locked {
            cfg.mode = kubi_operator::projection::ViewMode::HeadLocked;
        }
        let mouse = MouseInput::new(kubi_robot::scene::NECK_REST);
        let sources = Sources {
            head: mouse.head_tracker(),
            eyes: mouse.eye_tracker(),
            leader,
        };
        let mut app = OperatorApp::connect(&link, cfg, sources).await?;
        let state = tokio::task::block_in_place(|| app.enter_teleop(Duration::from_secs(30)))
            .context("waiting for the robot (is `kubi robot` running and reachable?)")?;
        println!(
            "robot in teleop; neck at yaw {:.2} pitch {:.2}",
            state.neck.yaw, state.neck.pitch
        );
        let display =
            kubi_operator::projection::EyeDisplay::vive_pro_eye_sized(a.hmd_width, a.hmd_height);
        let timeout = Duration::from_secs_f64(a.duration.unwrap_or(1e9));
        tokio::task::block_in_place(|| {
            run(WindowRun {
                app: &mut app,
                displays: [display, display],
                hz: a.hz,
                timeout,
                mouse: Some(mouse),
                task: "pick-apple-to-plate".to_owned(),
                done: &mut |_| false,
                on_frame: &mut |_, _| {},
            })
        })?;
        let r = app.report();
        println!(
            "{} HMD frames, {} camera frames shown, camera-to-photon p50 {:.1} ms p99 {:.1} ms, {} commands",
            r.display_frames,
            r.frames_shown,
            r.camera_to_photon_ms.0,
            r.camera_to_photon_ms.1,
            r.commands
        );
        if let Some(recorder) = recorder {
            let report = tokio::task::block_in_place(|| recorder.finish())
                .context("closing the recorder")?;
            for e in &report.episodes {
                println!(
                    "recorded {} ({}, {} messages)",
                    e.path.display(),
                    e.outcome.name(),
                    e.total_messages()
                );
            }
            if report.total_dropped() > 0 {
                eprintln!(
                    "warning: the recorder dropped {} messages",
                    report.total_dropped()
                );
            }
        }
    }
    #[cfg(not(feature = "window"))]
    {
        drop((leader, recorder));
        bail!("this build has no window support (build with the `window` feature)");
    }
    link.close().await?;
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
