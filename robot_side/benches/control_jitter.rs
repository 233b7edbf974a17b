//! The control loop's period at 500 Hz against the fake UR controller, with the camera's work
//! running beside it (issue #14: goal p99 period error ≤ 1 ms). Each tick reads the arm's
//! state and writes a servo setpoint over RTDE (`UrArm`, the agent's driver, against
//! `drivers::ur::fake`: loopback TCP, the controller streaming at 500 Hz) and is paced by
//! `kubi_robot::pacing::Pacer`, as the agent's control thread is; beside it a thread does a ZED
//! Mini frame's work at 30 Hz (2560×720 YUYV split into two eyes, two JPEGs).
//!
//! First the floor: the pacer alone (no RTDE, no fake, no camera), i.e. how late this OS wakes
//! a sleeping thread, which no work in the loop can beat. Then six runs of the real loop:
//! normal priority and `SCHED_FIFO` 80 (where the OS allows it; otherwise said and skipped),
//! each without the camera's work (the baseline), and with it, the whole wait slept and the
//! last 200 µs spun.
//! Printed per run: the period error (|release − previous release − 2 ms|) and the lateness
//! after the due time, p50 / p99 / max, and the overruns.
//!
//! Run: `cargo bench -p kubi-robot --features test-support --bench control_jitter`.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use kubi_protocol::jpeg::{DEFAULT_QUALITY, JpegCodec};
use kubi_robot::drivers::ur::UrArm;
use kubi_robot::drivers::ur::fake::FakeUr;
use kubi_robot::drivers::uvc::SideBySide;
use kubi_robot::hardware::Arm;
use kubi_robot::pacing::{Pacer, promote_current_thread};

#[path = "common/mod.rs"]
mod common;
use common::p50_p99;

const PERIOD: Duration = Duration::from_millis(2);
const TICKS: u64 = 2500; // 5 s

/// A ZED Mini frame's work at 30 Hz until `stop`.
fn camera_load(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let f = SideBySide::ZED_MINI_HD;
        let buf = vec![128u8; f.width as usize * f.height as usize * 2];
        let mut eyes = f.images().unwrap();
        let codec = JpegCodec::new(DEFAULT_QUALITY).unwrap();
        let pace = Pacer::new(Duration::from_micros(33_333), Duration::ZERO);
        let mut k = 0;
        while !stop.load(Ordering::Relaxed) {
            f.split(&buf, 0, &mut eyes).unwrap();
            let [l, r] = &eyes;
            std::hint::black_box(
                codec
                    .encode_stereo(&l.data, &r.data, l.width, l.height)
                    .unwrap(),
            );
            k += 1;
            pace.wait(k);
        }
        k
    })
}

struct Run {
    period_err_ms: Vec<f64>,
    late_ms: Vec<f64>,
    overruns: u64,
}

/// The tick's work: the state in, a setpoint out (a slow sine on joint 0); `None`: no work
/// (the floor).
fn control(mut arm: Option<&mut UrArm>, spin: Duration, q0: [f64; 6]) -> Run {
    let pacer = Pacer::new(PERIOD, spin);
    let mut last: Option<Instant> = None;
    let mut run = Run {
        period_err_ms: Vec::new(),
        late_ms: Vec::new(),
        overruns: 0,
    };
    for k in 1..=TICKS {
        let w = pacer.wait(k);
        let now = Instant::now();
        if let Some(l) = last {
            let p = (now - l).as_secs_f64() - PERIOD.as_secs_f64();
            run.period_err_ms.push(p.abs() * 1e3);
        }
        last = Some(now);
        run.late_ms.push(w.late.as_secs_f64() * 1e3);
        run.overruns += u64::from(w.overrun);
        if let Some(arm) = arm.as_deref_mut() {
            let r = arm.read().unwrap();
            let mut q = q0;
            q[0] += 0.05 * (k as f64 * PERIOD.as_secs_f64()).sin();
            std::hint::black_box(r);
            arm.set_target(&q).unwrap();
        }
    }
    run
}

fn main() {
    let q0 = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0];
    println!(
        "control loop at {} Hz against the fake UR (RTDE on loopback), camera work at 30 Hz beside it; {} ticks per run",
        1.0 / PERIOD.as_secs_f64(),
        TICKS
    );
    println!(
        "| priority | spin | period error p50 / p99 / max (ms) | late p50 / p99 / max (ms) | overruns |"
    );
    println!("|---|---|---|---|---|");
    let floor = std::thread::spawn(move || control(None, Duration::ZERO, q0))
        .join()
        .unwrap();
    print_row("floor: the pacer alone, normal, no camera", 0, &floor, 0);
    // The baseline in the same run: no camera work beside the loop.
    let runs = [
        (false, 0u64, false),
        (false, 0, true),
        (false, 200, true),
        (true, 0, false),
        (true, 0, true),
        (true, 200, true),
    ];
    for (rt, spin_us, with_camera) in runs {
        {
            let r = std::thread::spawn(move || {
                // The fake controller's and the camera's threads first: a thread inherits the
                // policy of the thread that starts it, and only the control loop is real time.
                let fake = FakeUr::spawn(q0).unwrap();
                let mut arm = UrArm::connect(fake.config()).unwrap();
                let stop = Arc::new(AtomicBool::new(false));
                let cam = with_camera.then(|| camera_load(stop.clone()));
                if rt && let Err(e) = promote_current_thread(80) {
                    stop.store(true, Ordering::Relaxed);
                    if let Some(c) = cam {
                        let _ = c.join();
                    }
                    return Err(e);
                }
                let run = control(Some(&mut arm), Duration::from_micros(spin_us), q0);
                stop.store(true, Ordering::Relaxed);
                let frames = cam.map_or(0, |c| c.join().unwrap());
                drop(arm);
                Ok((run, frames))
            })
            .join()
            .unwrap();
            let name = format!(
                "{}{}",
                if rt { "SCHED_FIFO 80" } else { "normal" },
                if with_camera {
                    ", camera"
                } else {
                    ", no camera"
                }
            );
            match r {
                Ok((run, frames)) => print_row(&name, spin_us, &run, frames),
                Err(e) => println!("| {name} | {spin_us} µs | skipped: {e} | | |"),
            }
        }
    }
}

fn print_row(name: &str, spin_us: u64, run: &Run, frames: u64) {
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let (pe50, pe99) = p50_p99(run.period_err_ms.clone());
    let (l50, l99) = p50_p99(run.late_ms.clone());
    println!(
        "| {name} | {spin_us} µs | {pe50:.3} / {pe99:.3} / {:.3} | {l50:.3} / {l99:.3} / {:.3} | {} (camera frames {frames}) |",
        max(&run.period_err_ms),
        max(&run.late_ms),
        run.overruns
    );
}
