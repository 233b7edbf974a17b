//! The one way to bring up a simulated robot: load the MuJoCo scene, place the apple, build the
//! agent's settings for the desk task from a [`RobotConfig`] (or take them as given), start the
//! agent on a link with the sim's hardware. The CLI (`kubi robot --sim`, `demo`, `collect`,
//! `run`, `eval`), the integration tests and the benches all start a simulated robot through
//! [`SimRobot::start`]; nothing else calls [`Sim::load`] and [`crate::agent::start`] in sequence.
//!
//! Must not: open or close the link (the caller owns its sessions), print, or decide an
//! episode's outcome beyond reporting the scene's ground truth ([`SimRobot::plate_check`],
//! [`SimRobot::trace`]).

use std::sync::Arc;

use kubi_link::Link;
use kubi_robot_model::RobotModel;
use kubi_robot_model::kinematics::LimitsError;
use kubi_robot_model::scene::{self, PlateCheck};
use nalgebra::Vector3;

use super::{Sim, SimCameraConfig, SimError};
use crate::agent::{self, AgentConfig, AgentError, AgentHandle, AgentStats};
use crate::config::RobotConfig;
use crate::hardware::{Arm, HwError, Neck};
use kubi_protocol::messages::NeckPose;

/// Errors bringing up or reading a simulated robot.
#[derive(Debug, thiserror::Error)]
pub enum SimRobotError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Hardware(#[from] HwError),
    #[error("the desk task's joint limits: {0}")]
    Limits(#[from] LimitsError),
    #[error("grid position {position} does not exist (there are {count})")]
    NoSuchPosition { position: usize, count: usize },
    #[error(
        "the configuration's [model] or desk_top_z differs from the simulated scene's \
         (kubi_desk.xml is built from RobotModel::desk() and its desk at 0.72 m); the simulator \
         cannot take another body or desk"
    )]
    ModelMismatch,
}

/// What to start. [`SimSetup::desk`] is the desk task from a robot configuration; the fields
/// are public so tests can start the agent with settings of their own.
#[derive(Debug, Clone)]
pub struct SimSetup {
    /// The agent's settings (name, rates, safety layer, time mode, policy, `max_ticks`).
    pub agent: AgentConfig,
    /// Per-eye render size.
    pub camera: SimCameraConfig,
    /// Sim clock at `t = 0` (ns). The wall clock makes stamps look real; a fixed value makes
    /// lockstep runs bit-for-bit repeatable.
    pub start_ns: u64,
    /// Where the apple starts (world, its centre); `None`: the scene's own place.
    pub apple: Option<Vector3<f64>>,
}

impl SimSetup {
    /// The desk task as a robot configuration describes it: its name, rates, image size, time
    /// setting and safety limits (joint range of the desk task, tool kept above the desk), the
    /// clock starting at the wall clock's now. Refuses a `[model]` that is not the scene's.
    pub fn desk(config: &RobotConfig) -> Result<SimSetup, SimRobotError> {
        if config.model != RobotModel::desk()
            || config.desk_top_z.is_some_and(|z| z != scene::DESK_TOP_Z)
        {
            return Err(SimRobotError::ModelMismatch);
        }
        Ok(SimSetup {
            agent: config.agent(scene::DESK_TOP_Z, scene::task_limits()?),
            camera: SimCameraConfig {
                width: config.width,
                height: config.height,
            },
            start_ns: kubi_protocol::time::now_ns(),
            apple: None,
        })
    }

    /// The apple at the centre of grid cell `position` (0..44).
    pub fn with_grid_position(mut self, position: usize) -> Result<SimSetup, SimRobotError> {
        let cell = scene::GRID
            .get(position)
            .ok_or(SimRobotError::NoSuchPosition {
                position,
                count: scene::GRID.len(),
            })?;
        self.apple = Some(cell.apple_centre());
        Ok(self)
    }

    /// The apple at `centre` (world).
    pub fn with_apple(mut self, centre: Vector3<f64>) -> SimSetup {
        self.apple = Some(centre);
        self
    }

    /// Stop after `seconds` of (simulated) time.
    pub fn for_seconds(mut self, seconds: f64) -> SimSetup {
        self.agent.max_ticks = Some((seconds * self.agent.state_hz).ceil() as u64);
        self
    }
}

/// A simulated robot running under the agent. Dropping it stops the agent's threads without
/// waiting; [`SimRobot::stop`] stops and joins them.
#[derive(Debug)]
pub struct SimRobot {
    sim: Sim,
    agent: AgentHandle,
    apple_start: Vector3<f64>,
    q_start: [f64; 6],
    neck_start: NeckPose,
}

/// How far the robot moved between start and now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// Largest joint change, rad.
    pub max_joint_rad: f64,
    /// Distance the tool point moved, m.
    pub tool_m: f64,
    /// Neck change (yaw, pitch combined), rad.
    pub neck_rad: f64,
}

impl SimRobot {
    /// Load the scene, place the apple, start the agent on `link`.
    pub async fn start(link: &Link, setup: SimSetup) -> Result<SimRobot, SimRobotError> {
        Self::start_with(link, setup, |_| {}).await
    }

    /// [`SimRobot::start`], handing the loaded simulator (apple placed) to `loaded` before the
    /// agent starts: for whoever must see the scene before the robot's first message (an oracle
    /// policy that reads the ground truth).
    pub async fn start_with(
        link: &Link,
        setup: SimSetup,
        loaded: impl FnOnce(&Sim),
    ) -> Result<SimRobot, SimRobotError> {
        let sim = Sim::load(setup.start_ns)?;
        if let Some(apple) = setup.apple {
            sim.world().set_apple(apple);
        }
        loaded(&sim);
        let apple_start = sim.world().apple_position();
        let q_start = sim.arm().read()?.q;
        let neck_start = sim.neck().read()?;
        let agent = agent::start(setup.agent, link, sim.hardware(setup.camera)).await?;
        Ok(SimRobot {
            sim,
            agent,
            apple_start,
            q_start,
            neck_start,
        })
    }

    /// The simulator (ground truth, direct access for tests).
    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    /// The agent's live counters.
    pub fn stats(&self) -> &Arc<AgentStats> {
        &self.agent.stats
    }

    /// Whether the agent's loop has ended (`max_ticks` reached, or a fatal error).
    pub fn finished(&self) -> bool {
        self.agent.finished()
    }

    /// Where the apple started (world, its centre).
    pub fn apple_start(&self) -> Vector3<f64> {
        self.apple_start
    }

    /// The task's success test on the scene's ground truth now.
    pub fn plate_check(&self) -> PlateCheck {
        self.sim.plate_check()
    }

    /// The ground-truth trace kept so far: empty unless [`Sim::start_trace`] was called (e.g.
    /// in [`SimRobot::start_with`]'s `loaded`).
    pub fn trace(&self) -> Vec<super::TraceSample> {
        self.sim.trace()
    }

    /// How far the arm, tool and neck moved since the start.
    pub fn motion(&self) -> Result<Motion, SimRobotError> {
        let q = self.sim.arm().read()?.q;
        let neck = self.sim.neck().read()?;
        let ur5 = self.sim.arm_model();
        Ok(Motion {
            max_joint_rad: self
                .q_start
                .iter()
                .zip(q.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
            tool_m: (ur5.fk_world(&q).translation.vector
                - ur5.fk_world(&self.q_start).translation.vector)
                .norm(),
            neck_rad: (neck.yaw - self.neck_start.yaw).hypot(neck.pitch - self.neck_start.pitch),
        })
    }

    /// Stop the agent and wait for its threads; the simulator stays readable.
    pub fn stop(self) -> Result<Sim, SimRobotError> {
        self.agent.stop()?;
        Ok(self.sim)
    }
}
