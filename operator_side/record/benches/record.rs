//! Recording bench: the sustained write rate of the real episode writer against the live data
//! rate of the paper's setup (2×30 Hz 1280×720 JPEG, 125 Hz robot state, 90 Hz gaze), and the
//! file size per minute of live data.
//!
//! Real wire payloads (envelope + bincode, real JPEGs of `kubi_protocol::test_scene`'s desk
//! scene, encoded once and reused) go through `EpisodeWriter::write_payload` — decode, encode into the
//! Foxglove/JSON channels, zstd chunks — into a file in the temp dir, which is fsynced before the
//! clock stops. Each repetition writes `--seconds` of live data as fast as it goes; the report
//! gives medians over `--reps`.
//!
//! ```sh
//! cargo bench -p kubi-record --bench record                 # 10 s of live data × 5
//! cargo bench -p kubi-record --bench record -- --seconds 30 --reps 7
//! ```
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::time::Instant;

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::geometry::STEREO_BASELINE_M;
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::messages::*;
use kubi_protocol::rotation::Pose10;
use kubi_protocol::test_scene;
use kubi_protocol::{Header, Message, encode};
use kubi_record::{EpisodeMeta, EpisodeWriter, Topic, WriterOptions};

const FRAME_HZ: u64 = 30;
const STATE_HZ: u64 = 125;
const GAZE_HZ: u64 = 90;
const T0: u64 = 1_750_000_000_000_000_000;
/// Distinct stereo pairs cycled through (more than a 4 MiB chunk holds).
const DISTINCT_FRAMES: usize = 48;

fn arg(args: &[String], name: &str, default: f64) -> f64 {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn wire<M: Message>(msg: &M, seq: u64, stamp: u64) -> Vec<u8> {
    encode(msg, &Header::new::<M>(seq, stamp, stamp + 2_000_000)).unwrap()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = arg(&args, "--seconds", 10.0).max(1.0) as u64;
    let reps = arg(&args, "--reps", 5.0).max(1.0) as usize;
    let (w, h) = (1280, 720);
    // DISTINCT frames, with sensor-like noise and a slow pan: identical JPEGs would let zstd
    // deduplicate whole frames inside a chunk and flatter both the rate and the file size.
    let (l, r) = test_scene::stereo_pair(w, h);
    let codec = JpegCodec::default();
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    let mut noisy = |img: &[u8], shift: usize| -> Vec<u8> {
        let row = w as usize * 3;
        (0..img.len())
            .map(|i| {
                let (y, x) = (i / row, i % row);
                let src = img[y * row + (x + shift * 3) % row];
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                src.saturating_add((rng % 9) as u8).saturating_sub(4)
            })
            .collect()
    };
    let frames: Vec<StereoFrame> = (0..DISTINCT_FRAMES)
        .map(|k| {
            let (lj, rj) = codec
                .encode_stereo(&noisy(&l, k), &noisy(&r, k), w, h)
                .unwrap();
            StereoFrame {
                width: w,
                height: h,
                intrinsics: Intrinsics::zed_mini(w, h),
                baseline_m: STEREO_BASELINE_M,
                neck: NeckPose::new(0.3, 0.6),
                left_jpeg: lj,
                right_jpeg: rj,
            }
        })
        .collect();
    let jpeg_kb = frames
        .iter()
        .map(|f| (f.left_jpeg.len() + f.right_jpeg.len()) as f64 / 2e3)
        .sum::<f64>()
        / frames.len() as f64;
    let tool = kubi_robot_model::scene::home_tcp();
    let state = RobotState {
        step: 0,
        joints: kubi_robot_model::scene::HOME_Q,
        ee_pose: Pose10::from_isometry(&tool, 0.0).to_array(),
        neck: NeckPose::new(0.3, 0.6),
        mode: Mode::Teleop,
        ..Default::default()
    };
    let gaze = GazeSample {
        frame_seq: 0,
        left_px: [640.5, 360.25],
        right_px: [600.75, 361.0],
        valid: true,
        head: HeadPose::default(),
    };

    // One live stream in capture order: (stamp, topic, payload).
    let mut live: Vec<(u64, Topic, Vec<u8>)> = Vec::new();
    for (hz, topic) in [
        (FRAME_HZ, Topic::Stereo),
        (STATE_HZ, Topic::State),
        (GAZE_HZ, Topic::Gaze),
    ] {
        for i in 0..seconds * hz {
            let stamp = T0 + i * 1_000_000_000 / hz;
            let payload = match topic {
                Topic::Stereo => wire(&frames[i as usize % frames.len()], i, stamp),
                Topic::State => wire(&RobotState { step: i, ..state }, i, stamp),
                _ => wire(
                    &GazeSample {
                        frame_seq: i * FRAME_HZ / GAZE_HZ,
                        ..gaze
                    },
                    i,
                    stamp,
                ),
            };
            live.push((stamp, topic, payload));
        }
    }
    live.sort_by_key(|(s, _, _)| *s);
    let live_msgs = live.len() as f64 / seconds as f64;
    let live_bytes: f64 = live.iter().map(|(_, _, p)| p.len() as f64).sum::<f64>() / seconds as f64;

    let dir = tempfile::tempdir().unwrap();
    let opts = WriterOptions::default();
    let (mut rates, mut mbs, mut per_min) = (Vec::new(), Vec::new(), Vec::new());
    for rep in 0..reps {
        let path = dir.path().join(format!("bench-{rep}.mcap"));
        let t = Instant::now();
        let mut writer = EpisodeWriter::create(
            &path,
            EpisodeMeta {
                robot: "bench".into(),
                info: EpisodeInfo::default(),
                software_version: "bench".into(),
                start_ns: T0,
                model: kubi_robot_model::RobotModel::desk(),
            },
            &opts,
        )
        .unwrap();
        for (stamp, topic, payload) in &live {
            writer
                .write_payload(*topic, payload, stamp + 3_000_000)
                .unwrap();
        }
        let summary = writer
            .finish(Outcome::Success, T0, [0; Topic::COUNT])
            .unwrap();
        std::fs::File::open(&path).unwrap().sync_all().unwrap();
        let wall = t.elapsed().as_secs_f64();
        assert_eq!(summary.total_messages() as usize, live.len());
        rates.push(live.len() as f64 / wall);
        mbs.push(summary.payload_bytes as f64 / 1e6 / wall);
        per_min.push(summary.file_bytes as f64 / 1e6 / seconds as f64 * 60.0);
        std::fs::remove_file(&path).unwrap();
    }
    let rate = median(&mut rates);
    let mb = median(&mut mbs);
    println!(
        "record bench: {seconds} s of live data ({} stereo frames of 2×{jpeg_kb:.0} kB JPEG 1280×720 q80 ({DISTINCT_FRAMES} distinct), {} states, {} gaze), {reps} reps, zstd level {}, chunks {} MiB, temp dir {}",
        seconds * FRAME_HZ,
        seconds * STATE_HZ,
        seconds * GAZE_HZ,
        opts.compression_level,
        opts.chunk_size >> 20,
        dir.path().display()
    );
    println!(
        "live rate:      {live_msgs:.0} messages/s, {:.2} MB/s",
        live_bytes / 1e6
    );
    println!(
        "sustained write (median): {rate:.0} messages/s, {mb:.1} MB/s = {:.1}× the live rate",
        mb / (live_bytes / 1e6)
    );
    println!(
        "file size (median): {:.0} MB per minute of live data",
        median(&mut per_min)
    );
}
