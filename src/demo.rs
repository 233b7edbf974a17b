//! `kubi demo`, the main job: in one process on loopback Zenoh, the simulated robot (paced,
//! real time), the operator app rendering the HMD view headless (decoupled projection, 90 Hz)
//! and the scripted expert teleoperate one pick-and-place with active neck motion, from an apple
//! that starts out of view. The report has the outcome, rates and latencies; the HMD frames the
//! operator saw are written as PNGs.
//!
//! `--policy` is the second act: the robot alone under a learned with-neck model (by default
//! the committed cpu-profile model of the experiment's own recipe,
//! `models/trained/cpu/s18_lockstep_neck_6000`), served in the same process, in
//! the deterministic (lockstep) mode of `kubi eval`: it turns its head to the apple, picks it
//! and places it; the outcome and the failure class come from the simulator's ground truth, and
//! the robot's left-eye frames are written as JPEGs.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use kubi_link::{Link, LinkConfig};
use kubi_operator::expert::{ExpertConfig, NeckMode};
use kubi_operator::projection::ViewMode;
use kubi_operator::render::HmdFrame;
use kubi_operator::session::{SessionConfig, SessionReport, run_scripted};
use kubi_robot::agent::AgentCounters;
use kubi_robot::config::RobotConfig;
use kubi_robot::sim::{SimRobot, SimSetup};
use kubi_robot_model::scene::{self, GridPosition, PlateCheck};

#[derive(Debug, Clone, clap::Args)]
pub struct DemoArgs {
    /// Grid position of the apple (0..44; 0–3 start wholly out of view at the neck's rest pose,
    /// 4–7 partly). Default: 2, in both acts (the committed with-neck model picks the apple at
    /// the centre of every cell 0–3: docs/experiment.md, session 19).
    #[arg(long)]
    pub position: Option<usize>,
    /// Keep the neck at rest (the paper's no-neck baseline).
    #[arg(long)]
    pub no_neck: bool,
    /// Per-eye camera size (this 2-core machine renders 320×180 stereo at 30 Hz).
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    #[arg(long, default_value_t = 180)]
    pub height: u32,
    #[command(flatten)]
    pub hmd: crate::HmdArgs,
    /// The conventional head-locked view instead of decoupled projection (for comparison).
    #[arg(long)]
    pub head_locked: bool,
    /// Show the live HMD view in a desktop window (needs a display) instead of rendering
    /// offscreen; no PNGs are written then.
    #[arg(long)]
    pub window: bool,
    /// Save every n-th HMD frame as a PNG.
    #[arg(long, default_value_t = 30)]
    pub png_every: u64,
    /// Folder for the frames the operator saw.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 90.0)]
    pub timeout: f64,
    /// The second act instead of teleoperation: the robot alone under the learned with-neck
    /// model in `--models` (deterministic mode; the camera size is the model's).
    #[arg(long)]
    pub policy: bool,
    /// The model directory for `--policy` (manifest + ONNX graphs).
    #[arg(
        long,
        value_name = "DIR",
        default_value = "models/trained/cpu/s18_lockstep_neck_6000"
    )]
    pub models: PathBuf,
    /// Seconds of simulated policy control for `--policy`.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
}

/// The teleoperation act's default apple: wholly out of view at rest.
pub const DEMO_POSITION: usize = 2;
/// The policy act's default apple: the same cell, wholly out of view at rest (the committed
/// with-neck model turns its head to it).
pub const POLICY_DEMO_POSITION: usize = DEMO_POSITION;

impl DemoArgs {
    /// The grid position this demo uses (`--position`, or the act's default).
    pub fn position(&self) -> usize {
        self.position.unwrap_or(if self.policy {
            POLICY_DEMO_POSITION
        } else {
            DEMO_POSITION
        })
    }
}

/// What the policy act did.
#[derive(Debug, Clone)]
pub struct PolicyDemoReport {
    pub plan: DemoPlan,
    /// The run: outcome, motion, counters, trace.
    pub run: crate::policy::PolicyRun,
    /// The failure class from the ground truth (`success` when it succeeded).
    pub class: crate::eval::classify::Class,
    /// sha256 of the models (manifest + graphs), as `kubi eval` records it.
    pub model_hash: String,
    /// Left-eye frames written as JPEGs.
    pub frames_saved: usize,
}

/// The policy act: the robot alone under the model in `a.models`, deterministic mode, the apple
/// at the centre of `a.position()`'s cell.
pub async fn run_policy(a: &DemoArgs) -> Result<PolicyDemoReport> {
    use crate::policy::{Bench, BenchOptions, EpisodeSpec, Mode, RobotPolicyArgs};
    let plan = plan(a)?;
    crate::check_seconds("--seconds", a.seconds)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let models = a.models.to_string_lossy().into_owned();
    let args: RobotPolicyArgs = crate::parse_args(&[
        "--sim",
        "--policy",
        "demo-neck",
        "--models",
        &models,
        // Loopback, on a port of the system's choosing (robot.toml's default listener, 7447,
        // may be taken by a robot or an evaluation already running).
        "--listen",
        "tcp/127.0.0.1:0",
    ])?;
    let bench = Bench::open_with(
        &args,
        &crate::Stop::new(),
        BenchOptions {
            jobs: 1,
            mode: Mode::Deterministic,
            shared_server: false,
            reply_delay_steps: 0,
            inject: None,
        },
    )
    .await
    .with_context(|| format!("serving the models in {models}"))?;
    let model_hash = crate::eval::model_hash(&a.models)?;
    // The robot's frames as it publishes them: every `png_every`-th left eye to a file.
    let key = kubi_protocol::keys::RobotKeys::new(&bench.robot_name(0))?.stereo();
    let frames = bench
        .link()
        .subscribe::<kubi_protocol::messages::StereoFrame>(&key, kubi_link::Delivery::Fifo(64))
        .await?;
    let out = a.out.clone();
    let every = a.png_every.max(1);
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let done_w = done.clone();
    let writer = tokio::spawn(async move {
        let mut saved = 0usize;
        let mut n = 0u64;
        while !done_w.load(std::sync::atomic::Ordering::Relaxed) {
            let Ok(Some(f)) = tokio::time::timeout(Duration::from_millis(200), frames.recv()).await
            else {
                continue;
            };
            if n.is_multiple_of(every) {
                let path = out.join(format!("policy_{n:05}.jpg"));
                if std::fs::write(&path, &f.msg.left_jpeg).is_ok() {
                    saved += 1;
                }
            }
            n += 1;
        }
        saved
    });
    let spec = EpisodeSpec {
        position: Some(a.position()),
        duration: Some(a.seconds),
        trace: true,
        ..EpisodeSpec::default()
    };
    let run = bench.episode_on(0, &spec).await;
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    bench.close().await?;
    let frames_saved = writer.await.unwrap_or(0);
    let run = run?;
    let hold = run.end_state.is_some_and(|s| s.holding());
    let class = crate::eval::classify::classify(&run.trace, run.plate, hold)
        .map(|e| e.class)
        .context("the run left no ground-truth trace")?;
    Ok(PolicyDemoReport {
        plan,
        run,
        class,
        model_hash,
        frames_saved,
    })
}

/// Where the apple starts, known before the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoPlan {
    pub position: usize,
    pub cell: GridPosition,
    /// Out of view of both cameras at the neck's rest pose.
    pub out_of_view: bool,
}

impl DemoPlan {
    /// "grid 20 (row 4, column 5: in view at the rest pose)", as both acts print it.
    pub fn describe(&self) -> String {
        format!(
            "grid {} (row {}, column {}: {} at the rest pose)",
            self.position,
            self.cell.row,
            self.cell.column,
            if self.out_of_view {
                "OUT of view"
            } else {
                "in view"
            }
        )
    }
}

/// Where the apple starts for these arguments.
pub fn plan(a: &DemoArgs) -> Result<DemoPlan> {
    let cell = *scene::GRID
        .get(a.position())
        .with_context(|| format!("--position must be below {}", scene::GRID.len()))?;
    Ok(DemoPlan {
        position: a.position(),
        cell,
        out_of_view: scene::out_of_view(&scene::NECK_REST).contains(&a.position()),
    })
}

/// What the demo did.
#[derive(Debug, Clone)]
pub struct DemoReport {
    pub plan: DemoPlan,
    /// The apple's start (world, its centre).
    pub apple_start: [f64; 3],
    /// The task's success test on the sim's ground truth at the end.
    pub check: PlateCheck,
    /// The operator side: whether the expert finished, its duration, rates and latencies.
    pub session: SessionReport,
    /// The robot agent's counters at the end (states and frames published, …).
    pub robot: AgentCounters,
    /// HMD frames written as PNGs, and those skipped because the disk was slower.
    pub pngs_saved: usize,
    pub pngs_skipped: u64,
}

impl DemoReport {
    /// The expert finished and the apple rests on the plate.
    pub fn succeeded(&self) -> bool {
        self.session.finished && self.check.on_plate
    }
}

/// Run the demo. An error means it could not run; a run whose apple missed the plate is a
/// report with [`DemoReport::succeeded`] false.
pub async fn run(a: &DemoArgs) -> Result<DemoReport> {
    let plan = plan(a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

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
    let config = RobotConfig {
        robot: "demo".to_owned(),
        width: a.width,
        height: a.height,
        ..Default::default()
    };
    let setup = SimSetup::desk(&config)?.with_grid_position(a.position())?;
    let robot = SimRobot::start(&robot_link, setup).await?;
    let apple0 = robot.apple_start();

    let truth = robot.sim().clone();
    let apple = Box::new(move || truth.world().apple_position());
    // PNGs are written on their own thread so the 90 Hz display loop never waits on the disk.
    let (png_tx, png_rx) = std::sync::mpsc::sync_channel::<(u64, HmdFrame)>(8);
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
    let mut pngs_skipped = 0u64;
    let mut on_frame = |info: &kubi_operator::app::StepInfo, px: Option<&HmdFrame>| {
        if let Some(px) = px
            && png_tx.try_send((info.index, px.clone())).is_err()
        {
            pngs_skipped += 1;
        }
    };
    let session = run_scripted(
        &operator_link,
        SessionConfig {
            robot: config.robot.clone(),
            expert: ExpertConfig {
                neck: if a.no_neck {
                    NeckMode::Fixed
                } else {
                    NeckMode::Active
                },
                ..Default::default()
            },
            model: config.model,
            display: a.hmd.display(),
            view: if a.head_locked {
                ViewMode::HeadLocked
            } else {
                ViewMode::Decoupled
            },
            display_hz: a.hmd.hz,
            read_back_every: Some(a.png_every.max(1)),
            timeout: Duration::from_secs_f64(a.timeout),
            window: a.window,
            lockstep: None,
        },
        apple,
        &mut on_frame,
    )
    .await?;
    drop(png_tx);
    let pngs_saved = writer
        .join()
        .map_err(|_| anyhow::anyhow!("the PNG writer thread panicked"))??;
    let stats = robot.stats().clone();
    let check = robot.stop()?.plate_check();
    Ok(DemoReport {
        plan,
        apple_start: [apple0.x, apple0.y, apple0.z],
        check,
        session,
        robot: stats.snapshot(),
        pngs_saved,
        pngs_skipped,
    })
}
