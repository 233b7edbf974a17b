//! The policy subcommands of `kubi`: `serve`, `run` and `eval`. Argument parsing and printing
//! only; the work is `kubi::policy`'s.

use anyhow::Result;
use clap::Subcommand;
use kubi::policy::{Bench, EvalArgs, EvalTrial, PolicyRun, RunArgs, ServeArgs, ServeReady};

#[derive(Debug, Subcommand)]
pub enum PolicyCommand {
    /// The inference server: answers `Observation` queries on `kubi/policy/<name>` with action
    /// chunks from the exported models in DIR (ONNX Runtime, CPU), holds
    /// `kubi/policy/<name>/alive`. Ctrl-C stops.
    Serve(ServeArgs),
    /// The simulated robot acting on its own: starts the robot agent with the MuJoCo sim,
    /// switches it to policy mode and executes the chunks of the served policy NAME
    /// (temporal ensemble, IK, safety layer). With `--models DIR` it also serves the policy in
    /// this process.
    Run(RunArgs),
    /// The paper's evaluation on the simulated robot: for each grid position (all 44 by
    /// default), a fresh simulator with the apple there, the robot in policy mode for
    /// `--seconds`, success if the apple then rests on the plate; prints each outcome and the
    /// success rate.
    Eval(EvalArgs),
}

pub async fn run(cmd: PolicyCommand) -> Result<()> {
    let stop = super::ctrl_c_stop();
    match cmd {
        PolicyCommand::Serve(a) => {
            let r = kubi::policy::serve(&a, &stop, |s: &ServeReady| {
                println!(
                    "kubi serve: policy {:?} ({:?}, {}×{} images, CPU, batches of up to {}) on {} as {}. Ctrl-C stops.",
                    s.name,
                    s.variant,
                    s.image_size.0,
                    s.image_size.1,
                    s.max_batch,
                    s.locators.join(", "),
                    s.key
                );
            })
            .await?;
            println!(
                "stopped: {} served in {} runs of the models (largest batch {}; mean \
                 inference {} µs), {} error replies, {} malformed payloads refused",
                r.served, r.batches, r.max_batch_seen, r.mean_inference_us, r.errors, r.refused
            );
        }
        PolicyCommand::Run(a) => {
            let ep = kubi::policy::run(&a, &stop, |b: &Bench| {
                println!(
                    "kubi run: simulated robot {:?} in policy mode under {:?} (camera {}×{}). Ctrl-C stops.",
                    b.config.robot, b.policy, b.config.width, b.config.height
                );
            })
            .await?;
            println!("stopped: {}", summary(&ep));
            if let Some(last) = &ep.last_error {
                println!("last policy error: {last}");
            }
            println!("outcome: {}", outcome(&ep));
        }
        PolicyCommand::Eval(a) => {
            let seconds = a.seconds;
            let mut print = |t: &EvalTrial| match &t.run {
                Ok(ep) => {
                    println!(
                        "grid {:2}: {} — {}",
                        t.position,
                        if t.success() { "success" } else { "failure" },
                        outcome(ep)
                    );
                    println!("         {}", summary(ep));
                    if let Some(last) = &ep.last_error {
                        println!("         last policy error: {last}");
                    }
                }
                Err(e) => println!(
                    "grid {:2}: failure — the run stopped with an error: {e}",
                    t.position
                ),
            };
            let r = kubi::policy::eval(
                &a,
                &stop,
                |b: &Bench, positions: &[usize]| {
                    println!(
                        "kubi eval: policy {:?} on the simulated robot, {} grid positions, {seconds} s each (camera {}×{})",
                        b.policy,
                        positions.len(),
                        b.config.width,
                        b.config.height
                    );
                },
                &mut print,
            )
            .await?;
            if let Some(p) = r.interrupted_at {
                println!("interrupted at grid {p}");
            }
            println!(
                "success rate: {}/{} ({:.0}%)",
                r.successes(),
                r.trials.len(),
                100.0 * r.successes() as f64 / r.trials.len().max(1) as f64
            );
        }
    }
    Ok(())
}

fn outcome(ep: &PolicyRun) -> String {
    format!(
        "{}; started at {:.3}, {:.3}",
        ep.check, ep.apple_start[0], ep.apple_start[1]
    )
}

fn summary(ep: &PolicyRun) -> String {
    let c = &ep.counters;
    format!(
        "{} ticks, {} overruns; policy: {} queries, {} replies, {} errors, {} steps \
         commanded, {} uncovered, {} unreachable arm poses, {} stalls; arm moved {:.3} rad \
         (max joint), tool moved {:.3} m, neck moved {:.3} rad",
        c.ticks,
        c.overruns,
        c.policy_queries,
        c.policy_replies,
        c.policy_errors,
        c.policy_steps,
        c.policy_uncovered,
        c.policy_ik_failures,
        c.policy_stalls,
        ep.motion.max_joint_rad,
        ep.motion.tool_m,
        ep.motion.neck_rad,
    )
}
