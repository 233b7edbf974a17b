//! `kubi collect`: scripted demonstrations on the simulated robot, recorded to MCAP.
//!
//! One process, loopback Zenoh (tcp/127.0.0.1, scouting off): the recorder's session listens,
//! the robot's and the operator's sessions connect to it. Per episode: a fresh simulated robot
//! ([`SimRobot`]) with the apple at the episode's position, the scripted expert through the
//! operator app (head tracker, eye tracker and leader arm → HMD view, neck command, gaze, arm
//! command: the same data path as a person), the in-process recorder writing one file; the
//! outcome is the sim's ground truth (`scene::plate_check`).
//!
//! Time: lockstep by default. The robot ([`AgentConfig::teleop_lockstep`]) and the operator app
//! ([`LockstepClock`]) run in step on the sim's clock, started at a fixed epoch, as fast as the
//! machine computes: the same seed records the same episodes, message for message and byte
//! for byte, on any machine (`docs/design/lockstep-collection.md`). `--real-time` runs both
//! on the wall clock, as a person's session does: what is recorded then depends on the
//! machine's speed.
//!
//! [`AgentConfig::teleop_lockstep`]: kubi_robot::agent::AgentConfig::teleop_lockstep

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use kubi_link::{Link, LinkConfig};
use kubi_operator::app::LockstepClock;
use kubi_operator::expert::{ExpertConfig, NeckMode, Perturbation};
use kubi_operator::projection::ViewMode;
use kubi_operator::session::{SessionConfig, run_scripted};
use kubi_protocol::messages::{EpisodeInfo, OperatorMode, Outcome};
use kubi_protocol::rand::SplitMix64;
use kubi_record::EpisodeSummary;
use kubi_record::{Recorder, RecorderConfig, RecorderEvent, RecorderReport, Topic};
use kubi_robot::agent::TimeMode;
use kubi_robot::config::RobotConfig;
use kubi_robot::sim::{SimRobot, SimSetup};
use kubi_robot_model::scene;
use kubi_robot_model::scene::PlateCheck;

/// The task name written into every episode.
pub const TASK: &str = "pick-apple-to-plate";

#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    /// Number of episodes to record.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Folder for the episode files (one `.mcap` per episode).
    #[arg(long, default_value = "out/recordings")]
    pub out: PathBuf,
    /// Robot name (keys `kubi/<robot>/…`, file names).
    #[arg(long, default_value = "collect")]
    pub robot: String,
    /// Seed of the apple positions and the expert's gaze noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Grid positions (0..44, comma-separated) to cycle through instead of random ones.
    #[arg(long, value_delimiter = ',')]
    pub positions: Vec<usize>,
    /// Random offset of the apple inside its grid cell, as a fraction of the cell (0: centres).
    #[arg(long, default_value_t = 0.5)]
    pub jitter: f64,
    /// Keep the neck at rest (the paper's no-neck baseline; operator mode `no-neck`).
    #[arg(long)]
    pub no_neck: bool,
    /// Per-eye camera size. Each side must be at least 64 and the models' crop for this width
    /// (`kubi_models::crop::crop_for_width`: 224 px of 1280, so 78 at 448) must fit. The
    /// default is what this project's 2-core machines render at 30 Hz beside the HMD view; the
    /// ZED Mini's 1280×720 needs a faster machine.
    #[arg(long, default_value_t = 448)]
    pub width: u32,
    #[arg(long, default_value_t = 252)]
    pub height: u32,
    #[command(flatten)]
    pub hmd: crate::HmdArgs,
    /// Give up on one episode after this many seconds (recorded with outcome failure).
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    /// Go on where an earlier run with the same arguments stopped: episode `k` is kept in
    /// `episode-kkkk.mcap` (renamed when its file closes) with a line in `episodes.jsonl`, and
    /// episodes whose file and line exist are skipped (the plan is a function of the seed, so
    /// the rest are the same episodes the first run would have recorded).
    #[arg(long)]
    pub resume: bool,
    /// Vary the expert's pace per episode: uniform in 1 ± this fraction (0: every episode on the
    /// same timetable). With one timetable the time since the start is a hidden variable that
    /// fixes every command, and a policy learns cues of it (the neck's pose) instead of the arm's
    /// state; people's timing varies.
    #[arg(long, default_value_t = 0.0)]
    pub vary_pace: f64,
    /// Vary the expert's head lag per episode: uniform in 0.3 s × (1 ± this fraction).
    #[arg(long, default_value_t = 0.0)]
    pub vary_head_lag: f64,
    /// The expert's hand imperfection: standard deviation (m, per axis) of a smooth random offset
    /// on the tool's target, faded out for the grasp and the release (0: none). See
    /// `kubi_operator::expert::Perturbation`.
    #[arg(long, default_value_t = 0.0)]
    pub perturb_m: f64,
    /// Correlation time (s) of that offset: how long a deviation lasts before the expert's
    /// targets pull back to its plan.
    #[arg(long, default_value_t = 0.5)]
    pub perturb_tau_s: f64,
    /// The same smooth offset (rad, per axis) on where the expert's head points, while its eyes
    /// keep fixating (0: none): the demonstrations then show the object off the image centre
    /// and the neck turning back to it.
    #[arg(long, default_value_t = 0.0)]
    pub perturb_head_rad: f64,
    /// How fast (rad/s) the expert's head searches for an apple the camera does not show yet:
    /// down to the neck's lowest pitch, then sideways, the arm waiting (with the neck only). 0:
    /// no search — the expert, who knows where the apple is, turns straight to it, which teaches
    /// a learned neck nothing it can use when the view is empty. See
    /// `kubi_operator::expert::ExpertConfig::search_rad_s`.
    #[arg(long, default_value_t = kubi_operator::expert::SEARCH_RAD_S)]
    pub search_rad_s: f64,
    /// The scripted operator's reaction time (s): it moves this long after the first camera frame
    /// is on display, as a person would, so each episode's first frames show the robot at rest
    /// (the state every evaluation starts from). 0: it moves as soon as it sees. See
    /// `kubi_operator::expert::ExpertConfig::reaction_s`.
    #[arg(long, default_value_t = kubi_operator::expert::REACTION_S)]
    pub reaction_s: f64,
    /// Vary the reaction time per episode: uniform in `--reaction-s` × (1 ± this fraction).
    #[arg(long, default_value_t = 0.0)]
    pub vary_reaction: f64,
    /// Run on the wall clock (the robot paced, the operator app at `--hz`), as a person's
    /// session runs, instead of lockstep: what is recorded then depends on the machine's speed
    /// (this 2-core VM's camera gave 7–29 Hz), and the same seed records different episodes.
    /// Lockstep (the default) records, for one seed, the same messages on any machine, stamped
    /// on the sim clock from a fixed epoch (2026-01-01T00:00:00Z), as fast as it computes.
    #[arg(long)]
    pub real_time: bool,
}

/// The sim clock at every lockstep episode's start (the deterministic evaluation's epoch).
pub const LOCKSTEP_START_NS: u64 = crate::policy::DETERMINISTIC_START_NS;

/// Longest wall-clock wait of either side for the other in a lockstep episode.
const LOCKSTEP_PATIENCE: Duration = Duration::from_secs(20);

/// How the expert of one episode behaves (drawn from the episode's seed).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ExpertLine {
    pub pace: f64,
    pub head_lag_s: f64,
    pub perturb_m: f64,
    pub perturb_tau_s: f64,
    #[serde(default)]
    pub perturb_head_rad: f64,
    /// The head's search speed (rad/s; 0 or absent: no search, as before session 9).
    #[serde(default)]
    pub search_rad_s: f64,
    /// The operator's reaction time after the first frame on display (s; absent: 0, the
    /// scripted operator before session 12 moved before any frame was shown).
    #[serde(default)]
    pub reaction_s: f64,
}

impl CollectArgs {
    /// Episode `k`'s expert: its seed, and its pace and head lag drawn from that seed.
    pub fn expert_for(&self, k: usize) -> ExpertConfig {
        let seed = self.seed.wrapping_mul(1000).wrapping_add(k as u64 + 1);
        let base = ExpertConfig::default();
        let mut rng = SplitMix64::new(seed ^ 0x7661_7279);
        let mut vary = |f: f64| {
            if f > 0.0 {
                rng.range(1.0 - f, 1.0 + f)
            } else {
                1.0
            }
        };
        let pace = base.pace * vary(self.vary_pace);
        let head_lag_s = base.head_lag_s * vary(self.vary_head_lag);
        // Drawn after the others, so `--vary-reaction` leaves each episode's pace and lag as
        // they were.
        let reaction_s = self.reaction_s * vary(self.vary_reaction);
        ExpertConfig {
            neck: if self.no_neck {
                NeckMode::Fixed
            } else {
                NeckMode::Active
            },
            pace,
            head_lag_s,
            perturb: Perturbation {
                sigma_m: self.perturb_m,
                tau_s: self.perturb_tau_s,
                head_rad: self.perturb_head_rad,
            },
            search_rad_s: self.search_rad_s,
            reaction_s,
            seed,
            ..base
        }
    }
}

/// The file episode `k` is kept in under `--resume`.
pub fn episode_file(out: &std::path::Path, k: usize) -> PathBuf {
    out.join(format!("episode-{k:04}.mcap"))
}

/// One line of `episodes.jsonl` (under `--resume`): what produced episode `index`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EpisodeLine {
    pub index: usize,
    pub grid: usize,
    pub apple: [f64; 3],
    pub seed: u64,
    pub no_neck: bool,
    pub outcome: String,
    /// Whether neither eye sees any of the apple at the neck's rest pose (the operator of a
    /// no-neck set could not see it: the paper leaves such episodes out of its no-neck data).
    /// `None` where it was not computed (lines written for files recorded before `--resume`).
    pub out_of_view_at_rest: Option<bool>,
    /// The episode's expert (`None` in lines written before it was recorded).
    #[serde(default)]
    pub expert: Option<ExpertLine>,
    /// Recorded in lockstep (`false`: on the wall clock; absent: before lockstep existed, so
    /// on the wall clock).
    #[serde(default)]
    pub lockstep: bool,
    /// The episode's length: sim time in lockstep, wall-clock time otherwise.
    pub seconds: f64,
    /// The wall-clock time it took (absent in lines written before it was recorded).
    #[serde(default)]
    pub wall_seconds: Option<f64>,
    pub frames: u64,
    pub file: String,
    pub software: String,
}

/// The lines of `episodes.jsonl` in `out` whose file exists (a torn last line is ignored; a
/// complete line that is not an episode line is an error).
pub fn done_episodes(out: &std::path::Path) -> Result<Vec<EpisodeLine>> {
    let read = crate::jsonl::read::<EpisodeLine>(&out.join(EPISODES_FILE), "an episode line")?;
    Ok(read
        .lines
        .into_iter()
        .map(|(e, _)| e)
        .filter(|e| episode_file(out, e.index).exists())
        .collect())
}

/// The file under `--resume` that says what produced each finished episode.
pub const EPISODES_FILE: &str = "episodes.jsonl";

/// Under `--resume`: move the files of episodes a killed run left unfinished (recorder-named,
/// never renamed to `episode-kkkk.mcap`) into `out/torn/`, so that a reader of the folder sees
/// only finished episodes. Nothing is deleted.
fn set_aside_torn(out: &std::path::Path) -> Result<()> {
    let listed: std::collections::BTreeSet<PathBuf> = done_episodes(out)?
        .iter()
        .map(|e| episode_file(out, e.index))
        .collect();
    for entry in std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))? {
        let path = entry?.path();
        if path.extension().is_some_and(|x| x == "mcap") && !listed.contains(&path) {
            let torn = out.join("torn");
            std::fs::create_dir_all(&torn)?;
            let to = torn.join(path.file_name().unwrap_or_default());
            std::fs::rename(&path, &to)
                .with_context(|| format!("moving {} to {}", path.display(), to.display()))?;
        }
    }
    Ok(())
}

/// Whether neither eye sees any of an apple centred at `apple` at the neck's rest pose.
pub fn out_of_view_at_rest(apple: &[f64; 3]) -> bool {
    let c = nalgebra::Vector3::new(apple[0], apple[1], apple[2]);
    crate::eval::rest_visibility(&c)
        .iter()
        .all(|&v| v == scene::Visibility::Outside)
}

/// Apple positions for `n` episodes: the given grid positions cycled, or a seeded shuffle of
/// all 44 (each used once before any repeats); each jittered inside its cell.
pub fn positions(
    n: usize,
    given: &[usize],
    seed: u64,
    jitter: f64,
) -> Result<Vec<(usize, [f64; 3])>> {
    if let Some(bad) = given.iter().find(|&&p| p >= scene::GRID.len()) {
        bail!(
            "--positions: {bad} is not a grid position (0..{})",
            scene::GRID.len()
        );
    }
    if !(0.0..=1.0).contains(&jitter) {
        bail!("--jitter must be within 0..1");
    }
    let mut rng = SplitMix64::new(seed ^ 0x6b75_6269);
    let mut order: Vec<usize> = Vec::new();
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let grid = if given.is_empty() {
            if order.is_empty() {
                order = (0..scene::GRID.len()).collect();
                for i in (1..order.len()).rev() {
                    let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                    order.swap(i, j);
                }
            }
            order.pop().unwrap_or(0)
        } else {
            given[k % given.len()]
        };
        let c = scene::jittered_apple(&scene::GRID[grid], jitter, &mut rng);
        out.push((grid, [c.x, c.y, c.z]));
    }
    Ok(out)
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// Index in the run (0-based).
    pub index: usize,
    /// Grid position and the apple's start (world, its centre).
    pub grid: usize,
    pub apple: [f64; 3],
    pub outcome: Outcome,
    pub check: PlateCheck,
    /// How long the scripted session ran, s (0 if it failed to run): sim time in lockstep.
    pub seconds: f64,
    /// The wall-clock time the episode took, s.
    pub wall_seconds: f64,
    pub frames_published: u64,
    /// Why the scripted session failed, when it did (the episode is then a failure).
    pub session_error: Option<String>,
    /// The file the recorder closed.
    pub file: EpisodeSummary,
}

/// What a collection did.
#[derive(Debug, Clone)]
pub struct CollectReport {
    pub episodes: Vec<EpisodeRecord>,
    pub seconds: f64,
    pub messages_written: u64,
    pub messages_dropped: u64,
    pub malformed: u64,
}

impl CollectReport {
    pub fn successes(&self) -> usize {
        self.episodes
            .iter()
            .filter(|e| e.outcome == Outcome::Success)
            .count()
    }
}

/// Check the arguments and plan the episodes' positions (what `run` will record).
pub fn plan(a: &CollectArgs) -> Result<Vec<(usize, [f64; 3])>> {
    kubi_models::crop::check_image_size(a.width, a.height)
        .context("--width/--height: the models could not train on these images")?;
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if !(1.0..=1000.0).contains(&a.hmd.hz) {
        bail!("--hz must be within 1..1000 Hz");
    }
    if !(0.0..0.9).contains(&a.vary_pace)
        || !(0.0..0.9).contains(&a.vary_head_lag)
        || !(0.0..=1.0).contains(&a.vary_reaction)
    {
        bail!("--vary-pace and --vary-head-lag must be within 0..0.9, --vary-reaction 0..1");
    }
    if !(0.0..=5.0).contains(&a.reaction_s) {
        bail!("--reaction-s must be within 0..5 s");
    }
    if !((0.0..=0.1).contains(&a.perturb_m)
        && (0.0..=0.3).contains(&a.perturb_head_rad)
        && a.perturb_tau_s > 0.0
        && a.perturb_tau_s <= 10.0)
    {
        bail!(
            "--perturb-m must be within 0..0.1 m, --perturb-head-rad within 0..0.3 rad and \
             --perturb-tau-s within (0, 10] s"
        );
    }
    positions(a.episodes, &a.positions, a.seed, a.jitter)
}

/// Record `a.episodes` episodes; `on_episode` sees each as its file closes.
pub async fn run(
    a: &CollectArgs,
    on_episode: &mut (dyn FnMut(&EpisodeRecord) + Send),
) -> Result<CollectReport> {
    let plan = plan(a)?;
    let mode = if a.no_neck {
        OperatorMode::NoNeck
    } else {
        OperatorMode::Neck
    };
    let rec_link = Link::loopback()
        .await
        .context("opening the recorder's session")?;
    let rec_at = rec_link.locators().await;
    let mut rcfg = RecorderConfig::new(&a.robot, &a.out);
    rcfg.listen_for_control = false;
    let recorder = Recorder::start(&rec_link, rcfg)
        .await
        .context("starting the recorder")?;
    let events = recorder.events();
    let robot_link = Link::open(&LinkConfig::loopback_connect(&rec_at))
        .await
        .context("opening the robot's session")?;
    let mut both = robot_link.locators().await;
    both.extend(rec_at.iter().cloned());
    let operator_link = Link::open(&LinkConfig::loopback_connect(&both))
        .await
        .context("opening the operator's session")?;
    if !operator_link
        .wait_for_peers(2, Duration::from_secs(10))
        .await
    {
        bail!("the recorder, robot and operator sessions did not connect on loopback");
    }

    let t_all = Instant::now();
    let config = RobotConfig {
        robot: a.robot.clone(),
        width: a.width,
        height: a.height,
        ..Default::default()
    };
    let mut episodes = Vec::with_capacity(plan.len());
    let lockstep = !a.real_time;
    let done: std::collections::BTreeSet<usize> = if a.resume {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        set_aside_torn(&a.out)?;
        let lines = done_episodes(&a.out)?;
        if let Some(other) = lines.iter().find(|e| e.lockstep != lockstep) {
            let mode = |l: bool| if l { "lockstep" } else { "real time" };
            bail!(
                "--resume: episode {} in {} was recorded in {}, this run is in {}: one folder, \
                 one way of recording (use another --out, or {})",
                other.index,
                a.out.display(),
                mode(other.lockstep),
                mode(lockstep),
                if lockstep {
                    "add --real-time"
                } else {
                    "drop --real-time"
                }
            );
        }
        lines.iter().map(|e| e.index).collect()
    } else {
        Default::default()
    };
    let lines_path = a.out.join(EPISODES_FILE);
    let mut lines_file = if a.resume {
        let read = crate::jsonl::read::<EpisodeLine>(&lines_path, "an episode line")?;
        Some(crate::jsonl::open_append(&lines_path, &read)?)
    } else {
        None
    };
    for (k, &(grid, apple)) in plan.iter().enumerate() {
        if done.contains(&k) {
            continue;
        }
        let mut setup =
            SimSetup::desk(&config)?.with_apple(scene::apple_centre(apple[0], apple[1]));
        let clock = lockstep.then(|| {
            setup.agent.time = TimeMode::Lockstep;
            setup.agent.teleop_lockstep = Some(LOCKSTEP_PATIENCE);
            setup.start_ns = LOCKSTEP_START_NS;
            let period = |hz: f64| (1e9 / hz).round() as u64;
            LockstepClock {
                start_ns: LOCKSTEP_START_NS,
                frame_ns: period(a.hmd.hz),
                robot_tick_ns: period(setup.agent.state_hz),
                robot_camera_ns: period(setup.agent.camera_hz),
                patience: LOCKSTEP_PATIENCE,
            }
        });
        let t_episode = Instant::now();
        // What the recorder had before this episode's robot published anything.
        let recorded_before = recorder.report();
        let robot = SimRobot::start(&robot_link, setup).await?;
        let expert = a.expert_for(k);
        recorder.start_episode(EpisodeInfo {
            task: TASK.to_owned(),
            apple_position: Some(apple),
            operator_mode: mode,
            notes: format!(
                "kubi collect: scripted expert, seed {}, episode {}, grid {grid}, pace {:.3}, \
                 head lag {:.3} s, hand offset σ {} m, head offset σ {} rad, τ {} s, search {} rad/s, \
                 reaction {:.3} s",
                a.seed,
                k,
                expert.pace,
                expert.head_lag_s,
                expert.perturb.sigma_m,
                expert.perturb.head_rad,
                expert.perturb.tau_s,
                expert.search_rad_s,
                expert.reaction_s
            ),
        })?;
        let truth = robot.sim().clone();
        let session = SessionConfig {
            robot: a.robot.clone(),
            expert,
            model: config.model,
            display: a.hmd.display(),
            view: ViewMode::Decoupled,
            display_hz: a.hmd.hz,
            read_back_every: None,
            timeout: Duration::from_secs_f64(a.timeout),
            window: false,
            lockstep: clock,
        };
        let report = run_scripted(
            &operator_link,
            session,
            Box::new(move || truth.world().apple_position()),
            &mut |_, _| {},
        )
        .await;
        let check = robot.plate_check();
        let counters = robot.stats().snapshot();
        let frames_published = counters.frames_published;
        robot.stop()?;
        // A lockstep robot that stopped waiting for the operator (or dropped its messages)
        // ran on alone: that episode is not the seed's, whatever the plate says.
        let out_of_step =
            (counters.teleop_wait_timeouts + counters.teleop_far_ahead > 0).then(|| {
                format!(
                    "the lockstep robot lost the operator ({} wait timed out, {} messages \
                     stamped far ahead): the episode did not run in step",
                    counters.teleop_wait_timeouts, counters.teleop_far_ahead
                )
            });
        // Close the file only once the recorder has what the robot and the operator sent: its
        // session is a third one, and the last state, frame and command may still be on the
        // way when the operator's session ends. In lockstep nothing is dropped on the way, so
        // a message still missing after the wait is a failed episode; in real time the
        // streams may drop under load, and the wait is short.
        let sent = report.as_ref().ok().map(|r| {
            [
                (Topic::State, counters.states_published),
                (Topic::Stereo, counters.frames_published),
                (Topic::Command, r.app.commands),
                (Topic::Gaze, r.app.gaze),
                (Topic::Head, r.app.heads),
            ]
        });
        let missing = match &sent {
            Some(sent) => {
                let settle = if lockstep {
                    RECORDER_SETTLE
                } else {
                    Duration::from_secs(1)
                };
                recorder_caught_up(&recorder, &recorded_before, sent, settle).await
            }
            None => Vec::new(),
        };
        let out_of_step = out_of_step.or_else(|| {
            (lockstep && !missing.is_empty()).then(|| {
                format!(
                    "the recorder did not receive everything sent within \
                     {RECORDER_SETTLE:?} (missing: {}): the file is not the whole episode",
                    missing.join(", ")
                )
            })
        });
        let outcome = match (&report, &out_of_step) {
            (Ok(r), None) if r.finished && check.on_plate => Outcome::Success,
            _ => Outcome::Failure,
        };
        recorder.stop_episode(outcome)?;
        let mut file = wait_finished(&events, Duration::from_secs(10))
            .with_context(|| format!("episode {k}: the recorder did not close its file"))?;
        if a.resume {
            let kept = episode_file(&a.out, k);
            std::fs::rename(&file.path, &kept).with_context(|| {
                format!("renaming {} to {}", file.path.display(), kept.display())
            })?;
            file.path = kept;
        }
        let record = EpisodeRecord {
            index: k,
            grid,
            apple,
            outcome,
            check,
            seconds: report.as_ref().map_or(0.0, |r| r.duration_s),
            wall_seconds: t_episode.elapsed().as_secs_f64(),
            frames_published,
            session_error: report
                .as_ref()
                .err()
                .map(|e| format!("{e:#}"))
                .or(out_of_step),
            file,
        };
        if let Some(f) = lines_file.as_mut() {
            let line = EpisodeLine {
                index: k,
                grid,
                apple,
                seed: a.seed,
                no_neck: a.no_neck,
                outcome: format!("{outcome:?}").to_lowercase(),
                out_of_view_at_rest: Some(out_of_view_at_rest(&apple)),
                expert: Some(ExpertLine {
                    pace: expert.pace,
                    head_lag_s: expert.head_lag_s,
                    perturb_m: expert.perturb.sigma_m,
                    perturb_tau_s: expert.perturb.tau_s,
                    perturb_head_rad: expert.perturb.head_rad,
                    search_rad_s: expert.search_rad_s,
                    reaction_s: expert.reaction_s,
                }),
                lockstep,
                seconds: record.seconds,
                wall_seconds: Some(record.wall_seconds),
                frames: frames_published,
                file: record.file.path.display().to_string(),
                software: crate::software_version(),
            };
            crate::jsonl::append(f, &lines_path, &[line])?;
        }
        on_episode(&record);
        episodes.push(record);
        crate::release_freed_memory();
    }
    let rec = recorder.finish().context("closing the recorder")?;
    operator_link.close().await?;
    robot_link.close().await?;
    rec_link.close().await?;
    Ok(CollectReport {
        episodes,
        seconds: t_all.elapsed().as_secs_f64(),
        messages_written: rec.total_written(),
        messages_dropped: rec.total_dropped(),
        malformed: rec.topics.iter().map(|t| t.malformed).sum::<u64>(),
    })
}

/// The next episode the recorder closes, within `timeout` (a failure of the recorder is an
/// error).
/// How long a lockstep episode's end waits for the recorder to receive what was sent.
const RECORDER_SETTLE: Duration = Duration::from_secs(10);

/// Wait up to `within` until the recorder has received, since `before`, at least the `sent`
/// count of each topic and has written its queue; returns what is still missing then
/// (`"state 501 of 502"`, …), empty once it has caught up.
async fn recorder_caught_up(
    recorder: &Recorder,
    before: &RecorderReport,
    sent: &[(Topic, u64)],
    within: Duration,
) -> Vec<String> {
    let deadline = Instant::now() + within;
    loop {
        let now = recorder.report();
        let missing: Vec<String> = sent
            .iter()
            .filter_map(|&(t, n)| {
                let got = now
                    .topic(t)
                    .received
                    .saturating_sub(before.topic(t).received);
                (got < n).then(|| format!("{} {got} of {n}", t.name()))
            })
            .collect();
        if (missing.is_empty() && now.queued == 0) || Instant::now() >= deadline {
            return missing;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

pub(crate) fn wait_finished(
    events: &flume::Receiver<RecorderEvent>,
    timeout: Duration,
) -> Result<EpisodeSummary> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match events.recv_timeout(left) {
            Ok(RecorderEvent::Finished(s)) => return Ok(*s),
            Ok(RecorderEvent::Failed(e)) => bail!("recording failed: {e}"),
            Ok(_) => continue,
            Err(_) => bail!("no episode finished within {timeout:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_positions_cover_the_grid_before_repeating() {
        let p = positions(44, &[], 3, 0.0).unwrap();
        let mut grids: Vec<usize> = p.iter().map(|(g, _)| *g).collect();
        grids.sort_unstable();
        assert_eq!(grids, (0..44).collect::<Vec<_>>());
        assert_ne!(
            positions(5, &[], 3, 0.5).unwrap()[0].1,
            positions(5, &[], 4, 0.5).unwrap()[0].1
        );
    }

    #[test]
    fn jitter_stays_in_the_cell_and_given_positions_cycle() {
        let p = positions(6, &[7, 9], 1, 1.0).unwrap();
        assert_eq!(
            p.iter().map(|(g, _)| *g).collect::<Vec<_>>(),
            [7, 9, 7, 9, 7, 9]
        );
        for (g, c) in p {
            let cell = scene::GRID[g];
            assert!((c[0] - cell.x).abs() <= scene::GRID_PITCH / 2.0 + 1e-12);
            assert!((c[1] - cell.y).abs() <= scene::GRID_PITCH / 2.0 + 1e-12);
        }
        assert!(positions(1, &[44], 0, 0.0).is_err());
        assert!(positions(1, &[], 0, 1.5).is_err());
    }

    #[test]
    fn the_camera_size_must_hold_the_models_crop() {
        let args = |w: &str, h: &str| -> CollectArgs {
            crate::parse_args(&["--out", "/tmp/unused", "--width", w, "--height", h]).unwrap()
        };
        // The default 448×252 (crop 78) and sizes below the old fixed 224 are fine now.
        assert!(plan(&args("448", "252")).is_ok());
        assert!(plan(&args("320", "180")).is_ok());
        assert!(plan(&args("64", "64")).is_ok());
        // Too small a side, or a crop (224 at 1280) taller than the image.
        for (w, h) in [("63", "240"), ("1280", "200")] {
            let e = format!("{:#}", plan(&args(w, h)).unwrap_err());
            assert!(e.starts_with("--width/--height"), "{e}");
        }
        let e = format!("{:#}", plan(&args("1280", "200")).unwrap_err());
        assert!(e.contains("224×224") && e.contains("does not fit"), "{e}");
    }

    #[test]
    fn each_episodes_expert_varies_from_its_seed_within_the_asked_range() {
        let args = |extra: &[&str]| -> CollectArgs {
            let mut a = vec!["--out", "/tmp/unused", "--seed", "3"];
            a.extend_from_slice(extra);
            crate::parse_args(&a).unwrap()
        };
        // Unvaried: every episode on the default timetable, no hand offset.
        let plain = args(&[]);
        let base = ExpertConfig::default();
        for k in 0..5 {
            let e = plain.expert_for(k);
            assert_eq!((e.pace, e.head_lag_s), (base.pace, base.head_lag_s));
            assert_eq!(e.perturb.sigma_m, 0.0);
        }
        const VARIED: [&str; 6] = [
            "--vary-pace",
            "0.2",
            "--vary-head-lag",
            "0.3",
            "--perturb-m",
            "0.01",
        ];
        let varied = args(&VARIED);
        let e: Vec<ExpertConfig> = (0..40).map(|k| varied.expert_for(k)).collect();
        assert!(e.iter().all(|c| (0.8..1.2).contains(&c.pace)));
        assert!(e.iter().all(|c| (0.21..0.39).contains(&c.head_lag_s)));
        assert!(e.iter().all(|c| c.perturb.sigma_m == 0.01));
        let spread = |v: &[ExpertConfig], f: fn(&ExpertConfig) -> f64| {
            let v: Vec<f64> = v.iter().map(f).collect();
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(spread(&e, |c| c.pace) > 0.2 && spread(&e, |c| c.head_lag_s) > 0.1);
        assert!(
            e.iter()
                .all(|c| c.reaction_s == kubi_operator::expert::REACTION_S)
        );
        // A varied reaction time changes nothing else of an episode's expert.
        let reacting = args(
            &[
                &VARIED[..],
                &["--reaction-s", "0.3", "--vary-reaction", "0.5"],
            ]
            .concat(),
        );
        let r: Vec<ExpertConfig> = (0..40).map(|k| reacting.expert_for(k)).collect();
        assert!(r.iter().all(|c| (0.15..0.45).contains(&c.reaction_s)));
        assert!(spread(&r, |c| c.reaction_s) > 0.15);
        for (a, b) in e.iter().zip(&r) {
            assert_eq!(
                (a.pace, a.head_lag_s, a.seed),
                (b.pace, b.head_lag_s, b.seed)
            );
        }
        // The same seed and episode: the same expert, in every run.
        assert_eq!(varied.expert_for(7), args(&VARIED).expert_for(7));
        // Out-of-range options are refused before anything runs.
        for bad in [
            ["--vary-pace", "0.95"],
            ["--perturb-m", "0.5"],
            ["--perturb-tau-s", "0"],
            ["--reaction-s", "6"],
            ["--vary-reaction", "1.5"],
        ] {
            assert!(plan(&args(&bad)).is_err(), "{bad:?}");
        }
    }
}
