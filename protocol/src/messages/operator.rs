//! Operator app → robot and recorder: teleoperation commands, e-stop, mode, gaze, head pose.

use serde::{Deserialize, Serialize};

use super::robot::{Mode, NeckPose};
use crate::validate::{ValidationError, finite, finite32, in_range, length};
use crate::wire::{Message, MessageKind, QosClass};

/// One teleoperation command. Each part is optional so that sources at different rates (the
/// leader arm, the head tracker) can send independently; a missing part keeps its last target.
/// Ranges are the safety layer's job: this only guarantees finite numbers.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TeleopCommand {
    /// UR5 joint targets (rad), mirrored from the leader arm.
    pub arm_joints: Option<[f64; 6]>,
    /// Gripper target, 0 open … 1 closed.
    pub gripper: Option<f64>,
    /// Neck target.
    pub neck: Option<NeckPose>,
}

impl Message for TeleopCommand {
    const KIND: MessageKind = MessageKind::TeleopCommand;
    const MAX_BODY: usize = 1 << 10;
    const QOS: QosClass = QosClass::Control;

    fn validate(&self) -> Result<(), ValidationError> {
        if let Some(j) = &self.arm_joints {
            finite("arm_joints", j)?;
        }
        if let Some(g) = self.gripper {
            finite("gripper", &[g])?;
        }
        if let Some(n) = &self.neck {
            n.validate("neck")?;
        }
        Ok(())
    }
}

/// What an e-stop message asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EStopAction {
    /// Stop now and latch.
    Engage,
    /// Clear a latched e-stop (the robot then holds; it does not resume motion by itself).
    Reset,
}

/// E-stop from anyone authorised.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EStop {
    pub action: EStopAction,
    /// Who sent it (free text, for logs), ≤ 64 bytes.
    pub issuer: String,
    /// Why (free text, for logs), ≤ 256 bytes.
    pub reason: String,
}

impl Message for EStop {
    const KIND: MessageKind = MessageKind::EStop;
    const MAX_BODY: usize = 1 << 10;
    const QOS: QosClass = QosClass::Control;

    fn validate(&self) -> Result<(), ValidationError> {
        length("issuer", self.issuer.len(), 0, 64)?;
        length("reason", self.reason.len(), 0, 256)
    }
}

/// Ask the robot to change who drives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModeRequest {
    pub mode: Mode,
}

impl Message for ModeRequest {
    const KIND: MessageKind = MessageKind::ModeRequest;
    const MAX_BODY: usize = 64;
    const QOS: QosClass = QosClass::Control;

    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// The operator's head pose in the operator's world frame (x forward, y left, z up at
/// calibration), from the HMD's tracker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeadPose {
    /// Unit quaternion `[w, x, y, z]`.
    pub orientation: [f64; 4],
    /// Position in metres.
    pub position: [f64; 3],
}

impl Default for HeadPose {
    fn default() -> Self {
        HeadPose {
            orientation: [1.0, 0.0, 0.0, 0.0],
            position: [0.0; 3],
        }
    }
}

impl HeadPose {
    fn check(&self) -> Result<(), ValidationError> {
        finite("head.orientation", &self.orientation)?;
        finite("head.position", &self.position)?;
        let n = self.orientation.iter().map(|q| q * q).sum::<f64>().sqrt();
        in_range("head.orientation norm", n, 1.0 - 1e-3, 1.0 + 1e-3)
    }
}

impl Message for HeadPose {
    const KIND: MessageKind = MessageKind::HeadPose;
    const MAX_BODY: usize = 256;
    const QOS: QosClass = QosClass::Tracking;

    fn validate(&self) -> Result<(), ValidationError> {
        self.check()
    }
}

/// One eye-tracker sample, already turned into image pixels: where each eye's gaze ray meets
/// that eye's virtual plane (the paper's 4-D gaze).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GazeSample {
    /// Envelope `seq` of the StereoFrame whose plane the gaze was intersected with.
    pub frame_seq: u64,
    /// Gaze in the left and right images, pixels (may lie outside the image when looking off it).
    pub left_px: [f32; 2],
    pub right_px: [f32; 2],
    /// The tracker's own validity (blinks, lost pupils).
    pub valid: bool,
    /// Head pose at the same instant.
    pub head: HeadPose,
}

impl Message for GazeSample {
    const KIND: MessageKind = MessageKind::GazeSample;
    const MAX_BODY: usize = 256;
    const QOS: QosClass = QosClass::Tracking;

    fn validate(&self) -> Result<(), ValidationError> {
        finite32("left_px", &self.left_px)?;
        finite32("right_px", &self.right_px)?;
        self.head.check()
    }
}
