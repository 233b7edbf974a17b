//! Leader arm sources: what the operator's hand does → UR5 joint targets and a gripper command.
//!
//! The paper's leader arm mirrors the UR5's six joints one to one (a GELLO-style kinematic
//! replica), plus a trigger for the 1-DOF gripper. Every source implements [`LeaderArm`] and yields
//! a [`LeaderSample`]: six joint targets in radians, a gripper value in `0 open … 1 closed`, and
//! the time it was read. [`LeaderSample::to_command`] turns it into the protocol's
//! [`TeleopCommand`] (arm and gripper only; the neck comes from the head tracker).
//!
//! Backends:
//! - [`scripted::ScriptedLeader`]: plays a joint-space trajectory of waypoints (tests, demos).
//! - [`dynamixel::DynamixelLeader`]: reads the servos of a GELLO-style arm over Dynamixel
//!   Protocol 2.0 (the `kubi-dynamixel` crate). Always compiled and tested against that
//!   crate's simulated servo bus; opening a real serial port needs the cargo feature
//!   `dynamixel`. **It has never been run against real servos.**
//!
//! Raw servo positions become joint angles through a [`LeaderCalibration`], loaded from TOML.
//! The convention (GELLO's, rewritten with the offset outside the sign):
//!
//! ```text
//! joint_rad = sign · (raw_ticks · 2π / 4096) + offset_rad        sign ∈ {+1, −1}
//! gripper   = clamp((raw_ticks − open_ticks) / (closed_ticks − open_ticks), 0, 1)
//! ```
//!
//! GELLO's own configs write `joint = sign · (raw_rad − gello_offset)`; the same arm in this
//! file has `offset_rad = −sign · gello_offset`. GELLO's gripper config is in degrees of the
//! raw position; here it is in raw ticks (`ticks = deg · 4096 / 360`).
//!
//! Nothing non-finite ever leaves a leader: every backend builds its samples through
//! [`LeaderSample::new`], which rejects NaN and infinities, and [`LeaderSample::to_command`]
//! checks again.
//!
//! Must not: send anything to the robot (a leader yields samples; the app sends commands), own
//! a clock (the caller passes `now_ns`), or command the neck (that is the head tracker's).

pub mod dynamixel;
pub mod scripted;

use std::path::{Path, PathBuf};
use std::time::Duration;

use kubi_protocol::messages::TeleopCommand;
use serde::{Deserialize, Serialize};

use dynamixel::{CodecError, StatusError, TICKS_PER_REV};

/// Number of UR5 joints a leader mirrors.
pub const ARM_JOINTS: usize = 6;

/// A source of arm joint targets and gripper commands.
pub trait LeaderArm {
    /// Read the leader now. `now_ns` is the caller's clock (the operator app's monotonic or
    /// simulated time); it becomes the sample's stamp and, for scripted sources, drives time.
    fn read(&mut self, now_ns: u64) -> Result<LeaderSample, LeaderError>;
}

/// No leader arm: every read says so, and the operator app then sends neck-only commands
/// (the arm keeps its last target).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoLeader;

impl LeaderArm for NoLeader {
    fn read(&mut self, _now_ns: u64) -> Result<LeaderSample, LeaderError> {
        Err(LeaderError::NotReady("no leader arm configured".into()))
    }
}

impl<L: LeaderArm + ?Sized> LeaderArm for Box<L> {
    fn read(&mut self, now_ns: u64) -> Result<LeaderSample, LeaderError> {
        (**self).read(now_ns)
    }
}

/// One reading of the leader arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderSample {
    /// UR5 joint targets in radians, base to wrist 3.
    pub joints: [f64; ARM_JOINTS],
    /// Gripper target, 0 open … 1 closed.
    pub gripper: f64,
    /// When it was read, in the caller's clock (ns).
    pub stamp_ns: u64,
}

impl LeaderSample {
    /// A checked sample: every joint finite, the gripper finite and within `0..=1`.
    pub fn new(
        joints: [f64; ARM_JOINTS],
        gripper: f64,
        stamp_ns: u64,
    ) -> Result<Self, LeaderError> {
        let sample = LeaderSample {
            joints,
            gripper,
            stamp_ns,
        };
        sample.check()?;
        Ok(sample)
    }

    /// Re-check a sample (its fields are public, so one may have been edited since `new`).
    pub fn check(&self) -> Result<(), LeaderError> {
        if self.joints.iter().any(|j| !j.is_finite()) {
            return Err(LeaderError::NonFinite { what: "joints" });
        }
        if !self.gripper.is_finite() {
            return Err(LeaderError::NonFinite { what: "gripper" });
        }
        if !(0.0..=1.0).contains(&self.gripper) {
            return Err(LeaderError::GripperOutOfRange(self.gripper));
        }
        Ok(())
    }

    /// The teleoperation command for this sample: arm joints and gripper set, neck left to the
    /// head tracker (`None` keeps the robot's last neck target).
    pub fn to_command(&self) -> Result<TeleopCommand, LeaderError> {
        self.check()?;
        Ok(TeleopCommand {
            arm_joints: Some(self.joints),
            gripper: Some(self.gripper),
            neck: None,
        })
    }
}

/// Why a leader could not give a sample, or could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum LeaderError {
    /// The transport (serial port, file) failed.
    #[error("leader I/O: {0}")]
    Io(#[from] std::io::Error),
    /// Not every servo answered in time.
    #[error("no reply from servo(s) {missing:?} within {waited:?}")]
    Timeout { missing: Vec<u8>, waited: Duration },
    /// Bytes on the bus did not form a valid packet (CRC, length, id, payload size).
    #[error("bad packet on the bus: {0}")]
    Packet(#[from] CodecError),
    /// A servo answered with an error in its status packet.
    #[error("servo {id} reports {status}")]
    ServoStatus { id: u8, status: StatusError },
    /// A value that must be finite was NaN or infinite.
    #[error("non-finite {what}")]
    NonFinite { what: &'static str },
    /// The gripper command fell outside `0..=1`.
    #[error("gripper {0} outside 0..=1")]
    GripperOutOfRange(f64),
    /// There is no calibration file where one was expected.
    #[error("leader calibration missing: {}", .path.display())]
    CalibrationMissing { path: PathBuf },
    /// The calibration file is not valid TOML of the expected shape.
    #[error("leader calibration {}: {source}", shown(.path))]
    CalibrationParse {
        path: Option<PathBuf>,
        source: toml::de::Error,
    },
    /// The calibration parsed but makes no sense (duplicate ids, sign not ±1, …).
    #[error("leader calibration invalid: {0}")]
    CalibrationInvalid(String),
    /// The calibration could not be written as TOML.
    #[error("leader calibration invalid: {0}")]
    CalibrationWrite(#[source] toml::ser::Error),
    /// The source has nothing to report yet (a scripted operator before its first step).
    #[error("leader not ready: {0}")]
    NotReady(String),
    /// A scripted trajectory is malformed.
    #[error("scripted leader: waypoint {index}: {reason}")]
    InvalidScript { index: usize, reason: String },
    /// A script file is not valid TOML of the expected shape.
    #[error("scripted leader: {0}")]
    ScriptParse(#[source] toml::de::Error),
    /// A bus or backend setting is out of range.
    #[error("leader configuration: {0}")]
    Config(String),
}

fn shown(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map_or_else(|| "(text)".to_string(), |p| p.display().to_string())
}

/// Maps raw servo positions of a GELLO-style leader to UR5 joints and the gripper.
///
/// `joints[i]` is UR5 joint `i` (base, shoulder, elbow, wrist 1, wrist 2, wrist 3) and says which
/// Dynamixel ID drives it. See the module docs for the formula.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeaderCalibration {
    /// Exactly six entries, in UR5 joint order.
    pub joints: [JointCalibration; ARM_JOINTS],
    /// The servo under the gripper trigger.
    pub gripper: GripperCalibration,
}

/// One UR5 joint: `joint_rad = sign · (raw_ticks · 2π / 4096) + offset_rad`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointCalibration {
    /// Dynamixel ID of the servo (0 ..= 252).
    pub id: u8,
    /// +1 or −1: whether the servo turns the same way as the UR5 joint.
    pub sign: i8,
    /// Added after the sign, in radians (GELLO's offsets are multiples of π/2).
    pub offset_rad: f64,
}

/// The gripper trigger: raw ticks at fully open and fully closed, mapped linearly to `0..1` and
/// clamped. `closed_ticks` may be below `open_ticks` (the trigger turns the other way).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperCalibration {
    /// Dynamixel ID of the trigger's servo (0 ..= 252).
    pub id: u8,
    /// Raw Present Position when the trigger is released (gripper open, 0).
    pub open_ticks: i32,
    /// Raw Present Position when the trigger is pulled (gripper closed, 1).
    pub closed_ticks: i32,
}

impl LeaderCalibration {
    /// Parse and validate a calibration from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, LeaderError> {
        let calibration: LeaderCalibration = toml::from_str(text)
            .map_err(|source| LeaderError::CalibrationParse { path: None, source })?;
        calibration.validate()?;
        Ok(calibration)
    }

    /// Load and validate a calibration file. A missing file is
    /// [`LeaderError::CalibrationMissing`].
    pub fn load(path: &Path) -> Result<Self, LeaderError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                LeaderError::CalibrationMissing {
                    path: path.to_path_buf(),
                }
            } else {
                LeaderError::Io(e)
            }
        })?;
        let calibration: LeaderCalibration =
            toml::from_str(&text).map_err(|source| LeaderError::CalibrationParse {
                path: Some(path.to_path_buf()),
                source,
            })?;
        calibration.validate()?;
        Ok(calibration)
    }

    /// The calibration as TOML text (what [`LeaderCalibration::from_toml_str`] reads back).
    pub fn to_toml_string(&self) -> Result<String, LeaderError> {
        toml::to_string(self).map_err(LeaderError::CalibrationWrite)
    }

    /// Signs are ±1, offsets finite, IDs valid (0 ..= 252) and all different, gripper open and
    /// closed positions different.
    pub fn validate(&self) -> Result<(), LeaderError> {
        let invalid = |msg: String| Err(LeaderError::CalibrationInvalid(msg));
        for (i, j) in self.joints.iter().enumerate() {
            if j.sign != 1 && j.sign != -1 {
                return invalid(format!("joint {i}: sign {} is not +1 or -1", j.sign));
            }
            if !j.offset_rad.is_finite() {
                return invalid(format!("joint {i}: offset_rad is not finite"));
            }
        }
        let ids = self.servo_ids();
        for (k, &id) in ids.iter().enumerate() {
            if id > dynamixel::MAX_ID {
                return invalid(format!("servo id {id} is not in 0..=252"));
            }
            if ids[..k].contains(&id) {
                return invalid(format!("servo id {id} is used twice"));
            }
        }
        if self.gripper.open_ticks == self.gripper.closed_ticks {
            return invalid("gripper open_ticks equals closed_ticks".into());
        }
        Ok(())
    }

    /// The servo IDs to read: the six joints in UR5 order, then the gripper.
    pub fn servo_ids(&self) -> [u8; ARM_JOINTS + 1] {
        let mut ids = [0u8; ARM_JOINTS + 1];
        for (slot, j) in ids.iter_mut().zip(&self.joints) {
            *slot = j.id;
        }
        ids[ARM_JOINTS] = self.gripper.id;
        ids
    }

    /// UR5 joint `joint` (0..6) in radians from its servo's raw position; NaN for `joint ≥ 6`
    /// (which [`LeaderSample::new`] rejects), so that a wrong index cannot panic.
    pub fn joint_rad(&self, joint: usize, raw_ticks: i32) -> f64 {
        match self.joints.get(joint) {
            Some(j) => f64::from(j.sign) * ticks_to_rad(raw_ticks) + j.offset_rad,
            None => f64::NAN,
        }
    }

    /// The gripper's `0 open … 1 closed` from its servo's raw position, clamped.
    pub fn gripper_fraction(&self, raw_ticks: i32) -> f64 {
        let open = f64::from(self.gripper.open_ticks);
        let closed = f64::from(self.gripper.closed_ticks);
        let span = closed - open;
        if span == 0.0 {
            return f64::NAN; // rejected by validate() already; NaN never passes LeaderSample::new
        }
        ((f64::from(raw_ticks) - open) / span).clamp(0.0, 1.0)
    }

    /// A checked sample from raw positions in [`LeaderCalibration::servo_ids`] order.
    pub fn apply(
        &self,
        raw: &[i32; ARM_JOINTS + 1],
        stamp_ns: u64,
    ) -> Result<LeaderSample, LeaderError> {
        let mut joints = [0.0; ARM_JOINTS];
        for (i, q) in joints.iter_mut().enumerate() {
            *q = self.joint_rad(i, raw[i]);
        }
        LeaderSample::new(joints, self.gripper_fraction(raw[ARM_JOINTS]), stamp_ns)
    }
}

/// Raw Dynamixel position ticks (4096 a turn) to radians.
pub fn ticks_to_rad(raw_ticks: i32) -> f64 {
    f64::from(raw_ticks) * std::f64::consts::TAU / TICKS_PER_REV
}

#[cfg(test)]
mod tests {
    use super::*;
    use kubi_protocol::Message;
    use std::f64::consts::{FRAC_PI_2, PI};

    /// The example in docs/operator.md, verbatim: keep them in step.
    pub(crate) const EXAMPLE_TOML: &str = r#"
# UR5 joints in order: base, shoulder, elbow, wrist 1, wrist 2, wrist 3.
# joint_rad = sign * (raw_ticks * 2*pi / 4096) + offset_rad
[[joints]]
id = 1
sign = 1
offset_rad = -3.14159265358979
[[joints]]
id = 2
sign = 1
offset_rad = -4.71238898038469
[[joints]]
id = 3
sign = -1
offset_rad = 3.14159265358979
[[joints]]
id = 4
sign = 1
offset_rad = -4.71238898038469
[[joints]]
id = 5
sign = 1
offset_rad = -3.14159265358979
[[joints]]
id = 6
sign = 1
offset_rad = -3.14159265358979

# 0 open ... 1 closed, linear in raw ticks, clamped.
[gripper]
id = 7
open_ticks = 2280
closed_ticks = 1580
"#;

    #[test]
    fn example_calibration_parses_and_maps_like_gello() {
        let c = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        assert_eq!(c.servo_ids(), [1, 2, 3, 4, 5, 6, 7]);
        // Servo at 2048 ticks (half a turn = π) on joint 0: π·1 − π = 0.
        assert!(c.joint_rad(0, 2048).abs() < 1e-12);
        // Joint 2 has sign −1: −(1024 ticks = π/2) + π = π/2.
        assert!((c.joint_rad(2, 1024) - FRAC_PI_2).abs() < 1e-12);
        // Same as GELLO's (raw − g_off)·sign with g_off = −sign·offset.
        let (sign, off) = (-1.0, PI);
        let raw = ticks_to_rad(3000);
        let gello = (raw - (-sign * off)) * sign;
        assert!((c.joint_rad(2, 3000) - gello).abs() < 1e-12);
        assert!(c.joint_rad(6, 0).is_nan());
    }

    #[test]
    fn the_docs_example_is_this_example() {
        let doc = include_str!("../../../docs/operator.md");
        let section = doc.split("## Leader arm").nth(1).unwrap();
        let block = section.split("```toml\n").nth(1).unwrap();
        let block = block.split("```").next().unwrap();
        assert_eq!(block.trim(), EXAMPLE_TOML.trim());
        LeaderCalibration::from_toml_str(block).unwrap();
    }

    #[test]
    fn gripper_map_is_linear_and_clamped_either_direction() {
        let c = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        assert_eq!(c.gripper_fraction(2280), 0.0);
        assert_eq!(c.gripper_fraction(1580), 1.0);
        assert!((c.gripper_fraction(1930) - 0.5).abs() < 1e-12);
        assert_eq!(c.gripper_fraction(3000), 0.0);
        assert_eq!(c.gripper_fraction(-5), 1.0);
        assert_eq!(c.gripper_fraction(i32::MIN), 1.0);
        assert_eq!(c.gripper_fraction(i32::MAX), 0.0);
    }

    #[test]
    fn calibration_round_trips_through_toml() {
        let c = LeaderCalibration::from_toml_str(EXAMPLE_TOML).unwrap();
        let text = c.to_toml_string().unwrap();
        assert_eq!(LeaderCalibration::from_toml_str(&text).unwrap(), c);
    }

    #[test]
    fn calibration_rejects_bad_files() {
        let bad = |s: &str| LeaderCalibration::from_toml_str(s).unwrap_err();
        // Unknown field.
        let e = bad(&EXAMPLE_TOML.replace("sign = -1", "sign = -1\nscale = 2"));
        assert!(matches!(e, LeaderError::CalibrationParse { .. }), "{e}");
        // Five joints.
        let five = EXAMPLE_TOML.replacen(
            "[[joints]]\nid = 1\nsign = 1\noffset_rad = -3.14159265358979\n",
            "",
            1,
        );
        assert!(matches!(bad(&five), LeaderError::CalibrationParse { .. }));
        // Sign 2.
        let e = bad(&EXAMPLE_TOML.replace("sign = -1", "sign = 2"));
        assert!(matches!(e, LeaderError::CalibrationInvalid(_)), "{e}");
        // Duplicate id.
        let e = bad(&EXAMPLE_TOML.replace("id = 7", "id = 3"));
        assert!(matches!(e, LeaderError::CalibrationInvalid(_)), "{e}");
        // Id 253 (0xFD, reserved for the header).
        let e = bad(&EXAMPLE_TOML.replace("id = 7", "id = 253"));
        assert!(matches!(e, LeaderError::CalibrationInvalid(_)), "{e}");
        // Open == closed.
        let e = bad(&EXAMPLE_TOML.replace("closed_ticks = 1580", "closed_ticks = 2280"));
        assert!(matches!(e, LeaderError::CalibrationInvalid(_)), "{e}");
        // TOML spells NaN `nan`: a non-finite offset.
        let e = bad(&EXAMPLE_TOML.replace("offset_rad = 3.14159265358979", "offset_rad = nan"));
        assert!(matches!(e, LeaderError::CalibrationInvalid(_)), "{e}");
    }

    #[test]
    fn missing_calibration_file_is_its_own_error() {
        let path = std::env::temp_dir().join("kubi-leader-no-such-calibration.toml");
        let e = LeaderCalibration::load(&path).unwrap_err();
        assert!(matches!(e, LeaderError::CalibrationMissing { .. }), "{e}");
    }

    #[test]
    fn calibration_loads_from_a_file() {
        let dir = std::env::temp_dir().join(format!("kubi-leader-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("leader.toml");
        std::fs::write(&path, EXAMPLE_TOML).unwrap();
        let c = LeaderCalibration::load(&path).unwrap();
        assert_eq!(c.gripper.id, 7);
        std::fs::write(&path, "joints = 3").unwrap();
        let e = LeaderCalibration::load(&path).unwrap_err();
        assert!(e.to_string().contains("leader.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn samples_reject_nan_and_out_of_range() {
        let j = [0.1, -0.2, 0.3, 0.0, 1.0, -1.0];
        assert!(LeaderSample::new(j, 0.5, 7).is_ok());
        let mut nan = j;
        nan[3] = f64::NAN;
        assert!(matches!(
            LeaderSample::new(nan, 0.5, 7),
            Err(LeaderError::NonFinite { what: "joints" })
        ));
        let mut inf = j;
        inf[0] = f64::INFINITY;
        assert!(LeaderSample::new(inf, 0.5, 7).is_err());
        assert!(matches!(
            LeaderSample::new(j, f64::NAN, 7),
            Err(LeaderError::NonFinite { what: "gripper" })
        ));
        assert!(matches!(
            LeaderSample::new(j, 1.5, 7),
            Err(LeaderError::GripperOutOfRange(_))
        ));
        // Edited after construction: to_command catches it.
        let mut s = LeaderSample::new(j, 0.5, 7).unwrap();
        s.joints[5] = f64::NAN;
        assert!(s.to_command().is_err());
    }

    #[test]
    fn sample_becomes_an_arm_and_gripper_command() {
        let j = [0.1, -0.2, 0.3, 0.0, 1.0, -1.0];
        let cmd = LeaderSample::new(j, 0.25, 7).unwrap().to_command().unwrap();
        assert_eq!(cmd.arm_joints, Some(j));
        assert_eq!(cmd.gripper, Some(0.25));
        assert_eq!(cmd.neck, None);
        cmd.validate().unwrap();
    }
}
