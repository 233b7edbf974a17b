//! How smooth the robot's policy-mode motion was, measured where it is made (issue #13): the
//! size of each policy step's change of target, at chunk switches and elsewhere, and the jerk
//! of the setpoints the safety layer sends at the control rate.
//!
//! A **switch** is a policy step whose targets come from a chunk set that changed: a reply was
//! filed since the step before. With the ensemble and no latency every step is one (each frame
//! files a new chunk); with synchronous execution one step in ten is. A jump that the new chunk
//! brings (the "sawtooth" of a chunk predicted from an old observation) shows as a switch's
//! target step larger than the steps between switches.
//!
//! The setpoints are rate-limited by the safety layer, so their step per tick is bounded by
//! construction (`max_velocity · dt`); their **jerk** (third difference of consecutive
//! setpoints / dt³, per joint) is what shows a velocity that changes abruptly — at a switch,
//! at a hold, or at every 30 Hz target step, which the 125 Hz setpoints follow as a staircase.
//!
//! Must not: change any target (it only watches), or keep a clock of its own (the caller
//! gives each tick's `dt`).

use kubi_protocol::messages::NeckPose;
use serde::{Deserialize, Serialize};

/// How long after a switch the setpoints' jerk counts as "at the switch": about two policy
/// steps at 30 Hz (8 ticks of a 125 Hz loop, 32 of a 500 Hz one), the time a rate-limited
/// setpoint takes to absorb a target step of a few hundredths of a radian.
pub const SWITCH_JERK_S: f64 = 0.064;

/// Target steps kept for the medians: the first this many policy steps of a run (37 min at
/// 30 Hz; a trial has 750). Past it the maxima go on, the medians stop growing, and the memory
/// of a robot left in policy mode for hours stays bounded.
pub const MEDIAN_SAMPLES: usize = 1 << 16;

/// The maxima of one run (a trial): radians, rad/s³; 0 where nothing was measured.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Smoothness {
    /// Policy steps that commanded the arm right after a step that did (the steps whose
    /// target step is measured), and of them the switches.
    pub arm_steps: u64,
    pub arm_switches: u64,
    /// Largest change of any arm joint's target between consecutive commanding policy steps,
    /// over all of them and over switches only.
    pub arm_target_step_max_rad: f64,
    pub arm_target_step_switch_max_rad: f64,
    /// Median of the per-step largest joint change, over all such steps and over switches
    /// (rad): the typical motion per step, against which a switch's maximum is read.
    pub arm_target_step_p50_rad: f64,
    pub arm_target_step_switch_p50_rad: f64,
    /// The same for the neck's yaw/pitch target.
    pub neck_steps: u64,
    pub neck_target_step_max_rad: f64,
    pub neck_target_step_switch_max_rad: f64,
    /// Largest jerk of any arm joint's setpoint in policy mode, and within
    /// [`SWITCH_JERK_S`] after a switch (rad/s³).
    pub arm_jerk_max: f64,
    pub arm_jerk_switch_max: f64,
    /// Largest jerk of the neck's setpoints (yaw or pitch), rad/s³.
    pub neck_jerk_max: f64,
}

/// Watches one run's targets and setpoints; [`SmoothnessMeter::result`] gives the maxima.
#[derive(Debug, Clone, Default)]
pub struct SmoothnessMeter {
    out: Smoothness,
    last_arm: Option<[f64; 6]>,
    last_neck: Option<[f64; 2]>,
    /// Per measured step, the largest joint change (for the medians; the first
    /// [`MEDIAN_SAMPLES`]), over all steps and at switches.
    step_samples: Vec<f64>,
    switch_step_samples: Vec<f64>,
    /// The last three setpoints (oldest first), arm joints then neck yaw/pitch, and how many of
    /// them are filled.
    history: [[f64; 8]; 3],
    filled: usize,
    /// Time since the last switch (`None`: none yet in this stretch of policy mode).
    since_switch_s: Option<f64>,
}

impl SmoothnessMeter {
    pub fn new() -> Self {
        Self::default()
    }

    /// A policy step's commanded targets (`None` for a part not commanded at this step:
    /// unreachable, or outside the neck chunk), and whether it was a switch. The step is
    /// measured from the last target commanded, across any hold between them: a hold ends at
    /// rest near it, so the difference is what the safety layer must absorb on resuming.
    pub fn on_step(&mut self, arm: Option<&[f64; 6]>, neck: Option<&NeckPose>, switched: bool) {
        if switched {
            self.since_switch_s = Some(0.0);
        }
        if let (Some(q), Some(prev)) = (arm, self.last_arm) {
            let d = max_abs_diff(q, &prev);
            self.out.arm_steps += 1;
            self.out.arm_target_step_max_rad = self.out.arm_target_step_max_rad.max(d);
            if self.step_samples.len() < MEDIAN_SAMPLES {
                self.step_samples.push(d);
            }
            if switched {
                self.out.arm_switches += 1;
                self.out.arm_target_step_switch_max_rad =
                    self.out.arm_target_step_switch_max_rad.max(d);
                if self.switch_step_samples.len() < MEDIAN_SAMPLES {
                    self.switch_step_samples.push(d);
                }
            }
        }
        if let Some(q) = arm {
            self.last_arm = Some(*q);
        }
        if let Some(n) = neck {
            let n = [n.yaw, n.pitch];
            if let Some(prev) = self.last_neck {
                let d = max_abs_diff(&n, &prev);
                self.out.neck_steps += 1;
                self.out.neck_target_step_max_rad = self.out.neck_target_step_max_rad.max(d);
                if switched {
                    self.out.neck_target_step_switch_max_rad =
                        self.out.neck_target_step_switch_max_rad.max(d);
                }
            }
            self.last_neck = Some(n);
        }
    }

    /// One control tick's setpoints, `dt` seconds after the previous tick's.
    pub fn on_tick(&mut self, arm: &[f64; 6], neck: &NeckPose, dt: f64) {
        let mut s = [0.0; 8];
        s[..6].copy_from_slice(arm);
        s[6] = neck.yaw;
        s[7] = neck.pitch;
        if self.filled == 3 && dt > 0.0 {
            let [a, b, c] = self.history;
            let dt3 = dt * dt * dt;
            let jerk = |i: usize| ((s[i] - 3.0 * c[i] + 3.0 * b[i] - a[i]) / dt3).abs();
            let arm_jerk = (0..6).map(jerk).fold(0.0, f64::max);
            let neck_jerk = (6..8).map(jerk).fold(0.0, f64::max);
            self.out.arm_jerk_max = self.out.arm_jerk_max.max(arm_jerk);
            self.out.neck_jerk_max = self.out.neck_jerk_max.max(neck_jerk);
            // Half a tick of slack: the ticks' sum of `dt` must not drop the window's last one.
            if self
                .since_switch_s
                .is_some_and(|t| t + 0.5 * dt < SWITCH_JERK_S)
            {
                self.out.arm_jerk_switch_max = self.out.arm_jerk_switch_max.max(arm_jerk);
            }
        }
        self.history = [self.history[1], self.history[2], s];
        self.filled = (self.filled + 1).min(3);
        if let Some(t) = &mut self.since_switch_s {
            *t += dt;
        }
    }

    /// Leaving policy mode (or entering it): nothing carries over.
    pub fn reset_motion(&mut self) {
        self.last_arm = None;
        self.last_neck = None;
        self.filled = 0;
        self.since_switch_s = None;
    }

    /// The maxima so far, with the medians of the target steps.
    pub fn result(&self) -> Smoothness {
        Smoothness {
            arm_target_step_p50_rad: median(&self.step_samples),
            arm_target_step_switch_p50_rad: median(&self.switch_step_samples),
            ..self.out
        }
    }
}

fn max_abs_diff<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn neck(yaw: f64, pitch: f64) -> NeckPose {
        NeckPose { yaw, pitch }
    }

    #[test]
    fn a_jump_at_a_switch_is_measured_apart_from_the_steps_between() {
        let mut m = SmoothnessMeter::new();
        let n = neck(0.0, 0.5);
        // A steady 0.01 rad per step on joint 0, a 0.07 rad jump at the switch (step 5).
        let mut q = [0.0; 6];
        for k in 0..10 {
            q[0] += if k == 5 { 0.07 } else { 0.01 };
            m.on_step(Some(&q), Some(&n), k == 5);
        }
        let r = m.result();
        assert_eq!(r.arm_steps, 9, "the first step has no step before it");
        assert_eq!(r.arm_switches, 1);
        assert!((r.arm_target_step_switch_max_rad - 0.07).abs() < 1e-12);
        assert!((r.arm_target_step_max_rad - 0.07).abs() < 1e-12);
        assert!((r.arm_target_step_p50_rad - 0.01).abs() < 1e-12);
        assert_eq!(r.neck_target_step_max_rad, 0.0);
    }

    #[test]
    fn a_step_across_a_hold_or_a_missing_arm_is_measured_from_the_last_target() {
        let mut m = SmoothnessMeter::new();
        m.on_step(Some(&[0.0; 6]), None, false);
        // (a hold here: no step) then a new chunk 0.5 rad away.
        m.on_step(Some(&[0.5; 6]), None, true);
        m.on_step(None, Some(&neck(0.1, 0.5)), false);
        m.on_step(Some(&[0.52; 6]), Some(&neck(0.13, 0.5)), false);
        let r = m.result();
        assert_eq!(r.arm_steps, 2);
        assert_eq!(r.arm_switches, 1);
        assert!((r.arm_target_step_switch_max_rad - 0.5).abs() < 1e-12);
        assert!((r.arm_target_step_max_rad - 0.5).abs() < 1e-12);
        assert!(
            (r.arm_target_step_p50_rad - 0.26).abs() < 1e-12,
            "the median of 0.5, 0.02"
        );
        assert!((r.neck_target_step_max_rad - 0.03).abs() < 1e-12);
        m.reset_motion();
        m.on_step(Some(&[3.0; 6]), None, true);
        assert_eq!(m.result().arm_steps, 2, "nothing carries over a reset");
    }

    #[test]
    fn jerk_is_the_third_difference_over_dt_cubed() {
        let mut m = SmoothnessMeter::new();
        let dt = 0.008;
        let n = neck(0.0, 0.5);
        // Constant velocity: zero jerk.
        for k in 0..6 {
            m.on_tick(&[k as f64 * 0.01; 6], &n, dt);
        }
        assert!(m.result().arm_jerk_max < 1e-6);
        // A cubic x = c t³ has jerk 6c everywhere; after a switch it is counted there too.
        let mut m = SmoothnessMeter::new();
        m.on_step(Some(&[0.0; 6]), None, true);
        let c = 2.0;
        for k in 0..6 {
            let t = k as f64 * dt;
            let mut q = [0.0; 6];
            q[3] = c * t * t * t;
            m.on_tick(&q, &n, dt);
        }
        let r = m.result();
        assert!(
            (r.arm_jerk_max - 6.0 * c).abs() < 1e-6,
            "{}",
            r.arm_jerk_max
        );
        assert!((r.arm_jerk_switch_max - 6.0 * c).abs() < 1e-6);
        assert_eq!(r.neck_jerk_max, 0.0);
        // Past the switch window the switch maximum stops growing.
        let mut m2 = m.clone();
        for _ in 0..(SWITCH_JERK_S / dt).round() as usize {
            m2.on_tick(&[0.0; 6], &n, dt);
        }
        let before = m2.result().arm_jerk_switch_max;
        m2.on_tick(&[5.0; 6], &n, dt);
        let r2 = m2.result();
        assert!(r2.arm_jerk_max > 1e6, "a 5 rad jump is a huge jerk");
        assert_eq!(r2.arm_jerk_switch_max, before);
    }
}
