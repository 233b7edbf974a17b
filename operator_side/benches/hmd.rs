//! HMD render time on this machine's wgpu adapter (lavapipe on CPU-only machines).
//!
//! `cargo bench -p kubi-operator --bench hmd` prints medians and p99 of:
//! - a stereo HMD frame at the Vive Pro Eye's 1440×1600 per eye (render + wait for the GPU),
//! - the same with a new 1280×720 camera image uploaded to both eyes first (every third HMD frame
//!   at 90 Hz does this with a 30 Hz camera),
//! - a half-size 720×800 per-eye frame (what `kubi demo` renders on a 2-core CPU),
//! - the readback of a full frame to the CPU (for PNGs; not on the display path),
//! - the baseline: an empty frame (clear only) at 1440×1600, measured in the same run.
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::sync::Arc;
use std::time::Instant;

use kubi_operator::app::p50_p99;
use kubi_operator::projection::{
    EyeDisplay, EyeRig, ImageModel, Side, ViewMode, eye_pose, head_pose_for_neck, plane_for,
};
use kubi_operator::render::{EyeView, Gpu, HeadlessHmd, rgba_from_rgb};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::messages::NeckPose;
use kubi_protocol::test_scene;

fn views(image: ImageModel, with_plane: bool) -> [EyeView; 2] {
    let rig = EyeRig::default();
    let capture = NeckPose::new(0.1, 0.6);
    let head = head_pose_for_neck(&NeckPose::new(0.15, 0.55), [0.0; 3]);
    Side::BOTH.map(|side| EyeView {
        plane: with_plane
            .then(|| plane_for(ViewMode::Decoupled, &capture, &head, &rig, side, image, 1.0)),
        eye: eye_pose(&head, &rig, side),
    })
}

fn main() {
    let n: usize = std::env::var("KUBI_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let gpu = Arc::new(Gpu::headless().unwrap());
    println!("adapter: {}", gpu.describe());
    let (w, h) = (1280, 720);
    let image = ImageModel {
        width: w,
        height: h,
        intrinsics: Intrinsics::zed_mini(w, h),
    };
    let (l, r) = test_scene::stereo_pair(w, h);
    let (l, r) = (rgba_from_rgb(&l), rgba_from_rgb(&r));

    let run = |label: &str, display: EyeDisplay, upload: bool, plane: bool, read_back: bool| {
        let mut hmd = HeadlessHmd::new(gpu.clone(), [display, display]);
        hmd.renderer.upload(Side::Left, &l, w, h).unwrap();
        hmd.renderer.upload(Side::Right, &r, w, h).unwrap();
        let v = views(image, plane);
        for _ in 0..10 {
            hmd.render(&v, read_back).unwrap();
        }
        let mut t = Vec::with_capacity(n);
        for _ in 0..n {
            let t0 = Instant::now();
            if upload {
                hmd.renderer.upload(Side::Left, &l, w, h).unwrap();
                hmd.renderer.upload(Side::Right, &r, w, h).unwrap();
            }
            hmd.render(&v, read_back).unwrap();
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let (p50, p99) = p50_p99(&t);
        println!("{label:<52} p50 {p50:7.3} ms  p99 {p99:7.3} ms");
        p50
    };
    let vive = EyeDisplay::vive_pro_eye();
    let half = EyeDisplay::vive_pro_eye_sized(720, 800);
    let base = run(
        "baseline: clear only, 2×1440×1600",
        vive,
        false,
        false,
        false,
    );
    let full = run(
        "stereo frame 2×1440×1600 (render + wait)",
        vive,
        false,
        true,
        false,
    );
    let up = run(
        "stereo frame 2×1440×1600 + upload 2×1280×720",
        vive,
        true,
        true,
        false,
    );
    let halfp = run(
        "stereo frame 2×720×800 (render + wait)",
        half,
        false,
        true,
        false,
    );
    let rb = run(
        "stereo frame 2×1440×1600 + readback to CPU",
        vive,
        false,
        true,
        true,
    );
    println!(
        "ratios vs clear-only: frame {:.2}×, +upload {:.2}×, +readback {:.2}×; half-size frame {:.2}× of full",
        full / base,
        up / base,
        rb / base,
        halfp / full
    );
    println!(
        "90 Hz budget 11.1 ms: full frame uses {:.0}%",
        full / (1000.0 / 90.0) * 100.0
    );
}
