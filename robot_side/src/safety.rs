//! The safety layer: the only way a command reaches the hardware.
//!
//! Every command source (teleoperation, policy) hands its targets to [`Safety`]; the control
//! loop asks it each tick for the setpoints to send ([`Safety::tick`]). It enforces, in order:
//! - **e-stop**: latched by an `Engage`, cleared only by an explicit `Reset`; while latched every
//!   motion command is refused and the setpoints freeze where the robot is;
//! - **finite numbers**: a command with NaN/inf anywhere is rejected whole;
//! - **joint position limits**: an arm target outside the limits is rejected whole;
//! - **workspace**: an arm target is rejected when its tool point lies below the desk surface
//!   (plus a margin) or outside the workspace box, or when any point of the arm's body (the
//!   elbow, the wrists, the flange, the links' midpoints, the tool point:
//!   `Ur5::body_points_world`) lies inside the keep-out box around the torso and neck; each
//!   interpolated setpoint is checked again before it is sent (a setpoint that would go deeper
//!   into a violation is refused, so an arm started outside the workspace can still leave it);
//! - **neck limits**: neck targets are clamped into yaw ±1.2, pitch 0..1.2 (a person's head goes
//!   further than the robot's neck; clamping is the expected behaviour);
//! - **velocity limits**: setpoints move towards their targets at most `max_speed · dt` per tick
//!   (arm joints and neck), so a far target is approached, never jumped to;
//! - **watchdog**: in teleop or policy mode, no fresh command within `watchdog` → hold until the
//!   next command;
//! - **decelerating holds**: a hold (the watchdog's, or a command source's [`Safety::hold`])
//!   brings every joint and the neck to rest within the acceleration limits
//!   (`arm_max_accel`, `neck_max_accel`), then holds there; the next accepted command resumes
//!   from where the robot stopped with its speed ramped up within the same limits. An e-stop and
//!   the switch to [`Mode::Hold`] still freeze at once.
//!
//! Each refusal or change is counted in [`SafetyCounters`] and flagged in the state's fault
//! bits. The layer is pure logic (no I/O, no clocks of its own): time comes in as arguments, so
//! it is tested exactly.

use kubi_protocol::geometry::{NECK_PITCH_MAX, NECK_PITCH_MIN, NECK_YAW_LIMIT};
use kubi_protocol::messages::{EStop, EStopAction, Mode, NeckPose, SafetyCounters, faults};
use nalgebra::Vector3;

pub use kubi_robot_model::kinematics::{ARM_BODY_POINTS, JointLimits};

/// Configuration of the safety layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// Joint position limits and the setpoint speed limit per joint.
    pub arm: JointLimits,
    /// Largest neck setpoint speed, rad/s (yaw and pitch).
    pub neck_max_speed: f64,
    /// Lowest allowed tool-point height (world z, metres): the desk surface plus a margin.
    pub min_tool_z: f64,
    /// The box the tool point must stay in (world, metres; [`Aabb::EVERYWHERE`]: no box).
    pub workspace: Aabb,
    /// A box no point of the arm's body may enter: the torso, neck and head with a margin
    /// (world, metres; `None`: none).
    pub keep_out: Option<Aabb>,
    /// No fresh command for this long (ns) in teleop/policy mode → hold.
    pub watchdog_ns: u64,
    /// Joint acceleration limit of a hold's deceleration and of the ramp when motion resumes,
    /// rad/s² per joint. UR publishes none (its controller limits torques); 5 rad/s² is the
    /// value of UR's own ROS 2 MoveIt configuration, "chosen conservatively".
    pub arm_max_accel: [f64; 6],
    /// The neck's acceleration limit in a hold and on resume, rad/s² (yaw and pitch).
    pub neck_max_accel: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            // The UR5's own range, at a teleoperation speed of 1.5 rad/s (the UR5 does π).
            arm: JointLimits {
                max_velocity: [1.5; 6],
                ..JointLimits::UR5
            },
            neck_max_speed: 3.0,
            min_tool_z: 0.0,
            workspace: Aabb::EVERYWHERE,
            keep_out: None,
            watchdog_ns: 200_000_000,
            arm_max_accel: [5.0; 6],
            neck_max_accel: 20.0,
        }
    }
}

/// Where a hold is: bringing the setpoints to rest, or at rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldPhase {
    /// Not holding.
    None,
    /// Slowing down within the acceleration limits.
    Decelerating,
    /// At rest where the deceleration ended.
    Held,
}

/// An axis-aligned box, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Aabb {
    /// All of space (no workspace box).
    pub const EVERYWHERE: Aabb = Aabb {
        min: [f64::NEG_INFINITY; 3],
        max: [f64::INFINITY; 3],
    };

    /// A box; `min` must be below `max` on every axis (and finite or infinite, not NaN).
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Option<Aabb> {
        (0..3).all(|i| min[i] < max[i]).then_some(Aabb { min, max })
    }

    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    /// How far `p` is outside the box (0 inside), metres.
    pub fn outside_by(&self, p: &Vector3<f64>) -> f64 {
        (0..3)
            .map(|i| (self.min[i] - p[i]).max(p[i] - self.max[i]).max(0.0))
            .map(|d| d * d)
            .sum::<f64>()
            .sqrt()
    }

    /// How deep `p` is inside the box (0 outside): its distance to the nearest face, metres.
    pub fn inside_by(&self, p: &Vector3<f64>) -> f64 {
        (0..3)
            .map(|i| (p[i] - self.min[i]).min(self.max[i] - p[i]))
            .fold(f64::INFINITY, f64::min)
            .max(0.0)
    }
}

/// Points along the arm's body, world frame, the tool point last
/// (`kubi_robot_model::kinematics::Ur5::body_points_world`).
pub type BodyPoints = [Vector3<f64>; ARM_BODY_POINTS];

/// Forward kinematics of the arm's body points, for the workspace and keep-out checks.
pub type BodyPointsFn = Box<dyn Fn(&[f64; 6]) -> BodyPoints + Send>;

/// A [`BodyPointsFn`] that knows only the tool point (every body point is the tool point):
/// enough where no keep-out box is set.
pub fn tool_point_only(f: impl Fn(&[f64; 6]) -> Vector3<f64> + Send + 'static) -> BodyPointsFn {
    Box::new(move |q| [f(q); ARM_BODY_POINTS])
}

/// A command from any source, already parsed (teleop messages map onto it 1:1; the policy
/// executor produces it from chunks).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub arm_joints: Option<[f64; 6]>,
    pub gripper: Option<f64>,
    pub neck: Option<NeckPose>,
}

/// What happened to a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Taken as it is.
    Accepted,
    /// Taken after clamping (neck range, gripper range).
    Clamped,
    /// Refused whole; the robot keeps its previous targets.
    Rejected(Rejection),
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    EStopLatched,
    NonFinite,
    JointLimit,
    Workspace,
    /// The source does not drive the robot in the current mode.
    WrongMode,
}

/// Setpoints for the hardware this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoints {
    pub arm: [f64; 6],
    pub gripper: f64,
    pub neck: NeckPose,
}

/// The safety layer's state.
pub struct Safety {
    cfg: SafetyConfig,
    body_points: BodyPointsFn,
    mode: Mode,
    estop: bool,
    /// Where the layer is taking the robot (accepted targets).
    target: Setpoints,
    /// What was sent last tick (moves towards `target` at limited speed).
    setpoint: Setpoints,
    last_command_ns: Option<u64>,
    watchdog_holding: bool,
    /// The phase of the current hold ([`HoldPhase::None`] unless `watchdog_holding`).
    hold_phase: HoldPhase,
    /// The setpoints' own velocities (Δ per tick / dt): arm joints, neck yaw and pitch.
    velocity: [f64; 6],
    neck_velocity: [f64; 2],
    /// Motion resumed after a hold: speeds grow within the acceleration limits until no
    /// joint is limited by that any more.
    ramping: bool,
    last_tick_ns: Option<u64>,
    counters: SafetyCounters,
    faults: u32,
}

impl std::fmt::Debug for Safety {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Safety")
            .field("mode", &self.mode)
            .field("estop", &self.estop)
            .field("target", &self.target)
            .field("setpoint", &self.setpoint)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn finite(c: &Command) -> bool {
    c.arm_joints.is_none_or(|j| j.iter().all(|v| v.is_finite()))
        && c.gripper.is_none_or(f64::is_finite)
        && c.neck
            .is_none_or(|n| n.yaw.is_finite() && n.pitch.is_finite())
}

/// One axis of a decelerating hold: the speed shrinks by at most `a·dt`, towards 0.
fn decelerate(v: f64, accel: f64, dt: f64) -> f64 {
    v - v.signum() * v.abs().min(accel * dt)
}

/// One axis tracking its target: the step of [`step_towards`], and while `ramping` a speed at
/// most `a·dt` above the last tick's. Returns the new value, whether the speed limit clamped
/// it, and whether the ramp did.
fn track(
    from: f64,
    to: f64,
    v_prev: f64,
    max_speed: f64,
    accel: f64,
    dt: f64,
    ramping: bool,
) -> (f64, bool, bool) {
    let (next, clamped) = step_towards(from, to, max_speed * dt);
    if !ramping || dt <= 0.0 {
        return (next, clamped, false);
    }
    let allowed = (v_prev.abs() + accel * dt).min(max_speed) * dt;
    let d = next - from;
    if d.abs() > allowed {
        (from + allowed.copysign(d), clamped, true)
    } else {
        (next, clamped, false)
    }
}

fn step_towards(from: f64, to: f64, max_step: f64) -> (f64, bool) {
    let d = to - from;
    if d.abs() <= max_step {
        (to, false)
    } else {
        (from + max_step.copysign(d), true)
    }
}

impl Safety {
    /// Start holding at the measured `current` pose, in [`Mode::Hold`].
    pub fn new(cfg: SafetyConfig, body_points: BodyPointsFn, current: Setpoints) -> Self {
        Safety {
            cfg,
            body_points,
            mode: Mode::Hold,
            estop: false,
            target: current,
            setpoint: current,
            last_command_ns: None,
            watchdog_holding: false,
            hold_phase: HoldPhase::None,
            velocity: [0.0; 6],
            neck_velocity: [0.0; 2],
            ramping: false,
            last_tick_ns: None,
            counters: SafetyCounters::default(),
            faults: 0,
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn estop_latched(&self) -> bool {
        self.estop
    }

    pub fn counters(&self) -> SafetyCounters {
        self.counters
    }

    /// Record how many payloads on the command keys have failed to decode so far (the link
    /// counts them; the total is reported in the state's safety counters).
    pub fn set_malformed_total(&mut self, total: u64) {
        self.counters.malformed = total;
    }

    /// [`faults`] bits for the state message.
    pub fn faults(&self) -> u32 {
        let mut f = self.faults;
        if self.estop {
            f |= faults::ESTOP_LATCHED;
        }
        if self.watchdog_holding {
            f |= faults::WATCHDOG_HOLD;
        }
        f
    }

    /// Switch mode. Refused (returns false) while the e-stop is latched, except to Hold.
    /// Entering any mode re-bases the targets on the current setpoint, so nothing stale moves.
    pub fn set_mode(&mut self, mode: Mode, now_ns: u64) -> bool {
        if self.estop && mode != Mode::Hold {
            self.counters.estop_refused += 1;
            return false;
        }
        self.mode = mode;
        self.freeze();
        self.last_command_ns = Some(now_ns);
        self.watchdog_holding = false;
        true
    }

    /// A command source says it has nothing for now (no policy chunk covers the step, or the
    /// server is gone): hold now, exactly as the watchdog would (counted, flagged,
    /// decelerating within the acceleration limits), until the next accepted command.
    pub fn hold(&mut self) {
        if matches!(self.mode, Mode::Teleop | Mode::Policy) && !self.watchdog_holding {
            self.enter_hold();
        }
    }

    /// A command source is waiting for its first command and the robot is at rest: keep it
    /// there without a hold being counted (the watchdog is fed; a moving robot is held
    /// instead, [`Safety::hold`]).
    pub fn keep_still(&mut self, now_ns: u64) {
        if !matches!(self.mode, Mode::Teleop | Mode::Policy) || self.watchdog_holding {
            return;
        }
        if self.moving() {
            self.enter_hold();
        } else {
            self.target.arm = self.setpoint.arm;
            self.target.neck = self.setpoint.neck;
            self.last_command_ns = Some(now_ns);
        }
    }

    /// Whether any setpoint moved on the last tick.
    pub fn moving(&self) -> bool {
        self.velocity
            .iter()
            .chain(&self.neck_velocity)
            .any(|v| *v != 0.0)
    }

    /// The phase of the current hold.
    pub fn hold_phase(&self) -> HoldPhase {
        self.hold_phase
    }

    fn enter_hold(&mut self) {
        self.watchdog_holding = true;
        self.counters.watchdog_holds += 1;
        self.hold_phase = if self.moving() {
            HoldPhase::Decelerating
        } else {
            HoldPhase::Held
        };
        self.target.arm = self.setpoint.arm;
        self.target.neck = self.setpoint.neck;
    }

    /// Stop at once (e-stop, Hold mode): no deceleration.
    fn freeze(&mut self) {
        self.target = self.setpoint;
        self.velocity = [0.0; 6];
        self.neck_velocity = [0.0; 2];
        self.hold_phase = HoldPhase::None;
        self.ramping = false;
    }

    /// Start again from `current` (the hardware's readings after it recovered from a fault):
    /// targets and setpoints there, at rest, in [`Mode::Hold`] — so no setpoint from before the
    /// fault is chased when the hardware comes back.
    pub fn resync(&mut self, current: Setpoints) {
        self.setpoint = current;
        self.mode = Mode::Hold;
        self.watchdog_holding = false;
        self.freeze();
    }

    /// Handle an e-stop message. Engage latches and freezes; Reset clears the latch into Hold.
    pub fn estop(&mut self, msg: &EStop) {
        match msg.action {
            EStopAction::Engage => {
                self.estop = true;
                self.mode = Mode::Hold;
                self.freeze();
            }
            EStopAction::Reset => {
                self.estop = false;
                self.mode = Mode::Hold;
                self.freeze();
            }
        }
    }

    /// Offer a command from `source` (the mode it belongs to) at `now_ns`.
    pub fn command(&mut self, source: Mode, cmd: &Command, now_ns: u64) -> Verdict {
        let verdict = self.judge(source, cmd, now_ns);
        self.faults &= !(faults::LAST_COMMAND_REJECTED | faults::LAST_COMMAND_CLAMPED);
        match verdict {
            Verdict::Rejected(_) => self.faults |= faults::LAST_COMMAND_REJECTED,
            Verdict::Clamped => self.faults |= faults::LAST_COMMAND_CLAMPED,
            Verdict::Accepted => {}
        }
        verdict
    }

    fn judge(&mut self, source: Mode, cmd: &Command, now_ns: u64) -> Verdict {
        if self.estop {
            self.counters.estop_refused += 1;
            return Verdict::Rejected(Rejection::EStopLatched);
        }
        if source != self.mode || source == Mode::Hold {
            return Verdict::Rejected(Rejection::WrongMode);
        }
        if !finite(cmd) {
            self.counters.non_finite += 1;
            return Verdict::Rejected(Rejection::NonFinite);
        }
        if let Some(q) = &cmd.arm_joints {
            let l = &self.cfg.arm;
            if (0..6).any(|i| q[i] < l.min[i] || q[i] > l.max[i]) {
                self.counters.joint_limit += 1;
                return Verdict::Rejected(Rejection::JointLimit);
            }
            if self.violation(q) > 0.0 {
                self.counters.workspace += 1;
                return Verdict::Rejected(Rejection::Workspace);
            }
        }
        // Accepted (possibly clamped): a fresh command feeds the watchdog and ends a hold; the
        // motion resumes from where the hold brought the robot, its speed ramped up.
        self.last_command_ns = Some(now_ns);
        if self.watchdog_holding {
            self.watchdog_holding = false;
            self.hold_phase = HoldPhase::None;
            self.ramping = true;
            self.target.arm = self.setpoint.arm;
            self.target.neck = self.setpoint.neck;
        }
        let mut clamped = false;
        if let Some(q) = cmd.arm_joints {
            self.target.arm = q;
        }
        if let Some(g) = cmd.gripper {
            let c = g.clamp(0.0, 1.0);
            clamped |= c != g;
            self.target.gripper = c;
        }
        if let Some(n) = cmd.neck {
            let c = NeckPose::new(
                n.yaw.clamp(-NECK_YAW_LIMIT, NECK_YAW_LIMIT),
                n.pitch.clamp(NECK_PITCH_MIN, NECK_PITCH_MAX),
            );
            if c != n {
                self.counters.neck_clamped += 1;
                clamped = true;
            }
            self.target.neck = c;
        }
        if clamped {
            Verdict::Clamped
        } else {
            Verdict::Accepted
        }
    }

    /// The setpoints to send now. Applies the watchdog, then moves each setpoint towards its
    /// target within the speed limits, checking the workspace of the arm's next setpoint.
    pub fn tick(&mut self, now_ns: u64) -> Setpoints {
        let dt = self
            .last_tick_ns
            .map(|t| now_ns.saturating_sub(t) as f64 * 1e-9)
            .unwrap_or(0.0)
            // A long stall (debugger, overloaded host) must not license a big jump.
            .min(0.05);
        self.last_tick_ns = Some(now_ns);

        let driving = matches!(self.mode, Mode::Teleop | Mode::Policy);
        if driving && !self.estop {
            let stale = self
                .last_command_ns
                .is_none_or(|t| now_ns.saturating_sub(t) > self.cfg.watchdog_ns);
            if stale && !self.watchdog_holding {
                self.enter_hold();
            }
        }
        if self.estop || self.mode == Mode::Hold {
            self.freeze();
        }

        let mut next = self.setpoint;
        next.gripper = self.target.gripper;
        if self.watchdog_holding && self.hold_phase == HoldPhase::Decelerating {
            self.decelerate(&mut next, dt);
        } else {
            self.approach(&mut next, dt);
        }
        if dt > 0.0 {
            for i in 0..6 {
                self.velocity[i] = (next.arm[i] - self.setpoint.arm[i]) / dt;
            }
            self.neck_velocity = [
                (next.neck.yaw - self.setpoint.neck.yaw) / dt,
                (next.neck.pitch - self.setpoint.neck.pitch) / dt,
            ];
        }
        if self.watchdog_holding {
            // The hold's own path is the target: a resume starts from where it ends.
            self.target.arm = next.arm;
            self.target.neck = next.neck;
            if self.hold_phase == HoldPhase::Decelerating && !self.moving() {
                self.hold_phase = HoldPhase::Held;
            }
        }
        self.setpoint = next;
        next
    }

    /// Tracking: each setpoint towards its target within the speed limit (and, after a hold,
    /// the acceleration ramp); the arm's next setpoint is checked against the workspace.
    fn approach(&mut self, next: &mut Setpoints, dt: f64) {
        let mut arm_clamped = false;
        let mut ramped = false;
        for i in 0..6 {
            let (v, c, r) = track(
                self.setpoint.arm[i],
                self.target.arm[i],
                self.velocity[i],
                self.cfg.arm.max_velocity[i],
                self.cfg.arm_max_accel[i],
                dt,
                self.ramping,
            );
            next.arm[i] = v;
            arm_clamped |= c;
            ramped |= r;
        }
        let neck = [
            (self.setpoint.neck.yaw, self.target.neck.yaw),
            (self.setpoint.neck.pitch, self.target.neck.pitch),
        ];
        let mut out = [0.0; 2];
        for (j, (from, to)) in neck.into_iter().enumerate() {
            let (v, _, r) = track(
                from,
                to,
                self.neck_velocity[j],
                self.cfg.neck_max_speed,
                self.cfg.neck_max_accel,
                dt,
                self.ramping,
            );
            out[j] = v;
            ramped |= r;
        }
        next.neck = NeckPose::new(out[0], out[1]);
        if self.ramping && !ramped && dt > 0.0 {
            self.ramping = false;
        }
        if arm_clamped && next.arm != self.setpoint.arm && self.faults & VELOCITY_NOTED == 0 {
            self.counters.velocity_clamped += 1;
            self.faults |= VELOCITY_NOTED;
        }
        if !arm_clamped {
            self.faults &= !VELOCITY_NOTED;
        }
        // The interpolated path may dip where neither end does: check every setpoint.
        if next.arm != self.setpoint.arm && self.worsens(&next.arm) {
            self.counters.workspace += 1;
            next.arm = self.setpoint.arm;
            self.target.arm = self.setpoint.arm;
            self.velocity = [0.0; 6];
        }
    }

    /// A decelerating hold: every speed shrinks by at most `a·dt`; a joint at its limit stops
    /// there, and a setpoint that would leave the workspace stops the arm where it is (the one
    /// abrupt stop left, counted as a workspace refusal).
    fn decelerate(&mut self, next: &mut Setpoints, dt: f64) {
        let l = &self.cfg.arm;
        for i in 0..6 {
            let v = decelerate(self.velocity[i], self.cfg.arm_max_accel[i], dt);
            let q = self.setpoint.arm[i] + v * dt;
            next.arm[i] = q.clamp(l.min[i], l.max[i]);
        }
        if next.arm != self.setpoint.arm && self.worsens(&next.arm) {
            self.counters.workspace += 1;
            next.arm = self.setpoint.arm;
        }
        let a = self.cfg.neck_max_accel;
        let yaw = self.setpoint.neck.yaw + decelerate(self.neck_velocity[0], a, dt) * dt;
        let pitch = self.setpoint.neck.pitch + decelerate(self.neck_velocity[1], a, dt) * dt;
        next.neck = NeckPose::new(
            yaw.clamp(-NECK_YAW_LIMIT, NECK_YAW_LIMIT),
            pitch.clamp(NECK_PITCH_MIN, NECK_PITCH_MAX),
        );
    }

    /// The current setpoints (what was sent last).
    pub fn setpoints(&self) -> Setpoints {
        self.setpoint
    }

    /// How far the arm at `q` is from its allowed space, metres (0: allowed): the tool point
    /// below the floor height or outside the box, plus how deep each body point is inside the
    /// keep-out box.
    pub fn violation(&self, q: &[f64; 6]) -> f64 {
        let points = (self.body_points)(q);
        let tool = &points[ARM_BODY_POINTS - 1];
        let mut v = (self.cfg.min_tool_z - tool.z).max(0.0) + self.cfg.workspace.outside_by(tool);
        if let Some(k) = &self.cfg.keep_out {
            v += points.iter().map(|p| k.inside_by(p)).sum::<f64>();
        }
        v
    }

    /// Whether moving the arm's setpoint to `next` leaves it in violation and no better off
    /// than now (an arm outside its space may move only towards it).
    fn worsens(&self, next: &[f64; 6]) -> bool {
        let v = self.violation(next);
        v > 0.0 && v >= self.violation(&self.setpoint.arm)
    }
}

/// Internal bit (never published): a velocity clamp of the current approach was already counted.
const VELOCITY_NOTED: u32 = 1 << 31;

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// A toy tool point: z = 0.5 + q[1] (so q[1] < −0.5 is "below the desk").
    fn safety() -> Safety {
        let start = Setpoints {
            arm: [0.0; 6],
            gripper: 0.0,
            neck: NeckPose::new(0.0, 0.5),
        };
        Safety::new(
            SafetyConfig::default(),
            tool_point_only(|q: &[f64; 6]| Vector3::new(0.0, 0.0, 0.5 + q[1])),
            start,
        )
    }

    fn teleop(s: &mut Safety, t: u64) {
        assert!(s.set_mode(Mode::Teleop, t));
    }

    fn arm(q1: f64) -> Command {
        Command {
            arm_joints: Some([0.0, q1, 0.0, 0.0, 0.0, 0.0]),
            ..Default::default()
        }
    }

    #[test]
    fn hold_mode_ignores_commands() {
        let mut s = safety();
        assert_eq!(
            s.command(Mode::Teleop, &arm(0.3), 0),
            Verdict::Rejected(Rejection::WrongMode)
        );
        for t in 0..10 {
            assert_eq!(s.tick(t * 8 * MS).arm, [0.0; 6]);
        }
    }

    #[test]
    fn setpoints_approach_targets_at_the_speed_limit() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        assert_eq!(s.command(Mode::Teleop, &arm(0.3), 0), Verdict::Accepted);
        let p = s.tick(8 * MS);
        // 1.5 rad/s × 8 ms = 0.012 rad
        assert!((p.arm[1] - 0.012).abs() < 1e-12, "{}", p.arm[1]);
        assert_eq!(s.counters().velocity_clamped, 1);
        let mut t = 8;
        for _ in 0..30 {
            t += 8;
            s.command(Mode::Teleop, &arm(0.3), t * MS);
            s.tick(t * MS);
        }
        assert!((s.setpoints().arm[1] - 0.3).abs() < 1e-12);
        // One approach counts once.
        assert_eq!(s.counters().velocity_clamped, 1);
    }

    #[test]
    fn non_finite_and_out_of_limit_commands_are_rejected_and_counted() {
        let mut s = safety();
        teleop(&mut s, 0);
        assert_eq!(
            s.command(Mode::Teleop, &arm(f64::NAN), 0),
            Verdict::Rejected(Rejection::NonFinite)
        );
        let inf_neck = Command {
            neck: Some(NeckPose::new(f64::INFINITY, 0.0)),
            ..Default::default()
        };
        assert_eq!(
            s.command(Mode::Teleop, &inf_neck, 0),
            Verdict::Rejected(Rejection::NonFinite)
        );
        let mut far = arm(0.0);
        far.arm_joints.as_mut().unwrap()[2] = 7.0; // beyond ±2π
        assert_eq!(
            s.command(Mode::Teleop, &far, 0),
            Verdict::Rejected(Rejection::JointLimit)
        );
        assert_eq!(
            s.command(Mode::Teleop, &arm(-0.6), 0),
            Verdict::Rejected(Rejection::Workspace)
        );
        let c = s.counters();
        assert_eq!((c.non_finite, c.joint_limit, c.workspace), (2, 1, 1));
        assert_ne!(s.faults() & faults::LAST_COMMAND_REJECTED, 0);
        // Nothing moved.
        for t in 1..20 {
            s.command(Mode::Teleop, &Command::default(), t * 8 * MS);
            assert_eq!(s.tick(t * 8 * MS).arm, [0.0; 6]);
        }
    }

    #[test]
    fn neck_is_clamped_into_its_range() {
        let mut s = safety();
        teleop(&mut s, 0);
        let cmd = Command {
            neck: Some(NeckPose::new(2.0, -0.3)),
            ..Default::default()
        };
        assert_eq!(s.command(Mode::Teleop, &cmd, 0), Verdict::Clamped);
        assert_eq!(s.counters().neck_clamped, 1);
        let mut t = 0;
        for _ in 0..200 {
            t += 8;
            s.command(Mode::Teleop, &cmd, t * MS);
            s.tick(t * MS);
        }
        let n = s.setpoints().neck;
        assert!(
            (n.yaw - 1.2).abs() < 1e-12 && n.pitch.abs() < 1e-12,
            "{n:?}"
        );
    }

    #[test]
    fn watchdog_holds_when_commands_stop_and_resumes_on_the_next() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        s.command(Mode::Teleop, &arm(1.0), 0);
        let mut t = 0;
        // Commands stop at t = 0; the watchdog (200 ms) fires after 200 ms.
        let mut held_at = None;
        while t < 800 {
            t += 8;
            let p = s.tick(t * MS);
            if s.faults() & faults::WATCHDOG_HOLD != 0 && held_at.is_none() {
                held_at = Some((t, p.arm[1]));
            }
        }
        let (when, q1) = held_at.unwrap();
        assert!(when > 200 && when <= 208, "held at {when} ms");
        // It moved at 1.5 rad/s until then, then slowed down over v/a = 0.3 s and v²/2a =
        // 0.225 rad (5 rad/s²), and stays there.
        assert!((q1 - 1.5 * 0.2).abs() < 0.02, "{q1}");
        let rest = s.setpoints().arm[1];
        assert!((rest - q1 - 0.225).abs() < 0.02, "{rest} after {q1}");
        assert_eq!(s.hold_phase(), HoldPhase::Held);
        assert_eq!(s.tick((t + 8) * MS).arm[1], rest);
        assert_eq!(s.counters().watchdog_holds, 1);
        // A fresh command resumes from there.
        t += 8;
        s.command(Mode::Teleop, &arm(1.0), t * MS);
        let p = s.tick((t + 8) * MS);
        assert!(p.arm[1] > rest);
        assert_eq!(s.faults() & faults::WATCHDOG_HOLD, 0);
        assert_eq!(s.hold_phase(), HoldPhase::None);
    }

    /// Ticks `s` every 8 ms from `t` ms for `ms` ms, feeding `cmd` when given; returns the arm
    /// setpoints of joint 1 and the neck yaw at each tick.
    fn run(s: &mut Safety, t: &mut u64, ms: u64, cmd: Option<&Command>) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let end = *t + ms;
        while *t < end {
            *t += 8;
            if let Some(c) = cmd {
                s.command(Mode::Teleop, c, *t * MS);
            }
            let p = s.tick(*t * MS);
            out.push((p.arm[1], p.neck.yaw));
        }
        out
    }

    /// Per-tick speeds of a setpoint sequence (rad/s), starting from `first`.
    fn speeds(first: f64, path: &[f64]) -> Vec<f64> {
        let mut prev = first;
        path.iter()
            .map(|&q| {
                let v = (q - prev) / 0.008;
                prev = q;
                v
            })
            .collect()
    }

    #[test]
    fn hold_decelerates_within_the_accel_limits_then_holds() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        let mut t = 0;
        let far = Command {
            arm_joints: Some([0.0, 2.0, 0.0, 0.0, 0.0, 0.0]),
            neck: Some(NeckPose::new(1.0, 0.5)),
            ..Default::default()
        };
        // Full speed: 1.5 rad/s arm, 3 rad/s neck.
        run(&mut s, &mut t, 160, Some(&far));
        let before = s.setpoints();
        s.hold();
        assert_ne!(s.faults() & faults::WATCHDOG_HOLD, 0);
        assert_eq!(s.hold_phase(), HoldPhase::Decelerating);
        let path = run(&mut s, &mut t, 600, None);
        let arm: Vec<f64> = path.iter().map(|p| p.0).collect();
        let yaw: Vec<f64> = path.iter().map(|p| p.1).collect();
        let (va, vn) = (speeds(before.arm[1], &arm), speeds(before.neck.yaw, &yaw));
        let (a, an) = (5.0, 20.0);
        let mut prev = (1.5, 3.0);
        for (x, y) in va.iter().zip(&vn) {
            assert!(
                prev.0 - x <= a * 0.008 + 1e-9 && *x <= prev.0 + 1e-9,
                "{va:?}"
            );
            assert!(
                prev.1 - y <= an * 0.008 + 1e-9 && *y <= prev.1 + 1e-9,
                "{vn:?}"
            );
            prev = (*x, *y);
        }
        // Stopped within v/a (+ a tick), after about v²/2a (less v·dt/2: the first tick of the
        // hold already slows down).
        let stopped = va.iter().position(|v| *v == 0.0).unwrap();
        assert!(stopped as f64 * 0.008 <= 1.5 / a + 0.008, "{stopped}");
        let travel = arm.last().unwrap() - before.arm[1];
        assert!(
            (travel - 1.5 * 1.5 / (2.0 * a) + 1.5 * 0.004).abs() < 0.002,
            "{travel}"
        );
        let neck_travel = yaw.last().unwrap() - before.neck.yaw;
        assert!(
            (neck_travel - 9.0 / (2.0 * an) + 3.0 * 0.004).abs() < 0.002,
            "{neck_travel}"
        );
        assert_eq!(s.hold_phase(), HoldPhase::Held);
        assert!(!s.moving());
        assert_eq!(s.counters().watchdog_holds, 1);
    }

    #[test]
    fn resume_ramps_the_speed_up_from_where_the_hold_stopped() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        let mut t = 0;
        let far = arm(2.0);
        run(&mut s, &mut t, 80, Some(&far));
        s.hold();
        run(&mut s, &mut t, 400, None);
        let rest = s.setpoints().arm[1];
        // Commands again: the speed grows by at most a·dt per tick up to 1.5 rad/s.
        let path: Vec<f64> = run(&mut s, &mut t, 400, Some(&far))
            .iter()
            .map(|p| p.0)
            .collect();
        let v = speeds(rest, &path);
        let mut prev = 0.0;
        for x in &v {
            assert!(*x - prev <= 5.0 * 0.008 + 1e-9, "{v:?}");
            assert!(*x <= 1.5 + 1e-9);
            prev = *x;
        }
        assert!((v[0] - 0.04).abs() < 1e-9, "{}", v[0]);
        assert!((v.last().unwrap() - 1.5).abs() < 1e-9, "{v:?}");
        // Ramped up: tracking is as before the hold (a new far target: 1.5 rad/s at once).
        run(&mut s, &mut t, 8, Some(&arm(-0.4)));
        assert_eq!(s.hold_phase(), HoldPhase::None);
    }

    #[test]
    fn a_hold_stops_a_joint_at_its_limit_and_the_estop_freezes_at_once() {
        let mut cfg = SafetyConfig::default();
        cfg.arm.max[1] = 0.3;
        let start = Setpoints {
            arm: [0.0; 6],
            gripper: 0.0,
            neck: NeckPose::new(0.0, 0.5),
        };
        let mut s = Safety::new(
            cfg,
            tool_point_only(|q: &[f64; 6]| Vector3::new(0.0, 0.0, 0.5 + q[1])),
            start,
        );
        teleop(&mut s, 0);
        s.tick(0);
        let mut t = 0;
        // 0.29 is inside the limit, and the hold at 1.5 rad/s from 0.19 would run 0.225 past it.
        run(&mut s, &mut t, 128, Some(&arm(0.29)));
        s.hold();
        run(&mut s, &mut t, 600, None);
        assert!(s.setpoints().arm[1] <= 0.3, "{:?}", s.setpoints());
        // E-stop: no deceleration.
        s.set_mode(Mode::Teleop, t * MS);
        run(&mut s, &mut t, 200, Some(&arm(-0.4)));
        let moving = s.setpoints();
        assert!(s.moving());
        s.estop(&EStop {
            action: EStopAction::Engage,
            issuer: "test".into(),
            reason: String::new(),
        });
        t += 8;
        assert_eq!(s.tick(t * MS).arm, moving.arm);
    }

    #[test]
    fn estop_latches_until_reset() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        s.command(Mode::Teleop, &arm(1.0), 0);
        s.tick(8 * MS);
        let frozen = s.setpoints().arm;
        s.estop(&EStop {
            action: EStopAction::Engage,
            issuer: "test".into(),
            reason: String::new(),
        });
        for t in 2..50 {
            assert_eq!(
                s.command(Mode::Teleop, &arm(1.0), t * 8 * MS),
                Verdict::Rejected(Rejection::EStopLatched)
            );
            assert_eq!(s.tick(t * 8 * MS).arm, frozen);
        }
        assert!(!s.set_mode(Mode::Teleop, 400 * MS));
        assert_ne!(s.faults() & faults::ESTOP_LATCHED, 0);
        s.estop(&EStop {
            action: EStopAction::Reset,
            issuer: "test".into(),
            reason: String::new(),
        });
        assert_eq!(s.mode(), Mode::Hold);
        assert_eq!(s.faults() & faults::ESTOP_LATCHED, 0);
        // Reset does not resume motion by itself.
        assert_eq!(s.tick(500 * MS).arm, frozen);
        assert!(s.set_mode(Mode::Teleop, 500 * MS));
    }

    #[test]
    fn interpolated_setpoints_are_checked_against_the_workspace() {
        // Tool z = 0.5 + q1 − 2·q2·(1 − q2): both ends q2 = 0 and q2 = 1 are fine (z = 0.5), the
        // path through q2 = 0.5 dips to z = 0.0 < 0.1.
        let start = Setpoints {
            arm: [0.0; 6],
            gripper: 0.0,
            neck: NeckPose::default(),
        };
        let mut s = Safety::new(
            SafetyConfig {
                min_tool_z: 0.1,
                ..SafetyConfig::default()
            },
            tool_point_only(|q: &[f64; 6]| {
                Vector3::new(0.0, 0.0, 0.5 + q[1] - 2.0 * q[2] * (1.0 - q[2]))
            }),
            start,
        );
        teleop(&mut s, 0);
        s.tick(0);
        let cmd = Command {
            arm_joints: Some([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
            ..Default::default()
        };
        assert_eq!(s.command(Mode::Teleop, &cmd, 0), Verdict::Accepted);
        let mut t = 0;
        for _ in 0..200 {
            t += 8;
            s.command(Mode::Teleop, &cmd, t * MS);
            let p = s.tick(t * MS);
            let z = 0.5 + p.arm[1] - 2.0 * p.arm[2] * (1.0 - p.arm[2]);
            assert!(z >= 0.1, "setpoint below the desk: z {z}");
        }
        assert!(s.counters().workspace >= 1);
    }

    /// The real arm (the sim desk's UR5) with a keep-out box around a point its elbow passes
    /// on the way between two joint poses, and a workspace box for the tool point.
    fn ur5_safety(start_q: [f64; 6], keep_out: Option<Aabb>, workspace: Aabb) -> Safety {
        let ur5 = kubi_robot_model::scene::arm();
        Safety::new(
            SafetyConfig {
                keep_out,
                workspace,
                ..SafetyConfig::default()
            },
            Box::new(move |q: &[f64; 6]| ur5.body_points_world(q)),
            Setpoints {
                arm: start_q,
                gripper: 0.0,
                neck: NeckPose::new(0.0, 0.5),
            },
        )
    }

    fn run_towards(s: &mut Safety, q: [f64; 6], ticks: u64) -> [f64; 6] {
        let cmd = Command {
            arm_joints: Some(q),
            ..Default::default()
        };
        let mut last = s.setpoints().arm;
        for k in 1..=ticks {
            s.command(Mode::Teleop, &cmd, k * 8 * MS);
            last = s.tick(k * 8 * MS).arm;
        }
        last
    }

    #[test]
    fn the_keep_out_box_refuses_targets_and_stops_paths_that_bring_the_arm_body_into_it() {
        use kubi_robot_model::scene::{HOME_Q, arm};
        let ur5 = arm();
        // Shoulder pan swung by 1 rad: the elbow (frame 2) moves; a box around where it ends.
        let mut far = HOME_Q;
        far[0] += 1.0;
        let elbow = ur5.body_points_world(&far)[0];
        assert!(
            (ur5.body_points_world(&far)[7] - elbow).norm() > 0.2,
            "the tool is elsewhere"
        );
        let around = |c: Vector3<f64>, h: f64| Aabb {
            min: [c.x - h, c.y - h, c.z - h],
            max: [c.x + h, c.y + h, c.z + h],
        };
        let boxed = around(elbow, 0.05);
        assert!(!boxed.contains(&ur5.body_points_world(&HOME_Q)[0]));
        // The target itself is refused.
        let mut s = ur5_safety(HOME_Q, Some(boxed), Aabb::EVERYWHERE);
        teleop(&mut s, 0);
        s.tick(0);
        let cmd = Command {
            arm_joints: Some(far),
            ..Default::default()
        };
        assert_eq!(
            s.command(Mode::Teleop, &cmd, 0),
            Verdict::Rejected(Rejection::Workspace)
        );
        // A box on the way (half the swing): the target is fine, the path stops short of it.
        let mut half = HOME_Q;
        half[0] += 0.5;
        let on_the_way = around(ur5.body_points_world(&half)[0], 0.05);
        let mut s = ur5_safety(HOME_Q, Some(on_the_way), Aabb::EVERYWHERE);
        teleop(&mut s, 0);
        s.tick(0);
        let end = run_towards(&mut s, far, 200);
        assert!(s.counters().workspace >= 1, "{:?}", s.counters());
        assert!(
            end[0] > HOME_Q[0] + 0.1 && end[0] < HOME_Q[0] + 0.5,
            "{end:?}"
        );
        assert!(
            ur5.body_points_world(&end)
                .iter()
                .all(|p| !on_the_way.contains(p))
        );
        // No keep-out box: the same path runs to its end.
        let mut s = ur5_safety(HOME_Q, None, Aabb::EVERYWHERE);
        teleop(&mut s, 0);
        s.tick(0);
        let end = run_towards(&mut s, far, 200);
        assert!((end[0] - far[0]).abs() < 1e-9 && s.counters().workspace == 0);
    }

    #[test]
    fn the_tool_stays_in_its_box_and_an_arm_outside_may_only_move_back_towards_it() {
        use kubi_robot_model::scene::{HOME_Q, arm};
        let ur5 = arm();
        let tool = ur5.body_points_world(&HOME_Q)[ARM_BODY_POINTS - 1];
        // A box whose +y face is 1 cm beside the tool at home.
        let b = Aabb {
            min: [tool.x - 1.0, tool.y - 1.0, tool.z - 1.0],
            max: [tool.x + 1.0, tool.y + 0.01, tool.z + 1.0],
        };
        // Shoulder pan +0.3 rad moves the tool towards +y (the arm base is turned by π).
        let mut out = HOME_Q;
        out[0] += 0.3;
        let t_out = ur5.body_points_world(&out)[ARM_BODY_POINTS - 1];
        assert!(t_out.y > tool.y + 0.02, "{t_out:?}");
        let mut s = ur5_safety(HOME_Q, None, b);
        teleop(&mut s, 0);
        s.tick(0);
        let cmd = Command {
            arm_joints: Some(out),
            ..Default::default()
        };
        assert_eq!(
            s.command(Mode::Teleop, &cmd, 0),
            Verdict::Rejected(Rejection::Workspace)
        );
        // Started outside (at `out`): a target further out is refused whole, back in is allowed
        // (the per-setpoint rule: `an_arm_outside_its_space_may_move_back_in_but_not_deeper`).
        let mut s = ur5_safety(out, None, b);
        teleop(&mut s, 0);
        s.tick(0);
        let mut further = out;
        further[0] += 0.2;
        let before = s.setpoints().arm;
        // The target is outside, so refused whole; the setpoints stay.
        let e = run_towards(&mut s, further, 20);
        assert_eq!(e, before);
        let back = run_towards(&mut s, HOME_Q, 200);
        assert!((back[0] - HOME_Q[0]).abs() < 1e-9, "{back:?}");
    }
    #[test]
    fn resync_starts_again_from_the_readings_in_hold_and_chases_nothing() {
        let mut s = safety();
        teleop(&mut s, 0);
        s.tick(0);
        assert_eq!(s.command(Mode::Teleop, &arm(0.3), 0), Verdict::Accepted);
        s.tick(8 * MS);
        // The hardware faulted and came back somewhere else.
        let back = Setpoints {
            arm: [0.1, -0.2, 0.0, 0.0, 0.0, 0.0],
            gripper: 0.5,
            neck: NeckPose::new(0.2, 0.6),
        };
        s.resync(back);
        assert_eq!(s.mode(), Mode::Hold);
        for k in 2..=20 {
            assert_eq!(s.tick(k * 8 * MS), back, "tick {k}: nothing moves");
        }
        // A teleop command is refused in Hold; after choosing teleop it moves from `back`.
        assert_eq!(
            s.command(Mode::Teleop, &arm(0.3), 160 * MS),
            Verdict::Rejected(Rejection::WrongMode)
        );
        teleop(&mut s, 160 * MS);
        assert_eq!(
            s.command(Mode::Teleop, &arm(0.3), 160 * MS),
            Verdict::Accepted
        );
        let p = s.tick(168 * MS);
        assert!((p.arm[1] - (-0.2 + 0.012)).abs() < 1e-9, "{:?}", p.arm);
    }
    /// An arm that starts outside its space (the tool 5 cm under the lowest height) may move
    /// only if each setpoint is no deeper than the one before: a path back in runs, a path that
    /// first dips deeper is stopped at its first step.
    #[test]
    fn an_arm_outside_its_space_may_move_back_in_but_not_deeper() {
        let z = |q: &[f64; 6]| 0.5 + q[1] - 2.0 * q[2] * (1.0 - q[2]);
        let start = Setpoints {
            arm: [0.0, -0.45, 0.0, 0.0, 0.0, 0.0],
            gripper: 0.0,
            neck: NeckPose::default(),
        };
        let make = || {
            Safety::new(
                SafetyConfig {
                    min_tool_z: 0.1,
                    ..SafetyConfig::default()
                },
                tool_point_only(move |q: &[f64; 6]| Vector3::new(0.0, 0.0, z(q))),
                start,
            )
        };
        assert!((z(&start.arm) - 0.05).abs() < 1e-12, "outside by 5 cm");
        let run = |s: &mut Safety, target: [f64; 6]| {
            teleop(s, 0);
            s.tick(0);
            let cmd = Command {
                arm_joints: Some(target),
                ..Default::default()
            };
            assert_eq!(
                s.command(Mode::Teleop, &cmd, 0),
                Verdict::Accepted,
                "the target is inside"
            );
            let mut lowest = f64::INFINITY;
            for k in 1..=100 {
                s.command(Mode::Teleop, &cmd, k * 8 * MS);
                lowest = lowest.min(z(&s.tick(k * 8 * MS).arm));
            }
            (s.setpoints().arm, lowest)
        };
        // Straight back up (q1 only): every step is less deep; it arrives.
        let mut s = make();
        let (end, lowest) = run(&mut s, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(
            (end[1] - 0.0).abs() < 1e-9 && lowest >= 0.05 - 1e-12,
            "{end:?} {lowest}"
        );
        assert_eq!(s.counters().workspace, 0);
        // Up while q2 swings through its dip: the first steps go deeper; refused there.
        let mut s = make();
        let (end, lowest) = run(&mut s, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        assert!(
            lowest >= 0.05 - 1e-12,
            "never deeper than it started: {lowest}"
        );
        assert_eq!(end, start.arm, "stopped at once");
        assert!(s.counters().workspace >= 1);
    }
}
