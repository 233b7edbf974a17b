//! A scripted leader arm: plays a joint-space trajectory of waypoints, for tests and demos.
//!
//! A script is a list of [`Waypoint`]s `(t_s, joints[6], gripper)` with strictly increasing
//! times. Time starts at the leader's first [`LeaderArm::read`] (or at
//! [`ScriptedLeader::starting_at`]). Before the first waypoint's time the first waypoint is held,
//! after the last one the last is held. Between two waypoints every joint and the gripper move
//! from one to the next by:
//!
//! - [`Interpolation::Smoothstep`] (the default): `s = 3u² − 2u³` of the segment's normalised
//!   time `u` — a cubic with zero velocity at both ends, so the arm eases into and out of every
//!   waypoint (velocity continuous, the leader stops at each waypoint);
//! - [`Interpolation::Linear`]: `s = u`, constant velocity within a segment, velocity jumps at
//!   waypoints.
//!
//! Scripts can also be read from TOML ([`ScriptedLeader::from_toml_str`]):
//!
//! ```toml
//! interpolation = "smoothstep"   # or "linear"
//! [[waypoints]]
//! t_s = 0.0
//! joints = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
//! gripper = 0.0
//! [[waypoints]]
//! t_s = 2.0
//! joints = [0.3, -1.2, 1.3, -1.7, -1.57, 0.0]
//! gripper = 1.0
//! ```
//!
//! Must not: read a clock (time is the caller's `now_ns`) or touch hardware.

use serde::{Deserialize, Serialize};

use super::{ARM_JOINTS, LeaderArm, LeaderError, LeaderSample};

/// One point of a scripted trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Time from the script's start, seconds (≥ 0).
    pub t_s: f64,
    /// UR5 joint targets, radians.
    pub joints: [f64; ARM_JOINTS],
    /// Gripper, 0 open … 1 closed.
    pub gripper: f64,
}

/// How to move between waypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// Constant velocity within each segment.
    Linear,
    /// `3u² − 2u³`: eases in and out of every waypoint.
    #[default]
    Smoothstep,
}

impl Interpolation {
    /// The fraction of the way from one waypoint to the next at normalised time `u ∈ [0, 1]`.
    pub fn blend(self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        match self {
            Interpolation::Linear => u,
            Interpolation::Smoothstep => u * u * (3.0 - 2.0 * u),
        }
    }
}

/// A script as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScriptFile {
    #[serde(default)]
    interpolation: Interpolation,
    waypoints: Vec<Waypoint>,
}

/// Plays waypoints as a [`LeaderArm`].
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedLeader {
    waypoints: Vec<Waypoint>,
    interpolation: Interpolation,
    start_ns: Option<u64>,
}

impl ScriptedLeader {
    /// A script of `waypoints` (smoothstep between them). Fails unless there is at least one
    /// waypoint, times are finite, ≥ 0 and strictly increasing, joints finite, and grippers
    /// finite within `0..=1`.
    pub fn new(waypoints: Vec<Waypoint>) -> Result<Self, LeaderError> {
        let bad = |index: usize, reason: &str| {
            Err(LeaderError::InvalidScript {
                index,
                reason: reason.to_string(),
            })
        };
        if waypoints.is_empty() {
            return bad(0, "the script has no waypoints");
        }
        for (i, w) in waypoints.iter().enumerate() {
            if !w.t_s.is_finite() || w.t_s < 0.0 {
                return bad(i, "time must be finite and ≥ 0");
            }
            if i > 0 && w.t_s <= waypoints[i - 1].t_s {
                return bad(i, "times must be strictly increasing");
            }
            if w.joints.iter().any(|j| !j.is_finite()) {
                return bad(i, "joints must be finite");
            }
            if !w.gripper.is_finite() || !(0.0..=1.0).contains(&w.gripper) {
                return bad(i, "gripper must be finite and within 0..=1");
            }
        }
        Ok(ScriptedLeader {
            waypoints,
            interpolation: Interpolation::default(),
            start_ns: None,
        })
    }

    /// A script from TOML text (see the module docs for the format).
    pub fn from_toml_str(text: &str) -> Result<Self, LeaderError> {
        let file: ScriptFile = toml::from_str(text).map_err(LeaderError::ScriptParse)?;
        Ok(Self::new(file.waypoints)?.with_interpolation(file.interpolation))
    }

    /// Use another interpolation.
    pub fn with_interpolation(mut self, interpolation: Interpolation) -> Self {
        self.interpolation = interpolation;
        self
    }

    /// Let script time 0 be `start_ns` instead of the first read.
    pub fn starting_at(mut self, start_ns: u64) -> Self {
        self.start_ns = Some(start_ns);
        self
    }

    /// Start again at the next read.
    pub fn restart(&mut self) {
        self.start_ns = None;
    }

    /// The waypoints.
    pub fn waypoints(&self) -> &[Waypoint] {
        &self.waypoints
    }

    /// The interpolation in use.
    pub fn interpolation(&self) -> Interpolation {
        self.interpolation
    }

    /// Time of the last waypoint, seconds.
    pub fn duration_s(&self) -> f64 {
        self.waypoints.last().map_or(0.0, |w| w.t_s)
    }

    /// Whether the script has reached its last waypoint at `now_ns` (false before it started).
    pub fn is_finished(&self, now_ns: u64) -> bool {
        self.start_ns
            .is_some_and(|start| elapsed_s(start, now_ns) >= self.duration_s())
    }

    /// Joints and gripper at script time `t_s` (NaN counts as before the start).
    pub fn sample_at(&self, t_s: f64) -> ([f64; ARM_JOINTS], f64) {
        let (Some(first), Some(last)) = (self.waypoints.first(), self.waypoints.last()) else {
            return ([0.0; ARM_JOINTS], 0.0); // unreachable: new() refuses empty scripts
        };
        if t_s.is_nan() || t_s <= first.t_s {
            return (first.joints, first.gripper);
        }
        if t_s >= last.t_s {
            return (last.joints, last.gripper);
        }
        // first.t_s < t_s < last.t_s: the segment [a, b] with a.t_s ≤ t_s < b.t_s.
        let k = self.waypoints.partition_point(|w| w.t_s <= t_s);
        let (a, b) = (&self.waypoints[k - 1], &self.waypoints[k]);
        let s = self.interpolation.blend((t_s - a.t_s) / (b.t_s - a.t_s));
        let lerp = |x: f64, y: f64| x + (y - x) * s;
        let joints = std::array::from_fn(|i| lerp(a.joints[i], b.joints[i]));
        (joints, lerp(a.gripper, b.gripper).clamp(0.0, 1.0))
    }
}

fn elapsed_s(start_ns: u64, now_ns: u64) -> f64 {
    now_ns.saturating_sub(start_ns) as f64 * 1e-9
}

impl LeaderArm for ScriptedLeader {
    fn read(&mut self, now_ns: u64) -> Result<LeaderSample, LeaderError> {
        let start = *self.start_ns.get_or_insert(now_ns);
        let (joints, gripper) = self.sample_at(elapsed_s(start, now_ns));
        LeaderSample::new(joints, gripper, now_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn wp(t_s: f64, q: f64, gripper: f64) -> Waypoint {
        Waypoint {
            t_s,
            joints: [q, -q, 2.0 * q, 0.0, q, -2.0 * q],
            gripper,
        }
    }

    fn script() -> ScriptedLeader {
        ScriptedLeader::new(vec![
            wp(1.0, 0.0, 0.0),
            wp(3.0, 1.0, 1.0),
            wp(4.0, 0.5, 0.5),
        ])
        .unwrap()
    }

    #[test]
    fn holds_first_before_and_last_after() {
        let s = script();
        assert_eq!(s.sample_at(0.0), (wp(1.0, 0.0, 0.0).joints, 0.0));
        assert_eq!(s.sample_at(1.0).0, wp(1.0, 0.0, 0.0).joints);
        assert_eq!(s.sample_at(f64::NAN).0, wp(1.0, 0.0, 0.0).joints);
        assert_eq!(s.sample_at(4.0), (wp(4.0, 0.5, 0.5).joints, 0.5));
        assert_eq!(s.sample_at(99.0), (wp(4.0, 0.5, 0.5).joints, 0.5));
        assert_eq!(s.sample_at(f64::INFINITY).1, 0.5);
        assert_eq!(s.duration_s(), 4.0);
    }

    #[test]
    fn smoothstep_eases_and_linear_does_not() {
        let smooth = script();
        let linear = script().with_interpolation(Interpolation::Linear);
        // Midpoint of segment 1 → 3 s: both halfway.
        assert!((smooth.sample_at(2.0).0[0] - 0.5).abs() < 1e-12);
        assert!((linear.sample_at(2.0).0[0] - 0.5).abs() < 1e-12);
        // A quarter in: linear 0.25, smoothstep 3/16 − 2/64 = 0.15625.
        assert!((linear.sample_at(1.5).0[0] - 0.25).abs() < 1e-12);
        assert!((smooth.sample_at(1.5).0[0] - 0.15625).abs() < 1e-12);
        assert!((smooth.sample_at(1.5).1 - 0.15625).abs() < 1e-12);
        // Every joint follows its own waypoints (joint 2 is 2q).
        assert!((smooth.sample_at(2.0).0[2] - 1.0).abs() < 1e-12);
        // Zero velocity at a waypoint with smoothstep: tiny step, tinier motion.
        let h = 1e-6;
        let d = smooth.sample_at(3.0 - h).0[0] - smooth.sample_at(3.0).0[0];
        assert!(d.abs() < 1e-9, "{d}");
        // Continuous across the waypoint into the descending segment.
        assert!((smooth.sample_at(3.0 + h).0[0] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn time_starts_at_first_read() {
        let mut s = script();
        let t0 = 5 * S;
        let a = s.read(t0).unwrap();
        assert_eq!(a.stamp_ns, t0);
        assert_eq!(a.joints, wp(1.0, 0.0, 0.0).joints);
        assert!(!s.is_finished(t0 + 3 * S));
        let b = s.read(t0 + 2 * S).unwrap();
        assert!((b.joints[0] - 0.5).abs() < 1e-12);
        assert!(s.is_finished(t0 + 4 * S));
        let c = s.read(t0 + 10 * S).unwrap();
        assert_eq!((c.joints, c.gripper), (wp(4.0, 0.5, 0.5).joints, 0.5));
        // A clock that goes backwards holds the start.
        assert_eq!(s.read(0).unwrap().joints, wp(1.0, 0.0, 0.0).joints);
        s.restart();
        assert_eq!(s.read(100 * S).unwrap().joints, wp(1.0, 0.0, 0.0).joints);
    }

    #[test]
    fn starting_at_fixes_time_zero() {
        let mut s = script().starting_at(10 * S);
        assert!((s.read(12 * S).unwrap().joints[0] - 0.5).abs() < 1e-12);
        let cmd = s.read(12 * S).unwrap().to_command().unwrap();
        assert_eq!(cmd.neck, None);
        assert!(cmd.arm_joints.is_some() && cmd.gripper.is_some());
    }

    #[test]
    fn single_waypoint_is_held_forever() {
        let mut s = ScriptedLeader::new(vec![wp(0.0, 0.3, 1.0)]).unwrap();
        for t in [0, S, 1000 * S] {
            let r = s.read(t).unwrap();
            assert_eq!((r.joints, r.gripper), (wp(0.0, 0.3, 1.0).joints, 1.0));
        }
    }

    #[test]
    fn rejects_bad_scripts() {
        let err = |w: Vec<Waypoint>| match ScriptedLeader::new(w) {
            Err(LeaderError::InvalidScript { index, .. }) => index,
            other => panic!("{other:?}"),
        };
        assert_eq!(err(vec![]), 0);
        assert_eq!(err(vec![wp(1.0, 0.0, 0.0), wp(0.5, 0.0, 0.0)]), 1);
        assert_eq!(err(vec![wp(1.0, 0.0, 0.0), wp(1.0, 0.0, 0.0)]), 1);
        assert_eq!(err(vec![wp(-1.0, 0.0, 0.0)]), 0);
        assert_eq!(err(vec![wp(f64::NAN, 0.0, 0.0)]), 0);
        assert_eq!(err(vec![wp(0.0, 0.0, 0.0), wp(1.0, f64::NAN, 0.0)]), 1);
        assert_eq!(err(vec![wp(0.0, f64::INFINITY, 0.0)]), 0);
        assert_eq!(err(vec![wp(0.0, 0.0, 1.5)]), 0);
        assert_eq!(err(vec![wp(0.0, 0.0, f64::NAN)]), 0);
    }

    #[test]
    fn reads_scripts_from_toml() {
        let text = r#"
interpolation = "linear"
[[waypoints]]
t_s = 0.0
joints = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
gripper = 0.0
[[waypoints]]
t_s = 2.0
joints = [0.3, -1.2, 1.3, -1.7, -1.57, 0.0]
gripper = 1.0
"#;
        let s = ScriptedLeader::from_toml_str(text).unwrap();
        assert_eq!(s.interpolation(), Interpolation::Linear);
        assert_eq!(s.waypoints().len(), 2);
        assert!((s.sample_at(1.0).1 - 0.5).abs() < 1e-12);
        let default =
            ScriptedLeader::from_toml_str(&text.replace("interpolation = \"linear\"", "")).unwrap();
        assert_eq!(default.interpolation(), Interpolation::Smoothstep);
        // An unknown key: a parse error that keeps TOML's error as its source.
        let e = ScriptedLeader::from_toml_str(&text.replace("t_s = 2.0", "t_s = 2.0\nspeed = 1"))
            .unwrap_err();
        assert!(matches!(e, LeaderError::ScriptParse(_)), "{e}");
        assert!(std::error::Error::source(&e).is_some());
        assert!(ScriptedLeader::from_toml_str(&text.replace("-1.2, ", "")).is_err());
        assert!(ScriptedLeader::from_toml_str("waypoints = []").is_err());
    }
}
