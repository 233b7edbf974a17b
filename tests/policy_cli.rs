//! End to end: `kubi run --sim --models DIR` (robot and inference server in one process, the
//! committed neck test models) runs in policy mode for 2 s and reports replies executed.
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn kubi_run_executes_the_served_policy() {
    let dir = std::env::temp_dir().join(format!("kubi-run-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("robot.toml");
    std::fs::write(
        &config,
        "robot = \"run-test\"\n[link]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
    )
    .unwrap();
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/testdata/neck");
    let run = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args([
            "run",
            "--sim",
            "--policy",
            "neck",
            "--duration",
            "2",
            "--config",
        ])
        .arg(&config)
        .arg("--models")
        .arg(&models)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "kubi run failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let replies: u64 = stdout
        .split(" replies")
        .next()
        .and_then(|s| s.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(replies >= 10, "{stdout}");
    assert!(stdout.contains(" 0 errors"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kubi_eval_runs_each_grid_position_from_a_fresh_sim() {
    let dir = std::env::temp_dir().join(format!("kubi-eval-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("robot.toml");
    std::fs::write(
        &config,
        "robot = \"eval-test\"\n[link]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
    )
    .unwrap();
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/testdata/neck");
    let out = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args(["eval", "--sim", "--policy", "neck", "--positions", "5,30"])
        .args(["--seconds", "1.5", "--config"])
        .arg(&config)
        .arg("--models")
        .arg(&models)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "kubi eval failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for p in [5usize, 30] {
        let cell = kubi_robot::scene::GRID[p];
        let line = stdout
            .lines()
            .find(|l| l.starts_with(&format!("grid {p:2}:")))
            .unwrap_or_else(|| panic!("no line for grid {p}:\n{stdout}"));
        // The apple started in that cell.
        assert!(
            line.contains(&format!("started at {:.3}, {:.3}", cell.x, cell.y)),
            "{line}"
        );
    }
    // Random-weight test models do not solve the task.
    assert!(stdout.contains("success rate: 0/2"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}
