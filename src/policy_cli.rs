//! The policy subcommands of `kubi`: `serve` (the inference server, `kubi_models::server`) and
//! `run` (the simulated robot acting on its own under a served policy, `kubi_robot::agent` in
//! policy mode). Argument parsing and printing only; the work is the crates'.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use kubi_link::{Link, LinkConfig, SessionMode};
use kubi_models::server::PolicyServer;
use kubi_models::{Pipeline, PipelineOptions};

/// Where `serve` listens by default (the robot agent's default is 7447).
pub const DEFAULT_SERVE_ENDPOINT: &str = "tcp/127.0.0.1:7448";

#[derive(Debug, Subcommand)]
pub enum PolicyCommand {
    /// The inference server: answers `Observation` queries on `kubi/policy/<name>` with action
    /// chunks from the exported models in DIR (ONNX Runtime, CPU), holds
    /// `kubi/policy/<name>/alive`. Ctrl-C stops.
    Serve(ServeArgs),
    /// The simulated robot acting on its own: starts the robot agent with the MuJoCo sim,
    /// switches it to policy mode and executes the chunks of the served policy NAME
    /// (temporal ensemble, IK, safety layer). With `--models DIR` it also serves the policy in
    /// this process.
    Run(RunArgs),
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Directory with `manifest.json` and the ONNX graphs (e.g. models/testdata/neck).
    #[arg(long, value_name = "DIR")]
    models: PathBuf,
    /// Policy name (`[a-z0-9_-]`, ≤ 64); default: the directory's name.
    #[arg(long)]
    name: Option<String>,
    /// Endpoint to connect to (repeatable), e.g. the robot's `tcp/10.0.0.2:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_value = DEFAULT_SERVE_ENDPOINT)]
    listen: Vec<String>,
    /// Talk only through a Zenoh router (the `--connect` endpoints).
    #[arg(long)]
    client: bool,
    /// ONNX Runtime intra-op threads per graph (default: ONNX Runtime's).
    #[arg(long)]
    threads: Option<usize>,
    /// Most observations run through the models together: requests from several robots
    /// that are waiting when the models become free share one run (1: no batching).
    #[arg(long, default_value_t = kubi_models::server::ServerOptions::default().max_batch)]
    max_batch: usize,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The served policy's name.
    #[arg(long)]
    policy: String,
    /// Use the MuJoCo simulated robot (the only backend built so far).
    #[arg(long)]
    sim: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Also serve the policy from this model directory in this process.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Per-eye camera size; must be the models' image size (the test models take 320×240).
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Robot TOML configuration (name, rates, watchdog, endpoints); see docs/robot.md.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Endpoint of the policy server (repeatable; default: `serve`'s default listener unless
    /// `--models` serves in-process).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
}

pub async fn run(cmd: PolicyCommand) -> Result<()> {
    match cmd {
        PolicyCommand::Serve(a) => serve(a).await,
        PolicyCommand::Run(a) => run_policy(a).await,
    }
}

fn default_name(dir: &std::path::Path) -> String {
    dir.canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().to_lowercase()))
        .unwrap_or_else(|| "act".to_owned())
}

async fn serve(a: ServeArgs) -> Result<()> {
    let name = a.name.clone().unwrap_or_else(|| default_name(&a.models));
    let pipeline = Pipeline::load_with(
        &a.models,
        &PipelineOptions {
            intra_threads: a.threads,
            ..Default::default()
        },
    )
    .with_context(|| format!("loading the models in {}", a.models.display()))?;
    let (w, h) = pipeline.image_size();
    let variant = pipeline.manifest().variant;
    let link = Link::open(&LinkConfig {
        mode: if a.client {
            SessionMode::Client
        } else {
            SessionMode::Peer
        },
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        multicast_scouting: false,
    })
    .await
    .context("opening the Zenoh session")?;
    if a.max_batch == 0 {
        bail!("--max-batch must be at least 1");
    }
    let server = PolicyServer::start_with(
        &link,
        &name,
        pipeline,
        kubi_models::server::ServerOptions {
            max_batch: a.max_batch,
        },
    )
    .await?;
    println!(
        "kubi serve: policy {name:?} ({variant:?}, {w}×{h} images, CPU, batches of up to {}) on {} as {}. Ctrl-C stops.",
        a.max_batch,
        link.locators().await.join(", "),
        server.keys().query()
    );
    let deadline = a
        .duration
        .map(|d| tokio::time::Instant::now() + Duration::from_secs_f64(d.max(0.0)));
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            _ = tokio::time::sleep(Duration::from_millis(200)) => {
                if deadline.is_some_and(|d| tokio::time::Instant::now() >= d) { break; }
            }
        }
    }
    let stats = server.stats().clone();
    let refused = server.link_stats().drops.total();
    tokio::task::spawn_blocking(move || server.stop()).await?;
    let served = stats.served();
    let mean = stats
        .inference_us_total
        .load(Ordering::Relaxed)
        .checked_div(served)
        .unwrap_or(0);
    let batches = stats.batches.load(Ordering::Relaxed);
    println!(
        "stopped: {served} served in {batches} runs of the models (largest batch {}; mean \
         inference {mean} µs), {} error replies, {refused} malformed payloads refused",
        stats.max_batch_seen.load(Ordering::Relaxed),
        stats.errors()
    );
    link.close().await?;
    Ok(())
}

async fn run_policy(a: RunArgs) -> Result<()> {
    use kubi_robot::agent::PolicyClient;
    use kubi_robot::config::RobotConfig;
    if !a.sim {
        bail!("only the simulated robot is built so far: run `kubi run --sim --policy NAME`");
    }
    let cfg = match &a.config {
        Some(p) => RobotConfig::from_file(p)?,
        None => RobotConfig::default(),
    };
    let mut link_cfg = cfg.link();
    if !a.connect.is_empty() {
        link_cfg.connect.extend(a.connect.iter().cloned());
    } else if a.models.is_none() {
        link_cfg.connect.push(DEFAULT_SERVE_ENDPOINT.to_owned());
    }
    let link = Link::open(&link_cfg)
        .await
        .context("opening the Zenoh session")?;
    let server = match &a.models {
        Some(dir) => {
            let pipeline = Pipeline::load(dir)
                .with_context(|| format!("loading the models in {}", dir.display()))?;
            Some(PolicyServer::start(&link, &a.policy, pipeline).await?)
        }
        None => None,
    };
    let sim = kubi_robot::sim::Sim::load(kubi_protocol::time::now_ns())?;
    let limits = kubi_robot::scene::task_limits()?;
    let mut agent_cfg = cfg.agent(kubi_robot::scene::DESK_TOP_Z, limits);
    agent_cfg.time = kubi_robot::agent::TimeMode::Paced;
    agent_cfg.policy = Some(PolicyClient {
        start_in_policy: true,
        ..PolicyClient::new(&a.policy)
    });
    if let Some(d) = a.duration {
        agent_cfg.max_ticks = Some((d * agent_cfg.state_hz).ceil() as u64);
    }
    let hw = sim.hardware(kubi_robot::sim::SimCameraConfig {
        width: a.width,
        height: a.height,
    });
    let q0 = kubi_robot::hardware::Arm::read(&mut sim.arm())?.q;
    let neck0 = kubi_robot::hardware::Neck::read(&mut sim.neck())?;
    let agent = kubi_robot::agent::start(agent_cfg, &link, hw).await?;
    println!(
        "kubi run: simulated robot {:?} in policy mode under {:?} (camera {}×{}). Ctrl-C stops.",
        cfg.robot, a.policy, a.width, a.height
    );
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            _ = tokio::time::sleep(Duration::from_millis(100)) => {
                if agent.finished() { break; }
            }
        }
    }
    let q1 = kubi_robot::hardware::Arm::read(&mut sim.arm())?.q;
    let neck1 = kubi_robot::hardware::Neck::read(&mut sim.neck())?;
    let ur5 = sim.arm_model();
    let tool_moved =
        (ur5.fk_world(&q1).translation.vector - ur5.fk_world(&q0).translation.vector).norm();
    let neck_moved = (neck1.yaw - neck0.yaw).hypot(neck1.pitch - neck0.pitch);
    let s = &agent.stats;
    let get = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
    println!(
        "stopped: {} ticks, {} overruns; policy: {} queries, {} replies, {} errors, {} steps \
         commanded, {} uncovered, {} unreachable arm poses, {} stalls; arm moved {:.3} rad (max joint), \
         tool moved {:.3} m, neck moved {:.3} rad",
        get(&s.ticks),
        get(&s.overruns),
        get(&s.policy_queries),
        get(&s.policy_replies),
        get(&s.policy_errors),
        get(&s.policy_steps),
        get(&s.policy_uncovered),
        get(&s.policy_ik_failures),
        get(&s.policy_stalls),
        q0.iter()
            .zip(q1.iter())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max),
        tool_moved,
        neck_moved,
    );
    if get(&s.policy_errors) > 0
        && let Ok(last) = s.policy_last_error.lock()
    {
        println!("last policy error: {last}");
    }
    agent.stop()?;
    if let Some(server) = server {
        tokio::task::spawn_blocking(move || server.stop()).await?;
    }
    link.close().await?;
    Ok(())
}
