//! `trials.jsonl`: one JSON line per finished evaluation trial, appended as each ends, read
//! back to resume. A line is written whole with one `write` and flushed to disk before the next
//! trial is counted, so a killed run leaves at most one torn (unterminated) last line, which
//! [`ResultsFile::open`] cuts off so that the trial runs again.
//!
//! Must not: run trials, decide classes, or skip a malformed *complete* line silently (it is an
//! error: the file is not what this code writes, and resuming over it would hide results).

use std::collections::HashSet;
use std::fs::File;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use kubi_robot::agent::AgentCounters;
use kubi_robot::executor::smoothness::Smoothness;
use serde::{Deserialize, Serialize};

use super::Mode;
use super::classify::Class;

/// The file's name inside `--out DIR`.
pub const FILE_NAME: &str = "trials.jsonl";

/// One trial as written to `trials.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub mode: Mode,
    /// The policy's name as asked for (`--policy`).
    pub policy: String,
    /// sha256 (hex) of `manifest.json` and each graph file in the manifest's order; `oracle` for
    /// the oracle; `remote:<name>` for a policy served elsewhere (not hashable from here).
    pub policy_hash: String,
    /// Grid position (0..44) and its cell.
    pub position: usize,
    pub row: u8,
    pub column: u8,
    pub seed: u64,
    pub trial: u32,
    pub jitter: f64,
    /// Seconds of policy control (simulated).
    pub seconds: f64,
    /// The robot's arm ensemble window (`--arm-window`); absent in lines written before it
    /// was an option, which ran with the paper's 10 ([`TrialRecord::arm_window`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_window: Option<usize>,
    /// How overlapping chunks were combined (`--blend`); absent: `ensemble`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blend: Option<String>,
    /// Injected reply latency, camera frames (`--reply-delay-steps`); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reply_delay_steps: Option<u32>,
    /// Latency injected into the served policy's replies (`--inject-latency-ms`,
    /// `--inject-jitter-ms`), ms; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub injected_latency_ms: Option<[f64; 2]>,
    /// Where the apple started (world, its centre, m).
    pub apple_start: [f64; 3],
    /// The whole apple in both eyes' images at the neck's rest pose (the camera model's
    /// 1280×720 view; `crate::eval::in_view_at_rest`): Table I's split.
    pub in_view: bool,
    /// How much of the apple each eye (left, right) shows at rest: `inside`, `partial`,
    /// `outside` (both `outside`: not visible at all).
    pub rest_visibility: [String; 2],
    /// `success` or `failure`.
    pub outcome: String,
    pub class: Class,
    /// Horizontal distance of the apple's centre from the plate's centre at the end, m.
    pub plate_offset_m: f64,
    pub apple_end: [f64; 3],
    /// Closest the tool point came to the apple's centre, m.
    pub min_tool_apple_m: f64,
    pub lifted: bool,
    /// The robot's state at its last tick: fault bits (`kubi_protocol::messages::faults`) and
    /// mode; absent if that state did not arrive.
    pub end_faults: Option<u32>,
    pub end_mode: Option<String>,
    /// The safety layer's totals at the last tick (refusals by the joint limits and the
    /// workspace/keep-out boxes, clamps, holds); absent in lines written before they were kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_safety: Option<kubi_protocol::messages::SafetyCounters>,
    pub counters: Counters,
    /// Policy mode's target steps at chunk switches and setpoint jerk
    /// (`kubi_robot::executor::smoothness`); absent in lines written before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smoothness: Option<Smoothness>,
    /// Wall-clock seconds the trial took.
    pub wall_s: f64,
    /// Which robot name (key space) ran it.
    pub robot: String,
    /// `kubi::software_version()`: the build and its git commit.
    pub software: String,
    /// The trial's MCAP recording, relative to `--out DIR` (`kubi eval --record`); absent where
    /// none was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
}

/// What identifies a trial across runs: a rerun skips the trials whose key is in the file.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TrialKey {
    pub mode: Mode,
    pub policy_hash: String,
    pub position: usize,
    pub seed: u64,
    pub trial: u32,
}

impl TrialRecord {
    /// The arm ensemble window the trial ran with (10 for lines without one).
    pub fn arm_window(&self) -> usize {
        self.arm_window
            .unwrap_or(kubi_robot::executor::ensemble::PAPER_WINDOW)
    }

    /// The blend the trial ran with (`ensemble` for lines without one).
    pub fn blend(&self) -> &str {
        self.blend
            .as_deref()
            .unwrap_or(kubi_robot::executor::ensemble::Blend::Ensemble.name())
    }

    pub fn key(&self) -> TrialKey {
        TrialKey {
            mode: self.mode,
            policy_hash: self.policy_hash.clone(),
            position: self.position,
            seed: self.seed,
            trial: self.trial,
        }
    }
}

/// The agent's counters as written into a trial's line.
pub type Counters = AgentCounters;

/// `DIR/trials.jsonl` opened for resuming and appending.
#[derive(Debug)]
pub struct ResultsFile {
    path: PathBuf,
    file: File,
    records: Vec<TrialRecord>,
    keys: HashSet<TrialKey>,
    /// Bytes of a torn last line that were cut off when the file was opened.
    pub torn_bytes: usize,
}

impl ResultsFile {
    /// Open (or create) `dir/trials.jsonl`: read every complete line, cut off a torn last one.
    pub fn open(dir: &Path) -> Result<ResultsFile> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join(FILE_NAME);
        let read = crate::jsonl::read::<TrialRecord>(&path, "a trial record")?;
        let file = crate::jsonl::open_append(&path, &read)?;
        let torn_bytes = read.torn_bytes;
        let records: Vec<TrialRecord> = read.lines.into_iter().map(|(r, _)| r).collect();
        let keys = records.iter().map(TrialRecord::key).collect();
        Ok(ResultsFile {
            path,
            file,
            records,
            keys,
            torn_bytes,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every record in the file (read at open and appended since), in file order.
    pub fn records(&self) -> &[TrialRecord] {
        &self.records
    }

    /// The keys of every record in the file.
    pub fn keys(&self) -> &HashSet<TrialKey> {
        &self.keys
    }

    /// The record of the trial with this key, if the file has one.
    pub fn get(&self, key: &TrialKey) -> Option<&TrialRecord> {
        if !self.keys.contains(key) {
            return None;
        }
        self.records.iter().find(|r| &r.key() == key)
    }

    /// Append one record as one line, flushed to disk before returning.
    pub fn append(&mut self, record: &TrialRecord) -> Result<()> {
        if self.keys.contains(&record.key()) {
            bail!("{}: this trial is in the file already", self.path.display());
        }
        crate::jsonl::append(&mut self.file, &self.path, std::slice::from_ref(record))?;
        self.keys.insert(record.key());
        self.records.push(record.clone());
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn record(position: usize, trial: u32) -> TrialRecord {
        TrialRecord {
            mode: Mode::Deterministic,
            policy: "oracle".into(),
            policy_hash: "oracle".into(),
            position,
            row: 0,
            column: 0,
            seed: 1001,
            trial,
            jitter: 0.5,
            seconds: 20.0,
            arm_window: Some(50),
            blend: None,
            reply_delay_steps: None,
            injected_latency_ms: None,
            apple_start: [0.5, -0.1, 0.755],
            in_view: true,
            rest_visibility: ["inside".into(), "inside".into()],
            outcome: "success".into(),
            class: Class::Success,
            plate_offset_m: 0.01,
            apple_end: [0.5, 0.15, 0.767],
            min_tool_apple_m: 0.002,
            lifted: true,
            end_faults: Some(0),
            end_mode: Some("Policy".into()),
            end_safety: None,
            counters: Counters::default(),
            smoothness: None,
            wall_s: 3.5,
            robot: "eval".into(),
            software: crate::software_version(),
            recording: None,
        }
    }

    #[test]
    fn records_survive_a_reopen_and_a_torn_last_line_is_cut_off() {
        let dir = tempfile::tempdir().unwrap();
        let mut f = ResultsFile::open(dir.path()).unwrap();
        assert!(f.records().is_empty());
        f.append(&record(3, 0)).unwrap();
        f.append(&record(3, 1)).unwrap();
        assert!(f.append(&record(3, 1)).is_err(), "a key twice");
        drop(f);
        // Killed while writing the third line.
        let path = dir.path().join(FILE_NAME);
        let whole = std::fs::read(&path).unwrap();
        let third = serde_json::to_string(&record(4, 0)).unwrap();
        let mut torn = whole.clone();
        torn.extend_from_slice(&third.as_bytes()[..third.len() / 2]);
        std::fs::write(&path, &torn).unwrap();
        let mut f = ResultsFile::open(dir.path()).unwrap();
        assert_eq!(f.torn_bytes, third.len() / 2);
        assert_eq!(f.records(), &[record(3, 0), record(3, 1)]);
        assert!(f.get(&record(3, 1).key()).is_some());
        assert!(f.get(&record(4, 0).key()).is_none());
        // The torn bytes are gone; the rewritten line follows the good ones.
        assert_eq!(std::fs::read(&path).unwrap(), whole);
        f.append(&record(4, 0)).unwrap();
        drop(f);
        let f = ResultsFile::open(dir.path()).unwrap();
        assert_eq!(f.records().len(), 3);
        assert_eq!(f.torn_bytes, 0);
    }

    #[test]
    fn a_malformed_complete_line_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let line = serde_json::to_string(&record(1, 0)).unwrap();
        std::fs::write(
            dir.path().join(FILE_NAME),
            format!("{line}\n{{\"not\": \"a record\"}}\n"),
        )
        .unwrap();
        let e = ResultsFile::open(dir.path()).unwrap_err();
        assert!(format!("{e:#}").contains("line 2"), "{e:#}");
    }
}
