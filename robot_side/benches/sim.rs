//! Simulated robot timings on this machine: physics step, stereo render at several sizes, and
//! the agent's 125 Hz loop period in paced mode.
//!
//! Run: `cargo bench -p kubi-robot --bench sim` (prints a table).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use kubi_robot::hardware::StereoCamera;
use kubi_robot::sim::{Sim, SimCamera, SimCameraConfig};

fn median_ms(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (
        v[v.len() / 2],
        v[((v.len() - 1) as f64 * 0.99).round() as usize],
    )
}

fn main() {
    let sim = Sim::load(0).unwrap();
    // Physics: one 2 ms MuJoCo step of the whole scene.
    let mut steps = Vec::new();
    for _ in 0..2000 {
        let t = Instant::now();
        sim.world().step_for(0.002);
        steps.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (p50, p99) = median_ms(steps);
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
        let (p50, p99) = median_ms(t_ms);
        println!("| stereo capture {w}×{h} (2 eyes) | {p50:.1} | {p99:.1} |");
    }
}
