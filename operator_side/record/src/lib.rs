//! # kubi-record — recording and replay of demonstrations
//!
//! For: MCAP files that Foxglove opens — recording a robot's topics off Zenoh into one file per
//! episode, reading them back (also a file cut off by a crash), replaying them onto Zenoh,
//! repairing them and summarising a folder of them. `kubi record`, `kubi collect`,
//! `kubi operator --record` and offline tools use it without the renderer.
//!
//! Must not: render or pull in a renderer or window system (wgpu, winit), reach the robot
//! agent or its hardware (it only hears and speaks the protocol over the link), or load models.
//!
//! - [`schema`]: the channels of a recording — Foxglove's protobuf schemas
//!   (`foxglove.CompressedImage`, `foxglove.FrameTransforms`) built as a `FileDescriptorSet`, and
//!   kubi's own JSON channels with their JSON Schemas.
//! - [`encode`]: pure functions, protocol message → channel payloads and back (no I/O).
//! - [`writer`]: one episode into one MCAP file (zstd chunks, metadata records, periodic chunk
//!   flushes so a crash loses at most the last second).
//! - [`recorder`]: Zenoh subscriptions → a bounded queue → the writer thread; episode control;
//!   drop counters.
//! - [`reader`]: walking a file record by record (also a truncated one) and rebuilding the
//!   typed messages.
//! - [`replay`]: publishing a recording back onto Zenoh at the recorded pace or faster.
//! - [`info`]: what a file or folder of recordings holds (episodes, rates, gaps, outcomes).
//! - [`repair`]: salvaging every complete chunk of a file cut off by a crash.
//! - [`robot_model`]: the recorded robot's body (its `/tf` geometry) from a TOML file.
//!
//! `docs/recording.md` documents the file layout, every channel and schema.

pub mod encode;
pub mod info;
pub mod reader;
pub mod recorder;
pub mod repair;
pub mod replay;
pub mod robot_model;
pub mod schema;
pub mod writer;

use std::path::PathBuf;

use kubi_protocol::keys::RobotKeys;

pub use info::{ChannelInfo, DatasetInfo, FileInfo, inspect};
pub use reader::{EpisodeReader, Recorded};
pub use recorder::{Recorder, RecorderConfig, RecorderEvent, RecorderReport, TopicCounts};
pub use repair::{RepairReport, repair};
pub use replay::{ReplayConfig, ReplayReport, replay};
pub use robot_model::read_robot_model;
pub use writer::{EpisodeMeta, EpisodeSummary, EpisodeWriter, WriterOptions};

/// Errors of recording, reading, replaying and repairing.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    #[error("robot model {path}: {source}")]
    RobotModel {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    #[error(transparent)]
    Link(#[from] kubi_link::LinkError),
    #[error(transparent)]
    Name(#[from] kubi_protocol::keys::NameError),
    #[error("{0}")]
    Format(String),
    #[error("the recorder's writer thread is gone")]
    WriterGone,
}

impl RecordError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        RecordError::Io {
            path: path.into(),
            source,
        }
    }
}

/// A robot key the recorder listens to: one per recorded message kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Stereo,
    State,
    Command,
    Gaze,
    Head,
    Mode,
    EStop,
}

impl Topic {
    pub const ALL: [Topic; 7] = [
        Topic::Stereo,
        Topic::State,
        Topic::Command,
        Topic::Gaze,
        Topic::Head,
        Topic::Mode,
        Topic::EStop,
    ];
    pub const COUNT: usize = Self::ALL.len();

    /// Stable name (in reports and metadata).
    pub fn name(self) -> &'static str {
        match self {
            Topic::Stereo => "stereo",
            Topic::State => "state",
            Topic::Command => "command",
            Topic::Gaze => "gaze",
            Topic::Head => "head",
            Topic::Mode => "mode",
            Topic::EStop => "estop",
        }
    }

    /// The Zenoh key of this topic for `keys`' robot.
    pub fn key(self, keys: &RobotKeys) -> String {
        match self {
            Topic::Stereo => keys.stereo(),
            Topic::State => keys.state(),
            Topic::Command => keys.command(),
            Topic::Gaze => keys.gaze(),
            Topic::Head => keys.head(),
            Topic::Mode => keys.mode(),
            Topic::EStop => keys.estop(),
        }
    }

    /// Index into per-topic counter arrays.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The MCAP topic that counts one entry per received message of this topic (a stereo frame
    /// is written as three MCAP messages; `/camera/info` is the one that stands for the frame).
    pub fn counting_channel(self) -> &'static str {
        match self {
            Topic::Stereo => schema::topics::CAMERA_INFO,
            Topic::State => schema::topics::STATE,
            Topic::Command => schema::topics::COMMAND,
            Topic::Gaze => schema::topics::GAZE,
            Topic::Head => schema::topics::HEAD,
            Topic::Mode => schema::topics::MODE,
            Topic::EStop => schema::topics::ESTOP,
        }
    }
}

/// Names of the metadata records and their keys (see `docs/recording.md`).
pub mod meta {
    /// Written first, when the episode starts.
    pub const EPISODE: &str = "kubi.episode";
    /// Written last, when it stops (absent from a file cut off by a crash).
    pub const EPISODE_END: &str = "kubi.episode_end";
}

/// The software version to write into recordings: this crate's version.
pub fn default_software_version() -> String {
    format!("kubi-record {}", env!("CARGO_PKG_VERSION"))
}
