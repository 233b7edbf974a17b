//! `cargo bench -p kubi-models --bench pipeline [-- --iters N --threads T --variant neck|no_neck]`:
//! per-observation latency of the full pipeline with the FULL-SIZE architectures (random
//! weights: ViT-S/14 coarse gaze, ResNet18 fine gaze and neck, ACT at its default sizes) at
//! 1280×720, Rust `ort` vs Python onnxruntime on the same graphs, in the same run.
//!
//! The graphs are made once by the venv's Python (`python -m kubi_train.make_test_models --full
//! target/kubi-bench-models`, ~450 MB, needs `cargo xtask setup --train`); without torch the
//! bench fails (non-zero exit) and says what to run: a bench that measured nothing must not
//! look like one that passed. Both sides use the same intra-op thread count (default 2).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use kubi_models::testimage::test_image;
use kubi_models::{Pipeline, PipelineOptions, PolicyState, RgbImage};

struct Args {
    iters: usize,
    threads: usize,
    variant: String,
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        iters: 10,
        threads: 2,
        variant: "neck".into(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--iters" => a.iters = it.next().context("--iters N")?.parse()?,
            "--threads" => a.threads = it.next().context("--threads T")?.parse()?,
            "--variant" => a.variant = it.next().context("--variant neck|no_neck")?,
            _ => {} // cargo bench passes --bench and filters
        }
    }
    Ok(a)
}

fn median_ms(xs: &mut [f64]) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

fn python(root: &Path) -> Option<PathBuf> {
    let py = root.join("models/train/.venv/bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import torch, onnxruntime"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(py)
}

fn ensure_models(py: &Path, train_dir: &Path, out: &Path) -> Result<()> {
    if out.join("neck/manifest.json").is_file() && out.join("no_neck/manifest.json").is_file() {
        return Ok(());
    }
    println!(
        "bench: exporting the full-size random-weight models to {} (once)",
        out.display()
    );
    let status = Command::new(py)
        .current_dir(train_dir)
        .args(["-m", "kubi_train.make_test_models", "--full"])
        .arg(out)
        .status()
        .context("running make_test_models")?;
    if !status.success() {
        bail!("make_test_models failed");
    }
    Ok(())
}

fn main() -> Result<()> {
    let args = parse_args()?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .context("workspace root")?
        .to_path_buf();
    let Some(py) = python(&root) else {
        bail!(
            "bench pipeline: nothing measured: models/train/.venv has no torch and onnxruntime \
             (run `cargo xtask setup --train`)"
        );
    };
    let train_dir = root.join("models/train");
    let models = root.join("target/kubi-bench-models");
    ensure_models(&py, &train_dir, &models)?;
    let dir = models.join(&args.variant);

    // Rust.
    let opts = PipelineOptions {
        intra_threads: Some(args.threads),
        ort_library: None,
    };
    let mut p = Pipeline::load_with(&dir, &opts)?;
    let (w, h) = p.image_size();
    let (ld, rd) = (test_image(w, h, 0), test_image(w, h, 1));
    let (left, right) = (RgbImage::new(w, h, &ld)?, RgbImage::new(w, h, &rd)?);
    let state = PolicyState {
        ee_pose: [0.4, -0.2, 0.3, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0],
        neck: Some([0.1, 0.3]),
    };
    for _ in 0..2 {
        p.infer(&left, &right, &state)?;
    }
    let mut total = Vec::new();
    let mut parts: [Vec<f64>; 3] = Default::default();
    for _ in 0..args.iters {
        let t = Instant::now();
        let step = p.infer(&left, &right, &state)?;
        total.push(t.elapsed().as_secs_f64() * 1e3);
        parts[0].push(f64::from(step.timings.gaze_us) / 1e3);
        parts[1].push(f64::from(step.timings.act_us) / 1e3);
        parts[2].push(f64::from(step.timings.neck_us) / 1e3);
    }
    let rust_ms = median_ms(&mut total);
    let [g, a, n] = parts.map(|mut v| median_ms(&mut v));
    drop(p);

    // Python onnxruntime, same graphs, same thread count.
    let out = Command::new(&py)
        .current_dir(&train_dir)
        .args(["-m", "kubi_train.pipeline"])
        .arg(&dir)
        .args(["--bench", &args.iters.to_string()])
        .args(["--threads", &args.threads.to_string()])
        .output()
        .context("running kubi_train.pipeline")?;
    if !out.status.success() {
        bail!(
            "python bench failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().context("python printed nothing")?;
    let v: serde_json::Value = serde_json::from_str(line)?;
    let py_ms = v["pipeline_median_ms"]
        .as_f64()
        .context("pipeline_median_ms")?;

    println!(
        "bench pipeline: variant {} {w}×{h}, full-size random weights, {} iters, {} intra-op threads",
        args.variant, args.iters, args.threads
    );
    println!(
        "  rust ort:          median {rust_ms:8.1} ms  (gaze ×2 eyes {g:.1}, act {a:.1}, neck {n:.1})"
    );
    println!(
        "  python onnxruntime: median {py_ms:8.1} ms  (single graph calls: {})",
        v["graph_median_ms"]
    );
    println!("  ratio rust/python: {:.3}", rust_ms / py_ms);
    Ok(())
}
