//! UR5 kinematics: forward kinematics from UR's published DH table, the closed-form inverse
//! (up to eight solutions), the solution nearest the current joints, joint limits and
//! singularity checks. Pure functions on `f64`, no I/O.
//!
//! Frames: the **arm base** frame is DH frame 0 (z up along the base joint axis; UR's own
//! controller calls this frame `base` rotated by π about z, ROS calls it `base_link`), the
//! **flange** frame is DH frame 6 (z out of the tool flange). [`Ur5`] adds the arm's mount pose
//! in the world and the gripper's TCP offset on the flange.
//!
//! The inverse follows the standard analytic solution for the UR family (Hawkins 2013,
//! "Analytic inverse kinematics for the Universal Robots UR-5/UR-10 arms"), re-derived for the
//! conventions here: `θ1` from the wrist centre, `θ5` from the flange position along the shoulder
//! axis, `θ6` from the flange orientation, then the planar 3-link problem for `θ2, θ3, θ4`.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// One row of a standard (distal) DH table: `A = Rz(θ) · Tz(d) · Tx(a) · Rx(α)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    pub d: f64,
    pub a: f64,
    pub alpha: f64,
}

/// UR5 (CB-series) DH parameters as published by Universal Robots.
pub const UR5_DH: [DhRow; 6] = [
    DhRow {
        d: 0.089159,
        a: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        d: 0.0,
        a: -0.425,
        alpha: 0.0,
    },
    DhRow {
        d: 0.0,
        a: -0.39225,
        alpha: 0.0,
    },
    DhRow {
        d: 0.10915,
        a: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        d: 0.09465,
        a: 0.0,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        d: 0.0823,
        a: 0.0,
        alpha: 0.0,
    },
];

const A2: f64 = UR5_DH[1].a;
const A3: f64 = UR5_DH[2].a;
const D4: f64 = UR5_DH[3].d;
const D5: f64 = UR5_DH[4].d;
const D6: f64 = UR5_DH[5].d;

/// `cos α, sin α` with the quarter turns of the UR table exact (`cos(π/2)` is not 0 in `f64`).
fn cos_sin_exact(alpha: f64) -> (f64, f64) {
    if alpha == FRAC_PI_2 {
        (0.0, 1.0)
    } else if alpha == -FRAC_PI_2 {
        (0.0, -1.0)
    } else if alpha == 0.0 {
        (1.0, 0.0)
    } else {
        (alpha.cos(), alpha.sin())
    }
}

/// A rigid transform kept as a matrix while chaining (cheaper and exact-er than quaternions).
#[derive(Debug, Clone, Copy)]
struct Frame {
    r: Matrix3<f64>,
    p: Vector3<f64>,
}

impl Frame {
    fn identity() -> Self {
        Frame {
            r: Matrix3::identity(),
            p: Vector3::zeros(),
        }
    }

    fn dh(row: &DhRow, theta: f64) -> Self {
        let (st, ct) = theta.sin_cos();
        let (ca, sa) = cos_sin_exact(row.alpha);
        Frame {
            r: Matrix3::new(
                ct,
                -st * ca,
                st * sa, //
                st,
                ct * ca,
                -ct * sa, //
                0.0,
                sa,
                ca,
            ),
            p: Vector3::new(row.a * ct, row.a * st, row.d),
        }
    }

    fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Frame {
            r: *iso.rotation.to_rotation_matrix().matrix(),
            p: iso.translation.vector,
        }
    }

    fn then(&self, other: &Frame) -> Frame {
        Frame {
            r: self.r * other.r,
            p: self.r * other.p + self.p,
        }
    }

    fn inverse(&self) -> Frame {
        let rt = self.r.transpose();
        Frame {
            r: rt,
            p: -(rt * self.p),
        }
    }

    fn isometry(&self) -> Isometry3<f64> {
        let rot = Rotation3::from_matrix_unchecked(self.r);
        Isometry3::from_parts(
            Translation3::from(self.p),
            UnitQuaternion::from_rotation_matrix(&rot),
        )
    }
}

/// The DH transform of one joint, `Rz(θ) · Tz(d) · Tx(a) · Rx(α)`.
pub fn dh_transform(row: &DhRow, theta: f64) -> Isometry3<f64> {
    Frame::dh(row, theta).isometry()
}

/// Arm base → tool flange (DH frame 6) at joint angles `q`.
pub fn forward(q: &[f64; 6]) -> Isometry3<f64> {
    forward_frame(q).isometry()
}

fn forward_frame(q: &[f64; 6]) -> Frame {
    q.iter()
        .zip(UR5_DH.iter())
        .fold(Frame::identity(), |acc, (theta, row)| {
            acc.then(&Frame::dh(row, *theta))
        })
}

/// Arm base → every DH frame `0..=6` (frame `i` sits at the end of link `i`; frame 0 is the
/// base). Used to place link geometry and to check the simulator's bodies joint by joint.
pub fn forward_frames(q: &[f64; 6]) -> [Isometry3<f64>; 7] {
    let mut out = [Isometry3::identity(); 7];
    let mut acc = Frame::identity();
    for (i, (theta, row)) in q.iter().zip(UR5_DH.iter()).enumerate() {
        acc = acc.then(&Frame::dh(row, *theta));
        out[i + 1] = acc.isometry();
    }
    out
}

/// Position and velocity limits per joint (radians, radians per second).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub min: [f64; 6],
    pub max: [f64; 6],
    pub max_velocity: [f64; 6],
}

/// Why a [`JointLimits`] is not usable.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LimitsError {
    #[error("joint {joint}: limit is not finite")]
    NonFinite { joint: usize },
    #[error("joint {joint}: min {min} is above max {max}")]
    Empty { joint: usize, min: f64, max: f64 },
    #[error("joint {joint}: max velocity {velocity} must be positive")]
    Velocity { joint: usize, velocity: f64 },
}

/// UR5 maximum joint speed: 180°/s on every joint (UR5 CB3 technical specifications).
pub const UR5_MAX_JOINT_SPEED: f64 = PI;

impl JointLimits {
    /// The real UR5: ±360° on every joint, 180°/s on every joint.
    pub const UR5: JointLimits = JointLimits {
        min: [-TAU; 6],
        max: [TAU; 6],
        max_velocity: [UR5_MAX_JOINT_SPEED; 6],
    };

    /// Checked constructor (finite, `min <= max`, positive velocities).
    pub fn new(min: [f64; 6], max: [f64; 6], max_velocity: [f64; 6]) -> Result<Self, LimitsError> {
        for joint in 0..6 {
            let (lo, hi, v) = (min[joint], max[joint], max_velocity[joint]);
            if !(lo.is_finite() && hi.is_finite() && v.is_finite()) {
                return Err(LimitsError::NonFinite { joint });
            }
            if lo > hi {
                return Err(LimitsError::Empty {
                    joint,
                    min: lo,
                    max: hi,
                });
            }
            if v <= 0.0 {
                return Err(LimitsError::Velocity { joint, velocity: v });
            }
        }
        Ok(JointLimits {
            min,
            max,
            max_velocity,
        })
    }

    /// Every joint inside `[min, max]`.
    pub fn contains(&self, q: &[f64; 6]) -> bool {
        (0..6).all(|j| q[j] >= self.min[j] && q[j] <= self.max[j])
    }

    /// Every joint speed at most `max_velocity`.
    pub fn velocity_ok(&self, qd: &[f64; 6]) -> bool {
        (0..6).all(|j| qd[j].abs() <= self.max_velocity[j])
    }

    /// Each joint clamped into `[min, max]`.
    pub fn clamp(&self, q: &[f64; 6]) -> [f64; 6] {
        std::array::from_fn(|j| q[j].clamp(self.min[j], self.max[j]))
    }

    /// The joint vector equivalent to `q` (each joint shifted by whole turns) that is nearest
    /// `reference` joint by joint and inside the limits; `None` when some joint has no
    /// equivalent inside its range.
    pub fn nearest_equivalent(&self, q: &[f64; 6], reference: &[f64; 6]) -> Option<[f64; 6]> {
        let mut out = [0.0; 6];
        for j in 0..6 {
            let k0 = ((reference[j] - q[j]) / TAU).round();
            let mut best: Option<f64> = None;
            for dk in [-1.0, 0.0, 1.0] {
                let cand = q[j] + (k0 + dk) * TAU;
                if cand < self.min[j] || cand > self.max[j] {
                    continue;
                }
                if best.is_none_or(|b| (cand - reference[j]).abs() < (b - reference[j]).abs()) {
                    best = Some(cand);
                }
            }
            out[j] = best?;
        }
        Some(out)
    }
}

/// A kinematic singularity of the UR5.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Singularity {
    /// Wrist centre on the plane of the base and shoulder axes: `θ1` is undetermined.
    #[error("shoulder")]
    Shoulder,
    /// Arm stretched or folded (`sin θ3 ≈ 0`): the elbow-up and elbow-down solutions merge.
    #[error("elbow")]
    Elbow,
    /// Wrist 1 and wrist 3 axes parallel (`sin θ5 ≈ 0`): only `θ4 ± θ6` is determined.
    #[error("wrist")]
    Wrist,
}

/// How close to a singularity counts as singular.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityMargin {
    /// `|sin θ5|` below this is a wrist singularity.
    pub wrist_sin: f64,
    /// `|sin θ3|` below this is an elbow singularity.
    pub elbow_sin: f64,
    /// Distance (m) of the wrist centre from the plane of the base and shoulder axes below this
    /// is a shoulder singularity.
    pub shoulder_m: f64,
}

impl Default for SingularityMargin {
    fn default() -> Self {
        SingularityMargin {
            wrist_sin: 0.01,
            elbow_sin: 0.01,
            shoulder_m: 0.005,
        }
    }
}

/// Signed distance (m) of the wrist centre (origin of DH frame 5... its projection in the arm
/// plane) from the plane spanned by the base axis and the shoulder axis:
/// `a2·cos θ2 + a3·cos(θ2+θ3) + d5·sin(θ2+θ3+θ4)`.
pub fn shoulder_singularity_distance(q: &[f64; 6]) -> f64 {
    A2 * q[1].cos() + A3 * (q[1] + q[2]).cos() + D5 * (q[1] + q[2] + q[3]).sin()
}

/// The first singularity (wrist, elbow, shoulder, in that order) that `q` is within `margin` of.
pub fn singularity(q: &[f64; 6], margin: &SingularityMargin) -> Option<Singularity> {
    if q[4].sin().abs() < margin.wrist_sin {
        Some(Singularity::Wrist)
    } else if q[2].sin().abs() < margin.elbow_sin {
        Some(Singularity::Elbow)
    } else if shoulder_singularity_distance(q).abs() < margin.shoulder_m {
        Some(Singularity::Shoulder)
    } else {
        None
    }
}

/// Why a pose has no inverse-kinematics solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Unreachable {
    #[error("the wrist centre is closer than d4 to the base axis (inside the shoulder cylinder)")]
    InsideShoulderCylinder,
    #[error("the flange cannot take this orientation at this position (|cos θ5| > 1)")]
    WristOrientation,
    #[error("the wrist is beyond the reach of the upper arm and forearm (|cos θ3| > 1)")]
    OutOfReach,
}

/// Why [`inverse`] or [`ik_nearest`] gave no joint angles.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("target pose has a non-finite component")]
    NonFinite,
    #[error("target is unreachable: {0}")]
    Unreachable(Unreachable),
    #[error("no inverse-kinematics solution lies inside the joint limits")]
    OutsideLimits,
    #[error("the nearest solution is at a {0} singularity")]
    Singular(Singularity),
}

/// Below this `|sin θ5|` the inverse takes `θ6` from the caller's hint (the pose only fixes
/// `θ4 ± θ6` there).
const WRIST_DEGENERATE: f64 = 1e-10;
/// Slack on `|cos| <= 1` tests, so poses exactly on a boundary stay solvable.
const ACOS_SLACK: f64 = 1e-10;
/// Solutions closer than this (each joint, modulo 2π) are the same solution.
const DUPLICATE: f64 = 1e-9;

/// Wrap an angle into `(-π, π]`.
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

fn acos_checked(c: f64) -> Option<f64> {
    if c.abs() > 1.0 + ACOS_SLACK {
        None
    } else {
        Some(c.clamp(-1.0, 1.0).acos())
    }
}

/// Every joint solution (each joint wrapped into `(-π, π]`, duplicates removed, at most eight)
/// that puts the flange at `target` (arm base frame).
///
/// At an exact wrist singularity (`sin θ5 = 0`) the pose only fixes `θ4 ± θ6`; the solution
/// there takes `θ6 = q6_hint` (pass the current `θ6` to keep the wrist still).
pub fn inverse(target: &Isometry3<f64>, q6_hint: f64) -> Result<Vec<[f64; 6]>, IkError> {
    let t = Frame::from_isometry(target);
    if t.r.iter().chain(t.p.iter()).any(|x| !x.is_finite()) || !q6_hint.is_finite() {
        return Err(IkError::NonFinite);
    }
    let m = &t.r;
    let p = &t.p;
    // Wrist centre (origin of DH frame 5): back from the flange along its z by d6.
    let p05 = p - m.column(2) * D6;
    let r = p05.x.hypot(p05.y);
    if r < D4 * (1.0 - ACOS_SLACK) {
        return Err(IkError::Unreachable(Unreachable::InsideShoulderCylinder));
    }
    let phi = p05.y.atan2(p05.x);
    let psi = (D4 / r).min(1.0).acos();

    let mut solutions: Vec<[f64; 6]> = Vec::with_capacity(8);
    let mut why = Unreachable::WristOrientation;
    for theta1 in [phi + psi + FRAC_PI_2, phi - psi + FRAC_PI_2] {
        let (s1, c1) = theta1.sin_cos();
        // The flange's offset along the shoulder axis z1 = (s1, -c1, 0) is d4 + d6·cos θ5.
        let Some(t5) = acos_checked((p.x * s1 - p.y * c1 - D4) / D6) else {
            continue;
        };
        for theta5 in [t5, -t5] {
            let s5 = theta5.sin();
            // z1 seen from the flange frame is (s5·c6, −s5·s6, c5).
            let theta6 = if s5.abs() < WRIST_DEGENERATE {
                q6_hint
            } else {
                ((-m[(0, 1)] * s1 + m[(1, 1)] * c1) / s5)
                    .atan2((m[(0, 0)] * s1 - m[(1, 0)] * c1) / s5)
            };
            // T14 = A1⁻¹ · T06 · (A5 · A6)⁻¹ = A2 · A3 · A4: a planar 3-link arm in frame 1.
            let a1 = Frame::dh(&UR5_DH[0], theta1);
            let a56 = Frame::dh(&UR5_DH[4], theta5).then(&Frame::dh(&UR5_DH[5], theta6));
            let t14 = a1.inverse().then(&t).then(&a56.inverse());
            let (px, py) = (t14.p.x, t14.p.y);
            let c3 = (px * px + py * py - A2 * A2 - A3 * A3) / (2.0 * A2 * A3);
            let Some(t3) = acos_checked(c3) else {
                why = Unreachable::OutOfReach;
                continue;
            };
            // R14 = Rz(θ2+θ3+θ4) · Rx(π/2): its first column is (cos θ234, sin θ234, 0).
            let theta234 = t14.r[(1, 0)].atan2(t14.r[(0, 0)]);
            for theta3 in [t3, -t3] {
                let (s3, c3) = theta3.sin_cos();
                let theta2 = py.atan2(px) - (A3 * s3).atan2(A2 + A3 * c3);
                let theta4 = theta234 - theta2 - theta3;
                let q = [theta1, theta2, theta3, theta4, theta5, theta6].map(wrap_angle);
                let duplicate = solutions.iter().any(|s| {
                    s.iter()
                        .zip(q.iter())
                        .all(|(a, b)| wrap_angle(a - b).abs() < DUPLICATE)
                });
                if !duplicate {
                    solutions.push(q);
                }
            }
        }
    }
    if solutions.is_empty() {
        return Err(IkError::Unreachable(why));
    }
    Ok(solutions)
}

/// Weights of the joint-space distance [`ik_nearest`] minimises, and when it refuses a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// Per-joint weights of `Σ w_j (q_j − current_j)²`. Heavier on the proximal joints: moving
    /// them sweeps the whole arm through the workspace.
    pub weights: [f64; 6],
    /// A nearest solution this close to a singularity is refused with [`IkError::Singular`].
    pub margin: SingularityMargin,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            weights: [1.0, 1.0, 1.0, 0.5, 0.5, 0.5],
            margin: SingularityMargin::default(),
        }
    }
}

/// The solution for `target` (flange, arm base frame) nearest `current_q` inside `limits`, with
/// the default [`IkConfig`].
pub fn ik_nearest(
    target: &Isometry3<f64>,
    current_q: &[f64; 6],
    limits: &JointLimits,
) -> Result<[f64; 6], IkError> {
    ik_nearest_with(target, current_q, limits, &IkConfig::default())
}

/// [`ik_nearest`] with explicit weights and singularity margin.
///
/// Each analytic solution is shifted by whole turns, joint by joint, to the equivalent nearest
/// `current_q` inside `limits` (the weighted distance is separable, so this is the nearest
/// equivalent overall); the solution with the smallest weighted distance wins. A winner within
/// the singularity margin is refused rather than returned: near a singularity small pose changes
/// need large joint motions.
pub fn ik_nearest_with(
    target: &Isometry3<f64>,
    current_q: &[f64; 6],
    limits: &JointLimits,
    config: &IkConfig,
) -> Result<[f64; 6], IkError> {
    if current_q.iter().any(|x| !x.is_finite()) {
        return Err(IkError::NonFinite);
    }
    let solutions = inverse(target, current_q[5])?;
    let distance = |q: &[f64; 6]| -> f64 {
        (0..6)
            .map(|j| config.weights[j] * (q[j] - current_q[j]).powi(2))
            .sum()
    };
    let best = solutions
        .iter()
        .filter_map(|q| limits.nearest_equivalent(q, current_q))
        .map(|q| (distance(&q), q))
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, q)| q)
        .ok_or(IkError::OutsideLimits)?;
    match singularity(&best, &config.margin) {
        Some(s) => Err(IkError::Singular(s)),
        None => Ok(best),
    }
}

/// How many points [`Ur5::body_points_world`] gives (the TCP last).
pub const ARM_BODY_POINTS: usize = 8;

/// A UR5 placed in the world with a tool on its flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ur5 {
    /// World → arm base (DH frame 0).
    pub base: Isometry3<f64>,
    /// Flange (DH frame 6) → tool centre point.
    pub tool: Isometry3<f64>,
    /// Limits [`Ur5::ik_world`] keeps the solution inside.
    pub limits: JointLimits,
}

impl Ur5 {
    /// World → TCP at joints `q`.
    pub fn fk_world(&self, q: &[f64; 6]) -> Isometry3<f64> {
        self.base * forward(q) * self.tool
    }

    /// Points along the arm's body, world frame, for the safety layer's keep-out check: the
    /// origins of DH frames 2–6 (elbow, wrist 1, wrist 2, wrist 3, flange), the midpoints of
    /// the upper arm and the forearm (frames 1→2, 2→3), and last the TCP. The DH origins lie on
    /// the joint axes, not on the links' surfaces: a keep-out box needs a margin of the links'
    /// radius (~6 cm on a UR5).
    pub fn body_points_world(&self, q: &[f64; 6]) -> [Vector3<f64>; ARM_BODY_POINTS] {
        let f = forward_frames(q);
        let at = |i: usize| (self.base * f[i]).translation.vector;
        let tcp = (self.base * f[6] * self.tool).translation.vector;
        [
            at(2),
            at(3),
            at(4),
            at(5),
            at(6),
            (at(1) + at(2)) / 2.0,
            (at(2) + at(3)) / 2.0,
            tcp,
        ]
    }

    /// The flange pose (arm base frame) that puts the TCP at `tcp_world`.
    pub fn flange_target(&self, tcp_world: &Isometry3<f64>) -> Isometry3<f64> {
        self.base.inverse() * tcp_world * self.tool.inverse()
    }

    /// Joints nearest `current_q` (inside [`Ur5::limits`]) that put the TCP at `tcp_world`.
    pub fn ik_world(
        &self,
        tcp_world: &Isometry3<f64>,
        current_q: &[f64; 6],
    ) -> Result<[f64; 6], IkError> {
        ik_nearest(&self.flange_target(tcp_world), current_q, &self.limits)
    }

    /// Every analytic solution for a TCP pose in the world (see [`inverse`]).
    pub fn ik_world_all(
        &self,
        tcp_world: &Isometry3<f64>,
        q6_hint: f64,
    ) -> Result<Vec<[f64; 6]>, IkError> {
        inverse(&self.flange_target(tcp_world), q6_hint)
    }
}

/// Angle (rad) of the rotation between two orientations, accurate near zero (uses the chord
/// `‖Ra − Rb‖_F = 2√2·sin(θ/2)` rather than an arccosine of the trace).
pub fn rotation_distance(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let ra = a.to_rotation_matrix();
    let rb = b.to_rotation_matrix();
    let chord = (ra.matrix() - rb.matrix()).norm() / (2.0 * std::f64::consts::SQRT_2);
    2.0 * chord.min(1.0).asin()
}

#[cfg(test)]
mod tests {
    use super::*;
    use kubi_protocol::rand::SplitMix64;
    use proptest::prelude::*;

    /// The sweep is the same on every run.
    struct Rng(SplitMix64);
    impl Rng {
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            self.0.range(lo, hi)
        }
    }

    fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        (
            (a.translation.vector - b.translation.vector).norm(),
            rotation_distance(&a.rotation, &b.rotation),
        )
    }

    /// A margin well away from the exact singularities: outside it the round trip must recover
    /// the original joints too, not only the pose.
    const TEST_MARGIN: SingularityMargin = SingularityMargin {
        wrist_sin: 1e-3,
        elbow_sin: 1e-3,
        shoulder_m: 1e-3,
    };

    fn same_joints(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
        a.iter()
            .zip(b.iter())
            .all(|(x, y)| wrap_angle(x - y).abs() < tol)
    }

    #[test]
    fn zero_pose_matches_the_dh_table_by_hand() {
        // q = 0, chaining A_i = Tz(d_i)·Tx(a_i)·Rx(α_i):
        //   A1: up d1, then Rx(π/2): the frame's z now points along world −y.
        //   A2, A3: along x by a2 + a3 = −0.81725.
        //   A4: along the current z (world −y) by d4, then Rx(π/2): total Rx(π), z along −z.
        //   A5: along the current z (world −z) by d5, then Rx(−π/2): total Rx(π/2), z along −y.
        //   A6: along the current z (world −y) by d6.
        // Flange at (a2 + a3, −(d4 + d6), d1 − d5) = (−0.81725, −0.19145, −0.005491),
        // orientation Rx(π/2): x → x, y → z, z → −y.
        let t = forward(&[0.0; 6]);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(-0.81725, -0.19145, -0.005491)).norm() < 1e-12,
            "{p}"
        );
        let r = t.rotation.to_rotation_matrix();
        let expect = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert!((r.matrix() - expect).norm() < 1e-12, "{r}");
    }

    #[test]
    fn upright_pose_by_hand() {
        // q = (0, −π/2, 0, −π/2, 0, 0): after A1 the frame is x = (1,0,0), y = (0,0,1),
        // z = (0,−1,0) at height d1. θ2 = −π/2 turns x to world −z, so a2 and a3 (negative)
        // climb 0.81725: the elbow and wrist 1 are stacked above the base at 0.906409.
        // θ4 = −π/2 turns x to world −x; d4 steps along z = world −y; Rx(π/2) turns z up.
        // d5 climbs 0.09465 (θ5 = 0); Rx(−π/2) turns z to world −y; d6 steps along it.
        // Flange at (0, −(d4 + d6), d1 − a2 − a3 + d5) = (0, −0.19145, 1.001059).
        let t = forward(&[0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.0, -0.19145, 1.001059)).norm() < 1e-12,
            "{p}"
        );
        let z = t.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{z}");
    }

    #[test]
    fn forward_frames_end_at_forward() {
        let q = [0.3, -1.1, 1.4, -0.2, 0.9, 2.0];
        let frames = forward_frames(&q);
        let (dp, dr) = pose_error(&frames[6], &forward(&q));
        assert!(dp < 1e-15 && dr < 1e-12);
        assert_eq!(frames[0], Isometry3::identity());
        assert!(
            (frames[1].translation.vector - Vector3::new(0.0, 0.0, UR5_DH[0].d)).norm() < 1e-15
        );
    }

    #[test]
    fn ik_fk_round_trip_sweep() {
        let mut rng = Rng(SplitMix64::new(0x6b75_6269));
        let (mut worst_p, mut worst_r, mut total, mut singular_skipped) = (0.0f64, 0.0f64, 0, 0);
        for _ in 0..20_000 {
            let q: [f64; 6] = std::array::from_fn(|_| rng.uniform(-PI, PI));
            if singularity(&q, &TEST_MARGIN).is_some() {
                singular_skipped += 1;
                continue;
            }
            let target = forward(&q);
            let sols = inverse(&target, q[5]).unwrap();
            assert!(!sols.is_empty() && sols.len() <= 8);
            for s in &sols {
                let (dp, dr) = pose_error(&forward(s), &target);
                worst_p = worst_p.max(dp);
                worst_r = worst_r.max(dr);
                total += 1;
            }
            assert!(
                sols.iter().any(|s| same_joints(s, &q, 1e-7)),
                "q {q:?} not among {sols:?}"
            );
        }
        println!(
            "IK∘FK sweep: {total} solutions of {} joint vectors ({singular_skipped} skipped near \
             singularities): worst position error {worst_p:.2e} m, rotation {worst_r:.2e} rad",
            20_000 - singular_skipped
        );
        assert!(worst_p < 1e-9, "worst position error {worst_p}");
        assert!(worst_r < 1e-9, "worst rotation error {worst_r}");
        assert!(total > 100_000, "{total} solutions checked");
        // The excluded band is small: about 0.2 % of random joint vectors.
        assert!(singular_skipped < 200, "{singular_skipped} skipped");
    }

    #[test]
    fn generic_poses_have_eight_solutions() {
        let q = [0.4, -1.2, 1.3, -1.5, -1.4, 0.3];
        let sols = inverse(&forward(&q), 0.0).unwrap();
        assert_eq!(sols.len(), 8);
    }

    #[test]
    fn ik_nearest_returns_the_current_joints_when_they_solve_the_pose() {
        let mut rng = Rng(SplitMix64::new(7));
        for _ in 0..2_000 {
            let q: [f64; 6] = std::array::from_fn(|_| rng.uniform(-TAU, TAU));
            if singularity(&q, &SingularityMargin::default()).is_some() {
                continue;
            }
            let got = ik_nearest(&forward(&q), &q, &JointLimits::UR5).unwrap();
            for j in 0..6 {
                assert!((got[j] - q[j]).abs() < 1e-7, "joint {j}: {got:?} vs {q:?}");
            }
        }
    }

    #[test]
    fn ik_nearest_prefers_the_nearby_branch_and_whole_turns() {
        let q = [0.4, -1.2, 1.3, -1.5, -1.4, 0.3];
        let target = forward(&q);
        // Near q but offset: still the same branch.
        let current = [0.5, -1.1, 1.2, -1.4, -1.3, 0.4];
        let got = ik_nearest(&target, &current, &JointLimits::UR5).unwrap();
        assert!(same_joints(&got, &q, 1e-9) && (got[0] - q[0]).abs() < 1e-9);
        // Current wrist 3 one turn down (still inside ±2π): the answer follows it instead of
        // unwinding a whole turn.
        let mut current = q;
        current[5] -= TAU;
        let got = ik_nearest(&target, &current, &JointLimits::UR5).unwrap();
        assert!((got[5] - (q[5] - TAU)).abs() < 1e-9, "{got:?}");
    }

    #[test]
    fn limits_select_and_reject_solutions() {
        let q = [0.4, -1.2, 1.3, -1.5, -1.4, 0.3];
        let target = forward(&q);
        // Only the elbow-down branch (θ3 < 0) allowed: the answer flips the elbow.
        let mut limits = JointLimits::UR5;
        limits.max[2] = 0.0;
        let got = ik_nearest(&target, &q, &limits).unwrap();
        assert!(got[2] < 0.0);
        let (dp, dr) = pose_error(&forward(&got), &target);
        assert!(dp < 1e-9 && dr < 1e-9);
        // Shoulder pan pinned far from every θ1 solution: nothing left.
        let limits = JointLimits::new(
            [3.0, -TAU, -TAU, -TAU, -TAU, -TAU],
            [3.01, TAU, TAU, TAU, TAU, TAU],
            [PI; 6],
        )
        .unwrap();
        assert_eq!(
            ik_nearest(&target, &q, &limits),
            Err(IkError::OutsideLimits)
        );
    }

    #[test]
    fn unreachable_targets_are_typed_errors() {
        let far = Isometry3::translation(2.0, 0.0, 0.3);
        assert_eq!(
            inverse(&far, 0.0),
            Err(IkError::Unreachable(Unreachable::OutOfReach))
        );
        // Flange pointing down right above the base: wrist centre on the base axis.
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
        let above = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.4), down);
        assert_eq!(
            inverse(&above, 0.0),
            Err(IkError::Unreachable(Unreachable::InsideShoulderCylinder))
        );
        let nan = Isometry3::translation(f64::NAN, 0.0, 0.3);
        assert_eq!(inverse(&nan, 0.0), Err(IkError::NonFinite));
        assert_eq!(
            ik_nearest(&far, &[0.0; 6], &JointLimits::UR5),
            Err(IkError::Unreachable(Unreachable::OutOfReach))
        );
    }

    #[test]
    fn wrist_singularity_uses_the_hint_and_ik_nearest_refuses_it() {
        let q = [0.4, -1.2, 1.3, -1.5, 0.0, 0.3];
        let target = forward(&q);
        let sols = inverse(&target, 0.3).unwrap();
        // On this θ1 branch θ5 = ±0 merge (2 elbow solutions, θ6 = hint); the other shoulder
        // branch is not singular (4 solutions): six in all.
        assert_eq!(sols.len(), 6);
        for s in &sols {
            let (dp, dr) = pose_error(&forward(s), &target);
            assert!(dp < 1e-9 && dr < 1e-9);
        }
        assert!(sols.iter().any(|s| same_joints(s, &q, 1e-9)));
        // A different hint moves θ6 and compensates with θ4, same pose.
        let sols = inverse(&target, 1.0).unwrap();
        let singular: Vec<_> = sols.iter().filter(|s| s[4].abs() < 1e-9).collect();
        assert_eq!(singular.len(), 2);
        assert!(singular.iter().all(|s| (s[5] - 1.0).abs() < 1e-12));
        assert!(
            sols.iter()
                .all(|s| pose_error(&forward(s), &target).0 < 1e-9)
        );
        assert_eq!(
            ik_nearest(&target, &q, &JointLimits::UR5),
            Err(IkError::Singular(Singularity::Wrist))
        );
    }

    #[test]
    fn singularity_classification() {
        let m = SingularityMargin::default();
        assert_eq!(
            singularity(&[0.0, -1.0, 1.0, 0.0, 0.0, 0.0], &m),
            Some(Singularity::Wrist)
        );
        assert_eq!(
            singularity(&[0.0, -1.0, 0.0, 0.0, 1.0, 0.0], &m),
            Some(Singularity::Elbow)
        );
        assert_eq!(singularity(&[0.4, -1.2, 1.3, -1.5, -1.4, 0.3], &m), None);
        // Shoulder: pick θ2, θ3, then θ234 so that a2·c2 + a3·c23 + d5·s234 = 0 (the wrist
        // centre on the plane of the base and shoulder axes).
        let (t2, t3) = (-FRAC_PI_2 + 0.1, -0.2);
        let t234 = (-(A2 * t2.cos() + A3 * (t2 + t3).cos()) / D5).asin();
        let q = [0.3, t2, t3, t234 - t2 - t3, 1.0, 0.0];
        assert!(shoulder_singularity_distance(&q).abs() < 1e-15);
        assert_eq!(singularity(&q, &m), Some(Singularity::Shoulder));
        // There the two θ1 branches merge and the IK still reproduces the pose.
        let target = forward(&q);
        let sols = inverse(&target, 0.0).unwrap();
        assert!(
            sols.iter()
                .all(|s| pose_error(&forward(s), &target).0 < 1e-9)
        );
        assert_eq!(
            ik_nearest(&target, &q, &JointLimits::UR5),
            Err(IkError::Singular(Singularity::Shoulder))
        );
    }

    #[test]
    fn joint_limits_validation_and_helpers() {
        assert!(matches!(
            JointLimits::new([1.0; 6], [0.0; 6], [1.0; 6]),
            Err(LimitsError::Empty { joint: 0, .. })
        ));
        assert!(matches!(
            JointLimits::new([0.0; 6], [1.0; 6], [0.0; 6]),
            Err(LimitsError::Velocity { joint: 0, .. })
        ));
        assert!(matches!(
            JointLimits::new([f64::NAN; 6], [1.0; 6], [1.0; 6]),
            Err(LimitsError::NonFinite { joint: 0 })
        ));
        let l = JointLimits::UR5;
        assert!(l.contains(&[TAU, -TAU, 0.0, 0.0, 0.0, 0.0]));
        assert!(!l.contains(&[TAU + 1e-9, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert!(l.velocity_ok(&[PI; 6]) && !l.velocity_ok(&[0.0, 0.0, 3.2, 0.0, 0.0, 0.0]));
        assert_eq!(l.clamp(&[7.0, -7.0, 0.0, 0.0, 0.0, 0.0])[..2], [TAU, -TAU]);
        // 3.0 seen from 6.0 is 3.0 (nearer than 3.0 + 2π = 9.28 which is out of range anyway);
        // −3.0 seen from 3.0 is −3.0 + 2π = 3.28.
        let e = l
            .nearest_equivalent(
                &[3.0, -3.0, 0.0, 0.0, 0.0, 0.0],
                &[6.0, 3.0, 0.0, 0.0, 0.0, 0.0],
            )
            .unwrap();
        assert!((e[0] - 3.0).abs() < 1e-12 && (e[1] - (TAU - 3.0)).abs() < 1e-12);
    }

    #[test]
    fn ur5_world_round_trip() {
        let arm = Ur5 {
            base: Isometry3::from_parts(
                Translation3::new(0.1, -0.2, 0.7),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI),
            ),
            tool: Isometry3::translation(0.0, 0.0, 0.15),
            limits: JointLimits::UR5,
        };
        let q = [0.4, -1.2, 1.3, -1.5, -1.4, 0.3];
        let tcp = arm.fk_world(&q);
        let back = arm.ik_world(&tcp, &q).unwrap();
        assert!(same_joints(&back, &q, 1e-9));
        let (dp, dr) = pose_error(&arm.fk_world(&back), &tcp);
        assert!(dp < 1e-12 && dr < 1e-12);
        assert!(arm.ik_world_all(&tcp, q[5]).unwrap().len() == 8);
    }

    #[test]
    fn wrap_angle_range() {
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2_000))]
        #[test]
        fn every_solution_reproduces_the_pose(q in proptest::array::uniform6(-TAU..TAU)) {
            prop_assume!(singularity(&q, &TEST_MARGIN).is_none());
            let target = forward(&q);
            let sols = inverse(&target, q[5]).unwrap();
            prop_assert!(sols.iter().any(|s| same_joints(s, &q, 1e-7)));
            for s in &sols {
                let (dp, dr) = pose_error(&forward(s), &target);
                prop_assert!(dp < 1e-9 && dr < 1e-9, "dp {} dr {}", dp, dr);
            }
        }

        #[test]
        fn ik_nearest_is_within_limits_and_exact(q in proptest::array::uniform6(-PI..PI),
                                                 dq in proptest::array::uniform6(-0.2f64..0.2)) {
            prop_assume!(singularity(&q, &SingularityMargin::default()).is_none());
            let current: [f64; 6] = std::array::from_fn(|j| q[j] + dq[j]);
            let target = forward(&q);
            if let Ok(got) = ik_nearest(&target, &current, &JointLimits::UR5) {
                prop_assert!(JointLimits::UR5.contains(&got));
                let (dp, dr) = pose_error(&forward(&got), &target);
                prop_assert!(dp < 1e-9 && dr < 1e-9);
            }
        }
    }
}
