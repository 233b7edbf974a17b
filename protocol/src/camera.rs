//! Pinhole camera model: intrinsics from a field of view, projection, and the size of the
//! decoupled-projection virtual plane.
//!
//! Pixel convention: `u` right, `v` down, the top-left pixel's centre at (0.5, 0.5), so the
//! principal point of an ideal camera is `(width/2, height/2)` and a point on the optical axis
//! lands exactly in the middle of the image.
//!
//! Note: 108°×57° at 1280×720 is *not* square-pixel (`fx ≈ 465.0`, `fy ≈ 663.0`). The model keeps
//! `fx` and `fy` separate so it reproduces the paper's numbers exactly.

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use crate::validate::{ValidationError, finite};

/// Pinhole intrinsics in pixels (no distortion: frames are rectified before they are sent).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Intrinsics of an ideal camera of `width`×`height` pixels with the given full horizontal
    /// and vertical fields of view (radians).
    pub fn from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> Self {
        let (w, h) = (f64::from(width), f64::from(height));
        Intrinsics {
            fx: (w / 2.0) / (hfov / 2.0).tan(),
            fy: (h / 2.0) / (vfov / 2.0).tan(),
            cx: w / 2.0,
            cy: h / 2.0,
        }
    }

    /// The paper's ZED Mini at `width`×`height` (108°×57°).
    pub fn zed_mini(width: u32, height: u32) -> Self {
        Self::from_fov(
            width,
            height,
            crate::geometry::CAMERA_HFOV_DEG.to_radians(),
            crate::geometry::CAMERA_VFOV_DEG.to_radians(),
        )
    }

    /// Full horizontal field of view (radians) for an image `width` pixels wide.
    pub fn hfov(&self, width: u32) -> f64 {
        2.0 * (f64::from(width) / 2.0 / self.fx).atan()
    }

    /// Full vertical field of view (radians) for an image `height` pixels high.
    pub fn vfov(&self, height: u32) -> f64 {
        2.0 * (f64::from(height) / 2.0 / self.fy).atan()
    }

    /// Project a point in the camera optical frame to pixels; `None` behind or on the camera plane.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// The ray through pixel `(u, v)` in the optical frame, scaled so that `z = 1`.
    pub fn unproject(&self, px: &Point2<f64>) -> Vector3<f64> {
        Vector3::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy, 1.0)
    }

    /// Scale to another resolution of the same camera (e.g. 1280×720 → 224×224 resize).
    pub fn scaled(&self, sx: f64, sy: f64) -> Self {
        Intrinsics {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: self.cx * sx,
            cy: self.cy * sy,
        }
    }

    /// Finite, positive focal lengths.
    pub fn validate(&self) -> Result<(), ValidationError> {
        finite("intrinsics", &[self.fx, self.fy, self.cx, self.cy])?;
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(ValidationError::Inconsistent(format!(
                "focal lengths must be positive (fx {}, fy {})",
                self.fx, self.fy
            )));
        }
        Ok(())
    }
}

/// Full width and height (metres) of the virtual plane at distance `z` that covers the given
/// fields of view exactly: `2·z·tan(hfov/2)` × `2·z·tan(vfov/2)`.
///
/// (The paper writes `Z·tan(108°/2) × Z·tan(57°/2)`; that is the half-extent. The full plane is
/// twice that, which is what subtends 108°×57° from the eye.)
pub fn virtual_plane_size(z: f64, hfov: f64, vfov: f64) -> (f64, f64) {
    (2.0 * z * (hfov / 2.0).tan(), 2.0 * z * (vfov / 2.0).tan())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zed_mini_known_values() {
        let k = Intrinsics::zed_mini(1280, 720);
        // 640 / tan(54°) and 360 / tan(28.5°)
        assert!((k.fx - 464.987_217_9).abs() < 1e-6, "fx {}", k.fx);
        assert!((k.fy - 663.037_519_0).abs() < 1e-6, "fy {}", k.fy);
        assert_eq!((k.cx, k.cy), (640.0, 360.0));
        assert!((k.hfov(1280).to_degrees() - 108.0).abs() < 1e-9);
        assert!((k.vfov(720).to_degrees() - 57.0).abs() < 1e-9);
    }

    #[test]
    fn fov_edges_project_to_image_edges() {
        let k = Intrinsics::zed_mini(1280, 720);
        let right = Vector3::new(54f64.to_radians().tan(), 0.0, 1.0);
        let bottom = Vector3::new(0.0, 28.5f64.to_radians().tan(), 1.0);
        assert!((k.project(&right).unwrap().x - 1280.0).abs() < 1e-9);
        assert!((k.project(&bottom).unwrap().y - 720.0).abs() < 1e-9);
        assert!(k.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn unproject_inverts_project() {
        let k = Intrinsics::zed_mini(1280, 720);
        let px = Point2::new(100.25, 700.5);
        let ray = k.unproject(&px);
        let back = k.project(&(ray * 3.0)).unwrap();
        assert!((back - px).norm() < 1e-9);
    }

    #[test]
    fn plane_size_known_values() {
        let (w, h) = virtual_plane_size(1.0, 108f64.to_radians(), 57f64.to_radians());
        assert!((w - 2.752_763_8).abs() < 1e-6, "w {w}");
        assert!((h - 1.085_911_4).abs() < 1e-6, "h {h}");
    }
}
