//! End to end: recording, replay and repair over real Zenoh on loopback (tcp/127.0.0.1:0,
//! multicast scouting off) with the real MuJoCo robot and real MCAP files read back.
//!
//! - A simulated teleoperation episode (the MuJoCo robot agent and a scripted operator sending
//!   commands, gaze and head pose as the operator app does) is recorded in process;
//!   every message the publishers counted is in the file, log times go forward per channel,
//!   images decode, the metadata is there, Foxglove's schemas are used; a Python reader (the
//!   PyPI `mcap` package, no Rust) decodes it too, from the training venv (a missing venv fails
//!   the test unless `KUBI_SKIP_PYTHON=1`). The file is then replayed into a second recorder
//!   and the two episodes compared.
//! - A `kubi record` child process is SIGKILLed mid-episode; `kubi dataset repair` salvages
//!   the complete chunks and the result reads back.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kubi_link::{Link, LinkConfig};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::*;
use kubi_protocol::test_scene;
use kubi_record::{
    self as record, EpisodeReader, Recorded, Recorder, RecorderConfig, RecorderReport,
    ReplayConfig, Topic, schema::topics,
};
use kubi_robot_model::scene;

const WAIT: Duration = Duration::from_secs(15);

/// Taken by the tests that stream at 125 Hz over Zenoh's dropping QoS and assert that nothing
/// was lost (a teleoperated episode, a recorder killed mid-episode), and by the one that keeps
/// both cores busy (lockstep collection): run side by side on 2 cores, the first two saw the
/// transport drop a state while the third ran.
static STREAMING: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The publishers' sessions let droppable messages wait this long for the link: Zenoh's 1 ms
/// default drops frames and state when a loaded 2-core CI machine starves the transmit task
/// (session 9's CI lost some that way), and this test is about the recorder losing nothing
/// that arrives, not about live QoS.
const DROP_WAIT: Duration = Duration::from_millis(500);

/// A loopback session connecting to `locators` whose droppable messages wait [`DROP_WAIT`].
fn patient(locators: &[String]) -> LinkConfig {
    LinkConfig::loopback_connect(locators).with_drop_wait(DROP_WAIT)
}

/// Poll `f` until it holds or `WAIT` passes.
async fn until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Wait until `link` knows a subscriber for each key (so nothing published later is lost to
/// declaration propagation).
async fn wait_matched(link: &Link, keys: &[String]) {
    for k in keys {
        let p = link.publisher::<ModeRequest>(k).await.unwrap();
        assert!(p.wait_matched(WAIT).await.unwrap(), "no subscriber on {k}");
    }
}

fn all_messages(path: &Path) -> (Vec<Recorded>, record::reader::ReadReport) {
    let mut out = Vec::new();
    let report = EpisodeReader::open(path)
        .unwrap()
        .messages(|r, _| out.push(r))
        .unwrap();
    (out, report)
}

fn count(msgs: &[Recorded], t: Topic) -> u64 {
    msgs.iter().filter(|m| m.topic() == t).count() as u64
}

/// Each topic's envelope sequence numbers go up by one, message to message.
fn assert_no_holes(msgs: &[Recorded], topics: &[Topic]) {
    for &t in topics {
        let seqs: Vec<u64> = msgs
            .iter()
            .filter(|m| m.topic() == t)
            .map(|m| m.header().seq)
            .collect();
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "{t:?} has holes");
    }
}

/// Set to `1` to skip the Python cross-check when `models/train/.venv` is missing (plain
/// `cargo test` on a machine without the training venv). Without it a missing venv fails the
/// test: `cargo xtask test` always builds the venv, so a skip there would hide a broken setup.
const SKIP_PYTHON: &str = "KUBI_SKIP_PYTHON";

/// The Python check with `models/train/.venv` (made by `cargo xtask setup`); `None` only when
/// the venv is missing and `KUBI_SKIP_PYTHON=1` says to skip.
fn python_reads(path: &Path) -> Option<serde_json::Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join("models/train/.venv/bin/python");
    if !python.exists() {
        let skip = std::env::var(SKIP_PYTHON).is_ok_and(|v| v == "1");
        assert!(
            skip,
            "the Python check needs {}: run `cargo xtask setup`, or set {SKIP_PYTHON}=1 to skip it",
            python.display()
        );
        println!(
            "skipping the Python check ({SKIP_PYTHON}=1): {} does not exist",
            python.display()
        );
        return None;
    }
    let out = Command::new(&python)
        .arg(root.join("tools/read_recording.py"))
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// What the scripted operator published (its publishers' own counters).
struct Sent {
    command: u64,
    mode: u64,
}

/// A scripted operator at 50 Hz for `how_long`: switches the robot to teleop, then sweeps the
/// neck and the arm around home and sends gaze (at the image centre of the newest frame) and
/// head pose with every command — what the operator app sends, without its renderer.
async fn teleoperate(link: &Link, keys: &RobotKeys, how_long: Duration) -> Sent {
    let cmd = link
        .publisher::<TeleopCommand>(&keys.command())
        .await
        .unwrap();
    let mode = link.publisher::<ModeRequest>(&keys.mode()).await.unwrap();
    let gaze = link.publisher::<GazeSample>(&keys.gaze()).await.unwrap();
    let head = link.publisher::<HeadPose>(&keys.head()).await.unwrap();
    let frames = link
        .subscribe::<StereoFrame>(&keys.stereo(), kubi_link::Delivery::Latest)
        .await
        .unwrap();
    let states = link
        .subscribe::<RobotState>(&keys.state(), kubi_link::Delivery::Latest)
        .await
        .unwrap();
    let deadline = Instant::now() + WAIT;
    loop {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await.unwrap();
        match tokio::time::timeout(Duration::from_millis(300), states.recv()).await {
            Ok(Some(s)) if s.msg.mode == Mode::Teleop => break,
            _ => assert!(Instant::now() < deadline, "the robot never entered teleop"),
        }
    }
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    let (mut frame_seq, mut centre) = (0, [80.0f32, 45.0]);
    let t0 = Instant::now();
    while t0.elapsed() < how_long {
        tick.tick().await;
        if let Some(f) = frames.try_recv() {
            frame_seq = f.header.seq;
            centre = [f.msg.width as f32 / 2.0, f.msg.height as f32 / 2.0];
        }
        let t = t0.elapsed().as_secs_f64();
        let neck = NeckPose::new(0.4 * (0.8 * t).sin(), 0.66 + 0.2 * (0.5 * t).sin());
        let mut q = scene::HOME_Q;
        q[0] += 0.15 * (0.5 * t).sin();
        q[3] += 0.1 * (0.7 * t).sin();
        cmd.put(&TeleopCommand {
            arm_joints: Some(q),
            gripper: Some(0.5 + 0.5 * (0.3 * t).sin()),
            neck: Some(neck),
        })
        .await
        .unwrap();
        let (sy, cy) = (neck.yaw / 2.0).sin_cos();
        let pose = HeadPose {
            orientation: [cy, 0.0, 0.0, sy],
            position: [0.0, 0.0, 1.6],
        };
        head.put(&pose).await.unwrap();
        gaze.put(&GazeSample {
            frame_seq,
            left_px: centre,
            right_px: [centre[0] - 3.0, centre[1]],
            valid: true,
            head: pose,
        })
        .await
        .unwrap();
    }
    let sent = Sent {
        command: cmd.stats().sent(),
        mode: mode.stats().sent(),
    };
    assert_eq!(gaze.stats().sent(), sent.command);
    assert_eq!(head.stats().sent(), sent.command);
    sent
}

fn settled(r: &RecorderReport, t: Topic, n: u64) -> bool {
    r.topic(t).received >= n && r.queued == 0
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_teleoperation_episode_is_recorded_whole_and_replays_into_the_same_episode() {
    let _streaming = STREAMING.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let robot = "rec-e2e";
    let keys = RobotKeys::new(robot).unwrap();

    // The recorder's session listens; the robot and the operator connect to it.
    let rec_link = Link::loopback().await.unwrap();
    let rec_at = rec_link.locators().await;
    let mut cfg = RecorderConfig::new(robot, dir.path().join("first"));
    cfg.software_version = "kubi test".into();
    let recorder = Recorder::start(&rec_link, cfg).await.unwrap();
    let robot_link = Link::open(&patient(&rec_at)).await.unwrap();
    let mut both = robot_link.locators().await;
    both.extend(rec_at.iter().cloned());
    let operator_link = Link::open(&patient(&both)).await.unwrap();
    assert!(operator_link.wait_for_peers(2, WAIT).await);
    wait_matched(&robot_link, &[keys.stereo(), keys.state()]).await;
    wait_matched(
        &operator_link,
        &[keys.command(), keys.gaze(), keys.head(), keys.mode()],
    )
    .await;

    let apple = scene::GRID[1].apple_centre();
    let info = EpisodeInfo {
        task: "pick-apple-to-plate".into(),
        apple_position: Some([apple.x, apple.y, apple.z]),
        operator_mode: OperatorMode::Neck,
        notes: "e2e".into(),
    };
    recorder.start_episode(info.clone()).unwrap();
    until("the episode to open", || {
        recorder.report().recording.is_some()
    })
    .await;

    // A few seconds of simulated teleoperation (the task need not finish).
    let rcfg = kubi_robot::config::RobotConfig {
        robot: robot.to_owned(),
        width: 160,
        height: 90,
        ..Default::default()
    };
    let setup = kubi_robot::sim::SimSetup::desk(&rcfg)
        .unwrap()
        .with_apple(apple);
    let agent = kubi_robot::sim::SimRobot::start(&robot_link, setup)
        .await
        .unwrap();
    let sent = teleoperate(&operator_link, &keys, Duration::from_secs(5)).await;
    let stats = agent.stats().clone();
    use std::sync::atomic::Ordering::Relaxed;
    agent.stop().unwrap();
    let frames = stats.frames_published.load(Relaxed);
    let states = stats.states_published.load(Relaxed);
    let commands = sent.command;
    assert!(
        frames > 30 && states > 300 && commands > 100,
        "{frames} {states} {commands}"
    );
    assert!(sent.mode >= 1);

    // Everything published has arrived and been written; then stop with the outcome.
    let expected = [
        (Topic::Stereo, frames),
        (Topic::State, states),
        (Topic::Command, commands),
        (Topic::Gaze, commands),
        (Topic::Head, commands),
        (Topic::Mode, sent.mode),
    ];
    let deadline = Instant::now() + WAIT;
    loop {
        let r = recorder.report();
        if expected.iter().all(|&(t, n)| settled(&r, t, n)) {
            break;
        }
        if Instant::now() > deadline {
            let short: Vec<String> = expected
                .iter()
                .map(|&(t, n)| format!("{t:?}: published {n}, {:?}", r.topic(t)))
                .collect();
            panic!(
                "timed out waiting for the recorder to catch up ({} queued):\n{}",
                r.queued,
                short.join("\n")
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    recorder.stop_episode(Outcome::Success).unwrap();
    until("the episode to close", || {
        recorder.report().episodes.len() == 1
    })
    .await;
    let report = tokio::task::spawn_blocking(move || recorder.finish())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(report.total_dropped(), 0, "{report:?}");
    for t in Topic::ALL {
        let c = report.topic(t);
        assert_eq!(
            c.malformed + c.outside_episode + c.write_failed,
            0,
            "{t:?}: {c:?}"
        );
    }
    let path = report.episodes[0].path.clone();
    robot_link.close().await.unwrap();
    operator_link.close().await.unwrap();
    rec_link.close().await.unwrap();

    // Every published message is in the file.
    let (msgs, read) = all_messages(&path);
    assert!(read.walk.complete && read.undecodable.is_empty() && read.incomplete_frames == 0);
    assert_eq!(count(&msgs, Topic::Stereo), frames);
    assert_eq!(count(&msgs, Topic::State), states);
    assert_eq!(count(&msgs, Topic::Command), commands);
    assert_eq!(count(&msgs, Topic::Gaze), commands);
    assert_eq!(count(&msgs, Topic::Head), commands);
    assert_eq!(count(&msgs, Topic::Mode), sent.mode);
    // Sequence numbers have no holes, per topic.
    assert_no_holes(&msgs, &Topic::ALL);
    // Images decode, at the frame's size.
    for m in &msgs {
        if let Recorded::Frame(_, f) = m {
            for jpeg in [&f.left_jpeg, &f.right_jpeg] {
                let img = JpegCodec::decode_rgb(jpeg, Default::default()).unwrap();
                assert_eq!((img.width, img.height), (160, 90));
            }
        }
    }
    // Log times are the capture stamps and go forward on every channel.
    let file = record::info::inspect_file(&path).unwrap();
    assert!(file.complete);
    for c in &file.channels {
        assert_eq!(c.non_monotonic, 0, "{}", c.topic);
    }
    assert_eq!(file.channel(topics::CAMERA_LEFT).unwrap().messages, frames);
    assert_eq!(file.channel(topics::TF).unwrap().messages, states);
    assert!((file.channel(topics::STATE).unwrap().rate_hz - 125.0).abs() < 15.0);
    let mut stamps_match = true;
    EpisodeReader::open(&path)
        .unwrap()
        .raw(
            |_| {},
            |m| {
                if m.topic == topics::STATE {
                    let v: serde_json::Value = serde_json::from_slice(m.data).unwrap();
                    stamps_match &= v["stamp_ns"].as_u64() == Some(m.log_time);
                    stamps_match &= m.publish_time >= m.log_time;
                }
            },
        )
        .unwrap();
    assert!(stamps_match);
    // The metadata.
    let meta = EpisodeReader::open(&path).unwrap().metadata().unwrap();
    let start = &meta["kubi.episode"];
    assert_eq!(start["robot"], robot);
    assert_eq!(start["task"], "pick-apple-to-plate");
    assert_eq!(start["operator_mode"], "neck");
    assert_eq!(start["software_version"], "kubi test");
    let a: [f64; 3] = serde_json::from_str(&start["apple_position"]).unwrap();
    assert_eq!(a, info.apple_position.unwrap());
    assert_eq!(meta["kubi.episode_end"]["outcome"], "success");
    // Foxglove's well-known schemas, read back with the mcap crate.
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let by_topic = |t: &str| {
        summary
            .channels
            .values()
            .find(|c| c.topic == t)
            .unwrap()
            .clone()
    };
    for (t, schema, enc) in [
        (topics::CAMERA_LEFT, "foxglove.CompressedImage", "protobuf"),
        (topics::CAMERA_RIGHT, "foxglove.CompressedImage", "protobuf"),
        (topics::TF, "foxglove.FrameTransforms", "protobuf"),
        (topics::STATE, "kubi.RobotState", "json"),
        (topics::GAZE, "kubi.GazeSample", "json"),
    ] {
        let c = by_topic(t);
        assert_eq!(c.message_encoding, enc);
        assert_eq!(c.schema.as_ref().unwrap().name, schema);
    }
    let stats = summary.stats.unwrap();
    assert_eq!(
        stats.message_count,
        3 * frames + 2 * states + 3 * commands + count(&msgs, Topic::Mode)
    );
    // Another language reads it without Rust.
    if let Some(py) = python_reads(&path) {
        assert_eq!(py["problems"], serde_json::json!([]), "{py}");
        assert_eq!(py["counts"][topics::CAMERA_RIGHT], frames);
        assert_eq!(py["counts"][topics::GAZE], commands);
        assert_eq!(py["metadata"]["kubi.episode_end"]["outcome"], "success");
    }

    // Replay it (4× the pace) into a second recorder; the episodes are the same.
    let rec2_link = Link::loopback().await.unwrap();
    let recorder2 = Recorder::start(
        &rec2_link,
        RecorderConfig::new(robot, dir.path().join("second")),
    )
    .await
    .unwrap();
    let replay_link = Link::open(&patient(&rec2_link.locators().await))
        .await
        .unwrap();
    assert!(replay_link.wait_for_peers(1, WAIT).await);
    let replayed = record::replay(
        &replay_link,
        &path,
        &ReplayConfig {
            rate: 4.0,
            control: true,
            wait_for_subscribers: WAIT,
            ..Default::default()
        },
    )
    .await
    .unwrap();
    assert!(replayed.unmatched.is_empty(), "{:?}", replayed.unmatched);
    assert_eq!(replayed.total_published(), msgs.len() as u64);
    assert!(replayed.wall_s < replayed.recorded_s, "{replayed:?}");
    until("the replayed episode to close", || {
        recorder2.report().episodes.len() == 1
    })
    .await;
    let report2 = tokio::task::spawn_blocking(move || recorder2.finish())
        .await
        .unwrap()
        .unwrap();
    replay_link.close().await.unwrap();
    rec2_link.close().await.unwrap();
    assert_eq!(report2.total_dropped(), 0);
    let path2 = report2.episodes[0].path.clone();
    let (msgs2, _) = all_messages(&path2);
    let key = |m: &Recorded| (m.topic(), m.header().seq);
    let mut a = msgs.clone();
    let mut b = msgs2.clone();
    a.sort_by_key(key);
    b.sort_by_key(key);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let (hx, hy) = (x.header(), y.header());
        assert_eq!(
            (hx.seq, hx.stamp_ns, hx.kind),
            (hy.seq, hy.stamp_ns, hy.kind)
        );
        let strip = |m: &Recorded| {
            let mut m = m.clone();
            m.header_mut().sent_ns = 0;
            m
        };
        assert_eq!(strip(x), strip(y));
    }
    let meta2 = EpisodeReader::open(&path2).unwrap().metadata().unwrap();
    for k in ["robot", "task", "apple_position", "operator_mode", "notes"] {
        assert_eq!(meta2["kubi.episode"][k], start[k], "{k}");
    }
    assert_eq!(meta2["kubi.episode_end"]["outcome"], "success");
}

fn frame(seq: u64) -> StereoFrame {
    let (l, r) = test_scene::stereo_pair(160, 90);
    let (lj, rj) = JpegCodec::default().encode_stereo(&l, &r, 160, 90).unwrap();
    StereoFrame {
        width: 160,
        height: 90,
        intrinsics: Intrinsics::zed_mini(160, 90),
        baseline_m: 0.063,
        neck: NeckPose::new(seq as f64 * 1e-3, 0.6),
        left_jpeg: lj,
        right_jpeg: rj,
    }
}

/// A robot model file for `kubi record --robot-model`: the sim desk's body but the neck pivot
/// 13 cm higher.
fn robot_model_toml() -> String {
    let mut model = kubi_robot_model::RobotModel::desk();
    model.head.neck_pivot[2] = 1.40;
    toml::to_string(&model).unwrap()
}

/// `kubi record --robot-model` refuses a file with an unknown key before it connects, naming
/// the file and the key.
#[test]
fn a_robot_model_file_with_a_typo_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("typo.toml");
    std::fs::write(
        &file,
        robot_model_toml().replace("tool_length", "tool_lenght"),
    )
    .unwrap();
    let (ok, out) = kubi(&[
        "record",
        "--robot-model",
        file.to_str().unwrap(),
        "--out",
        dir.path().to_str().unwrap(),
        "--duration",
        "0",
    ]);
    assert!(!ok, "{out}");
    assert!(
        out.contains("typo.toml") && out.contains("tool_lenght"),
        "{out}"
    );
}

fn kubi(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorder_killed_mid_episode_leaves_a_file_that_repair_salvages() {
    let _streaming = STREAMING.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let robot = "rec-kill";
    let keys = RobotKeys::new(robot).unwrap();
    let link = Link::loopback().await.unwrap();
    let at = link.locators().await;
    // This robot's neck sits 13 cm higher than the sim's: its /tf must say so.
    let model_file = dir.path().join("robot-model.toml");
    std::fs::write(&model_file, robot_model_toml()).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_kubi"))
        .args(["record", "--robot", robot, "--start", "--task", "kill-test"])
        .args(["--apple", "0.5,-0.2,0.755", "--mode", "no-neck", "--out"])
        .arg(dir.path())
        .args(["--connect", &at[0], "--robot-model"])
        .arg(&model_file)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // The child prints "episode started: PATH" once the file is open.
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + WAIT;
    let path: PathBuf = loop {
        let line = rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .expect("the recorder never started its episode");
        if let Some(p) = line.strip_prefix("episode started: ") {
            break PathBuf::from(p);
        }
    };
    let frames = link.publisher::<StereoFrame>(&keys.stereo()).await.unwrap();
    let states = link.publisher::<RobotState>(&keys.state()).await.unwrap();
    assert!(frames.wait_matched(WAIT).await.unwrap());
    assert!(states.wait_matched(WAIT).await.unwrap());
    // 2.5 s of 30 Hz frames and 125 Hz state, then SIGKILL.
    let f = frame(0);
    let state = |step: u64| RobotState {
        step,
        ee_pose: kubi_protocol::rotation::Pose10::from_isometry(&scene::home_tcp(), 0.0).to_array(),
        ..Default::default()
    };
    let t0 = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(8));
    let mut step = 0u64;
    while t0.elapsed() < Duration::from_millis(2500) {
        tick.tick().await;
        states.put(&state(step)).await.unwrap();
        if step.is_multiple_of(4) {
            frames.put(&f).await.unwrap();
        }
        step += 1;
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let (sent_frames, sent_states) = (frames.stats().sent(), states.stats().sent());
    link.close().await.unwrap();

    // The cut-off file: no footer.
    let cut = record::info::inspect_file(&path).unwrap();
    assert!(!cut.complete, "{cut:?}");
    assert_eq!(cut.outcome(), "unfinished");
    let (ok, info_out) = kubi(&["dataset", "info", dir.path().to_str().unwrap()]);
    assert!(ok, "{info_out}");
    assert!(info_out.contains("CUT OFF"), "{info_out}");

    // Repair through the CLI; the result is a complete file that reads back.
    let fixed = dir.path().join("fixed.mcap");
    let (ok, out) = kubi(&[
        "dataset",
        "repair",
        path.to_str().unwrap(),
        "--out",
        fixed.to_str().unwrap(),
    ]);
    assert!(ok, "{out}");
    assert!(out.contains("the input stops at"), "{out}");
    let repaired = record::info::inspect_file(&fixed).unwrap();
    assert!(repaired.complete && repaired.chunks >= 1, "{repaired:?}");
    let (msgs, read) = all_messages(&fixed);
    assert!(read.undecodable.is_empty(), "{read:?}");
    let (n_frames, n_states) = (count(&msgs, Topic::Stereo), count(&msgs, Topic::State));
    // At least the first second (the writer closes a chunk every second) is back.
    assert!(
        n_states >= 100 && n_frames >= 25,
        "{n_states} states, {n_frames} frames salvaged"
    );
    assert!(n_states <= sent_states && n_frames <= sent_frames);
    // What was salvaged is a contiguous run: complete chunks, in order, none skipped.
    assert_no_holes(&msgs, &[Topic::Stereo, Topic::State]);
    for m in &msgs {
        if let Recorded::Frame(_, f) = m {
            let img = JpegCodec::decode_rgb(&f.left_jpeg, Default::default()).unwrap();
            assert_eq!((img.width, img.height), (160, 90));
        }
    }
    let meta = EpisodeReader::open(&fixed).unwrap().metadata().unwrap();
    assert_eq!(meta["kubi.episode"]["task"], "kill-test");
    assert_eq!(meta["kubi.episode"]["operator_mode"], "no-neck");
    assert!(!meta["kubi.episode"]["software_version"].is_empty());
    assert!(!meta.contains_key("kubi.episode_end"));
    assert_eq!(meta["kubi.repair"]["source_complete"], "false");
    // Every /tf has the neck where the --robot-model file put it, not at the sim's pivot.
    let mut tfs = 0u64;
    EpisodeReader::open(&fixed)
        .unwrap()
        .raw(
            |_| {},
            |m| {
                if m.topic == topics::TF {
                    let tf = record::encode::decode_transforms(m.data).unwrap();
                    let neck = tf
                        .transforms
                        .iter()
                        .find(|t| t.child_frame_id == record::schema::frames::NECK_BASE)
                        .unwrap();
                    let v = neck.translation.unwrap();
                    assert_eq!([v.x, v.y, v.z], [0.0, 0.0, 1.40]);
                    tfs += 1;
                }
            },
        )
        .unwrap();
    // One per state (a chunk may end between a state's /state and its /tf).
    assert!(
        tfs <= n_states && tfs + 1 >= n_states,
        "{tfs} /tf, {n_states} states"
    );
    // A complete file repairs into the same messages.
    let again = dir.path().join("again.mcap");
    let r = record::repair(&fixed, &again).unwrap();
    assert!(r.was_complete);
    let total: u64 = repaired.channels.iter().map(|c| c.messages).sum();
    assert_eq!(r.total_messages(), total);
}

/// `kubi operator --record`: the recorder shares the operator's own session, so it must get
/// what that session publishes (commands, gaze) and follow episode control published there.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorder_in_the_operators_session_records_that_sessions_messages() {
    let dir = tempfile::tempdir().unwrap();
    let robot = "rec-local";
    let keys = RobotKeys::new(robot).unwrap();
    let link = Link::loopback().await.unwrap();
    let recorder = Recorder::start(&link, RecorderConfig::new(robot, dir.path()))
        .await
        .unwrap();
    let control = link
        .publisher::<RecordControl>(&keys.record_control())
        .await
        .unwrap();
    let cmd = link
        .publisher::<TeleopCommand>(&keys.command())
        .await
        .unwrap();
    control
        .put(&RecordControl::Start(EpisodeInfo {
            task: "local".into(),
            apple_position: None,
            operator_mode: OperatorMode::Neck,
            notes: String::new(),
        }))
        .await
        .unwrap();
    until("the episode to start", || {
        recorder.report().recording.is_some()
    })
    .await;
    for k in 0..20 {
        cmd.put(&TeleopCommand {
            arm_joints: Some(scene::HOME_Q),
            gripper: Some(k as f64 / 20.0),
            neck: None,
        })
        .await
        .unwrap();
    }
    until("the commands", || {
        settled(&recorder.report(), Topic::Command, 20)
    })
    .await;
    control
        .put(&RecordControl::Stop {
            outcome: Outcome::Success,
        })
        .await
        .unwrap();
    until("the episode to end", || {
        !recorder.report().episodes.is_empty()
    })
    .await;
    let report = recorder.finish().unwrap();
    let ep = &report.episodes[0];
    assert_eq!(ep.outcome, Outcome::Success);
    let (msgs, _) = all_messages(&ep.path);
    assert_eq!(count(&msgs, Topic::Command), 20);
}

/// Every message of an episode file, wall-clock receipts left out: the envelope's `sent_ns`
/// (when a publisher handed it to the transport) is zeroed, and MCAP's `publish_time` (when the
/// recorder received it) is not read. Everything else stays: channel, sequence number, stamp,
/// every field, every JPEG byte.
fn messages_without_wall_clock(path: &Path) -> Vec<Recorded> {
    let mut out = Vec::new();
    let report = EpisodeReader::open(path)
        .unwrap()
        .messages(|mut r, _| {
            r.header_mut().sent_ns = 0;
            out.push(r);
        })
        .unwrap();
    assert!(
        report.undecodable.is_empty() && report.incomplete_frames == 0,
        "{}: {report:?}",
        path.display()
    );
    // In stamp order per topic (the file holds them in arrival order, which is the network's).
    out.sort_by_key(|r| (r.topic().index(), r.header().stamp_ns, r.header().seq));
    out
}

/// Issue #12's property of lockstep collection: the same seed records the same episodes,
/// message for message, whatever the machine's speed and Zenoh's delivery timing. Two
/// collections of two short episodes (one apple out of view at the rest pose, one in view) by
/// `kubi collect`'s own code, every file read back and compared.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_collection_records_the_same_messages_from_the_same_seed() {
    let _streaming = STREAMING.lock().await;
    let dir = tempfile::tempdir().unwrap();
    let collect = |run: &str| -> kubi::collect::CollectArgs {
        let out = dir.path().join(run).to_string_lossy().into_owned();
        kubi::parse_args(&[
            "--episodes",
            "2",
            "--robot",
            "lockstep-collect",
            "--positions",
            "2,20",
            "--seed",
            "7",
            "--width",
            "128",
            "--height",
            "72",
            "--hmd-width",
            "160",
            "--hmd-height",
            "176",
            // Four seconds of sim time: the search for the apple out of view and the reach.
            "--timeout",
            "4",
            "--out",
            &out,
        ])
        .unwrap()
    };
    let mut runs = Vec::new();
    for run in ["a", "b"] {
        let t0 = Instant::now();
        let r = kubi::collect::run(&collect(run), &mut |_| {})
            .await
            .unwrap();
        println!(
            "run {run}: {:.1} s of wall time for {:.1} s of sim time",
            t0.elapsed().as_secs_f64(),
            r.episodes.iter().map(|e| e.seconds).sum::<f64>()
        );
        assert_eq!(r.messages_dropped, 0, "run {run}");
        assert_eq!(r.malformed, 0, "run {run}");
        runs.push(r);
    }
    let mut episodes = Vec::new();
    for (a, b) in runs[0].episodes.iter().zip(&runs[1].episodes) {
        assert!(a.session_error.is_none(), "{:?}", a.session_error);
        assert!(b.session_error.is_none(), "{:?}", b.session_error);
        // The session ran to its virtual timeout (4 s at 90 Hz) in both.
        assert!((a.seconds - 4.0).abs() < 0.05, "{}", a.seconds);
        assert_eq!(a.seconds, b.seconds);
        let (ma, mb) = (
            messages_without_wall_clock(&a.file.path),
            messages_without_wall_clock(&b.file.path),
        );
        // The operator's tracking streams, one sample per display frame once a camera frame is
        // on display.
        for t in [Topic::Gaze, Topic::Head] {
            assert!(
                count(&ma, t) > 300,
                "episode {}: {} {t:?} messages",
                a.index,
                count(&ma, t)
            );
        }
        // One mode request (sent once, at the robot's tick 0); one command per 90 Hz display
        // frame up to the first past 4 s (the 361st, at 4.011 s), and the robot's 125 Hz
        // states and 30 Hz frames up to its last tick before that (4.008 s), where it waits.
        assert_eq!(count(&ma, Topic::Mode), 1);
        assert_eq!(count(&ma, Topic::Command), 361);
        assert_eq!(count(&ma, Topic::State), 502);
        assert_eq!(count(&ma, Topic::Stereo), 121);
        assert_eq!(ma.len(), mb.len(), "episode {}", a.index);
        for (x, y) in ma.iter().zip(&mb) {
            assert_eq!(x, y, "episode {}", a.index);
        }
        // The neck moved from its start (the expert searched and fixated): the comparison is
        // of an episode that did something.
        let necks: Vec<NeckPose> = ma
            .iter()
            .filter_map(|r| match r {
                Recorded::State(_, s) => Some(s.neck),
                _ => None,
            })
            .collect();
        let turned = necks
            .iter()
            .map(|n| (n.yaw - necks[0].yaw).hypot(n.pitch - necks[0].pitch))
            .fold(0.0, f64::max);
        assert!(
            turned > 0.1,
            "episode {}: neck turned {turned} rad",
            a.index
        );
        episodes.push(ma);
    }
    // The two episodes of a run differ (different apples): equality above is not vacuous.
    assert_ne!(episodes[0], episodes[1]);
}
