//! The tiny end-to-end loop of the models: `kubi collect` (`kubi::collect::run`) records scripted
//! demonstrations on the simulated robot → `kubi_train.recording` reads them back as training
//! data → `kubi_train.train` trains the small networks for a few steps from those recordings and
//! exports ONNX → `kubi serve` serves them in its own process → `kubi run --sim`
//! (`kubi::policy::run`) acts under the served policy over loopback Zenoh for a few seconds. The
//! Rust steps are asserted on their typed reports. Success at the task is not expected at this scale; that the
//! robot moves under the policy, with every query answered and nothing rejected, is.
//!
//! Needs PyTorch in `models/train/.venv` (`cargo xtask setup --train`), so it is `#[ignore]`d in
//! a plain `cargo test`; `cargo xtask test` installs PyTorch and runs it as its own step with
//! `--ignored` (built with everything else: a feature of its own would rebuild the `kubi` crate
//! and every test binary of it for this one step).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const WIDTH: &str = "448";
const HEIGHT: &str = "252";

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The training venv's Python, with torch importable (or a panic saying how to get it).
fn python() -> PathBuf {
    let py = root().join("models/train/.venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import torch, onnxruntime"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{} cannot import torch: run `cargo xtask setup --train` (the e2e loop trains models)",
        py.display()
    );
    py
}

fn run(cmd: &mut Command, what: &str) -> String {
    let t0 = Instant::now();
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("--- {what} ({:.1} s)\n{stdout}", t0.elapsed().as_secs_f64());
    assert!(out.status.success(), "{what} failed:\n{stdout}\n{stderr}");
    stdout
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PyTorch in models/train/.venv: `cargo xtask test` runs it (or add `-- --ignored`)"]
async fn collect_train_export_serve_act() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    let kubi = env!("CARGO_BIN_EXE_kubi");

    // 1. Scripted demonstrations, recorded (three grid positions in view at the rest pose).
    // In two runs with --resume: the second records only the episode the first did not.
    let rec_arg = rec.to_string_lossy().into_owned();
    let collect_args = |episodes: &str| -> kubi::collect::CollectArgs {
        kubi::parse_args(&[
            "--resume",
            "--episodes",
            episodes,
            "--robot",
            "e2e-collect",
            "--positions",
            "12,20,27",
            "--seed",
            "0",
            "--width",
            WIDTH,
            "--height",
            HEIGHT,
            "--hmd-width",
            "360",
            "--hmd-height",
            "400",
            "--timeout",
            "60",
            "--out",
            &rec_arg,
        ])
        .unwrap()
    };
    let t0 = Instant::now();
    let first = kubi::collect::run(&collect_args("2"), &mut |e| println!("{e:?}"))
        .await
        .unwrap();
    let second = kubi::collect::run(&collect_args("3"), &mut |e| println!("{e:?}"))
        .await
        .unwrap();
    println!("--- kubi collect ({:.1} s)", t0.elapsed().as_secs_f64());
    assert_eq!(
        second.episodes.len(),
        1,
        "the resumed run redid recorded episodes"
    );
    let episodes: Vec<_> = first.episodes.iter().chain(&second.episodes).collect();
    assert_eq!(
        episodes
            .iter()
            .map(|e| (e.index, e.grid))
            .collect::<Vec<_>>(),
        [(0, 12), (1, 20), (2, 27)]
    );
    for e in &episodes {
        assert_eq!(e.file.path, kubi::collect::episode_file(&rec, e.index));
        assert!(e.file.path.exists(), "{e:?}");
        assert!(e.frames_published > 100, "{e:?}");
    }
    assert_eq!(first.messages_dropped + second.messages_dropped, 0);
    let lines = kubi::collect::done_episodes(&rec).unwrap();
    assert_eq!(lines.iter().map(|l| l.index).collect::<Vec<_>>(), [0, 1, 2]);
    assert!(
        lines
            .iter()
            .all(|l| l.outcome == "success" && l.out_of_view_at_rest == Some(false))
    );
    let files: Vec<_> = std::fs::read_dir(&rec)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 3, "one file per episode");

    // 2. The recordings as the trainer sees them.
    let out = run(
        Command::new(&py)
            .current_dir(root().join("models/train"))
            .args(["-m", "kubi_train.recording", "--outcomes", "all"])
            .arg(&rec),
        "kubi_train.recording",
    );
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["image_size"], serde_json::json!([448, 252]));
    for s in v["summaries"].as_array().unwrap() {
        // ~10 s episodes at 30 Hz.
        assert!(s["frames"].as_u64().unwrap() >= 100, "{s}");
        // Forward kinematics of the recorded joints with the mount from /tf reproduces every
        // recorded end-effector pose: the arm actions built from the commands are in the frame
        // of the states.
        assert!(s["fk_check_m"].as_f64().unwrap() < 1e-5, "{s}");
        // The operator app sent a gaze for most frames, after each frame was captured.
        assert!(s["gaze_valid"].as_f64().unwrap() > 0.5, "{s}");
        assert!(s["gaze_frame_age_ms"].as_f64().unwrap() > 0.0, "{s}");
        assert_eq!(s["operator_mode"], "neck");
    }

    // 3. Train the small networks from the recordings, export, check the export. No frames
    // held in memory: every episode's JPEGs go through the memory-mapped path a large set takes.
    let train_dir = dir.path().join("train");
    let out = run(
        Command::new(&py)
            .current_dir(root().join("models/train"))
            .args([
                "-m",
                "kubi_train.train",
                "--outcomes",
                "all",
                "--size",
                "small",
            ])
            .args([
                "--steps",
                "40",
                "--batch",
                "4",
                "--threads",
                "2",
                "--log-every",
                "10",
            ])
            .args(["--frames-memory-gib", "0"])
            .arg("--data")
            .arg(&rec)
            .arg("--out")
            .arg(&train_dir),
        "kubi_train.train",
    );
    assert!(out.contains("3 episodes' frames memory-mapped"), "{out}");
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(train_dir.join("metrics.json")).unwrap()).unwrap();
    let log = metrics["log"].as_array().unwrap();
    let (first, last) = (&log[0], &log[log.len() - 1]);
    assert_eq!(last["step"], 40);
    // The coarse gaze starts near ln 256 and learns where the operator looks.
    assert!(
        last["coarse"].as_f64().unwrap() < first["coarse"].as_f64().unwrap(),
        "coarse gaze loss did not fall: {first} → {last}"
    );
    let onnx = train_dir.join("onnx");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(onnx.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["image"]["width"], 448);
    assert_eq!(manifest["image"]["height"], 252);
    assert_eq!(
        manifest["info"]["trained_on"].as_str().unwrap(),
        rec.to_str().unwrap()
    );

    // 4. Serve in its own process; the robot connects to it over loopback.
    let mut serve = Command::new(kubi)
        .args(["serve", "--name", "e2e", "--listen", "tcp/127.0.0.1:0"])
        .args(["--duration", "120"])
        .arg("--models")
        .arg(&onnx)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(serve.stdout.take().unwrap()).lines();
    let banner = lines.next().unwrap().unwrap();
    println!("--- kubi serve\n{banner}");
    let locator = banner
        .split(" on ")
        .nth(1)
        .and_then(|s| s.split([',', ' ']).next())
        .unwrap_or_else(|| panic!("no locator in {banner:?}"))
        .to_owned();
    assert!(locator.starts_with("tcp/127.0.0.1:"), "{locator}");

    let config = dir.path().join("robot.toml");
    std::fs::write(
        &config,
        "robot = \"e2e-run\"\n[link]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
    )
    .unwrap();
    let config_arg = config.to_string_lossy().into_owned();
    let args: kubi::policy::RunArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "e2e",
        "--duration",
        "5",
        "--width",
        WIDTH,
        "--height",
        HEIGHT,
        "--connect",
        &locator,
        "--config",
        &config_arg,
    ])
    .unwrap();
    let t0 = Instant::now();
    let ran = kubi::policy::run(&args, &kubi::Stop::new(), |_| {}).await;
    let _ = serve.kill();
    let _ = serve.wait();
    let ran = ran.unwrap();
    println!(
        "--- kubi run ({:.1} s)\n{ran:?}",
        t0.elapsed().as_secs_f64()
    );
    assert!(t0.elapsed() < Duration::from_secs(60));
    // 5 s of 30 Hz frames, one query in flight: a reply per small-model inference (~10 ms).
    assert!(ran.counters.policy_replies >= 30, "{ran:?}");
    assert_eq!(ran.counters.policy_errors, 0, "{ran:?}");
    assert!(ran.counters.policy_steps >= 60, "{ran:?}");
    // Trained on demonstrations, the policy's targets are poses the arm can reach and neck
    // motions the expert made: the robot moves.
    assert!(
        ran.motion.neck_rad > 0.01 || ran.motion.tool_m > 0.005,
        "the robot did not move under the policy: {ran:?}"
    );
}
