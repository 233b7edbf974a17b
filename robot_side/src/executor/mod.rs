//! The chunk executor: turns the policy server's replies into commands for the safety layer.
//!
//! Pure logic (no I/O, no clock, no threads): the agent's control loop feeds it replies and
//! asks it, once per policy step (each camera frame, 30 Hz), what to command. Steps are camera
//! frame indices: the observation of frame `p` carries `step = p`, and entry `i` of its reply's
//! chunks is the action for frame `p + 1 + i`. Replies arrive late (a remote server); each is
//! filed under the step it answered ([`TemporalEnsemble`], k = 0.01; window 50 for the arm, 10
//! for the neck: [`ExecutorConfig`]), so lateness
//! only shortens the part of the chunk still ahead.
//!
//! - **arm**: the ensembled 10-D pose (xyz, 6-D rotation, gripper) in the frame of
//!   `RobotState::ee_pose` (the world frame of the tool point, as the agent publishes it) goes
//!   through the robot's IK (nearest solution to the current setpoint) to joint targets;
//! - **neck**: each reply's yaw/pitch *deltas* are integrated from the neck pose at the
//!   observation's capture into absolute targets before ensembling, so nothing drifts;
//! - **stall**: no reply for longer than `stale_ns` (the safety watchdog) → the executor
//!   reports [`StepAction::Stalled`] and the agent holds.
//!
//! Must not: send anything to hardware (every target goes through `Safety::command`), load
//! models, or keep time of its own.

pub mod ensemble;

use ensemble::TemporalEnsemble;
use kubi_protocol::messages::{NeckPose, PolicyOutput};
use kubi_protocol::rotation::Pose10;
use nalgebra::Isometry3;

use kubi_robot_model::kinematics::IkError;

/// Joints for a world tool pose, nearest `current` (the robot's IK, e.g. `Ur5::ik_world`).
pub type IkFn<'a> = &'a dyn Fn(&Isometry3<f64>, &[f64; 6]) -> Result<[f64; 6], IkError>;

/// The default arm window: 50, every chunk that covers the step (ACT's own temporal
/// ensemble; the chunk is 50 long). The paper averaged only the last 10; with a policy
/// queried at every camera frame (30 Hz) that averages the chunks' first 10 entries only, and
/// a learned ACT whose first entries stay at the current pose (the demonstrations wait at
/// rest before they reach) never starts: 0/8 with 10 against 6/8 with 50, the same model with
/// the expert's neck (docs/experiment.md, session 7).
pub const ARM_WINDOW: usize = 50;

/// Settings of the executor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExecutorConfig {
    /// Ensemble weight decay (`exp(−k·i)`, i = 0 the oldest chunk).
    pub k: f32,
    /// Most arm chunks averaged per step ([`ARM_WINDOW`] by default; the paper's 10 is
    /// [`ensemble::PAPER_WINDOW`]).
    pub arm_window: usize,
    /// Most neck chunks averaged per step (the paper's 10: the neck chunk's length, so every
    /// chunk that covers the step).
    pub neck_window: usize,
    /// No reply for this long (ns) → stalled.
    pub stale_ns: u64,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            k: ensemble::PAPER_K,
            arm_window: ARM_WINDOW,
            neck_window: ensemble::PAPER_WINDOW,
            stale_ns: 200_000_000,
        }
    }
}

/// Counters of the executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExecutorStats {
    /// Replies filed.
    pub replies: u64,
    /// Policy steps that produced a command.
    pub steps: u64,
    /// Policy steps no chunk covered (waiting for the first reply, or all chunks used up).
    pub uncovered: u64,
    /// Arm poses the IK could not reach (the arm keeps its target; neck still moves).
    pub ik_failures: u64,
    /// Arm poses whose 6-D rotation was degenerate.
    pub bad_rotation: u64,
    /// Times the executor went stalled (no reply within `stale_ns`).
    pub stalls: u64,
}

/// What to command at one policy step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepAction {
    /// No reply for too long: hold.
    Stalled,
    /// No chunk covers this step: command nothing.
    Uncovered,
    Act {
        /// Arm joints and gripper (`None` when the pose was unreachable).
        arm: Option<([f64; 6], f64)>,
        neck: Option<NeckPose>,
    },
}

/// The executor's state between steps.
#[derive(Debug, Clone)]
pub struct ChunkExecutor {
    cfg: ExecutorConfig,
    arm: TemporalEnsemble<10>,
    neck: TemporalEnsemble<2>,
    /// Time of the last reply (or of the reset, before the first).
    last_reply_ns: u64,
    stalled: bool,
    stats: ExecutorStats,
}

/// Absolute neck targets from a chunk of deltas starting at the observation's neck pose.
pub fn integrate_neck(start: NeckPose, deltas: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let (mut yaw, mut pitch) = (start.yaw, start.pitch);
    deltas
        .iter()
        .map(|d| {
            yaw += f64::from(d[0]);
            pitch += f64::from(d[1]);
            [yaw as f32, pitch as f32]
        })
        .collect()
}

impl ChunkExecutor {
    pub fn new(cfg: ExecutorConfig, now_ns: u64) -> Self {
        ChunkExecutor {
            cfg,
            arm: TemporalEnsemble::new(cfg.k, cfg.arm_window),
            neck: TemporalEnsemble::new(cfg.k, cfg.neck_window),
            last_reply_ns: now_ns,
            stalled: false,
            stats: ExecutorStats::default(),
        }
    }

    /// Forget every chunk (entering policy mode): the staleness clock restarts at `now_ns`.
    pub fn reset(&mut self, now_ns: u64) {
        self.arm.clear();
        self.neck.clear();
        self.last_reply_ns = now_ns;
        self.stalled = false;
    }

    pub fn stats(&self) -> ExecutorStats {
        self.stats
    }

    /// File `reply`, which answered an observation whose frame was captured at neck pose
    /// `obs_neck`.
    pub fn insert(&mut self, reply: &PolicyOutput, obs_neck: NeckPose, now_ns: u64) {
        self.arm.insert(reply.step, reply.arm_chunk.clone());
        if !reply.neck_chunk.is_empty() {
            self.neck
                .insert(reply.step, integrate_neck(obs_neck, &reply.neck_chunk));
        }
        self.last_reply_ns = self.last_reply_ns.max(now_ns);
        self.stalled = false;
        self.stats.replies += 1;
    }

    /// Whether replies have stopped (counts the transition).
    pub fn check_stall(&mut self, now_ns: u64) -> bool {
        let stale = now_ns.saturating_sub(self.last_reply_ns) > self.cfg.stale_ns;
        if stale && !self.stalled {
            self.stats.stalls += 1;
        }
        self.stalled = stale;
        stale
    }

    pub fn stalled(&self) -> bool {
        self.stalled
    }

    /// The command for policy step `step`; `current_q` is the arm's current setpoint (the IK
    /// picks the solution nearest it).
    pub fn step(
        &mut self,
        step: u64,
        now_ns: u64,
        current_q: &[f64; 6],
        ik: IkFn<'_>,
    ) -> StepAction {
        if self.check_stall(now_ns) {
            return StepAction::Stalled;
        }
        let arm_pose = self.arm.action_at(step);
        let neck = self.neck.action_at(step);
        self.arm.prune(step);
        self.neck.prune(step);
        if arm_pose.is_none() && neck.is_none() {
            self.stats.uncovered += 1;
            return StepAction::Uncovered;
        }
        let arm = arm_pose.and_then(|p| {
            let pose = match Pose10::from_array(&p.map(f64::from)) {
                Ok(p) => p,
                Err(_) => {
                    self.stats.bad_rotation += 1;
                    return None;
                }
            };
            match ik(&pose.isometry(), current_q) {
                Ok(q) => Some((q, pose.gripper)),
                Err(_) => {
                    self.stats.ik_failures += 1;
                    None
                }
            }
        });
        self.stats.steps += 1;
        StepAction::Act {
            arm,
            neck: neck.map(|n| NeckPose::new(f64::from(n[0]), f64::from(n[1]))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kubi_protocol::messages::PolicyTimings;

    fn reply(step: u64, arm: Vec<[f32; 10]>, neck: Vec<[f32; 2]>) -> PolicyOutput {
        PolicyOutput {
            step,
            arm_chunk: arm,
            neck_chunk: neck,
            gaze: [0.0; 4],
            timings: PolicyTimings::default(),
        }
    }

    /// A pose with identity rotation at x = `x`.
    fn pose(x: f32, g: f32) -> [f32; 10] {
        [x, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, g]
    }

    /// "IK" that returns the pose's x in joint 0, so the ensembled pose is visible.
    fn fake_ik(p: &Isometry3<f64>, _q: &[f64; 6]) -> Result<[f64; 6], IkError> {
        Ok([p.translation.x, 0.0, 0.0, 0.0, 0.0, 0.0])
    }

    #[test]
    fn late_replies_align_and_ensemble_by_hand() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        let n0 = NeckPose::new(0.1, 0.5);
        // Obs 0's reply arrives after obs 1's (late); both cover step 2.
        ex.insert(
            &reply(1, vec![pose(2.0, 1.0); 3], vec![[0.01, 0.0]; 3]),
            n0,
            10,
        );
        ex.insert(
            &reply(0, vec![pose(1.0, 0.0); 3], vec![[0.0, -0.1]; 3]),
            n0,
            20,
        );
        let StepAction::Act { arm, neck } = ex.step(2, 30, &[0.0; 6], &fake_ik) else {
            panic!()
        };
        let w = (-0.01f64).exp();
        let (q, g) = arm.unwrap();
        // Oldest (obs 0) weight 1, obs 1 weight e^-0.01.
        assert!((q[0] - (1.0 + 2.0 * w) / (1.0 + w)).abs() < 1e-5, "{q:?}");
        assert!((g - w / (1.0 + w)).abs() < 1e-5);
        // Neck: obs 0 step 2 = entry 1 → 0.5 − 0.2; obs 1 step 2 = entry 0 → yaw 0.11.
        let n = neck.unwrap();
        assert!((n.yaw - (0.1 + 0.11 * w) / (1.0 + w)).abs() < 1e-5, "{n:?}");
        assert!(
            (n.pitch - (0.3 + 0.5 * w) / (1.0 + w)).abs() < 1e-5,
            "{n:?}"
        );
        // Step 1: only obs 0 covers it.
        let mut ex2 = ex.clone();
        let StepAction::Act { arm, .. } = ex2.step(1, 30, &[0.0; 6], &fake_ik) else {
            panic!()
        };
        assert!((arm.unwrap().0[0] - 1.0).abs() < 1e-6);
        // Step 0: nobody's.
        assert_eq!(ex2.step(0, 30, &[0.0; 6], &fake_ik), StepAction::Uncovered);
    }

    #[test]
    fn stalls_after_stale_ns_and_recovers_on_a_reply() {
        let cfg = ExecutorConfig {
            stale_ns: 100,
            ..Default::default()
        };
        let mut ex = ChunkExecutor::new(cfg, 0);
        assert_eq!(ex.step(1, 50, &[0.0; 6], &fake_ik), StepAction::Uncovered);
        assert_eq!(ex.step(2, 101, &[0.0; 6], &fake_ik), StepAction::Stalled);
        assert_eq!(ex.step(3, 150, &[0.0; 6], &fake_ik), StepAction::Stalled);
        assert_eq!(ex.stats().stalls, 1);
        ex.insert(
            &reply(3, vec![pose(1.0, 0.0); 5], vec![]),
            NeckPose::default(),
            160,
        );
        assert!(matches!(
            ex.step(4, 170, &[0.0; 6], &fake_ik),
            StepAction::Act {
                arm: Some(_),
                neck: None
            }
        ));
    }

    #[test]
    fn unreachable_and_degenerate_poses_are_counted_not_commanded() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        let mut degenerate = pose(0.0, 0.0);
        degenerate[3..9].fill(0.0);
        ex.insert(
            &reply(0, vec![degenerate; 2], vec![[0.0, 0.1]; 2]),
            NeckPose::default(),
            1,
        );
        let StepAction::Act { arm, neck } = ex.step(1, 2, &[0.0; 6], &fake_ik) else {
            panic!()
        };
        assert!(arm.is_none() && neck.is_some());
        assert_eq!(ex.stats().bad_rotation, 1);
        let fail = |_: &Isometry3<f64>, _: &[f64; 6]| Err(IkError::NonFinite);
        ex.insert(
            &reply(1, vec![pose(1.0, 0.0); 2], vec![]),
            NeckPose::default(),
            3,
        );
        let StepAction::Act { arm, .. } = ex.step(2, 4, &[0.0; 6], &fail) else {
            panic!()
        };
        assert!(arm.is_none());
        assert_eq!(ex.stats().ik_failures, 1);
    }
}
