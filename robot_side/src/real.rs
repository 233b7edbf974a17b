//! The real robot: the drivers `robot.toml` names, brought up in a safe order and handed to the
//! same agent, safety layer and link as the simulator (issue #14).
//!
//! [`hardware`] needs every device real — `[arm] backend = "ur"`, `[gripper] backend =
//! "robotiq"`, `[neck] backend = "dynamixel"`, `[camera] backend = "uvc"` — and refuses a mix
//! with the simulator's (a simulated gripper on a real arm has nothing to simulate). Bring-up
//! order, each step only after the one before succeeded, so a failure leaves the robot still:
//! 1. the camera is probed (it captures and streams; it is opened later on the camera thread);
//! 2. the neck: torque on at its present position (nothing moves);
//! 3. the gripper: activated if it is not (**its fingers move**: they calibrate), then held at
//!    its present position;
//! 4. the arm: kubi's servo program started, holding the present joints.
//!
//! If a step fails, the devices already up are dropped (the arm's program is stopped, the
//! gripper's worker ends) and the error names the device. After a fault the operator has
//! cleared (a protective stop released on the pendant), the operator's e-stop *reset* makes the
//! arm restart its program holding where it stopped, and the safety layer start again from the
//! readings, in Hold (`Arm::recover`, `Safety::resync`).
//!
//! The camera stamps each frame with the neck pose at its exposure: [`NeckHistory`] keeps the
//! neck's readings of the last second (the control loop reads the neck every tick) and
//! interpolates between them.
//!
//! **Never run on hardware.** Tested (`tests/robot_cli.rs`): the refusals, and that a camera
//! that is not a V4L2 device stops the bring-up at its first step, before the fake UR
//! controller gets a program or the fake gripper URCap a `SET`; no step past the camera has run.
//!
//! Must not: move anything before the agent's first command (every device starts holding where
//! it is), or run with a mix of simulated and real devices.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use kubi_protocol::messages::NeckPose;

use crate::agent::{BodyPointsArc, Hardware, InverseKinematics, ToolPose};
use crate::config::{ArmBackend, CameraBackend, GripperBackend, NeckBackend, RobotConfig};
use crate::drivers::robotiq::RobotiqGripper;
use crate::drivers::ur::RecoverableUrArm;
use crate::drivers::uvc::{NeckAt, UvcCamera};
use crate::hardware::{Clock, HwError, Neck, StereoCamera};

/// Why the real robot did not come up.
#[derive(Debug, thiserror::Error)]
pub enum RealError {
    #[error(
        "the real robot needs every device real ([arm] \"ur\", [gripper] \"robotiq\", [neck] \
         \"dynamixel\", [camera] \"uvc\"); simulated in this file: {0}"
    )]
    Mixed(String),
    #[error("{device}: {detail}")]
    Device {
        device: &'static str,
        detail: String,
    },
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
}

fn device(device: &'static str, e: impl std::fmt::Display) -> RealError {
    RealError::Device {
        device,
        detail: e.to_string(),
    }
}

/// The wall clock: ns since the UNIX epoch; time passes by itself (the agent's paced loop
/// sleeps).
#[derive(Debug, Clone, Copy, Default)]
pub struct WallClock;

impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        kubi_protocol::time::now_ns()
    }
    fn advance(&mut self, _dt_ns: u64) -> Result<(), HwError> {
        Ok(())
    }
}

/// How long [`NeckHistory`] keeps readings.
pub const NECK_HISTORY_NS: u64 = 1_000_000_000;

/// The neck's readings of the last second, stamped on the robot clock.
#[derive(Debug, Clone, Default)]
pub struct NeckHistory {
    samples: Arc<Mutex<VecDeque<(u64, NeckPose)>>>,
}

impl NeckHistory {
    pub fn new() -> Self {
        Self::default()
    }

    /// Keep a reading taken at `t_ns`.
    pub fn record(&self, t_ns: u64, pose: NeckPose) {
        let mut s = self.samples.lock().unwrap_or_else(PoisonError::into_inner);
        if s.back().is_some_and(|&(t, _)| t_ns < t) {
            return; // the clock stepped back: keep the history ordered
        }
        s.push_back((t_ns, pose));
        while s.front().is_some_and(|&(t, _)| t + NECK_HISTORY_NS < t_ns) {
            s.pop_front();
        }
    }

    /// The pose at `t_ns`: interpolated between the readings around it, the nearest one
    /// outside them, the rest pose's zero before any reading.
    pub fn at(&self, t_ns: u64) -> NeckPose {
        let s = self.samples.lock().unwrap_or_else(PoisonError::into_inner);
        let i = s.partition_point(|&(t, _)| t <= t_ns);
        match (i.checked_sub(1).and_then(|j| s.get(j)), s.get(i)) {
            (Some(&(t0, a)), Some(&(t1, b))) if t1 > t0 => {
                let f = (t_ns - t0) as f64 / (t1 - t0) as f64;
                NeckPose::new(
                    a.yaw + f * (b.yaw - a.yaw),
                    a.pitch + f * (b.pitch - a.pitch),
                )
            }
            (Some(&(_, a)), _) => a,
            (None, Some(&(_, b))) => b,
            (None, None) => NeckPose::default(),
        }
    }

    /// As the camera asks for it.
    pub fn neck_at(&self) -> NeckAt {
        let h = self.clone();
        Arc::new(move |t| h.at(t))
    }
}

/// A neck whose every reading goes into a [`NeckHistory`].
pub struct RecordingNeck<N> {
    inner: N,
    history: NeckHistory,
}

impl<N> std::fmt::Debug for RecordingNeck<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingNeck").finish_non_exhaustive()
    }
}

impl<N: Neck> RecordingNeck<N> {
    pub fn new(inner: N, history: NeckHistory) -> Self {
        RecordingNeck { inner, history }
    }
}

impl<N: Neck> Neck for RecordingNeck<N> {
    fn read(&mut self) -> Result<NeckPose, HwError> {
        let p = self.inner.read()?;
        self.history.record(kubi_protocol::time::now_ns(), p);
        Ok(p)
    }
    fn set_target(&mut self, target: NeckPose) -> Result<(), HwError> {
        self.inner.set_target(target)
    }
}

/// Every device of `cfg` is real (else [`RealError::Mixed`], naming the simulated ones).
pub fn require_all_real(cfg: &RobotConfig) -> Result<(), RealError> {
    hardware_sections(cfg).map(|_| ())
}

type Sections<'a> = (
    &'a crate::config::UrSection,
    &'a crate::config::RobotiqSection,
    &'a crate::drivers::dynamixel_neck::DynamixelNeckConfig,
    &'a crate::config::UvcSection,
);

fn hardware_sections(cfg: &RobotConfig) -> Result<Sections<'_>, RealError> {
    let sim: Vec<&str> = cfg
        .sections_simulated()
        .iter()
        .filter(|&&(_, sim)| sim)
        .map(|&(name, _)| name)
        .collect();
    let (
        ArmBackend::Ur(arm),
        GripperBackend::Robotiq(gripper),
        NeckBackend::Dynamixel(neck),
        CameraBackend::Uvc(camera),
    ) = (&cfg.arm, &cfg.gripper, &cfg.neck, &cfg.camera)
    else {
        return Err(RealError::Mixed(sim.join(", ")));
    };
    Ok((arm, gripper, neck, camera))
}

/// Every device `cfg` names, brought up in the module's order, as the agent's [`Hardware`].
pub fn hardware(cfg: &RobotConfig) -> Result<Hardware, RealError> {
    let (arm, gripper, neck, camera) = hardware_sections(cfg)?;
    // 1. The camera: it must be there before anything else comes up.
    let cam_cfg = camera.driver()?;
    let info = crate::drivers::v4l2::probe(&cam_cfg.device).map_err(|e| device("camera", e))?;
    if !(info.capture && info.streaming) {
        return Err(device(
            "camera",
            format!(
                "{} ({}) cannot capture with mmap streaming",
                cam_cfg.device.display(),
                info.card
            ),
        ));
    }
    // 2. The neck (torque on where it is).
    let history = NeckHistory::new();
    let neck = open_neck(neck)?;
    let neck = RecordingNeck::new(neck, history.clone());
    // 3. The gripper (activation moves its fingers).
    let gripper = RobotiqGripper::connect(gripper.driver()).map_err(|e| device("gripper", e))?;
    // 4. The arm (the servo program, holding).
    let arm = RecoverableUrArm::connect(arm.driver()).map_err(|e| device("arm", e))?;
    let ur5 = cfg.model.ur5();
    let tool_pose: ToolPose = Arc::new(move |q: &[f64; 6]| ur5.fk_world(q));
    let body_points: BodyPointsArc = Arc::new(move |q: &[f64; 6]| ur5.body_points_world(q));
    let ik: InverseKinematics =
        Arc::new(move |tcp: &nalgebra::Isometry3<f64>, q: &[f64; 6]| ur5.ik_world(tcp, q));
    let neck_at = history.neck_at();
    Ok(Hardware {
        arm: Box::new(arm),
        gripper: Box::new(gripper),
        neck: Box::new(neck),
        clock: Box::new(WallClock),
        camera: Box::new(move || {
            UvcCamera::open(cam_cfg, neck_at).map(|c| Box::new(c) as Box<dyn StereoCamera>)
        }),
        tool_pose,
        body_points,
        ik,
    })
}

#[cfg(feature = "dynamixel")]
fn open_neck(
    n: &crate::drivers::dynamixel_neck::DynamixelNeckConfig,
) -> Result<Box<dyn Neck>, RealError> {
    crate::drivers::dynamixel_neck::DynamixelNeck::open(n.clone())
        .map(|n| Box::new(n) as Box<dyn Neck>)
        .map_err(|e| device("neck", e))
}

#[cfg(not(feature = "dynamixel"))]
fn open_neck(
    n: &crate::drivers::dynamixel_neck::DynamixelNeckConfig,
) -> Result<Box<dyn Neck>, RealError> {
    Err(device(
        "neck",
        format!(
            "this kubi was built without serial ports, so {} cannot be opened: build with \
             `--features dynamixel`",
            n.bus.port
        ),
    ))
}

impl Neck for Box<dyn Neck> {
    fn read(&mut self) -> Result<NeckPose, HwError> {
        (**self).read()
    }
    fn set_target(&mut self, target: NeckPose) -> Result<(), HwError> {
        (**self).set_target(target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_neck_history_interpolates_between_readings_and_forgets_old_ones() {
        let h = NeckHistory::new();
        assert_eq!(h.at(5), NeckPose::default());
        h.record(1_000, NeckPose::new(0.0, 0.5));
        h.record(2_000, NeckPose::new(0.2, 0.7));
        let p = h.at(1_500);
        assert!(
            (p.yaw - 0.1).abs() < 1e-12 && (p.pitch - 0.6).abs() < 1e-12,
            "{p:?}"
        );
        assert_eq!(h.at(500), NeckPose::new(0.0, 0.5), "before: the first");
        assert_eq!(h.at(9_000), NeckPose::new(0.2, 0.7), "after: the last");
        // A reading stamped before the newest is ignored; a second later the first ones go.
        h.record(1_500, NeckPose::new(9.0, 9.0));
        assert_eq!(h.at(1_500), p);
        h.record(2_000 + NECK_HISTORY_NS + 1, NeckPose::new(0.3, 0.3));
        assert_eq!(
            h.at(0),
            NeckPose::new(0.3, 0.3),
            "the old readings are gone"
        );
    }

    #[test]
    fn a_mix_of_simulated_and_real_devices_is_refused_naming_the_simulated_ones() {
        let text = "[arm]\nbackend = \"ur\"\nhost = \"127.0.0.1\"\n";
        let cfg = RobotConfig::from_toml(text).unwrap();
        let e = hardware(&cfg).err().unwrap();
        assert!(matches!(e, RealError::Mixed(_)), "{e}");
        assert!(e.to_string().contains("[gripper], [neck], [camera]"), "{e}");
    }
}
