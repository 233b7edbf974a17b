//! The policy commands: `serve` (the inference server, `kubi_models::server`), `run` (the
//! simulated robot acting on its own under a served policy: the agent in policy mode) and `eval`
//! (the paper's grid evaluation: per position a fresh simulator, the robot in policy mode for a
//! fixed time, success if the apple then rests on the plate).
//!
//! `run` and `eval` here are **real time** against the server over Zenoh (the deployed mode).

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use kubi_link::{Link, LinkConfig, SessionMode};
use kubi_models::server::PolicyServer;
use kubi_models::{Pipeline, PipelineOptions, Variant};
use kubi_robot::agent::{AgentCounters, PolicyClient, TimeMode};
use kubi_robot::config::RobotConfig;
use kubi_robot::sim::{Motion, SimRobot, SimSetup};
use kubi_robot_model::scene::{self, PlateCheck};

use crate::Stop;

/// Where `serve` listens by default (the robot agent's default is 7447).
pub const DEFAULT_SERVE_ENDPOINT: &str = "tcp/127.0.0.1:7448";

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Directory with `manifest.json` and the ONNX graphs (e.g. models/testdata/neck).
    #[arg(long, value_name = "DIR")]
    pub models: PathBuf,
    /// Policy name (`[a-z0-9_-]`, ≤ 64); default: the directory's name.
    #[arg(long)]
    pub name: Option<String>,
    /// Endpoint to connect to (repeatable), e.g. the robot's `tcp/10.0.0.2:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_value = DEFAULT_SERVE_ENDPOINT)]
    pub listen: Vec<String>,
    /// Talk only through a Zenoh router (the `--connect` endpoints).
    #[arg(long)]
    pub client: bool,
    /// ONNX Runtime intra-op threads per graph (default: ONNX Runtime's).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Most observations run through the models together: requests from several robots
    /// that are waiting when the models become free share one run (1: no batching).
    #[arg(long, default_value_t = kubi_models::server::ServerOptions::default().max_batch)]
    pub max_batch: usize,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
}

/// The simulated robot under a served policy: what `run` and `eval` share.
#[derive(Debug, Clone, Args)]
pub struct RobotPolicyArgs {
    /// The served policy's name.
    #[arg(long)]
    pub policy: String,
    /// Use the MuJoCo simulated robot (the only backend built so far).
    #[arg(long)]
    pub sim: bool,
    /// Also serve the policy from this model directory in this process.
    #[arg(long, value_name = "DIR", conflicts_with = "oracle")]
    pub models: Option<PathBuf>,
    /// Serve the oracle policy in this process instead of a model: the scripted expert's own
    /// actions as chunks, from the simulator's ground truth (separates execution from learning;
    /// not a learned policy).
    #[arg(long)]
    pub oracle: bool,
    /// Per-eye camera size; must be the models' image size (default: the size in the
    /// manifest with `--models`, else 320×240, the test models').
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    /// Robot TOML configuration (name, rates, watchdog, endpoints); see docs/robot.md.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Endpoint of the policy server (repeatable; default: `serve`'s default listener unless
    /// `--models` serves in-process).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub robot: RobotPolicyArgs,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Grid position of the apple (0..44; default: the scene's own); the run ends with the
    /// task's success test.
    #[arg(long)]
    pub position: Option<usize>,
}

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub robot: RobotPolicyArgs,
    /// Grid positions to evaluate, comma-separated (default: all 44).
    #[arg(long, value_delimiter = ',')]
    pub positions: Vec<usize>,
    /// Seconds of policy control per position.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
}

fn default_name(dir: &std::path::Path) -> String {
    dir.canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().to_lowercase()))
        .unwrap_or_else(|| "act".to_owned())
}

/// The server is up: what the CLI announces.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeReady {
    pub name: String,
    pub variant: Variant,
    pub image_size: (u32, u32),
    pub max_batch: usize,
    pub locators: Vec<String>,
    /// The queryable's key expression.
    pub key: String,
}

/// What the server did before it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeReport {
    pub served: u64,
    pub batches: u64,
    pub max_batch_seen: u64,
    /// Mean inference time per run of the models, µs.
    pub mean_inference_us: u64,
    pub errors: u64,
    /// Malformed payloads refused.
    pub refused: u64,
}

/// Serve the policy until `stop` is set or the duration passes.
pub async fn serve(
    a: &ServeArgs,
    stop: &Stop,
    on_ready: impl FnOnce(&ServeReady),
) -> Result<ServeReport> {
    if a.max_batch == 0 {
        bail!("--max-batch must be at least 1");
    }
    if let Some(d) = a.duration {
        crate::check_seconds("--duration", d)?;
    }
    let name = a.name.clone().unwrap_or_else(|| default_name(&a.models));
    let pipeline = Pipeline::load_with(
        &a.models,
        &PipelineOptions {
            intra_threads: a.threads,
            ..Default::default()
        },
    )
    .with_context(|| format!("loading the models in {}", a.models.display()))?;
    let image_size = pipeline.image_size();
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
    let server = PolicyServer::start_with(
        &link,
        &name,
        pipeline,
        kubi_models::server::ServerOptions {
            max_batch: a.max_batch,
        },
    )
    .await?;
    on_ready(&ServeReady {
        name,
        variant,
        image_size,
        max_batch: a.max_batch,
        locators: link.locators().await,
        key: server.keys().query().to_string(),
    });
    let deadline = a
        .duration
        .map(|d| tokio::time::Instant::now() + Duration::from_secs_f64(d));
    while !stop.is_set() && deadline.is_none_or(|d| tokio::time::Instant::now() < d) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let stats = server.stats().clone();
    let refused = server.link_stats().drops.total();
    tokio::task::spawn_blocking(move || server.stop()).await?;
    let served = stats.served();
    link.close().await?;
    Ok(ServeReport {
        served,
        batches: stats.batches.load(Ordering::Relaxed),
        max_batch_seen: stats.max_batch_seen.load(Ordering::Relaxed),
        mean_inference_us: stats
            .inference_us_total
            .load(Ordering::Relaxed)
            .checked_div(served)
            .unwrap_or(0),
        errors: stats.errors(),
        refused,
    })
}

/// Where the robot runs and which policy it asks (shared by `run` and `eval`).
#[derive(Debug)]
pub struct Bench {
    stop: Stop,
    link: Link,
    served: InProcess,
    /// The robot's configuration (name, rates, watchdog, endpoints; `width`/`height` are the
    /// camera size the runs use).
    pub config: RobotConfig,
    /// The served policy's name.
    pub policy: String,
}

/// What this process serves itself, if anything.
#[derive(Debug)]
enum InProcess {
    /// A server elsewhere (`kubi serve`).
    Nothing,
    Models(PolicyServer),
    Oracle(crate::oracle::OracleServer),
}

/// What one policy run did.
#[derive(Debug, Clone)]
pub struct PolicyRun {
    /// Where the apple started (world, its centre).
    pub apple_start: [f64; 3],
    /// The task's success test at the end.
    pub check: PlateCheck,
    pub motion: Motion,
    /// The agent's counters at the end (ticks, overruns, policy queries, replies, errors, …).
    pub counters: AgentCounters,
    /// Why the last failed policy query failed, if one did.
    pub last_error: Option<String>,
    /// Stopped early by the caller's [`Stop`].
    pub interrupted: bool,
}

impl Bench {
    /// Open the robot's Zenoh session (and, with `--models`, serve the policy in this process).
    /// `stop` ends a run early.
    pub async fn open(a: &RobotPolicyArgs, stop: &Stop) -> Result<Bench> {
        if !a.sim {
            bail!("only the simulated robot is built so far: pass --sim");
        }
        let mut config = match &a.config {
            Some(p) => RobotConfig::from_file(p)?,
            None => RobotConfig::default(),
        };
        let mut link_cfg = config.link();
        if !a.connect.is_empty() {
            link_cfg.connect.extend(a.connect.iter().cloned());
        } else if a.models.is_none() && !a.oracle {
            link_cfg.connect.push(DEFAULT_SERVE_ENDPOINT.to_owned());
        }
        let link = Link::open(&link_cfg)
            .await
            .context("opening the Zenoh session")?;
        let (served, (width, height)) = match &a.models {
            Some(dir) => {
                let pipeline = Pipeline::load(dir)
                    .with_context(|| format!("loading the models in {}", dir.display()))?;
                let (mw, mh) = pipeline.image_size();
                let size = (a.width.unwrap_or(mw), a.height.unwrap_or(mh));
                if size != (mw, mh) {
                    bail!(
                        "the models in {} take {mw}×{mh} images; the camera would give {}×{}",
                        dir.display(),
                        size.0,
                        size.1
                    );
                }
                (
                    InProcess::Models(PolicyServer::start(&link, &a.policy, pipeline).await?),
                    size,
                )
            }
            None => {
                let size = (a.width.unwrap_or(320), a.height.unwrap_or(240));
                if a.oracle {
                    let oracle = crate::oracle::OracleServer::start(
                        &link,
                        &a.policy,
                        kubi_operator::expert::ExpertConfig::default(),
                        config.model,
                    )
                    .await?;
                    (InProcess::Oracle(oracle), size)
                } else {
                    (InProcess::Nothing, size)
                }
            }
        };
        config.width = width;
        config.height = height;
        Ok(Bench {
            stop: stop.clone(),
            link,
            served,
            config,
            policy: a.policy.clone(),
        })
    }

    /// Whether the caller asked to stop.
    pub fn stopped(&self) -> bool {
        self.stop.is_set()
    }

    /// One run of the simulated robot under the policy, from a fresh simulator (the apple at
    /// grid `position`, or the scene's default), until `duration` or the stop flag.
    pub async fn episode(
        &self,
        position: Option<usize>,
        duration: Option<f64>,
    ) -> Result<PolicyRun> {
        let mut setup = SimSetup::desk(&self.config)?;
        if let Some(p) = position {
            setup = setup.with_grid_position(p)?;
        }
        setup.agent.time = TimeMode::Paced;
        setup.agent.policy = Some(PolicyClient {
            start_in_policy: true,
            ..PolicyClient::new(&self.policy)
        });
        if let Some(d) = duration {
            setup = setup.for_seconds(d);
        }
        let robot = SimRobot::start_with(&self.link, setup, |sim| {
            if let InProcess::Oracle(o) = &self.served {
                o.begin_episode(sim);
            }
        })
        .await?;
        while !robot.finished() && !self.stop.is_set() {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let interrupted = self.stop.is_set();
        let motion = robot.motion()?;
        let check = robot.plate_check();
        let apple0 = robot.apple_start();
        let stats = robot.stats().clone();
        robot.stop()?;
        if let InProcess::Oracle(o) = &self.served {
            o.end_episode();
        }
        Ok(PolicyRun {
            apple_start: [apple0.x, apple0.y, apple0.z],
            check,
            motion,
            counters: stats.snapshot(),
            last_error: stats.last_policy_error(),
            interrupted,
        })
    }

    /// Stop the in-process server, if any, and close the session.
    pub async fn close(self) -> Result<()> {
        match self.served {
            InProcess::Models(server) => {
                tokio::task::spawn_blocking(move || server.stop()).await?;
            }
            InProcess::Oracle(oracle) => oracle.stop(),
            InProcess::Nothing => {}
        }
        self.link.close().await?;
        Ok(())
    }
}

/// `kubi run`: one policy run.
pub async fn run(a: &RunArgs, stop: &Stop, on_start: impl FnOnce(&Bench)) -> Result<PolicyRun> {
    if let Some(d) = a.duration {
        crate::check_seconds("--duration", d)?;
    }
    let bench = Bench::open(&a.robot, stop).await?;
    on_start(&bench);
    let ep = bench.episode(a.position, a.duration).await;
    bench.close().await?;
    ep
}

/// One grid position of an evaluation.
#[derive(Debug, Clone)]
pub struct EvalTrial {
    pub position: usize,
    /// The run, or why it stopped with an error (counted as a failure).
    pub run: Result<PolicyRun, String>,
}

impl EvalTrial {
    pub fn success(&self) -> bool {
        self.run.as_ref().is_ok_and(|r| r.check.on_plate)
    }
}

/// What an evaluation did.
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub policy: String,
    pub seconds: f64,
    /// The positions run, in order (an interrupted run is not listed).
    pub trials: Vec<EvalTrial>,
    /// The position at which the caller stopped it, if it did.
    pub interrupted_at: Option<usize>,
}

impl EvalReport {
    pub fn successes(&self) -> usize {
        self.trials.iter().filter(|t| t.success()).count()
    }
}

/// The grid positions `eval` runs for these arguments (all 44 by default).
pub fn eval_positions(a: &EvalArgs) -> Result<Vec<usize>> {
    let positions: Vec<usize> = if a.positions.is_empty() {
        (0..scene::GRID.len()).collect()
    } else {
        a.positions.clone()
    };
    if let Some(bad) = positions.iter().find(|&&p| p >= scene::GRID.len()) {
        bail!(
            "--positions: {bad} is not a grid position (0..{})",
            scene::GRID.len()
        );
    }
    Ok(positions)
}

/// `kubi eval`: each position from a fresh simulator; `on_trial` sees each as it ends. A run
/// that fails with an error counts as a failure and the others still run.
pub async fn eval(
    a: &EvalArgs,
    stop: &Stop,
    on_start: impl FnOnce(&Bench, &[usize]),
    on_trial: &mut (dyn FnMut(&EvalTrial) + Send),
) -> Result<EvalReport> {
    crate::check_seconds("--seconds", a.seconds)?;
    let positions = eval_positions(a)?;
    let bench = Bench::open(&a.robot, stop).await?;
    on_start(&bench, &positions);
    let mut report = EvalReport {
        policy: bench.policy.clone(),
        seconds: a.seconds,
        trials: Vec::with_capacity(positions.len()),
        interrupted_at: None,
    };
    for &p in &positions {
        if bench.stopped() {
            report.interrupted_at = Some(p);
            break;
        }
        let run = match bench.episode(Some(p), Some(a.seconds)).await {
            Ok(r) if r.interrupted => {
                report.interrupted_at = Some(p);
                break;
            }
            Ok(r) => Ok(r),
            Err(e) => Err(format!("{e:#}")),
        };
        let trial = EvalTrial { position: p, run };
        on_trial(&trial);
        report.trials.push(trial);
    }
    bench.close().await?;
    Ok(report)
}
