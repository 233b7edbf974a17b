//! ACT's temporal ensemble (Zhao et al. 2023) as the paper uses it: for step `t`, average the
//! predictions for `t` of the most recent chunks (at most `window`, 10 in the paper) with
//! weights `exp(−k·i)`, `i = 0` for the *oldest* of them, `k = 0.01`.
//!
//! Pure data, no clock: a chunk is filed under the step of the observation it answered, and
//! entry `i` is the prediction for step `obs_step + 1 + i` (as `PolicyOutput` says), so a chunk
//! that arrives late (a remote server) is still aligned to the right steps. Predictions that
//! happen to be exactly zero are kept (the reference implementation drops them, a known bug):
//! coverage is tracked explicitly, never inferred from the values.
//!
//! Used for the arm chunk (`D = 10`, absolute poses) and the neck chunk (`D = 2`); the chunk
//! executor ([`super`]) owns one of each, and is its only user.
//!
//! [`Blend::Merge`] is the alternative issue #13 compares against: LeRobot async inference's
//! `weighted_average` aggregate, where each arriving chunk overwrites the action queue's
//! overlapping entries with `old · queued + (1 − old) · new` (LeRobot: 0.3 / 0.7). Folding the
//! covering chunks from the oldest observation to the newest gives the same value the queue
//! would hold when chunks arrive in observation order, and the right one when they do not.
//!
//! [`Blend::Sync`] is synchronous execution, issue #13's other comparison: the executor holds
//! one chunk at a time (re-based to the step it is filed at, cut to [`SYNC_HORIZON`] entries)
//! and asks again only once it has run out; the ensemble then only looks up that chunk.
//!
//! Must not: keep time, do I/O, or know what the actions mean.

use std::collections::VecDeque;

/// The paper's `k`.
pub const PAPER_K: f32 = 0.01;
/// The paper's window: the last 10 chunks.
pub const PAPER_WINDOW: usize = 10;

#[derive(Debug, Clone)]
struct Chunk<const D: usize> {
    obs_step: u64,
    actions: Vec<[f32; D]>,
}

impl<const D: usize> Chunk<D> {
    /// The prediction for `step`, if this chunk covers it.
    fn at(&self, step: u64) -> Option<&[f32; D]> {
        let offset = step.checked_sub(self.obs_step)?.checked_sub(1)?;
        self.actions.get(usize::try_from(offset).ok()?)
    }

    fn last_step(&self) -> u64 {
        self.obs_step + self.actions.len() as u64
    }
}

/// How the predictions of overlapping chunks for one step combine.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Blend {
    /// The paper's temporal ensemble: weights `exp(−k·i)`, `i = 0` the oldest of the last
    /// `window` covering chunks.
    #[default]
    Ensemble,
    /// LeRobot's merge: the covering chunks folded oldest to newest, `a ← old·a + (1 − old)·new`
    /// (`window` ignored: the fold already forgets old chunks geometrically).
    Merge { old: f32 },
    /// Synchronous execution (the robot waits): one chunk at a time, its first
    /// [`SYNC_HORIZON`] entries run from the step it is filed at, then the next observation
    /// goes out and the robot holds until its reply is filed (the chunk executor does the
    /// asking and the re-basing; here a step is covered by that one chunk).
    Sync,
    /// LeRobot async inference's client as it runs: its merge (0.3 queued / 0.7 new, as
    /// [`Blend::LEROBOT`]) with its send trigger — an observation goes out when the steps still
    /// queued are at most [`LEROBOT_THRESHOLD`] of a chunk (`chunk_size_threshold`, default
    /// 0.5), one at a time (its server holds one observation) — instead of kubi's ask-ahead.
    Lerobot,
}

/// LeRobot's `chunk_size_threshold` default: send when `queue / chunk ≤ 0.5`.
pub const LEROBOT_THRESHOLD: f64 = 0.5;

/// Entries of a chunk synchronous execution runs before it asks again: the neck chunk's length
/// (10 steps, 333 ms), so both chunks cover every step they run and the neck re-observes as
/// often as its model predicts.
pub const SYNC_HORIZON: usize = 10;

impl Blend {
    /// LeRobot async inference's default `weighted_average`: 0.3 queued, 0.7 new.
    pub const LEROBOT: Blend = Blend::Merge { old: 0.3 };

    /// `ensemble` or `lerobot-merge` (the CLI's and `trials.jsonl`'s names).
    pub fn name(self) -> &'static str {
        match self {
            Blend::Ensemble => "ensemble",
            Blend::Merge { .. } => "lerobot-merge",
            Blend::Sync => "sync",
            Blend::Lerobot => "lerobot",
        }
    }

    /// The merge's weight of what is queued, for the blends that merge (LeRobot's).
    pub fn merge_old(self) -> Option<f32> {
        match self {
            Blend::Merge { old } => Some(old),
            Blend::Lerobot => Blend::LEROBOT.merge_old(),
            Blend::Ensemble | Blend::Sync => None,
        }
    }

    /// The inverse of [`Blend::name`] (`lerobot-merge` is 0.3 / 0.7).
    pub fn from_name(name: &str) -> Option<Blend> {
        match name {
            "ensemble" => Some(Blend::Ensemble),
            "lerobot-merge" => Some(Blend::LEROBOT),
            "sync" => Some(Blend::Sync),
            "lerobot" => Some(Blend::Lerobot),
            _ => None,
        }
    }
}

/// Chunks received so far, ordered by the step of their observation.
#[derive(Debug, Clone)]
pub struct TemporalEnsemble<const D: usize> {
    k: f32,
    window: usize,
    blend: Blend,
    chunks: VecDeque<Chunk<D>>,
}

impl<const D: usize> Default for TemporalEnsemble<D> {
    fn default() -> Self {
        Self::paper()
    }
}

impl<const D: usize> TemporalEnsemble<D> {
    /// `k` the weight decay, `window` the most chunks averaged (at least 1).
    pub fn new(k: f32, window: usize) -> Self {
        TemporalEnsemble {
            k,
            window: window.max(1),
            blend: Blend::Ensemble,
            chunks: VecDeque::new(),
        }
    }

    /// The same, combining overlapping chunks by `blend`.
    pub fn with_blend(mut self, blend: Blend) -> Self {
        self.blend = blend;
        self
    }

    /// `k = 0.01`, window 10.
    pub fn paper() -> Self {
        Self::new(PAPER_K, PAPER_WINDOW)
    }

    /// File the chunk that answered the observation of `obs_step` (entry `i` for step
    /// `obs_step + 1 + i`). A second chunk for the same step replaces the first; empty chunks
    /// are ignored.
    pub fn insert(&mut self, obs_step: u64, actions: Vec<[f32; D]>) {
        if actions.is_empty() {
            return;
        }
        let pos = self.chunks.partition_point(|c| c.obs_step < obs_step);
        let chunk = Chunk { obs_step, actions };
        match self.chunks.get_mut(pos) {
            Some(c) if c.obs_step == obs_step => *c = chunk,
            _ => self.chunks.insert(pos, chunk),
        }
    }

    /// The ensembled action for `step`: `None` when no chunk covers it.
    pub fn action_at(&self, step: u64) -> Option<[f32; D]> {
        let covering = || self.chunks.iter().filter_map(|c| c.at(step));
        if let Some(old) = self.blend.merge_old() {
            // One walk: the fold needs no count.
            let old = f64::from(old);
            let mut it = covering();
            let mut acc = it.next()?.map(f64::from);
            for a in it {
                for (s, v) in acc.iter_mut().zip(a.iter()) {
                    *s = old * *s + (1.0 - old) * f64::from(*v);
                }
            }
            return Some(acc.map(|s| s as f32));
        }
        // Counted first, then walked again: no allocation (this runs in the control loop).
        let n = covering().count();
        if n == 0 {
            return None;
        }
        let mut sum = [0.0f64; D];
        let mut total = 0.0f64;
        for (i, a) in covering().skip(n.saturating_sub(self.window)).enumerate() {
            let w = (-f64::from(self.k) * i as f64).exp();
            total += w;
            for (s, v) in sum.iter_mut().zip(a.iter()) {
                *s += w * f64::from(*v);
            }
        }
        Some(sum.map(|s| (s / total) as f32))
    }

    /// Forget chunks that cover nothing at or after `step`.
    pub fn prune(&mut self, step: u64) {
        self.chunks.retain(|c| c.last_step() >= step);
    }

    /// The last step any held chunk covers (`None` when none is held).
    pub fn last_covered_step(&self) -> Option<u64> {
        self.chunks.iter().map(Chunk::last_step).max()
    }

    /// Chunks held.
    pub fn len(&self) -> usize {
        self.chunks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    pub fn clear(&mut self) {
        self.chunks.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f64) {
        assert!((f64::from(a) - b).abs() < 1e-5, "{a} vs {b}");
    }

    /// Chunks from observations 0, 1, 2 (three, three and two steps long).
    fn hand_case(order: &[usize], window: usize) -> TemporalEnsemble<1> {
        let chunks = [
            (0, vec![[1.0], [2.0], [3.0]]),
            (1, vec![[10.0], [20.0], [0.0]]),
            (2, vec![[0.0], [0.0]]),
        ];
        let mut e = TemporalEnsemble::new(PAPER_K, window);
        for &k in order {
            e.insert(chunks[k].0, chunks[k].1.clone());
        }
        e
    }

    #[test]
    fn hand_computed_weights_oldest_first_and_zeros_kept() {
        let e = hand_case(&[0, 1, 2], 10);
        // Step 3: 3 (obs 0, weight 1), 20 (obs 1, e^-0.01), 0 (obs 2, e^-0.02).
        // (3 + 20·0.990049834) / (1 + 0.990049834 + 0.980198673) = 7.6764609…
        close(e.action_at(3).expect("covered")[0], 7.676460949586826);
        // Dropping the zero would give 11.4575; it must not.
        assert!((e.action_at(3).expect("covered")[0] - 11.4575).abs() > 1.0);
        // Step 1: only obs 0 covers it.
        close(e.action_at(1).expect("covered")[0], 1.0);
        // Step 0 is nobody's; step 5 is past every chunk.
        assert_eq!(e.action_at(0), None);
        assert_eq!(e.action_at(5), None);
    }

    #[test]
    fn late_chunks_align_by_their_observation_step() {
        let in_order = hand_case(&[0, 1, 2], 10);
        let late = hand_case(&[2, 0, 1], 10);
        for step in 0..6 {
            assert_eq!(
                in_order.action_at(step),
                late.action_at(step),
                "step {step}"
            );
        }
    }

    #[test]
    fn coverage_queries_by_hand() {
        let e = hand_case(&[2, 0, 1], 10);
        // obs 0 covers 1..=3, obs 1 covers 2..=4, obs 2 covers 3..=4.
        assert_eq!(e.last_covered_step(), Some(4));
        let empty: TemporalEnsemble<1> = TemporalEnsemble::paper();
        assert_eq!(empty.last_covered_step(), None);
    }

    #[test]
    fn window_keeps_the_most_recent_chunks() {
        let e = hand_case(&[0, 1, 2], 2);
        // Step 3 with window 2: 20 (weight 1) and 0 (weight e^-0.01).
        close(e.action_at(3).expect("covered")[0], 10.049999583337499);
    }

    #[test]
    fn lerobots_merge_by_hand_and_as_its_queue_would_hold_it() {
        let e = hand_case(&[2, 0, 1], 10).with_blend(Blend::LEROBOT);
        // Step 1: only obs 0. Step 2: 2 then 10 → 0.3·2 + 0.7·10 = 7.6.
        close(e.action_at(1).expect("covered")[0], 1.0);
        close(e.action_at(2).expect("covered")[0], 7.6);
        // Step 3: ((0.3·3 + 0.7·20)·0.3 + 0.7·0) = 4.47 — the order of observations, not of
        // arrival (obs 2 was filed first).
        close(e.action_at(3).expect("covered")[0], 4.47);
        // LeRobot's queue, chunks arriving in order: each overwrites the overlap.
        let mut queue: std::collections::BTreeMap<u64, f64> = Default::default();
        for (obs, chunk) in [
            (0u64, vec![1.0, 2.0, 3.0]),
            (1, vec![10.0, 20.0, 0.0]),
            (2, vec![0.0, 0.0]),
        ] {
            for (i, v) in chunk.into_iter().enumerate() {
                let step = obs + 1 + i as u64;
                let q = queue.get(&step).map_or(v, |q| 0.3 * q + 0.7 * v);
                queue.insert(step, q);
            }
        }
        for (step, q) in queue {
            close(e.action_at(step).expect("covered")[0], q);
        }
        assert_eq!(
            Blend::from_name(Blend::LEROBOT.name()),
            Some(Blend::LEROBOT)
        );
        assert_eq!(Blend::from_name("ensemble"), Some(Blend::Ensemble));
        assert_eq!(Blend::from_name("mean"), None);
    }

    #[test]
    fn replace_prune_and_vectors() {
        let mut e: TemporalEnsemble<2> = TemporalEnsemble::paper();
        e.insert(5, vec![[1.0, -1.0]; 3]);
        e.insert(5, vec![[2.0, -2.0]; 3]);
        e.insert(6, vec![]);
        assert_eq!(e.len(), 1);
        assert_eq!(e.action_at(6), Some([2.0, -2.0]));
        e.prune(8);
        assert_eq!(e.len(), 1);
        e.prune(9);
        assert!(e.is_empty());
    }
}
