//! The UVC stereo camera's per-frame work on this machine, against the 33.3 ms of a 30 Hz
//! frame (issue #14): a ZED Mini's 2560×720 side-by-side YUYV frame split into two RGB eyes,
//! (both eyes on one thread, the baseline, and one eye per thread as `SideBySide::split` does),
//! then both eyes JPEG-encoded as the agent sends them (the robot's default quality, the two
//! eyes on two threads). No device: the frame is synthetic (a colour ramp; JPEG time depends on
//! content, a real scene's detail may cost more).
//!
//! Run: `cargo bench -p kubi-robot --bench uvc` (prints a table of medians and p99s).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use kubi_protocol::jpeg::{DEFAULT_QUALITY, JpegCodec};
use kubi_robot::drivers::uvc::SideBySide;

#[path = "common/mod.rs"]
mod common;
use common::p50_p99;

fn main() {
    let f = SideBySide::ZED_MINI_HD;
    let (w, h) = (f.width as usize, f.height as usize);
    // A YUYV ramp: luma across, chroma down, different halves.
    let mut buf = vec![0u8; w * h * 2];
    for y in 0..h {
        for x in (0..w).step_by(2) {
            let at = (y * w + x) * 2;
            buf[at] = (16 + (x * 219 / w)) as u8;
            buf[at + 1] = (16 + (y * 224 / h)) as u8;
            buf[at + 2] = (16 + ((x + 1) * 219 / w)) as u8;
            buf[at + 3] = (240 - (y * 224 / h) - (x >= w / 2) as usize * 40) as u8;
        }
    }
    let mut eyes = f.images().unwrap();
    let codec = JpegCodec::new(DEFAULT_QUALITY).unwrap();
    let n = 60;
    let (mut split, mut jpeg, mut total) = (Vec::new(), Vec::new(), Vec::new());
    let mut one_thread = Vec::new();
    for i in 0..n + 5 {
        // The baseline, in the same run: both eyes on this thread.
        let t = Instant::now();
        for (eye, img) in eyes.iter_mut().enumerate() {
            f.split_eye(&buf, 0, eye, img).unwrap();
        }
        if i >= 5 {
            one_thread.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let t0 = Instant::now();
        f.split(&buf, 0, &mut eyes).unwrap();
        let t1 = Instant::now();
        let [l, r] = &eyes;
        let out = codec
            .encode_stereo(&l.data, &r.data, l.width, l.height)
            .unwrap();
        let t2 = Instant::now();
        std::hint::black_box(out);
        if i >= 5 {
            split.push((t1 - t0).as_secs_f64() * 1e3);
            jpeg.push((t2 - t1).as_secs_f64() * 1e3);
            total.push((t2 - t0).as_secs_f64() * 1e3);
        }
    }
    println!("| ZED Mini HD frame, {n} frames | p50 (ms) | p99 (ms) |");
    println!("|---|---|---|");
    for (what, v) in [
        (
            "YUYV 2560×720 → two RGB 1280×720, one thread (baseline)",
            one_thread,
        ),
        (
            "YUYV 2560×720 → two RGB 1280×720, one eye per thread",
            split,
        ),
        ("two JPEGs (quality {DEFAULT_QUALITY}, two threads)", jpeg),
        ("both, per frame (budget 33.3 ms at 30 Hz)", total),
    ] {
        let (p50, p99) = p50_p99(v);
        let what = what.replace("{DEFAULT_QUALITY}", &DEFAULT_QUALITY.to_string());
        println!("| {what} | {p50:.2} | {p99:.2} |");
    }
}
