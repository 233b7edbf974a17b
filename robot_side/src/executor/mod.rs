//! The chunk executor: turns the policy server's replies into commands for the safety layer,
//! and decides when to ask for the next one.
//!
//! Pure logic (no I/O, no clock, no threads): the agent's control loop tells it what it sent
//! and what came back, and asks it, once per policy step (each camera frame, 30 Hz), what to
//! command. Steps are camera frame indices: the observation of frame `p` carries `step = p`,
//! and entry `i` of its reply's chunks is the action for frame `p + 1 + i`. Replies arrive late
//! (a remote server); each is filed under the step it answered ([`TemporalEnsemble`], k = 0.01;
//! window 50 for the arm, 10 for the neck: [`ExecutorConfig`]), so lateness only shortens the
//! part of the chunk still ahead (alignment by step, never by a latency estimate).
//!
//! - **coverage, not silence, decides a hold**: the robot acts while a filed arm chunk covers
//!   the step, however long ago the last reply came; no chunk covering it is a *gap*
//!   ([`HoldReason::Gap`], a decelerating hold), before the first reply the robot *waits* at
//!   rest ([`HoldReason::Waiting`]);
//! - **stall**: the server is gone — its liveliness token lost (the agent reports it), several
//!   queries failing in a row, or an outstanding query unanswered far beyond the measured round
//!   trip — → every chunk is dropped (a dead server's plan is not run open-loop) and the robot
//!   holds, flagged `POLICY_STALLED`, until a reply to a query sent after the stall is filed;
//! - **ask ahead** ([`ChunkExecutor::want_query`]): an observation is sent when the covered
//!   horizon would run out before a reply could come back (the measured round trip's 90th
//!   percentile plus a margin, [`rtt`]), and otherwise often enough to stay closed-loop, with
//!   up to [`AskAhead::max_in_flight`] queries in flight when the latency is transport rather
//!   than the server's compute;
//! - **filing**: a reply to a step that was never asked (or was given up) is dropped, a second
//!   reply for a step already filed is dropped (the first wins: a plan being executed does not
//!   change under it), a reply wholly in the past only gives its round trip sample; a step is
//!   executed at most once;
//! - **arm**: the ensembled 10-D pose (xyz, 6-D rotation, gripper) in the frame of
//!   `RobotState::ee_pose` (the world frame of the tool point, as the agent publishes it) goes
//!   through the robot's IK (nearest solution to the current setpoint) to joint targets;
//! - **neck**: each reply's yaw/pitch *deltas* are integrated from the neck pose at the
//!   observation's capture into absolute targets before ensembling, so nothing drifts. When the
//!   latency is longer than the neck chunk (10 steps, 333 ms), no neck chunk covers the step
//!   by the time it is filed: the newest chunk's endpoint (where the model says the neck should
//!   be at its chunk's end) is then the target, for at most
//!   [`ExecutorConfig::neck_endpoint_steps`] steps past it (docs/design/latency-tolerant-execution.md §9).
//!
//! - **synchronous execution** ([`ensemble::Blend::Sync`], issue #13's comparison, not the
//!   default): one query at a time, sent only once the chunk in hand has run out; its reply is
//!   re-based to the step it is filed at (the robot held still meanwhile, so the chunk's first
//!   entry is still the next action) and cut to [`ensemble::SYNC_HORIZON`] entries; the steps
//!   between are holds (gaps), as a robot that waits for its server has.
//!
//! Must not: send anything to hardware (every target goes through `Safety::command`), load
//! models, or keep time of its own.

pub mod ensemble;
pub mod rtt;
pub mod smoothness;

use std::collections::{BTreeMap, BTreeSet};

use ensemble::TemporalEnsemble;
use kubi_protocol::messages::{NeckPose, PolicyOutput};
use kubi_protocol::rotation::Pose10;
use nalgebra::Isometry3;
use rtt::RttEstimator;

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

/// Most queries in flight by default (the agent sizes its observation queue by it).
pub const MAX_IN_FLIGHT: usize = 3;

/// When to send an observation ([`ChunkExecutor::want_query`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AskAhead {
    /// Most queries in flight at once.
    pub max_in_flight: usize,
    /// Steps of margin: a reply should be filed at least this many steps before the covered
    /// horizon ends.
    pub margin_steps: u64,
    /// The round trip assumed (steps) until it is measured.
    pub initial_rtt_steps: u64,
    /// Decide the in-flight window from the server's share of the round trip (real time). Off
    /// in lockstep time, where the server's compute takes no simulated time: the window is then
    /// `max_in_flight`, and the run stays deterministic.
    pub use_server_share: bool,
}

impl Default for AskAhead {
    fn default() -> Self {
        AskAhead {
            max_in_flight: MAX_IN_FLIGHT,
            margin_steps: 3,
            // 300 ms at 30 Hz.
            initial_rtt_steps: 9,
            use_server_share: true,
        }
    }
}

/// When the server counts as gone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StallRules {
    /// Queries failing in a row (no server, error replies, timeouts).
    pub failures_in_a_row: u32,
    /// Silence allowance once the round trip is measured: `4 × p90`, clamped into these (ns).
    pub silence_min_ns: u64,
    pub silence_max_ns: u64,
    /// Silence allowance before the round trip is measured (ns): a model's first run.
    pub first_reply_ns: u64,
}

impl Default for StallRules {
    fn default() -> Self {
        StallRules {
            failures_in_a_row: 3,
            silence_min_ns: 1_000_000_000,
            silence_max_ns: 5_000_000_000,
            first_reply_ns: 3_000_000_000,
        }
    }
}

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
    /// How overlapping chunks combine (arm and neck): the paper's ensemble, or LeRobot's merge
    /// for comparison (issue #13).
    pub blend: ensemble::Blend,
    pub ask: AskAhead,
    pub stall: StallRules,
    /// Steps past the newest neck chunk's end during which its endpoint stays the neck's
    /// target (then the neck keeps its last target).
    pub neck_endpoint_steps: u64,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            k: ensemble::PAPER_K,
            arm_window: ARM_WINDOW,
            neck_window: ensemble::PAPER_WINDOW,
            blend: ensemble::Blend::Ensemble,
            ask: AskAhead::default(),
            stall: StallRules::default(),
            neck_endpoint_steps: 30,
        }
    }
}

/// Counters of the executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExecutorStats {
    /// Replies filed.
    pub replies: u64,
    /// Replies dropped: a second one for a step already filed (the first wins).
    pub replies_duplicate: u64,
    /// Replies dropped: for a step never asked, or given up (a stall).
    pub replies_unsolicited: u64,
    /// Replies wholly in the past when they came (their round trip is still a sample).
    pub replies_stale: u64,
    /// Policy steps that produced a command.
    pub steps: u64,
    /// Policy steps no arm chunk covered (waiting for the first reply, a gap, or stalled).
    pub uncovered: u64,
    /// Of those, steps before the first reply (the robot waits at rest).
    pub waiting: u64,
    /// Gaps: times the covered horizon ran out after a reply had come (each a hold).
    pub gaps: u64,
    /// Policy steps whose neck target was the newest chunk's endpoint (no neck chunk covered).
    pub neck_endpoint: u64,
    /// Arm poses the IK could not reach (the arm keeps its target; neck still moves).
    pub ik_failures: u64,
    /// Arm poses whose 6-D rotation was degenerate.
    pub bad_rotation: u64,
    /// Times the executor went stalled, and why.
    pub stalls: u64,
    pub stalls_liveliness: u64,
    pub stalls_failures: u64,
    pub stalls_silence: u64,
    /// A step asked for again after it had been executed (a bug in the caller; held).
    pub repeats: u64,
}

/// Why the robot holds at a policy step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// No reply yet since entering policy mode: the robot waits at rest.
    Waiting,
    /// Replies came, but none covers this step.
    Gap,
    /// The server is gone (see [`StallRules`]).
    Stalled,
    /// This step was already executed.
    Repeat,
}

/// What to command at one policy step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepAction {
    Hold(HoldReason),
    Act {
        /// Arm joints and gripper (`None` when the pose was unreachable).
        arm: Option<([f64; 6], f64)>,
        neck: Option<NeckPose>,
    },
}

/// What became of a reply ([`ChunkExecutor::insert`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Filed {
    Filed,
    /// Wholly in the past: only its round trip was taken.
    Stale,
    Duplicate,
    Unsolicited,
}

/// The executor's state between steps.
#[derive(Debug, Clone)]
pub struct ChunkExecutor {
    cfg: ExecutorConfig,
    arm: TemporalEnsemble<10>,
    neck: TemporalEnsemble<2>,
    /// The newest neck chunk's observation step, last covered step and endpoint.
    neck_end: Option<(u64, u64, [f32; 2])>,
    /// Queries in flight: step → time sent.
    in_flight: BTreeMap<u64, u64>,
    /// Steps whose reply was filed (recent ones), to tell a duplicate from an unsolicited one.
    answered: BTreeSet<u64>,
    last_sent: Option<u64>,
    last_executed: Option<u64>,
    rtt: RttEstimator,
    /// Time of the last filed reply (or of the reset).
    last_reply_ns: u64,
    failures_in_a_row: u32,
    server_alive: bool,
    stalled: bool,
    in_gap: bool,
    /// The length of the last filed arm chunk (LeRobot's trigger measures the queue in it).
    last_arm_chunk_len: usize,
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

/// How many answered steps are remembered for telling duplicates.
const ANSWERED_KEPT: u64 = 1024;

impl ChunkExecutor {
    pub fn new(cfg: ExecutorConfig, now_ns: u64) -> Self {
        ChunkExecutor {
            cfg,
            arm: TemporalEnsemble::new(cfg.k, cfg.arm_window).with_blend(cfg.blend),
            neck: TemporalEnsemble::new(cfg.k, cfg.neck_window).with_blend(cfg.blend),
            neck_end: None,
            in_flight: BTreeMap::new(),
            answered: BTreeSet::new(),
            last_sent: None,
            last_executed: None,
            rtt: RttEstimator::new(cfg.ask.initial_rtt_steps),
            last_reply_ns: now_ns,
            failures_in_a_row: 0,
            server_alive: true,
            stalled: false,
            in_gap: false,
            last_arm_chunk_len: 0,
            stats: ExecutorStats::default(),
        }
    }

    /// Forget every chunk and query (entering policy mode); the round trip is measured anew.
    /// The counters and the server's liveliness carry over.
    pub fn reset(&mut self, now_ns: u64) {
        *self = ChunkExecutor {
            server_alive: self.server_alive,
            stats: self.stats,
            ..ChunkExecutor::new(self.cfg, now_ns)
        };
    }

    pub fn stats(&self) -> ExecutorStats {
        self.stats
    }

    /// The round trip as measured so far.
    pub fn rtt(&self) -> &RttEstimator {
        &self.rtt
    }

    /// Queries in flight.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Whether the server's liveliness token is present (the agent watches it in real time).
    pub fn set_server_alive(&mut self, alive: bool) {
        self.server_alive = alive;
    }

    /// Queries in flight at once now: the whole window in lockstep; in real time one while the
    /// server's compute is most of the round trip (a second query would only queue there),
    /// more as transport dominates.
    pub fn window(&self) -> usize {
        let max = self.cfg.ask.max_in_flight.max(1);
        if !self.cfg.ask.use_server_share {
            return max;
        }
        match self.rtt.server_share() {
            Some(s) if s < 0.5 => ((1.0 / s.max(1e-3)).ceil() as usize).clamp(1, max),
            _ => 1,
        }
    }

    /// Whether to send the observation of policy step `step` (then call
    /// [`ChunkExecutor::sent`]).
    pub fn want_query(&self, step: u64) -> bool {
        let out = self.in_flight.len();
        if self.cfg.blend == ensemble::Blend::Sync {
            // One at a time, once the chunk in hand has run out (this step was its last).
            return out == 0 && self.arm.last_covered_step().is_none_or(|h| step >= h);
        }
        if self.cfg.blend == ensemble::Blend::Lerobot {
            // LeRobot's trigger: the queue at or below the threshold of a chunk, one at a time.
            let queued = self
                .arm
                .last_covered_step()
                .map_or(0, |h| h.saturating_sub(step));
            let chunk = self.last_arm_chunk_len.max(1) as f64;
            return out == 0 && queued as f64 <= ensemble::LEROBOT_THRESHOLD * chunk;
        }
        if out >= self.cfg.ask.max_in_flight.max(1) {
            return false;
        }
        let (l50, l90, m) = (self.rtt.l50(), self.rtt.l90(), self.cfg.ask.margin_steps);
        // Floor: never run dry. Nothing covered: ask unless a query is already out; covered:
        // ask when the horizon is nearer than a round trip plus the margin and no query in
        // flight is expected back in time.
        match self.arm.last_covered_step() {
            None if out == 0 => return true,
            None => {}
            Some(h) => {
                let left = h.saturating_sub(step);
                let in_time = self.in_flight.keys().any(|&s| s + l90 + m <= h);
                if left <= l90 + m && !in_time {
                    return true;
                }
            }
        }
        // Freshness: stay closed-loop, the window's queries spread over a round trip.
        let w = self.window();
        if w == 1 {
            return out == 0;
        }
        let period = l50.div_ceil(w as u64).max(1);
        out < w && self.last_sent.is_none_or(|s| step >= s + period)
    }

    /// The observation of `step` was sent at `now_ns`.
    pub fn sent(&mut self, step: u64, now_ns: u64) {
        self.in_flight.insert(step, now_ns);
        self.last_sent = Some(step);
    }

    /// The query for `step` failed (no server, an error reply, a timeout).
    pub fn failed(&mut self, step: u64) {
        if self.in_flight.remove(&step).is_some() {
            self.failures_in_a_row += 1;
        }
    }

    /// The observation of `step` was never sent after all (the camera skipped or failed the
    /// frame): not the server's failure.
    pub fn withdraw(&mut self, step: u64) {
        self.in_flight.remove(&step);
    }

    /// File `reply`, which answered an observation whose frame was captured at neck pose
    /// `obs_neck`; `first_step` is the first policy step that can use it (the next one to be
    /// executed), `now_ns` the time it is filed.
    pub fn insert(
        &mut self,
        reply: &PolicyOutput,
        obs_neck: NeckPose,
        first_step: u64,
        now_ns: u64,
    ) -> Filed {
        let s = reply.step;
        let Some(sent_ns) = self.in_flight.remove(&s) else {
            if self.answered.contains(&s) {
                self.stats.replies_duplicate += 1;
                return Filed::Duplicate;
            }
            self.stats.replies_unsolicited += 1;
            return Filed::Unsolicited;
        };
        self.answered.insert(s);
        let keep_from = s.saturating_sub(ANSWERED_KEPT);
        while self.answered.first().is_some_and(|&a| a < keep_from) {
            self.answered.pop_first();
        }
        self.failures_in_a_row = 0;
        self.rtt.record(
            first_step.saturating_sub(s),
            now_ns.saturating_sub(sent_ns),
            u64::from(reply.timings.total_us) * 1000,
        );
        self.last_reply_ns = self.last_reply_ns.max(now_ns);
        self.stalled = false;
        if self.cfg.blend == ensemble::Blend::Sync {
            return self.file_sync(reply, obs_neck, first_step);
        }
        let end = s + reply.arm_chunk.len().max(reply.neck_chunk.len()) as u64;
        if self.last_executed.is_some_and(|e| end <= e) {
            self.stats.replies_stale += 1;
            return Filed::Stale;
        }
        self.arm.insert(s, reply.arm_chunk.clone());
        self.last_arm_chunk_len = reply.arm_chunk.len();
        if !reply.neck_chunk.is_empty() {
            let targets = integrate_neck(obs_neck, &reply.neck_chunk);
            if let Some(&last) = targets.last()
                && self.neck_end.is_none_or(|(o, _, _)| s >= o)
            {
                self.neck_end = Some((s, s + targets.len() as u64, last));
            }
            self.neck.insert(s, targets);
        }
        self.stats.replies += 1;
        Filed::Filed
    }

    /// Synchronous execution: the reply replaces the chunk in hand, its entry 0 the action
    /// for `first_step` (the robot held still while it was out), cut to
    /// [`ensemble::SYNC_HORIZON`] entries.
    fn file_sync(&mut self, reply: &PolicyOutput, obs_neck: NeckPose, first_step: u64) -> Filed {
        let base = first_step.saturating_sub(1);
        let h = ensemble::SYNC_HORIZON;
        self.arm.clear();
        self.neck.clear();
        self.neck_end = None;
        self.arm
            .insert(base, reply.arm_chunk.iter().take(h).copied().collect());
        if !reply.neck_chunk.is_empty() {
            let targets = integrate_neck(obs_neck, &reply.neck_chunk);
            let targets: Vec<[f32; 2]> = targets.into_iter().take(h).collect();
            if let Some(&last) = targets.last() {
                self.neck_end = Some((base, base + targets.len() as u64, last));
            }
            self.neck.insert(base, targets);
        }
        self.stats.replies += 1;
        Filed::Filed
    }

    /// Whether the server is gone (counts the transition and drops every chunk).
    pub fn check_stall(&mut self, now_ns: u64) -> bool {
        if self.stalled {
            return true;
        }
        let st = &self.cfg.stall;
        let why = if !self.server_alive {
            Some(&mut self.stats.stalls_liveliness)
        } else if self.failures_in_a_row >= st.failures_in_a_row.max(1) {
            Some(&mut self.stats.stalls_failures)
        } else {
            let allowance = match self.rtt.ns_p90() {
                Some(p90) => p90
                    .saturating_mul(4)
                    .clamp(st.silence_min_ns, st.silence_max_ns),
                None => st.first_reply_ns,
            };
            let oldest = self.in_flight.values().min().copied();
            let silent = oldest.is_some_and(|sent| {
                now_ns.saturating_sub(sent.max(self.last_reply_ns)) > allowance
            });
            silent.then_some(&mut self.stats.stalls_silence)
        };
        let Some(counter) = why else {
            return false;
        };
        *counter += 1;
        self.stats.stalls += 1;
        self.stalled = true;
        // A dead server's plan is not executed open-loop; what is in flight is given up.
        self.arm.clear();
        self.neck.clear();
        self.neck_end = None;
        self.in_flight.clear();
        self.failures_in_a_row = 0;
        self.rtt.restart();
        self.in_gap = false;
        true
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
        if self.last_executed.is_some_and(|e| step <= e) {
            self.stats.repeats += 1;
            return StepAction::Hold(HoldReason::Repeat);
        }
        self.last_executed = Some(step);
        if self.check_stall(now_ns) {
            self.stats.uncovered += 1;
            return StepAction::Hold(HoldReason::Stalled);
        }
        let arm_pose = self.arm.action_at(step);
        let mut neck = self.neck.action_at(step);
        self.arm.prune(step);
        self.neck.prune(step);
        let Some(arm_pose) = arm_pose else {
            self.stats.uncovered += 1;
            // Nothing filed since the reset (not even a stale reply): still waiting.
            if self.answered.is_empty() {
                self.stats.waiting += 1;
                return StepAction::Hold(HoldReason::Waiting);
            }
            if !self.in_gap {
                self.stats.gaps += 1;
                self.in_gap = true;
            }
            return StepAction::Hold(HoldReason::Gap);
        };
        self.in_gap = false;
        if neck.is_none()
            && let Some((_, last, target)) = self.neck_end
            && step > last
            && step <= last + self.cfg.neck_endpoint_steps
        {
            self.stats.neck_endpoint += 1;
            neck = Some(target);
        }
        let arm = match Pose10::from_array(&arm_pose.map(f64::from)) {
            Err(_) => {
                self.stats.bad_rotation += 1;
                None
            }
            Ok(pose) => match ik(&pose.isometry(), current_q) {
                Ok(q) => Some((q, pose.gripper)),
                Err(_) => {
                    self.stats.ik_failures += 1;
                    None
                }
            },
        };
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

    const FRAME: u64 = 33_333_333;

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

    fn arm_x(a: StepAction) -> Option<f64> {
        match a {
            StepAction::Act {
                arm: Some((q, _)), ..
            } => Some(q[0]),
            _ => None,
        }
    }

    /// Ask for `step`, then file its reply at `first_step`.
    fn answer(ex: &mut ChunkExecutor, r: &PolicyOutput, first_step: u64) -> Filed {
        ex.sent(r.step, r.step * FRAME);
        ex.insert(r, NeckPose::default(), first_step, first_step * FRAME)
    }

    #[test]
    fn late_replies_align_and_ensemble_by_hand() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        let n0 = NeckPose::new(0.1, 0.5);
        ex.sent(0, 0);
        ex.sent(1, 1);
        // Obs 0's reply arrives after obs 1's (late); both cover step 2.
        let r1 = reply(1, vec![pose(2.0, 1.0); 3], vec![[0.01, 0.0]; 3]);
        assert_eq!(ex.insert(&r1, n0, 2, 10), Filed::Filed);
        let r0 = reply(0, vec![pose(1.0, 0.0); 3], vec![[0.0, -0.1]; 3]);
        assert_eq!(ex.insert(&r0, n0, 2, 20), Filed::Filed);
        let mut ex2 = ex.clone();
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
        assert!((arm_x(ex2.step(1, 30, &[0.0; 6], &fake_ik)).unwrap() - 1.0).abs() < 1e-6);
    }

    /// The agent's loop in lockstep with replies `delay` steps late: per step, file what is
    /// due, execute, then ask if the executor wants to. Entry `i` of the reply to step `p` is
    /// `p * 100 + i` in x, so each executed value says which reply and entry it came from.
    fn run_loop(cfg: ExecutorConfig, delay: u64, steps: u64) -> (Vec<Option<f64>>, Vec<u64>) {
        let mut ex = ChunkExecutor::new(cfg, 0);
        let (mut asked, mut out, mut pending) = (Vec::new(), Vec::new(), Vec::new());
        for t in 0..steps {
            let due: Vec<u64> = pending.iter().copied().filter(|&p| t > p + delay).collect();
            pending.retain(|&p| t <= p + delay);
            for p in due {
                let arm = (0..50).map(|i| pose((p * 100 + i) as f32, 0.0)).collect();
                let neck = vec![[0.01, 0.0]; 10];
                ex.insert(&reply(p, arm, neck), NeckPose::default(), t, t * FRAME);
            }
            out.push(arm_x(ex.step(t, t * FRAME, &[0.0; 6], &fake_ik)));
            if ex.want_query(t) {
                ex.sent(t, t * FRAME);
                asked.push(t);
                pending.push(t);
            }
        }
        (out, asked)
    }

    #[test]
    fn synchronous_execution_runs_one_chunk_from_its_filing_then_waits_for_the_next() {
        let sync = ExecutorConfig {
            blend: ensemble::Blend::Sync,
            ..ExecutorConfig::default()
        };
        let h = ensemble::SYNC_HORIZON as u64;
        // No latency: a query every `h` steps, every step covered, each chunk from entry 0.
        let (out, asked) = run_loop(sync, 0, 1 + 3 * h);
        assert_eq!(asked, vec![0, h, 2 * h, 3 * h]);
        assert_eq!(out[0], None, "before the first reply");
        for t in 1..=3 * h {
            let p = (t - 1) / h * h;
            assert_eq!(
                out[t as usize],
                Some((p * 100 + (t - 1 - p)) as f64),
                "step {t}"
            );
        }
        // 4 steps late: the robot holds 4 steps per cycle, then runs the chunk from entry 0
        // (re-based to the step it was filed at), never an entry twice or out of order.
        let k = 4;
        let (out, asked) = run_loop(sync, k, 3 * (h + k) + 1);
        let cycle = h + k;
        assert_eq!(asked, vec![0, cycle, 2 * cycle, 3 * cycle]);
        for (t, x) in out.iter().enumerate() {
            let t = t as u64;
            let in_cycle = t % cycle;
            let p = t / cycle * cycle;
            match in_cycle {
                // Steps 1..=k of a cycle: the query is out, nothing covers the step.
                c if (1..=k).contains(&c) => assert_eq!(*x, None, "step {t}"),
                // Then entry 0, 1, … of the reply to the cycle's first step.
                c if c > k => assert_eq!(*x, Some((p * 100 + (c - k - 1)) as f64), "step {t}"),
                // The cycle's first step runs the previous chunk's last entry.
                _ if t > 0 => {
                    assert_eq!(*x, Some(((p - cycle) * 100 + h - 1) as f64), "step {t}")
                }
                _ => assert_eq!(*x, None),
            }
        }
        // The ensemble, by contrast, keeps asking ahead and never leaves a step uncovered
        // after the first reply.
        let (out, asked) = run_loop(ExecutorConfig::default(), k, 3 * (h + k) + 1);
        assert!(out[(k + 1) as usize..].iter().all(Option::is_some));
        assert!(asked.len() > 4);
    }

    #[test]
    fn lerobots_client_asks_when_half_a_chunk_is_left_and_merges_point_three_point_seven() {
        let lerobot = ExecutorConfig {
            blend: ensemble::Blend::Lerobot,
            ..ExecutorConfig::default()
        };
        // No latency, 50-step chunks: the first query at once, then one whenever 25 steps or
        // fewer are queued (the reply to step p covers p+1..=p+50: asked again at p+25).
        let (out, asked) = run_loop(lerobot, 0, 101);
        assert_eq!(asked, vec![0, 25, 50, 75, 100]);
        assert!(
            out[1..].iter().all(Option::is_some),
            "never uncovered after the first"
        );
        // Step 30 is covered by the replies to 0 (entry 29: 29) and 25 (entry 4: 2504):
        // 0.3 queued + 0.7 new.
        let want = 0.3 * 29.0 + 0.7 * 2504.0;
        assert!((out[30].unwrap() - want).abs() < 1e-2, "{:?}", out[30]);
        // 4 steps late the trigger is the same (it counts the queue, not the latency).
        let (_, asked) = run_loop(lerobot, 4, 101);
        assert_eq!(asked[..3], [0, 25, 50]);
    }

    #[test]
    fn covered_steps_act_however_long_no_reply_has_come() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        assert_eq!(
            ex.step(0, 0, &[0.0; 6], &fake_ik),
            StepAction::Hold(HoldReason::Waiting)
        );
        answer(&mut ex, &reply(0, vec![pose(1.0, 0.0); 50], vec![]), 1);
        // 49 steps over 1.6 s without another reply (the watchdog is 200 ms): all acted.
        for t in 1..50 {
            assert!(
                arm_x(ex.step(t, t * FRAME, &[0.0; 6], &fake_ik)).is_some(),
                "{t}"
            );
        }
        let s = ex.stats();
        assert_eq!((s.steps, s.uncovered, s.waiting, s.stalls), (49, 1, 1, 0));
        // Past the chunk: a gap (counted once), not a stall.
        for t in 51..55 {
            assert_eq!(
                ex.step(t, t * FRAME, &[0.0; 6], &fake_ik),
                StepAction::Hold(HoldReason::Gap)
            );
        }
        assert_eq!((ex.stats().gaps, ex.stats().stalls), (1, 0));
        assert!(!ex.stalled());
        // The next covering reply resumes.
        answer(&mut ex, &reply(54, vec![pose(2.0, 0.0); 50], vec![]), 55);
        assert_eq!(
            arm_x(ex.step(55, 55 * FRAME, &[0.0; 6], &fake_ik)),
            Some(2.0)
        );
    }

    #[test]
    fn failures_in_a_row_and_lost_liveliness_stall_and_drop_the_chunks() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        answer(&mut ex, &reply(0, vec![pose(1.0, 0.0); 50], vec![]), 1);
        assert!(arm_x(ex.step(1, FRAME, &[0.0; 6], &fake_ik)).is_some());
        for s in 1..=3 {
            ex.sent(s, s * FRAME);
            ex.failed(s);
        }
        // Still covered, but the server is gone: hold, and the plan is dropped.
        assert_eq!(
            ex.step(4, 4 * FRAME, &[0.0; 6], &fake_ik),
            StepAction::Hold(HoldReason::Stalled)
        );
        assert!(ex.stalled());
        assert_eq!(ex.stats().stalls_failures, 1);
        // A reply to a query sent before the stall is not taken; one sent after it is.
        ex.sent(5, 5 * FRAME);
        assert_eq!(
            ex.insert(
                &reply(2, vec![pose(3.0, 0.0); 50], vec![]),
                NeckPose::default(),
                6,
                0
            ),
            Filed::Unsolicited
        );
        assert!(ex.stalled());
        ex.insert(
            &reply(5, vec![pose(4.0, 0.0); 50], vec![]),
            NeckPose::default(),
            6,
            6 * FRAME,
        );
        assert!(!ex.stalled());
        assert_eq!(arm_x(ex.step(6, 6 * FRAME, &[0.0; 6], &fake_ik)), Some(4.0));
        // Liveliness lost: stalled even while covered.
        ex.set_server_alive(false);
        assert_eq!(
            ex.step(7, 7 * FRAME, &[0.0; 6], &fake_ik),
            StepAction::Hold(HoldReason::Stalled)
        );
        assert_eq!((ex.stats().stalls, ex.stats().stalls_liveliness), (2, 1));
    }

    #[test]
    fn silence_far_beyond_the_round_trip_stalls() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        // Warm-up (2) and 3 samples at 100 ms: p90 100 ms → the allowance is the 1 s floor.
        for s in 0..5u64 {
            ex.sent(s, s * FRAME);
            ex.insert(
                &reply(s, vec![pose(1.0, 0.0); 50], vec![]),
                NeckPose::default(),
                s + 3,
                s * FRAME + 100_000_000,
            );
        }
        assert_eq!(ex.rtt().ns_p90(), Some(100_000_000));
        ex.sent(10, 10 * FRAME);
        let t0 = 10 * FRAME;
        assert!(!ex.check_stall(t0 + 900_000_000));
        assert!(ex.check_stall(t0 + 1_100_000_000));
        assert_eq!(ex.stats().stalls_silence, 1);
        // Nothing outstanding: silence alone is no stall.
        let mut quiet = ChunkExecutor::new(ExecutorConfig::default(), 0);
        assert!(!quiet.check_stall(60_000_000_000));
    }

    #[test]
    fn out_of_order_duplicate_stale_and_repeated_steps() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        for s in [0, 1, 2] {
            ex.sent(s, 0);
        }
        // Replies 2, 0, 1 (out of order) give what 0, 1, 2 give.
        let rs: Vec<_> = (0..3)
            .map(|s| reply(s, vec![pose(s as f32, 0.0); 10], vec![]))
            .collect();
        let mut in_order = ex.clone();
        for r in &rs {
            in_order.insert(r, NeckPose::default(), 3, 0);
        }
        for i in [2, 0, 1] {
            assert_eq!(ex.insert(&rs[i], NeckPose::default(), 3, 0), Filed::Filed);
        }
        // A second reply for step 1 does not replace the first.
        let dup = reply(1, vec![pose(9.0, 0.0); 10], vec![]);
        assert_eq!(ex.insert(&dup, NeckPose::default(), 3, 0), Filed::Duplicate);
        // Never asked.
        let never = reply(7, vec![pose(9.0, 0.0); 10], vec![]);
        assert_eq!(
            ex.insert(&never, NeckPose::default(), 3, 0),
            Filed::Unsolicited
        );
        for t in 3..14 {
            assert_eq!(
                ex.step(t, 0, &[0.0; 6], &fake_ik),
                in_order.step(t, 0, &[0.0; 6], &fake_ik),
                "step {t}"
            );
        }
        // Executed once only.
        assert_eq!(
            ex.step(13, 0, &[0.0; 6], &fake_ik),
            StepAction::Hold(HoldReason::Repeat)
        );
        // Wholly in the past when it comes: a round trip sample, nothing filed.
        ex.sent(3, 0);
        let old = reply(3, vec![pose(5.0, 0.0); 10], vec![]);
        assert_eq!(ex.insert(&old, NeckPose::default(), 14, 0), Filed::Stale);
        let s = ex.stats();
        assert_eq!(
            (
                s.replies,
                s.replies_duplicate,
                s.replies_unsolicited,
                s.replies_stale,
                s.repeats
            ),
            (3, 1, 1, 1, 1)
        );
    }

    /// A server whose replies take `12 ± 3` steps (deterministic pattern), in lockstep terms:
    /// after the first chunk no step is uncovered, and no more than the window is in flight.
    #[test]
    fn ask_ahead_keeps_the_arm_covered_at_a_latency_of_twelve_steps() {
        let cfg = ExecutorConfig {
            ask: AskAhead {
                use_server_share: false,
                initial_rtt_steps: 13,
                ..AskAhead::default()
            },
            ..ExecutorConfig::default()
        };
        let mut ex = ChunkExecutor::new(cfg, 0);
        let mut due: Vec<(u64, u64)> = Vec::new(); // (filed at, step)
        let mut first_act = None;
        let mut sent = 0;
        for t in 0..600u64 {
            // File what is due before this step.
            due.sort_unstable();
            while let Some(&(at, s)) = due.first()
                && at <= t
            {
                due.remove(0);
                ex.insert(
                    &reply(s, vec![pose(1.0, 0.0); 50], vec![]),
                    NeckPose::default(),
                    t,
                    t * FRAME,
                );
            }
            let a = ex.step(t, t * FRAME, &[0.0; 6], &fake_ik);
            if first_act.is_none() && arm_x(a).is_some() {
                first_act = Some(t);
            }
            if first_act.is_some() {
                assert!(arm_x(a).is_some(), "uncovered at {t}: {a:?}");
            }
            if ex.want_query(t) {
                ex.sent(t, t * FRAME);
                sent += 1;
                let delay = 12 + [0, 3, 1, 2, 0, 3][(t % 6) as usize];
                due.push((t + delay, t));
            }
            assert!(ex.in_flight() <= 3);
        }
        assert!(first_act.is_some_and(|t| t <= 16), "{first_act:?}");
        // Closed loop: a reply every few steps, far fewer than one per step.
        assert!((100..=300).contains(&sent), "{sent} queries");
        assert_eq!(ex.stats().gaps, 0);
        assert!(ex.rtt().l90() >= 13 && ex.rtt().l90() <= 16);
    }

    #[test]
    fn an_expired_neck_chunk_leaves_its_endpoint_as_the_target() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        ex.sent(0, 0);
        // Filed 12 steps late: its 10 neck entries (steps 1..=10) have all passed.
        let r = reply(0, vec![pose(1.0, 0.0); 50], vec![[0.01, 0.02]; 10]);
        ex.insert(&r, NeckPose::new(0.0, 0.5), 12, 0);
        for t in 12..=40 {
            let StepAction::Act { neck, .. } = ex.step(t, 0, &[0.0; 6], &fake_ik) else {
                panic!()
            };
            let n = neck.expect("the endpoint");
            assert!(
                (n.yaw - 0.1).abs() < 1e-6 && (n.pitch - 0.7).abs() < 1e-6,
                "{n:?}"
            );
        }
        // 30 steps past the chunk's end: the neck keeps its last target.
        let StepAction::Act { neck, .. } = ex.step(41, 0, &[0.0; 6], &fake_ik) else {
            panic!()
        };
        assert!(neck.is_none());
        assert_eq!(ex.stats().neck_endpoint, 29);
    }

    #[test]
    fn unreachable_and_degenerate_poses_are_counted_not_commanded() {
        let mut ex = ChunkExecutor::new(ExecutorConfig::default(), 0);
        let mut degenerate = pose(0.0, 0.0);
        degenerate[3..9].fill(0.0);
        answer(
            &mut ex,
            &reply(0, vec![degenerate; 2], vec![[0.0, 0.1]; 2]),
            1,
        );
        let StepAction::Act { arm, neck } = ex.step(1, 2, &[0.0; 6], &fake_ik) else {
            panic!()
        };
        assert!(arm.is_none() && neck.is_some());
        assert_eq!(ex.stats().bad_rotation, 1);
        let fail = |_: &Isometry3<f64>, _: &[f64; 6]| Err(IkError::NonFinite);
        answer(&mut ex, &reply(1, vec![pose(1.0, 0.0); 2], vec![]), 2);
        let StepAction::Act { arm, .. } = ex.step(2, 4, &[0.0; 6], &fail) else {
            panic!()
        };
        assert!(arm.is_none());
        assert_eq!(ex.stats().ik_failures, 1);
    }
}
