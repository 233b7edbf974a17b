//! Robot ↔ inference server: the observation query and its action-chunk reply.

use serde::{Deserialize, Serialize};

use super::robot::{RobotState, StereoFrame};
use crate::validate::{ValidationError, finite32, length};
use crate::wire::{Message, MessageKind, QosClass};

/// Longest chunk accepted on the wire (the paper's ACT uses 50, the neck 10).
pub const MAX_CHUNK: usize = 256;

/// What the robot sends the inference server each policy step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The control step this observation was taken at; the reply echoes it so a late chunk is
    /// aligned to the step it answered.
    pub step: u64,
    /// Envelope time of the frame (capture), ns since the UNIX epoch.
    pub frame_stamp_ns: u64,
    pub state: RobotState,
    pub frame: StereoFrame,
}

impl Message for Observation {
    const KIND: MessageKind = MessageKind::Observation;
    const MAX_BODY: usize = StereoFrame::MAX_BODY + RobotState::MAX_BODY + 64;
    const QOS: QosClass = QosClass::Query;

    fn validate(&self) -> Result<(), ValidationError> {
        self.state.validate()?;
        self.frame.validate()
    }
}

/// Where the server's time went, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PolicyTimings {
    /// Waiting for a batch slot.
    pub queue_us: u32,
    /// JPEG decode, resize, crops.
    pub preprocess_us: u32,
    /// All ONNX sessions together.
    pub inference_us: u32,
    /// Receipt of the query to reply.
    pub total_us: u32,
    /// How many observations shared the batch.
    pub batch_size: u16,
}

/// The server's answer: action chunks starting at the observation's step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyOutput {
    /// The `step` of the observation this answers.
    pub step: u64,
    /// Arm chunk: each entry a 10-D pose (see [`crate::rotation::Pose10`]) for step `step + 1 + i`.
    pub arm_chunk: Vec<[f32; 10]>,
    /// Neck chunk: yaw/pitch *deltas* (rad) between consecutive steps, for `step + 1 + i`.
    /// Empty for a no-neck policy.
    pub neck_chunk: Vec<[f32; 2]>,
    /// Predicted gaze, `[xl, yl, xr, yr]` pixels in the observation's images.
    pub gaze: [f32; 4],
    pub timings: PolicyTimings,
}

impl Message for PolicyOutput {
    const KIND: MessageKind = MessageKind::PolicyOutput;
    const MAX_BODY: usize = 64 << 10;
    const QOS: QosClass = QosClass::Query;

    fn validate(&self) -> Result<(), ValidationError> {
        length("arm_chunk", self.arm_chunk.len(), 1, MAX_CHUNK)?;
        length("neck_chunk", self.neck_chunk.len(), 0, MAX_CHUNK)?;
        for a in &self.arm_chunk {
            finite32("arm_chunk", a)?;
        }
        for n in &self.neck_chunk {
            finite32("neck_chunk", n)?;
        }
        finite32("gaze", &self.gaze)
    }
}
