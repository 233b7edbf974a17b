//! Head and eye tracking: the sources the operator app reads every display frame, and what it
//! makes of them — the neck command from the head (clamped, rate-limited) and the 4-D gaze in
//! image pixels from the eyes' rays on the virtual planes.
//!
//! Backends: scripted ([`ScriptedHead`], [`FixationEyes`]; the scripted expert drives them in
//! simulation), mouse/keyboard in the desktop window (feature `window`), and OpenXR (feature
//! `openxr`, not run on hardware here — see `docs/operator.md`).
//!
//! Must not: render, touch the link, or let a neck command leave the neck's range or rate.

use kubi_protocol::geometry::clamp_neck;
use kubi_protocol::messages::{GazeSample, HeadPose, NeckPose};
use kubi_protocol::rand::SplitMix64;
use kubi_robot_model::{Eye, RobotModel};
use nalgebra::{Point2, Point3, Unit, UnitQuaternion, Vector3};

use crate::projection::{
    EyeRay, EyeRig, ImageModel, Side, VirtualPlane, eye_ray_world, gaze_on_plane, head_isometry,
    head_pose_for_neck, neck_for_head,
};

/// Why a tracker has no sample.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackingError {
    #[error("tracker not available: {0}")]
    Unavailable(String),
    #[error("tracker returned a non-finite value")]
    NonFinite,
    #[error("tracking lost")]
    Lost,
}

/// One head pose reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadSample {
    pub pose: HeadPose,
    /// When the tracker measured it (the operator host's clock, ns since the Unix epoch).
    pub stamp_ns: u64,
}

/// A head tracker (the HMD's pose, the mouse in the window, a script).
pub trait HeadTracker: Send {
    /// The head pose at (or as close as the tracker can get to) `now_ns`.
    fn head(&mut self, now_ns: u64) -> Result<HeadSample, TrackingError>;
}

/// One eye tracker reading: each eye's gaze direction in the head frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeSample {
    pub rays: [EyeRay; 2],
    /// The tracker's own validity (blinks, lost pupils).
    pub valid: bool,
    pub stamp_ns: u64,
}

/// What the operator is looking at this frame: the frame on display and its planes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisplayedFrame {
    /// Envelope `seq` of the StereoFrame.
    pub seq: u64,
    /// The neck pose at its capture.
    pub neck: NeckPose,
    pub image: ImageModel,
    /// Each eye's plane (left, right) as drawn this display frame.
    pub planes: [VirtualPlane; 2],
}

/// An eye tracker. `view` is what is on display; a hardware tracker ignores it, a scripted
/// operator uses it to look at things as they appear.
pub trait EyeTracker: Send {
    fn eyes(
        &mut self,
        now_ns: u64,
        head: &HeadSample,
        view: Option<&DisplayedFrame>,
    ) -> Result<EyeSample, TrackingError>;
}

/// The paper's 4-D gaze: where each eye's ray meets that eye's plane, in the frame's pixels.
/// Pixels off the image are kept (the operator looked off it); a ray that meets no plane makes
/// the sample invalid.
pub fn gaze_sample(
    head: &HeadSample,
    eyes: &EyeSample,
    view: &DisplayedFrame,
    rig: &EyeRig,
) -> GazeSample {
    let px = Side::BOTH.map(|side| {
        let (o, d) = eye_ray_world(&head.pose, rig, side, &eyes.rays[side.index()])?;
        gaze_on_plane(&view.planes[side.index()], &o, &d)
    });
    let f = |p: Option<Point2<f64>>| p.map_or([-1.0, -1.0], |p| [p.x as f32, p.y as f32]);
    GazeSample {
        frame_seq: view.seq,
        left_px: f(px[0]),
        right_px: f(px[1]),
        valid: eyes.valid && px.iter().all(Option::is_some),
        head: head.pose,
    }
}

/// Head pose → neck command: the head's forward direction as yaw/pitch, clamped to the neck's
/// range, its change limited to `max_rate` rad/s per axis (the safety layer limits again on the
/// robot; this keeps the command itself smooth when the tracker jumps).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NeckCommander {
    pub max_rate: f64,
    last: Option<(NeckPose, u64)>,
}

impl NeckCommander {
    pub fn new(max_rate: f64) -> Self {
        NeckCommander {
            max_rate,
            last: None,
        }
    }

    /// The neck target for the head at `head.stamp_ns`.
    pub fn command(&mut self, head: &HeadSample) -> NeckPose {
        let want = neck_for_head(&head.pose);
        let (yaw, pitch) = clamp_neck(want.yaw, want.pitch);
        let target = match self.last {
            Some((last, t)) => {
                let dt = head.stamp_ns.saturating_sub(t) as f64 / 1e9;
                let step = self.max_rate * dt;
                NeckPose::new(
                    last.yaw + (yaw - last.yaw).clamp(-step, step),
                    last.pitch + (pitch - last.pitch).clamp(-step, step),
                )
            }
            None => NeckPose::new(yaw, pitch),
        };
        self.last = Some((target, head.stamp_ns));
        target
    }
}

impl Default for NeckCommander {
    /// 3 rad/s: faster than a person turns their head in a task, slower than a tracker glitch.
    fn default() -> Self {
        Self::new(3.0)
    }
}

/// A scripted head: yaw/pitch keyframes `(t_s, yaw, pitch)` from a start time, smoothstep between
/// them, holding the last. Used for tests and the head-to-photon benchmark.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedHead {
    start_ns: u64,
    keys: Vec<(f64, NeckPose)>,
}

impl ScriptedHead {
    /// Keyframes must be non-empty, finite and in time order.
    pub fn new(start_ns: u64, keys: Vec<(f64, NeckPose)>) -> Result<Self, TrackingError> {
        if keys.is_empty()
            || keys
                .iter()
                .any(|(t, n)| !(t.is_finite() && n.yaw.is_finite() && n.pitch.is_finite()))
        {
            return Err(TrackingError::NonFinite);
        }
        if keys.windows(2).any(|w| w[1].0 < w[0].0) {
            return Err(TrackingError::Unavailable(
                "keyframes out of time order".into(),
            ));
        }
        Ok(ScriptedHead { start_ns, keys })
    }

    /// The pose `t` seconds after the start.
    pub fn at(&self, t: f64) -> NeckPose {
        let Some(next) = self.keys.iter().position(|(kt, _)| *kt > t) else {
            return self.keys[self.keys.len() - 1].1;
        };
        if next == 0 {
            return self.keys[0].1;
        }
        let ((t0, a), (t1, b)) = (self.keys[next - 1], self.keys[next]);
        let s = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        let s = s * s * (3.0 - 2.0 * s);
        NeckPose::new(
            a.yaw + (b.yaw - a.yaw) * s,
            a.pitch + (b.pitch - a.pitch) * s,
        )
    }
}

impl HeadTracker for ScriptedHead {
    fn head(&mut self, now_ns: u64) -> Result<HeadSample, TrackingError> {
        let t = now_ns.saturating_sub(self.start_ns) as f64 / 1e9;
        Ok(HeadSample {
            pose: head_pose_for_neck(&self.at(t), [0.0; 3]),
            stamp_ns: now_ns,
        })
    }
}

/// Eye-tracker error model: angular noise (1σ per axis) growing with the gaze's eccentricity
/// from the display centre (the paper's §V: gaze measurement degrades at the periphery).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeNoise {
    /// At the centre, radians (the Vive Pro Eye's specified accuracy is 0.5–1.1°).
    pub sigma_rad: f64,
    /// Added per radian of eccentricity.
    pub per_rad: f64,
}

impl Default for GazeNoise {
    fn default() -> Self {
        GazeNoise {
            sigma_rad: 0.5f64.to_radians(),
            per_rad: 0.05,
        }
    }
}

impl GazeNoise {
    pub const NONE: GazeNoise = GazeNoise {
        sigma_rad: 0.0,
        per_rad: 0.0,
    };
}

/// Eyes that fixate a point of the robot's world *as it appears on the display*: for each eye,
/// the point where the camera's ray to the target meets that eye's plane, plus tracker noise.
/// The scripted expert moves the target (apple, then plate).
#[derive(Debug, Clone)]
pub struct FixationEyes {
    /// The target in the robot's world frame; `None` looks straight ahead.
    pub target: Option<Vector3<f64>>,
    /// The robot's body: each camera's pose in the robot's world for a neck pose.
    model: RobotModel,
    pub noise: GazeNoise,
    rig: EyeRig,
    rng: SplitMix64,
}

impl FixationEyes {
    pub fn new(model: RobotModel, rig: EyeRig, noise: GazeNoise, seed: u64) -> Self {
        FixationEyes {
            target: None,
            model,
            noise,
            rig,
            rng: SplitMix64::new(seed),
        }
    }

    /// Where the target appears in `side`'s image of `view` (no noise), if in front of the camera.
    pub fn target_pixel(&self, view: &DisplayedFrame, side: Side) -> Option<Point2<f64>> {
        let target = self.target?;
        let eye = match side {
            Side::Left => Eye::Left,
            Side::Right => Eye::Right,
        };
        let cam = self.model.camera_pose(&view.neck, eye);
        view.image
            .intrinsics
            .project(&(cam.inverse() * Point3::from(target)).coords)
    }

    fn ray(&mut self, head: &HeadSample, view: Option<&DisplayedFrame>, side: Side) -> EyeRay {
        let h = head_isometry(&head.pose);
        let straight = Vector3::x();
        let dir_head = match view.and_then(|v| Some((v, self.target_pixel(v, side)?))) {
            Some((v, px)) => {
                let p = v.planes[side.index()].point_of_pixel(&px);
                let eye = h.translation.vector
                    + h.rotation * Vector3::new(0.0, side.lateral(self.rig.ipd), 0.0);
                h.rotation.inverse() * (p.coords - eye)
            }
            None => straight,
        };
        let dir = Unit::new_normalize(dir_head);
        // Eccentricity from the display centre (head forward), then a small random rotation.
        let ecc = dir.angle(&Vector3::x_axis());
        let sigma = self.noise.sigma_rad + self.noise.per_rad * ecc;
        let (a, b) = (sigma * self.rng.normal(), sigma * self.rng.normal());
        let noisy = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b)
            * dir.into_inner();
        EyeRay {
            direction_head: noisy,
        }
    }
}

impl EyeTracker for FixationEyes {
    fn eyes(
        &mut self,
        now_ns: u64,
        head: &HeadSample,
        view: Option<&DisplayedFrame>,
    ) -> Result<EyeSample, TrackingError> {
        let rays = Side::BOTH.map(|side| self.ray(head, view, side));
        Ok(EyeSample {
            rays,
            valid: view.is_some() && self.target.is_some(),
            stamp_ns: now_ns,
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::projection::{ViewMode, plane_for};
    use kubi_protocol::camera::Intrinsics;
    use kubi_robot_model::scene;

    /// A displayed 1280×720 frame captured at `neck`, its planes drawn for `head`.
    pub(crate) fn view(neck: NeckPose, head: &HeadPose) -> DisplayedFrame {
        let image = ImageModel {
            width: 1280,
            height: 720,
            intrinsics: Intrinsics::zed_mini(1280, 720),
        };
        let rig = EyeRig::default();
        DisplayedFrame {
            seq: 7,
            neck,
            image,
            planes: Side::BOTH
                .map(|s| plane_for(ViewMode::Decoupled, &neck, head, &rig, s, image, 1.0)),
        }
    }

    #[test]
    fn noiseless_fixation_gives_the_cameras_projection_of_the_target() {
        // The whole chain: target → its image on the plane → eye ray → ray ∩ plane → pixel.
        let neck = scene::NECK_REST;
        let head = HeadSample {
            pose: head_pose_for_neck(&NeckPose::new(0.2, 0.5), [0.0; 3]),
            stamp_ns: 1,
        };
        let v = view(neck, &head.pose);
        let mut eyes = FixationEyes::new(RobotModel::desk(), EyeRig::default(), GazeNoise::NONE, 1);
        eyes.target = Some(scene::GRID[20].apple_centre());
        let s = eyes.eyes(1, &head, Some(&v)).unwrap();
        let g = gaze_sample(&head, &s, &v, &EyeRig::default());
        assert!(g.valid);
        assert_eq!(g.frame_seq, 7);
        for side in Side::BOTH {
            let want = eyes.target_pixel(&v, side).unwrap();
            let got = if side == Side::Left {
                g.left_px
            } else {
                g.right_px
            };
            assert!(
                (f64::from(got[0]) - want.x).abs() < 1e-3
                    && (f64::from(got[1]) - want.y).abs() < 1e-3,
                "{side:?}: {got:?} vs {want}"
            );
        }
        // Stereo: the left image sees the target further right than the right image does.
        assert!(g.left_px[0] > g.right_px[0]);
    }

    #[test]
    fn gaze_noise_grows_with_eccentricity() {
        let neck = NeckPose::new(0.0, 0.6);
        let head = HeadSample {
            pose: head_pose_for_neck(&neck, [0.0; 3]),
            stamp_ns: 1,
        };
        let v = view(neck, &head.pose);
        let mut eyes = FixationEyes::new(
            RobotModel::desk(),
            EyeRig::default(),
            GazeNoise::default(),
            3,
        );
        let cam = RobotModel::desk().camera_pose(&neck, Eye::Left);
        let spread = |eyes: &mut FixationEyes, t: Vector3<f64>| {
            eyes.target = Some(t);
            let truth = eyes.target_pixel(&v, Side::Left).unwrap();
            let n = 400;
            (0..n)
                .map(|_| {
                    let s = eyes.eyes(1, &head, Some(&v)).unwrap();
                    let g = gaze_sample(&head, &s, &v, &EyeRig::default());
                    (Point2::new(f64::from(g.left_px[0]), f64::from(g.left_px[1])) - truth).norm()
                })
                .sum::<f64>()
                / f64::from(n)
        };
        let centre = cam.translation.vector + cam.rotation * Vector3::z();
        let edge = cam.translation.vector + cam.rotation * Vector3::new(1.0, 0.4, 1.0);
        let (c, p) = (spread(&mut eyes, centre), spread(&mut eyes, edge));
        assert!(c > 1.0 && c < 15.0, "centre error {c} px");
        assert!(p > 1.5 * c, "centre error {c} px, periphery {p} px");
    }

    #[test]
    fn neck_command_is_clamped_and_rate_limited() {
        let mut n = NeckCommander::new(2.0);
        let head = |yaw: f64, pitch: f64, t_ms: u64| HeadSample {
            pose: head_pose_for_neck(&NeckPose::new(yaw, pitch), [0.0; 3]),
            stamp_ns: t_ms * 1_000_000,
        };
        let first = n.command(&head(2.0, -0.5, 0));
        assert!(
            (first.yaw - 1.2).abs() < 1e-9 && first.pitch.abs() < 1e-9,
            "{first:?}"
        );
        // A jump back to 0 yaw: at most 2 rad/s × 0.1 s per step.
        let next = n.command(&head(0.0, 0.0, 100));
        assert!((next.yaw - 1.0).abs() < 1e-9, "{next:?}");
        let later = n.command(&head(0.0, 0.0, 1100));
        assert!(later.yaw.abs() < 1e-9);
    }

    #[test]
    fn scripted_head_interpolates_and_holds() {
        let h = ScriptedHead::new(
            0,
            vec![
                (0.0, NeckPose::new(0.0, 0.5)),
                (1.0, NeckPose::new(0.4, 0.5)),
            ],
        )
        .unwrap();
        assert_eq!(h.at(-1.0), NeckPose::new(0.0, 0.5));
        assert!((h.at(0.5).yaw - 0.2).abs() < 1e-12);
        assert_eq!(h.at(3.0), NeckPose::new(0.4, 0.5));
        assert!(ScriptedHead::new(0, vec![]).is_err());
        assert!(
            ScriptedHead::new(
                0,
                vec![
                    (1.0, NeckPose::new(0.0, 0.0)),
                    (0.0, NeckPose::new(0.0, 0.0))
                ]
            )
            .is_err()
        );
        assert!(ScriptedHead::new(0, vec![(0.0, NeckPose::new(f64::NAN, 0.0))]).is_err());
    }
}
