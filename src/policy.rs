//! The policy commands: `serve` (the inference server, `kubi_models::server`) and `run` (the
//! simulated robot acting on its own under a served policy: the agent in policy mode), and the
//! [`Bench`] that `run` and `eval` (`crate::eval`, the paper's protocol) share: a Zenoh session,
//! what this process serves (models, the oracle, or nothing), and one simulated robot per
//! episode, in real time (the deployed mode) or lock-stepped (the deterministic mode). With
//! [`EpisodeSpec::replies`] the in-process model server's answers to the episode's
//! observations are kept ([`ServedReply`], through `kubi_models::server::AnswerHook`) and
//! handed back with it, for `kubi eval`'s gaze log.
//!
//! Must not: decide an episode's class (that is `crate::eval::classify`'s, on the trace an
//! episode returns) or print.

use kubi_robot::executor::ensemble::Blend;
use kubi_robot::executor::smoothness::Smoothness;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use kubi_link::{Delivery, Link, LinkConfig, SessionMode, Subscriber};
use kubi_models::server::PolicyServer;
use kubi_models::{Pipeline, PipelineOptions, Variant};
use kubi_protocol::messages::{NeckPose, Observation, PolicyOutput, RobotState};
use kubi_robot::agent::{AgentCounters, PolicyClient, TimeMode};
use kubi_robot::config::RobotConfig;
use kubi_robot::sim::{Motion, SimRobot, SimSetup, TraceSample};
use kubi_robot_model::scene::PlateCheck;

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
    #[command(flatten)]
    pub inject: InjectArgs,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
}

/// **Latency injection, for tests, benches and evaluation only — never a robot's server**
/// (`kubi serve`, `kubi eval --mode deployed`): the served policy holds each reply back after
/// its answer is ready, as a WAN link would (`kubi_models::server::InjectedLatency`; logged as a
/// warning at start).
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct InjectArgs {
    /// LATENCY INJECTION, for tests, benches and evaluation only (never a robot's server):
    /// hold each reply back this many milliseconds after its answer is ready (0: none).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub inject_latency_ms: f64,
    /// And a further 0..MS per reply, uniform, from `--latency-seed` and the observation's
    /// step (replies then overtake each other).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    pub inject_jitter_ms: f64,
    /// The seed of `--inject-jitter-ms`.
    #[arg(long, default_value_t = 0)]
    pub latency_seed: u64,
}

impl InjectArgs {
    /// The injection these flags ask for (`None`: none); negative, non-finite or over a minute
    /// is an error.
    pub fn latency(&self) -> Result<Option<kubi_models::server::InjectedLatency>> {
        kubi_models::server::InjectedLatency::from_ms(
            self.inject_latency_ms,
            self.inject_jitter_ms,
            self.latency_seed,
        )
        .map_err(|e| anyhow::anyhow!("--inject-latency-ms/--inject-jitter-ms: {e}"))
    }

    /// Latency and jitter, ms, as trial lines record them (`None` when both are 0).
    pub fn recorded(&self) -> Option<[f64; 2]> {
        (self.inject_latency_ms > 0.0 || self.inject_jitter_ms > 0.0)
            .then_some([self.inject_latency_ms, self.inject_jitter_ms])
    }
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
    /// Diagnosis, not a learned policy: with `--models`, the models give the arm chunk and the
    /// gaze but the neck chunk is the scripted expert's (the oracle's), to tell ACT's and the
    /// gaze nets' failures from the neck net's. Simulator only; one server per job.
    #[arg(long, requires = "models")]
    pub oracle_neck: bool,
    /// Most arm chunks the robot's temporal ensemble averages per step: 50 (every chunk that
    /// covers the step, ACT's own) by default; the paper's 10 froze a learned ACT at rest
    /// (docs/experiment.md, session 7).
    #[arg(long, default_value_t = kubi_robot::executor::ARM_WINDOW, value_parser = parse_window)]
    pub arm_window: usize,
    /// How overlapping chunks combine, arm and neck: `ensemble` (the paper's temporal
    /// ensemble), `lerobot-merge` (LeRobot async inference's `weighted_average`, 0.3 queued /
    /// 0.7 new, with kubi's ask-ahead), `lerobot` (that merge with LeRobot's client's send
    /// trigger: one observation out when half a chunk or less is queued) or `sync`
    /// (synchronous execution: one chunk at a time, its first 10 entries from the step it
    /// arrives, the robot holding while the next query is out). All but `ensemble` are issue
    /// #13's comparisons, not recommendations.
    #[arg(long, default_value = "ensemble", value_parser = parse_blend)]
    pub blend: Blend,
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
    /// Where the robot's session listens (repeatable), in place of the config's `[link]
    /// listen` (robot.toml's default: `tcp/127.0.0.1:7447`); `tcp/127.0.0.1:0` takes a port of
    /// the system's choosing, beside a robot or an evaluation already running.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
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

/// `--blend`: a [`Blend::name`].
fn parse_blend(s: &str) -> Result<Blend, String> {
    Blend::from_name(s)
        .ok_or_else(|| format!("{s:?}: `ensemble`, `lerobot-merge`, `lerobot` or `sync`"))
}

/// `--arm-window`: 1 ..= the arm chunk's 50 entries.
fn parse_window(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("{e}"))?;
    if (1..=kubi_models::manifest::ARM_CHUNK).contains(&n) {
        Ok(n)
    } else {
        Err(format!(
            "must be 1..={} (the arm chunk's length)",
            kubi_models::manifest::ARM_CHUNK
        ))
    }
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
    let inject = a.inject.latency()?;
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
        ..LinkConfig::default()
    })
    .await
    .context("opening the Zenoh session")?;
    let server = PolicyServer::start_with(
        &link,
        &name,
        pipeline,
        kubi_models::server::ServerOptions {
            max_batch: a.max_batch,
            inject,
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

/// How a policy run keeps time (`kubi eval --mode`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Lock-stepped simulation: the control loop waits for each camera exposure and for the
    /// reply to each observation (`PolicyClient::wait_for_replies`), the sim clock starts at a
    /// fixed time; the same placement and the same models give the same run, bit for bit,
    /// however fast the machine is.
    Deterministic,
    /// Real time, as deployed: the loop paced to the wall clock, replies asynchronous (the
    /// executor asks ahead, several queries in flight when needed, and holds only when no chunk
    /// covers the step or the server is gone), so outcomes depend on speed.
    Deployed,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Deterministic => "deterministic",
            Mode::Deployed => "deployed",
        }
    }
}

/// The sim clock's start in the deterministic mode (2026-01-01T00:00:00Z, ns): a fixed value,
/// so that stamps, and everything computed from them, repeat.
pub const DETERMINISTIC_START_NS: u64 = 1_767_225_600_000_000_000;

/// The longest wait for one reply in the deterministic mode (the deployed mode keeps the
/// agent's 2 s).
pub const DETERMINISTIC_QUERY_TIMEOUT: Duration = Duration::from_secs(30);

/// How a [`Bench`] runs its episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BenchOptions {
    /// Episodes at once, each its own simulated robot (robot name `<robot>-<job>` when more
    /// than one, so their key spaces do not mix).
    pub jobs: usize,
    pub mode: Mode,
    /// With `--models` in the deterministic mode: one shared model server answering one
    /// observation at a time (`max_batch` 1: a batched answer differs by float rounding)
    /// rather than one server and pipeline per job (policy name `<policy>-<job>`). Both give
    /// the same answers; per job is the default (no slower with small models, and heavy ones
    /// run side by side; docs/evaluation.md), shared saves the memory of the extra pipelines.
    pub shared_server: bool,
    /// **Latency injection, for evaluation only** (`kubi eval --reply-delay-steps`): every
    /// reply is filed this many camera frames after its observation
    /// (`PolicyClient::reply_delay_steps`). 0: at once, the real behaviour.
    pub reply_delay_steps: u32,
    /// **Latency injection, for evaluation only** (`kubi eval --inject-latency-ms`): the
    /// policy served in this process holds each reply back (deployed mode).
    pub inject: Option<kubi_models::server::InjectedLatency>,
}

impl Default for BenchOptions {
    /// One episode at a time, in real time: `kubi run`.
    fn default() -> Self {
        BenchOptions {
            jobs: 1,
            mode: Mode::Deployed,
            shared_server: false,
            reply_delay_steps: 0,
            inject: None,
        }
    }
}

/// Where the robot runs and which policy it asks (shared by `run` and `eval`).
#[derive(Debug)]
pub struct Bench {
    stop: Stop,
    link: Link,
    /// One shared server (or nothing), or one per job.
    served: Vec<InProcess>,
    /// Per job, where its server's answers are kept during an episode that asks
    /// ([`EpisodeSpec::replies`]); empty where they cannot be ([`Bench::logs_replies`]).
    replies: Vec<ReplyLog>,
    options: BenchOptions,
    /// The robot's configuration (name, rates, watchdog, endpoints; `width`/`height` are the
    /// camera size the runs use).
    pub config: RobotConfig,
    /// The served policy's name.
    pub policy: String,
    /// The robot's arm ensemble window (`--arm-window`).
    pub arm_window: usize,
    /// How the robot combines overlapping chunks (`--blend`).
    pub blend: Blend,
}

/// One answer of an in-process model server, as its [`kubi_models::server::AnswerHook`] saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServedReply {
    /// The observation's step (its camera frame's index).
    pub step: u64,
    /// The frame's capture stamp (the sim's clock: its start + sim time), ns.
    pub frame_stamp_ns: u64,
    /// The neck at the exposure (`obs.frame.neck`).
    pub neck: NeckPose,
    /// The served image's size per eye.
    pub width: u32,
    pub height: u32,
    /// The predicted gaze, `[xl, yl, xr, yr]` px in the served image (`PolicyOutput::gaze`).
    pub gaze: [f32; 4],
}

/// One job's answers, kept while `on` (an episode asked for them).
#[derive(Debug, Default)]
struct Replies {
    on: bool,
    kept: Vec<ServedReply>,
}

type ReplyLog = Arc<Mutex<Replies>>;

fn lock(log: &ReplyLog) -> std::sync::MutexGuard<'_, Replies> {
    log.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A hook that appends each answer to `log` while it is on.
fn reply_logger(log: &ReplyLog) -> kubi_models::server::AnswerHook {
    let log = log.clone();
    Arc::new(move |obs: &Observation, out: &PolicyOutput| {
        let mut log = lock(&log);
        if log.on {
            log.kept.push(ServedReply {
                step: obs.step,
                frame_stamp_ns: obs.frame_stamp_ns,
                neck: obs.frame.neck,
                width: obs.frame.width,
                height: obs.frame.height,
                gaze: out.gaze,
            });
        }
    })
}

/// What this process serves itself, if anything.
#[derive(Debug)]
enum InProcess {
    /// A server elsewhere (`kubi serve`).
    Nothing,
    Models(PolicyServer),
    Oracle(crate::oracle::OracleServer),
}

/// One episode to run: where the apple starts, for how long, and whether to keep the ground
/// truth an evaluation classifies from.
#[derive(Debug, Clone, Default)]
pub struct EpisodeSpec {
    /// The apple's centre (world); `None`: at `position`'s cell centre, or the scene's own.
    pub apple: Option<[f64; 3]>,
    /// Grid position (0..44), used when `apple` is `None`.
    pub position: Option<usize>,
    /// Seconds of (simulated) time; `None`: until stopped.
    pub duration: Option<f64>,
    /// Keep the sim's ground-truth trace ([`PolicyRun::trace`]) and read the robot's state at
    /// its last tick ([`PolicyRun::end_state`]).
    pub trace: bool,
    /// Keep the in-process model server's answers to this episode's observations
    /// ([`PolicyRun::replies`]), where the bench can ([`Bench::logs_replies`]).
    pub replies: bool,
    /// Record the episode into this MCAP file, as `kubi record` writes a teleoperated one
    /// (the robot's stereo frames, state, mode and `/tf`; Foxglove opens it), closed with the
    /// plate check's outcome ([`PolicyRun::recording`]). Policy replies are not in it.
    pub record: Option<(PathBuf, kubi_protocol::messages::EpisodeInfo)>,
}

/// The robot's state at its last tick, as it published it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EndState {
    pub mode: kubi_protocol::messages::Mode,
    /// `kubi_protocol::messages::faults` bits.
    pub faults: u32,
    /// The safety layer's running totals (refusals, clamps, holds) at that tick.
    pub safety: kubi_protocol::messages::SafetyCounters,
}

impl EndState {
    /// The safety layer was holding: out of policy mode, e-stop latched, the watchdog's hold,
    /// a hardware fault, or the policy stalled.
    pub fn holding(&self) -> bool {
        use kubi_protocol::messages::faults;
        self.mode != kubi_protocol::messages::Mode::Policy
            || self.faults
                & (faults::ESTOP_LATCHED
                    | faults::WATCHDOG_HOLD
                    | faults::HARDWARE
                    | faults::POLICY_STALLED)
                != 0
    }
}

/// What one policy run did.
#[derive(Debug, Clone)]
pub struct PolicyRun {
    /// Which robot (key space) ran it.
    pub robot: String,
    /// Where the apple started (world, its centre).
    pub apple_start: [f64; 3],
    /// The plate's centre (world; the plate body's origin, on the desk top).
    pub plate: [f64; 3],
    /// The task's success test at the end.
    pub check: PlateCheck,
    pub motion: Motion,
    /// The agent's counters at the end (ticks, overruns, policy queries, replies, errors, …).
    pub counters: AgentCounters,
    /// Policy mode's target steps at chunk switches and setpoint jerk, at the end.
    pub smoothness: Smoothness,
    /// Why the last failed policy query failed, if one did.
    pub last_error: Option<String>,
    /// Stopped early by the caller's [`Stop`].
    pub interrupted: bool,
    /// The sim's ground truth after every control tick (only with [`EpisodeSpec::trace`]).
    pub trace: Vec<TraceSample>,
    /// The state the robot published at its last tick (only with [`EpisodeSpec::trace`];
    /// `None` if it did not arrive within a second).
    pub end_state: Option<EndState>,
    /// Wall-clock seconds from the simulator's start to the robot's stop.
    pub wall_s: f64,
    /// The sim clock's start (ns): a frame's stamp minus this is its time in
    /// [`PolicyRun::trace`].
    pub sim_start_ns: u64,
    /// The in-process model server's answers to this episode's observations, in the order
    /// answered (only with [`EpisodeSpec::replies`], where [`Bench::logs_replies`]).
    pub replies: Option<Vec<ServedReply>>,
    /// The closed recording (only with [`EpisodeSpec::record`]).
    pub recording: Option<kubi_record::EpisodeSummary>,
}

impl Bench {
    /// Open the robot's Zenoh session (and, with `--models` or `--oracle`, serve the policy in
    /// this process), for `kubi run`: one episode at a time, in real time. `stop` ends a run
    /// early.
    pub async fn open(a: &RobotPolicyArgs, stop: &Stop) -> Result<Bench> {
        Self::open_with(a, stop, BenchOptions::default()).await
    }

    /// [`Bench::open`] for `options.jobs` episodes at once in `options.mode`.
    pub async fn open_with(
        a: &RobotPolicyArgs,
        stop: &Stop,
        options: BenchOptions,
    ) -> Result<Bench> {
        if !a.sim {
            bail!("only the simulated robot is built so far: pass --sim");
        }
        if options.jobs == 0 {
            bail!("--jobs must be at least 1");
        }
        let mut config = match &a.config {
            Some(p) => RobotConfig::from_file(p)?,
            None => RobotConfig::default(),
        };
        let mut link_cfg = config.link();
        if !a.listen.is_empty() {
            link_cfg.listen.clone_from(&a.listen);
        }
        if !a.connect.is_empty() {
            link_cfg.connect.extend(a.connect.iter().cloned());
        } else if a.models.is_none() && !a.oracle {
            link_cfg.connect.push(DEFAULT_SERVE_ENDPOINT.to_owned());
        }
        let link = Link::open(&link_cfg)
            .await
            .context("opening the Zenoh session")?;
        let jobs = options.jobs;
        let mut served = Vec::new();
        let mut replies = Vec::new();
        let (width, height) = match &a.models {
            Some(dir) => {
                // The expert of `--oracle-neck` answers from its own job's simulator.
                let per_job = a.oracle_neck
                    || (!options.shared_server && options.mode == Mode::Deterministic);
                // A server answering several jobs cannot tell whose an observation is.
                if (per_job || jobs == 1) && !a.oracle_neck {
                    replies = (0..jobs).map(|_| ReplyLog::default()).collect();
                }
                let max_batch = match options.mode {
                    Mode::Deterministic => 1,
                    Mode::Deployed => kubi_models::server::ServerOptions::default().max_batch,
                };
                let mut size = None;
                for k in 0..if per_job { jobs } else { 1 } {
                    let pipeline = Pipeline::load_with(
                        dir,
                        &PipelineOptions {
                            // Deterministic runs side by side share the cores: ONNX
                            // Runtime's default (a thread per core) on a busy machine was 2-3×
                            // slower (docs/evaluation.md). Deployed: as `kubi serve` runs.
                            intra_threads: (options.mode == Mode::Deterministic && jobs > 1)
                                .then(|| (cores() / jobs).max(1)),
                            ..Default::default()
                        },
                    )
                    .with_context(|| format!("loading the models in {}", dir.display()))?;
                    let (mw, mh) = pipeline.image_size();
                    let want = (a.width.unwrap_or(mw), a.height.unwrap_or(mh));
                    if want != (mw, mh) {
                        bail!(
                            "the models in {} take {mw}×{mh} images; the camera would give {}×{}",
                            dir.display(),
                            want.0,
                            want.1
                        );
                    }
                    size = Some(want);
                    let name = if per_job {
                        job_name(&a.policy, jobs, k)
                    } else {
                        a.policy.clone()
                    };
                    served.push(if a.oracle_neck {
                        InProcess::Oracle(
                            crate::oracle::OracleServer::start_with(
                                &link,
                                &name,
                                kubi_operator::expert::ExpertConfig::default(),
                                config.model,
                                Some(pipeline),
                            )
                            .await?,
                        )
                    } else {
                        InProcess::Models(
                            PolicyServer::start_observed(
                                &link,
                                &name,
                                pipeline,
                                kubi_models::server::ServerOptions {
                                    max_batch,
                                    inject: options.inject,
                                },
                                replies.get(k).map(reply_logger),
                            )
                            .await?,
                        )
                    });
                }
                size.unwrap_or((320, 240))
            }
            None => {
                if a.oracle {
                    // One oracle per job: each answers from its own episode's simulator.
                    for k in 0..jobs {
                        served.push(InProcess::Oracle(
                            crate::oracle::OracleServer::start(
                                &link,
                                &job_name(&a.policy, jobs, k),
                                kubi_operator::expert::ExpertConfig::default(),
                                config.model,
                            )
                            .await?,
                        ));
                    }
                } else {
                    served.push(InProcess::Nothing);
                }
                (a.width.unwrap_or(320), a.height.unwrap_or(240))
            }
        };
        config.width = width;
        config.height = height;
        Ok(Bench {
            stop: stop.clone(),
            link,
            served,
            replies,
            options,
            config,
            policy: a.policy.clone(),
            arm_window: a.arm_window,
            blend: a.blend,
        })
    }

    /// Whether the caller asked to stop.
    pub fn stopped(&self) -> bool {
        self.stop.is_set()
    }

    pub fn options(&self) -> BenchOptions {
        self.options
    }

    /// Whether an episode can hand back its server's answers ([`EpisodeSpec::replies`]): models
    /// served in this process, each job's observations reaching a server of its own (one per
    /// job, or a single job). Not the oracle, nor a server elsewhere.
    pub fn logs_replies(&self) -> bool {
        !self.replies.is_empty()
    }

    /// The robot's Zenoh session (to watch what the robot publishes during an episode).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// The robot name job `job` runs under.
    pub fn robot_name(&self, job: usize) -> String {
        job_name(&self.config.robot, self.options.jobs, job)
    }

    /// One run of the simulated robot under the policy, from a fresh simulator (the apple at
    /// grid `position`, or the scene's default), until `duration` or the stop flag.
    pub async fn episode(
        &self,
        position: Option<usize>,
        duration: Option<f64>,
    ) -> Result<PolicyRun> {
        let spec = EpisodeSpec {
            position,
            duration,
            ..EpisodeSpec::default()
        };
        self.episode_on(0, &spec).await
    }

    /// One run as job `job` (0..jobs: its robot name, and its server where each job has its
    /// own), from a fresh simulator.
    pub async fn episode_on(&self, job: usize, spec: &EpisodeSpec) -> Result<PolicyRun> {
        if job >= self.options.jobs {
            bail!("job {job} of {}", self.options.jobs);
        }
        let served = self.served.get(job).or(self.served.first());
        let policy = if self.served.len() > 1 {
            job_name(&self.policy, self.options.jobs, job)
        } else {
            self.policy.clone()
        };
        let mut config = self.config.clone();
        config.robot = self.robot_name(job);
        let mut setup = SimSetup::desk(&config)?;
        if let Some(p) = spec.position {
            setup = setup.with_grid_position(p)?;
        }
        if let Some(c) = spec.apple {
            setup = setup.with_apple(c.into());
        }
        let deterministic = self.options.mode == Mode::Deterministic;
        setup.agent.time = if deterministic {
            TimeMode::Lockstep
        } else {
            TimeMode::Paced
        };
        if deterministic {
            setup.start_ns = DETERMINISTIC_START_NS;
        }
        let mut client = PolicyClient {
            start_in_policy: true,
            wait_for_replies: deterministic,
            arm_window: self.arm_window,
            blend: self.blend,
            reply_delay_steps: self.options.reply_delay_steps,
            ..PolicyClient::new(&policy)
        };
        if deterministic {
            // Sim time stands still while the loop waits, so a slow reply must not count as
            // missing (that would make the run depend on the machine's load); a server that is
            // not there at all still fails at once.
            client.query_timeout = DETERMINISTIC_QUERY_TIMEOUT;
        }
        setup.agent.policy = Some(client);
        if let Some(d) = spec.duration {
            setup = setup.for_seconds(d);
        }
        // The robot's own state, to read its last tick (the newest is kept).
        let states = if spec.trace {
            let key = kubi_protocol::keys::RobotKeys::new(&config.robot)?.state();
            Some(
                self.link
                    .subscribe::<RobotState>(&key, Delivery::Latest)
                    .await?,
            )
        } else {
            None
        };
        let log = self.replies.get(job).filter(|_| spec.replies);
        if let Some(log) = log {
            let mut l = lock(log);
            l.kept.clear();
            l.on = true;
        }
        let sim_start_ns = setup.start_ns;
        // Subscribed before the robot starts, so the file holds its first frame and state.
        let recorder = match &spec.record {
            Some((path, info)) => Some(
                TrialRecorder::start(&self.link, &config, path, info.clone())
                    .await
                    .with_context(|| format!("recording into {}", path.display()))?,
            ),
            None => None,
        };
        let wall0 = std::time::Instant::now();
        let robot = SimRobot::start_with(&self.link, setup, |sim| {
            if spec.trace {
                sim.start_trace();
            }
            if let Some(InProcess::Oracle(o)) = served {
                o.begin_episode(sim);
            }
        })
        .await?;
        while !robot.finished() && !self.stop.is_set() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let interrupted = self.stop.is_set() && !robot.finished();
        let motion = robot.motion()?;
        let check = robot.plate_check();
        let apple0 = robot.apple_start();
        let plate = robot.sim().world().plate_position();
        let stats = robot.stats().clone();
        let trace = robot.trace();
        robot.stop()?;
        let wall_s = wall0.elapsed().as_secs_f64();
        let recording = match recorder {
            Some(r) if !interrupted => Some(r.finish(check.on_plate).await?),
            Some(r) => {
                r.abandon().await;
                None
            }
            None => None,
        };
        // Lock-stepped, every answer is in: the hook runs before its reply is sent. Real time,
        // a reply still in flight is left out, and one from an earlier episode (stamped before
        // this sim's start) is dropped.
        let replies = log.map(|log| {
            let mut l = lock(log);
            l.on = false;
            let mut all = std::mem::take(&mut l.kept);
            all.retain(|r| r.frame_stamp_ns >= sim_start_ns);
            all
        });
        if let Some(InProcess::Oracle(o)) = served {
            o.end_episode();
        }
        let counters = stats.snapshot();
        let end_state = match &states {
            Some(sub) if !interrupted => last_state(sub, counters.ticks).await,
            _ => None,
        };
        Ok(PolicyRun {
            robot: config.robot,
            apple_start: [apple0.x, apple0.y, apple0.z],
            plate: [plate.x, plate.y, plate.z],
            check,
            motion,
            counters,
            smoothness: stats.smoothness(),
            last_error: stats.last_policy_error(),
            interrupted,
            trace,
            end_state,
            wall_s,
            sim_start_ns,
            replies,
            recording,
        })
    }

    /// Stop the in-process servers, if any, and close the session.
    pub async fn close(self) -> Result<()> {
        for served in self.served {
            match served {
                InProcess::Models(server) => {
                    tokio::task::spawn_blocking(move || server.stop()).await?;
                }
                InProcess::Oracle(oracle) => oracle.stop(),
                InProcess::Nothing => {}
            }
        }
        self.link.close().await?;
        Ok(())
    }
}

/// One episode's recorder ([`EpisodeSpec::record`]): a [`kubi_record::Recorder`] on the
/// bench's session for the job's robot, in a folder of its own beside the wanted file (the
/// recorder names its files by time), renamed to the wanted path when it closes.
struct TrialRecorder {
    recorder: kubi_record::Recorder,
    events: flume::Receiver<kubi_record::RecorderEvent>,
    folder: PathBuf,
    path: PathBuf,
}

impl TrialRecorder {
    async fn start(
        link: &Link,
        config: &RobotConfig,
        path: &std::path::Path,
        info: kubi_protocol::messages::EpisodeInfo,
    ) -> Result<TrialRecorder> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let folder = path.with_file_name(format!(".{name}.recording"));
        // A folder a killed run left behind holds nothing anyone asked for.
        if folder.exists() {
            std::fs::remove_dir_all(&folder)
                .with_context(|| format!("removing {}", folder.display()))?;
        }
        let mut rcfg = kubi_record::RecorderConfig::new(&config.robot, &folder);
        rcfg.listen_for_control = false;
        let recorder = kubi_record::Recorder::start(link, rcfg.with_model(config.model)).await?;
        let events = recorder.events();
        recorder.start_episode(info)?;
        Ok(TrialRecorder {
            recorder,
            events,
            folder,
            path: path.to_owned(),
        })
    }

    /// Close the episode with the task's outcome, move its file to the wanted path and stop.
    async fn finish(self, on_plate: bool) -> Result<kubi_record::EpisodeSummary> {
        use kubi_protocol::messages::Outcome;
        self.recorder.stop_episode(if on_plate {
            Outcome::Success
        } else {
            Outcome::Failure
        })?;
        let TrialRecorder {
            recorder,
            events,
            folder,
            path,
        } = self;
        tokio::task::spawn_blocking(move || -> Result<kubi_record::EpisodeSummary> {
            let mut summary = crate::collect::wait_finished(&events, Duration::from_secs(10))
                .with_context(|| format!("the recorder of {} did not close", path.display()))?;
            recorder.finish().context("closing the recorder")?;
            std::fs::rename(&summary.path, &path).with_context(|| {
                format!("renaming {} to {}", summary.path.display(), path.display())
            })?;
            summary.path = path;
            std::fs::remove_dir(&folder)
                .with_context(|| format!("removing {}", folder.display()))?;
            Ok(summary)
        })
        .await?
    }

    /// An interrupted episode: stop the recorder, keep nothing.
    async fn abandon(self) {
        let TrialRecorder {
            recorder, folder, ..
        } = self;
        let _ = tokio::task::spawn_blocking(move || {
            let _ = recorder.finish();
            let _ = std::fs::remove_dir_all(&folder);
        })
        .await;
    }
}

/// `base` for a single job, `base-<job>` for several.
fn job_name(base: &str, jobs: usize, job: usize) -> String {
    if jobs == 1 {
        base.to_owned()
    } else {
        format!("{base}-{job}")
    }
}

/// The machine's cores (what `--jobs` defaults to).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The state of the robot's last tick (`step` = `ticks − 1`) from its state subscription,
/// waiting at most a second for it to arrive.
async fn last_state(sub: &Subscriber<RobotState>, ticks: u64) -> Option<EndState> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(1);
    loop {
        let got = tokio::time::timeout_at(deadline, sub.recv()).await.ok()??;
        if got.msg.step + 1 >= ticks {
            return Some(EndState {
                mode: got.msg.mode,
                faults: got.msg.faults,
                safety: got.msg.safety,
            });
        }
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
