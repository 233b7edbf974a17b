//! `kubi robot`: prints what `kubi::robot::run` reports.

use anyhow::Result;
use kubi::robot::{RobotArgs, RobotReady};

pub async fn run(a: RobotArgs) -> Result<()> {
    let stop = super::ctrl_c_stop();
    let r = kubi::robot::run(&a, &stop, |ready: &RobotReady| {
        let c = &ready.config;
        // The first line names the real locator (tests and scripts read it).
        println!(
            "kubi robot: simulated robot {:?} on {} ({:?} time, camera {}×{} at {} Hz, state {} Hz). Ctrl-C stops.",
            c.robot,
            ready.locators.join(", "),
            c.time,
            c.width,
            c.height,
            c.camera_hz,
            c.state_hz
        );
    })
    .await?;
    println!(
        "stopped: {} ticks, {} states, {} frames published, {} camera errors, {} overruns",
        r.ticks, r.states_published, r.frames_published, r.camera_errors, r.overruns
    );
    Ok(())
}
