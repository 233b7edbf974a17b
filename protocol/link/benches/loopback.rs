//! Zenoh loopback bench: StereoFrame publish → receive through kubi's typed layer, against raw
//! `zenoh` bytes of the same size with the same QoS, two sessions in one process, same run.
//!
//! Run: `cargo bench -p kubi-link --bench loopback` (prints a table; `KUBI_BENCH_N` sets the
//! number of latency samples, default 300).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkConfig, qos_of};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::test_scene;
use kubi_protocol::time::now_ns;
use kubi_protocol::{Header, NeckPose, StereoFrame, encode};

fn frame() -> StereoFrame {
    let (w, h) = (1280, 720);
    let (l, r) = test_scene::stereo_pair(w, h);
    let (lj, rj) = JpegCodec::default().encode_stereo(&l, &r, w, h).unwrap();
    StereoFrame {
        width: w,
        height: h,
        intrinsics: Intrinsics::zed_mini(w, h),
        baseline_m: 0.063,
        neck: NeckPose::new(0.1, 0.4),
        left_jpeg: lj,
        right_jpeg: rj,
    }
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

struct Result {
    p50_us: f64,
    p99_us: f64,
    fps: f64,
    mbps: f64,
}

async fn pair() -> (Link, Link) {
    let a = Link::loopback().await.unwrap();
    let b = Link::open(&LinkConfig::loopback_connect(&a.locators().await))
        .await
        .unwrap();
    assert!(b.wait_for_peers(1, Duration::from_secs(10)).await);
    (a, b)
}

async fn typed(frame: &StereoFrame, n: usize, burst: usize) -> Result {
    let (a, b) = pair().await;
    let key = "kubi/bench/camera/stereo";
    let sub = b
        .subscribe::<StereoFrame>(key, Delivery::Fifo(4096))
        .await
        .unwrap();
    let publisher = a.publisher::<StereoFrame>(key).await.unwrap();
    while sub.stats().received() == 0 {
        publisher.put(frame).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    sub.drain();
    // Latency: one in flight at a time, publish (incl. encode) → decoded at the subscriber.
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = now_ns();
        publisher.put(frame).await.unwrap();
        let r = sub.recv().await.unwrap();
        lat.push((r.recv_ns - t0) as f64 / 1e3);
    }
    // Throughput: a burst back to back, count what arrives until it stops.
    let before = sub.stats().received();
    let bytes = encode(frame, &Header::new::<StereoFrame>(0, 0, 0))
        .unwrap()
        .len();
    let t = Instant::now();
    for _ in 0..burst {
        publisher.put(frame).await.unwrap();
    }
    let mut last = (sub.stats().received(), Instant::now());
    loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let now = sub.stats().received();
        if now - before >= burst as u64
            || (now == last.0 && last.1.elapsed() > Duration::from_millis(300))
        {
            break;
        }
        if now != last.0 {
            last = (now, Instant::now());
        }
    }
    let got = sub.stats().received() - before;
    let secs = t.elapsed().as_secs_f64() - if got < burst as u64 { 0.3 } else { 0.0 };
    lat.sort_by(|x, y| x.total_cmp(y));
    Result {
        p50_us: pct(&lat, 0.5),
        p99_us: pct(&lat, 0.99),
        fps: got as f64 / secs,
        mbps: got as f64 * bytes as f64 / secs / 1e6,
    }
}

async fn raw(size: usize, n: usize, burst: usize) -> Result {
    let (a, b) = pair().await;
    let key = "kubi/bench/raw";
    let q = qos_of::<StereoFrame>();
    let count = Arc::new(AtomicU64::new(0));
    let (tx, rx) = flume::unbounded::<u64>();
    let c2 = count.clone();
    let _sub = b
        .session()
        .declare_subscriber(key)
        .callback(move |s| {
            let _bytes = s.payload().to_bytes();
            c2.fetch_add(1, Ordering::Relaxed);
            let _ = tx.send(now_ns());
        })
        .await
        .unwrap();
    let publisher = a
        .session()
        .declare_publisher(key)
        .congestion_control(q.congestion)
        .priority(q.priority)
        .express(q.express)
        .await
        .unwrap();
    let payload = vec![0x5au8; size];
    while count.load(Ordering::Relaxed) == 0 {
        publisher.put(payload.clone()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    while rx.try_recv().is_ok() {}
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = now_ns();
        publisher.put(payload.clone()).await.unwrap();
        let t1 = rx.recv_async().await.unwrap();
        lat.push((t1 - t0) as f64 / 1e3);
    }
    let before = count.load(Ordering::Relaxed);
    let t = Instant::now();
    for _ in 0..burst {
        publisher.put(payload.clone()).await.unwrap();
    }
    let mut last = (count.load(Ordering::Relaxed), Instant::now());
    loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        let now = count.load(Ordering::Relaxed);
        if now - before >= burst as u64
            || (now == last.0 && last.1.elapsed() > Duration::from_millis(300))
        {
            break;
        }
        if now != last.0 {
            last = (now, Instant::now());
        }
    }
    let got = count.load(Ordering::Relaxed) - before;
    let secs = t.elapsed().as_secs_f64() - if got < burst as u64 { 0.3 } else { 0.0 };
    lat.sort_by(|x, y| x.total_cmp(y));
    Result {
        p50_us: pct(&lat, 0.5),
        p99_us: pct(&lat, 0.99),
        fps: got as f64 / secs,
        mbps: got as f64 * size as f64 / secs / 1e6,
    }
}

fn main() {
    // `cargo bench` passes `--bench`; no other arguments are taken.
    let n: usize = std::env::var("KUBI_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let burst = 300;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let f = frame();
    let size = encode(&f, &Header::new::<StereoFrame>(0, 0, 0))
        .unwrap()
        .len();
    println!(
        "StereoFrame 1280x720 q80 pair: {size} bytes on the wire ({} + {} JPEG)",
        f.left_jpeg.len(),
        f.right_jpeg.len()
    );
    println!("latency samples {n}, throughput burst {burst}");
    // Alternate twice to even out warm-up effects; report the second round.
    let mut rows = Vec::new();
    for round in 0..2 {
        let r = rt.block_on(raw(size, n, burst));
        let t = rt.block_on(typed(&f, n, burst));
        if round == 1 {
            rows.push(("raw zenoh bytes", r));
            rows.push(("kubi typed StereoFrame", t));
        }
    }
    println!(
        "| path | p50 latency (µs) | p99 latency (µs) | throughput (frames/s) | throughput (MB/s) |"
    );
    println!("|---|---|---|---|---|");
    for (name, r) in &rows {
        println!(
            "| {name} | {:.0} | {:.0} | {:.0} | {:.0} |",
            r.p50_us, r.p99_us, r.fps, r.mbps
        );
    }
    let (raw, typed) = (&rows[0].1, &rows[1].1);
    println!(
        "ratio typed/raw: p50 latency {:.2}x, p99 latency {:.2}x, throughput {:.2}x",
        typed.p50_us / raw.p50_us,
        typed.p99_us / raw.p99_us,
        typed.fps / raw.fps
    );
}
