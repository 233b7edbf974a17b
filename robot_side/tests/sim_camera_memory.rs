//! What one process keeps after each simulated camera is made, used and dropped on its own
//! thread, as the agent's camera thread does once per robot, and so `kubi collect` and
//! `kubi eval` once per episode or trial. Its own test binary, so the resident set measured is
//! this test's alone.
//!
//! Until session 17 every camera's EGL context stayed (destroyed while current, never released):
//! 28.9 MB per camera on Mesa llvmpipe (this test, before the fix), 4.9 GB after 166 collected
//! episodes. Numbers:
//! `cargo test -p kubi-robot --test sim_camera_memory -- --nocapture`.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use kubi_robot::hardware::StereoCamera;
use kubi_robot::sim::{Sim, SimCamera, SimCameraConfig};

fn rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap();
    kb / 1024.0
}

/// One robot's camera: made on a new thread, 10 stereo captures at the cpu profile's size,
/// dropped on that thread when it ends.
fn camera_lifetime() {
    let sim = Sim::load(0).unwrap();
    let cam_sim = sim.clone();
    std::thread::spawn(move || {
        let cfg = SimCameraConfig {
            width: 448,
            height: 252,
        };
        let mut cam = SimCamera::new(&cam_sim, cfg).unwrap();
        for _ in 0..10 {
            let img = cam.capture().unwrap();
            assert_eq!(img.left.data.len(), 448 * 252 * 3);
        }
    })
    .join()
    .unwrap();
}

#[test]
fn a_dropped_sim_camera_gives_its_memory_back() {
    // The first two load the GL driver and fill the allocator's caches.
    camera_lifetime();
    camera_lifetime();
    let before = rss_mb();
    const N: usize = 8;
    for i in 0..N {
        camera_lifetime();
        println!("camera {i}: VmRSS {:.1} MB", rss_mb());
    }
    let per = (rss_mb() - before) / N as f64;
    println!("{per:.2} MB kept per camera (from {before:.1} MB)");
    // Measured by this test: 0.76 MB per camera with the context released, 28.9 MB without.
    assert!(
        per < 10.0,
        "each simulated camera kept {per:.1} MB after it was dropped"
    );
}
