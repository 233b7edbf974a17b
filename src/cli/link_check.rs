//! `kubi link-check`: prints what `kubi::link_check::run` measured.

use anyhow::Result;
use kubi::link_check::LinkCheckArgs;

pub async fn run(a: LinkCheckArgs) -> Result<()> {
    println!("Link check: two Zenoh peers on tcp/127.0.0.1, multicast scouting off.");
    let r = kubi::link_check::run(&a).await?;
    println!("  robot session listens on {}", r.locators.join(", "));
    println!(
        "  {} stereo frames {}×{} (encode → Zenoh → decode): p50 {:.1} ms, p99 {:.1} ms; \
         {} dropped by the receiver, {} missed in transit",
        r.frames,
        r.width,
        r.height,
        r.latency_ms.0,
        r.latency_ms.1,
        r.dropped_by_receiver,
        r.missed_in_transit
    );
    println!("Link check passed.");
    Ok(())
}
