//! `kubi robot --sim`: the robot agent alone with the simulated robot, until Ctrl-C or a
//! duration. `kubi robot check --config FILE`: a look at the real devices the file names (the
//! UR arm over RTDE, the Dynamixel neck, the Robotiq gripper's URCap, the UVC camera's V4L2
//! device), moving nothing. `kubi robot --config FILE` with every device real runs the agent on
//! them (`kubi_robot::real`: never run on hardware; a mix of simulated and real devices is
//! refused).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use kubi_link::Link;
use kubi_robot::agent::AgentCounters;
use kubi_robot::config::{RobotConfig, TimeSetting};
use kubi_robot::sim::{SimRobot, SimSetup};

use crate::Stop;

#[derive(Debug, Clone, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct RobotArgs {
    #[command(subcommand)]
    pub action: Option<RobotAction>,
    /// Use the MuJoCo simulated robot. Without it, `--config FILE` must name every device
    /// real ([arm] "ur", [gripper] "robotiq", [neck] "dynamixel", [camera] "uvc", and
    /// desk_top_z): the real robot, which has never run on hardware (docs/hardware.md).
    #[arg(long)]
    pub sim: bool,
    /// Real time (default).
    #[arg(long, conflicts_with = "lockstep")]
    pub paced: bool,
    /// As fast as it goes, deterministic (simulation only).
    #[arg(long)]
    pub lockstep: bool,
    /// TOML configuration (robot name, rates, resolution, endpoints, body); see docs/robot.md.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds of (simulated) time.
    #[arg(long)]
    pub duration: Option<f64>,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum RobotAction {
    /// Probe each real device robot.toml names ([arm] backend "ur", [neck] backend
    /// "dynamixel", [gripper] backend "robotiq", [camera] backend "uvc") and print what it
    /// found: controller version, state rate, joints, safety mode; servo models, modes,
    /// positions, hardware errors; the gripper's activation, position and fault registers; the
    /// camera's driver and whether it captures and streams. Moves nothing, writes nothing to a
    /// servo or the gripper, sends no program. Not yet run against real hardware
    /// (docs/hardware.md).
    Check {
        /// The robot's TOML configuration.
        #[arg(long)]
        config: PathBuf,
    },
}

/// Read `path` and probe its real devices ([`kubi_robot::drivers::check`]); the config read,
/// and what was found.
pub fn check(path: &std::path::Path) -> Result<(RobotConfig, kubi_robot::drivers::CheckReport)> {
    let cfg = RobotConfig::from_file(path)?;
    if cfg.all_simulated() {
        bail!(
            "{} names no real device: add [arm] backend = \"ur\", [neck] backend = \"dynamixel\", [gripper] backend = \"robotiq\" or [camera] backend = \"uvc\" (docs/hardware.md)",
            path.display()
        );
    }
    let report = kubi_robot::drivers::check(&cfg);
    Ok((cfg, report))
}

/// The real robot (every device of `cfg` real, [`kubi_robot::real`]) under the agent until
/// `stop` or the duration. **Never run on hardware.**
async fn run_real(
    a: &RobotArgs,
    cfg: RobotConfig,
    stop: &Stop,
    on_ready: impl FnOnce(&RobotReady),
) -> Result<AgentCounters> {
    kubi_robot::real::require_all_real(&cfg)?;
    let Some(desk) = cfg.desk_top_z else {
        bail!(
            "a real robot needs desk_top_z (the desk surface's height in the world frame, m, \
             measured): the workspace and the lowest tool height are set from it"
        );
    };
    let limits = kubi_robot_model::scene::task_limits()?;
    let agent_cfg = cfg.agent(desk, limits);
    let link = Link::open(&cfg.link())
        .await
        .context("opening the Zenoh session")?;
    let hw = {
        let c = cfg.clone();
        tokio::task::spawn_blocking(move || kubi_robot::real::hardware(&c)).await??
    };
    let agent = kubi_robot::agent::start(agent_cfg, &link, hw).await?;
    on_ready(&RobotReady {
        locators: link.locators().await,
        config: cfg,
    });
    let deadline = a
        .duration
        .map(|d| tokio::time::Instant::now() + Duration::from_secs_f64(d));
    while !stop.is_set()
        && !agent.finished()
        && deadline.is_none_or(|d| tokio::time::Instant::now() < d)
    {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let stats = agent.stats.clone();
    tokio::task::spawn_blocking(move || agent.stop()).await??;
    link.close().await?;
    Ok(stats.snapshot())
}

/// The robot is up: what the CLI announces (its first line names the locators).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotReady {
    pub config: RobotConfig,
    pub locators: Vec<String>,
}

/// Run the agent with the simulated robot until `stop` is set or the duration passes; what it
/// did, as its counters at the end.
pub async fn run(
    a: &RobotArgs,
    stop: &Stop,
    on_ready: impl FnOnce(&RobotReady),
) -> Result<AgentCounters> {
    if let Some(d) = a.duration {
        crate::check_seconds("--duration", d)?;
    }
    let mut cfg = match &a.config {
        Some(p) => RobotConfig::from_file(p)?,
        None => RobotConfig::default(),
    };
    if !cfg.all_simulated() {
        if a.sim || a.lockstep {
            bail!(
                "the config names real devices ([arm]/[neck]/[gripper]/[camera] backend): run \
                 `kubi robot --config FILE` without --sim or --lockstep"
            );
        }
        return run_real(a, cfg, stop, on_ready).await;
    }
    if !a.sim {
        bail!(
            "name the robot: `kubi robot --sim` for the simulated one, or `kubi robot --config \
             FILE` with real devices ([arm] backend = \"ur\", … in FILE; docs/hardware.md)"
        );
    }
    if a.lockstep {
        cfg.time = TimeSetting::Lockstep;
    }
    let mut setup = SimSetup::desk(&cfg)?;
    if let Some(d) = a.duration {
        setup = setup.for_seconds(d);
    }
    let link = Link::open(&cfg.link())
        .await
        .context("opening the Zenoh session")?;
    let robot = SimRobot::start(&link, setup).await?;
    on_ready(&RobotReady {
        locators: link.locators().await,
        config: cfg,
    });
    while !stop.is_set() && !robot.finished() {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let stats = robot.stats().clone();
    robot.stop()?;
    link.close().await?;
    Ok(stats.snapshot())
}
