//! `cargo bench -p kubi-models --bench batch [-- --robots 4 --iters 20 --seconds 10 --threads 1
//! --models DIR]`:
//! what batching buys when several robots share one inference server.
//!
//! 1. The pipeline alone: `infer_batch` on `robots` observations vs `robots` calls of `infer`,
//!    median of `iters` runs each (same process, same inputs, alternating).
//! 2. The server over Zenoh on loopback: `robots` client sessions each asking back to back for
//!    `seconds`, against a server with batching off (`max_batch` 1) and on (`max_batch` =
//!    robots), in the same run: replies per second, round trip p50/p99, mean batch size
//!    (`--seconds 0` skips this part).
//!
//! Default models: the committed small test models (320×240); `--models DIR` takes any export
//! (e.g. the full-size ones `--bench pipeline` writes to `target/kubi-bench-models/neck`).
//! Must not: touch any network but loopback.

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use kubi_link::{Link, LinkConfig};
use kubi_models::pipeline::PolicyInput;
use kubi_models::server::{PolicyServer, ServerOptions, synthetic_observation};
use kubi_models::testimage::test_image;
use kubi_models::{Pipeline, PipelineOptions, PolicyState, RgbImage};
use kubi_protocol::keys::PolicyKeys;
use kubi_protocol::messages::{Observation, PolicyOutput};

use common::pct;

fn median(xs: &mut [f64]) -> f64 {
    pct(xs, 0.5)
}

struct Run {
    replies: usize,
    seconds: f64,
    rtt_ms: Vec<f64>,
    batch: Vec<f64>,
}

async fn serve_run(
    dir: &PathBuf,
    threads: usize,
    robots: usize,
    max_batch: usize,
    seconds: f64,
) -> Result<Run> {
    let pipeline = Pipeline::load_with(
        dir,
        &PipelineOptions {
            intra_threads: Some(threads),
            ..Default::default()
        },
    )?;
    let (w, h) = pipeline.image_size();
    let server_link = Link::loopback().await?;
    let at = server_link.locators().await;
    let mut clients = Vec::new();
    for _ in 0..robots {
        let c = Link::open(&LinkConfig::loopback_connect(&at)).await?;
        anyhow::ensure!(
            c.wait_for_peers(1, Duration::from_secs(10)).await,
            "no peer"
        );
        clients.push(c);
    }
    let name = format!("bench-batch-{max_batch}");
    let server = PolicyServer::start_with(
        &server_link,
        &name,
        pipeline,
        ServerOptions {
            max_batch,
            inject: None,
        },
    )
    .await?;
    let key = PolicyKeys::new(&name)?.query();
    let obs: Observation = synthetic_observation(w, h, 0)?;
    // Every client reaches the queryable (its declaration propagates), and the first runs
    // (which allocate) are out of the way.
    for c in &clients {
        let deadline = Instant::now() + Duration::from_secs(20);
        while c
            .query::<Observation, PolicyOutput>(&key, &obs, Duration::from_secs(60))
            .await
            .is_err()
        {
            anyhow::ensure!(Instant::now() < deadline, "the server never answered");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs_f64(seconds);
    let mut tasks = Vec::new();
    for c in &clients {
        let (c, key, obs) = (c.clone(), key.clone(), obs.clone());
        tasks.push(tokio::spawn(async move {
            let mut out = Vec::new();
            while Instant::now() < deadline {
                let t = Instant::now();
                let r = c
                    .query::<Observation, PolicyOutput>(&key, &obs, Duration::from_secs(60))
                    .await?;
                out.push((
                    t.elapsed().as_secs_f64() * 1e3,
                    f64::from(r.msg.timings.batch_size),
                ));
            }
            anyhow::Ok(out)
        }));
    }
    let mut run = Run {
        replies: 0,
        seconds: 0.0,
        rtt_ms: Vec::new(),
        batch: Vec::new(),
    };
    for t in tasks {
        for (rtt, b) in t.await?? {
            run.rtt_ms.push(rtt);
            run.batch.push(b);
        }
    }
    run.seconds = t0.elapsed().as_secs_f64();
    run.replies = run.rtt_ms.len();
    tokio::task::spawn_blocking(move || server.stop()).await?;
    for c in clients {
        c.close().await?;
    }
    server_link.close().await?;
    Ok(run)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    let mut robots = 4usize;
    let mut seconds = 10.0f64;
    let mut threads = 1usize;
    let mut iters = 20usize;
    let mut dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/neck");
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--robots" => robots = it.next().context("--robots N")?.parse()?,
            "--seconds" => seconds = it.next().context("--seconds S")?.parse()?,
            "--threads" => threads = it.next().context("--threads N")?.parse()?,
            "--iters" => iters = it.next().context("--iters N")?.parse()?,
            "--models" => dir = it.next().context("--models DIR")?.into(),
            _ => {}
        }
    }
    let robots = robots.max(1);

    // 1. The pipeline alone.
    let mut p = Pipeline::load_with(
        &dir,
        &PipelineOptions {
            intra_threads: Some(threads),
            ..Default::default()
        },
    )?;
    let (w, h) = p.image_size();
    let imgs: Vec<Vec<u8>> = (0..2).map(|e| test_image(w, h, e)).collect();
    let inputs: Vec<PolicyInput> = (0..robots)
        .map(|k| {
            Ok(PolicyInput {
                left: RgbImage::new(w, h, &imgs[0])?,
                right: RgbImage::new(w, h, &imgs[1])?,
                state: PolicyState {
                    ee_pose: [
                        0.42 + 0.01 * k as f32,
                        -0.18,
                        0.31,
                        0.0,
                        0.0,
                        -1.0,
                        0.0,
                        1.0,
                        0.0,
                        0.2,
                    ],
                    neck: Some([0.1, 0.4]),
                },
            })
        })
        .collect::<Result<_, kubi_models::ModelError>>()?;
    let (mut one_by_one, mut batched) = (Vec::new(), Vec::new());
    for _ in 0..2 {
        p.infer_batch(&inputs)?;
    }
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        for i in &inputs {
            p.infer(&i.left, &i.right, &i.state)?;
        }
        one_by_one.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        for r in p.infer_batch(&inputs)? {
            r?;
        }
        batched.push(t.elapsed().as_secs_f64() * 1e3);
    }
    drop(p);
    let (a, b) = (median(&mut one_by_one), median(&mut batched));
    println!(
        "pipeline, {robots} observations of {w}×{h} ({}), {threads} intra-op threads, median of {iters}:",
        dir.display()
    );
    println!(
        "  {robots} × infer            {a:9.2} ms  ({:.2} ms per observation)",
        a / robots as f64
    );
    println!(
        "  infer_batch({robots})        {b:9.2} ms  ({:.2} ms per observation)  ratio {:.2}",
        b / robots as f64,
        b / a
    );

    // 2. The server, batching off and on, same run.
    if seconds <= 0.0 {
        return Ok(());
    }
    println!("server over loopback Zenoh, {robots} robots asking back to back for {seconds} s:");
    for max_batch in [1, robots] {
        let mut r = serve_run(&dir, threads, robots, max_batch, seconds).await?;
        let mean_batch = r.batch.iter().sum::<f64>() / r.batch.len().max(1) as f64;
        println!(
            "  max_batch {max_batch:2}: {:7.1} replies/s  round trip p50 {:8.2} ms  p99 {:8.2} ms  mean batch {mean_batch:.2}",
            r.replies as f64 / r.seconds,
            pct(&mut r.rtt_ms, 0.5),
            pct(&mut r.rtt_ms, 0.99),
        );
    }
    Ok(())
}
