//! The regression test of the whole learned stack (issue #12): the committed cpu-profile
//! with-neck model (`models/trained/cpu/s18_lockstep_neck_6000`), served in this process through the real ONNX
//! Runtime, drives the real MuJoCo robot in the deterministic (lockstep) mode of `kubi eval` on
//! four fixed placements: two **wholly** out of view at the neck's rest pose (grid 0 and 3, the
//! nearest row: neither eye shows any of the apple), one partly (grid 7) and one in view (grid
//! 20). It must put the apple on the plate in at least three, one of them wholly out of view —
//! the paper's claim, that the active neck finds what the camera at rest cannot see: a change
//! to preprocessing, geometry, crops, the ensemble, the IK or the executor that breaks the
//! learned policy fails here. Deterministic: the same commit gives the same outcomes.
//!
//! The model is the experiment's cpu-profile recipe alone (`cargo xtask experiment`, 6000 steps
//! on a lockstep collection; 174/176 in Table I, docs/experiment.md, session 18). It succeeds on
//! all four (session 19, as the assembled `cpu/neck` of sessions 12–18 did). About a minute and
//! a half on two cores.

use std::path::PathBuf;

use kubi::Stop;
use kubi::eval::EvalArgs;

fn models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/trained/cpu/s18_lockstep_neck_6000")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_committed_with_neck_model_picks_the_apple_in_and_out_of_view() {
    let dir = models();
    assert!(
        dir.join("manifest.json").exists(),
        "{} is missing: the committed model is part of the repository",
        dir.display()
    );
    let dir = dir.to_string_lossy().into_owned();
    // Grid 0 and 3 start wholly out of view at the rest pose, 7 partly (scene::out_of_view), 20
    // in view; each apple at its cell's centre.
    let args: EvalArgs = kubi::parse_args(&[
        "--sim",
        "--policy",
        "regression",
        "--models",
        &dir,
        "--positions",
        "0,3,7,20",
        "--seeds",
        "7",
        "--trials",
        "1",
        "--jitter",
        "0",
        "--seconds",
        "25",
        "--jobs",
        "2",
        // Loopback on a port of the system's choosing (never the default 7447).
        "--listen",
        "tcp/127.0.0.1:0",
    ])
    .unwrap();
    let report = kubi::eval::eval(&args, &Stop::new(), |_| {}, &mut |t, _| println!("{t:?}"))
        .await
        .unwrap();
    assert_eq!(report.records.len(), 4);
    let out_of_view: Vec<_> = report.records.iter().filter(|r| !r.in_view).collect();
    assert_eq!(out_of_view.len(), 3, "grid 0, 3 and 7 start out of view");
    let wholly =
        |r: &&kubi::eval::results::TrialRecord| r.rest_visibility.iter().all(|v| v == "outside");
    let wholly_out: Vec<usize> = out_of_view
        .iter()
        .filter(|r| wholly(r))
        .map(|r| r.position)
        .collect();
    assert_eq!(
        wholly_out,
        vec![0, 3],
        "grid 0 and 3: neither eye sees the apple"
    );
    let wins: Vec<_> = report
        .records
        .iter()
        .filter(|r| r.outcome == "success")
        .map(|r| (r.position, r.in_view))
        .collect();
    println!("successes (position, in view): {wins:?}");
    assert!(
        wins.len() >= 3,
        "the learned policy succeeded on {} of 4: {:?}",
        wins.len(),
        report
            .records
            .iter()
            .map(|r| (r.position, r.class.name()))
            .collect::<Vec<_>>()
    );
    assert!(
        report
            .records
            .iter()
            .any(|r| r.outcome == "success" && wholly(&r)),
        "no success wholly out of view: the active neck did not find the apple"
    );
    // The safety layer's workspace and keep-out boxes (robot.toml's defaults) never had to
    // stop the learned arm: the task fits inside them.
    for r in &report.records {
        let safety = r.end_safety.expect("the last state arrived");
        assert_eq!(
            (safety.workspace, safety.joint_limit, safety.non_finite),
            (0, 0, 0),
            "grid {}: {safety:?}",
            r.position
        );
    }
}
