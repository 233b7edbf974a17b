//! The pure conversions between OpenXR's conventions and kubi's (no runtime needed).
//!
//! OpenXR (every space, the view space included): x right, y up, z backward (−z is forward).
//! kubi operator world and head: x forward, y left, z up. kubi eye optical: x right, y down,
//! z forward. So `kubi = C · openxr` with `C` = rows `(0 0 −1; −1 0 0; 0 1 0)` (a rotation,
//! det +1), and an OpenXR view's axes become optical axes through `D = diag(1, −1, −1)`. The
//! operator world is OpenXR's `LOCAL` space (origin at the head when the session started,
//! gravity-aligned).
//!
//! Must not: call the runtime or the GPU, or hold state: every function is a pure conversion of
//! the `openxr` crate's plain data types.

use kubi_protocol::messages::HeadPose;
use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use openxr as xr;

use crate::projection::{EyeDisplay, EyeRay};
use crate::tracking::TrackingError;

/// `C`: OpenXR coordinates → kubi world/head coordinates.
pub fn kubi_from_openxr() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, -1.0, //
        -1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0,
    ))
}

/// `D`: kubi eye optical axes → OpenXR view axes (its own inverse).
fn view_from_optical() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)))
}

fn rotation(pose: &xr::Posef) -> Result<UnitQuaternion<f64>, TrackingError> {
    let o = pose.orientation;
    let q = Quaternion::new(
        f64::from(o.w),
        f64::from(o.x),
        f64::from(o.y),
        f64::from(o.z),
    );
    if !q.coords.iter().all(|c| c.is_finite()) || q.norm() < 1e-6 {
        return Err(TrackingError::NonFinite);
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

fn position(pose: &xr::Posef) -> Result<Vector3<f64>, TrackingError> {
    let p = pose.position;
    let v = Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
    if v.iter().all(|c| c.is_finite()) {
        Ok(v)
    } else {
        Err(TrackingError::NonFinite)
    }
}

/// The OpenXR `VIEW` space's pose in `LOCAL` → kubi's head pose in the operator world.
pub fn head_pose_from_openxr(pose: &xr::Posef) -> Result<HeadPose, TrackingError> {
    let c = UnitQuaternion::from_rotation_matrix(&kubi_from_openxr());
    let q = c * rotation(pose)? * c.inverse();
    let p = kubi_from_openxr() * position(pose)?;
    Ok(HeadPose {
        orientation: [q.w, q.i, q.j, q.k],
        position: [p.x, p.y, p.z],
    })
}

/// One located OpenXR view (an eye, in `LOCAL`) → that eye's optical frame → operator world,
/// as [`crate::projection::eye_pose`] gives it.
pub fn eye_from_openxr_view(pose: &xr::Posef) -> Result<Isometry3<f64>, TrackingError> {
    let c = kubi_from_openxr();
    let r = c * rotation(pose)?.to_rotation_matrix() * view_from_optical();
    Ok(Isometry3::from_parts(
        Translation3::from(c * position(pose)?),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The inverse of [`eye_from_openxr_view`]: the pose to submit in a projection layer for an
/// image rendered from `eye`.
pub fn openxr_pose_from_eye(eye: &Isometry3<f64>) -> xr::Posef {
    let c = kubi_from_openxr();
    let r = c.inverse() * eye.rotation.to_rotation_matrix() * view_from_optical();
    let q = UnitQuaternion::from_rotation_matrix(&r);
    let p = c.inverse() * eye.translation.vector;
    xr::Posef {
        orientation: xr::Quaternionf {
            x: q.i as f32,
            y: q.j as f32,
            z: q.k as f32,
            w: q.w as f32,
        },
        position: xr::Vector3f {
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
        },
    }
}

/// An OpenXR field of view (radians; left and down negative) on a `width`×`height` image.
pub fn display_from_fov(width: u32, height: u32, fov: &xr::Fovf) -> EyeDisplay {
    EyeDisplay::from_fov_angles(
        width,
        height,
        f64::from(fov.angle_left),
        f64::from(fov.angle_right),
        f64::from(fov.angle_up),
        f64::from(fov.angle_down),
    )
}

/// The gaze pose of `XR_EXT_eye_gaze_interaction`, located in the `VIEW` space → the gaze
/// direction in kubi's head frame (the pose's −z axis; its origin is not used).
pub fn gaze_ray_from_openxr(gaze_in_view: &xr::Posef) -> Result<EyeRay, TrackingError> {
    let dir = rotation(gaze_in_view)? * Vector3::new(0.0, 0.0, -1.0);
    Ok(EyeRay {
        direction_head: kubi_from_openxr() * dir,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::{EyeRig, Side, eye_pose};
    use kubi_protocol::rotation::base_from_optical;
    use nalgebra::Point3;

    fn posef(q: UnitQuaternion<f64>, p: [f64; 3]) -> xr::Posef {
        xr::Posef {
            orientation: xr::Quaternionf {
                x: q.i as f32,
                y: q.j as f32,
                z: q.k as f32,
                w: q.w as f32,
            },
            position: xr::Vector3f {
                x: p[0] as f32,
                y: p[1] as f32,
                z: p[2] as f32,
            },
        }
    }

    fn quat(h: &HeadPose) -> UnitQuaternion<f64> {
        let [w, x, y, z] = h.orientation;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
    }

    #[test]
    fn axes_map_as_documented() {
        let c = kubi_from_openxr();
        // OpenXR −z (forward) → kubi +x; OpenXR +x (right) → kubi −y; OpenXR +y (up) → kubi +z.
        assert!((c * Vector3::new(0.0, 0.0, -1.0) - Vector3::x()).norm() < 1e-12);
        assert!((c * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((c * Vector3::y() - Vector3::z()).norm() < 1e-12);
        assert!((c.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn identity_head_is_kubis_rest_pose() {
        let h = head_pose_from_openxr(&xr::Posef::IDENTITY).unwrap();
        assert!(quat(&h).angle_to(&UnitQuaternion::identity()) < 1e-6);
        assert_eq!(h.position, [0.0; 3]);
    }

    #[test]
    fn head_yaw_pitch_and_position_convert() {
        // Turning left in OpenXR is +rotation about its +y (up); in kubi, +yaw about +z (up).
        let yaw = 0.4;
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
        let h = head_pose_from_openxr(&posef(q, [0.1, 0.2, -0.3])).unwrap();
        let fwd = quat(&h) * Vector3::x();
        assert!(
            (fwd - Vector3::new(yaw.cos(), yaw.sin(), 0.0)).norm() < 1e-6,
            "{fwd}"
        );
        // 0.1 m right, 0.2 m up, 0.3 m forward.
        let p = Vector3::from(h.position);
        assert!((p - Vector3::new(0.3, -0.1, 0.2)).norm() < 1e-6, "{p}");
        // Looking up in OpenXR: +rotation about its +x (right) → kubi forward gains +z; in
        // kubi that is a negative rotation about +y (pitch down is +y), as neck_for_head reads.
        let up = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
        let h = head_pose_from_openxr(&posef(up, [0.0; 3])).unwrap();
        let fwd = quat(&h) * Vector3::x();
        assert!(
            (fwd - Vector3::new(0.3f64.cos(), 0.0, 0.3f64.sin())).norm() < 1e-6,
            "{fwd}"
        );
    }

    #[test]
    fn eye_views_match_kubis_eye_pose() {
        // A runtime eye pose built from a kubi head pose (as the runtime would report it)
        // converts back to exactly kubi's eye optical frame.
        let head_q = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.5);
        let head = HeadPose {
            orientation: [head_q.w, head_q.i, head_q.j, head_q.k],
            position: [0.02, -0.01, 0.03],
        };
        let rig = EyeRig::default();
        for side in Side::BOTH {
            let kubi_eye = eye_pose(&head, &rig, side);
            let xr_pose = openxr_pose_from_eye(&kubi_eye);
            let back = eye_from_openxr_view(&xr_pose).unwrap();
            assert!(back.rotation.angle_to(&kubi_eye.rotation) < 1e-6);
            assert!((back.translation.vector - kubi_eye.translation.vector).norm() < 1e-6);
        }
        // Identity OpenXR view = kubi's base_from_optical at the origin.
        let e = eye_from_openxr_view(&xr::Posef::IDENTITY).unwrap();
        assert!(
            (e.rotation.to_rotation_matrix().matrix() - base_from_optical().matrix()).norm() < 1e-9
        );
        // Left eye: the runtime reports it at −x (ipd/2 to the left) → kubi +y.
        let left =
            eye_from_openxr_view(&posef(UnitQuaternion::identity(), [-0.0315, 0.0, 0.0])).unwrap();
        assert!((left.translation.vector - Vector3::new(0.0, 0.0315, 0.0)).norm() < 1e-6);
    }

    #[test]
    fn fov_edges_project_to_image_edges_through_the_converted_eye() {
        // Asymmetric frustum, as a Vive Pro Eye's runtime reports (radians).
        let fov = xr::Fovf {
            angle_left: -0.90,
            angle_right: 0.75,
            angle_up: 0.85,
            angle_down: -0.95,
        };
        let d = display_from_fov(1440, 1600, &fov);
        let q = UnitQuaternion::from_euler_angles(0.05, 0.3, -0.2);
        let pose = posef(q, [0.03, 1.2, -0.1]);
        let eye = eye_from_openxr_view(&pose).unwrap();
        // A point on the left edge (OpenXR view coordinates: x = tan(left)·d, y 0, z −d) …
        let to_kubi = |v: Vector3<f64>| {
            let xr_local = q * v + Vector3::new(0.03, 1.2, -0.1);
            Point3::from(kubi_from_openxr() * xr_local)
        };
        let dist = 2.0;
        let left = to_kubi(Vector3::new(
            f64::from(fov.angle_left).tan() * dist,
            0.0,
            -dist,
        ));
        let px = d.project(&eye, &left).unwrap();
        assert!(px.x.abs() < 1e-3, "{px}");
        let top_right = to_kubi(Vector3::new(
            f64::from(fov.angle_right).tan() * dist,
            f64::from(fov.angle_up).tan() * dist,
            -dist,
        ));
        let px = d.project(&eye, &top_right).unwrap();
        assert!((px.x - 1440.0).abs() < 1e-3 && px.y.abs() < 1e-3, "{px}");
        let bottom = to_kubi(Vector3::new(
            0.0,
            f64::from(fov.angle_down).tan() * dist,
            -dist,
        ));
        let px = d.project(&eye, &bottom).unwrap();
        assert!((px.y - 1600.0).abs() < 1e-3, "{px}");
    }

    #[test]
    fn gaze_pose_becomes_a_head_frame_ray() {
        let straight = gaze_ray_from_openxr(&xr::Posef::IDENTITY).unwrap();
        assert!((straight.direction_head - Vector3::x()).norm() < 1e-6);
        // Looking 0.2 rad to the right and 0.1 rad up.
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -0.2)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.1);
        let r = gaze_ray_from_openxr(&posef(q, [0.0; 3]))
            .unwrap()
            .direction_head;
        assert!(r.y < 0.0 && r.z > 0.0 && r.x > 0.9, "{r}");
        assert!((r.z.atan2(r.x.hypot(r.y)) - 0.1).abs() < 1e-6);
        // The head-frame ray lands where the runtime's world ray lands.
        let head_q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5);
        let head = head_pose_from_openxr(&posef(head_q, [0.0; 3])).unwrap();
        let world_xr = head_q * (q * Vector3::new(0.0, 0.0, -1.0));
        let world_kubi = quat(&head) * r;
        assert!((world_kubi - kubi_from_openxr() * world_xr).norm() < 1e-6);
    }

    #[test]
    fn non_finite_poses_are_rejected() {
        let mut p = xr::Posef::IDENTITY;
        p.orientation.w = f32::NAN;
        assert!(head_pose_from_openxr(&p).is_err());
        let mut p = xr::Posef::IDENTITY;
        p.position.x = f32::INFINITY;
        assert!(eye_from_openxr_view(&p).is_err());
        let zero = xr::Posef {
            orientation: xr::Quaternionf {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 0.0,
            },
            position: xr::Vector3f::default(),
        };
        assert!(gaze_ray_from_openxr(&zero).is_err());
    }
}
