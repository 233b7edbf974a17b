//! `kubi dataset repair`: salvage a recording cut off by a crash (or damaged later).
//!
//! A recorder killed mid-episode leaves a file without MCAP's summary and footer, usually with a
//! half-written chunk at its end (its header still holds the writer's placeholder lengths). The
//! repair walks the file from the start, keeps every chunk that is complete and whose CRC checks
//! out — with the schemas and channels it defines and the metadata records between chunks — and
//! writes them into a new, valid file with a fresh summary. It stops at the first record that is
//! incomplete or damaged and says so. A `kubi.repair` metadata record notes where the file came
//! from and what was lost.
//!
//! Must not: change the source file; the salvage always goes into a new file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::McapError;
use mcap::records::{Metadata, Record};

use super::RecordError;
use super::reader::{self, Event, Flow};

/// What a repair salvaged.
#[derive(Debug, Clone, PartialEq)]
pub struct RepairReport {
    pub input: PathBuf,
    pub output: PathBuf,
    pub input_bytes: u64,
    pub output_bytes: u64,
    /// The input was already complete (nothing was lost; the output is a rewrite).
    pub was_complete: bool,
    /// Why the walk stopped (the cut-off point), if it did.
    pub stopped: Option<String>,
    pub chunks: u64,
    /// Messages salvaged, by topic.
    pub messages: BTreeMap<String, u64>,
    pub metadata_records: u64,
    /// Messages of channels whose definition was lost (skipped).
    pub orphaned: u64,
}

impl RepairReport {
    pub fn total_messages(&self) -> u64 {
        self.messages.values().sum()
    }
}

/// The default output of repairing `input`: `NAME.repaired.mcap` beside it.
pub fn default_output(input: &Path) -> PathBuf {
    let stem = input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".to_owned());
    input.with_file_name(format!("{stem}.repaired.mcap"))
}

struct Out {
    mcap: mcap::Writer<BufWriter<File>>,
    topics: BTreeMap<u16, String>,
    report: RepairReport,
    /// Past the data section: the summary only repeats what was read (or indexes it).
    in_summary: bool,
}

impl Out {
    /// Copy one record. A record that cannot be copied (damaged content outside any CRC) ends
    /// the salvage there, as a cut would.
    fn apply(&mut self, r: &Record<'static>) -> Result<Flow, RecordError> {
        if self.in_summary {
            return Ok(Flow::Continue);
        }
        match self.copy(r) {
            Ok(()) => Ok(Flow::Continue),
            Err(RecordError::Mcap(e)) => Ok(Flow::Stop(format!("a damaged record: {e}"))),
            Err(e) => Err(e),
        }
    }

    fn copy(&mut self, r: &Record<'static>) -> Result<(), RecordError> {
        match r {
            Record::DataEnd(_) => self.in_summary = true,
            Record::Schema { header, data } => {
                self.mcap
                    .add_schema_with_id(header.id, &header.name, &header.encoding, data)?;
            }
            Record::Channel(c) => {
                self.mcap.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )?;
                self.topics.insert(c.id, c.topic.clone());
            }
            Record::Message { header, data } => {
                match self.mcap.write_to_known_channel(header, data) {
                    Ok(()) => {
                        let topic = self
                            .topics
                            .get(&header.channel_id)
                            .cloned()
                            .unwrap_or_default();
                        *self.report.messages.entry(topic).or_default() += 1;
                    }
                    Err(McapError::UnknownChannel(..)) => self.report.orphaned += 1,
                    Err(e) => return Err(e.into()),
                }
            }
            Record::Metadata(m) => {
                self.mcap.write_metadata(m)?;
                self.report.metadata_records += 1;
            }
            Record::Attachment { header, data, .. } => {
                self.mcap.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name.clone(),
                    media_type: header.media_type.clone(),
                    data: std::borrow::Cow::Borrowed(data),
                })?;
            }
            // Indexes, statistics and the footer are rebuilt by the writer.
            _ => {}
        }
        Ok(())
    }
}

/// Salvage `input` into `output` (which must not exist).
pub fn repair(input: &Path, output: &Path) -> Result<RepairReport, RecordError> {
    if input == output {
        return Err(RecordError::Format(
            "repair writes a new file: give an output other than the input".into(),
        ));
    }
    let (src, len) = reader::open(input)?;
    let file = File::options()
        .write(true)
        .create_new(true)
        .open(output)
        .map_err(|e| RecordError::io(output, e))?;
    let mcap = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .library(format!(
            "kubi-record/{} repair (mcap-rust)",
            env!("CARGO_PKG_VERSION")
        ))
        .create(BufWriter::with_capacity(1 << 20, file))?;
    let mut out = Out {
        mcap,
        topics: BTreeMap::new(),
        in_summary: false,
        report: RepairReport {
            input: input.to_owned(),
            output: output.to_owned(),
            input_bytes: len,
            output_bytes: 0,
            was_complete: false,
            stopped: None,
            chunks: 0,
            messages: BTreeMap::new(),
            metadata_records: 0,
            orphaned: 0,
        },
    };
    let end = reader::walk(src, len, input, |e| match e {
        Event::Record(r) => out.apply(&r),
        Event::Chunk(records) => {
            for r in &records {
                if let Flow::Stop(why) = out.apply(r)? {
                    return Ok(Flow::Stop(why));
                }
            }
            Ok(Flow::Continue)
        }
    })?;
    let mut note = BTreeMap::new();
    note.insert(
        "source".to_owned(),
        input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
    );
    note.insert("source_bytes".to_owned(), len.to_string());
    note.insert("source_complete".to_owned(), end.complete.to_string());
    note.insert(
        "stopped".to_owned(),
        end.stopped.clone().unwrap_or_default(),
    );
    note.insert("chunks".to_owned(), end.chunks.to_string());
    note.insert(
        "messages".to_owned(),
        out.report.total_messages().to_string(),
    );
    out.mcap.write_metadata(&Metadata {
        name: "kubi.repair".to_owned(),
        metadata: note,
    })?;
    out.mcap.finish()?;
    let mut report = out.report;
    report.was_complete = end.complete;
    report.stopped = end.stopped;
    report.chunks = end.chunks;
    report.output_bytes = std::fs::metadata(output)
        .map_err(|e| RecordError::io(output, e))?
        .len();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::{EpisodeReader, Recorded};
    use crate::writer::{EpisodeMeta, EpisodeWriter, WriterOptions};
    use crate::{Topic, info};
    use kubi_protocol::messages::{EpisodeInfo, Outcome, RobotState};
    use kubi_protocol::{Header, encode};
    use std::time::Duration;

    /// An episode of `n` states, a chunk closed after every message.
    fn episode(dir: &Path, n: u64) -> PathBuf {
        let path = dir.join("ep.mcap");
        let opts = WriterOptions {
            flush_interval: Duration::ZERO,
            ..Default::default()
        };
        let meta = EpisodeMeta {
            robot: "unit".into(),
            info: EpisodeInfo {
                task: "t".into(),
                ..Default::default()
            },
            software_version: "test".into(),
            start_ns: 1,
            model: kubi_robot_model::RobotModel::desk(),
        };
        let mut w = EpisodeWriter::create(&path, meta, &opts).unwrap();
        for i in 0..n {
            let s = RobotState {
                step: i,
                ee_pose: kubi_protocol::rotation::Pose10::from_isometry(
                    &nalgebra::Isometry3::identity(),
                    0.0,
                )
                .to_array(),
                ..Default::default()
            };
            let bytes = encode(&s, &Header::new::<RobotState>(i, 1_000 + i, 2_000 + i)).unwrap();
            w.write_payload(Topic::State, &bytes, 3_000 + i).unwrap();
        }
        w.write_payload(Topic::State, b"garbage", 0).unwrap();
        let summary = w.finish(Outcome::Failure, 9, [0; Topic::COUNT]).unwrap();
        assert_eq!(summary.messages[Topic::State.index()], n);
        assert_eq!(summary.malformed[Topic::State.index()], 1);
        path
    }

    fn steps(path: &Path) -> Vec<u64> {
        let mut out = Vec::new();
        EpisodeReader::open(path)
            .unwrap()
            .messages(|r, _| {
                if let Recorded::State(h, s) = r {
                    assert_eq!(h.seq, s.step);
                    out.push(s.step);
                }
            })
            .unwrap();
        out
    }

    #[test]
    fn every_cut_of_a_file_repairs_into_a_prefix_of_it() {
        let dir = tempfile::tempdir().unwrap();
        let full = episode(dir.path(), 40);
        let bytes = std::fs::read(&full).unwrap();
        let all = steps(&full);
        assert_eq!(all, (0..40).collect::<Vec<_>>());
        let mut best = 0;
        for (i, cut) in (0..bytes.len())
            .step_by(97)
            .chain([bytes.len()])
            .enumerate()
        {
            let input = dir.path().join(format!("cut-{i}.mcap"));
            std::fs::write(&input, &bytes[..cut]).unwrap();
            let output = dir.path().join(format!("cut-{i}.repaired.mcap"));
            let r = repair(&input, &output).unwrap();
            let got = steps(&output);
            assert_eq!(got, all[..got.len()], "cut at {cut}");
            assert!(got.len() >= best, "a longer cut salvaged less");
            best = got.len();
            let i = info::inspect_file(&output).unwrap();
            assert!(i.complete);
            assert_eq!(r.was_complete, cut == bytes.len());
            assert_eq!(r.total_messages(), 2 * got.len() as u64, "state + tf");
        }
        assert_eq!(best, 40);
        // Cut in the middle: metadata survives, the end record does not.
        let half = dir.path().join("half.mcap");
        std::fs::write(&half, &bytes[..bytes.len() / 2]).unwrap();
        let out = default_output(&half);
        assert_eq!(out, dir.path().join("half.repaired.mcap"));
        repair(&half, &out).unwrap();
        let meta = EpisodeReader::open(&out).unwrap().metadata().unwrap();
        assert_eq!(meta["kubi.episode"]["task"], "t");
        assert!(!meta.contains_key("kubi.episode_end"));
    }

    #[test]
    fn garbage_and_damage_are_reported_not_panicked_on() {
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.mcap");
        std::fs::write(&junk, b"definitely not an mcap file").unwrap();
        let r = repair(&junk, &dir.path().join("junk.out.mcap")).unwrap();
        assert_eq!(r.total_messages(), 0);
        assert!(r.stopped.is_some());
        // Flip bytes inside the file: the walk stops at the damaged chunk.
        // 200 chunks of one state each: 40 % into the file is inside the data section.
        let full = episode(dir.path(), 200);
        let mut bytes = std::fs::read(&full).unwrap();
        let at = bytes.len() * 2 / 5;
        for b in &mut bytes[at..at + 16] {
            *b ^= 0x5a;
        }
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        let r = repair(&bad, &dir.path().join("bad.out.mcap")).unwrap();
        assert!(r.stopped.is_some() && !r.was_complete);
        let got = steps(&dir.path().join("bad.out.mcap"));
        assert!(got.len() < 200 && got.len() > 10, "{} salvaged", got.len());
        assert_eq!(got, (0..got.len() as u64).collect::<Vec<_>>());
        assert!(repair(&bad, &bad).is_err());
    }
}
