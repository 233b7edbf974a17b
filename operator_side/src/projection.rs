//! Decoupled projection: the geometry of the HMD view, as pure functions (no GPU).
//!
//! Each camera frame is drawn on a *virtual plane* posed as the camera was when it captured the
//! frame (Cash & Prescott 2019; the paper's §III-B), at distance `Z` (1 m) and exactly covering
//! the camera's field of view; the HMD renders the planes from the operator's *current* head
//! pose. When the head turns faster than the neck can follow, the image stays where it belongs
//! in the world instead of dragging with the head. The renderer ([`crate::render`]) draws what
//! these functions compute, and the eye tracker's gaze becomes image pixels by intersecting each
//! eye's ray with that eye's plane ([`gaze_on_plane`], the paper's 4-D gaze).
//!
//! Frames:
//! - **operator world** `W`: x forward, y left, z up, origin at the head's position when the
//!   tracker was calibrated. Its orientation is identified with the robot's neck base frame, so a
//!   head at yaw/pitch `(a, b)` looks where a neck at `(a, b)` points its camera.
//! - **head**: x forward, y left, z up; the eyes sit at `±ipd/2` along y.
//! - **eye / camera optical**: x right, y down, z forward (see [`kubi_protocol::rotation`]).
//!
//! Plane placement (a choice, documented in `docs/operator.md`): the plane's *orientation* is the
//! camera's at capture and fixed in the world; its *anchor* (the virtual camera centre) is where
//! that eye would be if the head had the capture orientation at its current position. The camera
//! cannot translate, so following head translation avoids a false parallax of a flat image; head
//! rotation moves the eyes on a small circle, and the resulting (real, small) parallax at 1 m is
//! part of the model and of its tests.
//!
//! Must not: touch the GPU, the link or a clock: pure functions of poses and intrinsics.

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::messages::{HeadPose, NeckPose};
use kubi_protocol::rotation::{base_from_optical, neck_camera_rotation};
use nalgebra::{
    Isometry3, Matrix4, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3, Vector4,
};

/// Which eye (left = +y in the head frame, the left camera's image).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// Lateral offset along the head's +y (left) axis for an eye separation `ipd`.
    pub fn lateral(self, ipd: f64) -> f64 {
        match self {
            Side::Left => ipd / 2.0,
            Side::Right => -ipd / 2.0,
        }
    }

    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }
}

/// How the camera images are placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ViewMode {
    /// The paper's decoupled projection: planes posed by the camera at capture.
    #[default]
    Decoupled,
    /// The conventional view: each image is glued to the display (the plane follows the head),
    /// so head motion the neck has not caught up with drags the image along. For comparison.
    HeadLocked,
}

/// One HMD eye's display: its pixel size and its projection (asymmetric frusta allowed, as
/// OpenXR reports them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeDisplay {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
}

impl EyeDisplay {
    /// From OpenXR-style field-of-view angles (radians; `left` and `down` negative).
    pub fn from_fov_angles(
        width: u32,
        height: u32,
        left: f64,
        right: f64,
        up: f64,
        down: f64,
    ) -> Self {
        let (w, h) = (f64::from(width), f64::from(height));
        let (tl, tr, tu, td) = (left.tan(), right.tan(), up.tan(), down.tan());
        let fx = w / (tr - tl);
        let fy = h / (tu - td);
        EyeDisplay {
            width,
            height,
            intrinsics: Intrinsics {
                fx,
                fy,
                cx: -tl * fx,
                cy: tu * fy,
            },
        }
    }

    /// The HTC Vive Pro Eye the paper used: 1440×1600 per eye. Its per-eye field of view is
    /// approximated as symmetric 100°×110° (the runtime reports the exact, slightly asymmetric
    /// frusta through OpenXR; this is for headless rendering and benchmarks).
    pub fn vive_pro_eye() -> Self {
        Self::vive_pro_eye_sized(1440, 1600)
    }

    /// The Vive Pro Eye's field of view on a display of another size (headless runs smaller than
    /// the real 1440×1600, e.g. on a CPU renderer).
    pub fn vive_pro_eye_sized(width: u32, height: u32) -> Self {
        let (h, v) = (50f64.to_radians(), 55f64.to_radians());
        Self::from_fov_angles(width, height, -h, h, v, -v)
    }

    /// A display that shows exactly what a camera of this size and model sees.
    pub fn like_camera(width: u32, height: u32, intrinsics: Intrinsics) -> Self {
        EyeDisplay {
            width,
            height,
            intrinsics,
        }
    }

    /// World point → display pixel for an eye at `eye` (eye optical frame → world). `None` when
    /// the point is behind the eye.
    pub fn project(&self, eye: &Isometry3<f64>, world: &Point3<f64>) -> Option<Point2<f64>> {
        self.intrinsics.project(&(eye.inverse() * world).coords)
    }

    /// The Vulkan/wgpu clip-space projection of this eye (x right, y up in NDC, depth 0..1 from
    /// `near` to `far`), applied to points in the eye's optical frame (x right, y down, z fwd).
    /// NDC `(-1, 1)` is the top-left corner of the top-left pixel, so pixel `(u, v)` of
    /// [`EyeDisplay::project`] is exactly where the rasteriser puts it.
    pub fn clip_from_eye(&self, near: f64, far: f64) -> Matrix4<f64> {
        let k = &self.intrinsics;
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        // ndc_x·z = (2/w)(fx·x + cx·z) − z ; ndc_y·z = z − (2/h)(fy·y + cy·z)
        // depth·z = far/(far−near)·(z − near)
        let a = far / (far - near);
        Matrix4::new(
            2.0 * k.fx / w,
            0.0,
            2.0 * k.cx / w - 1.0,
            0.0, //
            0.0,
            -2.0 * k.fy / h,
            1.0 - 2.0 * k.cy / h,
            0.0, //
            0.0,
            0.0,
            a,
            -a * near, //
            0.0,
            0.0,
            1.0,
            0.0,
        )
    }
}

/// The operator's eyes relative to the head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeRig {
    /// Interpupillary distance, metres.
    pub ipd: f64,
}

impl Default for EyeRig {
    fn default() -> Self {
        // The ZED Mini's baseline is 63 mm, and so is the median adult IPD.
        EyeRig { ipd: 0.063 }
    }
}

/// The head pose as an isometry (head frame → world). Non-unit quaternions are normalised.
pub fn head_isometry(head: &HeadPose) -> Isometry3<f64> {
    let [w, x, y, z] = head.orientation;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    Isometry3::from_parts(
        Translation3::new(head.position[0], head.position[1], head.position[2]),
        q,
    )
}

/// The head orientation that looks where a neck at `neck` points its camera.
pub fn head_orientation_for_neck(neck: &NeckPose) -> UnitQuaternion<f64> {
    kubi_protocol::rotation::head_rotation(neck.yaw, neck.pitch)
}

/// A head pose at `position` looking where a neck at `neck` looks.
pub fn head_pose_for_neck(neck: &NeckPose, position: [f64; 3]) -> HeadPose {
    let q = head_orientation_for_neck(neck);
    HeadPose {
        orientation: [q.w, q.i, q.j, q.k],
        position,
    }
}

/// The neck angles that point the camera where the head looks: the head's forward axis as
/// yaw/pitch (roll is ignored: the neck has no roll joint). Unclamped.
pub fn neck_for_head(head: &HeadPose) -> NeckPose {
    let fwd = head_isometry(head).rotation * Vector3::x();
    let (yaw, pitch) = kubi_protocol::rotation::neck_for_direction(&fwd).unwrap_or((0.0, 0.0));
    NeckPose::new(yaw, pitch)
}

/// An eye's optical frame in the world (eye optical → world).
pub fn eye_pose(head: &HeadPose, rig: &EyeRig, side: Side) -> Isometry3<f64> {
    let h = head_isometry(head);
    let offset = Vector3::new(0.0, side.lateral(rig.ipd), 0.0);
    Isometry3::from_parts(
        Translation3::from(h.translation.vector + h.rotation * offset),
        h.rotation * UnitQuaternion::from_rotation_matrix(&base_from_optical()),
    )
}

/// An image's size and camera model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageModel {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
}

impl ImageModel {
    pub fn of_frame(frame: &kubi_protocol::messages::StereoFrame) -> Self {
        ImageModel {
            width: frame.width,
            height: frame.height,
            intrinsics: frame.intrinsics,
        }
    }
}

/// A camera image placed in the operator's world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualPlane {
    /// The virtual camera: optical frame → world. The plane is its `z = distance` plane.
    pub camera: Isometry3<f64>,
    pub distance: f64,
    pub image: ImageModel,
}

impl VirtualPlane {
    /// The world point that shows image pixel `px` (continuous pixel coordinates, see
    /// [`kubi_protocol::camera`]).
    pub fn point_of_pixel(&self, px: &Point2<f64>) -> Point3<f64> {
        let ray = self.image.intrinsics.unproject(px) * self.distance;
        self.camera * Point3::from(ray)
    }

    /// The image's four corners in the world: top-left, top-right, bottom-left, bottom-right.
    pub fn corners(&self) -> [Point3<f64>; 4] {
        let (w, h) = (f64::from(self.image.width), f64::from(self.image.height));
        [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .map(|(u, v)| self.point_of_pixel(&Point2::new(u, v)))
    }

    /// Full width and height of the plane, metres (`2·Z·tan(fov/2)` for a centred camera).
    pub fn size_m(&self) -> (f64, f64) {
        let k = &self.image.intrinsics;
        (
            f64::from(self.image.width) / k.fx * self.distance,
            f64::from(self.image.height) / k.fy * self.distance,
        )
    }

    /// The affine map from texture coordinates `(s, t, 0, 1)` (0..1 across the image, t down) to
    /// world points, as a 4×4 matrix (the renderer's model matrix).
    pub fn world_from_texture(&self) -> Matrix4<f64> {
        let k = &self.image.intrinsics;
        let z = self.distance;
        let r = self.camera.rotation.to_rotation_matrix();
        let ds = r * Vector3::new(z * f64::from(self.image.width) / k.fx, 0.0, 0.0);
        let dt = r * Vector3::new(0.0, z * f64::from(self.image.height) / k.fy, 0.0);
        let o = self.camera * Point3::new(-z * k.cx / k.fx, -z * k.cy / k.fy, z);
        Matrix4::from_columns(&[
            ds.push(0.0),
            dt.push(0.0),
            Vector4::zeros(),
            Vector4::new(o.x, o.y, o.z, 1.0),
        ])
    }
}

/// The plane for one eye's image of a frame captured with the neck at `capture`, seen by a head
/// now at `head` (decoupled), or glued to the head (head-locked).
pub fn plane_for(
    mode: ViewMode,
    capture: &NeckPose,
    head: &HeadPose,
    rig: &EyeRig,
    side: Side,
    image: ImageModel,
    distance: f64,
) -> VirtualPlane {
    let camera = match mode {
        ViewMode::Decoupled => {
            let at_capture = head_pose_for_neck(capture, head.position);
            let eye = eye_pose(&at_capture, rig, side);
            Isometry3::from_parts(
                eye.translation,
                UnitQuaternion::from_rotation_matrix(&neck_camera_rotation(
                    capture.yaw,
                    capture.pitch,
                )),
            )
        }
        ViewMode::HeadLocked => eye_pose(head, rig, side),
    };
    VirtualPlane {
        camera,
        distance,
        image,
    }
}

/// Image pixel `px` of `plane` → display pixel for an eye at `eye`.
pub fn display_pixel(
    display: &EyeDisplay,
    eye: &Isometry3<f64>,
    plane: &VirtualPlane,
    px: &Point2<f64>,
) -> Option<Point2<f64>> {
    display.project(eye, &plane.point_of_pixel(px))
}

/// The clip-space matrix that maps texture coordinates `(s, t, 0, 1)` of `plane` to the
/// display's clip space for an eye at `eye` (computed in f64, handed to the GPU as f32).
pub fn clip_from_texture(
    display: &EyeDisplay,
    eye: &Isometry3<f64>,
    plane: &VirtualPlane,
    near: f64,
    far: f64,
) -> Matrix4<f64> {
    display.clip_from_eye(near, far) * eye.inverse().to_homogeneous() * plane.world_from_texture()
}

/// Where a gaze ray (origin and direction in the world) meets the plane, in the plane image's
/// pixels. `None` when the ray is parallel to the plane or points away from it. The pixel may lie
/// outside the image (the operator looked off it).
pub fn gaze_on_plane(
    plane: &VirtualPlane,
    origin: &Point3<f64>,
    direction: &Unit<Vector3<f64>>,
) -> Option<Point2<f64>> {
    // In the virtual camera's frame the plane is z = distance.
    let inv = plane.camera.inverse();
    let o = inv * origin;
    let d = inv * direction.into_inner();
    if d.z.abs() < 1e-12 {
        return None;
    }
    let t = (plane.distance - o.z) / d.z;
    if t <= 0.0 || !t.is_finite() {
        return None;
    }
    let p = o + d * t;
    plane.image.intrinsics.project(&p.coords)
}

/// One eye's gaze as the tracker reports it: a direction in the head frame (x forward, y left,
/// z up) from that eye.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeRay {
    pub direction_head: Vector3<f64>,
}

/// Both eyes' gaze → the world ray of `side`'s eye.
pub fn eye_ray_world(
    head: &HeadPose,
    rig: &EyeRig,
    side: Side,
    ray: &EyeRay,
) -> Option<(Point3<f64>, Unit<Vector3<f64>>)> {
    let h = head_isometry(head);
    let origin = h.translation.vector + h.rotation * Vector3::new(0.0, side.lateral(rig.ipd), 0.0);
    let dir = Unit::try_new(h.rotation * ray.direction_head, 1e-12)?;
    Some((Point3::from(origin), dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> ImageModel {
        ImageModel {
            width: 1280,
            height: 720,
            intrinsics: Intrinsics::zed_mini(1280, 720),
        }
    }

    fn close(a: &Point2<f64>, b: &Point2<f64>, tol: f64) -> bool {
        (a - b).norm() < tol
    }

    #[test]
    fn plane_is_the_papers_size() {
        let img = cam();
        let head = HeadPose::default();
        let p = plane_for(
            ViewMode::Decoupled,
            &NeckPose::new(0.0, 0.0),
            &head,
            &EyeRig::default(),
            Side::Left,
            img,
            1.0,
        );
        let (pw, ph) = p.size_m();
        assert!((pw - 2.0 * 54f64.to_radians().tan()).abs() < 1e-9, "{pw}");
        assert!((ph - 2.0 * 28.5f64.to_radians().tan()).abs() < 1e-9, "{ph}");
        // Its centre is 1 m straight ahead of the left eye.
        let c = p.point_of_pixel(&Point2::new(640.0, 360.0));
        assert!(
            (c.coords - Vector3::new(1.0, 0.0315, 0.0)).norm() < 1e-12,
            "{c}"
        );
    }

    #[test]
    fn head_at_capture_pose_sees_the_cameras_own_projection() {
        let img = cam();
        let rig = EyeRig::default();
        let neck = NeckPose::new(0.4, 0.7);
        let head = head_pose_for_neck(&neck, [0.01, -0.02, 0.03]);
        let display = EyeDisplay::like_camera(img.width, img.height, img.intrinsics);
        for side in Side::BOTH {
            let plane = plane_for(ViewMode::Decoupled, &neck, &head, &rig, side, img, 1.0);
            let eye = eye_pose(&head, &rig, side);
            for px in [
                Point2::new(0.5, 0.5),
                Point2::new(640.0, 360.0),
                Point2::new(1279.5, 3.25),
            ] {
                let got = display_pixel(&display, &eye, &plane, &px).unwrap();
                assert!(close(&got, &px, 1e-9), "{side:?} {px} -> {got}");
            }
        }
    }

    #[test]
    fn head_yaw_moves_the_image_world_stably() {
        // Pure rotation (ipd 0): the centre pixel moves right by fx·tan(δ) when the head turns
        // left by δ; with eyes off the axis, a small parallax remains.
        let img = cam();
        let display = EyeDisplay::vive_pro_eye();
        let neck = NeckPose::new(0.0, 0.0);
        let delta = 0.2;
        let turned = head_pose_for_neck(&NeckPose::new(delta, 0.0), [0.0; 3]);
        let rig0 = EyeRig { ipd: 0.0 };
        let plane = plane_for(
            ViewMode::Decoupled,
            &neck,
            &turned,
            &rig0,
            Side::Left,
            img,
            1.0,
        );
        let eye = eye_pose(&turned, &rig0, Side::Left);
        let got = display_pixel(&display, &eye, &plane, &Point2::new(640.0, 360.0)).unwrap();
        let expect_u = display.intrinsics.cx + display.intrinsics.fx * delta.tan();
        assert!(
            (got.x - expect_u).abs() < 1e-6,
            "u {} vs {}",
            got.x,
            expect_u
        );
        assert!((got.y - display.intrinsics.cy).abs() < 1e-6);
        // Head-locked: no movement at all.
        let locked = plane_for(
            ViewMode::HeadLocked,
            &neck,
            &turned,
            &rig0,
            Side::Left,
            img,
            1.0,
        );
        let got = display_pixel(
            &EyeDisplay::like_camera(img.width, img.height, img.intrinsics),
            &eye,
            &locked,
            &Point2::new(100.0, 200.0),
        )
        .unwrap();
        assert!(close(&got, &Point2::new(100.0, 200.0), 1e-9));
    }

    #[test]
    fn clip_matrix_agrees_with_projection() {
        let img = cam();
        let rig = EyeRig::default();
        let display = EyeDisplay::vive_pro_eye();
        let neck = NeckPose::new(-0.3, 0.6);
        let head = head_pose_for_neck(&NeckPose::new(-0.1, 0.4), [0.0, 0.02, 0.0]);
        let plane = plane_for(
            ViewMode::Decoupled,
            &neck,
            &head,
            &rig,
            Side::Right,
            img,
            1.0,
        );
        let eye = eye_pose(&head, &rig, Side::Right);
        let m = clip_from_texture(&display, &eye, &plane, 0.05, 100.0);
        for (s, t) in [(0.0, 0.0), (0.5, 0.5), (0.9, 0.1)] {
            let c = m * Vector4::new(s, t, 0.0, 1.0);
            let ndc = (c.x / c.w, c.y / c.w);
            let px = Point2::new((ndc.0 + 1.0) / 2.0 * 1440.0, (1.0 - ndc.1) / 2.0 * 1600.0);
            let want =
                display_pixel(&display, &eye, &plane, &Point2::new(s * 1280.0, t * 720.0)).unwrap();
            assert!(close(&px, &want, 1e-6), "{px} vs {want}");
            assert!((0.0..=1.0).contains(&(c.z / c.w)));
        }
    }

    #[test]
    fn fov_angles_round_trip() {
        let d = EyeDisplay::from_fov_angles(1000, 800, -0.8, 0.6, 0.7, -0.9);
        let k = d.intrinsics;
        // The left edge of the image is at angle −0.8, the top at +0.7 (up).
        assert!(((0.0 - k.cx) / k.fx - (-0.8f64).tan()).abs() < 1e-12);
        assert!(((1000.0 - k.cx) / k.fx - 0.6f64.tan()).abs() < 1e-12);
        assert!(((0.0 - k.cy) / k.fy + 0.7f64.tan()).abs() < 1e-12);
        assert!(((800.0 - k.cy) / k.fy + (-0.9f64).tan()).abs() < 1e-12);
    }

    #[test]
    fn gaze_ray_through_a_plane_point_gives_its_pixel() {
        let img = cam();
        let rig = EyeRig::default();
        let neck = NeckPose::new(0.5, 0.8);
        let head = head_pose_for_neck(&NeckPose::new(0.2, 0.6), [0.0, 0.0, 0.01]);
        for side in Side::BOTH {
            let plane = plane_for(ViewMode::Decoupled, &neck, &head, &rig, side, img, 1.0);
            let target = Point2::new(900.25, 133.5);
            let p = plane.point_of_pixel(&target);
            let eye = eye_pose(&head, &rig, side);
            let origin = Point3::from(eye.translation.vector);
            let dir_world = Unit::new_normalize(p - origin);
            let got = gaze_on_plane(&plane, &origin, &dir_world).unwrap();
            assert!(close(&got, &target, 1e-9), "{got} vs {target}");
            // The same through the head-frame ray.
            let h_iso = head_isometry(&head);
            let ray = EyeRay {
                direction_head: h_iso.rotation.inverse() * dir_world.into_inner(),
            };
            let (o2, d2) = eye_ray_world(&head, &rig, side, &ray).unwrap();
            let got2 = gaze_on_plane(&plane, &o2, &d2).unwrap();
            assert!(close(&got2, &target, 1e-9));
            // Looking backwards meets nothing.
            assert!(gaze_on_plane(&plane, &origin, &-dir_world).is_none());
        }
    }

    #[test]
    fn neck_for_head_inverts_head_for_neck() {
        let n = NeckPose::new(-0.9, 1.1);
        let back = neck_for_head(&head_pose_for_neck(&n, [0.0; 3]));
        assert!((back.yaw - n.yaw).abs() < 1e-12 && (back.pitch - n.pitch).abs() < 1e-12);
    }
}
