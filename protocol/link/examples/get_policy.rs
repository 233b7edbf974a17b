//! Ask a policy server for action chunks: build an `Observation` from a frame and the state a
//! robot publishes, query `kubi/policy/<name>`, print the reply's chunk shapes and timings.
//! What the robot's policy thread does, without moving anything.
//!
//! ```sh
//! printf 'width = 320\nheight = 240\n' > robot-320x240.toml    # the test models' image size
//! kubi robot --sim --config robot-320x240.toml &
//! kubi serve --models models/testdata/neck --name neck &    # listens on tcp/127.0.0.1:7448
//! cargo run -p kubi-link --example get_policy -- --connect tcp/127.0.0.1:7447 \
//!     --connect tcp/127.0.0.1:7448 --robot sim --policy neck
//! ```

mod common;

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use kubi_link::Delivery;
use kubi_protocol::keys::{PolicyKeys, RobotKeys};
use kubi_protocol::messages::{Observation, PolicyOutput, RobotState, StereoFrame};

#[derive(Debug, clap::Parser)]
struct Cli {
    #[command(flatten)]
    net: common::Net,
    /// The served policy's name (`kubi/policy/<name>`).
    #[arg(long, default_value = "neck")]
    policy: String,
    /// How many queries to send.
    #[arg(long, default_value_t = 3)]
    count: u32,
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = <Cli as clap::Parser>::parse();
    let policy = PolicyKeys::new(&args.policy)?;
    let count = args.count;
    let link = args.net.open().await?;
    let keys = RobotKeys::new(&args.net.robot)?;
    let states = link
        .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
        .await?;
    let frames = link
        .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Latest)
        .await?;

    for i in 0..count {
        let wait = Duration::from_secs(5);
        let frame = tokio::time::timeout(wait, frames.recv())
            .await
            .ok()
            .flatten();
        let frame = frame.context("no frame from the robot")?;
        let state = tokio::time::timeout(wait, states.recv())
            .await
            .ok()
            .flatten();
        let state = state.context("no state from the robot")?;
        let obs = Observation {
            step: state.msg.step,
            frame_stamp_ns: frame.header.stamp_ns,
            state: state.msg,
            frame: frame.msg,
        };
        let t = Instant::now();
        // The first query also waits for the server to warm up: allow it 10 s.
        let rep = link
            .query::<Observation, PolicyOutput>(&policy.query(), &obs, Duration::from_secs(10))
            .await?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (out, tm) = (&rep.msg, rep.msg.timings);
        println!(
            "query {i}: step {} → arm chunk {}×10, neck chunk {}×2, gaze {:?} px",
            out.step,
            out.arm_chunk.len(),
            out.neck_chunk.len(),
            out.gaze.map(|g| g.round())
        );
        println!(
            "         round trip {ms:.1} ms; server: preprocess {} µs, inference {} µs, \
             total {} µs, batch {}",
            tm.preprocess_us, tm.inference_us, tm.total_us, tm.batch_size
        );
    }
    Ok(())
}
