//! `kubi dataset info`: what a recording, or a folder of them, holds — episodes and their
//! metadata, durations, per-channel message counts and rates, gaps, log times going backwards,
//! outcome counts, and which files were cut off (and need `kubi dataset repair`).
//!
//! Must not: change a file (it only reads; [`crate::repair`] writes a salvaged copy).

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use mcap::records::Record;

use super::reader::{self, Event, Flow};
use super::recorder::episode_files;
use super::{RecordError, meta};

/// One channel of one file.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    pub topic: String,
    pub messages: u64,
    pub bytes: u64,
    pub first_ns: u64,
    pub last_ns: u64,
    /// Mean message rate over the channel's span (Hz).
    pub rate_hz: f64,
    /// Median interval between consecutive log times (s).
    pub median_interval_s: f64,
    /// Longest interval (s).
    pub max_gap_s: f64,
    /// Intervals longer than 2.5× the median.
    pub gaps: u64,
    /// Times the log time went backwards in file order.
    pub non_monotonic: u64,
}

/// One recording.
#[derive(Debug, Clone, PartialEq)]
pub struct FileInfo {
    pub path: PathBuf,
    pub file_bytes: u64,
    /// Ends with MCAP's footer (else it was cut off: repair it).
    pub complete: bool,
    /// Why reading stopped early, for a file cut off or damaged.
    pub stopped: Option<String>,
    pub chunks: u64,
    /// The `kubi.episode` metadata.
    pub episode: Option<BTreeMap<String, String>>,
    /// The `kubi.episode_end` metadata (absent when the recorder died).
    pub episode_end: Option<BTreeMap<String, String>>,
    /// Earliest to latest log time (s).
    pub duration_s: f64,
    pub channels: Vec<ChannelInfo>,
}

impl FileInfo {
    /// `success` / `failure` / `unknown`, or `unfinished` without an end record.
    pub fn outcome(&self) -> &str {
        self.episode_end
            .as_ref()
            .and_then(|m| m.get("outcome"))
            .map_or("unfinished", String::as_str)
    }

    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.iter().find(|c| c.topic == topic)
    }

    fn episode_field(&self, k: &str) -> &str {
        self.episode
            .as_ref()
            .and_then(|m| m.get(k))
            .map_or("?", String::as_str)
    }
}

/// Files and what went wrong reading others.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DatasetInfo {
    pub files: Vec<FileInfo>,
    pub errors: Vec<(PathBuf, String)>,
}

impl DatasetInfo {
    /// Episodes per outcome.
    pub fn outcomes(&self) -> BTreeMap<String, u64> {
        let mut m = BTreeMap::new();
        for f in &self.files {
            *m.entry(f.outcome().to_owned()).or_default() += 1;
        }
        m
    }

    pub fn total_duration_s(&self) -> f64 {
        self.files.iter().map(|f| f.duration_s).sum()
    }
}

#[derive(Default)]
struct Acc {
    times: Vec<u64>,
    bytes: u64,
    non_monotonic: u64,
    last: Option<u64>,
}

/// Inspect one file.
pub fn inspect_file(path: &Path) -> Result<FileInfo, RecordError> {
    let (src, len) = reader::open(path)?;
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut acc: BTreeMap<String, Acc> = BTreeMap::new();
    let mut episode = None;
    let mut episode_end = None;
    let mut handle = |r: &Record<'static>| match r {
        Record::Channel(c) => {
            topics.insert(c.id, c.topic.clone());
            acc.entry(c.topic.clone()).or_default();
        }
        Record::Message { header, data } => {
            if let Some(t) = topics.get(&header.channel_id) {
                let a = acc.entry(t.clone()).or_default();
                if a.last.is_some_and(|l| header.log_time < l) {
                    a.non_monotonic += 1;
                }
                a.last = Some(header.log_time);
                a.times.push(header.log_time);
                a.bytes += data.len() as u64;
            }
        }
        Record::Metadata(m) if m.name == meta::EPISODE => episode = Some(m.metadata.clone()),
        Record::Metadata(m) if m.name == meta::EPISODE_END => {
            episode_end = Some(m.metadata.clone())
        }
        _ => {}
    };
    let end = reader::walk(src, len, path, |e| {
        match e {
            Event::Record(r) => handle(&r),
            Event::Chunk(rs) => rs.iter().for_each(&mut handle),
        }
        Ok(Flow::Continue)
    })?;
    let mut channels = Vec::new();
    let (mut lo, mut hi) = (u64::MAX, 0u64);
    for (topic, mut a) in acc {
        a.times.sort_unstable();
        let n = a.times.len() as u64;
        let (first, last) = match (a.times.first(), a.times.last()) {
            (Some(f), Some(l)) => (*f, *l),
            _ => (0, 0),
        };
        if n > 0 {
            lo = lo.min(first);
            hi = hi.max(last);
        }
        let mut intervals: Vec<u64> = a.times.windows(2).map(|w| w[1] - w[0]).collect();
        intervals.sort_unstable();
        let median = intervals.get(intervals.len() / 2).copied().unwrap_or(0);
        let max_gap = intervals.last().copied().unwrap_or(0);
        let gaps = intervals
            .iter()
            .filter(|i| median > 0 && **i as f64 > 2.5 * median as f64)
            .count() as u64;
        let span = last.saturating_sub(first) as f64 / 1e9;
        channels.push(ChannelInfo {
            topic,
            messages: n,
            bytes: a.bytes,
            first_ns: first,
            last_ns: last,
            rate_hz: if span > 0.0 {
                (n - 1) as f64 / span
            } else {
                0.0
            },
            median_interval_s: median as f64 / 1e9,
            max_gap_s: max_gap as f64 / 1e9,
            gaps,
            non_monotonic: a.non_monotonic,
        });
    }
    Ok(FileInfo {
        path: path.to_owned(),
        file_bytes: len,
        complete: end.complete,
        stopped: end.stopped,
        chunks: end.chunks,
        episode,
        episode_end,
        duration_s: if hi >= lo {
            (hi - lo) as f64 / 1e9
        } else {
            0.0
        },
        channels,
    })
}

/// Inspect a file, or every `.mcap` file in a folder.
pub fn inspect(path: &Path) -> Result<DatasetInfo, RecordError> {
    let files = if path.is_dir() {
        episode_files(path)?
    } else {
        vec![path.to_owned()]
    };
    let mut info = DatasetInfo::default();
    for f in files {
        match inspect_file(&f) {
            Ok(i) => info.files.push(i),
            Err(e) => info.errors.push((f, e.to_string())),
        }
    }
    Ok(info)
}

impl fmt::Display for DatasetInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for file in &self.files {
            writeln!(
                f,
                "{}  ({:.1} MB, {} chunks{})",
                file.path.display(),
                file.file_bytes as f64 / 1e6,
                file.chunks,
                if file.complete {
                    String::new()
                } else {
                    format!(
                        ", CUT OFF: {} — run `kubi dataset repair`",
                        file.stopped.as_deref().unwrap_or("no footer")
                    )
                }
            )?;
            writeln!(
                f,
                "  episode: robot {}, task {:?}, mode {}, apple {}, outcome {}, {:.2} s, recorded by {}",
                file.episode_field("robot"),
                file.episode_field("task"),
                file.episode_field("operator_mode"),
                match file.episode_field("apple_position") {
                    "" => "unknown",
                    a => a,
                },
                file.outcome(),
                file.duration_s,
                file.episode_field("software_version"),
            )?;
            if let Some(d) = file.episode_end.as_ref().and_then(|m| m.get("drops")) {
                writeln!(f, "  recorder drops: {d}")?;
            }
            writeln!(
                f,
                "  {:<16} {:>8} {:>9} {:>10} {:>10} {:>6} {:>9}",
                "channel", "messages", "rate Hz", "median ms", "max gap ms", "gaps", "backwards"
            )?;
            for c in &file.channels {
                writeln!(
                    f,
                    "  {:<16} {:>8} {:>9.1} {:>10.1} {:>10.1} {:>6} {:>9}",
                    c.topic,
                    c.messages,
                    c.rate_hz,
                    c.median_interval_s * 1e3,
                    c.max_gap_s * 1e3,
                    c.gaps,
                    c.non_monotonic
                )?;
            }
        }
        for (p, e) in &self.errors {
            writeln!(f, "{}: unreadable: {e}", p.display())?;
        }
        let outcomes: Vec<String> = self
            .outcomes()
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect();
        write!(
            f,
            "{} episode(s), {:.1} s in all; outcomes: {}",
            self.files.len(),
            self.total_duration_s(),
            if outcomes.is_empty() {
                "none".to_owned()
            } else {
                outcomes.join(", ")
            }
        )
    }
}
