//! End to end, in one process on loopback Zenoh: the MuJoCo sim robot in policy mode under the
//! inference server (real ONNX Runtime, the committed small neck test models). The robot moves
//! for ~3 s at its 125 Hz rate without faults other than expected clamps; stopping the server
//! makes it hold within the watchdog, flagged `POLICY_STALLED`.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkConfig, Subscriber};
use kubi_models::server::PolicyServer;
use kubi_models::{Pipeline, PipelineOptions};
use kubi_protocol::messages::{Mode, RobotState, faults};
use kubi_robot::agent::{AgentConfig, PolicyClient, TimeMode};
use kubi_robot::sim::{SimCameraConfig, SimRobot, SimSetup};

const WAIT: Duration = Duration::from_secs(30);

fn models(variant: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/testdata")
        .join(variant)
}

/// Poll the latest state until `pred` holds or the deadline passes.
async fn wait_state(
    sub: &Subscriber<RobotState>,
    within: Duration,
    pred: impl Fn(&RobotState) -> bool,
) -> Option<(RobotState, Instant)> {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        if let Ok(Some(s)) = tokio::time::timeout(Duration::from_millis(100), sub.recv()).await
            && pred(&s.msg)
        {
            return Some((s.msg, Instant::now()));
        }
    }
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sim_robot_acts_under_the_served_policy_and_holds_when_it_stops() {
    let robot_link = Link::loopback().await.unwrap();
    let server_link = Link::open(&LinkConfig::loopback_connect(&robot_link.locators().await))
        .await
        .unwrap();
    assert!(server_link.wait_for_peers(1, WAIT).await);
    let pipeline = Pipeline::load_with(
        models("neck"),
        &PipelineOptions {
            intra_threads: Some(1),
            ..Default::default()
        },
    )
    .unwrap();
    let server = PolicyServer::start(&server_link, "neck-e2e", pipeline)
        .await
        .unwrap();

    let cfg = AgentConfig {
        time: TimeMode::Paced,
        policy: Some(PolicyClient {
            start_in_policy: true,
            ..PolicyClient::new("neck-e2e")
        }),
        ..AgentConfig::default()
    };
    let watchdog = Duration::from_nanos(cfg.safety.watchdog_ns);
    let states = robot_link
        .subscribe::<RobotState>("kubi/sim/state", Delivery::Latest)
        .await
        .unwrap();
    let setup = SimSetup {
        agent: cfg,
        camera: SimCameraConfig {
            width: 320,
            height: 240,
        },
        start_ns: 1_000_000_000,
        apple: None,
    };
    let agent = SimRobot::start(&robot_link, setup).await.unwrap();
    let stats = agent.stats().clone();

    // The first replies arrive and get executed.
    let deadline = Instant::now() + WAIT;
    while stats.policy_steps.load(Ordering::Relaxed) < 3 {
        assert!(
            Instant::now() < deadline,
            "no policy step executed: {stats:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (s0, _) = wait_state(&states, WAIT, |s| s.mode == Mode::Policy)
        .await
        .unwrap();
    let (ticks0, overruns0, t0) = (
        stats.ticks.load(Ordering::Relaxed),
        stats.overruns.load(Ordering::Relaxed),
        Instant::now(),
    );
    tokio::time::sleep(Duration::from_secs(3)).await;
    let (s1, _) = wait_state(&states, WAIT, |_| true).await.unwrap();
    let elapsed = t0.elapsed().as_secs_f64();
    let ticks = stats.ticks.load(Ordering::Relaxed) - ticks0;
    let overruns = stats.overruns.load(Ordering::Relaxed) - overruns0;
    let period_ms = elapsed * 1e3 / ticks as f64;
    let moved_neck = (s1.neck.yaw - s0.neck.yaw)
        .abs()
        .max((s1.neck.pitch - s0.neck.pitch).abs());
    let moved_arm = s0
        .joints
        .iter()
        .zip(s1.joints.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!(
        "3 s in policy mode: period {period_ms:.2} ms, {overruns} overruns, neck moved {moved_neck:.3} rad, \
         arm {moved_arm:.4} rad; safety {:?}; agent {stats:?}",
        s1.safety
    );
    assert_eq!(s1.mode, Mode::Policy);
    assert!(
        moved_neck > 0.02 || moved_arm > 0.02,
        "the robot did not move"
    );
    assert!(
        (7.0..9.5).contains(&period_ms),
        "control period {period_ms} ms"
    );
    assert!(
        overruns <= ticks / 20,
        "{overruns} overruns in {ticks} ticks"
    );
    assert!(stats.policy_replies.load(Ordering::Relaxed) >= 10);
    let c = s1.safety;
    assert_eq!(
        (c.non_finite, c.joint_limit, c.estop_refused, c.malformed),
        (0, 0, 0, 0)
    );
    assert_eq!(
        c.watchdog_holds, s0.safety.watchdog_holds,
        "held while replies came"
    );
    assert_eq!(
        s1.faults & (faults::POLICY_STALLED | faults::WATCHDOG_HOLD),
        0
    );

    // Stop the server: the robot holds within the watchdog (plus a frame and the state's path).
    let stopped = Instant::now();
    tokio::task::spawn_blocking(move || server.stop())
        .await
        .unwrap();
    let (held, at) = wait_state(&states, WAIT, |s| {
        s.faults & faults::POLICY_STALLED != 0 && s.faults & faults::WATCHDOG_HOLD != 0
    })
    .await
    .expect("the robot never held");
    let took = at - stopped;
    println!("held {took:?} after the server stopped (watchdog {watchdog:?})");
    assert!(took < watchdog + Duration::from_millis(400), "{took:?}");
    assert!(held.safety.watchdog_holds > c.watchdog_holds);
    // Holding: the neck stays where it is.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (later, _) = wait_state(&states, WAIT, |_| true).await.unwrap();
    assert!((later.neck.yaw - held.neck.yaw).abs() < 0.02);
    assert!((later.neck.pitch - held.neck.pitch).abs() < 0.02);
    assert!(stats.policy_stalls.load(Ordering::Relaxed) >= 1);
    agent.stop().unwrap();
}
