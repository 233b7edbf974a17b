//! One robot's body as a value: where the arm is mounted and what its tool is, and the head's
//! geometry (neck pivot, camera mount, stereo baseline). Everything that turns joint angles or a
//! neck pose into world poses — the `/tf` a recorder writes, the scripted expert's plans, the
//! agent's IK — takes a [`RobotModel`], so a real robot's numbers come from its configuration
//! instead of the simulator's constants.
//!
//! [`RobotModel::desk`] is the paper's robot in kubi's sim scene (the numbers of
//! [`crate::scene`], from which `assets/kubi_desk.xml` is built). A robot configuration may
//! give its own as a `[model]` table (see [`RobotModel`]'s serde layout); unknown keys are
//! rejected.
//!
//! Must not: do I/O or know any backend.

use kubi_protocol::geometry::STEREO_BASELINE_M;
use kubi_protocol::messages::NeckPose;
use kubi_protocol::rotation::{head_rotation, neck_camera_rotation};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{JointLimits, Ur5};
use crate::scene;

/// Which stereo eye.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Eye {
    Left,
    Right,
}

impl Eye {
    pub const BOTH: [Eye; 2] = [Eye::Left, Eye::Right];

    /// The eye's sign along the head's y (left is +y).
    pub fn side(self) -> f64 {
        match self {
            Eye::Left => 1.0,
            Eye::Right => -1.0,
        }
    }
}

/// Where the arm's base (UR DH frame 0) sits in the world and how long the tool is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmMount {
    /// Base position in the world, metres.
    pub base_position: [f64; 3],
    /// Base rotation about world z, radians.
    pub base_yaw: f64,
    /// Flange → tool centre point, straight out of the flange, metres.
    pub tool_length: f64,
}

/// The head: where the neck's yaw and pitch axes meet, where the stereo camera sits on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadGeometry {
    /// The neck's pivot in the world (the neck base frame is aligned with the world), metres.
    pub neck_pivot: [f64; 3],
    /// The stereo camera's midpoint in the head frame (after yaw and pitch; x forward, y left,
    /// z up), metres.
    pub camera_offset: [f64; 3],
    /// Distance between the two eyes' optical centres, metres (ZED Mini: 0.063).
    pub stereo_baseline_m: f64,
}

/// One robot's body: its arm mount and its head. See the module text.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotModel {
    pub arm: ArmMount,
    pub head: HeadGeometry,
}

impl Default for RobotModel {
    fn default() -> Self {
        Self::desk()
    }
}

impl RobotModel {
    /// The paper's robot at kubi's sim desk (the numbers in [`crate::scene`]).
    pub fn desk() -> Self {
        RobotModel {
            arm: ArmMount {
                base_position: scene::ARM_BASE_POSITION,
                base_yaw: scene::ARM_BASE_YAW,
                tool_length: scene::TOOL_LENGTH,
            },
            head: HeadGeometry {
                neck_pivot: scene::NECK_PIVOT,
                camera_offset: scene::CAMERA_OFFSET,
                stereo_baseline_m: STEREO_BASELINE_M,
            },
        }
    }

    /// The arm with its mount and gripper, limited to the real UR5's ±2π.
    pub fn ur5(&self) -> Ur5 {
        Ur5 {
            base: self.arm_base(),
            tool: Isometry3::translation(0.0, 0.0, self.arm.tool_length),
            limits: JointLimits::UR5,
        }
    }

    /// World → arm base (DH frame 0).
    pub fn arm_base(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.arm.base_position)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.arm.base_yaw),
        )
    }

    /// World pose of an eye's optical frame (x right, y down, z forward; OpenCV) at neck pose
    /// `neck`. The neck base frame is aligned with the world.
    pub fn camera_pose(&self, neck: &NeckPose, eye: Eye) -> Isometry3<f64> {
        let position = Vector3::from(self.head.neck_pivot)
            + head_rotation(neck.yaw, neck.pitch) * self.eye_offset(eye);
        let rotation =
            UnitQuaternion::from_rotation_matrix(&neck_camera_rotation(neck.yaw, neck.pitch));
        Isometry3::from_parts(Translation3::from(position), rotation)
    }

    /// An eye's optical centre in the head frame (after yaw and pitch; x forward, y left, z up):
    /// the camera's midpoint, then half the baseline to the eye's side.
    pub fn eye_offset(&self, eye: Eye) -> Vector3<f64> {
        let c = self.head.camera_offset;
        Vector3::new(
            c[0],
            c[1] + eye.side() * self.head.stereo_baseline_m / 2.0,
            c[2],
        )
    }

    /// The neck base frame in the world: at the pivot, axes aligned with the world.
    pub fn neck_base(&self) -> Isometry3<f64> {
        Isometry3::translation(
            self.head.neck_pivot[0],
            self.head.neck_pivot[1],
            self.head.neck_pivot[2],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_reads_back_from_toml_and_refuses_unknown_keys() {
        let text = r#"
            [arm]
            base_position = [0.2, -0.5, 0.95]
            base_yaw = 3.0
            tool_length = 0.16
            [head]
            neck_pivot = [0.0, 0.0, 1.3]
            camera_offset = [0.05, 0.0, 0.07]
            stereo_baseline_m = 0.12
        "#;
        let model: RobotModel = toml::from_str(text).expect("parses");
        assert_eq!(model.arm.tool_length, 0.16);
        assert_eq!(model.head.stereo_baseline_m, 0.12);
        let bad = text.replace("tool_length", "tool_lenght");
        assert!(toml::from_str::<RobotModel>(&bad).is_err());
    }

    #[test]
    fn the_eyes_sit_one_baseline_apart_and_follow_the_model() {
        let neck = NeckPose::new(0.4, 0.3);
        let mut model = RobotModel::desk();
        let l = model.camera_pose(&neck, Eye::Left).translation.vector;
        let r = model.camera_pose(&neck, Eye::Right).translation.vector;
        assert!(((l - r).norm() - STEREO_BASELINE_M).abs() < 1e-12);
        model.head.neck_pivot[2] += 0.1;
        let l2 = model.camera_pose(&neck, Eye::Left).translation.vector;
        assert!((l2 - l - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-12);
        // The arm moves with its mount.
        let q = scene::HOME_Q;
        let a = RobotModel::desk().ur5().fk_world(&q).translation.vector;
        model.arm.base_position[0] += 0.05;
        let b = model.ur5().fk_world(&q).translation.vector;
        assert!((b - a - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-12);
    }
}
