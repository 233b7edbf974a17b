//! `kubi eval`: the paper's evaluation protocol on the simulated robot (issue #12).
//!
//! The plan ([`plan`]): every grid position × every placement seed × `--trials` trials, each
//! with its apple jittered inside its cell by [`kubi_robot_model::scene::jittered_apple`] from
//! a SplitMix64 seeded by (seed, position, trial) ([`trial_rng`]), so the placements are
//! distinct and the same on every machine; each trial notes whether the apple starts in view at
//! the neck's rest pose (Table I's split). Each trial runs from a fresh simulator for
//! `--seconds` under the policy, in the deterministic (lockstep) or the deployed (real-time)
//! mode, and is classified from the simulator's ground truth ([`classify`]). `--out DIR`
//! appends one line per trial to `DIR/trials.jsonl` as it ends ([`results`]); a rerun skips
//! the trials already there. With a learned policy served in this process it also writes
//! `DIR/gaze.jsonl`, the predicted against the true gaze while the apple rests at its start
//! (Fig. 6's data, [`gaze`]). `--jobs N` runs N trials at once, each its own simulated robot.
//!
//! Must not: print (progress reaches the caller through `on_trial`), or count a trial that
//! stopped with an error or an interruption as done (neither is written: a rerun runs it).

pub mod classify;
pub mod gaze;
pub mod results;

use kubi_robot::executor::ensemble::Blend;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use kubi_protocol::rand::SplitMix64;
use kubi_robot_model::scene::{self, Visibility};
use sha2::{Digest, Sha256};

use crate::Stop;
pub use crate::policy::Mode;
use crate::policy::{Bench, BenchOptions, EpisodeSpec, PolicyRun, RobotPolicyArgs};
use classify::Class;
use gaze::GazeFile;
use results::{ResultsFile, TrialKey, TrialRecord};

/// The placement seeds `kubi eval` uses by default: apart from `kubi collect`'s small seeds.
pub const DEFAULT_SEEDS: [u64; 2] = [1001, 1002];

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub robot: RobotPolicyArgs,
    /// Grid positions to evaluate, comma-separated (default: all 44).
    #[arg(long, value_delimiter = ',')]
    pub positions: Vec<usize>,
    /// Placement seeds, comma-separated: each gives every position and trial its own jittered
    /// apple (the defaults are not seeds `kubi collect` uses).
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_SEEDS)]
    pub seeds: Vec<u64>,
    /// Trials per position and seed.
    #[arg(long, default_value_t = 2)]
    pub trials: u32,
    /// Random offset of the apple inside its grid cell, as a fraction of the cell (0: centres),
    /// as `kubi collect`'s.
    #[arg(long, default_value_t = 0.5)]
    pub jitter: f64,
    /// Seconds of policy control per trial (simulated time).
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// `deterministic`: lockstep, the loop waits for every reply (repeatable, bit for bit);
    /// `deployed`: real time as on the robot.
    #[arg(long, value_enum, default_value_t = Mode::Deterministic)]
    pub mode: Mode,
    /// Append one JSON line per trial to DIR/trials.jsonl; a rerun with the same DIR skips
    /// the trials already there. With `--models` also DIR/gaze.jsonl: per policy reply while
    /// the apple rests at its start, the predicted and the true gaze, the error (px) and the
    /// apple's eccentricity (Fig. 6). Not written for the oracle, for a server elsewhere
    /// (`--connect`: its replies are not seen here), or where one server answers several jobs
    /// (`--mode deployed` or `--shared-server` with `--jobs` > 1).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Trials at once, each its own simulated robot (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// **Latency injection, for evaluation only**: every policy reply is filed this many
    /// camera frames (K/30 s) after its observation, as if it had been that long on the way
    /// (the first K entries of each chunk are then in the past). Deterministic mode only.
    #[arg(long, default_value_t = 0)]
    pub reply_delay_steps: u32,
    /// Deployed mode with `--models` only (the deterministic mode's is `--reply-delay-steps`).
    #[command(flatten)]
    pub inject: crate::policy::InjectArgs,
    /// Deterministic mode with `--models`: one shared model server answering one observation
    /// at a time, instead of one server per job (the default; same answers, more memory).
    #[arg(long)]
    pub shared_server: bool,
    /// Which trials keep their MCAP recording (the robot's stereo frames, state, mode and
    /// `/tf`, as `kubi record` writes; open it in Foxglove) in `--out DIR/recordings/`, named
    /// in the trial's line (`recording`): `failures` (the default: a failure can be opened;
    /// ~12 MB per 25 s trial at 448×252), `all`, or `none`. Needs `--out`.
    #[arg(long, value_enum, default_value_t = Keep::Failures)]
    pub record: Keep,
}

/// Which trials keep their recording (`kubi eval --record`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Keep {
    None,
    Failures,
    All,
}

/// The folder of the recordings inside `--out DIR`.
pub const RECORDINGS: &str = "recordings";

/// A trial's recording, relative to `--out DIR`.
pub fn recording_name(p: &PlannedTrial, mode: Mode, hash: &str) -> String {
    let mode = mode.name();
    let hash: String = hash
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .take(12)
        .collect();
    format!(
        "{RECORDINGS}/{mode}-{hash}-g{:02}-s{}-t{}.mcap",
        p.position, p.seed, p.trial
    )
}

/// One trial of the plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedTrial {
    pub position: usize,
    pub row: u8,
    pub column: u8,
    pub seed: u64,
    pub trial: u32,
    /// Where the apple starts (world, its centre).
    pub apple: [f64; 3],
    /// The whole apple in both eyes' images at the neck's rest pose ([`in_view_at_rest`]).
    pub in_view: bool,
    /// How much of the apple each eye (left, right) shows at rest.
    pub rest_visibility: [Visibility; 2],
}

/// The generator of trial (`seed`, `position`, `trial`)'s placement: one SplitMix64 output of
/// the seed, mixed with the position and the trial, seeds a fresh SplitMix64.
pub fn trial_rng(seed: u64, position: usize, trial: u32) -> SplitMix64 {
    // "eval" in the high bytes keeps these streams apart from collection's (seed ^ "kubi").
    let mixed = SplitMix64::new(seed ^ 0x6576_616c_0000_0000).next_u64();
    SplitMix64::new(mixed ^ ((position as u64) << 32) ^ u64::from(trial))
}

/// How much of the apple resting at `centre` each eye (left, right) shows at the neck's rest
/// pose (the camera model at its native 1280×720).
pub fn rest_visibility(centre: &nalgebra::Vector3<f64>) -> [Visibility; 2] {
    scene::apple_visibility(&scene::NECK_REST, centre)
}

/// **In view** at the rest pose: the whole apple inside both eyes' images (both
/// [`Visibility::Inside`]; `scene::apple_in_view`), the paper's split — "out of view" is an
/// apple partly or wholly outside the view. `rest_visibility` in `trials.jsonl` keeps each
/// eye's value, for the stricter "not visible at all" (both `outside`; `kubi collect`'s
/// `out_of_view_at_rest`: the nearest row's apples, docs/evaluation.md).
pub fn in_view_at_rest(visibility: [Visibility; 2]) -> bool {
    visibility.iter().all(|&v| v == Visibility::Inside)
}

fn visibility_name(v: Visibility) -> &'static str {
    match v {
        Visibility::Inside => "inside",
        Visibility::Partial => "partial",
        Visibility::Outside => "outside",
    }
}

/// The trials for these positions (indices into `scene::GRID`), seeds and trial count, seed by
/// seed, trial by trial, position by position (so a run cut short has covered whole passes
/// over the grid).
pub fn plan(
    positions: &[usize],
    seeds: &[u64],
    trials: u32,
    jitter: f64,
) -> Result<Vec<PlannedTrial>> {
    if let Some(bad) = positions.iter().find(|&&p| p >= scene::GRID.len()) {
        bail!(
            "--positions: {bad} is not a grid position (0..{})",
            scene::GRID.len()
        );
    }
    if !(0.0..=1.0).contains(&jitter) {
        bail!("--jitter must be within 0..1");
    }
    let mut out = Vec::with_capacity(positions.len() * seeds.len() * trials as usize);
    for &seed in seeds {
        for trial in 0..trials {
            for &position in positions {
                let cell = scene::GRID[position];
                let c = scene::jittered_apple(&cell, jitter, &mut trial_rng(seed, position, trial));
                let visibility = rest_visibility(&c);
                out.push(PlannedTrial {
                    position,
                    row: cell.row,
                    column: cell.column,
                    seed,
                    trial,
                    apple: [c.x, c.y, c.z],
                    in_view: in_view_at_rest(visibility),
                    rest_visibility: visibility,
                });
            }
        }
    }
    Ok(out)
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

/// The hash that identifies a policy in `trials.jsonl`: sha256 (hex) of the model directory's
/// `manifest.json` followed by each graph file in the manifest's order; `oracle` for the oracle;
/// `remote:<name>` for a policy served elsewhere (its files are not here to hash).
pub fn policy_hash(a: &RobotPolicyArgs) -> Result<String> {
    if a.oracle {
        return Ok("oracle".to_owned());
    }
    match &a.models {
        Some(dir) if a.oracle_neck => Ok(format!("oracle-neck+{}", model_hash(dir)?)),
        Some(dir) => model_hash(dir),
        None => Ok(format!("remote:{}", a.policy)),
    }
}

/// sha256 of `dir/manifest.json` and the graphs it names, in its order (hex).
pub fn model_hash(dir: &Path) -> Result<String> {
    let manifest = kubi_models::manifest::Manifest::load(dir)
        .with_context(|| format!("reading the manifest in {}", dir.display()))?;
    let mut h = Sha256::new();
    let read = |name: &str| {
        let p = dir.join(name);
        std::fs::read(&p).with_context(|| format!("reading {}", p.display()))
    };
    h.update(read("manifest.json")?);
    for (_, graph) in manifest.graph_list() {
        h.update(read(&graph.file)?);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// What `eval` is about to do (for the caller to announce).
#[derive(Debug, Clone)]
pub struct EvalStart {
    pub policy: String,
    pub policy_hash: String,
    pub mode: Mode,
    /// Trials in the plan, already in `trials.jsonl` (skipped), and to run now.
    pub planned: usize,
    pub skipped: usize,
    pub to_run: usize,
    pub jobs: usize,
    /// The camera size of the runs (0×0 when nothing is left to run: no bench was opened).
    pub camera: (u32, u32),
    /// The results file, if any, and the bytes of a torn last line cut from it.
    pub results: Option<PathBuf>,
    pub torn_bytes: usize,
    /// The gaze file this run appends to, if any; else, with `--out`, why none is written.
    pub gaze: Option<PathBuf>,
    pub no_gaze: Option<String>,
}

/// One trial that ended in this run.
#[derive(Debug, Clone)]
pub struct TrialResult {
    pub plan: PlannedTrial,
    /// The record (as written to `trials.jsonl`), or why the run stopped with an error (then
    /// nothing is written, and a rerun runs it again).
    pub record: Result<TrialRecord, String>,
    /// Why the last failed policy query failed, if one did.
    pub last_error: Option<String>,
}

impl TrialResult {
    pub fn success(&self) -> bool {
        self.record
            .as_ref()
            .is_ok_and(|r| r.class == Class::Success)
    }
}

/// Where the run stands after a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Trials ended in this run (with a record or an error), of `to_run`.
    pub done: usize,
    pub to_run: usize,
    /// Wall seconds since the first trial started, and the estimate of those left.
    pub elapsed_s: f64,
    pub eta_s: f64,
}

/// Success counts of a set of records.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    /// (successes, trials) over all, in view at rest, out of view at rest.
    pub all: (usize, usize),
    pub in_view: (usize, usize),
    pub out_of_view: (usize, usize),
    /// Trials per class, in [`Class::ALL`]'s order (classes with none left out).
    pub classes: Vec<(Class, usize)>,
}

impl Summary {
    pub fn of<'a>(records: impl IntoIterator<Item = &'a TrialRecord>) -> Summary {
        let mut s = Summary::default();
        let mut counts = [0usize; Class::ALL.len()];
        for r in records {
            let ok = usize::from(r.class == Class::Success);
            let add = |t: &mut (usize, usize)| {
                t.0 += ok;
                t.1 += 1;
            };
            add(&mut s.all);
            add(if r.in_view {
                &mut s.in_view
            } else {
                &mut s.out_of_view
            });
            if let Some(i) = Class::ALL.iter().position(|&c| c == r.class) {
                counts[i] += 1;
            }
        }
        s.classes = Class::ALL
            .iter()
            .zip(counts)
            .filter(|(_, n)| *n > 0)
            .map(|(&c, n)| (c, n))
            .collect();
        s
    }
}

/// What an evaluation did.
#[derive(Debug, Clone)]
pub struct EvalReport {
    pub policy: String,
    pub policy_hash: String,
    pub mode: Mode,
    pub seconds: f64,
    /// The trials that ended in this run, in the order they ended.
    pub trials: Vec<TrialResult>,
    /// The records of every planned trial that has one (from the file and from this run), in
    /// the plan's order.
    pub records: Vec<TrialRecord>,
    /// Planned trials skipped because `trials.jsonl` had them.
    pub skipped: usize,
    /// The caller stopped it before every trial ran.
    pub interrupted: bool,
    /// Lines this run appended to `gaze.jsonl`.
    pub gaze_lines: usize,
}

impl EvalReport {
    /// Successes among this run's trials.
    pub fn successes(&self) -> usize {
        self.trials.iter().filter(|t| t.success()).count()
    }

    /// Counts over every planned trial that has a record.
    pub fn summary(&self) -> Summary {
        Summary::of(&self.records)
    }
}

fn key_of(p: &PlannedTrial, mode: Mode, hash: &str) -> TrialKey {
    TrialKey {
        mode,
        policy_hash: hash.to_owned(),
        position: p.position,
        seed: p.seed,
        trial: p.trial,
    }
}

/// The record of a trial that ran.
fn to_record(
    p: &PlannedTrial,
    run: &PolicyRun,
    a: &EvalArgs,
    policy: &str,
    hash: &str,
) -> Result<TrialRecord> {
    let hold = run.end_state.is_some_and(|s| s.holding());
    let ev = classify::classify(&run.trace, run.plate, hold)
        .ok_or_else(|| anyhow!("the simulator kept no trace"))?;
    Ok(TrialRecord {
        mode: a.mode,
        policy: policy.to_owned(),
        policy_hash: hash.to_owned(),
        position: p.position,
        row: p.row,
        column: p.column,
        seed: p.seed,
        trial: p.trial,
        jitter: a.jitter,
        seconds: a.seconds,
        arm_window: Some(a.robot.arm_window),
        blend: (a.robot.blend != Blend::Ensemble).then(|| a.robot.blend.name().to_owned()),
        reply_delay_steps: (a.reply_delay_steps > 0).then_some(a.reply_delay_steps),
        injected_latency_ms: a.inject.recorded(),
        apple_start: run.apple_start,
        in_view: p.in_view,
        rest_visibility: p.rest_visibility.map(|v| visibility_name(v).to_owned()),
        outcome: if ev.class == Class::Success {
            "success"
        } else {
            "failure"
        }
        .to_owned(),
        class: ev.class,
        plate_offset_m: ev.check.offset_m,
        apple_end: ev.apple_end,
        min_tool_apple_m: ev.min_tool_apple_m,
        lifted: ev.lifted,
        end_faults: run.end_state.map(|s| s.faults),
        end_mode: run.end_state.map(|s| format!("{:?}", s.mode)),
        end_safety: run.end_state.map(|s| s.safety),
        counters: run.counters,
        smoothness: Some(run.smoothness),
        wall_s: run.wall_s,
        robot: run.robot.clone(),
        software: crate::software_version(),
        recording: None,
    })
}

/// `kubi eval`: the plan's trials not yet in `--out DIR/trials.jsonl`, `--jobs` at a time,
/// each from a fresh simulator; `on_start` sees the plan before the first runs, `on_trial`
/// each trial as it ends (after its line is written). A trial that fails with an error counts
/// as a failure of this run and is not written; the others still run.
pub async fn eval(
    a: &EvalArgs,
    stop: &Stop,
    on_start: impl FnOnce(&EvalStart),
    on_trial: &mut (dyn FnMut(&TrialResult, &Progress) + Send),
) -> Result<EvalReport> {
    crate::check_seconds("--seconds", a.seconds)?;
    if a.trials == 0 || a.seeds.is_empty() {
        bail!("--trials and --seeds must give at least one trial");
    }
    if a.jobs == Some(0) {
        bail!("--jobs must be at least 1");
    }
    if a.reply_delay_steps > 0 && a.mode != Mode::Deterministic {
        bail!(
            "--reply-delay-steps is for the deterministic mode (the deployed mode has its real \
             latency)"
        );
    }
    let inject = a.inject.latency()?;
    if inject.is_some() && (a.mode != Mode::Deployed || a.robot.models.is_none()) {
        bail!(
            "--inject-latency-ms is for the deployed mode with a policy served here (--models); \
             the deterministic mode's is --reply-delay-steps"
        );
    }
    let positions = eval_positions(a)?;
    let planned = plan(&positions, &a.seeds, a.trials, a.jitter)?;
    let hash = policy_hash(&a.robot)?;
    let mut file = a.out.as_deref().map(ResultsFile::open).transpose()?;
    let mut to_run = VecDeque::new();
    for (i, p) in planned.iter().enumerate() {
        let done = file.as_ref().and_then(|f| f.get(&key_of(p, a.mode, &hash)));
        match done {
            Some(r) => {
                let same_place = r
                    .apple_start
                    .iter()
                    .zip(p.apple)
                    .all(|(x, y)| (x - y).abs() < 1e-9);
                let (was, now) = (
                    (r.arm_window(), r.reply_delay_steps.unwrap_or(0), r.blend()),
                    (
                        a.robot.arm_window,
                        a.reply_delay_steps,
                        a.robot.blend.name(),
                    ),
                );
                let injected = a.inject.recorded().unwrap_or([0.0, 0.0]);
                let was_injected = r.injected_latency_ms.unwrap_or([0.0, 0.0]);
                let differs = if was != now {
                    Some(format!(
                        "--arm-window {} --reply-delay-steps {} --blend {}; this run would use {}, \
                         {} and {}",
                        was.0, was.1, was.2, now.0, now.1, now.2
                    ))
                } else if was_injected != injected {
                    Some(format!(
                        "--inject-latency-ms {} --inject-jitter-ms {}; this run would use {} and {}",
                        was_injected[0], was_injected[1], injected[0], injected[1]
                    ))
                } else if r.seconds != a.seconds || !same_place {
                    Some(format!(
                        "--seconds {} and the apple at {:?}; this run would use --seconds {} and \
                         {:?} (another --jitter?)",
                        r.seconds, r.apple_start, a.seconds, p.apple
                    ))
                } else {
                    None
                };
                if let Some(why) = differs {
                    bail!(
                        "{}: grid {} seed {} trial {} was run with {why}: use another --out",
                        file.as_ref().map_or(Path::new(""), |f| f.path()).display(),
                        p.position,
                        p.seed,
                        p.trial,
                    );
                }
            }
            None => to_run.push_back((i, *p)),
        }
    }
    let skipped = planned.len() - to_run.len();
    // Gaze lines need a learned policy served here (the oracle is not one; a remote server's
    // replies are not seen); opening the file drops lines of trials not in trials.jsonl.
    let mut gaze_file = match (&file, &a.out, &a.robot.models) {
        (Some(f), Some(dir), Some(_)) if !a.robot.oracle_neck => {
            Some(GazeFile::open(dir, f.keys())?)
        }
        _ => None,
    };
    let mut no_gaze = match (
        &file,
        a.robot.oracle || a.robot.oracle_neck,
        &a.robot.models,
    ) {
        (None, ..) => None,
        (Some(_), true, _) => Some("the oracle is not a learned policy".to_owned()),
        (Some(_), false, None) => {
            Some("the policy is served elsewhere: its replies are not seen here".to_owned())
        }
        (Some(_), false, Some(_)) => None,
    };
    let jobs = a
        .jobs
        .unwrap_or_else(crate::policy::cores)
        .min(to_run.len())
        .max(1);
    let mut report = EvalReport {
        policy: a.robot.policy.clone(),
        policy_hash: hash.clone(),
        mode: a.mode,
        seconds: a.seconds,
        trials: Vec::new(),
        records: Vec::new(),
        skipped,
        interrupted: false,
        gaze_lines: 0,
    };
    let mut start = EvalStart {
        policy: a.robot.policy.clone(),
        policy_hash: hash.clone(),
        mode: a.mode,
        planned: planned.len(),
        skipped,
        to_run: to_run.len(),
        jobs,
        camera: (0, 0),
        results: file.as_ref().map(|f| f.path().to_owned()),
        torn_bytes: file.as_ref().map_or(0, |f| f.torn_bytes),
        gaze: gaze_file.as_ref().map(|g| g.path().to_owned()),
        no_gaze: None,
    };
    let mut new_records: Vec<(usize, TrialRecord)> = Vec::new();
    if to_run.is_empty() {
        start.no_gaze = no_gaze;
        on_start(&start);
    } else {
        let bench = Bench::open_with(
            &a.robot,
            stop,
            BenchOptions {
                jobs,
                mode: a.mode,
                shared_server: a.shared_server,
                reply_delay_steps: a.reply_delay_steps,
                inject,
            },
        )
        .await?;
        if gaze_file.is_some() && !bench.logs_replies() {
            gaze_file = None;
            no_gaze = Some(
                "one model server answers several jobs (--mode deployed or --shared-server with \
                 --jobs > 1): whose observation a reply answers is not known"
                    .to_owned(),
            );
        }
        start.gaze = gaze_file.as_ref().map(|g| g.path().to_owned());
        start.no_gaze = no_gaze;
        start.camera = (bench.config.width, bench.config.height);
        on_start(&start);
        let total = to_run.len();
        let bench = Arc::new(bench);
        let queue = Arc::new(Mutex::new(to_run));
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let mut workers = tokio::task::JoinSet::new();
        let logs_replies = gaze_file.is_some();
        let record_into = match (&a.out, a.record) {
            (Some(dir), Keep::Failures | Keep::All) => {
                let folder = dir.join(RECORDINGS);
                std::fs::create_dir_all(&folder)
                    .with_context(|| format!("creating {}", folder.display()))?;
                Some(dir.clone())
            }
            _ => None,
        };
        for job in 0..jobs {
            let (bench, queue, tx) = (bench.clone(), queue.clone(), tx.clone());
            let seconds = a.seconds;
            let (record_into, mode, hash) = (record_into.clone(), a.mode, hash.clone());
            let policy = a.robot.policy.clone();
            workers.spawn(async move {
                while !bench.stopped() {
                    let next = queue
                        .lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .pop_front();
                    let Some((i, p)) = next else { break };
                    let spec = EpisodeSpec {
                        apple: Some(p.apple),
                        position: None,
                        duration: Some(seconds),
                        trace: true,
                        replies: logs_replies,
                        record: record_into.as_ref().map(|dir| {
                            let info = kubi_protocol::messages::EpisodeInfo {
                                task: crate::collect::TASK.to_owned(),
                                apple_position: Some(p.apple),
                                operator_mode: Default::default(),
                                notes: format!(
                                    "kubi eval trial, not teleoperation (operator_mode means \
                                     nothing here): policy {policy} ({hash}), {mode:?} mode, \
                                     grid {} seed {} trial {}, {seconds} s",
                                    p.position, p.seed, p.trial
                                ),
                            };
                            (dir.join(recording_name(&p, mode, &hash)), info)
                        }),
                    };
                    let run = bench.episode_on(job, &spec).await;
                    if tx.send((i, p, run)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let t0 = Instant::now();
        while let Some((i, p, run)) = rx.recv().await {
            let (record, last_error, lines) = match run {
                Ok(r) if r.interrupted => {
                    report.interrupted = true;
                    continue;
                }
                Ok(r) => {
                    let lines = match (&gaze_file, &r.replies) {
                        (Some(_), Some(replies)) => gaze::gaze_lines(
                            &key_of(&p, a.mode, &hash),
                            p.in_view,
                            replies,
                            &r.trace,
                            r.sim_start_ns,
                            r.apple_start,
                        ),
                        _ => Vec::new(),
                    };
                    let mut record =
                        to_record(&p, &r, a, &a.robot.policy, &hash).map_err(|e| format!("{e:#}"));
                    if let Some(summary) = &r.recording {
                        // An errored trial keeps its file: it is what to look at.
                        let keep = a.record == Keep::All
                            || record.as_ref().map_or(true, |t| t.class != Class::Success);
                        if keep {
                            if let Ok(t) = record.as_mut() {
                                t.recording = Some(recording_name(&p, a.mode, &hash));
                            }
                        } else {
                            std::fs::remove_file(&summary.path)
                                .with_context(|| format!("removing {}", summary.path.display()))?;
                        }
                    }
                    (record, r.last_error, lines)
                }
                Err(e) => (Err(format!("{e:#}")), None, Vec::new()),
            };
            if let (Ok(r), Some(f)) = (&record, file.as_mut()) {
                // The trial's gaze lines first: a run killed between the two leaves lines
                // that the next open drops, never a trial whose lines are missing.
                if let Some(g) = gaze_file.as_mut() {
                    g.append(&lines)?;
                    report.gaze_lines += lines.len();
                }
                f.append(r)?;
            }
            if let Ok(r) = &record {
                new_records.push((i, r.clone()));
            }
            let trial = TrialResult {
                plan: p,
                record,
                last_error,
            };
            report.trials.push(trial);
            crate::release_freed_memory();
            let done = report.trials.len();
            let elapsed_s = t0.elapsed().as_secs_f64();
            let progress = Progress {
                done,
                to_run: total,
                elapsed_s,
                eta_s: elapsed_s / done as f64 * (total - done) as f64,
            };
            if let Some(t) = report.trials.last() {
                on_trial(t, &progress);
            }
        }
        while let Some(w) = workers.join_next().await {
            w.context("an evaluation job panicked")?;
        }
        if stop.is_set() && report.trials.len() < total {
            report.interrupted = true;
        }
        Arc::try_unwrap(bench)
            .map_err(|_| anyhow!("the bench is still shared after every job ended"))?
            .close()
            .await?;
    }
    // Every planned trial's record, in plan order: from the file, or from this run.
    new_records.sort_by_key(|(i, _)| *i);
    let mut fresh = new_records.into_iter().peekable();
    for (i, p) in planned.iter().enumerate() {
        if fresh.peek().is_some_and(|(j, _)| *j == i) {
            if let Some((_, r)) = fresh.next() {
                report.records.push(r);
            }
        } else if let Some(r) = file.as_ref().and_then(|f| f.get(&key_of(p, a.mode, &hash))) {
            report.records.push(r.clone());
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_plan_is_176_distinct_reproducible_placements_inside_their_cells() {
        let all: Vec<usize> = (0..44).collect();
        let p = plan(&all, &DEFAULT_SEEDS, 2, 0.5).unwrap();
        assert_eq!(p.len(), 176);
        assert_eq!(p, plan(&all, &DEFAULT_SEEDS, 2, 0.5).unwrap());
        let mut apples: Vec<[u64; 2]> = p
            .iter()
            .map(|t| [t.apple[0].to_bits(), t.apple[1].to_bits()])
            .collect();
        apples.sort_unstable();
        apples.dedup();
        assert_eq!(apples.len(), 176, "placements repeat");
        for t in &p {
            let cell = scene::GRID[t.position];
            assert_eq!((t.row, t.column), (cell.row, cell.column));
            let half = 0.25 * scene::GRID_PITCH;
            assert!((t.apple[0] - cell.x).abs() <= half && (t.apple[1] - cell.y).abs() <= half);
            assert_eq!(t.apple[2], scene::DESK_TOP_Z + scene::APPLE_RADIUS);
            assert_eq!(t.in_view, in_view_at_rest(t.rest_visibility));
            assert_eq!(
                t.in_view,
                scene::apple_in_view(t.apple[0], t.apple[1], &scene::NECK_REST)
            );
            assert_eq!(t.rest_visibility, rest_visibility(&t.apple.into()));
        }
        // 32 of the 176 start out of view, all in the two nearest rows; the nearest row's 16
        // wholly (neither eye sees any of the apple), the second row's partly.
        let out: Vec<_> = p.iter().filter(|t| !t.in_view).collect();
        assert_eq!(out.len(), 32);
        assert!(out.iter().all(|t| t.row <= 1));
        let wholly: Vec<_> = p
            .iter()
            .filter(|t| t.rest_visibility == [Visibility::Outside; 2])
            .collect();
        assert_eq!(wholly.len(), 16);
        assert!(wholly.iter().all(|t| t.row == 0));
        // Each trial's placement is its own: the same trial in a smaller plan is the same.
        let one = plan(&[7], &[1002], 2, 0.5).unwrap();
        let same: Vec<_> = p
            .iter()
            .filter(|t| t.position == 7 && t.seed == 1002)
            .copied()
            .collect();
        assert_eq!(one, same);
        // Jitter 0: the cell centres; the two near rows start out of view at rest, the rest in.
        for t in plan(&all, &[1001], 1, 0.0).unwrap() {
            let c = scene::GRID[t.position].apple_centre();
            assert_eq!(t.apple, [c.x, c.y, c.z]);
            assert_eq!(t.in_view, t.position >= 8, "grid {}", t.position);
        }
        assert!(plan(&[44], &[1], 1, 0.0).is_err());
        assert!(plan(&[0], &[1], 1, 1.5).is_err());
    }

    #[test]
    fn summaries_split_by_view_and_count_classes() {
        let mut r = results::tests::record(0, 0);
        let mut records = vec![r.clone()];
        r.in_view = false;
        records.push(r.clone());
        r.class = Class::Dropped;
        records.push(r.clone());
        r.in_view = true;
        r.class = Class::SafetyHold;
        records.push(r);
        let s = Summary::of(&records);
        assert_eq!(s.all, (2, 4));
        assert_eq!(s.in_view, (1, 2));
        assert_eq!(s.out_of_view, (1, 2));
        assert_eq!(
            s.classes,
            [
                (Class::Success, 2),
                (Class::SafetyHold, 1),
                (Class::Dropped, 1)
            ]
        );
    }
}
