//! Reading recordings: a streaming walk over a file's records that also copes with a file cut
//! off mid-chunk (it stops at the first incomplete or damaged record and says why), and the
//! typed messages rebuilt from the channels (what replay publishes).
//!
//! Memory stays at about one chunk: chunks are read and decompressed one at a time.
//!
//! Must not: write files or publish anything; it only reads.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use kubi_protocol::Header;
use kubi_protocol::messages::{
    EStop, GazeSample, HeadPose, ModeRequest, RobotState, StereoFrame, TeleopCommand,
};
use mcap::read::ChunkReader;
use mcap::records::{Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::encode::{self, CameraInfo};
use super::schema::{self, topics};
use super::{RecordError, Topic, meta};

/// One step of a walk.
#[derive(Debug)]
pub(crate) enum Event {
    /// A record outside any chunk (header, metadata, indexes, summary, footer…).
    Record(Record<'static>),
    /// A complete chunk whose CRC checked out, with the records it holds.
    Chunk(Vec<Record<'static>>),
}

/// What a visitor wants after a record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Flow {
    Continue,
    /// Stop here, for this reason (reported in [`WalkEnd::stopped`]).
    Stop(String),
}

/// How a walk ended.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WalkEnd {
    /// The file ended properly (footer and end magic).
    pub complete: bool,
    /// Why the walk stopped early (truncated or damaged record), if it did.
    pub stopped: Option<String>,
    /// Complete chunks read.
    pub chunks: u64,
    /// Bytes read from the file.
    pub bytes: u64,
}

fn read_some(src: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match src.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

/// Walk `src` (a file of `len` bytes) record by record. Stops at the end of the file, at the
/// first record it cannot read whole (reported in [`WalkEnd::stopped`]), when `visit` says
/// [`Flow::Stop`], or at the first error `visit` returns.
pub(crate) fn walk<R: Read>(
    mut src: R,
    len: u64,
    path: &Path,
    mut visit: impl FnMut(Event) -> Result<Flow, RecordError>,
) -> Result<WalkEnd, RecordError> {
    // No record can be longer than the file: this also turns the placeholder length of a chunk
    // that was still being written into an error instead of a huge allocation.
    let limit = usize::try_from(len).unwrap_or(usize::MAX).max(1);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(limit),
    );
    let mut end = WalkEnd::default();
    loop {
        let Some(event) = reader.next_event() else {
            end.complete = true;
            break;
        };
        let record = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buf = reader.insert(need.clamp(1, 4 << 20));
                let got = read_some(&mut src, buf).map_err(|e| RecordError::io(path, e))?;
                reader.notify_read(got);
                end.bytes += got as u64;
                continue;
            }
            Ok(LinearReadEvent::Record { data, opcode }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(r) => r.into_owned(),
                    Err(e) => {
                        end.stopped =
                            Some(format!("unreadable record (opcode {opcode:#04x}): {e}"));
                        break;
                    }
                }
            }
            Err(e) => {
                end.stopped = Some(e.to_string());
                break;
            }
        };
        match record {
            Record::Chunk { header, data } => {
                let mut inner = Vec::new();
                let mut bad = None;
                match ChunkReader::new(header, &data) {
                    Ok(chunk) => {
                        for r in chunk {
                            match r {
                                Ok(r) => inner.push(r.into_owned()),
                                Err(e) => {
                                    bad = Some(e.to_string());
                                    break;
                                }
                            }
                        }
                    }
                    Err(e) => bad = Some(e.to_string()),
                }
                if let Some(e) = bad {
                    end.stopped = Some(format!("chunk {} is damaged: {e}", end.chunks + 1));
                    break;
                }
                end.chunks += 1;
                if let Flow::Stop(why) = visit(Event::Chunk(inner))? {
                    end.stopped = Some(why);
                    break;
                }
            }
            other => {
                if let Flow::Stop(why) = visit(Event::Record(other))? {
                    end.stopped = Some(why);
                    break;
                }
            }
        }
    }
    Ok(end)
}

/// Open `path` for [`walk`].
pub(crate) fn open(path: &Path) -> Result<(BufReader<File>, u64), RecordError> {
    let file = File::open(path).map_err(|e| RecordError::io(path, e))?;
    let len = file.metadata().map_err(|e| RecordError::io(path, e))?.len();
    Ok((BufReader::with_capacity(1 << 20, file), len))
}

/// One MCAP message as stored.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'a> {
    pub topic: &'a str,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// A protocol message rebuilt from a recording.
#[derive(Debug, Clone, PartialEq)]
pub enum Recorded {
    Frame(Header, StereoFrame),
    State(Header, RobotState),
    Command(Header, TeleopCommand),
    Gaze(Header, GazeSample),
    Head(Header, HeadPose),
    Mode(Header, ModeRequest),
    EStop(Header, EStop),
}

impl Recorded {
    pub fn header(&self) -> &Header {
        match self {
            Recorded::Frame(h, _)
            | Recorded::State(h, _)
            | Recorded::Command(h, _)
            | Recorded::Gaze(h, _)
            | Recorded::Head(h, _)
            | Recorded::Mode(h, _)
            | Recorded::EStop(h, _) => h,
        }
    }

    /// The envelope, to edit (e.g. to zero its wall-clock `sent_ns` before comparing two
    /// recordings).
    pub fn header_mut(&mut self) -> &mut Header {
        match self {
            Recorded::Frame(h, _)
            | Recorded::State(h, _)
            | Recorded::Command(h, _)
            | Recorded::Gaze(h, _)
            | Recorded::Head(h, _)
            | Recorded::Mode(h, _)
            | Recorded::EStop(h, _) => h,
        }
    }

    pub fn topic(&self) -> Topic {
        match self {
            Recorded::Frame(..) => Topic::Stereo,
            Recorded::State(..) => Topic::State,
            Recorded::Command(..) => Topic::Command,
            Recorded::Gaze(..) => Topic::Gaze,
            Recorded::Head(..) => Topic::Head,
            Recorded::Mode(..) => Topic::Mode,
            Recorded::EStop(..) => Topic::EStop,
        }
    }
}

/// What reading the typed messages of a file found besides them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadReport {
    pub walk: WalkEnd,
    /// Messages rebuilt, per topic.
    pub messages: [u64; Topic::COUNT],
    /// Channel messages that did not decode (counted, skipped), by MCAP topic.
    pub undecodable: BTreeMap<String, u64>,
    /// Stereo frames missing one of their three parts (cut off by a crash).
    pub incomplete_frames: u64,
    /// The metadata records, in file order.
    pub metadata: Vec<Metadata>,
}

#[derive(Default)]
struct PartialFrame {
    info: Option<CameraInfo>,
    left: Option<schema::CompressedImage>,
    right: Option<schema::CompressedImage>,
}

/// A recording on disk.
#[derive(Debug, Clone)]
pub struct EpisodeReader {
    path: PathBuf,
}

impl EpisodeReader {
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        // Fail early on a missing file.
        File::open(path).map_err(|e| RecordError::io(path, e))?;
        Ok(EpisodeReader {
            path: path.to_owned(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every metadata record and MCAP message in file order.
    pub fn raw(
        &self,
        mut on_metadata: impl FnMut(&Metadata),
        mut on_message: impl FnMut(RawMessage<'_>),
    ) -> Result<WalkEnd, RecordError> {
        let (src, len) = open(&self.path)?;
        let mut channels: HashMap<u16, String> = HashMap::new();
        let mut handle = |r: &Record<'static>, channels: &mut HashMap<u16, String>| match r {
            Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            Record::Message { header, data } => {
                if let Some(topic) = channels.get(&header.channel_id) {
                    on_message(RawMessage {
                        topic,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    });
                }
            }
            Record::Metadata(m) => on_metadata(m),
            _ => {}
        };
        walk(src, len, &self.path, |event| {
            match event {
                Event::Record(r) => handle(&r, &mut channels),
                Event::Chunk(records) => {
                    for r in &records {
                        handle(r, &mut channels);
                    }
                }
            }
            Ok(Flow::Continue)
        })
    }

    /// The episode's metadata records (`kubi.episode`, `kubi.episode_end`), by name.
    pub fn metadata(&self) -> Result<BTreeMap<String, BTreeMap<String, String>>, RecordError> {
        let mut out = BTreeMap::new();
        self.raw(
            |m| {
                out.insert(m.name.clone(), m.metadata.clone());
            },
            |_| {},
        )?;
        Ok(out)
    }

    /// Rebuild every protocol message in file order (a frame when its third part is read),
    /// with its receipt time. Undecodable channel messages are counted and skipped.
    pub fn messages(&self, on: impl FnMut(Recorded, u64)) -> Result<ReadReport, RecordError> {
        self.messages_and_metadata(|_| {}, on)
    }

    /// [`EpisodeReader::messages`], with each metadata record handed over as it is read (the
    /// episode's start comes before its first message).
    pub fn messages_and_metadata(
        &self,
        mut on_metadata: impl FnMut(&Metadata),
        mut on: impl FnMut(Recorded, u64),
    ) -> Result<ReadReport, RecordError> {
        let mut report = ReadReport::default();
        let mut frames: HashMap<(u64, u32), PartialFrame> = HashMap::new();
        let mut undecodable: BTreeMap<String, u64> = BTreeMap::new();
        let mut messages = [0u64; Topic::COUNT];
        let mut metadata = Vec::new();
        let walk = self.raw(
            |m| {
                on_metadata(m);
                metadata.push(m.clone());
            },
            |m| {
                let mut failed = false;
                let rebuilt = match m.topic {
                    topics::CAMERA_INFO | topics::CAMERA_LEFT | topics::CAMERA_RIGHT => {
                        let key = (m.log_time, m.sequence);
                        let slot = frames.entry(key).or_default();
                        match m.topic {
                            topics::CAMERA_INFO => match encode::decode_camera_info(m.data) {
                                Ok(i) => slot.info = Some(i),
                                Err(_) => failed = true,
                            },
                            topics::CAMERA_LEFT => match encode::decode_image(m.data) {
                                Ok(i) => slot.left = Some(i),
                                Err(_) => failed = true,
                            },
                            _ => match encode::decode_image(m.data) {
                                Ok(i) => slot.right = Some(i),
                                Err(_) => failed = true,
                            },
                        }
                        let whole =
                            slot.info.is_some() && slot.left.is_some() && slot.right.is_some();
                        if !whole {
                            None
                        } else if let Some(PartialFrame {
                            info: Some(i),
                            left: Some(l),
                            right: Some(r),
                        }) = frames.remove(&key)
                        {
                            match encode::decode_frame(&i, l, r) {
                                Ok((h, f)) => Some(Recorded::Frame(h, f)),
                                Err(_) => {
                                    failed = true;
                                    None
                                }
                            }
                        } else {
                            None
                        }
                    }
                    topics::STATE => json(m.data, Recorded::State, &mut failed),
                    topics::COMMAND => json(m.data, Recorded::Command, &mut failed),
                    topics::GAZE => json(m.data, Recorded::Gaze, &mut failed),
                    topics::HEAD => json(m.data, Recorded::Head, &mut failed),
                    topics::MODE => json(m.data, Recorded::Mode, &mut failed),
                    topics::ESTOP => json(m.data, Recorded::EStop, &mut failed),
                    _ => None,
                };
                if failed {
                    *undecodable.entry(m.topic.to_owned()).or_default() += 1;
                }
                if let Some(r) = rebuilt {
                    messages[r.topic().index()] += 1;
                    on(r, m.publish_time);
                }
            },
        )?;
        report.walk = walk;
        report.messages = messages;
        report.undecodable = undecodable;
        report.incomplete_frames = frames.len() as u64;
        report.metadata = metadata;
        Ok(report)
    }
}

fn json<M: kubi_protocol::Message + serde::de::DeserializeOwned>(
    data: &[u8],
    make: fn(Header, M) -> Recorded,
    failed: &mut bool,
) -> Option<Recorded> {
    match encode::decode_json::<M>(data) {
        Ok((h, m)) => Some(make(h, m)),
        Err(_) => {
            *failed = true;
            None
        }
    }
}

/// The `kubi.episode` metadata's robot, if the file has one.
pub fn robot_of(metadata: &BTreeMap<String, BTreeMap<String, String>>) -> Option<&str> {
    metadata
        .get(meta::EPISODE)?
        .get("robot")
        .map(String::as_str)
}
