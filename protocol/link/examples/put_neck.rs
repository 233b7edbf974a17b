//! Drive a robot's neck a little and back, as an operator app does: ask for Teleop mode, send
//! neck targets on the robot's command key (the arm keeps its target: a command's missing parts
//! are left alone), then ask for Hold. The robot's safety layer still limits range and speed.
//!
//! ```sh
//! kubi robot --sim &
//! cargo run -p kubi-link --example put_neck -- --connect tcp/127.0.0.1:7447 --robot sim --yaw 0.2
//! ```

mod common;

use std::time::Duration;

use anyhow::{Context, Result, bail};
use kubi_link::{Delivery, Subscriber};
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{Mode, ModeRequest, NeckPose, RobotState, TeleopCommand};

/// Largest yaw change this example sends, rad.
const MAX_DELTA: f64 = 0.3;

/// The newest state, printed with `label`.
async fn state(states: &Subscriber<RobotState>, label: &str) -> Result<RobotState> {
    let s = tokio::time::timeout(Duration::from_secs(2), states.recv()).await;
    let s = s.ok().flatten().context("no state from the robot")?.msg;
    let n = s.neck;
    println!(
        "{label:>6}: mode {:?}, neck yaw {:+.3} pitch {:+.3} rad",
        s.mode, n.yaw, n.pitch
    );
    Ok(s)
}

#[derive(Debug, clap::Parser)]
struct Cli {
    #[command(flatten)]
    net: common::Net,
    /// Yaw change to turn by and back, rad (at most ±0.3).
    #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
    yaw: f64,
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = <Cli as clap::Parser>::parse();
    let delta = args.yaw;
    if delta.is_nan() || delta.abs() > MAX_DELTA {
        bail!("--yaw {delta}: at most ±{MAX_DELTA} rad in this example");
    }
    let link = args.net.open().await?;
    let keys = RobotKeys::new(&args.net.robot)?;
    let states = link
        .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
        .await?;
    let mode = link.publisher::<ModeRequest>(&keys.mode()).await?;
    let command = link.publisher::<TeleopCommand>(&keys.command()).await?;
    let wait = Duration::from_secs(5);
    if !(mode.wait_matched(wait).await? && command.wait_matched(wait).await?) {
        bail!(
            "nobody subscribes to {} (is robot {:?} up?)",
            keys.command(),
            args.net.robot
        );
    }
    let start = state(&states, "start").await?;

    mode.put(&ModeRequest { mode: Mode::Teleop }).await?;
    let turned = NeckPose::new(start.neck.yaw + delta, start.neck.pitch);
    for (label, goal) in [("turned", turned), ("back", start.neck)] {
        // 50 Hz for a second: well within the robot's watchdog (200 ms), like a head tracker.
        for _ in 0..50 {
            let cmd = TeleopCommand {
                neck: Some(goal),
                ..TeleopCommand::default()
            };
            command.put(&cmd).await?;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        state(&states, label).await?;
    }
    mode.put(&ModeRequest { mode: Mode::Hold }).await?;
    tokio::time::sleep(Duration::from_millis(100)).await;
    state(&states, "end").await?;
    println!("sent {} neck commands", command.stats().sent());
    Ok(())
}
