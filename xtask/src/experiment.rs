//! `cargo xtask experiment`: the paper's experiment (issue #12) as one resumable command —
//! collect the with-neck and the no-neck demonstrations, train and export both models,
//! evaluate them and the scripted expert, write the report.
//!
//! Each stage is a plain command of the project (`kubi collect --resume`, `python -m
//! kubi_train.train --resume`, `kubi eval --out`, `python -m kubi_train.report`) that itself
//! goes on where it stopped (per episode, per checkpoint, per trial), so a run interrupted at
//! any point is continued by running the same command again. `DIR/stages.json` says what
//! produced each stage: the command line, the git commit, start time and wall time.
//!
//! The run uses its own copy of the `kubi` binary (`DIR/bin/kubi`, copied at each start), so
//! rebuilding the checkout while a stage runs does not pull the binary from under it. With
//! `--jobs` ≥ 2 the two collections run at once (one simulator each), and so do the two
//! trainings (each with `jobs / 2` torch threads); their output goes to `DIR/logs/<stage>.log`.
//!
//! Must not: hold any logic of the stages themselves (it only sequences commands and records
//! what ran), download anything (setup does, before), or decide an outcome.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};

use crate::env::Layout;
use crate::pins;
use crate::run;

/// What a profile sizes.
#[derive(Debug, Clone)]
pub struct Profile {
    pub name: &'static str,
    pub width: u32,
    pub height: u32,
    pub hmd: (u32, u32),
    pub episodes_neck: usize,
    pub episodes_no_neck: usize,
    pub size: &'static str,
    pub steps: u32,
    pub batch: u32,
    pub lr: f64,
    pub eval_seconds: f64,
    /// The scripted expert's variation in collection (`kubi collect` options): per-episode pace
    /// and head lag, and the hand's smooth offset (docs/experiment.md says why).
    pub collect_extra: &'static [&'static str],
    /// Training options beyond size, steps, batch and lr (neck weighting, state noise).
    pub train_extra: &'static [&'static str],
}

/// The expert's variation in both profiles' collections.
const VARIED_EXPERT: &[&str] = &[
    "--vary-pace",
    "0.2",
    "--vary-head-lag",
    "0.3",
    "--perturb-m",
    "0.015",
    "--perturb-tau-s",
    "0.6",
    // The head searches for an apple it cannot see yet (the default of `kubi collect`; named
    // here so stages.json shows it): session 8's neck, taught by an expert that turned straight
    // to apples beyond the view, turned the wrong way (docs/experiment.md, session 9).
    "--search-rad-s",
    "0.6",
    // The operator's reaction time after the first frame on display, 0.1–0.4 s (the default
    // of `kubi collect` is 0.25 s; varied here): before session 12 the scripted operator moved
    // before any frame was shown, so no episode's first frame showed the robot at rest, the
    // state every trial starts from (docs/experiment.md, session 12).
    "--reaction-s",
    "0.25",
    "--vary-reaction",
    "0.6",
    // No head offset (`--perturb-head-rad`): session 6's run B with it did worse than run A
    // without (docs/experiment.md); it stays an option of `kubi collect`.
];

/// Neck weighting, state noise and the gaze nets' translation augmentation, in both profiles'
/// training. The augmentation (session 10): demonstrations show the apple almost only near the
/// image centre (the expert fixates it), so the gaze nets missed it at the bottom edge, where the
/// learned neck brings it first; fine-tuned with it, the session 9 model went from 0/4 to 4/4 on
/// the wholly out-of-view probe cells (docs/experiment.md, session 10). The consistent neck noise
/// (session 11): the neck's noise also moves ACT's gaze inputs where the apple would then show,
/// so the pair still points at one apple; an ACT trained with it had no `grasp_missed` in a
/// whole pass against the committed model's 6 (its other failures are ACT not starting, which
/// its neighbours without it share).
const ROBUST_TRAINING: &[&str] = &[
    "--neck-weighting",
    "0.01",
    "--state-noise-gaze-px",
    "4",
    "--state-noise-neck-rad",
    "0.02",
    "--state-noise-consistent",
    "--gaze-shift-prob",
    "0.5",
];

impl Profile {
    /// `cpu`: what a 2-core machine renders, trains and evaluates in hours (docs/experiment.md
    /// says why each number). `full`: the paper's sizes on a CUDA GPU.
    pub fn named(name: &str) -> Result<Profile> {
        Ok(match name {
            "cpu" => Profile {
                name: "cpu",
                width: 448,
                height: 252,
                hmd: (360, 400),
                episodes_neck: 220,
                episodes_no_neck: 220,
                size: "cpu",
                steps: 6000,
                batch: 16,
                lr: 1e-3,
                eval_seconds: 25.0,
                collect_extra: VARIED_EXPERT,
                train_extra: ROBUST_TRAINING,
            },
            "full" => Profile {
                name: "full",
                width: 1280,
                height: 720,
                hmd: (1440, 1600),
                episodes_neck: 321,
                episodes_no_neck: 293,
                size: "full",
                steps: 20000,
                batch: 32,
                lr: 1e-4,
                eval_seconds: 25.0,
                collect_extra: VARIED_EXPERT,
                train_extra: ROBUST_TRAINING,
            },
            other => bail!("--profile {other}: expected cpu or full"),
        })
    }
}

/// Options of one experiment run.
#[derive(Debug, Clone)]
pub struct Options {
    pub out: PathBuf,
    pub profile: Profile,
    pub jobs: usize,
    /// Stages to run (all when empty): collect, train, eval, report.
    pub stages: Vec<String>,
    /// Evaluation modes (deterministic, deployed).
    pub modes: Vec<String>,
    /// Evaluation subset (empty: the protocol's 44 × 2 × 2).
    pub positions: Option<String>,
    pub seeds: Option<String>,
    pub trials: Option<u32>,
    /// Training steps instead of the profile's.
    pub steps: Option<u32>,
    /// Rows to run (`neck`, `no_neck`, `expert`; all when empty). `neck` and `no_neck` are
    /// collected, trained and evaluated; `expert` (the scripted expert as an oracle policy,
    /// the ceiling) is only evaluated.
    pub variants: Vec<String>,
}

/// How often an evaluation stage killed by a signal is started (it resumes each time).
const EVAL_ATTEMPTS: u32 = 4;

/// One stage's provenance in `stages.json` (each run of a stage, a resumed one too, adds its
/// own entry: `train_neck`, `train_neck#2`, …).
fn record(out: &Path, name: &str, cmd: &Command, secs: f64, ok: bool) -> Result<()> {
    let path = out.join("stages.json");
    let mut all: serde_json::Map<String, serde_json::Value> = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let started = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64() - secs)
        .unwrap_or(0.0);
    let mut key = name.to_owned();
    let mut n = 1;
    while all.contains_key(&key) {
        n += 1;
        key = format!("{name}#{n}");
    }
    all.insert(
        key,
        serde_json::json!({
            "command": run::display(cmd),
            "wall_s": (secs * 10.0).round() / 10.0,
            "started_unix_s": started.round(),
            "ok": ok,
            // The checkout's commit when the stage ended, and the version of the binary that
            // ran it (its commit, `-dirty` for uncommitted sources): they differ when the
            // checkout moved on while the stage ran.
            "git": git_head(out),
            "kubi_version": std::fs::read_to_string(out.join("bin/kubi.version"))
                .map(|v| v.trim().to_owned())
                .unwrap_or_default(),
        }),
    );
    let text = serde_json::to_string_pretty(&all)? + "\n";
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

fn git_head(dir: &Path) -> String {
    let mut cmd = Command::new("git");
    cmd.args(["rev-parse", "HEAD"]);
    if let Some(parent) = dir.parent() {
        cmd.current_dir(parent);
    }
    run::capture(&mut cmd)
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

fn want(o: &Options, stage: &str) -> bool {
    o.stages.is_empty() || o.stages.iter().any(|s| s == stage)
}

/// Stages that run at once, each with its output in `DIR/logs/<name>.log`; every stage is
/// waited for and recorded, and the group fails if any stage failed.
fn run_group(out: &Path, group: Vec<(String, Command)>) -> Result<()> {
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let mut running = Vec::new();
    for (name, mut cmd) in group {
        let log = logs.join(format!("{name}.log"));
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("opening {}", log.display()))?;
        cmd.stdout(file.try_clone()?).stderr(file);
        println!(
            "\n==> experiment stage {name} (at once with the others; log {})",
            log.display()
        );
        let child = cmd
            .spawn()
            .with_context(|| format!("starting {}", run::display(&cmd)))?;
        running.push((name, cmd, child, Instant::now()));
    }
    // Each stage's own wall time: poll them all, record each as it ends.
    let mut failed = Vec::new();
    while !running.is_empty() {
        let mut i = 0;
        while i < running.len() {
            let status = match running[i].2.try_wait() {
                Ok(None) => {
                    i += 1;
                    continue;
                }
                Ok(Some(s)) => s.success(),
                Err(_) => false,
            };
            let (name, cmd, _, t) = running.swap_remove(i);
            let secs = t.elapsed().as_secs_f64();
            record(out, &name, &cmd, secs, status)?;
            println!(
                "<== {name}: {} in {secs:.0} s",
                if status { "ok" } else { "FAILED" }
            );
            if !status {
                failed.push(name);
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    if !failed.is_empty() {
        bail!(
            "stage(s) {} failed (logs in {}); rerun the same command to go on where it stopped",
            failed.join(", "),
            logs.display()
        );
    }
    Ok(())
}

/// Copy `kubi` into `DIR/bin/kubi` and return the copy's path.
fn own_binary(out: &Path, kubi: &Path) -> Result<PathBuf> {
    let dir = out.join("bin");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let copy = dir.join("kubi");
    // Write beside and rename, so a stage still running an older copy keeps its file.
    let tmp = dir.join("kubi.tmp");
    std::fs::copy(kubi, &tmp)
        .with_context(|| format!("copying {} to {}", kubi.display(), tmp.display()))?;
    std::fs::rename(&tmp, &copy)
        .with_context(|| format!("renaming {} to {}", tmp.display(), copy.display()))?;
    let version = run::capture(Command::new(&copy).arg("--version")).unwrap_or_default();
    std::fs::write(dir.join("kubi.version"), version.trim())
        .with_context(|| format!("writing {}", dir.join("kubi.version").display()))?;
    Ok(copy)
}

/// Run the experiment's stages in order; each skips or resumes what is already done.
pub fn run(layout: &Layout, kubi: &Path, o: &Options) -> Result<()> {
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    let named = |v: &str| o.variants.is_empty() || o.variants.iter().any(|w| w == v);
    let mut episodes = Vec::new();
    if named("neck") {
        episodes.push(format!("with neck {}", o.profile.episodes_neck));
    }
    if named("no_neck") {
        episodes.push(format!("without {}", o.profile.episodes_no_neck));
    }
    println!(
        "experiment: profile {} ({}×{}, episodes: {}; {} training steps) into {}",
        o.profile.name,
        o.profile.width,
        o.profile.height,
        if episodes.is_empty() {
            "none (the expert's row only)".to_owned()
        } else {
            episodes.join(", ")
        },
        o.steps.unwrap_or(o.profile.steps),
        o.out.display()
    );
    let out = o.out.canonicalize()?;
    let kubi = &own_binary(&out, kubi)?;
    let p = &o.profile;
    let parallel = o.jobs >= 2;
    let python = layout.path(pins::VENV_DIR).join("bin/python");
    let stage = |name: &str, mut cmd: Command| -> Result<()> {
        layout.apply(&mut cmd);
        println!("\n==> experiment stage {name}");
        let t = Instant::now();
        let ok = run::status(&mut cmd)?;
        let secs = t.elapsed().as_secs_f64();
        record(&out, name, &cmd, secs, ok)?;
        println!(
            "<== {name}: {} in {secs:.0} s",
            if ok { "ok" } else { "FAILED" }
        );
        if !ok {
            bail!("stage {name} failed; rerun the same command to go on where it stopped");
        }
        Ok(())
    };
    // An evaluation that a signal killed is run again (it resumes from its trials.jsonl): Mesa's
    // llvmpipe crashed in a simulator's camera thread about once in a few hundred trials with
    // two simulators at once until session 20's lock (docs/evaluation.md, "A known crash");
    // kept for whatever else kills one. A plain failure is not retried.
    let eval_stage = |name: &str, mut cmd: Command| -> Result<()> {
        use std::os::unix::process::ExitStatusExt;
        layout.apply(&mut cmd);
        for attempt in 1..=EVAL_ATTEMPTS {
            println!("\n==> experiment stage {name} (attempt {attempt} of {EVAL_ATTEMPTS})");
            println!("$ {}", run::display(&cmd));
            let t = Instant::now();
            let status = cmd
                .status()
                .with_context(|| format!("could not start `{}`", run::display(&cmd)))?;
            let secs = t.elapsed().as_secs_f64();
            record(&out, name, &cmd, secs, status.success())?;
            if status.success() {
                println!("<== {name}: ok in {secs:.0} s");
                return Ok(());
            }
            match status.signal() {
                Some(sig) if attempt < EVAL_ATTEMPTS => {
                    println!("<== {name}: killed by signal {sig} after {secs:.0} s; resuming it");
                }
                _ => bail!("stage {name} failed; rerun the same command to go on where it stopped"),
            }
        }
        bail!("stage {name} was killed {EVAL_ATTEMPTS} times; rerun the same command to go on")
    };
    let size = [
        "--width".to_owned(),
        p.width.to_string(),
        "--height".to_owned(),
        p.height.to_string(),
    ];
    let variants: Vec<_> = [
        ("neck", 1u64, p.episodes_neck),
        ("no_neck", 2, p.episodes_no_neck),
    ]
    .into_iter()
    .filter(|(v, _, _)| named(v))
    .collect();
    let model_dir = |v: &str| out.join("train").join(v).join("onnx");
    let trained = |v: &str| model_dir(v).join("manifest.json").exists();
    if want(o, "collect") {
        let mut group = Vec::new();
        for &(v, seed, episodes) in &variants {
            // A variant whose model is trained needs no data: the collection is not
            // committed (gigabytes of frames), the model is, so a later session on another
            // machine goes on from the model.
            if trained(v) {
                println!(
                    "collect {v}: its model in {} exists, skipped",
                    model_dir(v).display()
                );
                continue;
            }
            let mut cmd = Command::new(kubi);
            cmd.args([
                "collect",
                "--resume",
                "--robot",
                &format!("collect-{}", v.replace('_', "-")),
            ])
            .args([
                "--episodes",
                &episodes.to_string(),
                "--seed",
                &seed.to_string(),
            ])
            .args(size.iter())
            .args([
                "--hmd-width",
                &p.hmd.0.to_string(),
                "--hmd-height",
                &p.hmd.1.to_string(),
            ])
            .args(p.collect_extra.iter())
            .arg("--out")
            .arg(out.join("collect").join(v));
            if v == "no_neck" {
                cmd.arg("--no-neck");
            }
            if parallel {
                layout.apply(&mut cmd);
                group.push((format!("collect_{v}"), cmd));
            } else {
                stage(&format!("collect_{v}"), cmd)?;
            }
        }
        run_group(&out, group)?;
    }
    if want(o, "train") {
        let mut group = Vec::new();
        // The torch threads are shared among the trainings that run at once.
        let at_once = variants
            .iter()
            .filter(|(v, _, _)| !trained(v))
            .count()
            .max(1);
        for &(v, _, _) in &variants {
            let dir = out.join("train").join(v);
            if trained(v) {
                println!("train {v}: {} exists, skipped", dir.join("onnx").display());
                continue;
            }
            let mut cmd = Command::new(&python);
            cmd.current_dir(layout.path("models/train"))
                .args(["-m", "kubi_train.train", "--resume", "--size", p.size])
                .arg("--data")
                .arg(out.join("collect").join(v))
                .arg("--out")
                .arg(&dir)
                .args(["--steps", &o.steps.unwrap_or(p.steps).to_string()])
                .args(["--batch", &p.batch.to_string(), "--lr", &p.lr.to_string()])
                .args(["--log-every", "50"])
                .args(p.train_extra.iter());
            if v == "no_neck" {
                // The paper's no-neck set leaves out what its operator could not see.
                cmd.args(["--no-neck", "--drop-out-of-view"]);
            }
            if parallel {
                cmd.args(["--threads", &(o.jobs / at_once).max(1).to_string()]);
                layout.apply(&mut cmd);
                group.push((format!("train_{v}"), cmd));
            } else {
                stage(&format!("train_{v}"), cmd)?;
            }
        }
        run_group(&out, group)?;
    }
    if want(o, "eval") {
        for mode in &o.modes {
            let rows = std::iter::once("expert")
                .filter(|v| named(v))
                .chain(variants.iter().map(|(v, _, _)| *v));
            for row in rows {
                let mut cmd = Command::new(kubi);
                cmd.args(["eval", "--sim", "--mode", mode])
                    .args(["--seconds", &p.eval_seconds.to_string()])
                    .args(["--jobs", &o.jobs.to_string()])
                    .arg("--out")
                    .arg(out.join("eval").join(row).join(mode));
                if row == "expert" {
                    cmd.args(["--oracle", "--policy", "oracle"])
                        .args(size.iter());
                } else {
                    cmd.args(["--policy", &row.replace('_', "-")])
                        .arg("--models")
                        .arg(out.join("train").join(row).join("onnx"));
                }
                if let Some(s) = &o.positions {
                    cmd.args(["--positions", s]);
                }
                if let Some(s) = &o.seeds {
                    cmd.args(["--seeds", s]);
                }
                if let Some(t) = o.trials {
                    cmd.args(["--trials", &t.to_string()]);
                }
                eval_stage(&format!("eval_{row}_{mode}"), cmd)?;
            }
        }
    }
    if want(o, "report") {
        let mut cmd = Command::new(&python);
        cmd.current_dir(layout.path("models/train"))
            .args(["-m", "kubi_train.report"])
            .arg(&out);
        stage("report", cmd)?;
    }
    Ok(())
}
