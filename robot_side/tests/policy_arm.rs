//! Policy mode's arm path on the real MuJoCo sim over loopback Zenoh, against a scripted policy
//! server (a plain queryable, no ONNX: the robot never loads models): a chunk of 10-D poses
//! 5 cm above the start goes through the executor, the IK and the safety layer, and the tool
//! gets there with no rejection.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkConfig};
use kubi_protocol::messages::{Mode, Observation, PolicyOutput, PolicyTimings, RobotState};
use kubi_robot::agent::{AgentConfig, PolicyClient, TimeMode};
use kubi_robot::sim::{SimCameraConfig, SimRobot, SimSetup};

const WAIT: Duration = Duration::from_secs(30);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reachable_arm_chunk_moves_the_tool_there() {
    let robot_link = Link::loopback().await.unwrap();
    let server_link = Link::open(&LinkConfig::loopback_connect(&robot_link.locators().await))
        .await
        .unwrap();
    assert!(server_link.wait_for_peers(1, WAIT).await);
    let server = server_link
        .serve::<Observation, PolicyOutput>("kubi/policy/scripted", 4)
        .await
        .unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    let target: Arc<std::sync::Mutex<Option<[f32; 10]>>> = Arc::default();
    let target2 = target.clone();
    let task = tokio::spawn(async move {
        while !done2.load(Ordering::Relaxed) {
            let Ok(Some(q)) = tokio::time::timeout(Duration::from_millis(100), server.recv()).await
            else {
                continue;
            };
            let obs = &q.request.msg;
            let goal = *target2.lock().unwrap().get_or_insert_with(|| {
                let mut g = obs.state.ee_pose.map(|v| v as f32);
                g[2] += 0.05;
                g
            });
            let out = PolicyOutput {
                step: obs.step,
                arm_chunk: vec![goal; 50],
                neck_chunk: vec![[0.0, 0.0]; 10],
                gaze: [0.0; 4],
                timings: PolicyTimings::default(),
            };
            let _ = q.reply(&out, 0).await;
        }
    });

    let cfg = AgentConfig {
        time: TimeMode::Paced,
        policy: Some(PolicyClient {
            start_in_policy: true,
            ..PolicyClient::new("scripted")
        }),
        ..AgentConfig::default()
    };
    let states = robot_link
        .subscribe::<RobotState>("kubi/sim/state", Delivery::Latest)
        .await
        .unwrap();
    let setup = SimSetup {
        agent: cfg,
        camera: SimCameraConfig {
            width: 160,
            height: 120,
        },
        start_ns: 1_000_000_000,
        apple: None,
    };
    let agent = SimRobot::start(&robot_link, setup).await.unwrap();
    let first = tokio::time::timeout(WAIT, states.recv())
        .await
        .unwrap()
        .unwrap()
        .msg;
    let deadline = Instant::now() + WAIT;
    let reached = loop {
        assert!(
            Instant::now() < deadline,
            "never reached: {:?}",
            agent.stats()
        );
        let s = tokio::time::timeout(WAIT, states.recv())
            .await
            .unwrap()
            .unwrap()
            .msg;
        let goal = *target.lock().unwrap();
        if let Some(g) = goal
            && (s.ee_pose[2] - f64::from(g[2])).abs() < 0.005
            && (s.ee_pose[0] - f64::from(g[0])).abs() < 0.005
        {
            break s;
        }
    };
    assert_eq!(reached.mode, Mode::Policy);
    let moved = first
        .joints
        .iter()
        .zip(reached.joints.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(moved > 0.01, "joints moved only {moved}");
    let c = reached.safety;
    assert_eq!(
        (c.non_finite, c.joint_limit, c.workspace, c.estop_refused),
        (0, 0, 0, 0)
    );
    assert_eq!(agent.stats().policy_ik_failures.load(Ordering::Relaxed), 0);
    done.store(true, Ordering::Relaxed);
    agent.stop().unwrap();
    task.await.unwrap();
}
