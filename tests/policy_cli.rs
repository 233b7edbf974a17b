//! End to end, in one process: `kubi run --sim --models DIR` and `kubi eval` (robot and
//! inference server or oracle in one process; the committed neck test models), called as the
//! library functions the CLI calls, asserted on their typed reports and `trials.jsonl`.
#![allow(clippy::unwrap_used)]

use kubi::Stop;
use kubi::eval::EvalArgs;
use kubi::eval::classify::Class;
use kubi::policy::RunArgs;

/// The real-time (paced) test takes this exclusively, the lock-stepped ones shared: a paced
/// robot starved of CPU by lock-stepped simulators beside it would miss its own deadlines.
static REAL_TIME: tokio::sync::RwLock<()> = tokio::sync::RwLock::const_new(());

/// A robot configuration on an ephemeral loopback port.
fn config(dir: &std::path::Path, robot: &str) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let config = dir.join("robot.toml");
    std::fs::write(
        &config,
        format!("robot = \"{robot}\"\n[link]\nlisten = [\"tcp/127.0.0.1:0\"]\n"),
    )
    .unwrap();
    config.to_string_lossy().into_owned()
}

fn models() -> String {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/testdata/neck")
        .to_string_lossy()
        .into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kubi_run_executes_the_served_policy() {
    let _alone = REAL_TIME.write().await;
    let dir = std::env::temp_dir().join(format!("kubi-run-cli-{}", std::process::id()));
    let config = config(&dir, "run-test");
    let models = models();
    let args: RunArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "neck",
        "--duration",
        "2",
        "--config",
        &config,
        "--models",
        &models,
    ])
    .unwrap();
    let mut started = None;
    let run = kubi::policy::run(&args, &Stop::new(), |b| {
        started = Some((b.config.robot.clone(), b.config.width, b.config.height));
    })
    .await
    .unwrap();
    // The bench took the models' image size and the configuration's name.
    assert_eq!(started, Some(("run-test".to_owned(), 320, 240)));
    assert!(run.counters.policy_replies >= 10, "{run:?}");
    assert_eq!(run.counters.policy_errors, 0, "{run:?}");
    assert!(run.counters.policy_steps > 0, "{run:?}");
    assert!(!run.interrupted);
    // 2 s at 125 Hz.
    assert_eq!(run.counters.ticks, 250, "{run:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kubi eval` with the served test models: a fresh simulator per trial (apple at the cell's
/// centre with `--jitter 0`), two robots at once, every observation answered in the
/// deterministic mode; one server per job (the default) and one shared server answering one
/// observation at a time (`--shared-server`) give the same records.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kubi_eval_runs_each_trial_from_a_fresh_sim() {
    let _shared = REAL_TIME.read().await;
    let dir = std::env::temp_dir().join(format!("kubi-eval-cli-{}", std::process::id()));
    let config = config(&dir, "eval-test");
    let models = models();
    let hash = kubi::eval::model_hash(std::path::Path::new(&models)).unwrap();
    assert_eq!(hash.len(), 64);
    let mut runs = Vec::new();
    for shared in [false, true] {
        let mut words = vec![
            "--sim",
            "--policy",
            "neck",
            "--positions",
            "5,30",
            "--seeds",
            "1001",
            "--trials",
            "1",
            "--jitter",
            "0",
            "--seconds",
            "1.5",
            "--jobs",
            "2",
            "--config",
            &config,
            "--models",
            &models,
        ];
        if shared {
            words.push("--shared-server");
        }
        let args: EvalArgs = kubi::parse_args(&words).unwrap();
        let mut seen = Vec::new();
        let report = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |t, p| {
            seen.push(t.plan.position);
            assert_eq!(p.to_run, 2);
        })
        .await
        .unwrap();
        seen.sort_unstable();
        assert_eq!(seen, [5, 30]);
        assert_eq!(report.trials.len(), 2);
        assert!(!report.interrupted);
        let mut robots = Vec::new();
        let mut records = report.records;
        for (r, position) in records.iter_mut().zip([5, 30]) {
            let cell = kubi_robot_model::scene::GRID[position];
            assert_eq!(r.position, position);
            assert_eq!(r.policy_hash, hash);
            // The apple started at that cell's centre, from a fresh simulator each time.
            assert!((r.apple_start[0] - cell.x).abs() < 1e-9, "{r:?}");
            assert!((r.apple_start[1] - cell.y).abs() < 1e-9, "{r:?}");
            // Lockstep: every observation sent and answered.
            let c = r.counters;
            assert!(c.policy_replies >= 40, "{r:?}");
            assert_eq!(c.policy_replies, c.policy_queries, "{r:?}");
            assert_eq!(c.policy_errors, 0, "{r:?}");
            // Random-weight test models do not solve the task.
            assert_ne!(r.class, Class::Success, "{r:?}");
            robots.push(std::mem::take(&mut r.robot));
            r.wall_s = 0.0;
        }
        robots.sort();
        assert_eq!(robots, ["eval-test-0", "eval-test-1"]);
        runs.push(records);
    }
    assert_eq!(runs[0], runs[1]);
    // A position off the grid is refused before anything runs.
    let bad: EvalArgs =
        kubi::parse_args(&["--sim", "--policy", "neck", "--positions", "44"]).unwrap();
    assert!(kubi::eval::eval_positions(&bad).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--out DIR`: each trial's line is written as it ends; a rerun skips the trials in the file
/// and runs a torn last line's trial again. With no policy server at all, every trial is
/// classified a safety hold (the policy stalled) from the robot's last state.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eval_results_resume_and_a_robot_without_a_server_holds() {
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-resume");
    let out = dir.path().join("results");
    let out_s = out.to_string_lossy().into_owned();
    let args: EvalArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "nobody",
        "--connect",
        "tcp/127.0.0.1:9",
        "--positions",
        "5,30",
        "--seeds",
        "1001",
        "--trials",
        "2",
        "--seconds",
        "1",
        "--jobs",
        "2",
        "--config",
        &config,
        "--out",
        &out_s,
    ])
    .unwrap();
    let first = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert_eq!(first.trials.len(), 4);
    assert_eq!(first.records.len(), 4);
    for r in &first.records {
        assert_eq!(r.class, Class::SafetyHold, "{r:?}");
        assert_eq!(r.counters.policy_replies, 0, "{r:?}");
        assert_eq!(r.policy_hash, "remote:nobody");
        let faults = r.end_faults.unwrap();
        assert_ne!(faults & kubi_protocol::messages::faults::POLICY_STALLED, 0);
    }
    let file = out.join("trials.jsonl");
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(text.lines().count(), 4);
    // Killed while writing the last line: half of it is there.
    let lines: Vec<&str> = text.lines().collect();
    let torn = format!(
        "{}\n{}\n{}\n{}",
        lines[0],
        lines[1],
        lines[2],
        &lines[3][..lines[3].len() / 2]
    );
    std::fs::write(&file, torn).unwrap();
    let mut started = None;
    let second = kubi::eval::eval(
        &args,
        &Stop::new(),
        |s| started = Some((s.planned, s.skipped, s.to_run, s.torn_bytes > 0)),
        &mut |_, _| {},
    )
    .await
    .unwrap();
    assert_eq!(started, Some((4, 3, 1, true)));
    assert_eq!(second.trials.len(), 1);
    let redone = second.trials[0].record.as_ref().unwrap();
    let lost: kubi::eval::results::TrialRecord = serde_json::from_str(lines[3]).unwrap();
    assert_eq!(redone.key(), lost.key());
    assert_eq!(second.records.len(), 4);
    let text = std::fs::read_to_string(&file).unwrap();
    assert_eq!(text.lines().count(), 4);
    assert!(text.ends_with('\n'));
    // A third run has nothing left to do and opens no simulator.
    let third = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert!(third.trials.is_empty());
    assert_eq!(third.summary().classes, [(Class::SafetyHold, 4)]);
    // Another --seconds into the same DIR is refused rather than mixed in.
    let mut longer = args.clone();
    longer.seconds = 2.0;
    let e = kubi::eval::eval(&longer, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap_err();
    assert!(format!("{e:#}").contains("another --out"), "{e:#}");
}

/// The deterministic mode repeats: the oracle on two jittered trials, two at a time, run twice,
/// gives the same records (class, counters, where the apple ended, bit for bit), stopped
/// mid-task (8 s: the apple in the gripper) where any difference would show.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_deterministic_mode_repeats_bit_for_bit() {
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-repeat");
    let mut runs = Vec::new();
    for k in 0..2 {
        let out = dir.path().join(format!("run{k}"));
        let args: EvalArgs = kubi::parse_args(&[
            "--sim",
            "--oracle",
            "--policy",
            "oracle",
            "--positions",
            "20",
            "--seeds",
            "1002",
            "--trials",
            "2",
            "--seconds",
            "8",
            "--jobs",
            "2",
            "--config",
            &config,
            "--out",
            &out.to_string_lossy(),
        ])
        .unwrap();
        let report = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
            .await
            .unwrap();
        let mut records = report.records;
        assert_eq!(records.len(), 2);
        for r in &mut records {
            assert!(r.lifted, "{r:?}");
            assert_eq!(r.counters.policy_errors, 0, "{r:?}");
            // What may differ: which job ran it, and how long it took.
            r.robot.clear();
            r.wall_s = 0.0;
        }
        runs.push(records);
    }
    assert_ne!(runs[0][0].apple_start, runs[0][1].apple_start);
    assert_eq!(runs[0], runs[1]);
}

/// `kubi eval --oracle` on grid 20 (in view) and 2 (out of view), their cells' centres, seed
/// 1001, 160×120 frames, two at a time, for `seconds`, with `extra` arguments.
fn oracle_on_20_and_2(config: &str, seconds: u32, extra: &[&str]) -> EvalArgs {
    let seconds = seconds.to_string();
    let mut words = vec![
        "--sim",
        "--oracle",
        "--policy",
        "oracle",
        "--positions",
        "20,2",
        "--seeds",
        "1001",
        "--trials",
        "1",
        "--jitter",
        "0",
        "--seconds",
        &seconds,
        "--jobs",
        "2",
        "--width",
        "160",
        "--height",
        "120",
        "--config",
        config,
    ];
    words.extend_from_slice(extra);
    kubi::parse_args(&words).unwrap()
}

/// The oracle policy (the scripted expert's own actions as chunks, from the sim's ground truth)
/// through the robot's real execution path — observation → chunk → executor and temporal
/// ensemble → IK → safety layer — picks the apple and places it, from a cell in view and from
/// one out of view at the rest pose, in the deterministic mode. It is the regression test of
/// execution, apart from learning, and of the classifier on real runs (both `success`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_oracle_policy_succeeds_through_the_executor_in_and_out_of_view() {
    let _shared = REAL_TIME.read().await;
    let dir = std::env::temp_dir().join(format!("kubi-oracle-{}", std::process::id()));
    let config = config(&dir, "oracle-test");
    let out = dir.join("results");
    let args = oracle_on_20_and_2(&config, 20, &["--out", &out.to_string_lossy()]);
    let out_of_view = kubi_robot_model::scene::out_of_view(&kubi_robot_model::scene::NECK_REST);
    assert!(!out_of_view.contains(&20) && out_of_view.contains(&2));
    let report = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert_eq!(report.records.len(), 2);
    for (r, in_view) in report.records.iter().zip([true, false]) {
        assert_eq!(r.in_view, in_view, "{r:?}");
        assert_eq!(r.class, Class::Success, "grid {}: {r:?}", r.position);
        assert!(r.lifted && r.min_tool_apple_m < 0.02, "{r:?}");
        // Every query answered; the workspace and keep-out boxes never stopped the arm.
        assert_eq!(r.counters.policy_errors, 0, "{r:?}");
        assert_eq!(r.end_safety.map(|s| s.workspace), Some(0), "{r:?}");
        assert_eq!(r.counters.policy_ik_failures, 0, "{r:?}");
    }
    let s = report.summary();
    assert_eq!((s.in_view, s.out_of_view), ((1, 1), (1, 1)));
    // Successes keep no recording under the default `--record failures`.
    assert!(report.records.iter().all(|r| r.recording.is_none()));
    let kept: Vec<_> = std::fs::read_dir(out.join("recordings")).unwrap().collect();
    assert!(kept.is_empty(), "{kept:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Fig. 6's data: `kubi eval --out DIR` with a learned policy served here writes
/// `DIR/gaze.jsonl`, one line per reply while the apple rests at its start. The apple at the
/// centre of grid 38 (the far row: the rest pose looks at the desk's far edge) is near the left
/// image's centre at the rest pose (16 px below it at 320×240, 6°), so the first reply's
/// true gaze is there; the random test models never reach the apple, so every reply has a
/// line. A rerun skips the trial and adds no line; when the trial's line is lost (killed
/// between the two files) its gaze lines are dropped and written again, the same bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eval_writes_the_predicted_and_true_gaze_while_the_apple_rests() {
    use kubi::eval::gaze::GazeLine;
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-gaze");
    let models = models();
    let out = dir.path().join("results");
    let out_s = out.to_string_lossy().into_owned();
    let args: EvalArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "neck",
        "--models",
        &models,
        "--width",
        "320",
        "--height",
        "240",
        "--positions",
        "38",
        "--seeds",
        "1001",
        "--trials",
        "1",
        "--jitter",
        "0",
        "--seconds",
        "2",
        "--jobs",
        "1",
        "--config",
        &config,
        "--out",
        &out_s,
    ])
    .unwrap();
    let mut gaze_path = None;
    let first = kubi::eval::eval(
        &args,
        &Stop::new(),
        |s| gaze_path = s.gaze.clone(),
        &mut |_, _| {},
    )
    .await
    .unwrap();
    let gaze_path = gaze_path.unwrap();
    assert_eq!(gaze_path, out.join("gaze.jsonl"));
    let record = first.records[0].clone();
    // The random models fail, and a failure keeps its recording (the default `--record
    // failures`): every frame and state the robot published, read back, closed as a failure.
    assert_ne!(record.class, Class::Success);
    let rel = record
        .recording
        .clone()
        .expect("a failed trial keeps its MCAP");
    assert!(
        rel.starts_with("recordings/deterministic-") && rel.ends_with("-g38-s1001-t0.mcap"),
        "{rel}"
    );
    let (mut frames, mut states) = (0u64, 0u64);
    let reader = kubi_record::EpisodeReader::open(&out.join(&rel)).unwrap();
    reader
        .messages(|m, _| match m {
            kubi_record::Recorded::Frame(..) => frames += 1,
            kubi_record::Recorded::State(..) => states += 1,
            _ => {}
        })
        .unwrap();
    assert_eq!(frames, record.counters.frames_published, "{record:?}");
    assert_eq!(states, record.counters.states_published, "{record:?}");
    assert!(frames >= 55, "{frames} frames in 2 s");
    let meta = reader.metadata().unwrap();
    assert_eq!(meta["kubi.episode_end"]["outcome"], "failure");
    assert!(meta["kubi.episode"]["notes"].contains("kubi eval trial"));
    // Nothing else is left in the folder (the recorder's own folder is gone).
    let left: Vec<_> = std::fs::read_dir(out.join("recordings")).unwrap().collect();
    assert_eq!(left.len(), 1, "{left:?}");
    let text = std::fs::read_to_string(&gaze_path).unwrap();
    let lines: Vec<GazeLine> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), first.gaze_lines);
    // The apple never moved: a line for every reply, in step order.
    let start = nalgebra::Vector3::from(record.apple_start);
    assert!((nalgebra::Vector3::from(record.apple_end) - start).norm() < 0.005);
    assert_eq!(
        lines.len() as u64,
        record.counters.policy_replies,
        "{record:?}"
    );
    assert!(lines.windows(2).all(|w| w[0].step < w[1].step));
    for l in &lines {
        assert_eq!(l.key(), record.key());
        assert_eq!((l.width, l.height, l.in_view), (320, 240, true));
        let numbers = [
            l.pred_left,
            l.pred_right,
            l.true_left,
            l.true_right,
            l.neck,
            [l.err_px, l.err_px_right],
            [l.ecc_deg, l.t],
        ];
        assert!(numbers.iter().flatten().all(|v| v.is_finite()), "{l:?}");
        assert!(l.err_px >= 0.0 && (0.0..90.0).contains(&l.ecc_deg), "{l:?}");
    }
    // The first frame is taken at the rest pose: the apple near the image's centre.
    let l0 = &lines[0];
    assert_eq!(l0.step, 0);
    let rest = kubi_robot_model::scene::NECK_REST;
    assert!((l0.neck[0] - rest.yaw).abs() < 1e-3 && (l0.neck[1] - rest.pitch).abs() < 1e-3);
    for p in [l0.true_left, l0.true_right] {
        assert!(
            (p[0] - 160.0).abs() < 20.0 && (p[1] - 120.0).abs() < 20.0,
            "{l0:?}"
        );
    }
    assert!(l0.ecc_deg < 8.0, "{l0:?}");
    // A rerun has nothing to run and adds no line.
    let again = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert!(again.trials.is_empty());
    assert_eq!(std::fs::read_to_string(&gaze_path).unwrap(), text);
    // Killed after the gaze lines, before the trial's line: the trial runs again, its old
    // lines are dropped and the new ones are the same.
    std::fs::write(out.join("trials.jsonl"), "").unwrap();
    let redone = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert_eq!(redone.trials.len(), 1);
    assert_eq!(std::fs::read_to_string(&gaze_path).unwrap(), text);
}

/// The true gaze is where the simulator draws the apple: its centre projected with the camera
/// model's intrinsics scaled to the image size (also for 320×240, not 16:9: the sim renders
/// the full 108°×57° at any size) lands within half a pixel of the rendered apple's centroid.
#[test]
fn the_true_gaze_is_where_the_sim_draws_the_apple() {
    use kubi_robot::hardware::StereoCamera;
    use kubi_robot::sim::{Sim, SimCamera, SimCameraConfig};
    use kubi_robot_model::scene::{self, Eye};
    let sim = Sim::load(0).unwrap();
    // Near the centre (grid 32) and 33° off the axis (grid 13).
    for position in [32, 13] {
        {
            let mut w = sim.world();
            w.set_apple(scene::GRID[position].apple_centre());
            w.set_neck(scene::NECK_REST);
            w.step_for(0.01);
        }
        let apple = sim.world().apple_position();
        for (width, height) in [(320, 240), (448, 252)] {
            let mut cam = SimCamera::new(&sim, SimCameraConfig { width, height }).unwrap();
            let img = cam.capture().unwrap();
            let k = kubi::eval::gaze::intrinsics_for(width, height);
            for (eye, im) in [(Eye::Left, &img.left), (Eye::Right, &img.right)] {
                // The apple's pixels: red well above green and blue (lit or shaded).
                let (mut sum, mut n) = ([0.0; 2], 0.0);
                for (i, px) in im.data.chunks_exact(3).enumerate() {
                    let [r, g, b] = [px[0], px[1], px[2]].map(u16::from);
                    if r > 25 && r > 3 * g && r > 3 * b {
                        sum[0] += (i % width as usize) as f64 + 0.5;
                        sum[1] += (i / width as usize) as f64 + 0.5;
                        n += 1.0;
                    }
                }
                let p = scene::project(&apple, &img.neck, eye, &k).unwrap();
                let err = (sum[0] / n - p.x).hypot(sum[1] / n - p.y);
                println!("grid {position} {width}×{height} {eye:?}: {err:.2} px over {n} px");
                assert!(
                    n > 50.0 && err < 0.5,
                    "grid {position} {width}×{height} {eye:?}: centroid {:?} of {n} px, \
                     projection {p}",
                    sum.map(|s| s / n)
                );
            }
        }
    }
}

/// `--oracle-neck` (a diagnosis): the models answer, the neck chunk is the scripted expert's.
/// Lock-stepped from grid 2 (out of view at rest), the neck moves exactly as under the oracle
/// itself, while the arm does what the random test models say (not the expert's reach); the
/// trials carry the hash `oracle-neck+<model hash>`, and `--oracle-neck` without `--models` is
/// refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oracle_neck_takes_the_neck_from_the_expert_and_the_arm_from_the_models() {
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "oracle-neck");
    let models = models();
    let common = [
        "--sim", "--config", &config, "--width", "320", "--height", "240",
    ];
    let run = |extra: Vec<&str>| {
        let words: Vec<&str> = common.iter().copied().chain(extra).collect();
        let args: RunArgs = kubi::parse_args(&words).unwrap();
        async move {
            let bench = kubi::policy::Bench::open_with(
                &args.robot,
                &Stop::new(),
                kubi::policy::BenchOptions {
                    jobs: 1,
                    mode: kubi::policy::Mode::Deterministic,
                    shared_server: false,
                    reply_delay_steps: 0,
                    inject: None,
                },
            )
            .await
            .unwrap();
            let spec = kubi::policy::EpisodeSpec {
                position: Some(2),
                duration: Some(1.5),
                ..Default::default()
            };
            let ep = bench.episode_on(0, &spec).await.unwrap();
            bench.close().await.unwrap();
            ep
        }
    };
    let oracle = run(vec!["--oracle", "--policy", "oracle"]).await;
    let hybrid = run(vec![
        "--models",
        &models,
        "--oracle-neck",
        "--policy",
        "hybrid",
    ])
    .await;
    for r in [&oracle, &hybrid] {
        assert_eq!(r.counters.policy_errors, 0, "{r:?}");
        assert!(r.counters.policy_replies >= 40, "{r:?}");
    }
    // The expert turns the head towards the apple at grid 2 in the first 1.5 s.
    assert!(oracle.motion.neck_rad > 0.2, "{:?}", oracle.motion);
    assert!(
        (hybrid.motion.neck_rad - oracle.motion.neck_rad).abs() < 1e-6,
        "neck {:?} vs the oracle's {:?}",
        hybrid.motion,
        oracle.motion
    );
    assert!(
        (hybrid.motion.tool_m - oracle.motion.tool_m).abs() > 1e-3,
        "the arm followed the expert: {:?} vs {:?}",
        hybrid.motion,
        oracle.motion
    );
    let hash = kubi::eval::policy_hash(
        &kubi::parse_args::<RunArgs>(&[
            "--sim",
            "--policy",
            "h",
            "--models",
            &models,
            "--oracle-neck",
        ])
        .unwrap()
        .robot,
    )
    .unwrap();
    let model = kubi::eval::model_hash(std::path::Path::new(&models)).unwrap();
    assert_eq!(hash, format!("oracle-neck+{model}"));
    assert!(kubi::parse_args::<RunArgs>(&["--sim", "--policy", "h", "--oracle-neck"]).is_err());
}

/// `kubi eval --reply-delay-steps K` (latency injection, deterministic mode only): each trial
/// line records K, exactly K more policy steps go uncovered than without it (the first reply
/// is filed K frames late; later replies still cover every step), a rerun into the same
/// `--out` with another K is refused, and so is K with the deployed mode.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_injected_reply_delay_is_recorded_and_shifts_coverage() {
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-delay");
    let eval = |delay: &str, out: &str, mode: &str, blend: &str| {
        let words = [
            "--blend",
            blend,
            "--sim",
            "--oracle",
            "--policy",
            "oracle",
            "--positions",
            "20",
            "--seeds",
            "1001",
            "--trials",
            "1",
            "--seconds",
            "2",
            "--jobs",
            "1",
            "--width",
            "160",
            "--height",
            "120",
            "--config",
            &config,
            "--mode",
            mode,
            "--reply-delay-steps",
            delay,
            "--out",
            out,
        ];
        let args: EvalArgs = kubi::parse_args(&words).unwrap();
        async move { kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {}).await }
    };
    let base = dir.path().join("k0").to_string_lossy().into_owned();
    let late = dir.path().join("k3").to_string_lossy().into_owned();
    let r0 = eval("0", &base, "deterministic", "ensemble")
        .await
        .unwrap()
        .records;
    let r3 = eval("3", &late, "deterministic", "ensemble")
        .await
        .unwrap()
        .records;
    assert_eq!((r0.len(), r3.len()), (1, 1));
    assert_eq!(r0[0].reply_delay_steps, None);
    assert_eq!(r3[0].reply_delay_steps, Some(3));
    assert_eq!(
        r3[0].counters.policy_uncovered,
        r0[0].counters.policy_uncovered + 3,
        "{:?} vs {:?}",
        r3[0].counters,
        r0[0].counters
    );
    let e = eval("0", &late, "deterministic", "ensemble")
        .await
        .unwrap_err();
    assert!(e.to_string().contains("--reply-delay-steps 3"), "{e}");
    let e = eval("3", &base, "deployed", "ensemble").await.unwrap_err();
    assert!(e.to_string().contains("deterministic"), "{e}");

    // Smoothness (issue #13): with the ensemble and no delay every commanding step files a new
    // chunk, so every measured step is a switch; synchronous execution at 3 frames of delay
    // switches once per 10-step chunk, and the oracle's reaching arm moves every step.
    let sm = r0[0].smoothness.expect("the trial's smoothness");
    assert!(sm.arm_steps > 20, "{sm:?}");
    assert_eq!(sm.arm_switches, sm.arm_steps, "{sm:?}");
    assert!(
        sm.arm_target_step_max_rad > 0.0 && sm.arm_jerk_max > 0.0,
        "{sm:?}"
    );
    let sync = dir.path().join("sync").to_string_lossy().into_owned();
    let rs = eval("3", &sync, "deterministic", "sync")
        .await
        .unwrap()
        .records;
    assert_eq!(rs[0].blend.as_deref(), Some("sync"));
    let ss = rs[0].smoothness.expect("the trial's smoothness");
    assert!(
        ss.arm_switches > 0 && ss.arm_switches * 8 <= ss.arm_steps,
        "one switch per chunk: {ss:?}"
    );
}

/// Issue #13: 400 ms of reply latency (12 frames, longer than the watchdog and than the 10-step
/// neck chunk) in the deterministic mode. The robot asks ahead, acts on the chunks it holds
/// while the next is on its way, and moves the neck to the expired neck chunks' endpoints: the
/// oracle still picks the apple, in view and out of view, with no gap and no stall after the
/// first chunk (before the first one it waits the 12 frames, without a hold).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_oracle_succeeds_through_400_ms_of_reply_latency() {
    let _shared = REAL_TIME.read().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-latency");
    let out = dir.path().join("k12").to_string_lossy().into_owned();
    let args = oracle_on_20_and_2(&config, 25, &["--reply-delay-steps", "12", "--out", &out]);
    let report = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {})
        .await
        .unwrap();
    assert_eq!(report.records.len(), 2);
    for r in &report.records {
        let c = &r.counters;
        assert_eq!(
            r.outcome, "success",
            "grid {}: {:?} {c:?}",
            r.position, r.class
        );
        assert_eq!((c.policy_gaps, c.policy_stalls), (0, 0), "{c:?}");
        assert!((13..=20).contains(&c.policy_waiting), "{c:?}");
        assert!(c.policy_neck_endpoint > 100, "{c:?}");
        assert!(c.policy_queries < c.frames_published / 2, "{c:?}");
    }
    assert!(report.records.iter().any(|r| !r.in_view));
}

/// Issue #13, deployed mode: `--inject-latency-ms` holds every reply of the policy served here
/// back, as a WAN would. The robot waits at rest until the first reply (at least 250 ms, 7
/// frames), never stalls (a reply late by the injected latency is not a dead server), and the
/// trial's line says what was injected; a rerun into the same `--out` with another latency is
/// refused, and the deterministic mode refuses the flag (its own is `--reply-delay-steps`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deployed_eval_injects_latency_into_the_served_replies() {
    let _alone = REAL_TIME.write().await;
    let dir = tempfile::tempdir().unwrap();
    let config = config(dir.path(), "eval-inject");
    let models = models();
    let out = dir.path().join("inject").to_string_lossy().into_owned();
    let eval = |mode: &str, ms: &str| {
        let words = [
            "--sim",
            "--models",
            &models,
            "--policy",
            "inject",
            "--positions",
            "20",
            "--seeds",
            "1001",
            "--trials",
            "1",
            "--seconds",
            "3",
            "--jobs",
            "1",
            "--config",
            &config,
            "--mode",
            mode,
            "--inject-latency-ms",
            ms,
            "--inject-jitter-ms",
            "20",
            "--record",
            "none",
            "--out",
            &out,
        ];
        let args: EvalArgs = kubi::parse_args(&words).unwrap();
        async move { kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |_, _| {}).await }
    };
    let r = eval("deployed", "250").await.unwrap().records;
    assert_eq!(r.len(), 1);
    let c = &r[0].counters;
    assert_eq!(r[0].injected_latency_ms, Some([250.0, 20.0]));
    assert!(c.policy_replies > 0, "{c:?}");
    assert!(c.policy_waiting >= 7, "waited for the first reply: {c:?}");
    assert_eq!(c.policy_stalls, 0, "{c:?}");
    let e = eval("deployed", "100").await.unwrap_err();
    assert!(e.to_string().contains("--inject-latency-ms 250"), "{e}");
    let e = eval("deterministic", "100").await.unwrap_err();
    assert!(e.to_string().contains("--reply-delay-steps"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listen_replaces_the_configured_listener() {
    use kubi::policy::{Bench, BenchOptions, Mode, RobotPolicyArgs};
    let _shared = REAL_TIME.read().await;
    // A loopback port that is taken: the configuration's listener cannot open there.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("robot.toml");
    std::fs::write(
        &config,
        format!("robot = \"listen-test\"\n[link]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n"),
    )
    .unwrap();
    let config = config.to_string_lossy().into_owned();
    let args = |extra: &[&str]| -> RobotPolicyArgs {
        let mut words = vec![
            "--sim", "--policy", "oracle", "--oracle", "--config", &config,
        ];
        words.extend_from_slice(extra);
        kubi::parse_args(&words).unwrap()
    };
    let options = BenchOptions {
        mode: Mode::Deterministic,
        ..BenchOptions::default()
    };
    let stop = Stop::new();
    let refused = Bench::open_with(&args(&[]), &stop, options).await;
    let why = format!("{:#}", refused.expect_err("the configured port is taken"));
    assert!(why.contains("opening the Zenoh session"), "{why}");
    let bench = Bench::open_with(&args(&["--listen", "tcp/127.0.0.1:0"]), &stop, options)
        .await
        .unwrap();
    let locators = bench.link().locators().await;
    assert!(!locators.is_empty(), "the session listens somewhere");
    assert!(
        locators.iter().all(|l| !l.ends_with(&format!(":{port}"))),
        "{locators:?} still has the configured port {port}"
    );
    bench.close().await.unwrap();
    drop(taken);
}
