//! Training decodes the recorded JPEGs with Pillow (libjpeg-turbo, `kubi_train.recording`); the
//! inference server decodes the stream with `JpegCodec::decode_rgb_libjpeg` (libjpeg-turbo) so
//! that the models see at inference exactly the pixels they were trained on. Checked here on the
//! stream's own JPEGs (libjpeg-turbo encoder, the default quality 80 and 90, two sizes): the
//! server's decode is identical to Pillow's. zune-jpeg (`decode_rgb`, the operator's view) is
//! measured beside it: a few levels apart, which is why the server does not use it.
//!
//! Needs `models/train/.venv` with Pillow (made by `cargo xtask setup`).
#![allow(clippy::print_stdout)]

use std::path::Path;
use std::process::Command;

use kubi_protocol::jpeg::{DEFAULT_QUALITY, DecodeLimits, JpegCodec};
use kubi_protocol::test_scene;

#[test]
fn the_server_decodes_the_stream_exactly_as_training_does() {
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("train/.venv/bin/python");
    assert!(
        py.exists(),
        "{} is missing: run `cargo xtask setup`",
        py.display()
    );
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in [(448u32, 252u32), (1280, 720)] {
        let rgb = test_scene::desk_scene(w, h);
        for q in [DEFAULT_QUALITY, 90] {
            let jpeg = JpegCodec::new(q).unwrap().encode_rgb(&rgb, w, h).unwrap();
            let zune = JpegCodec::decode_rgb(&jpeg, DecodeLimits::default()).unwrap();
            let turbo = JpegCodec::decode_rgb_libjpeg(&jpeg, DecodeLimits::default()).unwrap();
            let path = dir.path().join(format!("f{w}_{q}.jpg"));
            std::fs::write(&path, &jpeg).unwrap();
            let out = Command::new(&py)
                .args([
                    "-c",
                    "import sys, numpy as np; from PIL import Image; \
                     sys.stdout.buffer.write(np.asarray(Image.open(sys.argv[1]).convert('RGB')).tobytes())",
                ])
                .arg(&path)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let pil = out.stdout;
            let compare = |ours: &[u8]| {
                assert_eq!(pil.len(), ours.len());
                let diffs: Vec<u8> = pil.iter().zip(ours).map(|(a, b)| a.abs_diff(*b)).collect();
                let max = diffs.iter().copied().max().unwrap_or(0);
                let differ = diffs.iter().filter(|&&d| d > 0).count() as f64 / diffs.len() as f64;
                let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64;
                (max, mean, differ)
            };
            let (zmax, zmean, zdiffer) = compare(&zune.data);
            let (tmax, tmean, tdiffer) = compare(&turbo.data);
            println!(
                "{w}×{h} q{q}: Pillow vs zune-jpeg max |diff| {zmax}, mean {zmean:.4}, {:.2}% of \
                 values differ; vs libjpeg-turbo (the server's decoder) max {tmax}, mean {tmean:.4}, \
                 {:.2}% differ",
                100.0 * zdiffer,
                100.0 * tdiffer
            );
            assert_eq!(
                tmax, 0,
                "{w}×{h} q{q}: the server's pixels differ from training's"
            );
            // The other decoder is not identical (so this comparison can tell them apart).
            assert!(zmax > 0);
        }
    }
}
