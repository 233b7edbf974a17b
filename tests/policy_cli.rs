//! End to end, in one process: `kubi run --sim --models DIR` and `kubi eval` (robot and
//! inference server in one process, the committed neck test models), called as the library
//! functions the CLI calls, asserted on their typed reports.
#![allow(clippy::unwrap_used)]

use kubi::Stop;
use kubi::policy::{EvalArgs, RunArgs};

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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kubi_eval_runs_each_grid_position_from_a_fresh_sim() {
    let dir = std::env::temp_dir().join(format!("kubi-eval-cli-{}", std::process::id()));
    let config = config(&dir, "eval-test");
    let models = models();
    let args: EvalArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "neck",
        "--positions",
        "5,30",
        "--seconds",
        "1.5",
        "--config",
        &config,
        "--models",
        &models,
    ])
    .unwrap();
    let mut seen = Vec::new();
    let report = kubi::policy::eval(&args, &Stop::new(), |_, _| {}, &mut |t| {
        seen.push(t.position)
    })
    .await
    .unwrap();
    assert_eq!(seen, [5, 30]);
    assert_eq!(report.trials.len(), 2);
    assert_eq!(report.interrupted_at, None);
    for t in &report.trials {
        let cell = kubi_robot_model::scene::GRID[t.position];
        let run = t.run.as_ref().unwrap();
        // The apple started in that cell, from a fresh simulator each time.
        assert!((run.apple_start[0] - cell.x).abs() < 1e-9, "{run:?}");
        assert!((run.apple_start[1] - cell.y).abs() < 1e-9, "{run:?}");
        assert!(run.counters.policy_replies > 0, "{run:?}");
    }
    // Random-weight test models do not solve the task.
    assert_eq!(report.successes(), 0);
    // A position off the grid is refused before anything runs.
    let bad: EvalArgs =
        kubi::parse_args(&["--sim", "--policy", "neck", "--positions", "44"]).unwrap();
    assert!(kubi::policy::eval_positions(&bad).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The oracle policy (the scripted expert's own actions as chunks, from the sim's ground truth)
/// through the robot's real execution path — observation → chunk → executor and temporal
/// ensemble → IK → safety layer — picks the apple and places it, from a cell in view and from
/// one out of view at the rest pose. It is the regression test of execution, apart from learning.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_oracle_policy_succeeds_through_the_executor_in_and_out_of_view() {
    let dir = std::env::temp_dir().join(format!("kubi-oracle-{}", std::process::id()));
    let config = config(&dir, "oracle-test");
    let args: EvalArgs = kubi::parse_args(&[
        "--sim",
        "--oracle",
        "--policy",
        "oracle",
        "--positions",
        "20,2",
        "--seconds",
        "20",
        "--width",
        "160",
        "--height",
        "120",
        "--config",
        &config,
    ])
    .unwrap();
    let out_of_view = kubi_robot_model::scene::out_of_view(&kubi_robot_model::scene::NECK_REST);
    assert!(!out_of_view.contains(&20) && out_of_view.contains(&2));
    let report = kubi::policy::eval(&args, &Stop::new(), |_, _| {}, &mut |_| {})
        .await
        .unwrap();
    for t in &report.trials {
        let run = t.run.as_ref().unwrap();
        assert!(t.success(), "grid {}: {run:?}", t.position);
        // Every query answered; the neck turned to the apple and back to the plate.
        assert_eq!(run.counters.policy_errors, 0, "{run:?}");
        assert_eq!(run.counters.policy_ik_failures, 0, "{run:?}");
        assert!(run.motion.neck_rad > 0.05, "{run:?}");
    }
    assert_eq!(report.successes(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}
