//! The scripted expert operator for the simulated robot.
//!
//! It sees the apple's true position (the sim's ground truth, handed in each step) and behaves
//! like a person at the teaching system:
//! - **head**: turns towards what it attends to (the apple, then the plate) with a human-like lag
//!   (a first-order response, time constant `head_lag_s`), and the neck command follows the head
//!   clamped to the neck's range; in *no-neck* mode the neck stays at its rest pose.
//! - **search**: while the camera has not yet shown any of the apple (it starts beyond the view),
//!   the head looks for it as a person would who cannot know where it is: down at a steady
//!   `search_rad_s` to the neck's lowest pitch, then sideways; the arm waits. Only once part of
//!   the apple is in an eye's image does it turn to it. The expert *knows* where the apple is,
//!   so without this it turned straight to an apple it could not see, and a learned neck, shown
//!   the same empty image with labels pointing wherever that episode's apple was, could not
//!   learn which way to turn (issue #12, session 8: it turned the wrong way). With the search,
//!   an empty view has one answer: look down.
//! - **eyes**: fixate the attended object as it appears on the display; the eye tracker's error
//!   grows with eccentricity from the view's centre (the paper's §V: gaze measurement degrades at
//!   the periphery) — see [`crate::tracking::FixationEyes`].
//! - **arm**: through the UR5 inverse kinematics (as a leader arm would produce joint angles):
//!   reach above the apple, descend, grasp, lift, carry over the plate, lower, release, retreat.
//! - **imperfection, on request** ([`Perturbation`]): a smooth random offset on the tool's
//!   target (low-passed noise) that a person's hand would have, faded out where
//!   precision matters (into the grasp, and into the lowering and release). The
//!   expert's next targets pull back to its plan, so the demonstrations hold recoveries from
//!   states a little off the plan — the states a learned policy drifts into (the idea of DART,
//!   Laskey et al. 2017, with the noise in the recorded command: in expectation over the noise
//!   the label still leads back to the plan within `tau_s`).
//!
//! It drives the same sources a human drives ([`ScriptedOperator`]: a head tracker, an eye
//! tracker and a leader arm), and the operator app turns them into messages exactly as it does
//! for a person: the neck command comes from the head pose, the gaze from the eye rays on the
//! virtual planes.
//!
//! Must not: exist outside simulation (it reads the sim's ground truth), publish anything itself
//! (the app does), or use geometry other than the [`RobotModel`] it is given.

use std::sync::{Arc, Mutex};

use kubi_protocol::geometry::{NECK_PITCH_MAX, NECK_YAW_LIMIT, clamp_neck};
use kubi_protocol::messages::{HeadPose, NeckPose};
use kubi_protocol::rand::SplitMix64;
use kubi_protocol::rotation::{head_rotation, neck_for_direction};
use kubi_robot_model::kinematics::{IkError, Ur5};
use kubi_robot_model::scene;
use kubi_robot_model::{Eye, RobotModel};
use nalgebra::{Isometry3, Translation3, Vector3};

use crate::leader::{LeaderArm, LeaderError, LeaderSample};
use crate::projection::{EyeRig, head_pose_for_neck};
use crate::tracking::{
    DisplayedFrame, EyeSample, EyeTracker, FixationEyes, GazeNoise, HeadSample, HeadTracker,
    TrackingError,
};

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
    /// Eye-tracker noise model.
    pub gaze_noise: GazeNoise,
    /// Seconds per phase scale (1.0 = the default pace).
    pub pace: f64,
    /// The hand's imperfection (none by default).
    pub perturb: Perturbation,
    /// How fast the head searches (rad/s) for an apple it has not yet seen, in
    /// [`NeckMode::Active`] (see the module docs); 0: no search, the head turns straight to the
    /// apple wherever it is (the privileged expert of sessions 1–8). In [`NeckMode::Fixed`] the
    /// neck cannot search, and the expert acts on the apple it knows (a no-neck data set leaves
    /// out the episodes whose apple the camera never shows, the paper's rule).
    pub search_rad_s: f64,
    /// The operator's reaction time (s): how long after the first camera frame is on display
    /// the scripted operator ([`ScriptedOperator`]) starts to move. Until a frame is shown and
    /// for this long after, head and arm stay at the robot's rest pose, as a person's would
    /// (no one acts before seeing). [`Expert`] itself starts at once; only the teleoperation
    /// driver waits.
    pub reaction_s: f64,
    pub seed: u64,
}

/// The default search speed: about as fast as the expert's head turns to a seen apple in its
/// first 0.3 s (≈0.5–1 rad/s), slow enough that the frames of the search show the apple's
/// first sliver before the head overshoots it.
pub const SEARCH_RAD_S: f64 = 0.6;

/// The default reaction time of the scripted operator (s): a person's simple visual reaction
/// time is 0.2–0.3 s. Before session 12 there was none, and the scripted operator started
/// before the camera's first frame reached the display (0.16–1.42 s, median 0.5 s, after its
/// first command in `out/exp9`): no recorded frame showed the robot at its rest pose, the
/// state every evaluation starts from (issue #12, docs/experiment.md "Session 12").
pub const REACTION_S: f64 = 0.25;

/// A smooth random offset on the tool's target: per axis, white noise through two first-order
/// low-passes of time constant `tau_s`, with stationary standard deviation `sigma_m`. Zero
/// `sigma_m`: none.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Perturbation {
    pub sigma_m: f64,
    pub tau_s: f64,
    /// The same kind of offset (rad, per axis) on where the head points: the head wanders
    /// around what it attends to while the eyes keep fixating it, so the demonstrations hold
    /// the attended object off the image centre and the neck turning back to it.
    pub head_rad: f64,
}

impl Perturbation {
    pub const NONE: Perturbation = Perturbation {
        sigma_m: 0.0,
        tau_s: 0.0,
        head_rad: 0.0,
    };

    /// How much of the offset applies in `phase` at progress `s` (0..1), continuous across
    /// phase changes: full while looking and reaching, fading out over the descent, none while
    /// grasping, fading in over the lift and out over the carry, none from the lowering on.
    fn gain(phase: Phase, s: f64) -> f64 {
        let s = s.clamp(0.0, 1.0);
        match phase {
            Phase::Look | Phase::Reach => 1.0,
            Phase::Descend | Phase::Carry => 1.0 - s,
            Phase::Lift => s,
            Phase::Grasp | Phase::Lower | Phase::Release | Phase::Retreat | Phase::Done => 0.0,
        }
    }
}

impl Default for ExpertConfig {
    fn default() -> Self {
        ExpertConfig {
            neck: NeckMode::Active,
            head_lag_s: 0.3,
            gaze_noise: GazeNoise::default(),
            pace: 1.0,
            perturb: Perturbation::NONE,
            search_rad_s: SEARCH_RAD_S,
            reaction_s: REACTION_S,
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

/// What the expert does this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertOutput {
    /// Where the operator's head points (the operator app derives the neck command from it).
    pub head: HeadPose,
    /// The neck target the expert wants: the head clamped to the neck's range, or the rest pose
    /// in no-neck mode.
    pub neck: NeckPose,
    /// What the eyes fixate (robot world frame).
    pub fixation: Vector3<f64>,
    /// The leader arm: UR5 joint targets and gripper (0 open … 1 closed).
    pub arm_joints: [f64; 6],
    pub gripper: f64,
    pub phase: Phase,
}

/// Errors of the expert.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpertError {
    #[error("no inverse kinematics solution on the way to {0:?}: {1}")]
    Ik(Vector3<f64>, #[source] IkError),
}

/// The scripted expert.
#[derive(Debug, Clone)]
pub struct Expert {
    cfg: ExpertConfig,
    model: RobotModel,
    ur5: Ur5,
    plate: Vector3<f64>,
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
    /// Whether the camera has shown any of the apple yet (always, where the expert does not
    /// search); until then the head searches and the arm waits.
    found: bool,
    /// The sideways sweep's direction (−1: to the right, first), once the head is down.
    sweep: f64,
    /// The hand's current offset from the plan (see [`Perturbation`]), and its noise source.
    offset: [f64; 3],
    drift: [f64; 3],
    /// The head's offset (yaw, pitch) and its first stage.
    head_offset: [f64; 2],
    head_drift: [f64; 2],
    rng: SplitMix64,
}

impl Expert {
    /// Start at the robot's current joints `q`, planning with the robot's body `model`.
    pub fn new(cfg: ExpertConfig, model: &RobotModel, q: [f64; 6]) -> Self {
        let ur5 = model.ur5();
        let from = ur5.fk_world(&q).translation.vector;
        Expert {
            cfg,
            model: *model,
            ur5,
            plate: Vector3::new(
                scene::PLATE_CENTRE[0],
                scene::PLATE_CENTRE[1],
                scene::DESK_TOP_Z + scene::PLATE_THICKNESS,
            ),
            phase: Phase::Look,
            t_in_phase: 0.0,
            from,
            q,
            gripper: 0.0,
            head: scene::NECK_REST,
            apple: None,
            found: cfg.neck == NeckMode::Fixed || cfg.search_rad_s <= 0.0,
            sweep: -1.0,
            offset: [0.0; 3],
            drift: [0.0; 3],
            head_offset: [0.0; 2],
            head_drift: [0.0; 2],
            rng: SplitMix64::new(cfg.seed ^ 0x0070_6572_7475_7262),
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether the apple has been seen (the search, if any, is over).
    pub fn found(&self) -> bool {
        self.found
    }

    /// Whether either eye's image at neck pose `neck` shows any of the apple centred at `apple`.
    pub fn sees(&self, neck: &NeckPose, apple: &Vector3<f64>) -> bool {
        let cams = Eye::BOTH.map(|eye| self.model.camera_pose(neck, eye));
        scene::apple_visibility_from(&cams, apple)
            .iter()
            .any(|&v| v != scene::Visibility::Outside)
    }

    /// One step of the search: down at `search_rad_s` to the lowest pitch, then sideways from
    /// limit to limit (right first). Returns where the eyes rest meanwhile: the point of the
    /// desk straight ahead of the head (or 1 m ahead, looking above the desk).
    fn search_step(&mut self, dt: f64) -> Vector3<f64> {
        let rate = self.cfg.search_rad_s;
        if self.head.pitch < NECK_PITCH_MAX {
            self.head.pitch = (self.head.pitch + rate * dt).min(NECK_PITCH_MAX);
        } else {
            self.head.yaw += self.sweep * rate * dt;
            if self.head.yaw.abs() >= NECK_YAW_LIMIT {
                self.head.yaw = self.head.yaw.clamp(-NECK_YAW_LIMIT, NECK_YAW_LIMIT);
                self.sweep = -self.sweep;
            }
        }
        let pivot = Vector3::from(self.model.head.neck_pivot);
        let forward = head_rotation(self.head.yaw, self.head.pitch) * Vector3::x();
        if forward.z < -1e-6 {
            let t = (scene::DESK_TOP_Z - pivot.z) / forward.z;
            pivot + forward * t.max(0.0)
        } else {
            pivot + forward
        }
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

    /// One step of `dt` seconds; `apple` is the true apple position.
    pub fn step(&mut self, dt: f64, apple: Vector3<f64>) -> Result<ExpertOutput, ExpertError> {
        if !self.found {
            let (y, p) = clamp_neck(self.head.yaw, self.head.pitch);
            self.found = self.sees(&NeckPose::new(y, p), &apple);
        }
        if !self.found {
            // Searching: the arm holds where it is, the clock of the task does not run.
            let fixation = self.search_step(dt);
            let (y, p) = clamp_neck(self.head.yaw, self.head.pitch);
            return Ok(ExpertOutput {
                head: head_pose_for_neck(&self.head, [0.0; 3]),
                neck: NeckPose::new(y, p),
                fixation,
                arm_joints: self.q,
                gripper: self.gripper,
                phase: self.phase,
            });
        }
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
        self.advance_offset(dt);
        let tcp = self.from
            + (goal - self.from) * s
            + Vector3::from(self.offset) * Perturbation::gain(self.phase, s);
        let pose = Isometry3::from_parts(Translation3::from(tcp), scene::grasp_rotation());
        self.q = self
            .ur5
            .ik_world(&pose, &self.q)
            .map_err(|e| ExpertError::Ik(tcp, e))?;
        self.gripper = grip;

        // Attention: the apple until it is on its way, then the plate.
        let attended = match self.phase {
            Phase::Carry | Phase::Lower | Phase::Release | Phase::Retreat | Phase::Done => {
                self.plate
            }
            _ => apple,
        };
        let pivot = Vector3::from(self.model.head.neck_pivot);
        let (yaw, pitch) = neck_for_direction(&(attended - pivot)).unwrap_or((0.0, 0.0));
        let (yaw, pitch) = (yaw + self.head_offset[0], pitch + self.head_offset[1]);
        let alpha = 1.0 - (-dt / self.cfg.head_lag_s.max(1e-3)).exp();
        self.head.yaw += alpha * (yaw - self.head.yaw);
        self.head.pitch += alpha * (pitch - self.head.pitch);
        let neck = match self.cfg.neck {
            NeckMode::Active => {
                let (y, p) = clamp_neck(self.head.yaw, self.head.pitch);
                NeckPose::new(y, p)
            }
            NeckMode::Fixed => scene::NECK_REST,
        };
        // In no-neck mode a person still turns their head; the operator app keeps the neck at
        // rest. The head here is the one the expert would have if it drove the neck, so the
        // decoupled view stays consistent with where the neck is.
        let head_neck = match self.cfg.neck {
            NeckMode::Active => self.head,
            NeckMode::Fixed => scene::NECK_REST,
        };
        Ok(ExpertOutput {
            head: head_pose_for_neck(&head_neck, [0.0; 3]),
            neck,
            fixation: attended,
            arm_joints: self.q,
            gripper: self.gripper,
            phase: self.phase,
        })
    }
}

impl Expert {
    /// One step of the hand's and the head's offsets (see [`smooth_noise`]).
    fn advance_offset(&mut self, dt: f64) {
        let p = self.cfg.perturb;
        if dt <= 0.0 {
            return;
        }
        if p.sigma_m > 0.0 {
            smooth_noise(
                &mut self.drift,
                &mut self.offset,
                p.sigma_m,
                p.tau_s,
                dt,
                &mut self.rng,
            );
        }
        if p.head_rad > 0.0 {
            smooth_noise(
                &mut self.head_drift,
                &mut self.head_offset,
                p.head_rad,
                p.tau_s,
                dt,
                &mut self.rng,
            );
        }
    }
}

/// One step of smooth noise per axis: white noise through two first-order low-passes of time
/// constant `tau_s` (a hand drifts smoothly; one Ornstein–Uhlenbeck stage alone has a rough
/// path, centimetres of jitter per frame), scaled so that its stationary standard deviation
/// is `sigma`. `drift` is the first stage, `offset` the output.
fn smooth_noise<const N: usize>(
    drift: &mut [f64; N],
    offset: &mut [f64; N],
    sigma: f64,
    tau_s: f64,
    dt: f64,
    rng: &mut SplitMix64,
) {
    let a = (-dt / tau_s.max(1e-3)).exp();
    // Variance of the cascade for unit white input: (1−a)⁴ (1+a²) / (1−a²)³.
    let var = (1.0 - a).powi(4) * (1.0 + a * a) / (1.0 - a * a).powi(3);
    let k = sigma / var.sqrt().max(1e-12);
    for i in 0..N {
        drift[i] = a * drift[i] + (1.0 - a) * k * rng.normal();
        offset[i] = a * offset[i] + (1.0 - a) * drift[i];
    }
}

fn smoothstep(s: f64) -> f64 {
    s * s * (3.0 - 2.0 * s)
}

/// The expert as the operator app's three sources. The head tracker advances the expert to the
/// time it is asked for (so call it first each display frame, as the app does); the eye tracker
/// and leader arm report what the expert does at that time.
#[derive(Debug, Clone)]
pub struct ScriptedOperator {
    inner: Arc<Mutex<Driver>>,
}

struct Driver {
    expert: Expert,
    apple: Box<dyn Fn() -> Vector3<f64> + Send>,
    last_ns: Option<u64>,
    /// When the first camera frame was on display (the eye tracker saw a view): the operator
    /// moves from `reaction_s` after it.
    first_view_ns: Option<u64>,
    out: Option<ExpertOutput>,
    error: Option<ExpertError>,
    eyes: FixationEyes,
}

impl std::fmt::Debug for Driver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("phase", &self.expert.phase)
            .field("last_ns", &self.last_ns)
            .finish_non_exhaustive()
    }
}

impl ScriptedOperator {
    /// `apple` gives the true apple position (the sim's ground truth).
    pub fn new(expert: Expert, rig: EyeRig, apple: Box<dyn Fn() -> Vector3<f64> + Send>) -> Self {
        let eyes = FixationEyes::new(expert.model, rig, expert.cfg.gaze_noise, expert.cfg.seed);
        ScriptedOperator {
            inner: Arc::new(Mutex::new(Driver {
                expert,
                apple,
                last_ns: None,
                first_view_ns: None,
                out: None,
                error: None,
                eyes,
            })),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Driver> {
        // A panic elsewhere while holding the lock leaves plain data behind: keep going.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Where the expert is in the task.
    pub fn phase(&self) -> Phase {
        self.lock().expert.phase
    }

    /// The last output, if it has stepped.
    pub fn output(&self) -> Option<ExpertOutput> {
        self.lock().out
    }

    /// An IK failure, if the expert hit one (it then holds its last targets).
    pub fn error(&self) -> Option<ExpertError> {
        self.lock().error.clone()
    }

    pub fn head_tracker(&self) -> Box<dyn HeadTracker> {
        Box::new(self.clone())
    }
    pub fn eye_tracker(&self) -> Box<dyn EyeTracker> {
        Box::new(ExpertEyes(self.clone()))
    }
    pub fn leader(&self) -> Box<dyn LeaderArm + Send> {
        Box::new(ExpertArm(self.clone()))
    }
}

impl Driver {
    /// Whether the operator has seen the view for its reaction time at `now_ns`.
    fn reacting(&self, now_ns: u64) -> bool {
        let reaction_ns = (self.expert.cfg.reaction_s.max(0.0) * 1e9) as u64;
        self.first_view_ns
            .is_none_or(|t| now_ns < t.saturating_add(reaction_ns))
    }

    fn advance(&mut self, now_ns: u64) -> Option<ExpertOutput> {
        if self.reacting(now_ns) {
            // Not yet seen (or just seen): the head and arm stay where they are (a step of 0 s
            // moves nothing), and the task's time starts when the reaction ends.
            self.last_ns = Some(now_ns);
            if self.out.is_none() && self.error.is_none() {
                match self.expert.step(0.0, (self.apple)()) {
                    Ok(o) => {
                        self.out = Some(o);
                        self.eyes.target = Some(o.fixation);
                    }
                    Err(e) => self.error = Some(e),
                }
            }
            return self.out;
        }
        let dt = match self.last_ns {
            Some(t) if now_ns > t => (now_ns - t) as f64 / 1e9,
            Some(_) => return self.out,
            None => 0.0,
        };
        self.last_ns = Some(now_ns);
        if self.error.is_some() {
            return self.out;
        }
        match self.expert.step(dt, (self.apple)()) {
            Ok(o) => {
                self.out = Some(o);
                self.eyes.target = Some(o.fixation);
            }
            Err(e) => self.error = Some(e),
        }
        self.out
    }
}

impl HeadTracker for ScriptedOperator {
    fn head(&mut self, now_ns: u64) -> Result<HeadSample, TrackingError> {
        let out = self.lock().advance(now_ns);
        out.map(|o| HeadSample {
            pose: o.head,
            stamp_ns: now_ns,
        })
        .ok_or_else(|| TrackingError::Unavailable("the expert has not started".into()))
    }
}

#[derive(Debug)]
struct ExpertEyes(ScriptedOperator);

impl EyeTracker for ExpertEyes {
    fn eyes(
        &mut self,
        now_ns: u64,
        head: &HeadSample,
        view: Option<&DisplayedFrame>,
    ) -> Result<EyeSample, TrackingError> {
        let mut d = self.0.lock();
        if view.is_some() && d.first_view_ns.is_none() {
            d.first_view_ns = Some(now_ns);
        }
        d.eyes.eyes(now_ns, head, view)
    }
}

#[derive(Debug)]
struct ExpertArm(ScriptedOperator);

impl LeaderArm for ExpertArm {
    fn read(&mut self, now_ns: u64) -> Result<LeaderSample, LeaderError> {
        let out = self.0.lock().advance(now_ns);
        let o = out.ok_or_else(|| LeaderError::NotReady("the expert has not started".into()))?;
        Ok(LeaderSample {
            joints: o.arm_joints,
            gripper: o.gripper,
            stamp_ns: now_ns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(neck: NeckMode) -> (Vec<ExpertOutput>, Expert) {
        let mut e = Expert::new(
            ExpertConfig {
                neck,
                ..Default::default()
            },
            &RobotModel::desk(),
            scene::HOME_Q,
        );
        let apple = scene::GRID[0].apple_centre();
        let mut out = Vec::new();
        for _ in 0..1000 {
            out.push(e.step(0.02, apple).unwrap());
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
        let tcp = scene::arm().fk_world(&out.last().unwrap().arm_joints);
        let d = tcp.translation.vector.xy()
            - Vector3::new(scene::PLATE_CENTRE[0], scene::PLATE_CENTRE[1], 0.0).xy();
        assert!(d.norm() < 0.01, "ends {d:?} from the plate");
        // Gripper closed while carrying, open at the end.
        assert!(
            out.iter()
                .any(|o| o.phase == Phase::Carry && o.gripper == 1.0)
        );
        assert_eq!(out.last().unwrap().gripper, 0.0);
        // It looks at the apple first (once found), at the plate while carrying.
        assert!(e.found());
        let first_seen = out
            .iter()
            .find(|o| o.fixation == scene::GRID[0].apple_centre());
        assert!(first_seen.is_some_and(|o| o.phase == Phase::Look));
        let carry = out.iter().find(|o| o.phase == Phase::Carry).unwrap();
        assert!(
            (carry.fixation.xy()
                - Vector3::new(scene::PLATE_CENTRE[0], scene::PLATE_CENTRE[1], 0.0).xy())
            .norm()
                < 1e-9
        );
    }

    #[test]
    fn head_lags_and_the_neck_follows_it_within_limits() {
        let (out, _) = run(NeckMode::Active);
        // GRID[0] is out of view at rest (nearest row): the head finds it and turns towards it.
        let first = out[0].neck;
        let later = out[40].neck;
        assert!(
            (later.yaw - scene::NECK_REST.yaw).abs() > (first.yaw - scene::NECK_REST.yaw).abs()
        );
        for o in &out {
            assert!(o.neck.yaw.abs() <= 1.2 && (0.0..=1.2).contains(&o.neck.pitch));
            // The head pose points where the neck target does (inside the neck's range).
            let n = crate::projection::neck_for_head(&o.head);
            assert!((n.yaw - o.neck.yaw).abs() < 1e-9 && (n.pitch - o.neck.pitch).abs() < 1e-9);
        }
        let (fixed, _) = run(NeckMode::Fixed);
        assert!(fixed.iter().all(|o| o.neck == scene::NECK_REST));
    }

    /// Steps at 50 Hz until done (or 1500 steps) for `apple` with `cfg`.
    fn episode(cfg: ExpertConfig, apple: Vector3<f64>) -> Vec<(ExpertOutput, bool)> {
        let mut e = Expert::new(cfg, &RobotModel::desk(), scene::HOME_Q);
        let mut out = Vec::new();
        while e.phase() != Phase::Done && out.len() < 1500 {
            let o = e.step(0.02, apple).unwrap();
            out.push((o, e.found()));
        }
        out
    }

    #[test]
    fn it_looks_down_for_an_apple_it_cannot_see_while_the_arm_waits() {
        let model = RobotModel::desk();
        let expert = Expert::new(ExpertConfig::default(), &model, scene::HOME_Q);
        // Grid 0: the nearest row, wholly beyond the rest view.
        let apple = scene::GRID[0].apple_centre();
        assert!(!expert.sees(&scene::NECK_REST, &apple));
        let out = episode(ExpertConfig::default(), apple);
        let searching: Vec<_> = out.iter().take_while(|(_, found)| !found).collect();
        assert!(
            (3..60).contains(&searching.len()),
            "searched for {} steps",
            searching.len()
        );
        for (i, (o, _)) in searching.iter().enumerate() {
            // Down at the search speed, the yaw where it was, the arm and the task clock still.
            let pitch = scene::NECK_REST.pitch + SEARCH_RAD_S * 0.02 * (i + 1) as f64;
            assert!(
                (o.neck.pitch - pitch).abs() < 1e-9,
                "step {i}: {:?}",
                o.neck
            );
            assert_eq!(o.neck.yaw, scene::NECK_REST.yaw);
            assert_eq!(
                (o.arm_joints, o.gripper, o.phase),
                (scene::HOME_Q, 0.0, Phase::Look)
            );
            assert_ne!(
                o.fixation, apple,
                "the eyes cannot fixate what is not in view"
            );
            // The search ends at the first pose whose view shows part of the apple.
            let last = i + 1 == searching.len();
            assert_eq!(expert.sees(&o.neck, &apple), last, "step {i}");
        }
        // From there on the task as usual, the eyes on the apple.
        let (found_at, _) = out[searching.len()];
        assert_eq!(found_at.fixation, apple);
        assert_eq!(out.last().unwrap().0.phase, Phase::Done);
        let blind = episode(
            ExpertConfig {
                search_rad_s: 0.0,
                ..Default::default()
            },
            apple,
        );
        assert!(blind.iter().all(|(_, found)| *found));
        assert!(
            out.len() > blind.len(),
            "the search takes time: {} against {} steps",
            out.len(),
            blind.len()
        );
    }

    #[test]
    fn the_search_changes_nothing_where_the_apple_is_in_view_or_the_neck_is_fixed() {
        let no_search = ExpertConfig {
            search_rad_s: 0.0,
            ..Default::default()
        };
        // Grid 20 is in view at rest; grid 4 partly (the camera shows some of it).
        for grid in [20, 4] {
            let apple = scene::GRID[grid].apple_centre();
            assert_eq!(
                episode(ExpertConfig::default(), apple),
                episode(no_search, apple),
                "grid {grid}"
            );
        }
        // Without the neck nothing can search: the expert acts on what it knows.
        let apple = scene::GRID[0].apple_centre();
        let fixed = |search_rad_s| ExpertConfig {
            neck: NeckMode::Fixed,
            search_rad_s,
            ..Default::default()
        };
        assert_eq!(
            episode(fixed(SEARCH_RAD_S), apple),
            episode(fixed(0.0), apple)
        );
    }

    #[test]
    fn at_the_lowest_pitch_the_search_sweeps_sideways_within_the_neck_range() {
        // An apple behind the robot is never found: the head goes down, then sweeps.
        let apple = Vector3::new(-2.0, 0.0, scene::DESK_TOP_Z);
        let mut e = Expert::new(ExpertConfig::default(), &RobotModel::desk(), scene::HOME_Q);
        let out: Vec<_> = (0..1000).map(|_| e.step(0.02, apple).unwrap()).collect();
        assert!(!e.found());
        assert!(out.iter().all(|o| o.phase == Phase::Look));
        let yaws: Vec<f64> = out.iter().map(|o| o.neck.yaw).collect();
        assert!(
            out.iter()
                .all(|o| o.neck.yaw.abs() <= 1.2 + 1e-12 && o.neck.pitch <= 1.2)
        );
        let min = yaws.iter().copied().fold(f64::INFINITY, f64::min);
        let max = yaws.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(
            min <= -1.2 + 1e-9 && max >= 1.2 - 0.05,
            "swept {min}..{max}"
        );
        assert_eq!(out.last().unwrap().neck.pitch, 1.2);
    }

    #[test]
    fn a_perturbed_hand_wanders_while_moving_and_is_exact_where_precision_matters() {
        let apple = scene::GRID[20].apple_centre();
        let run = |perturb: Perturbation, seed: u64| {
            let cfg = ExpertConfig {
                perturb,
                seed,
                ..Default::default()
            };
            let mut e = Expert::new(cfg, &RobotModel::desk(), scene::HOME_Q);
            let mut out = Vec::new();
            while e.phase() != Phase::Done && out.len() < 2000 {
                out.push(e.step(0.02, apple).unwrap());
            }
            out
        };
        let p = Perturbation {
            sigma_m: 0.02,
            tau_s: 0.5,
            head_rad: 0.0,
        };
        let (plan, a, b, other) = (run(Perturbation::NONE, 1), run(p, 1), run(p, 1), run(p, 2));
        assert_eq!(a, b, "the same seed gives the same hand");
        assert_ne!(a, other, "another seed gives another hand");
        assert_eq!(plan.len(), a.len(), "the timetable does not change");
        let tcp = |o: &ExpertOutput| scene::arm().fk_world(&o.arm_joints).translation.vector;
        let off: Vec<(Phase, f64)> = plan
            .iter()
            .zip(&a)
            .map(|(p, q)| (p.phase, (tcp(p) - tcp(q)).norm()))
            .collect();
        let reach: Vec<f64> = off
            .iter()
            .filter(|(ph, _)| *ph == Phase::Reach)
            .map(|x| x.1)
            .collect();
        let mean = reach.iter().sum::<f64>() / reach.len() as f64;
        assert!(
            (0.005..0.08).contains(&mean),
            "mean offset while reaching {mean} m (σ 0.02 per axis)"
        );
        // Smooth: no step of the perturbed hand is much larger than the plan's largest.
        let steps = |v: &[ExpertOutput]| {
            v.windows(2)
                .map(|w| (tcp(&w[1]) - tcp(&w[0])).norm())
                .fold(0.0f64, f64::max)
        };
        assert!(
            steps(&a) < steps(&plan) + 0.004,
            "largest step {} m against the plan's {} m",
            steps(&a),
            steps(&plan)
        );
        for (ph, d) in &off {
            if matches!(
                ph,
                Phase::Grasp | Phase::Lower | Phase::Release | Phase::Retreat
            ) {
                assert!(*d < 1e-6, "{ph:?} is {d} m off the plan");
            }
        }
    }

    #[test]
    fn a_perturbed_head_wanders_around_what_the_eyes_fixate() {
        let apple = scene::GRID[20].apple_centre();
        let run = |head_rad: f64| {
            let cfg = ExpertConfig {
                perturb: Perturbation {
                    sigma_m: 0.0,
                    tau_s: 0.5,
                    head_rad,
                },
                ..Default::default()
            };
            let mut e = Expert::new(cfg, &RobotModel::desk(), scene::HOME_Q);
            (0..600)
                .map(|_| e.step(0.02, apple).unwrap())
                .collect::<Vec<_>>()
        };
        let (plan, wander) = (run(0.0), run(0.08));
        let mut dev = Vec::new();
        for (p, w) in plan.iter().zip(&wander) {
            // The arm, the gripper and what the eyes fixate are the plan's; the head is not.
            assert_eq!(
                (p.arm_joints, p.gripper, p.fixation),
                (w.arm_joints, w.gripper, w.fixation)
            );
            dev.push((p.neck.yaw - w.neck.yaw).hypot(p.neck.pitch - w.neck.pitch));
        }
        let mean = dev.iter().sum::<f64>() / dev.len() as f64;
        assert!(
            (0.02..0.3).contains(&mean),
            "mean head offset {mean} rad (σ 0.08 per axis)"
        );
        let step = wander
            .windows(2)
            .map(|w| (w[1].neck.yaw - w[0].neck.yaw).hypot(w[1].neck.pitch - w[0].neck.pitch))
            .fold(0.0f64, f64::max);
        assert!(step < 0.05, "the head jumps {step} rad in one 20 ms step");
    }

    #[test]
    fn scripted_operator_sources_agree_with_the_expert() {
        let apple = scene::GRID[5].apple_centre();
        let e = Expert::new(ExpertConfig::default(), &RobotModel::desk(), scene::HOME_Q);
        let op = ScriptedOperator::new(e, EyeRig::default(), Box::new(move || apple));
        let mut head = op.head_tracker();
        let mut arm = op.leader();
        assert!(head.head(1_000).is_ok());
        let h = head.head(1_000 + 500_000_000).unwrap();
        let a = arm.read(1_000 + 500_000_000).unwrap();
        let o = op.output().unwrap();
        assert_eq!(h.pose, o.head);
        assert_eq!(a.joints, o.arm_joints);
        assert_eq!(op.phase(), Phase::Look);
    }

    #[test]
    fn the_scripted_operator_moves_only_a_reaction_time_after_it_first_sees_the_view() {
        // Grid 20 is in view at rest: the expert turns its head to it at once when it moves.
        let apple = scene::GRID[20].apple_centre();
        let cfg = ExpertConfig::default();
        assert_eq!(cfg.reaction_s, REACTION_S);
        let e = Expert::new(cfg, &RobotModel::desk(), scene::HOME_Q);
        let op = ScriptedOperator::new(e, EyeRig::default(), Box::new(move || apple));
        let (mut head, mut eyes, mut arm) = (op.head_tracker(), op.eye_tracker(), op.leader());
        let ms = |t: u64| 1_000 + t * 1_000_000;
        let rest = head.head(ms(0)).unwrap();
        let rest_q = arm.read(ms(0)).unwrap().joints;
        // No frame on display for a whole second: nothing moves, whatever the clock says.
        for t in (20..=1000).step_by(20) {
            let h = head.head(ms(t)).unwrap();
            assert!(eyes.eyes(ms(t), &h, None).is_ok());
            assert_eq!(h.pose, rest.pose, "moved at {t} ms before seeing anything");
            assert_eq!(arm.read(ms(t)).unwrap().joints, rest_q);
        }
        // The first frame is shown at 1000 ms: still at rest for the reaction time.
        let v = crate::tracking::tests::view(scene::NECK_REST, &rest.pose);
        let h = head.head(ms(1000)).unwrap();
        assert!(eyes.eyes(ms(1000), &h, Some(&v)).unwrap().stamp_ns == ms(1000));
        let reaction_ms = (REACTION_S * 1e3) as u64;
        for t in (1020..1000 + reaction_ms).step_by(20) {
            assert_eq!(head.head(ms(t)).unwrap().pose, rest.pose, "moved at {t} ms");
        }
        // Then the head turns, from where it rested, by a small first step (no jump: the
        // task's clock starts at the end of the reaction, not at the first call).
        let mut moved = None;
        for t in (1000 + reaction_ms..1000 + reaction_ms + 200).step_by(20) {
            let p = head.head(ms(t)).unwrap().pose;
            if p != rest.pose {
                moved = Some((t, op.output().unwrap().neck));
                break;
            }
        }
        let (t, neck) = moved.expect("the head never turned after the reaction time");
        assert!(t <= 1000 + reaction_ms + 20, "turned only at {t} ms");
        let step = (neck.yaw - scene::NECK_REST.yaw).hypot(neck.pitch - scene::NECK_REST.pitch);
        assert!(step > 0.0 && step < 0.05, "first head step {step} rad");
    }
}
