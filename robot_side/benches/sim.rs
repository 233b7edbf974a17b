//! Simulated robot timings on this machine: physics step, stereo render at several sizes, and
//! the agent's 125 Hz loop period in paced mode.
//!
//! Run: `cargo bench -p kubi-robot --bench sim` (prints a table).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use kubi_robot::hardware::StereoCamera;
use kubi_robot::sim::{Sim, SimCamera, SimCameraConfig, SimRobot, SimSetup};

#[path = "common/mod.rs"]
mod common;
use common::p50_p99;

fn main() {
    let sim = Sim::load(0).unwrap();
    // Physics: one 2 ms MuJoCo step of the whole scene.
    let mut steps = Vec::new();
    for _ in 0..2000 {
        let t = Instant::now();
        sim.world().step_for(0.002);
        steps.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (p50, p99) = p50_p99(steps);
    println!("| what | p50 (ms) | p99 (ms) |");
    println!("|---|---|---|");
    println!("| physics step (2 ms of sim time) | {p50:.3} | {p99:.3} |");
    for (w, h, n) in [
        (1280u32, 720u32, 20usize),
        (640, 360, 30),
        (320, 180, 60),
        (160, 90, 60),
    ] {
        let mut cam = SimCamera::new(
            &sim,
            SimCameraConfig {
                width: w,
                height: h,
            },
        )
        .unwrap();
        cam.capture().unwrap(); // warm-up
        let mut t_ms = Vec::new();
        for _ in 0..n {
            let t = Instant::now();
            cam.capture().unwrap();
            t_ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let (p50, p99) = p50_p99(t_ms);
        println!("| stereo capture {w}×{h} (2 eyes) | {p50:.1} | {p99:.1} |");
    }
    drop(sim);
    loop_jitter(320, 180);
}

/// The agent paced at 125 Hz on a loopback link with the camera at 30 Hz: the period between
/// consecutive states as stamped by the loop when it published them (wall clock), and as they
/// arrived at a subscriber in another session.
fn loop_jitter(w: u32, h: u32) {
    use kubi_link::{Delivery, Link, LinkConfig};
    use kubi_protocol::messages::RobotState;
    use kubi_robot::agent::{AgentConfig, TimeMode};
    use std::time::Duration;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let robot = Link::loopback().await.unwrap();
        let client = Link::open(&LinkConfig::loopback_connect(&robot.locators().await))
            .await
            .unwrap();
        assert!(client.wait_for_peers(1, Duration::from_secs(10)).await);
        let cfg = AgentConfig {
            time: TimeMode::Paced,
            ..AgentConfig::default()
        };
        let states = client
            .subscribe::<RobotState>("kubi/sim/state", Delivery::Fifo(8192))
            .await
            .unwrap();
        let setup = SimSetup {
            agent: cfg,
            camera: SimCameraConfig { width: w, height: h },
            start_ns: kubi_protocol::time::now_ns(),
            apple: None,
        };
        let handle = SimRobot::start(&robot, setup).await.unwrap();
        tokio::time::sleep(Duration::from_secs(1)).await;
        states.drain();
        tokio::time::sleep(Duration::from_secs(10)).await;
        let got = states.drain();
        let frames = handle.stats().frames_published.load(std::sync::atomic::Ordering::Relaxed);
        handle.stop().unwrap();
        let period = |f: &dyn Fn(&kubi_link::Received<RobotState>) -> u64| {
            p50_p99(got.windows(2).map(|p| (f(&p[1]) as f64 - f(&p[0]) as f64) / 1e6).collect())
        };
        let (s50, s99) = period(&|r| r.header.sent_ns);
        let (r50, r99) = period(&|r| r.recv_ns);
        println!("| agent loop period at publish, 125 Hz paced, camera {w}×{h} @30 Hz ({} states) | {s50:.3} | {s99:.3} |", got.len());
        println!("| state inter-arrival at a loopback subscriber | {r50:.3} | {r99:.3} |");
        println!("(camera published {frames} frames during the run, including warm-up)");
    });
}
