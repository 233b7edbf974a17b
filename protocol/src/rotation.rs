//! Rotations as the models see them: the continuous 6-D representation (Zhou et al. 2019), the
//! paper's 10-D end-effector pose, and the neck's yaw/pitch → camera orientation.
//!
//! Layouts (fixed by the model contract, see `docs/protocol.md`):
//! - **6-D rotation**: the first two *columns* of the rotation matrix, `[r00, r10, r20, r01, r11, r21]`.
//! - **10-D pose**: `[x, y, z, r00, r10, r20, r01, r11, r21, gripper]`, position in metres in the
//!   world frame (`geometry`'s world / robot base, not the UR5's own DH base, which the robot
//!   model places in it), gripper 0 (open) … 1 (closed).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Why a 6-D vector is not a rotation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RotationError {
    #[error("6-D rotation has a non-finite component")]
    NonFinite,
    #[error("6-D rotation is degenerate (a column is ~zero or the two are ~parallel)")]
    Degenerate,
}

const DEGENERATE_EPS: f64 = 1e-9;

/// The first two columns of `r`, `[r00, r10, r20, r01, r11, r21]`.
pub fn rotation_to_6d(r: &Rotation3<f64>) -> [f64; 6] {
    let m = r.matrix();
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    ]
}

/// The rotation nearest a 6-D vector by Gram–Schmidt (Zhou et al. 2019, Eq. 16): normalise the
/// first column, remove its component from the second and normalise, third = first × second.
/// Any non-degenerate 6-D vector maps to a proper rotation, so network outputs need no
/// constraint.
pub fn rotation_from_6d(v: &[f64; 6]) -> Result<Rotation3<f64>, RotationError> {
    if v.iter().any(|x| !x.is_finite()) {
        return Err(RotationError::NonFinite);
    }
    let a1 = Vector3::new(v[0], v[1], v[2]);
    let a2 = Vector3::new(v[3], v[4], v[5]);
    let n1 = a1.norm();
    if n1 < DEGENERATE_EPS {
        return Err(RotationError::Degenerate);
    }
    let b1 = a1 / n1;
    let u2 = a2 - b1 * b1.dot(&a2);
    let n2 = u2.norm();
    if n2 < DEGENERATE_EPS * a2.norm().max(1.0) {
        return Err(RotationError::Degenerate);
    }
    let b2 = u2 / n2;
    let b3 = b1.cross(&b2);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        b1, b2, b3,
    ])))
}

/// End-effector pose plus gripper, the paper's 10-D arm state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose10 {
    pub position: Vector3<f64>,
    pub rotation: Rotation3<f64>,
    pub gripper: f64,
}

impl Pose10 {
    pub fn from_isometry(pose: &Isometry3<f64>, gripper: f64) -> Self {
        Pose10 {
            position: pose.translation.vector,
            rotation: pose.rotation.to_rotation_matrix(),
            gripper,
        }
    }

    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.position),
            UnitQuaternion::from_rotation_matrix(&self.rotation),
        )
    }

    /// `[x, y, z, 6-D rotation, gripper]`.
    pub fn to_array(&self) -> [f64; 10] {
        let r = rotation_to_6d(&self.rotation);
        [
            self.position.x,
            self.position.y,
            self.position.z,
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            r[5],
            self.gripper,
        ]
    }

    /// Inverse of [`Pose10::to_array`]; the rotation part is orthonormalised (so raw network
    /// outputs are accepted), the position and gripper are taken as they are.
    pub fn from_array(a: &[f64; 10]) -> Result<Self, RotationError> {
        if a.iter().any(|x| !x.is_finite()) {
            return Err(RotationError::NonFinite);
        }
        let rotation = rotation_from_6d(&[a[3], a[4], a[5], a[6], a[7], a[8]])?;
        Ok(Pose10 {
            position: Vector3::new(a[0], a[1], a[2]),
            rotation,
            gripper: a[9],
        })
    }
}

/// Orientation of the head (x forward, y left, z up) in the neck base frame for a neck at `yaw`
/// (about +z, positive left) and `pitch` (about the yawed +y, positive down): `Rz(yaw) · Ry(pitch)`.
/// The operator's head orientation that looks where that neck looks is the same rotation.
pub fn head_rotation(yaw: f64, pitch: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
}

/// Orientation of the camera's optical frame (x right, y down, z forward) in the neck base frame
/// (x forward, y left, z up) for a neck at `yaw` (about +z, positive left) and `pitch` (about the
/// yawed +y, positive down): `Rz(yaw) · Ry(pitch) · R_base_optical`.
pub fn neck_camera_rotation(yaw: f64, pitch: f64) -> Rotation3<f64> {
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), pitch);
    rz * ry * base_from_optical()
}

/// The fixed rotation from the optical frame to a forward-looking body frame: optical z → body x,
/// optical x → body −y, optical y → body −z.
pub fn base_from_optical() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ))
}

/// The neck angles (unclamped) that point the optical axis along `direction` (neck base frame).
/// Returns `None` for a zero vector.
pub fn neck_for_direction(direction: &Vector3<f64>) -> Option<(f64, f64)> {
    let horizontal = direction.x.hypot(direction.y);
    if horizontal == 0.0 && direction.z == 0.0 {
        return None;
    }
    Some((
        direction.y.atan2(direction.x),
        (-direction.z).atan2(horizontal),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn six_d_of_identity_is_two_unit_columns() {
        assert_eq!(
            rotation_to_6d(&Rotation3::identity()),
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        );
    }

    #[test]
    fn six_d_gram_schmidt_known_value() {
        // Columns (2,0,0) and (1,3,0): b1 = x, b2 = y, b3 = z.
        let r = rotation_from_6d(&[2.0, 0.0, 0.0, 1.0, 3.0, 0.0]).unwrap();
        assert!((r.matrix() - Matrix3::identity()).norm() < 1e-12);
        // 90° about z: first column (0,1,0), second (−1,0,0).
        let r = rotation_from_6d(&[0.0, 1.0, 0.0, -1.0, 0.0, 0.0]).unwrap();
        let expect = Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        assert!((r.matrix() - expect.matrix()).norm() < 1e-12);
    }

    #[test]
    fn six_d_rejects_degenerate_and_nan() {
        assert_eq!(rotation_from_6d(&[0.0; 6]), Err(RotationError::Degenerate));
        assert_eq!(
            rotation_from_6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]),
            Err(RotationError::Degenerate)
        );
        assert_eq!(
            rotation_from_6d(&[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]),
            Err(RotationError::NonFinite)
        );
    }

    #[test]
    fn neck_rest_looks_forward() {
        let r = neck_camera_rotation(0.0, 0.0);
        assert!(close(&(r * Vector3::z()), &Vector3::x()));
        assert!(close(&(r * Vector3::x()), &-Vector3::y()));
        assert!(close(&(r * Vector3::y()), &-Vector3::z()));
    }

    #[test]
    fn neck_yaw_left_and_pitch_down() {
        let r = neck_camera_rotation(std::f64::consts::FRAC_PI_2, 0.0);
        assert!(close(&(r * Vector3::z()), &Vector3::y()));
        let r = neck_camera_rotation(0.0, 0.5);
        assert!(close(
            &(r * Vector3::z()),
            &Vector3::new(0.5f64.cos(), 0.0, -0.5f64.sin())
        ));
        // Pitch does not roll the image: optical x stays horizontal.
        let r = neck_camera_rotation(0.7, 1.1);
        assert!((r * Vector3::x()).z.abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn six_d_round_trip(ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0, angle in -3.1f64..3.1) {
            let axis = Vector3::new(ax, ay, az);
            prop_assume!(axis.norm() > 1e-3);
            let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
            let back = rotation_from_6d(&rotation_to_6d(&r)).unwrap();
            prop_assert!((back.matrix() - r.matrix()).norm() < 1e-9);
        }

        #[test]
        fn six_d_output_is_always_a_rotation(v in proptest::array::uniform6(-10.0f64..10.0)) {
            if let Ok(r) = rotation_from_6d(&v) {
                let m = r.matrix();
                prop_assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-9);
                prop_assert!((m.determinant() - 1.0).abs() < 1e-9);
            }
        }

        #[test]
        fn pose10_round_trip(x in -1.0f64..1.0, y in -1.0f64..1.0, z in 0.0f64..1.0,
                             roll in -3.0f64..3.0, pitch in -1.5f64..1.5, yaw in -3.0f64..3.0, g in 0.0f64..1.0) {
            let iso = Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw));
            let p = Pose10::from_isometry(&iso, g);
            let back = Pose10::from_array(&p.to_array()).unwrap();
            prop_assert!((back.position - p.position).norm() < 1e-12);
            prop_assert!((back.rotation.matrix() - p.rotation.matrix()).norm() < 1e-9);
            prop_assert_eq!(back.gripper, g);
            prop_assert!((back.isometry().translation.vector - iso.translation.vector).norm() < 1e-12);
        }

        #[test]
        fn neck_for_direction_inverts_neck_rotation(yaw in -1.2f64..1.2, pitch in 0.0f64..1.2) {
            let axis = neck_camera_rotation(yaw, pitch) * Vector3::z();
            let (y2, p2) = neck_for_direction(&axis).unwrap();
            prop_assert!((y2 - yaw).abs() < 1e-9 && (p2 - pitch).abs() < 1e-9);
        }
    }
}
