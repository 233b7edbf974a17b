//! `cargo bench -p kubi-models --bench serve [-- --iters N --variant neck|no_neck]`: what the
//! inference server adds to the model's own time, over Zenoh on loopback (two sessions in one
//! process, TCP 127.0.0.1), with the small committed test models (320×240).
//!
//! Per request: the client's round trip, the server's `total_us` (receipt → reply) and
//! `inference_us` (ONNX sessions); prints p50/p99 of each and of the overheads
//! `round trip − inference` and `round trip − server total` (transport + codec). Must not:
//! touch any network but loopback.

mod common;

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use kubi_link::{Link, LinkConfig};
use kubi_models::server::{PolicyServer, synthetic_observation};
use kubi_models::{Pipeline, PipelineOptions};
use kubi_protocol::keys::PolicyKeys;
use kubi_protocol::messages::{Observation, PolicyOutput};

use common::pct;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    let mut iters = 300usize;
    let mut variant = "neck".to_owned();
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        match a.as_str() {
            "--iters" => iters = it.next().context("--iters N")?.parse()?,
            "--variant" => variant = it.next().context("--variant neck|no_neck")?,
            _ => {}
        }
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("testdata")
        .join(&variant);
    let pipeline = Pipeline::load_with(
        &dir,
        &PipelineOptions {
            intra_threads: Some(1),
            ..Default::default()
        },
    )?;
    let (w, h) = pipeline.image_size();
    let server_link = Link::loopback().await?;
    let client = Link::open(&LinkConfig::loopback_connect(&server_link.locators().await)).await?;
    anyhow::ensure!(
        client.wait_for_peers(1, Duration::from_secs(10)).await,
        "no peer"
    );
    let server = PolicyServer::start(&server_link, "bench", pipeline).await?;
    let key = PolicyKeys::new("bench")?.query();
    let obs: Observation = synthetic_observation(w, h, 0)?;
    let (mut rtt, mut total, mut inf, mut over_inf, mut over_total) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..iters + 20 {
        let t = Instant::now();
        let rep = client
            .query::<Observation, PolicyOutput>(&key, &obs, Duration::from_secs(10))
            .await?;
        let us = t.elapsed().as_secs_f64() * 1e6;
        if i < 20 {
            continue; // warm-up
        }
        let tm = rep.msg.timings;
        rtt.push(us);
        total.push(f64::from(tm.total_us));
        inf.push(f64::from(tm.inference_us));
        over_inf.push(us - f64::from(tm.inference_us));
        over_total.push(us - f64::from(tm.total_us));
    }
    println!(
        "serve bench: {variant} test models {w}×{h}, {iters} requests, loopback TCP, 1 intra-op thread"
    );
    println!("{:<34} {:>10} {:>10}", "µs", "p50", "p99");
    for (name, xs) in [
        ("round trip", &mut rtt),
        ("server receipt→reply (total_us)", &mut total),
        ("inference (inference_us)", &mut inf),
        ("round trip − inference", &mut over_inf),
        ("round trip − server total", &mut over_total),
    ] {
        println!("{name:<34} {:>10.0} {:>10.0}", pct(xs, 0.5), pct(xs, 0.99));
    }
    println!(
        "served {}, errors {}",
        server.stats().served(),
        server.stats().errors()
    );
    tokio::task::spawn_blocking(move || server.stop()).await?;
    Ok(())
}
