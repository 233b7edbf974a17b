//! A scripted grasp over the link: open, approach from above, close, lift — the apple leaves the
//! desk by friction alone (the sim has no weld or attach trick).

use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkConfig};
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::*;
use kubi_robot::agent::{AgentConfig, TimeMode};
use kubi_robot::safety::SafetyConfig;
use kubi_robot::sim::{SimCameraConfig, SimRobot, SimSetup};
use kubi_robot_model::scene::{self, GRID};
use nalgebra::{Isometry3, Translation3, Vector3};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scripted_grasp_lifts_the_apple() {
    let cell = GRID[20];
    let apple0 = cell.apple_centre();
    let robot_link = Link::loopback().await.unwrap();
    let client = Link::open(&LinkConfig::loopback_connect(&robot_link.locators().await))
        .await
        .unwrap();
    assert!(client.wait_for_peers(1, Duration::from_secs(10)).await);
    let cfg = AgentConfig {
        time: TimeMode::Paced,
        safety: SafetyConfig {
            arm: kubi_robot::safety::JointLimits {
                max_velocity: [1.5; 6],
                ..scene::task_limits().unwrap()
            },
            min_tool_z: scene::DESK_TOP_Z + 0.01,
            ..SafetyConfig::default()
        },
        ..AgentConfig::default()
    };
    let keys = RobotKeys::new(&cfg.robot).unwrap();
    let setup = SimSetup {
        agent: cfg,
        camera: SimCameraConfig {
            width: 64,
            height: 36,
        },
        start_ns: 0,
        apple: Some(apple0),
    };
    let agent = SimRobot::start(&robot_link, setup).await.unwrap();
    let sim = agent.sim().clone();
    let states = client
        .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
        .await
        .unwrap();
    let cmd = client
        .publisher::<TeleopCommand>(&keys.command())
        .await
        .unwrap();
    let mode = client.publisher::<ModeRequest>(&keys.mode()).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await.unwrap();
        let s = tokio::time::timeout(Duration::from_secs(5), states.recv())
            .await
            .unwrap()
            .unwrap();
        if s.msg.mode == Mode::Teleop {
            break;
        }
        assert!(Instant::now() < deadline);
    }
    let ur5 = sim.arm_model();
    let pose =
        |p: Vector3<f64>| Isometry3::from_parts(Translation3::from(p), scene::grasp_rotation());
    let mut q = tokio::time::timeout(Duration::from_secs(5), states.recv())
        .await
        .unwrap()
        .unwrap()
        .msg
        .joints;
    let start_tcp = ur5.fk_world(&q).translation.vector;

    // Each phase: move the TCP in a straight line to `to` over `secs`, gripper at `grip`, at 50 Hz.
    let phases = [
        (apple0 + Vector3::new(0.0, 0.0, 0.15), 0.0, 2.0),
        (apple0 + Vector3::new(0.0, 0.0, 0.15), 0.0, 0.3),
        (apple0, 0.0, 1.5),
        (apple0, 1.0, 1.0),
        (apple0 + Vector3::new(0.0, 0.0, 0.15), 1.0, 1.5),
        (apple0 + Vector3::new(0.0, 0.0, 0.15), 1.0, 0.5),
    ];
    let mut from = start_tcp;
    for (to, grip, secs) in phases {
        let n = (secs * 50.0) as usize;
        for i in 1..=n {
            let p = from + (to - from) * (i as f64 / n as f64);
            q = ur5.ik_world(&pose(p), &q).unwrap();
            cmd.put(&TeleopCommand {
                arm_joints: Some(q),
                gripper: Some(grip),
                neck: None,
            })
            .await
            .unwrap();
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        from = to;
    }
    let apple = sim.world().apple_position();
    let tcp = sim.world().tcp_pose().translation.vector;
    let s = states.recv().await.unwrap().msg;
    agent.stop().unwrap();
    assert_eq!(
        s.safety.joint_limit + s.safety.workspace + s.safety.non_finite,
        0,
        "{:?}",
        s.safety
    );
    assert!(
        apple.z > apple0.z + 0.10,
        "apple at z {} (rest {}), tcp at {tcp:?}",
        apple.z,
        apple0.z
    );
    assert!(
        (apple - tcp).norm() < 0.03,
        "apple {apple:?} is not in the gripper at {tcp:?}"
    );
    // Commanded closed, but the fingers stop on the 7 cm apple: partly closed.
    assert!(
        s.gripper > 0.1 && s.gripper < 0.9,
        "gripper reading {}",
        s.gripper
    );
}
