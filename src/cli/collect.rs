//! `kubi collect`: prints each episode as it closes and the totals of `kubi::collect::run`.

use anyhow::Result;
use kubi::collect::{CollectArgs, EpisodeRecord, TASK};

pub async fn run(a: CollectArgs) -> Result<()> {
    kubi::collect::plan(&a)?;
    println!(
        "kubi collect: {} episodes of {TASK} on the simulated robot, scripted expert through the \
         operator app, neck {}, {}, camera {}×{} per eye, into {}",
        a.episodes,
        if a.no_neck { "fixed" } else { "active" },
        if a.real_time {
            "real time (the wall clock)"
        } else {
            "lockstep (the sim's clock, deterministic)"
        },
        a.width,
        a.height,
        a.out.display()
    );
    let mut print = |e: &EpisodeRecord| {
        if let Some(err) = &e.session_error {
            eprintln!("episode {}: the scripted session failed: {err}", e.index);
        }
        println!(
            "episode {}: grid {:2} apple ({:.3}, {:.3}) → {} ({:.3} m from the plate's centre), \
             {:.1} s ({:.1} s of wall time), {} frames, {} messages, {:.1} MB → {}",
            e.index,
            e.grid,
            e.apple[0],
            e.apple[1],
            e.outcome.name(),
            e.check.offset_m,
            e.seconds,
            e.wall_seconds,
            e.frames_published,
            e.file.total_messages(),
            e.file.file_bytes as f64 / 1e6,
            e.file.path.display()
        );
    };
    let r = kubi::collect::run(&a, &mut print).await?;
    let ok = r.successes();
    println!(
        "collected {} episodes ({ok} success, {} failure) in {:.1} s; recorder: {} messages written, \
         {} dropped, {} malformed",
        r.episodes.len(),
        r.episodes.len() - ok,
        r.seconds,
        r.messages_written,
        r.messages_dropped,
        r.malformed,
    );
    if r.messages_dropped > 0 {
        eprintln!(
            "warning: the recorder dropped {} messages (the machine could not keep up); \
             `kubi dataset info {}` shows where",
            r.messages_dropped,
            a.out.display()
        );
    }
    Ok(())
}
