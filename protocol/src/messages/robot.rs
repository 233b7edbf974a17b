//! Robot agent → everyone: stereo frames and robot state.

use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::jpeg;
use crate::validate::{ValidationError, finite, in_range, length};
use crate::wire::{Message, MessageKind, QosClass};

/// Neck angles in radians: yaw about +z (positive left), pitch positive *down*.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct NeckPose {
    pub yaw: f64,
    pub pitch: f64,
}

impl NeckPose {
    pub fn new(yaw: f64, pitch: f64) -> Self {
        NeckPose { yaw, pitch }
    }

    pub(crate) fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        finite(field, &[self.yaw, self.pitch])
    }
}

/// Largest image side accepted on the wire.
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// One stereo pair from the head camera, JPEG-compressed, stamped with the neck pose at capture
/// (the envelope's `stamp_ns` is the capture time). Both eyes share size and intrinsics
/// (rectified); the right eye sits `baseline_m` along the camera's +x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StereoFrame {
    /// Per-eye image size in pixels.
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub baseline_m: f64,
    /// The neck pose when the exposure happened: the decoupled projection poses the virtual plane
    /// with it, and the dataset records it.
    pub neck: NeckPose,
    #[serde(with = "serde_bytes")]
    pub left_jpeg: Vec<u8>,
    #[serde(with = "serde_bytes")]
    pub right_jpeg: Vec<u8>,
}

impl Message for StereoFrame {
    const KIND: MessageKind = MessageKind::StereoFrame;
    /// Two 4096² JPEGs at high quality fit; a 1280×720 q80 pair is ~0.2–0.4 MB.
    const MAX_BODY: usize = 12 << 20;
    const QOS: QosClass = QosClass::Stream;

    fn validate(&self) -> Result<(), ValidationError> {
        for (field, v) in [("width", self.width), ("height", self.height)] {
            in_range(field, f64::from(v), 1.0, f64::from(MAX_IMAGE_SIDE))?;
        }
        self.intrinsics.validate()?;
        in_range("baseline_m", self.baseline_m, 0.0, 1.0)?;
        self.neck.validate("neck")?;
        for (field, data) in [
            ("left_jpeg", &self.left_jpeg),
            ("right_jpeg", &self.right_jpeg),
        ] {
            length(field, data.len(), 4, Self::MAX_BODY)?;
            let (w, h) = jpeg::peek_dimensions(data)
                .map_err(|source| ValidationError::Jpeg { field, source })?;
            if (w, h) != (self.width, self.height) {
                return Err(ValidationError::Inconsistent(format!(
                    "{field} is {w}×{h}, frame says {}×{}",
                    self.width, self.height
                )));
            }
        }
        Ok(())
    }
}

/// Who drives the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Mode {
    /// Holds its last safe position; ignores motion commands.
    #[default]
    Hold,
    /// Follows TeleopCommand from the operator.
    Teleop,
    /// Executes action chunks from a policy.
    Policy,
}

/// Bits of [`RobotState::faults`].
pub mod faults {
    /// The e-stop is latched; only an explicit reset clears it.
    pub const ESTOP_LATCHED: u32 = 1 << 0;
    /// No fresh command within the watchdog time: holding position.
    pub const WATCHDOG_HOLD: u32 = 1 << 1;
    /// The last command was rejected by the safety layer.
    pub const LAST_COMMAND_REJECTED: u32 = 1 << 2;
    /// The last command was clamped (e.g. velocity or neck limits).
    pub const LAST_COMMAND_CLAMPED: u32 = 1 << 3;
    /// The hardware backend reports a fault (driver error, lost connection).
    pub const HARDWARE: u32 = 1 << 4;
    /// The policy server is not answering; holding.
    pub const POLICY_STALLED: u32 = 1 << 5;
}

/// Running totals of what the safety layer refused or changed, since the agent started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SafetyCounters {
    /// Commands with NaN/inf anywhere (rejected whole).
    pub non_finite: u64,
    /// Arm targets outside joint limits (rejected).
    pub joint_limit: u64,
    /// Arm targets that needed a velocity clamp.
    pub velocity_clamped: u64,
    /// Neck targets outside the neck's range (clamped).
    pub neck_clamped: u64,
    /// Arm targets (rejected) and interpolated setpoints (stopped) outside the workspace: the
    /// tool point below the desk surface or outside the workspace box, or a point of the arm's
    /// body inside the keep-out box.
    pub workspace: u64,
    /// Times the watchdog switched to hold.
    pub watchdog_holds: u64,
    /// Commands refused because the e-stop is latched.
    pub estop_refused: u64,
    /// Payloads on the command keys that failed to decode.
    pub malformed: u64,
}

/// The robot's state at one control step (the envelope's `stamp_ns` is the sample time).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RobotState {
    /// Control-loop step counter since start (policy replies are aligned to it).
    pub step: u64,
    /// UR5 joint angles (rad), base → wrist 3.
    pub joints: [f64; 6],
    pub joint_velocities: [f64; 6],
    /// End-effector pose as the paper's 10-D vector (see [`crate::rotation::Pose10`]).
    pub ee_pose: [f64; 10],
    /// Gripper opening command state, 0 open … 1 closed.
    pub gripper: f64,
    pub neck: NeckPose,
    pub mode: Mode,
    /// [`faults`] bits.
    pub faults: u32,
    pub safety: SafetyCounters,
}

impl Message for RobotState {
    const KIND: MessageKind = MessageKind::RobotState;
    const MAX_BODY: usize = 4 << 10;
    const QOS: QosClass = QosClass::Telemetry;

    fn validate(&self) -> Result<(), ValidationError> {
        finite("joints", &self.joints)?;
        finite("joint_velocities", &self.joint_velocities)?;
        finite("ee_pose", &self.ee_pose)?;
        in_range("gripper", self.gripper, 0.0, 1.0)?;
        self.neck.validate("neck")
    }
}
