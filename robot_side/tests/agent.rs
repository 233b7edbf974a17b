//! The agent on real Zenoh sessions (loopback) driving the real MuJoCo simulated robot.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkConfig, Subscriber};
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::*;
use kubi_protocol::{Header, Message};
use kubi_robot::agent::{AgentConfig, TimeMode};
use kubi_robot::sim::{SimCameraConfig, SimRobot, SimSetup};

const WAIT: Duration = Duration::from_secs(20);

struct Rig {
    robot: SimRobot,
    client: Link,
    _robot_link: Link,
    keys: RobotKeys,
}

async fn rig(cfg: AgentConfig, cam: SimCameraConfig) -> Rig {
    let robot_link = Link::loopback().await.unwrap();
    let client = Link::open(&LinkConfig::loopback_connect(&robot_link.locators().await))
        .await
        .unwrap();
    assert!(client.wait_for_peers(1, WAIT).await);
    let keys = RobotKeys::new(&cfg.robot).unwrap();
    let setup = SimSetup {
        agent: cfg,
        camera: cam,
        start_ns: 1_000_000_000,
        apple: None,
    };
    let robot = SimRobot::start(&robot_link, setup).await.unwrap();
    Rig {
        robot,
        client,
        _robot_link: robot_link,
        keys,
    }
}

/// Where the left eye's optical axis meets the desk (at apple-centre height).
fn view_centre_on_desk(neck: NeckPose) -> nalgebra::Vector3<f64> {
    use kubi_robot_model::scene::{APPLE_RADIUS, DESK_TOP_Z, Eye, camera_pose};
    let cam = camera_pose(&neck, Eye::Left);
    let origin = cam.translation.vector;
    let axis = cam.rotation * nalgebra::Vector3::z();
    let t = (DESK_TOP_Z + APPLE_RADIUS - origin.z) / axis.z;
    origin + axis * t
}

async fn next<M: Message>(sub: &Subscriber<M>) -> kubi_link::Received<M> {
    tokio::time::timeout(WAIT, sub.recv())
        .await
        .unwrap()
        .unwrap()
}

/// The centroid (u, v) of the apple's red pixels in an RGB image, if any are visible.
fn red_centroid(img: &kubi_protocol::jpeg::RgbImage) -> Option<(f64, f64)> {
    let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
    for (i, px) in img.data.chunks_exact(3).enumerate() {
        let (r, g, b) = (i32::from(px[0]), i32::from(px[1]), i32::from(px[2]));
        if r > 120 && r > 2 * g && r > 2 * b {
            su += (i as u32 % img.width) as f64 + 0.5;
            sv += (i as u32 / img.width) as f64 + 0.5;
            n += 1.0;
        }
    }
    (n > 3.0).then(|| (su / n, sv / n))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_turns_the_neck_and_sees_the_view_turn() {
    let cfg = AgentConfig {
        time: TimeMode::Paced,
        ..AgentConfig::default()
    };
    let cam = SimCameraConfig {
        width: 320,
        height: 180,
    };
    let rig = rig(cfg, cam).await;
    // Put the apple on the desk near the middle of the view at the rest pose (the rest pose's
    // own optical axis meets the desk plane beyond the desk's far edge: the point where a
    // head pitched 0.66 rad down looks, about 20 px below the centre at 320×180).
    let centre = view_centre_on_desk(NeckPose::new(0.0, 0.66));
    rig.robot.sim().world().set_apple(centre);
    let frames = rig
        .client
        .subscribe::<StereoFrame>(&rig.keys.stereo(), Delivery::Latest)
        .await
        .unwrap();
    let cmd = rig
        .client
        .publisher::<TeleopCommand>(&rig.keys.command())
        .await
        .unwrap();
    let mode = rig
        .client
        .publisher::<ModeRequest>(&rig.keys.mode())
        .await
        .unwrap();

    let first = next(&frames).await;
    let rest_neck = first.msg.neck;
    let img = JpegCodec::decode_rgb(&first.msg.left_jpeg, Default::default()).unwrap();
    let (u0, v0) = red_centroid(&img).expect("apple visible at the rest pose");

    // Turn the head left by 0.3 rad (keeping the pitch) and wait until a frame shows it.
    let target = NeckPose::new(rest_neck.yaw + 0.3, rest_neck.pitch);
    let deadline = Instant::now() + WAIT;
    let turned = loop {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await.unwrap();
        cmd.put(&TeleopCommand {
            neck: Some(target),
            ..Default::default()
        })
        .await
        .unwrap();
        let f = next(&frames).await;
        if (f.msg.neck.yaw - target.yaw).abs() < 0.005 {
            break f;
        }
        assert!(
            Instant::now() < deadline,
            "neck never reached {target:?}: {:?}",
            f.msg.neck
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let img = JpegCodec::decode_rgb(&turned.msg.left_jpeg, Default::default()).unwrap();
    let (u1, v1) = red_centroid(&img).expect("apple still visible after a 0.3 rad turn");
    // Turning left moves the world right in the image; roughly fx·tan(0.3) pixels near the
    // centre (fx = 116 at 320 px wide: ~36 px).
    let fx = turned.msg.intrinsics.fx;
    let expected = fx * 0.3f64.tan();
    assert!(
        u1 > u0,
        "apple moved left ({u0} → {u1}) when the head turned left"
    );
    assert!(
        ((u1 - u0) - expected).abs() < 0.35 * expected,
        "moved {} px, expected ~{expected}",
        u1 - u0
    );
    assert!((v1 - v0).abs() < 0.25 * expected, "v moved {v0} → {v1}");
    rig.robot.stop().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paced_rates_state_125_hz_frames_30_hz() {
    let cfg = AgentConfig {
        time: TimeMode::Paced,
        ..AgentConfig::default()
    };
    let rig = rig(
        cfg,
        SimCameraConfig {
            width: 160,
            height: 90,
        },
    )
    .await;
    let states = rig
        .client
        .subscribe::<RobotState>(&rig.keys.state(), Delivery::Fifo(4096))
        .await
        .unwrap();
    let frames = rig
        .client
        .subscribe::<StereoFrame>(&rig.keys.stereo(), Delivery::Fifo(512))
        .await
        .unwrap();
    next(&states).await;
    next(&frames).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    states.drain();
    frames.drain();
    // States are telemetry: Zenoh drops one that waits over 1 ms for the transmit queue
    // (QoS by design, the next state supersedes it), which a start-up starved of CPU can cause
    // (seen once in a clean CI run on 2 cores). The measured window must lose none.
    let missed_before = states.stats().missed();
    let window = Duration::from_secs(3);
    tokio::time::sleep(window).await;
    let s = states.drain();
    let f = frames.drain();
    // Rates by sender time stamps (the sim clock), and by arrival count.
    let span = |a: u64, b: u64| (b - a) as f64 * 1e-9;
    let state_hz =
        (s.len() - 1) as f64 / span(s[0].header.stamp_ns, s[s.len() - 1].header.stamp_ns);
    let frame_hz =
        (f.len() - 1) as f64 / span(f[0].header.stamp_ns, f[f.len() - 1].header.stamp_ns);
    let arrived_state_hz = s.len() as f64 / window.as_secs_f64();
    let arrived_frame_hz = f.len() as f64 / window.as_secs_f64();
    assert!(
        (state_hz - 125.0).abs() < 2.0,
        "state at {state_hz} Hz (sim clock)"
    );
    assert!(
        (arrived_state_hz - 125.0).abs() < 15.0,
        "state arrived at {arrived_state_hz} Hz"
    );
    assert!(
        (frame_hz - 30.0).abs() < 3.0,
        "frames at {frame_hz} Hz (sim clock)"
    );
    assert!(
        (arrived_frame_hz - 30.0).abs() < 5.0,
        "frames arrived at {arrived_frame_hz} Hz"
    );
    // Consecutive steps, nothing lost on loopback.
    assert!(s.windows(2).all(|w| w[1].msg.step == w[0].msg.step + 1));
    assert_eq!(states.stats().missed(), missed_before);
    rig.robot.stop().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_estop_and_bad_commands_keep_the_robot_still() {
    let cfg = AgentConfig {
        time: TimeMode::Paced,
        ..AgentConfig::default()
    };
    let rig = rig(
        cfg,
        SimCameraConfig {
            width: 64,
            height: 36,
        },
    )
    .await;
    let states = rig
        .client
        .subscribe::<RobotState>(&rig.keys.state(), Delivery::Latest)
        .await
        .unwrap();
    let cmd = rig
        .client
        .publisher::<TeleopCommand>(&rig.keys.command())
        .await
        .unwrap();
    let mode = rig
        .client
        .publisher::<ModeRequest>(&rig.keys.mode())
        .await
        .unwrap();
    let estop = rig
        .client
        .publisher::<EStop>(&rig.keys.estop())
        .await
        .unwrap();
    let home = next(&states).await.msg;

    // 1. Teleop a slow base rotation at 50 Hz for a while, then stop sending.
    let deadline = Instant::now() + WAIT;
    while next(&states).await.msg.mode != Mode::Teleop {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await.unwrap();
        assert!(Instant::now() < deadline);
    }
    let mut target = home.joints;
    target[0] += 0.8;
    for _ in 0..25 {
        cmd.put(&TeleopCommand {
            arm_joints: Some(target),
            ..Default::default()
        })
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let stopped_at = Instant::now();
    // Within the watchdog time (200 ms) plus a few ticks, the state shows the hold.
    let held = loop {
        let s = next(&states).await;
        if s.msg.faults & faults::WATCHDOG_HOLD != 0 {
            break s.msg;
        }
        assert!(
            stopped_at.elapsed() < Duration::from_millis(600),
            "no watchdog hold"
        );
    };
    assert!(stopped_at.elapsed() >= Duration::from_millis(150));
    assert!(held.safety.watchdog_holds >= 1);
    let moved = held.joints[0] - home.joints[0];
    assert!(
        moved > 0.05 && moved < 0.8,
        "base moved {moved} before the hold"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    let later = next(&states).await.msg;
    assert!(
        (later.joints[0] - held.joints[0]).abs() < 0.01,
        "drifted after hold: {} → {}",
        held.joints[0],
        later.joints[0]
    );

    // 2. Garbage and out-of-range commands: rejected, counted, robot still.
    rig.client
        .session()
        .put(rig.keys.command(), vec![1u8, 2, 3])
        .await
        .unwrap();
    let mut nan = target;
    nan[2] = f64::NAN; // cannot even be encoded: forge it on the wire
    let good = kubi_protocol::encode(
        &TeleopCommand {
            arm_joints: Some(target),
            ..Default::default()
        },
        &Header::new::<TeleopCommand>(0, 0, 0),
    )
    .unwrap();
    let mut forged = good.clone();
    let at = forged
        .windows(8)
        .position(|w| w == target[2].to_le_bytes())
        .unwrap();
    forged[at..at + 8].copy_from_slice(&nan[2].to_le_bytes());
    rig.client
        .session()
        .put(rig.keys.command(), forged)
        .await
        .unwrap();
    let mut beyond = later.joints;
    beyond[2] = 7.0; // elbow past ±2π
    cmd.put(&TeleopCommand {
        arm_joints: Some(beyond),
        ..Default::default()
    })
    .await
    .unwrap();
    let deadline = Instant::now() + WAIT;
    let s = loop {
        let s = next(&states).await.msg;
        if s.safety.malformed >= 2 && s.safety.joint_limit >= 1 {
            break s;
        }
        assert!(Instant::now() < deadline, "counters {:?}", s.safety);
    };
    assert!(
        (s.joints[2] - later.joints[2]).abs() < 0.01,
        "elbow moved on a rejected command"
    );

    // 3. E-stop latches: commands are refused until reset.
    estop
        .put(&EStop {
            action: EStopAction::Engage,
            issuer: "test".into(),
            reason: "test".into(),
        })
        .await
        .unwrap();
    let deadline = Instant::now() + WAIT;
    while next(&states).await.msg.faults & faults::ESTOP_LATCHED == 0 {
        assert!(Instant::now() < deadline);
    }
    let frozen = next(&states).await.msg.joints;
    let mut go = frozen;
    go[0] -= 0.5;
    for _ in 0..20 {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await.unwrap();
        cmd.put(&TeleopCommand {
            arm_joints: Some(go),
            ..Default::default()
        })
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let s = next(&states).await.msg;
    assert_ne!(s.faults & faults::ESTOP_LATCHED, 0);
    assert_eq!(s.mode, Mode::Hold);
    assert!(s.safety.estop_refused >= 20);
    assert!((s.joints[0] - frozen[0]).abs() < 0.01, "moved under e-stop");
    estop
        .put(&EStop {
            action: EStopAction::Reset,
            issuer: "test".into(),
            reason: String::new(),
        })
        .await
        .unwrap();
    let deadline = Instant::now() + WAIT;
    while next(&states).await.msg.faults & faults::ESTOP_LATCHED != 0 {
        assert!(Instant::now() < deadline);
    }
    rig.robot.stop().unwrap();
}

/// Lockstep teleoperation (`AgentConfig::teleop_lockstep`, what `kubi collect` runs): the loop
/// moves into the tick at sim time `s` only once an operator message stamped `≥ s` is in,
/// applies a command at the first tick at or after its stamp, and an operator gone quiet ends
/// the waiting (one timeout, then the watchdog holds) rather than hanging the robot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lockstep_robot_waits_for_the_operators_clock_and_applies_commands_at_their_stamps() {
    const START: u64 = 1_000_000_000;
    const TICK: u64 = 8_000_000;
    let cfg = AgentConfig {
        robot: "lockstep-teleop".into(),
        time: TimeMode::Lockstep,
        teleop_lockstep: Some(Duration::from_secs(1)),
        ..AgentConfig::default()
    };
    let rig = rig(
        cfg,
        SimCameraConfig {
            width: 96,
            height: 64,
        },
    )
    .await;
    let states = rig
        .client
        .subscribe::<RobotState>(&rig.keys.state(), Delivery::Fifo(8192))
        .await
        .unwrap();
    let mode = rig
        .client
        .publisher::<ModeRequest>(&rig.keys.mode())
        .await
        .unwrap();
    let cmd = rig
        .client
        .publisher::<TeleopCommand>(&rig.keys.command())
        .await
        .unwrap();
    assert!(mode.wait_matched(WAIT).await.unwrap());
    assert!(cmd.wait_matched(WAIT).await.unwrap());
    let quiet = |what: &str| {
        let got = states.drain();
        assert!(got.is_empty(), "{what}: {} states", got.len());
    };
    // Nothing from the operator: the robot waits before its tick 0.
    tokio::time::sleep(Duration::from_millis(300)).await;
    quiet("before the operator's first message");

    // The mode request at tick 0's time: tick 0 runs, in teleop, and the loop waits again.
    mode.put_stamped(&ModeRequest { mode: Mode::Teleop }, START)
        .await
        .unwrap();
    let s0 = next(&states).await;
    assert_eq!((s0.msg.step, s0.header.stamp_ns), (0, START));
    assert_eq!(s0.msg.mode, Mode::Teleop);
    tokio::time::sleep(Duration::from_millis(300)).await;
    quiet("after tick 0");

    // A neck command stamped between ticks 2 and 3: ticks 1 and 2 run, not 3.
    let turn = TeleopCommand {
        neck: Some(NeckPose::new(0.3, s0.msg.neck.pitch)),
        ..TeleopCommand::default()
    };
    cmd.put_stamped(&turn, START + 2 * TICK + TICK / 2)
        .await
        .unwrap();
    let s1 = next(&states).await;
    let s2 = next(&states).await;
    assert_eq!((s1.msg.step, s2.msg.step), (1, 2));
    assert_eq!(s2.header.stamp_ns, START + 2 * TICK);
    tokio::time::sleep(Duration::from_millis(300)).await;
    quiet("after tick 2");

    // The operator's next beat (an empty command) at tick 5's time: ticks 3–5 run. The turn is
    // applied at tick 3, so the neck, unmoved through the physics step after tick 2, has moved
    // by the state of tick 4.
    cmd.put_stamped(&TeleopCommand::default(), START + 5 * TICK)
        .await
        .unwrap();
    let mut s = Vec::new();
    for _ in 0..3 {
        s.push(next(&states).await);
    }
    assert_eq!(s.iter().map(|r| r.msg.step).collect::<Vec<_>>(), [3, 4, 5]);
    for r in [&s1, &s2, &s[0]] {
        assert_eq!(r.msg.neck.yaw, s0.msg.neck.yaw, "step {}", r.msg.step);
    }
    assert!(
        s[1].msg.neck.yaw > s0.msg.neck.yaw,
        "tick 4: yaw {} (rest {})",
        s[1].msg.neck.yaw,
        s0.msg.neck.yaw
    );
    assert_eq!(rig.robot.stats().snapshot().teleop_wait_timeouts, 0);

    // The operator goes quiet: after one wait of a second the loop runs on alone, and the
    // watchdog holds the robot.
    let t0 = Instant::now();
    let held = loop {
        let r = next(&states).await;
        if r.msg.faults & faults::WATCHDOG_HOLD != 0 {
            break r;
        }
        assert!(t0.elapsed() < WAIT, "no watchdog hold");
    };
    assert!(t0.elapsed() >= Duration::from_millis(900));
    assert!(held.msg.step > 5);
    assert_eq!(rig.robot.stats().snapshot().teleop_wait_timeouts, 1);
    rig.robot.stop().unwrap();
}
