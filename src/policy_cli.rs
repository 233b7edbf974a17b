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
    /// The paper's evaluation on the simulated robot: for each grid position (all 44 by
    /// default), a fresh simulator with the apple there, the robot in policy mode for
    /// `--seconds`, success if the apple then rests on the plate; prints each outcome and the
    /// success rate.
    Eval(EvalArgs),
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

/// The simulated robot under a served policy: what `run` and `eval` share.
#[derive(Debug, Args)]
pub struct RobotPolicyArgs {
    /// The served policy's name.
    #[arg(long)]
    policy: String,
    /// Use the MuJoCo simulated robot (the only backend built so far).
    #[arg(long)]
    sim: bool,
    /// Also serve the policy from this model directory in this process.
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Per-eye camera size; must be the models' image size (default: the size in the
    /// manifest with `--models`, else 320×240, the test models').
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// Robot TOML configuration (name, rates, watchdog, endpoints); see docs/robot.md.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Endpoint of the policy server (repeatable; default: `serve`'s default listener unless
    /// `--models` serves in-process).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    #[command(flatten)]
    robot: RobotPolicyArgs,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Grid position of the apple (0..44; default: the scene's own); the run ends with the
    /// task's success test.
    #[arg(long)]
    position: Option<usize>,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    robot: RobotPolicyArgs,
    /// Grid positions to evaluate, comma-separated (default: all 44).
    #[arg(long, value_delimiter = ',')]
    positions: Vec<usize>,
    /// Seconds of policy control per position.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
}

pub async fn run(cmd: PolicyCommand) -> Result<()> {
    match cmd {
        PolicyCommand::Serve(a) => serve(a).await,
        PolicyCommand::Run(a) => run_policy(a).await,
        PolicyCommand::Eval(a) => eval(a).await,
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

/// Where the robot runs and which policy it asks (shared by `run` and `eval`).
struct Bench {
    /// Set once Ctrl-C is pressed (one listener for the whole command, so a press between
    /// runs is not lost).
    interrupted: std::sync::Arc<std::sync::atomic::AtomicBool>,
    link: Link,
    server: Option<PolicyServer>,
    cfg: kubi_robot::config::RobotConfig,
    policy: String,
    width: u32,
    height: u32,
}

impl Bench {
    async fn open(a: &RobotPolicyArgs) -> Result<Bench> {
        use kubi_robot::config::RobotConfig;
        if !a.sim {
            bail!("only the simulated robot is built so far: pass --sim");
        }
        let (policy, models, config, connect) =
            (&a.policy, a.models.as_ref(), a.config.as_ref(), &a.connect);
        let (width, height) = (a.width, a.height);
        let cfg = match config {
            Some(p) => RobotConfig::from_file(p)?,
            None => RobotConfig::default(),
        };
        let mut link_cfg = cfg.link();
        if !connect.is_empty() {
            link_cfg.connect.extend(connect.iter().cloned());
        } else if models.is_none() {
            link_cfg.connect.push(DEFAULT_SERVE_ENDPOINT.to_owned());
        }
        let link = Link::open(&link_cfg)
            .await
            .context("opening the Zenoh session")?;
        let (server, (width, height)) = match models {
            Some(dir) => {
                let pipeline = Pipeline::load(dir)
                    .with_context(|| format!("loading the models in {}", dir.display()))?;
                let (mw, mh) = pipeline.image_size();
                let size = (width.unwrap_or(mw), height.unwrap_or(mh));
                if size != (mw, mh) {
                    bail!(
                        "the models in {} take {mw}×{mh} images; the camera would give {}×{}",
                        dir.display(),
                        size.0,
                        size.1
                    );
                }
                (
                    Some(PolicyServer::start(&link, policy, pipeline).await?),
                    size,
                )
            }
            None => (None, (width.unwrap_or(320), height.unwrap_or(240))),
        };
        let interrupted = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = interrupted.clone();
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                flag.store(true, Ordering::SeqCst);
            }
        });
        Ok(Bench {
            interrupted,
            link,
            server,
            cfg,
            policy: policy.to_owned(),
            width,
            height,
        })
    }

    /// One run of the simulated robot under the policy, from a fresh simulator (the apple at
    /// grid `position`, or the scene's default), until `duration` or Ctrl-C.
    async fn episode(&self, position: Option<usize>, duration: Option<f64>) -> Result<Episode> {
        use kubi_robot::agent::PolicyClient;
        use kubi_robot::scene;
        let sim = kubi_robot::sim::Sim::load(kubi_protocol::time::now_ns())?;
        if let Some(p) = position {
            let cell = scene::GRID
                .get(p)
                .with_context(|| format!("grid position {p} (there are {})", scene::GRID.len()))?;
            sim.world().set_apple(cell.apple_centre());
        }
        let apple0 = sim.world().apple_position();
        let limits = scene::task_limits()?;
        let mut agent_cfg = self.cfg.agent(scene::DESK_TOP_Z, limits);
        agent_cfg.time = kubi_robot::agent::TimeMode::Paced;
        agent_cfg.policy = Some(PolicyClient {
            start_in_policy: true,
            ..PolicyClient::new(&self.policy)
        });
        if let Some(d) = duration {
            agent_cfg.max_ticks = Some((d * agent_cfg.state_hz).ceil() as u64);
        }
        let hw = sim.hardware(kubi_robot::sim::SimCameraConfig {
            width: self.width,
            height: self.height,
        });
        let q0 = kubi_robot::hardware::Arm::read(&mut sim.arm())?.q;
        let neck0 = kubi_robot::hardware::Neck::read(&mut sim.neck())?;
        let agent = kubi_robot::agent::start(agent_cfg, &self.link, hw).await?;
        while !agent.finished() && !self.interrupted.load(Ordering::SeqCst) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let interrupted = self.interrupted.load(Ordering::SeqCst);
        let q1 = kubi_robot::hardware::Arm::read(&mut sim.arm())?.q;
        let neck1 = kubi_robot::hardware::Neck::read(&mut sim.neck())?;
        let ur5 = sim.arm_model();
        let check = {
            let world = sim.world();
            scene::plate_check(&world.apple_position(), &world.plate_position())
        };
        let s = &agent.stats;
        let get = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
        let summary = format!(
            "{} ticks, {} overruns; policy: {} queries, {} replies, {} errors, {} steps \
             commanded, {} uncovered, {} unreachable arm poses, {} stalls; arm moved {:.3} rad \
             (max joint), tool moved {:.3} m, neck moved {:.3} rad",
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
            (ur5.fk_world(&q1).translation.vector - ur5.fk_world(&q0).translation.vector).norm(),
            (neck1.yaw - neck0.yaw).hypot(neck1.pitch - neck0.pitch),
        );
        let last_error = if get(&s.policy_errors) > 0 {
            s.policy_last_error.lock().ok().map(|e| e.clone())
        } else {
            None
        };
        agent.stop()?;
        Ok(Episode {
            apple_start: [apple0.x, apple0.y],
            check,
            summary,
            last_error,
            interrupted,
        })
    }

    async fn close(self) -> Result<()> {
        if let Some(server) = self.server {
            tokio::task::spawn_blocking(move || server.stop()).await?;
        }
        self.link.close().await?;
        Ok(())
    }
}

/// What one policy run did.
struct Episode {
    apple_start: [f64; 2],
    check: kubi_robot::scene::PlateCheck,
    summary: String,
    last_error: Option<String>,
    interrupted: bool,
}

impl Episode {
    fn outcome(&self) -> String {
        format!(
            "{}; started at {:.3}, {:.3}",
            self.check, self.apple_start[0], self.apple_start[1]
        )
    }
}

/// A run length: finite and positive.
fn check_seconds(what: &str, s: f64) -> Result<()> {
    if !(s.is_finite() && s > 0.0) {
        bail!("{what} must be a positive number of seconds, got {s}");
    }
    Ok(())
}

async fn run_policy(a: RunArgs) -> Result<()> {
    if let Some(d) = a.duration {
        check_seconds("--duration", d)?;
    }
    let bench = Bench::open(&a.robot).await?;
    println!(
        "kubi run: simulated robot {:?} in policy mode under {:?} (camera {}×{}). Ctrl-C stops.",
        bench.cfg.robot, bench.policy, bench.width, bench.height
    );
    let ep = bench.episode(a.position, a.duration).await?;
    println!("stopped: {}", ep.summary);
    if let Some(last) = &ep.last_error {
        println!("last policy error: {last}");
    }
    println!("outcome: {}", ep.outcome());
    bench.close().await
}

async fn eval(a: EvalArgs) -> Result<()> {
    check_seconds("--seconds", a.seconds)?;
    let positions: Vec<usize> = if a.positions.is_empty() {
        (0..kubi_robot::scene::GRID.len()).collect()
    } else {
        a.positions.clone()
    };
    if let Some(bad) = positions
        .iter()
        .find(|&&p| p >= kubi_robot::scene::GRID.len())
    {
        bail!(
            "--positions: {bad} is not a grid position (0..{})",
            kubi_robot::scene::GRID.len()
        );
    }
    let bench = Bench::open(&a.robot).await?;
    println!(
        "kubi eval: policy {:?} on the simulated robot, {} grid positions, {} s each (camera {}×{})",
        bench.policy,
        positions.len(),
        a.seconds,
        bench.width,
        bench.height
    );
    let mut successes = 0;
    let mut done = 0;
    for &p in &positions {
        if bench.interrupted.load(Ordering::SeqCst) {
            println!("interrupted before grid {p}");
            break;
        }
        let ep = match bench.episode(Some(p), Some(a.seconds)).await {
            Ok(ep) => ep,
            Err(e) => {
                // Counted as a failure; the other positions still run.
                done += 1;
                println!("grid {p:2}: failure — the run stopped with an error: {e:#}");
                continue;
            }
        };
        if ep.interrupted {
            println!("interrupted at grid {p}");
            break;
        }
        done += 1;
        successes += usize::from(ep.check.on_plate);
        println!(
            "grid {p:2}: {} — {}",
            if ep.check.on_plate {
                "success"
            } else {
                "failure"
            },
            ep.outcome()
        );
        println!("         {}", ep.summary);
        if let Some(last) = &ep.last_error {
            println!("         last policy error: {last}");
        }
    }
    println!(
        "success rate: {successes}/{done} ({:.0}%)",
        100.0 * successes as f64 / done.max(1) as f64
    );
    bench.close().await
}
