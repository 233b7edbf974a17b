//! One episode into one MCAP file.
//!
//! Layout: the `kubi.episode` metadata record first (task, robot, apple position, operator mode,
//! software version, start time), then zstd-compressed chunks holding the schemas, channels and
//! messages, then the `kubi.episode_end` metadata record (outcome, end time, counts, drops) and
//! MCAP's summary. The current chunk is closed and flushed to the OS at least every
//! [`WriterOptions::flush_interval`], so a recorder killed mid-episode loses at most that much,
//! and `kubi dataset repair` gets back every chunk written before.
//!
//! Must not: subscribe to or publish on Zenoh (the recorder feeds it), or decide where episodes
//! start and stop.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use kubi_protocol::messages::{
    EStop, EpisodeInfo, GazeSample, HeadPose, ModeRequest, Outcome, RobotState, StereoFrame,
    TeleopCommand,
};
use kubi_protocol::wire::DecodeError;
use kubi_protocol::{Header, Message, PROTOCOL_VERSION, decode};
use kubi_robot_model::RobotModel;
use mcap::records::{MessageHeader, Metadata};

use super::encode::{self, ChannelMessage};
use super::schema::{self, topics};
use super::{RecordError, Topic, meta};

/// The version of kubi's recording layout (channels, schemas, metadata keys), written into every
/// file. Bump it when a reader would have to tell files apart.
pub const FORMAT_VERSION: &str = "1";

/// How files are written.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterOptions {
    /// Target uncompressed chunk size (bytes).
    pub chunk_size: u64,
    /// zstd level of the chunks (1 = fastest; JPEG hardly compresses, the JSON does).
    pub compression_level: u32,
    /// zstd worker threads (0 = compress on the writer thread).
    pub compression_threads: u32,
    /// Close the current chunk and hand it to the OS at least this often.
    pub flush_interval: Duration,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions {
            chunk_size: 4 << 20,
            compression_level: 1,
            compression_threads: 0,
            flush_interval: Duration::from_secs(1),
        }
    }
}

/// What an episode is, written when it starts.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub robot: String,
    pub info: EpisodeInfo,
    /// e.g. `kubi 0.1.0 (git 1a2b3c4d5e6f)`.
    pub software_version: String,
    /// When the episode started, ns since the UNIX epoch.
    pub start_ns: u64,
    /// The recorded robot's body: the neck, camera and arm mounting of `/tf`
    /// ([`RobotModel::desk`] for the simulated robot).
    pub model: RobotModel,
}

/// What a finished episode holds.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSummary {
    pub path: PathBuf,
    pub robot: String,
    pub outcome: Outcome,
    pub start_ns: u64,
    pub end_ns: u64,
    /// Messages written, per [`Topic`] (a stereo frame counts once).
    pub messages: [u64; Topic::COUNT],
    /// Payloads that failed to decode, per topic (counted, not written).
    pub malformed: [u64; Topic::COUNT],
    /// Payloads the recorder's queue dropped during the episode, per topic.
    pub drops: [u64; Topic::COUNT],
    /// Bytes of the received payloads that were written.
    pub payload_bytes: u64,
    /// Size of the finished file.
    pub file_bytes: u64,
}

impl EpisodeSummary {
    pub fn total_messages(&self) -> u64 {
        self.messages.iter().sum()
    }
    pub fn total_drops(&self) -> u64 {
        self.drops.iter().sum()
    }
}

/// What became of one payload.
#[derive(Debug)]
pub enum Written {
    Ok,
    /// Not a valid message of the topic's kind (counted, not written).
    Malformed(Malformed),
}

/// Why a payload was not written (it is counted as malformed).
#[derive(Debug, thiserror::Error)]
pub enum Malformed {
    /// Not a valid wire message of the topic's kind.
    #[error(transparent)]
    Wire(#[from] DecodeError),
    /// Decoded, but it cannot be laid out in the recording's channels.
    #[error(transparent)]
    Channel(#[from] encode::CodecError),
}

/// Writes one episode. Always end it with [`EpisodeWriter::finish`].
pub struct EpisodeWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    meta: EpisodeMeta,
    channels: BTreeMap<&'static str, u16>,
    messages: [u64; Topic::COUNT],
    malformed: [u64; Topic::COUNT],
    payload_bytes: u64,
    flush_interval: Duration,
    last_flush: Instant,
}

impl std::fmt::Debug for EpisodeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeWriter")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

fn counts_json(counts: &[u64; Topic::COUNT]) -> String {
    let m: BTreeMap<&str, u64> = Topic::ALL
        .iter()
        .map(|t| (t.name(), counts[t.index()]))
        .collect();
    serde_json::to_string(&m).unwrap_or_default()
}

impl EpisodeWriter {
    /// Create `path` (it must not exist) and write the episode's start.
    pub fn create(
        path: &Path,
        meta: EpisodeMeta,
        opts: &WriterOptions,
    ) -> Result<Self, RecordError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| RecordError::io(path, e))?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(opts.compression_level)
            .compression_threads(opts.compression_threads)
            .chunk_size(Some(opts.chunk_size.max(64 << 10)))
            .library(format!(
                "kubi-record/{} (mcap-rust)",
                env!("CARGO_PKG_VERSION")
            ));
        let mut mcap = options.create(BufWriter::with_capacity(1 << 20, file))?;
        let info = &meta.info;
        let mut start = BTreeMap::new();
        start.insert("format_version".to_owned(), FORMAT_VERSION.to_owned());
        start.insert("robot".to_owned(), meta.robot.clone());
        start.insert("task".to_owned(), info.task.clone());
        start.insert(
            "apple_position".to_owned(),
            info.apple_position
                .map(|p| serde_json::to_string(&p).unwrap_or_default())
                .unwrap_or_default(),
        );
        start.insert(
            "operator_mode".to_owned(),
            info.operator_mode.name().to_owned(),
        );
        start.insert("notes".to_owned(), info.notes.clone());
        start.insert("software_version".to_owned(), meta.software_version.clone());
        start.insert("protocol_version".to_owned(), PROTOCOL_VERSION.to_string());
        start.insert("start_ns".to_owned(), meta.start_ns.to_string());
        mcap.write_metadata(&Metadata {
            name: meta::EPISODE.to_owned(),
            metadata: start,
        })?;
        // The first chunk, holding only the schemas and channels, goes to disk at once so that
        // even a file cut off in its first second repairs into a valid, empty episode.
        let channels = add_channels(&mut mcap, &meta.robot)?;
        mcap.flush()?;
        Ok(EpisodeWriter {
            mcap,
            path: path.to_owned(),
            meta,
            channels,
            messages: [0; Topic::COUNT],
            malformed: [0; Topic::COUNT],
            payload_bytes: 0,
            flush_interval: opts.flush_interval,
            last_flush: Instant::now(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far, per topic.
    pub fn messages(&self) -> &[u64; Topic::COUNT] {
        &self.messages
    }

    /// Decode one payload as received on `topic`'s key and write it.
    pub fn write_payload(
        &mut self,
        topic: Topic,
        payload: &[u8],
        recv_ns: u64,
    ) -> Result<Written, RecordError> {
        let written = match topic {
            Topic::Stereo => self.write_decoded::<StereoFrame>(topic, payload, recv_ns),
            Topic::State => self.write_decoded::<RobotState>(topic, payload, recv_ns),
            Topic::Command => self.write_decoded::<TeleopCommand>(topic, payload, recv_ns),
            Topic::Gaze => self.write_decoded::<GazeSample>(topic, payload, recv_ns),
            Topic::Head => self.write_decoded::<HeadPose>(topic, payload, recv_ns),
            Topic::Mode => self.write_decoded::<ModeRequest>(topic, payload, recv_ns),
            Topic::EStop => self.write_decoded::<EStop>(topic, payload, recv_ns),
        }?;
        match &written {
            Written::Ok => self.payload_bytes += payload.len() as u64,
            Written::Malformed(_) => self.malformed[topic.index()] += 1,
        }
        Ok(written)
    }

    fn write_decoded<M: Message + Recordable>(
        &mut self,
        topic: Topic,
        payload: &[u8],
        recv_ns: u64,
    ) -> Result<Written, RecordError> {
        match decode::<M>(payload) {
            Ok((header, msg)) => self.write_message(topic, &header, &msg, recv_ns),
            Err(e) => Ok(Written::Malformed(e.into())),
        }
    }

    /// Write one typed message (what [`EpisodeWriter::write_payload`] does after decoding).
    pub fn write_message<M: Recordable>(
        &mut self,
        topic: Topic,
        header: &Header,
        msg: &M,
        recv_ns: u64,
    ) -> Result<Written, RecordError> {
        let parts = match msg.channel_messages(header, &self.meta.model) {
            Ok(p) => p,
            Err(e) => return Ok(Written::Malformed(e.into())),
        };
        for part in &parts {
            self.put(part, header, recv_ns)?;
        }
        self.messages[topic.index()] += 1;
        self.maybe_flush()?;
        Ok(Written::Ok)
    }

    fn put(
        &mut self,
        part: &ChannelMessage,
        header: &Header,
        recv_ns: u64,
    ) -> Result<(), RecordError> {
        let channel_id = *self
            .channels
            .get(part.topic)
            .ok_or_else(|| RecordError::Format(format!("no channel for {}", part.topic)))?;
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id,
                // The envelope's sequence number, low 32 bits (MCAP's field is 32 bits wide).
                sequence: header.seq as u32,
                log_time: header.stamp_ns,
                publish_time: recv_ns,
            },
            &part.data,
        )?;
        Ok(())
    }

    /// Close the current chunk and flush it to the OS if the flush interval has passed (the
    /// recorder also calls this when idle).
    pub fn maybe_flush(&mut self) -> Result<(), RecordError> {
        if self.last_flush.elapsed() >= self.flush_interval {
            self.mcap.flush()?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// Write the episode's end and MCAP's summary; close the file.
    pub fn finish(
        mut self,
        outcome: Outcome,
        end_ns: u64,
        drops: [u64; Topic::COUNT],
    ) -> Result<EpisodeSummary, RecordError> {
        let mut end = BTreeMap::new();
        end.insert("outcome".to_owned(), outcome.name().to_owned());
        end.insert("end_ns".to_owned(), end_ns.to_string());
        end.insert("messages".to_owned(), counts_json(&self.messages));
        end.insert("malformed".to_owned(), counts_json(&self.malformed));
        end.insert("drops".to_owned(), counts_json(&drops));
        self.mcap.write_metadata(&Metadata {
            name: meta::EPISODE_END.to_owned(),
            metadata: end,
        })?;
        self.mcap.finish()?;
        let path = self.path.clone();
        let file_bytes = std::fs::metadata(&path)
            .map_err(|e| RecordError::io(&path, e))?
            .len();
        Ok(EpisodeSummary {
            path,
            robot: self.meta.robot.clone(),
            outcome,
            start_ns: self.meta.start_ns,
            end_ns,
            messages: self.messages,
            malformed: self.malformed,
            drops,
            payload_bytes: self.payload_bytes,
            file_bytes,
        })
    }
}

fn add_channels(
    mcap: &mut mcap::Writer<BufWriter<File>>,
    robot: &str,
) -> Result<BTreeMap<&'static str, u16>, RecordError> {
    let image = mcap.add_schema(
        schema::COMPRESSED_IMAGE,
        "protobuf",
        &schema::compressed_image_descriptor(),
    )?;
    let tf = mcap.add_schema(
        schema::FRAME_TRANSFORMS,
        "protobuf",
        &schema::frame_transforms_descriptor(),
    )?;
    let keys = kubi_protocol::keys::RobotKeys::new(robot)?;
    let key_of = |topic: &str| -> String {
        match topic {
            topics::CAMERA_LEFT | topics::CAMERA_RIGHT | topics::CAMERA_INFO => keys.stereo(),
            topics::TF | topics::STATE => keys.state(),
            topics::COMMAND => keys.command(),
            topics::GAZE => keys.gaze(),
            topics::HEAD => keys.head(),
            topics::MODE => keys.mode(),
            topics::ESTOP => keys.estop(),
            _ => String::new(),
        }
    };
    let mut channels = BTreeMap::new();
    for (topic, schema_name, encoding) in schema::all_topics() {
        let schema_id = match encoding {
            "protobuf" if schema_name == schema::COMPRESSED_IMAGE => image,
            "protobuf" => tf,
            _ => {
                let (name, s) = schema::json_schema(topic)
                    .ok_or_else(|| RecordError::Format(format!("no schema for {topic}")))?;
                let data = serde_json::to_vec_pretty(&s)?;
                mcap.add_schema(name, "jsonschema", &data)?
            }
        };
        let mut channel_meta = BTreeMap::new();
        channel_meta.insert("robot".to_owned(), robot.to_owned());
        channel_meta.insert("kubi_key".to_owned(), key_of(topic));
        let id = mcap.add_channel(schema_id, topic, encoding, &channel_meta)?;
        channels.insert(topic, id);
    }
    Ok(channels)
}

/// A protocol message the writer knows how to lay out in channels (`model`: the recorded
/// robot's body, for what is drawn in its frames).
pub trait Recordable: Message {
    fn channel_messages(
        &self,
        header: &Header,
        model: &RobotModel,
    ) -> Result<Vec<ChannelMessage>, encode::CodecError>;
}

impl Recordable for StereoFrame {
    fn channel_messages(
        &self,
        header: &Header,
        _model: &RobotModel,
    ) -> Result<Vec<ChannelMessage>, encode::CodecError> {
        Ok(encode::encode_frame(header, self)?.into())
    }
}

impl Recordable for RobotState {
    fn channel_messages(
        &self,
        header: &Header,
        model: &RobotModel,
    ) -> Result<Vec<ChannelMessage>, encode::CodecError> {
        let (state, tf) = encode::encode_state(header, self, model)?;
        Ok(std::iter::once(state).chain(tf).collect())
    }
}

macro_rules! json_recordable {
    ($($t:ty => $topic:expr),* $(,)?) => {$(
        impl Recordable for $t {
            fn channel_messages(
                &self,
                header: &Header,
                _model: &RobotModel,
            ) -> Result<Vec<ChannelMessage>, encode::CodecError> {
                Ok(vec![encode::encode_json($topic, header, self)?])
            }
        }
    )*};
}

json_recordable! {
    TeleopCommand => topics::COMMAND,
    GazeSample => topics::GAZE,
    HeadPose => topics::HEAD,
    ModeRequest => topics::MODE,
    EStop => topics::ESTOP,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reader::EpisodeReader;
    use kubi_protocol::encode as to_wire;
    use kubi_protocol::messages::NeckPose;
    use kubi_protocol::rotation::Pose10;
    use kubi_robot_model::scene;

    fn state() -> RobotState {
        RobotState {
            joints: scene::HOME_Q,
            ee_pose: Pose10::from_isometry(&scene::home_tcp(), 0.0).to_array(),
            neck: NeckPose::new(0.2, 0.5),
            ..Default::default()
        }
    }

    /// The `/tf` messages of a file.
    fn tf_of(path: &Path) -> Vec<schema::FrameTransforms> {
        let mut out = Vec::new();
        EpisodeReader::open(path)
            .unwrap()
            .raw(
                |_| {},
                |m| {
                    if m.topic == topics::TF {
                        out.push(encode::decode_transforms(m.data).unwrap());
                    }
                },
            )
            .unwrap();
        out
    }

    #[test]
    fn the_episode_s_robot_model_shapes_its_tf_and_bad_payloads_keep_their_cause() {
        let dir = tempfile::tempdir().unwrap();
        let mut model = RobotModel::desk();
        model.head.neck_pivot = [0.05, 0.02, 1.45];
        let path = dir.path().join("ep.mcap");
        let meta = EpisodeMeta {
            robot: "unit".into(),
            info: EpisodeInfo::default(),
            software_version: "test".into(),
            start_ns: 1,
            model,
        };
        let mut w = EpisodeWriter::create(&path, meta, &WriterOptions::default()).unwrap();
        let payload = to_wire(&state(), &Header::new::<RobotState>(1, 10, 11)).unwrap();
        assert!(matches!(
            w.write_payload(Topic::State, &payload, 12).unwrap(),
            Written::Ok
        ));
        // A state's payload on the command key is not a command: the wire error is kept.
        match w.write_payload(Topic::Command, &payload, 13).unwrap() {
            Written::Malformed(m @ Malformed::Wire(_)) => {
                assert!(!m.to_string().is_empty());
            }
            other => panic!("{other:?}"),
        }
        let s = w.finish(Outcome::Success, 20, [0; Topic::COUNT]).unwrap();
        assert_eq!(s.messages[Topic::State.index()], 1);
        assert_eq!(s.malformed[Topic::Command.index()], 1);

        let tf = tf_of(&path);
        assert_eq!(tf.len(), 1);
        let neck = tf[0]
            .transforms
            .iter()
            .find(|t| t.child_frame_id == schema::frames::NECK_BASE)
            .unwrap();
        let v = neck.translation.unwrap();
        assert_eq!([v.x, v.y, v.z], model.head.neck_pivot);
    }
}
