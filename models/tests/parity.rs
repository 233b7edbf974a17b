//! Rust `Pipeline` vs Python onnxruntime (`kubi_train.pipeline`) on the committed test models
//! (`models/testdata/`, small random-weight networks; regenerate with
//! `python -m kubi_train.make_test_models models/testdata`), and the typed errors on bad input.
//! Needs only the ONNX Runtime library from `cargo xtask setup` — no Python, no torch.

#![allow(clippy::unwrap_used)]

use std::fs;
use std::path::{Path, PathBuf};

use kubi_models::crop::crop_for_width;
use kubi_models::manifest::NeckInputs;
use kubi_models::testimage::test_image;
use kubi_models::{ManifestError, ModelError, Pipeline, PolicyState, RgbImage};
use kubi_protocol::wire::Message;
use serde_json::Value;

const TOL: f32 = 1e-4;

fn testdata(variant: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("testdata")
        .join(variant)
}

fn reference(variant: &str) -> Value {
    let text = fs::read_to_string(testdata(variant).join("reference.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap() as f32],
        other => panic!("not numbers: {other}"),
    }
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn origin(v: &Value) -> (u32, u32) {
    (v[0].as_u64().unwrap() as u32, v[1].as_u64().unwrap() as u32)
}

fn state(reference: &Value) -> PolicyState {
    let arm = floats(&reference["arm_state"]);
    PolicyState {
        ee_pose: arm.try_into().unwrap(),
        neck: match &reference["neck"] {
            Value::Null => None,
            v => Some(floats(v).try_into().unwrap()),
        },
    }
}

fn check_variant(variant: &str) {
    let r = reference(variant);
    let mut p = Pipeline::load(testdata(variant)).unwrap();
    let (w, h) = p.image_size();
    assert_eq!(
        (u64::from(w), u64::from(h)),
        (r["width"].as_u64().unwrap(), r["height"].as_u64().unwrap())
    );
    // The crop is the model's, from the width: 56 at 320 (the paper's 224 of 1280).
    assert_eq!(p.crop(), crop_for_width(w));
    assert_eq!((p.crop(), p.manifest().crop), (56, 56));
    let (ld, rd) = (test_image(w, h, 0), test_image(w, h, 1));
    let (left, right) = (
        RgbImage::new(w, h, &ld).unwrap(),
        RgbImage::new(w, h, &rd).unwrap(),
    );

    // Each graph alone on the same inputs as Python.
    let logits = p.gaze_coarse(&left).unwrap();
    let d = max_diff(&logits, &floats(&r["left"]["logits"]));
    println!("{variant}: gaze_coarse logits max|diff| {d:.2e}");
    assert!(d <= TOL);

    // The whole pipeline, every intermediate.
    let step = p.infer(&left, &right, &state(&r)).unwrap();
    for (k, eye) in ["left", "right"].iter().enumerate() {
        let e = &r[*eye];
        let got = step.eyes[k];
        assert_eq!(
            got.patch as u64,
            e["patch"].as_u64().unwrap(),
            "{eye} patch"
        );
        assert_eq!(got.crop_origin, origin(&e["crop_origin"]), "{eye} crop");
        let d = max_diff(&got.fine_xy, &floats(&e["fine_xy"]));
        println!("{variant}: {eye} fine xy max|diff| {d:.2e}");
        assert!(d <= TOL);
        assert!(max_diff(&got.gaze, &floats(&e["gaze"])) <= TOL);
        assert_eq!(
            got.fov_origin,
            origin(&e["fov_origin"]),
            "{eye} foveal crop"
        );
    }
    assert!(max_diff(&step.state, &floats(&r["state"])) <= TOL);
    let arm: Vec<f32> = step.arm_chunk.iter().flatten().copied().collect();
    let d = max_diff(&arm, &floats(&r["arm_chunk"]));
    println!("{variant}: arm chunk (50×10) max|diff| {d:.2e}");
    assert!(d <= TOL);
    match (&step.neck_chunk, &r["neck_chunk"]) {
        (None, Value::Null) => {}
        (Some(n), want) => {
            let got: Vec<f32> = n.iter().flatten().copied().collect();
            let d = max_diff(&got, &floats(want));
            println!("{variant}: neck chunk (10×2) max|diff| {d:.2e}");
            assert!(d <= TOL);
        }
        (None, want) => panic!("no neck chunk, Python has {want}"),
    }
    if let Some(n) = &step.neck_chunk {
        // The test models' neck takes the gaze (contract 4): alone, with the gaze the pipeline
        // predicted, it answers as in the pipeline; with another gaze, otherwise.
        assert_eq!(p.manifest().neck_inputs(), NeckInputs::ImagesAndGaze);
        let alone = p.neck(&left, &right, step.gaze).unwrap().unwrap();
        let d = max_diff(
            &alone.iter().flatten().copied().collect::<Vec<_>>(),
            &n.iter().flatten().copied().collect::<Vec<_>>(),
        );
        assert!(d <= TOL, "neck alone vs in the pipeline: {d}");
        let elsewhere = [10.0, 10.0, 12.0, 10.0];
        let moved = p.neck(&left, &right, elsewhere).unwrap().unwrap();
        assert_ne!(moved, *n, "the neck graph ignores its gaze input");
    }
    let out = step.to_output(42);
    out.validate().unwrap();
    assert_eq!(out.arm_chunk.len(), 50);
    assert_eq!(out.neck_chunk.len(), if variant == "neck" { 10 } else { 0 });
}

#[test]
fn neck_variant_matches_python_onnxruntime() {
    check_variant("neck");
}

#[test]
fn no_neck_variant_matches_python_onnxruntime() {
    check_variant("no_neck");
}

#[test]
fn bad_inputs_are_typed_errors() {
    let r = reference("neck");
    let mut p = Pipeline::load(testdata("neck")).unwrap();
    let (w, h) = p.image_size();
    let good = test_image(w, h, 0);
    let img = RgbImage::new(w, h, &good).unwrap();
    let st = state(&r);

    let small = test_image(w - 1, h, 0);
    let small = RgbImage::new(w - 1, h, &small).unwrap();
    let e = p.infer(&small, &img, &st).unwrap_err();
    assert!(
        matches!(e, ModelError::ImageSize { eye: "left", .. }),
        "{e}"
    );

    let e = RgbImage::new(w, h, &good[1..]).unwrap_err();
    assert!(matches!(e, ModelError::ImageBuffer { .. }), "{e}");
    let forged = RgbImage {
        width: w,
        height: h,
        data: &good[..100],
    };
    let e = p.infer(&img, &forged, &st).unwrap_err();
    assert!(matches!(e, ModelError::ImageBuffer { .. }), "{e}");

    let mut nan = st;
    nan.ee_pose[4] = f32::NAN;
    let e = p.infer(&img, &img, &nan).unwrap_err();
    assert!(
        matches!(e, ModelError::NonFiniteState { index: 4, .. }),
        "{e}"
    );
    let mut nan = st;
    nan.neck = Some([0.0, f32::INFINITY]);
    let e = p.infer(&img, &img, &nan).unwrap_err();
    assert!(
        matches!(e, ModelError::NonFiniteState { index: 15, .. }),
        "{e}"
    );

    let mut no_neck = st;
    no_neck.neck = None;
    let e = p.infer(&img, &img, &no_neck).unwrap_err();
    assert!(matches!(e, ModelError::NeckMismatch(_)), "{e}");

    let e = p.act(&good[..10], &good[..10], &[0.0; 16]).unwrap_err();
    assert!(matches!(e, ModelError::ImageBuffer { .. }), "{e}");
    // A crop of the old fixed 224 is not this model's (56).
    let old = vec![0u8; 224 * 224 * 3];
    let e = p.gaze_fine(&old).unwrap_err();
    assert!(
        matches!(e, ModelError::ImageBuffer { width: 56, .. }),
        "{e}"
    );
    let fine = vec![0u8; 56 * 56 * 3];
    p.gaze_fine(&fine).unwrap();
    // The pipeline still works after all that.
    p.infer(&img, &img, &st).unwrap();
}

fn copy_testdata(variant: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in fs::read_dir(testdata(variant)).unwrap() {
        let path = entry.unwrap().path();
        fs::copy(&path, dir.path().join(path.file_name().unwrap())).unwrap();
    }
    dir
}

#[test]
fn broken_model_folders_are_typed_errors() {
    let e = Pipeline::load("/nonexistent/kubi-models").unwrap_err();
    assert!(
        matches!(e, ModelError::Manifest(ManifestError::Read { .. })),
        "{e}"
    );

    let dir = copy_testdata("no_neck");
    let path = dir.path().join("manifest.json");
    let text = fs::read_to_string(&path).unwrap();
    fs::write(
        &path,
        text.replace("\"contract_version\": 4", "\"contract_version\": 99"),
    )
    .unwrap();
    let e = Pipeline::load(dir.path()).unwrap_err();
    assert!(
        matches!(
            e,
            ModelError::Manifest(ManifestError::Version { found: 99, .. })
        ),
        "{e}"
    );

    let dir = copy_testdata("no_neck");
    fs::write(dir.path().join("act.onnx"), b"not an onnx graph").unwrap();
    let e = Pipeline::load(dir.path()).unwrap_err();
    assert!(matches!(e, ModelError::Runtime { .. }), "{e}");

    // A graph whose inputs differ from what the manifest says.
    let dir = copy_testdata("no_neck");
    fs::copy(
        testdata("no_neck").join("gaze_fine.onnx"),
        dir.path().join("act.onnx"),
    )
    .unwrap();
    let e = Pipeline::load(dir.path()).unwrap_err();
    assert!(matches!(e, ModelError::Graph { graph: "act", .. }), "{e}");

    let dir = copy_testdata("no_neck");
    fs::remove_file(dir.path().join("gaze_coarse.onnx")).unwrap();
    let e = Pipeline::load(dir.path()).unwrap_err();
    assert!(matches!(e, ModelError::Runtime { .. }), "{e}");
}
