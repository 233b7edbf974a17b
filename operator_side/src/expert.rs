//! The scripted expert operator for the simulated robot.
//!
//! It sees the apple's true position (the sim's ground truth, handed in each step) and behaves
//! like a person at the teaching system:
//! - **head**: turns towards what it attends to (the apple, then the plate) with a human-like lag
//!   (a first-order response, time constant `head_lag_s`), and the neck command follows the head
//!   clamped to the neck's range; in *no-neck* mode the neck stays at its rest pose.
//! - **eyes**: fixate the attended object; the eye tracker's error grows with eccentricity from
//!   the view's centre (the paper's §V: gaze measurement degrades at the periphery).
//! - **arm**: through the UR5 inverse kinematics (as a leader arm would produce joint angles):
//!   reach above the apple, descend, grasp, lift, carry over the plate, lower, release, retreat.
//!
//! Everything it produces is a message a human operator's tools would send ([`TeleopCommand`],
//! [`GazeSample`], [`HeadPose`]); the runner publishes them over the link.

use kubi_protocol::camera::Intrinsics;
use kubi_protocol::geometry::clamp_neck;
use kubi_protocol::messages::{GazeSample, HeadPose, NeckPose, TeleopCommand};
use kubi_protocol::rotation::neck_for_direction;
use kubi_robot::kinematics::Ur5;
use kubi_robot::scene::{self, Eye};
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};

/// Whether the operator's head drives the robot's neck.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NeckMode {
    /// The neck follows the head (the paper's proposed setting).
    Active,
    /// The neck stays at its rest pose (the paper's no-neck baseline).
    Fixed,
}

/// How the expert behaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertConfig {
    pub neck: NeckMode,
    /// Head response time constant, seconds.
    pub head_lag_s: f64,
    /// Gaze noise (px, 1σ) at the image centre, and its growth per px of eccentricity.
    pub gaze_sigma_px: f64,
    pub gaze_sigma_per_px: f64,
    /// Seconds per phase scale (1.0 = the default pace).
    pub pace: f64,
    pub seed: u64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            neck: NeckMode::Active,
            head_lag_s: 0.3,
            gaze_sigma_px: 1.0,
            gaze_sigma_per_px: 0.02,
            pace: 1.0,
            seed: 1,
        }
    }
}

/// Where the expert is in the task.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Look,
    Reach,
    Descend,
    Grasp,
    Lift,
    Carry,
    Lower,
    Release,
    Retreat,
    Done,
}

impl Phase {
    fn next(self) -> Phase {
        use Phase::*;
        match self {
            Look => Reach,
            Reach => Descend,
            Descend => Grasp,
            Grasp => Lift,
            Lift => Carry,
            Carry => Lower,
            Lower => Release,
            Release => Retreat,
            Retreat | Done => Done,
        }
    }

    /// Nominal duration, seconds.
    fn duration(self) -> f64 {
        use Phase::*;
        match self {
            Look => 0.8,
            Reach => 2.0,
            Descend => 1.2,
            Grasp => 0.8,
            Lift => 1.0,
            Carry => 2.2,
            Lower => 1.0,
            Release => 0.6,
            Retreat => 1.0,
            Done => 0.0,
        }
    }
}

/// What the expert sends this step.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertOutput {
    pub command: TeleopCommand,
    pub head: HeadPose,
    /// Gaze in the images of the frame `frame_seq` (see [`Expert::step`]).
    pub gaze: GazeSample,
    pub phase: Phase,
}

/// Errors of the expert.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    #[error("no inverse kinematics solution on the way to {0:?}: {1}")]
    Ik(Vector3<f64>, String),
}

/// A small deterministic generator (SplitMix64 → Box–Muller), so runs repeat from a seed.
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The scripted expert.
#[derive(Debug, Clone)]
pub struct Expert {
    cfg: ExpertConfig,
    ur5: Ur5,
    plate: Vector3<f64>,
    rng: Rng,
    phase: Phase,
    t_in_phase: f64,
    /// TCP at the start of the phase, and the joints last commanded.
    from: Vector3<f64>,
    q: [f64; 6],
    gripper: f64,
    /// The operator's head orientation as neck-like yaw/pitch.
    head: NeckPose,
    /// The apple as first seen (the expert plans on it, as a person would).
    apple: Option<Vector3<f64>>,
}

impl Expert {
    /// Start at the robot's current joints `q`.
    pub fn new(cfg: ExpertConfig, ur5: Ur5, q: [f64; 6]) -> Self {
        let from = ur5.fk_world(&q).translation.vector;
        Expert {
            cfg,
            ur5,
            plate: Vector3::new(
                scene::PLATE_CENTRE[0],
                scene::PLATE_CENTRE[1],
                scene::DESK_TOP_Z + scene::PLATE_THICKNESS,
            ),
            rng: Rng(cfg.seed),
            phase: Phase::Look,
            t_in_phase: 0.0,
            from,
            q,
            gripper: 0.0,
            head: scene::NECK_REST,
            apple: None,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    fn tcp_goal(&self, phase: Phase, apple: Vector3<f64>) -> (Vector3<f64>, f64) {
        let up = Vector3::new(0.0, 0.0, 0.15);
        let place = self.plate + Vector3::new(0.0, 0.0, scene::APPLE_RADIUS + 0.01);
        match phase {
            Phase::Look => (self.from, 0.0),
            Phase::Reach => (apple + up, 0.0),
            Phase::Descend => (apple, 0.0),
            Phase::Grasp => (apple, 1.0),
            Phase::Lift => (apple + up, 1.0),
            Phase::Carry => (place + up, 1.0),
            Phase::Lower => (place, 1.0),
            Phase::Release => (place, 0.0),
            Phase::Retreat | Phase::Done => (place + up, 0.0),
        }
    }

    /// One step of `dt` seconds. `apple` is the true apple position, `frame_neck` the neck pose at
    /// capture of the latest frame the operator sees (sequence `frame_seq`), and `intrinsics` its
    /// camera model.
    pub fn step(
        &mut self,
        dt: f64,
        apple: Vector3<f64>,
        frame_neck: NeckPose,
        frame_seq: u64,
        intrinsics: &Intrinsics,
    ) -> Result<ExpertOutput, ExpertError> {
        let apple_plan = *self.apple.get_or_insert(apple);
        let duration = self.phase.duration() * self.cfg.pace;
        if self.t_in_phase >= duration && self.phase != Phase::Done {
            self.from = self.tcp_goal(self.phase, apple_plan).0;
            self.phase = self.phase.next();
            self.t_in_phase = 0.0;
        }
        self.t_in_phase += dt;
        let duration = (self.phase.duration() * self.cfg.pace).max(1e-6);
        let s = smoothstep((self.t_in_phase / duration).min(1.0));
        let (goal, grip) = self.tcp_goal(self.phase, apple_plan);
        let tcp = self.from + (goal - self.from) * s;
        let pose = Isometry3::from_parts(Translation3::from(tcp), scene::grasp_rotation());
        self.q = self
            .ur5
            .ik_world(&pose, &self.q)
            .map_err(|e| ExpertError::Ik(tcp, e.to_string()))?;
        self.gripper = grip;

        // Attention: the apple until it is on its way, then the plate.
        let attended = match self.phase {
            Phase::Carry | Phase::Lower | Phase::Release | Phase::Retreat | Phase::Done => {
                self.plate
            }
            _ => apple,
        };
        let pivot = Vector3::from(scene::NECK_PIVOT);
        let (yaw, pitch) = neck_for_direction(&(attended - pivot)).unwrap_or((0.0, 0.0));
        let alpha = 1.0 - (-dt / self.cfg.head_lag_s.max(1e-3)).exp();
        self.head.yaw += alpha * (yaw - self.head.yaw);
        self.head.pitch += alpha * (pitch - self.head.pitch);
        let neck = match self.cfg.neck {
            NeckMode::Active => {
                let (y, p) = clamp_neck(self.head.yaw, self.head.pitch);
                Some(NeckPose::new(y, p))
            }
            NeckMode::Fixed => Some(scene::NECK_REST),
        };
        let head_q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.head.yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.head.pitch);
        let head = HeadPose {
            orientation: [head_q.w, head_q.i, head_q.j, head_q.k],
            position: [0.0; 3],
        };
        let left = self.gaze_px(&attended, frame_neck, Eye::Left, intrinsics);
        let right = self.gaze_px(&attended, frame_neck, Eye::Right, intrinsics);
        let valid = left.is_some() && right.is_some();
        let f = |p: Option<Point2<f64>>| p.map_or([-1.0, -1.0], |p| [p.x as f32, p.y as f32]);
        Ok(ExpertOutput {
            command: TeleopCommand {
                arm_joints: Some(self.q),
                gripper: Some(self.gripper),
                neck,
            },
            head,
            gaze: GazeSample {
                frame_seq,
                left_px: f(left),
                right_px: f(right),
                valid,
                head,
            },
            phase: self.phase,
        })
    }

    /// Where a fixating eye's ray meets the eye's virtual plane, in pixels of that eye's image,
    /// plus eye-tracker noise growing with eccentricity. `None` if the target is behind the view.
    fn gaze_px(
        &mut self,
        target: &Vector3<f64>,
        neck: NeckPose,
        eye: Eye,
        k: &Intrinsics,
    ) -> Option<Point2<f64>> {
        let cam = scene::camera_pose(&neck, eye);
        let p = k.project(&(cam.inverse() * nalgebra::Point3::from(*target)).coords)?;
        let ecc = ((p.x - k.cx).powi(2) + (p.y - k.cy).powi(2)).sqrt();
        // Noise is specified at the paper's 1280-px-wide image; scale to this one.
        let scale = k.cx * 2.0 / 1280.0;
        let sigma = (self.cfg.gaze_sigma_px * scale) + self.cfg.gaze_sigma_per_px * ecc;
        Some(Point2::new(
            p.x + sigma * self.rng.normal(),
            p.y + sigma * self.rng.normal(),
        ))
    }
}

fn smoothstep(s: f64) -> f64 {
    s * s * (3.0 - 2.0 * s)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn run(neck: NeckMode) -> (Vec<ExpertOutput>, Expert) {
        let ur5 = scene::arm();
        let mut e = Expert::new(
            ExpertConfig {
                neck,
                ..Default::default()
            },
            ur5,
            scene::HOME_Q,
        );
        let apple = scene::GRID[0].apple_centre();
        let k = scene::intrinsics();
        let mut out = Vec::new();
        for i in 0..1000 {
            let o = e.step(0.02, apple, scene::NECK_REST, i, &k).unwrap();
            out.push(o);
            if e.phase() == Phase::Done {
                break;
            }
        }
        (out, e)
    }

    #[test]
    fn goes_through_every_phase_and_ends_over_the_plate() {
        let (out, e) = run(NeckMode::Active);
        assert_eq!(e.phase(), Phase::Done);
        let tcp = scene::arm().fk_world(out.last().unwrap().command.arm_joints.as_ref().unwrap());
        let d = tcp.translation.vector.xy()
            - Vector3::new(scene::PLATE_CENTRE[0], scene::PLATE_CENTRE[1], 0.0).xy();
        assert!(d.norm() < 0.01, "ends {d:?} from the plate");
        // Gripper closed while carrying, open at the end.
        assert!(
            out.iter()
                .any(|o| o.phase == Phase::Carry && o.command.gripper == Some(1.0))
        );
        assert_eq!(out.last().unwrap().command.gripper, Some(0.0));
    }

    #[test]
    fn head_lags_and_the_neck_follows_it_within_limits() {
        let (out, _) = run(NeckMode::Active);
        // GRID[0] is out of view at rest (nearest row, left): the head turns towards it.
        let first = out[0].command.neck.unwrap();
        let later = out[40].command.neck.unwrap();
        assert!(
            (later.yaw - scene::NECK_REST.yaw).abs() > (first.yaw - scene::NECK_REST.yaw).abs()
        );
        for o in &out {
            let n = o.command.neck.unwrap();
            assert!(n.yaw.abs() <= 1.2 && (0.0..=1.2).contains(&n.pitch));
        }
        let (fixed, _) = run(NeckMode::Fixed);
        assert!(
            fixed
                .iter()
                .all(|o| o.command.neck == Some(scene::NECK_REST))
        );
    }

    #[test]
    fn gaze_noise_grows_with_eccentricity() {
        let k = scene::intrinsics();
        let ur5 = scene::arm();
        let mut e = Expert::new(ExpertConfig::default(), ur5, scene::HOME_Q);
        let centre = {
            let cam = scene::camera_pose(&scene::NECK_REST, Eye::Left);
            cam.translation.vector + cam.rotation * Vector3::z()
        };
        let cam = scene::camera_pose(&scene::NECK_REST, Eye::Left);
        let edge = cam.translation.vector + cam.rotation * Vector3::new(1.2, 0.4, 1.0);
        let spread = |e: &mut Expert, t: Vector3<f64>| {
            let truth = k
                .project(&(cam.inverse() * nalgebra::Point3::from(t)).coords)
                .unwrap();
            let errs: Vec<f64> = (0..400)
                .map(|_| (e.gaze_px(&t, scene::NECK_REST, Eye::Left, &k).unwrap() - truth).norm())
                .collect();
            errs.iter().sum::<f64>() / errs.len() as f64
        };
        let c = spread(&mut e, centre);
        let p = spread(&mut e, edge);
        assert!(p > 5.0 * c, "centre error {c} px, periphery {p} px");
    }
}
