//! Batching: the pipeline on several observations at once gives each the answer it gets alone
//! (real ONNX Runtime, the committed test models, whose graphs have a dynamic batch axis); a
//! bad observation in a batch gets its own error and leaves the others alone; and the server,
//! queried by several robots at once over loopback Zenoh, runs their requests together.

use std::time::Duration;

use kubi_link::{Link, LinkConfig};
use kubi_models::pipeline::PolicyInput;
use kubi_models::server::{PolicyServer, ServerOptions, synthetic_observation};
use kubi_models::testimage::test_image;
use kubi_models::{ModelError, Pipeline, PolicyState, PolicyStep, RgbImage};
use kubi_protocol::keys::PolicyKeys;
use kubi_protocol::messages::{Observation, PolicyOutput};

const W: u32 = 320;
const H: u32 = 240;
/// Batched kernels may round differently from batch-1 ones.
const TOL: f32 = 1e-4;

fn testdata(v: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("testdata")
        .join(v)
}

fn max_diff(a: &PolicyStep, b: &PolicyStep) -> f32 {
    let mut d = 0.0f32;
    let mut upd = |x: f32, y: f32| d = d.max((x - y).abs());
    for (x, y) in a
        .arm_chunk
        .iter()
        .flatten()
        .zip(b.arm_chunk.iter().flatten())
    {
        upd(*x, *y);
    }
    if let (Some(x), Some(y)) = (&a.neck_chunk, &b.neck_chunk) {
        for (x, y) in x.iter().flatten().zip(y.iter().flatten()) {
            upd(*x, *y);
        }
    }
    for (x, y) in a.gaze.iter().zip(b.gaze.iter()) {
        upd(*x, *y);
    }
    d
}

#[test]
fn a_batch_answers_each_observation_as_alone_and_isolates_bad_ones() {
    for variant in ["neck", "no_neck"] {
        let mut p = Pipeline::load(testdata(variant)).unwrap();
        // Four distinct observations: eyes swapped, images shifted, different states.
        let imgs: Vec<Vec<u8>> = (0..4).map(|e| test_image(W, H, e)).collect();
        let small = test_image(256, 224, 0);
        let state = |k: usize| PolicyState {
            ee_pose: [
                0.40 + 0.02 * k as f32,
                -0.2,
                0.3,
                0.0,
                0.0,
                -1.0,
                0.0,
                1.0,
                0.0,
                0.1 * k as f32,
            ],
            neck: Some([0.1 * k as f32, 0.4]),
        };
        let img = |k: usize| RgbImage::new(W, H, &imgs[k]).unwrap();
        let inputs: Vec<PolicyInput> = (0..4)
            .map(|k| PolicyInput {
                left: img(k),
                right: img((k + 1) % 4),
                state: state(k),
            })
            .collect();
        let alone: Vec<PolicyStep> = inputs
            .iter()
            .map(|i| p.infer(&i.left, &i.right, &i.state).unwrap())
            .collect();
        // The four answers differ from each other (the test could not pass by accident).
        assert!(max_diff(&alone[0], &alone[1]) > 1e-3);

        let batched = p.infer_batch(&inputs).unwrap();
        assert_eq!(batched.len(), 4);
        for (k, (b, a)) in batched.iter().zip(&alone).enumerate() {
            let b = b.as_ref().unwrap();
            assert!(max_diff(a, b) <= TOL, "{variant} #{k}: {}", max_diff(a, b));
            assert_eq!(a.eyes[0].patch, b.eyes[0].patch);
            assert_eq!(a.eyes[1].fov_origin, b.eyes[1].fov_origin);
            assert_eq!(a.state.len(), b.state.len());
        }

        // A wrong-size image and a NaN state in the middle: their own errors, the rest intact.
        let mut mixed = inputs.clone();
        mixed[1].right = RgbImage::new(256, 224, &small).unwrap();
        mixed[2].state.ee_pose[3] = f32::NAN;
        let out = p.infer_batch(&mixed).unwrap();
        assert!(
            matches!(out[1], Err(ModelError::ImageSize { .. })),
            "{:?}",
            out[1]
        );
        assert!(matches!(
            out[2],
            Err(ModelError::NonFiniteState { index: 3, .. })
        ));
        for k in [0, 3] {
            assert!(max_diff(&alone[k], out[k].as_ref().unwrap()) <= TOL);
        }
        assert!(p.infer_batch(&[]).unwrap().is_empty());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_batches_concurrent_robots() {
    let server_link = Link::loopback().await.unwrap();
    let at = server_link.locators().await;
    let mut robots = Vec::new();
    for _ in 0..4 {
        let l = Link::open(&LinkConfig::loopback_connect(&at))
            .await
            .unwrap();
        assert!(l.wait_for_peers(1, Duration::from_secs(20)).await);
        robots.push(l);
    }
    let server = PolicyServer::start_with(
        &server_link,
        "batch-test",
        Pipeline::load(testdata("neck")).unwrap(),
        ServerOptions {
            max_batch: 4,
            inject: None,
        },
    )
    .await
    .unwrap();
    let key = PolicyKeys::new("batch-test").unwrap().query();
    let mut direct = Pipeline::load(testdata("neck")).unwrap();
    let obs: Vec<Observation> = (0..4)
        .map(|k| {
            let mut o = synthetic_observation(W, H, 100 + k).unwrap();
            o.state.ee_pose[0] += 0.01 * k as f64;
            o
        })
        .collect();
    let want: Vec<PolicyOutput> = obs
        .iter()
        .map(|o| kubi_models::server::infer(&mut direct, o).unwrap())
        .collect();

    // Four robots, each asking 10 times as fast as it is answered: their requests overlap.
    let mut tasks = Vec::new();
    for (link, o) in robots.iter().cloned().zip(obs.iter().cloned()) {
        let key = key.clone();
        tasks.push(tokio::spawn(async move {
            let mut got = Vec::new();
            for _ in 0..10 {
                let r = link
                    .query::<Observation, PolicyOutput>(&key, &o, Duration::from_secs(20))
                    .await
                    .unwrap();
                got.push(r.msg);
            }
            got
        }));
    }
    let mut sizes = Vec::new();
    for (k, t) in tasks.into_iter().enumerate() {
        for out in t.await.unwrap() {
            assert_eq!(out.step, want[k].step, "replies go to the robot that asked");
            let d = out
                .arm_chunk
                .iter()
                .flatten()
                .zip(want[k].arm_chunk.iter().flatten())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(d <= TOL, "robot {k}: {d}");
            sizes.push(out.timings.batch_size);
        }
    }
    let stats = server.stats().clone();
    assert_eq!(stats.served(), 40);
    assert_eq!(stats.errors(), 0);
    let batched = sizes.iter().filter(|&&b| b > 1).count();
    assert!(
        batched > 0
            && stats
                .max_batch_seen
                .load(std::sync::atomic::Ordering::Relaxed)
                > 1,
        "no request shared a run: batch sizes {sizes:?}"
    );
    assert!(sizes.iter().all(|&b| (1..=4).contains(&b)), "{sizes:?}");
    assert!(stats.batches.load(std::sync::atomic::Ordering::Relaxed) < 40);
    tokio::task::spawn_blocking(move || server.stop())
        .await
        .unwrap();
}
