//! The deterministic policy mode (`PolicyClient::wait_for_replies` in lockstep time) on the
//! real MuJoCo sim over loopback Zenoh, against a scripted policy server whose replies take a
//! random 0–15 ms: the control loop waits for every reply, so two runs end in the same state
//! bit for bit, every observation is sent and answered, and an injected reply delay of K
//! steps leaves exactly K more steps uncovered at the start.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use kubi_link::{Link, LinkConfig};
use kubi_protocol::messages::{Observation, PolicyOutput, PolicyTimings};
use kubi_robot::agent::{AgentConfig, AgentCounters, PolicyClient, TimeMode};
use kubi_robot::sim::{SimCameraConfig, SimRobot, SimSetup};

const WAIT: Duration = Duration::from_secs(30);
/// 2 s of simulated time at 125 Hz.
const TICKS: u64 = 250;

/// What a run ended in: the tool point, the apple and the sim clock, as raw bits.
#[derive(Debug, PartialEq, Eq)]
struct End {
    tool: [u64; 3],
    apple: [u64; 3],
    time: u64,
}

// A test helper outside #[test]: failures here are test failures.
#[allow(clippy::unwrap_used)]
async fn run(delay_steps: u32) -> (End, AgentCounters, f64) {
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
    let task = tokio::spawn(async move {
        let mut jitter = kubi_protocol::rand::SplitMix64::new(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .subsec_nanos()
                .into(),
        );
        while !done2.load(Ordering::Relaxed) {
            let Ok(Some(q)) = tokio::time::timeout(Duration::from_millis(100), server.recv()).await
            else {
                continue;
            };
            // Replies take a random time: a loop that did not wait would see them at
            // different ticks in each run.
            tokio::time::sleep(Duration::from_micros(jitter.next_u64() % 15_000)).await;
            let obs = &q.request.msg;
            // A chunk that depends on the observation: up and sideways from where the tool is.
            let arm_chunk = (0..50)
                .map(|i| {
                    let mut g = obs.state.ee_pose.map(|v| v as f32);
                    g[1] += 0.0005 * i as f32;
                    g[2] += 0.001 * i as f32;
                    g
                })
                .collect();
            let out = PolicyOutput {
                step: obs.step,
                arm_chunk,
                neck_chunk: vec![[0.004, 0.002]; 10],
                gaze: [0.0; 4],
                timings: PolicyTimings::default(),
            };
            let _ = q.reply(&out, 0).await;
        }
    });
    let cfg = AgentConfig {
        time: TimeMode::Lockstep,
        max_ticks: Some(TICKS),
        policy: Some(PolicyClient {
            start_in_policy: true,
            wait_for_replies: true,
            reply_delay_steps: delay_steps,
            ..PolicyClient::new("scripted")
        }),
        ..AgentConfig::default()
    };
    let setup = SimSetup {
        agent: cfg,
        camera: SimCameraConfig {
            width: 160,
            height: 120,
        },
        start_ns: 1_000_000_000,
        apple: None,
    };
    let robot = SimRobot::start(&robot_link, setup).await.unwrap();
    let t0 = std::time::Instant::now();
    while !robot.finished() {
        assert!(t0.elapsed() < WAIT, "the lockstep run did not finish");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let stats = robot.stats().clone();
    let moved = robot.motion().unwrap().tool_m;
    let sim = robot.stop().unwrap();
    // Read once every thread has ended (`finished()` waits for the camera's last frame too;
    // when it looked at the control loop only, a read saw 59 or 60 frames).
    let counters = stats.snapshot();
    done.store(true, Ordering::Relaxed);
    task.await.unwrap();
    let w = sim.world();
    let tool = w.tcp_pose().translation.vector;
    let apple = w.apple_position();
    let end = End {
        tool: [tool.x.to_bits(), tool.y.to_bits(), tool.z.to_bits()],
        apple: [apple.x.to_bits(), apple.y.to_bits(), apple.z.to_bits()],
        time: w.time().to_bits(),
    };
    (end, counters, moved)
}

/// The counters without the last frame's query and reply: the loop's end stops the policy
/// thread, which may or may not have sent that query yet.
fn settled(c: &AgentCounters) -> AgentCounters {
    AgentCounters {
        policy_queries: 0,
        policy_replies: 0,
        ..*c
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_policy_runs_repeat_bit_for_bit_and_injected_delay_shifts_coverage() {
    let (a, ca, moved) = run(0).await;
    let (b, cb, _) = run(0).await;
    assert_eq!(a, b, "two lockstep runs with the same policy differ");
    // Every frame of the run is an observation and each got its answer before the next tick.
    let frames = ca.frames_published;
    assert!(frames >= 59, "only {frames} frames in 2 s");
    assert!((frames - 1..=frames).contains(&ca.policy_queries), "{ca:?}");
    assert!(
        (ca.policy_queries - 1..=ca.policy_queries).contains(&ca.policy_replies),
        "{ca:?}"
    );
    assert_eq!(ca.policy_errors, 0);
    assert_eq!(ca.policy_stalls, 0, "a waiting loop never stalls: {ca:?}");
    assert_eq!(
        settled(&ca),
        settled(&cb),
        "counters differ between two identical runs"
    );
    // The chunks were executed, not only received: the tool went up and sideways.
    assert!(moved > 0.02, "the tool moved only {moved} m");
    let (d, cd, _) = run(3).await;
    assert_eq!(
        cd.policy_uncovered,
        ca.policy_uncovered + 3,
        "a 3-step reply delay leaves 3 more steps uncovered: {ca:?} vs {cd:?}"
    );
    assert_ne!(a, d);
    // 12 steps (400 ms, longer than the watchdog and than the 10-step neck chunk): the robot
    // asks ahead instead of at every frame, waits only for the first chunk (12 more steps than
    // at 0), never holds after it, moves the neck through the expired chunks' endpoints, and
    // repeats bit for bit.
    let (e, ce, moved_e) = run(12).await;
    let (f, cf, _) = run(12).await;
    assert_eq!(e, f, "two lockstep runs at 12 steps of delay differ");
    assert_eq!(settled(&ce), settled(&cf));
    assert_eq!(ce.policy_uncovered, ca.policy_uncovered + 12, "{ce:?}");
    assert_eq!(ce.policy_waiting, ce.policy_uncovered, "{ce:?}");
    assert_eq!((ce.policy_gaps, ce.policy_stalls), (0, 0), "{ce:?}");
    assert!(ce.policy_queries < ce.frames_published / 2, "{ce:?}");
    assert!(ce.policy_neck_endpoint > 0, "{ce:?}");
    assert!(moved_e > 0.02, "the tool moved only {moved_e} m");
}
