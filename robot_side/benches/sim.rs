//! Simulated robot timings on this machine: physics step, stereo render at several sizes, two
//! cameras rendering from two threads at once, and the agent's 125 Hz loop period in paced mode.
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
    threads_sharing_gl(&sim);
    drop(sim);
    loop_jitter(320, 180);
}

/// Stereo captures at the cpu profile's 448×252 from one camera, then from two cameras on two
/// threads at once (as `kubi eval --jobs 2` runs them): per-capture p50/p99 and the captures
/// per second of all threads together. Every camera of a process serialises its GL work
/// (`sim::camera`'s lock, against Mesa 22.3's llvmpipe use-after-free), so two threads gain
/// only what the physics copy and forward kinematics outside the lock allow.
fn threads_sharing_gl(sim: &Sim) {
    const SECONDS: f64 = 5.0;
    let run = |threads: usize| {
        let start = std::sync::Barrier::new(threads);
        let per_thread: Vec<Vec<f64>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..threads)
                .map(|_| {
                    let sim = sim.clone();
                    let start = &start;
                    s.spawn(move || {
                        let cfg = SimCameraConfig {
                            width: 448,
                            height: 252,
                        };
                        let mut cam = SimCamera::new(&sim, cfg).unwrap();
                        cam.capture().unwrap(); // warm-up
                        start.wait();
                        let begin = Instant::now();
                        let mut t_ms = Vec::new();
                        while begin.elapsed().as_secs_f64() < SECONDS {
                            let t = Instant::now();
                            cam.capture().unwrap();
                            t_ms.push(t.elapsed().as_secs_f64() * 1e3);
                        }
                        t_ms
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let rate = per_thread.iter().map(Vec::len).sum::<usize>() as f64 / SECONDS;
        let (p50, p99) = p50_p99(per_thread.concat());
        println!(
            "| stereo capture 448×252, {threads} camera(s) on {threads} thread(s) at once: \
             {rate:.1} captures/s in all | {p50:.1} | {p99:.1} |"
        );
        rate
    };
    let one = run(1);
    let two = run(2);
    println!(
        "(two threads: {:.2}× one thread's captures per second)",
        two / one
    );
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
