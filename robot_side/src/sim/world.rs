//! The MuJoCo world and the arm, gripper, neck and clock backends acting on it, and the
//! ground-truth trace an evaluation classifies its trials from ([`TraceSample`]: kept only when
//! asked for with [`Sim::start_trace`], one sample per clock step, in sim time).

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use kubi_protocol::messages::NeckPose;
use mujoco_rs::prelude::*;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::camera::{SimCamera, SimCameraConfig};
use crate::agent::Hardware;
use crate::hardware::StereoCamera;
use crate::hardware::{Arm, ArmReading, Clock, Gripper, HwError, Neck};
use kubi_robot_model::kinematics::{JointLimits, Ur5};

/// Names the code looks up in the MJCF. The scene file must define all of them.
pub mod names {
    pub const ARM_JOINTS: [&str; 6] = [
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ];
    pub const ARM_ACTUATORS: [&str; 6] = [
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ];
    pub const GRIPPER_ACTUATOR: &str = "gripper";
    /// The finger slide joint whose travel measures the gripper opening.
    pub const GRIPPER_JOINT: &str = "finger_left";
    pub const NECK_YAW_JOINT: &str = "neck_yaw";
    pub const NECK_PITCH_JOINT: &str = "neck_pitch";
    pub const NECK_YAW_ACTUATOR: &str = "neck_yaw";
    pub const NECK_PITCH_ACTUATOR: &str = "neck_pitch";
    pub const CAMERA_LEFT: &str = "cam_left";
    pub const CAMERA_RIGHT: &str = "cam_right";
    pub const TCP_SITE: &str = "tcp";
    /// Site at the UR5's DH frame 0 (the arm's base frame).
    pub const ARM_BASE_SITE: &str = "ur5_base";
    /// Site at the UR5's DH frame 6 (the tool flange).
    pub const FLANGE_SITE: &str = "flange";
    pub const APPLE_BODY: &str = "apple";
    pub const APPLE_JOINT: &str = "apple_free";
    pub const PLATE_BODY: &str = "plate";
}

/// Errors of the simulation backend.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("loading the MJCF scene {path}: {source}")]
    Load {
        path: String,
        #[source]
        source: mujoco_rs::error::MjModelError,
    },
    #[error("resetting to the scene's home keyframe: {0}")]
    Keyframe(#[source] mujoco_rs::error::MjDataError),
    #[error("the scene has no {kind} named {name:?}")]
    Missing { kind: &'static str, name: String },
}

#[derive(Debug, Clone)]
pub(crate) struct Ids {
    pub arm_qpos: [usize; 6],
    pub arm_dof: [usize; 6],
    pub arm_act: [usize; 6],
    pub gripper_act: usize,
    pub gripper_qpos: usize,
    /// Finger travel from open to closed (joint range), for the 0..1 reading.
    pub gripper_range: (f64, f64),
    pub gripper_ctrl_range: (f64, f64),
    pub neck_qpos: [usize; 2],
    pub neck_act: [usize; 2],
    pub cam: [usize; 2],
    pub tcp_site: usize,
    pub arm_base_site: usize,
    pub flange_site: usize,
    pub apple_body: usize,
    pub apple_qpos: usize,
    pub apple_dof: usize,
    pub plate_body: usize,
}

fn id(
    model: &MjModel,
    kind: MjtObjBase,
    kind_name: &'static str,
    name: &str,
) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or(SimError::Missing {
        kind: kind_name,
        name: name.to_owned(),
    })
}

impl Ids {
    fn find(model: &MjModel) -> Result<Ids, SimError> {
        let joint = |n: &str| id(model, MjtObjBase::mjOBJ_JOINT, "joint", n);
        let act = |n: &str| id(model, MjtObjBase::mjOBJ_ACTUATOR, "actuator", n);
        let qadr = model.jnt_qposadr();
        let dadr = model.jnt_dofadr();
        let mut arm_qpos = [0; 6];
        let mut arm_dof = [0; 6];
        let mut arm_act = [0; 6];
        for i in 0..6 {
            let j = joint(names::ARM_JOINTS[i])?;
            arm_qpos[i] = qadr[j] as usize;
            arm_dof[i] = dadr[j] as usize;
            arm_act[i] = act(names::ARM_ACTUATORS[i])?;
        }
        let gj = joint(names::GRIPPER_JOINT)?;
        let grange = model.jnt_range()[gj];
        let gact = act(names::GRIPPER_ACTUATOR)?;
        let gctrl = model.actuator_ctrlrange()[gact];
        let apple_joint = joint(names::APPLE_JOINT)?;
        Ok(Ids {
            arm_qpos,
            arm_dof,
            arm_act,
            gripper_act: gact,
            gripper_qpos: qadr[gj] as usize,
            gripper_range: (grange[0], grange[1]),
            gripper_ctrl_range: (gctrl[0], gctrl[1]),
            neck_qpos: [
                qadr[joint(names::NECK_YAW_JOINT)?] as usize,
                qadr[joint(names::NECK_PITCH_JOINT)?] as usize,
            ],
            neck_act: [
                act(names::NECK_YAW_ACTUATOR)?,
                act(names::NECK_PITCH_ACTUATOR)?,
            ],
            cam: [
                id(
                    model,
                    MjtObjBase::mjOBJ_CAMERA,
                    "camera",
                    names::CAMERA_LEFT,
                )?,
                id(
                    model,
                    MjtObjBase::mjOBJ_CAMERA,
                    "camera",
                    names::CAMERA_RIGHT,
                )?,
            ],
            tcp_site: id(model, MjtObjBase::mjOBJ_SITE, "site", names::TCP_SITE)?,
            arm_base_site: id(model, MjtObjBase::mjOBJ_SITE, "site", names::ARM_BASE_SITE)?,
            flange_site: id(model, MjtObjBase::mjOBJ_SITE, "site", names::FLANGE_SITE)?,
            apple_body: id(model, MjtObjBase::mjOBJ_BODY, "body", names::APPLE_BODY)?,
            apple_qpos: qadr[apple_joint] as usize,
            apple_dof: dadr[apple_joint] as usize,
            plate_body: id(model, MjtObjBase::mjOBJ_BODY, "body", names::PLATE_BODY)?,
        })
    }
}

/// The scene's ground truth at one moment: what an evaluation needs to tell how a trial failed
/// (reached, grasped, lifted, dropped). Plain numbers, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Simulated seconds since the scene was loaded.
    pub t: f64,
    /// The apple's centre.
    pub apple: [f64; 3],
    /// The tool point (the `tcp` site, between the finger pads).
    pub tool: [f64; 3],
    /// The fingers' closure as measured: 0 fully open, 1 closed (touching); an apple held
    /// between them stops them part way.
    pub gripper: f64,
    /// The gripper actuator's target on the same scale (what the safety layer last sent).
    pub gripper_command: f64,
}

/// MuJoCo model and data of the scene.
#[derive(Debug)]
pub struct SimWorld {
    pub(crate) model: Arc<MjModel>,
    pub(crate) data: MjData<Arc<MjModel>>,
    pub(crate) ids: Ids,
    /// The ground-truth trace, when one was asked for.
    trace: Option<Vec<TraceSample>>,
}

impl SimWorld {
    /// Simulated seconds since reset.
    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// World pose of the TCP site.
    pub fn tcp_pose(&self) -> Isometry3<f64> {
        self.site_pose(self.ids.tcp_site)
    }

    fn site_pose(&self, site: usize) -> Isometry3<f64> {
        iso(&self.data.site_xpos()[site], &self.data.site_xmat()[site])
    }

    /// The arm's kinematic model as mounted in this scene: base from the `arm_base` site, tool
    /// offset from the `flange` and `tcp` sites.
    pub fn arm_model(&self) -> Ur5 {
        let base = self.site_pose(self.ids.arm_base_site);
        let tool = self.site_pose(self.ids.flange_site).inverse() * self.tcp_pose();
        Ur5 {
            base,
            tool,
            limits: JointLimits::UR5,
        }
    }

    /// World position of the apple's centre.
    pub fn apple_position(&self) -> Vector3<f64> {
        let p = self.data.xpos()[self.ids.apple_body];
        Vector3::new(p[0], p[1], p[2])
    }

    /// World position of the plate's centre.
    pub fn plate_position(&self) -> Vector3<f64> {
        let p = self.data.xpos()[self.ids.plate_body];
        Vector3::new(p[0], p[1], p[2])
    }

    /// Put the apple at rest at `position` (its centre), upright.
    pub fn set_apple(&mut self, position: Vector3<f64>) {
        let a = self.ids.apple_qpos;
        let d = self.ids.apple_dof;
        let qpos = self.data.qpos_mut();
        qpos[a..a + 3].copy_from_slice(position.as_slice());
        qpos[a + 3..a + 7].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
        self.data.qvel_mut()[d..d + 6].fill(0.0);
        self.data.forward();
    }

    /// Set the arm's joints (and its actuator targets) directly, at rest: for initial poses.
    pub fn set_arm(&mut self, q: &[f64; 6]) {
        for (i, &v) in q.iter().enumerate() {
            self.data.qpos_mut()[self.ids.arm_qpos[i]] = v;
            self.data.qvel_mut()[self.ids.arm_dof[i]] = 0.0;
            self.data.ctrl_mut()[self.ids.arm_act[i]] = v;
        }
        self.data.forward();
    }

    /// Set the neck directly (and its actuator targets), at rest.
    pub fn set_neck(&mut self, n: NeckPose) {
        self.data.qpos_mut()[self.ids.neck_qpos[0]] = n.yaw;
        self.data.qpos_mut()[self.ids.neck_qpos[1]] = n.pitch;
        self.data.ctrl_mut()[self.ids.neck_act[0]] = n.yaw;
        self.data.ctrl_mut()[self.ids.neck_act[1]] = n.pitch;
        self.data.forward();
    }

    fn arm_reading(&self) -> ArmReading {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let mut r = ArmReading::default();
        for i in 0..6 {
            r.q[i] = qpos[self.ids.arm_qpos[i]];
            r.qd[i] = qvel[self.ids.arm_dof[i]];
        }
        r
    }

    fn gripper_reading(&self) -> f64 {
        let (lo, hi) = self.ids.gripper_range;
        let x = self.data.qpos()[self.ids.gripper_qpos];
        if hi > lo {
            ((x - lo) / (hi - lo)).clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    fn neck_reading(&self) -> NeckPose {
        let q = self.data.qpos();
        NeckPose::new(q[self.ids.neck_qpos[0]], q[self.ids.neck_qpos[1]])
    }

    /// Step the physics for `dt` seconds of simulated time (and sample the trace after, if
    /// one is kept).
    pub fn step_for(&mut self, dt: f64) {
        let h = self.model.opt().timestep;
        let n = (dt / h).round().max(1.0) as usize;
        for _ in 0..n {
            self.data.step();
        }
        if self.trace.is_some() {
            let s = self.sample();
            if let Some(t) = self.trace.as_mut() {
                t.push(s);
            }
        }
    }

    /// The ground truth now.
    pub fn sample(&self) -> TraceSample {
        let (lo, hi) = self.ids.gripper_ctrl_range;
        let ctrl = self.data.ctrl()[self.ids.gripper_act];
        let tool = self.tcp_pose().translation.vector;
        TraceSample {
            t: self.time(),
            apple: self.apple_position().into(),
            tool: tool.into(),
            gripper: self.gripper_reading(),
            gripper_command: if hi > lo {
                ((ctrl - lo) / (hi - lo)).clamp(0.0, 1.0)
            } else {
                0.0
            },
        }
    }

    /// Keep a trace from now on: this sample, then one after every [`SimWorld::step_for`]
    /// (the agent's clock steps it once per control tick: 125 samples, ≈ 6 KB, per simulated
    /// second). Restarts a trace already kept.
    pub fn start_trace(&mut self) {
        self.trace = Some(vec![self.sample()]);
    }

    /// The trace kept so far (empty if none was started).
    pub fn trace(&self) -> &[TraceSample] {
        self.trace.as_deref().unwrap_or(&[])
    }
}

pub(crate) fn iso(p: &[f64; 3], m: &[f64; 9]) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(m));
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// A loaded simulated robot. Clone it to share the world.
#[derive(Debug, Clone)]
pub struct Sim {
    world: Arc<Mutex<SimWorld>>,
    start_ns: u64,
}

/// The scene shipped with the project.
pub const SCENE_XML: &str = include_str!("../../assets/kubi_desk.xml");

impl Sim {
    /// Load the project's scene, starting the sim clock at `start_ns` (ns since the UNIX epoch).
    pub fn load(start_ns: u64) -> Result<Sim, SimError> {
        Self::from_xml_string(SCENE_XML, start_ns)
    }

    /// Load a scene from a file.
    pub fn from_file(path: &Path, start_ns: u64) -> Result<Sim, SimError> {
        let model = MjModel::from_xml(path).map_err(|e| SimError::Load {
            path: path.display().to_string(),
            source: e,
        })?;
        Self::from_model(model, start_ns)
    }

    pub fn from_xml_string(xml: &str, start_ns: u64) -> Result<Sim, SimError> {
        let model = MjModel::from_xml_string(xml).map_err(|e| SimError::Load {
            path: "<built-in kubi_desk.xml>".to_owned(),
            source: e,
        })?;
        Self::from_model(model, start_ns)
    }

    fn from_model(model: MjModel, start_ns: u64) -> Result<Sim, SimError> {
        let ids = Ids::find(&model)?;
        let model = Arc::new(model);
        let mut data = MjData::new(model.clone());
        // Start from the "home" keyframe when the scene has one.
        if model.ffi().nkey > 0 {
            data.reset_keyframe(0).map_err(SimError::Keyframe)?;
        }
        data.forward();
        Ok(Sim {
            world: Arc::new(Mutex::new(SimWorld {
                model,
                data,
                ids,
                trace: None,
            })),
            start_ns,
        })
    }

    /// Lock the world (for setup, ground truth and success checks).
    pub fn world(&self) -> MutexGuard<'_, SimWorld> {
        // A panic while holding the lock cannot leave MuJoCo data half-written in a way that
        // matters more than losing the robot: keep going with the data as it is.
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(crate) fn shared(&self) -> Arc<Mutex<SimWorld>> {
        self.world.clone()
    }

    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    pub fn arm(&self) -> SimArm {
        SimArm(self.clone())
    }
    pub fn gripper(&self) -> SimGripper {
        SimGripper(self.clone())
    }
    pub fn neck(&self) -> SimNeck {
        SimNeck(self.clone())
    }
    pub fn clock(&self) -> SimClock {
        SimClock(self.clone())
    }

    /// The task's success test (apple on the plate) on the ground truth now.
    pub fn plate_check(&self) -> kubi_robot_model::scene::PlateCheck {
        let world = self.world();
        kubi_robot_model::scene::plate_check(&world.apple_position(), &world.plate_position())
    }

    /// Keep the ground-truth trace from now on (see [`SimWorld::start_trace`]): call it before
    /// the agent starts (e.g. in [`super::SimRobot::start_with`]'s `loaded`) to have every step.
    pub fn start_trace(&self) {
        self.world().start_trace();
    }

    /// A copy of the trace kept so far (empty if none was started).
    pub fn trace(&self) -> Vec<TraceSample> {
        self.world().trace().to_vec()
    }

    /// The UR5 model of this scene (see [`SimWorld::arm_model`]).
    pub fn arm_model(&self) -> Ur5 {
        self.world().arm_model()
    }

    /// Every backend of the simulated robot, for [`crate::agent::start`]. The camera is built
    /// on the agent's camera thread.
    pub fn hardware(&self, camera: SimCameraConfig) -> Hardware {
        let ur5 = self.arm_model();
        let cam_sim = self.clone();
        Hardware {
            arm: Box::new(self.arm()),
            gripper: Box::new(self.gripper()),
            neck: Box::new(self.neck()),
            clock: Box::new(self.clock()),
            camera: Box::new(move || {
                Ok(Box::new(SimCamera::new(&cam_sim, camera)?) as Box<dyn StereoCamera>)
            }),
            tool_pose: Arc::new(move |q: &[f64; 6]| ur5.fk_world(q)),
            body_points: Arc::new(move |q: &[f64; 6]| ur5.body_points_world(q)),
            ik: Arc::new(move |tcp: &nalgebra::Isometry3<f64>, q: &[f64; 6]| ur5.ik_world(tcp, q)),
        }
    }
}

/// The simulated UR5.
#[derive(Debug, Clone)]
pub struct SimArm(Sim);
/// The simulated gripper.
#[derive(Debug, Clone)]
pub struct SimGripper(Sim);
/// The simulated neck.
#[derive(Debug, Clone)]
pub struct SimNeck(Sim);
/// The simulated clock: `advance` steps the physics.
#[derive(Debug, Clone)]
pub struct SimClock(Sim);

impl Arm for SimArm {
    fn read(&mut self) -> Result<ArmReading, HwError> {
        Ok(self.0.world().arm_reading())
    }
    fn set_target(&mut self, q: &[f64; 6]) -> Result<(), HwError> {
        let mut w = self.0.world();
        let ids = w.ids.arm_act;
        let ctrl = w.data.ctrl_mut();
        for (id, v) in ids.iter().zip(q) {
            ctrl[*id] = *v;
        }
        Ok(())
    }
}

impl Gripper for SimGripper {
    fn read(&mut self) -> Result<f64, HwError> {
        Ok(self.0.world().gripper_reading())
    }
    fn set_target(&mut self, closed: f64) -> Result<(), HwError> {
        let mut w = self.0.world();
        let (lo, hi) = w.ids.gripper_ctrl_range;
        let a = w.ids.gripper_act;
        w.data.ctrl_mut()[a] = lo + (hi - lo) * closed.clamp(0.0, 1.0);
        Ok(())
    }
}

impl Neck for SimNeck {
    fn read(&mut self) -> Result<NeckPose, HwError> {
        Ok(self.0.world().neck_reading())
    }
    fn set_target(&mut self, target: NeckPose) -> Result<(), HwError> {
        let mut w = self.0.world();
        let [y, p] = w.ids.neck_act;
        let ctrl = w.data.ctrl_mut();
        ctrl[y] = target.yaw;
        ctrl[p] = target.pitch;
        Ok(())
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.0.start_ns + (self.0.world().time() * 1e9).round() as u64
    }
    fn advance(&mut self, dt_ns: u64) -> Result<(), HwError> {
        let mut w = self.0.world();
        w.step_for(dt_ns as f64 * 1e-9);
        // MuJoCo resets itself on divergence (warning); surface it as a fault.
        let bad = w.data.qpos().iter().any(|v| !v.is_finite());
        if bad {
            return Err(HwError::new(
                "sim",
                "simulation diverged (non-finite state)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_trace_is_kept_only_when_asked_and_samples_every_step() {
        let sim = Sim::load(0).unwrap();
        sim.world().step_for(0.008);
        assert!(sim.trace().is_empty());
        sim.start_trace();
        sim.gripper().set_target(1.0).unwrap();
        for _ in 0..25 {
            sim.world().step_for(0.008);
        }
        let trace = sim.trace();
        assert_eq!(trace.len(), 26);
        assert!(trace.windows(2).all(|w| w[1].t > w[0].t));
        assert!((trace[25].t - trace[0].t - 0.2).abs() < 1e-9);
        // The truth it copies: the apple where the world has it, the tool at the tcp site,
        // the closing command at once, the fingers following it.
        let last = trace[25];
        let w = sim.world();
        assert_eq!(last.apple, <[f64; 3]>::from(w.apple_position()));
        assert_eq!(last.tool, <[f64; 3]>::from(w.tcp_pose().translation.vector));
        assert_eq!(trace[0].gripper_command, 0.0);
        assert_eq!(last.gripper_command, 1.0);
        assert!(last.gripper > trace[0].gripper + 0.1, "{last:?}");
    }
}
