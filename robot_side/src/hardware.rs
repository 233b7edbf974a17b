//! The hardware behind small traits. The control loop speaks only these; the MuJoCo sim is one
//! backend, and real drivers (UR RTDE arm on tcp 30004, a Dynamixel neck, a UVC side-by-side
//! stereo camera such as the ZED Mini) implement the same traits without changing the loop.
//!
//! Units: radians, metres, seconds; gripper 0 (open) … 1 (closed). Targets are *positions*: the
//! safety layer has already limited their speed, so a backend forwards them (RTDE `servoj`, a
//! Dynamixel goal position, a MuJoCo position actuator).

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::jpeg::RgbImage;
use kubi_protocol::messages::NeckPose;

/// A hardware backend failed (driver error, lost connection, bad reading).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{device}: {detail}")]
pub struct HwError {
    pub device: &'static str,
    pub detail: String,
}

impl HwError {
    pub fn new(device: &'static str, detail: impl Into<String>) -> Self {
        HwError {
            device,
            detail: detail.into(),
        }
    }
}

/// Joint readings of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmReading {
    pub q: [f64; 6],
    pub qd: [f64; 6],
}

/// A 6-joint arm (UR5) driven by joint position targets.
pub trait Arm: Send {
    fn read(&mut self) -> Result<ArmReading, HwError>;
    fn set_target(&mut self, q: &[f64; 6]) -> Result<(), HwError>;
    /// After a fault the operator has cleared (a protective stop released on the pendant),
    /// on the operator's explicit reset: bring the arm back to holding where it is (a real
    /// arm restarts its program). Nothing to do for an arm that cannot fault (the sim's).
    fn recover(&mut self) -> Result<(), HwError> {
        Ok(())
    }
}

/// A 1-DOF gripper.
pub trait Gripper: Send {
    /// Current opening, 0 (open) … 1 (closed).
    fn read(&mut self) -> Result<f64, HwError>;
    fn set_target(&mut self, closed: f64) -> Result<(), HwError>;
}

/// A 2-DOF neck (yaw, pitch).
pub trait Neck: Send {
    fn read(&mut self) -> Result<NeckPose, HwError>;
    fn set_target(&mut self, target: NeckPose) -> Result<(), HwError>;
}

/// One stereo exposure, uncompressed.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoImage {
    pub left: RgbImage,
    pub right: RgbImage,
    pub intrinsics: Intrinsics,
    pub baseline_m: f64,
    /// The neck pose at the moment of exposure.
    pub neck: NeckPose,
    /// Exposure time, ns since the UNIX epoch (sim: the sim clock mapped onto it).
    pub stamp_ns: u64,
}

/// A head-mounted stereo camera. Not `Send`: a camera may hold thread-bound resources (a GL
/// context, a V4L2 stream); the agent builds it on the thread that uses it.
pub trait StereoCamera {
    fn capture(&mut self) -> Result<StereoImage, HwError>;
}

/// The passage of time for the control loop. Real hardware advances by itself (the clock only
/// sleeps); the sim steps its physics by `dt` here, either paced to the wall clock or as fast as
/// it goes (lockstep, deterministic).
pub trait Clock: Send {
    /// Now, ns since the UNIX epoch (sim: start time + simulated time).
    fn now_ns(&self) -> u64;
    /// Let `dt_ns` pass (sleep, or step the simulation).
    fn advance(&mut self, dt_ns: u64) -> Result<(), HwError>;
}
