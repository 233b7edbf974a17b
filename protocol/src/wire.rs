//! The wire format: a fixed 36-byte envelope header followed by a bincode body.
//!
//! ```text
//! offset size field
//!  0     4    magic      b"KUBI"
//!  4     2    version    u16 LE, = PROTOCOL_VERSION
//!  6     1    kind       u8, MessageKind
//!  7     1    flags      u8, must be 0 in this version
//!  8     8    seq        u64 LE, per-publisher sequence number (starts at 0, +1 per message)
//! 16     8    stamp_ns   u64 LE, when the data was true (camera capture, state sample), ns since UNIX epoch
//! 24     8    sent_ns    u64 LE, when the publisher handed it to the transport, ns since UNIX epoch
//! 32     4    body_len   u32 LE, bytes of body that follow (exactly)
//! 36     ...  body       bincode 2, `standard()` config (little endian, varint integers)
//! ```
//!
//! Decoding checks, in this order, and stops at the first failure: total size against the
//! kind's maximum, header length, magic, version, kind, flags, body length (truncated or
//! trailing bytes), the bincode body (with an allocation limit), then the message's own
//! [`Message::validate`]. Every failure is a typed [`DecodeError`] with a [`DropReason`] for
//! counting; nothing here panics on any input.

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::validate::ValidationError;

/// The version this build speaks. A peer with another version is rejected, not guessed at.
pub const PROTOCOL_VERSION: u16 = 1;
/// First bytes of every kubi message.
pub const MAGIC: [u8; 4] = *b"KUBI";
/// Size of the fixed envelope header.
pub const HEADER_LEN: usize = 36;
/// Upper bound on any body, enforced by bincode as an allocation limit as well.
pub const ABSOLUTE_MAX_BODY: usize = 16 << 20;

type WireConfig = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<ABSOLUTE_MAX_BODY>,
>;

const fn wire_config() -> WireConfig {
    bincode::config::standard().with_limit::<ABSOLUTE_MAX_BODY>()
}

/// Every message kind on the wire. The discriminant is the `kind` byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum MessageKind {
    StereoFrame = 1,
    RobotState = 2,
    TeleopCommand = 3,
    EStop = 4,
    ModeRequest = 5,
    GazeSample = 6,
    HeadPose = 7,
    Observation = 8,
    PolicyOutput = 9,
    RecordControl = 10,
}

impl MessageKind {
    /// All kinds, in discriminant order.
    pub const ALL: [MessageKind; 10] = [
        MessageKind::StereoFrame,
        MessageKind::RobotState,
        MessageKind::TeleopCommand,
        MessageKind::EStop,
        MessageKind::ModeRequest,
        MessageKind::GazeSample,
        MessageKind::HeadPose,
        MessageKind::Observation,
        MessageKind::PolicyOutput,
        MessageKind::RecordControl,
    ];

    /// The kind for a `kind` byte, if this version knows it.
    pub fn from_u8(b: u8) -> Option<Self> {
        Self::ALL.iter().copied().find(|k| *k as u8 == b)
    }

    /// Stable lower-case name (used in logs, metrics and recordings).
    pub fn name(self) -> &'static str {
        match self {
            MessageKind::StereoFrame => "stereo_frame",
            MessageKind::RobotState => "robot_state",
            MessageKind::TeleopCommand => "teleop_command",
            MessageKind::EStop => "estop",
            MessageKind::ModeRequest => "mode_request",
            MessageKind::GazeSample => "gaze_sample",
            MessageKind::HeadPose => "head_pose",
            MessageKind::Observation => "observation",
            MessageKind::PolicyOutput => "policy_output",
            MessageKind::RecordControl => "record_control",
        }
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a kind must travel. The link crate maps these to transport settings (for Zenoh:
/// congestion control, priority, express); `protocol` itself names no transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosClass {
    /// Large periodic data (camera frames): newest wins, drop under congestion.
    Stream,
    /// Small periodic telemetry (robot state): drop under congestion, high priority, no batching.
    Telemetry,
    /// Operator tracking (gaze, head pose): drop under congestion, interactive priority, no batching.
    Tracking,
    /// Commands and e-stop: never dropped by the sender (block), real-time priority, no batching.
    Control,
    /// Request/reply with the inference server.
    Query,
}

/// A message type of the protocol: plain data with its kind, size limit, QoS and checks.
pub trait Message: Serialize + DeserializeOwned + Send + Sync + 'static {
    /// The `kind` byte of this type.
    const KIND: MessageKind;
    /// Largest body accepted for this kind; anything larger is dropped as oversized.
    const MAX_BODY: usize;
    /// How it travels.
    const QOS: QosClass;
    /// Structural checks (finite numbers, lengths, consistency). Range limits of the hardware
    /// are the safety layer's job, not this.
    fn validate(&self) -> Result<(), ValidationError>;
}

/// The envelope header of one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub version: u16,
    pub kind: MessageKind,
    pub seq: u64,
    /// When the data was true (capture / sample time), ns since the UNIX epoch.
    pub stamp_ns: u64,
    /// When it was handed to the transport, ns since the UNIX epoch.
    pub sent_ns: u64,
}

impl Header {
    /// A header for a message of kind `M`.
    pub fn new<M: Message>(seq: u64, stamp_ns: u64, sent_ns: u64) -> Self {
        Header {
            version: PROTOCOL_VERSION,
            kind: M::KIND,
            seq,
            stamp_ns,
            sent_ns,
        }
    }
}

/// Why a received payload was dropped. Every drop is counted under one of these.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DropReason {
    Truncated,
    Oversized,
    BadMagic,
    WrongVersion,
    WrongKind,
    BadFlags,
    TrailingBytes,
    Malformed,
    Invalid,
    /// The receiver's queue was full (a slow consumer); the newest or oldest was discarded.
    QueueFull,
}

impl DropReason {
    pub const ALL: [DropReason; 10] = [
        DropReason::Truncated,
        DropReason::Oversized,
        DropReason::BadMagic,
        DropReason::WrongVersion,
        DropReason::WrongKind,
        DropReason::BadFlags,
        DropReason::TrailingBytes,
        DropReason::Malformed,
        DropReason::Invalid,
        DropReason::QueueFull,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DropReason::Truncated => "truncated",
            DropReason::Oversized => "oversized",
            DropReason::BadMagic => "bad_magic",
            DropReason::WrongVersion => "wrong_version",
            DropReason::WrongKind => "wrong_kind",
            DropReason::BadFlags => "bad_flags",
            DropReason::TrailingBytes => "trailing_bytes",
            DropReason::Malformed => "malformed",
            DropReason::Invalid => "invalid",
            DropReason::QueueFull => "queue_full",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Why a payload could not be decoded. (Not `PartialEq`: bincode's error it carries as a source
/// is not; match on the variant, or compare [`DecodeError::reason`].)
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("truncated message: {len} bytes, need {need}")]
    Truncated { len: usize, need: usize },
    #[error("oversized {kind} message: {len} bytes, limit {max}")]
    Oversized {
        kind: MessageKind,
        len: usize,
        max: usize,
    },
    #[error("not a kubi message (bad magic {0:02x?})")]
    BadMagic([u8; 4]),
    #[error("protocol version {got} is not supported (this build speaks {supported})")]
    WrongVersion { got: u16, supported: u16 },
    #[error("expected a {expected} message, got kind byte {got}")]
    WrongKind { expected: MessageKind, got: u8 },
    #[error("unknown message kind byte {0}")]
    UnknownKind(u8),
    #[error("unknown header flags {0:#04x}")]
    BadFlags(u8),
    #[error("{0} bytes after the end of the body")]
    TrailingBytes(usize),
    #[error("malformed {kind} body: {source}")]
    Malformed {
        kind: MessageKind,
        #[source]
        source: bincode::error::DecodeError,
    },
    #[error("invalid {kind} message: {source}")]
    Invalid {
        kind: MessageKind,
        #[source]
        source: ValidationError,
    },
}

impl DecodeError {
    /// The counter this error is counted under.
    pub fn reason(&self) -> DropReason {
        match self {
            DecodeError::Truncated { .. } => DropReason::Truncated,
            DecodeError::Oversized { .. } => DropReason::Oversized,
            DecodeError::BadMagic(_) => DropReason::BadMagic,
            DecodeError::WrongVersion { .. } => DropReason::WrongVersion,
            DecodeError::WrongKind { .. } | DecodeError::UnknownKind(_) => DropReason::WrongKind,
            DecodeError::BadFlags(_) => DropReason::BadFlags,
            DecodeError::TrailingBytes(_) => DropReason::TrailingBytes,
            DecodeError::Malformed { .. } => DropReason::Malformed,
            DecodeError::Invalid { .. } => DropReason::Invalid,
        }
    }
}

/// Why a message could not be encoded (a bug of the sender: the message is not sent).
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("refusing to send an invalid {kind} message: {source}")]
    Invalid {
        kind: MessageKind,
        #[source]
        source: ValidationError,
    },
    #[error("{kind} message body is {len} bytes, limit {max}")]
    Oversized {
        kind: MessageKind,
        len: usize,
        max: usize,
    },
    #[error("bincode failed on a {kind} message: {source}")]
    Serialize {
        kind: MessageKind,
        #[source]
        source: bincode::error::EncodeError,
    },
}

/// Validate and encode `msg` with `header` into a fresh buffer.
pub fn encode<M: Message>(msg: &M, header: &Header) -> Result<Vec<u8>, EncodeError> {
    msg.validate().map_err(|source| EncodeError::Invalid {
        kind: M::KIND,
        source,
    })?;
    let body = bincode::serde::encode_to_vec(msg, wire_config()).map_err(|source| {
        EncodeError::Serialize {
            kind: M::KIND,
            source,
        }
    })?;
    if body.len() > M::MAX_BODY {
        return Err(EncodeError::Oversized {
            kind: M::KIND,
            len: body.len(),
            max: M::MAX_BODY,
        });
    }
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&header.version.to_le_bytes());
    out.push(M::KIND as u8);
    out.push(0);
    out.extend_from_slice(&header.seq.to_le_bytes());
    out.extend_from_slice(&header.stamp_ns.to_le_bytes());
    out.extend_from_slice(&header.sent_ns.to_le_bytes());
    // body.len() <= MAX_BODY <= ABSOLUTE_MAX_BODY < u32::MAX
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Read and check the header only (any kind). `bytes` must hold at least the header.
pub fn peek_header(bytes: &[u8]) -> Result<(Header, usize), DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated {
            len: bytes.len(),
            need: HEADER_LEN,
        });
    }
    let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if magic != MAGIC {
        return Err(DecodeError::BadMagic(magic));
    }
    let version = u16_at(bytes, 4);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::WrongVersion {
            got: version,
            supported: PROTOCOL_VERSION,
        });
    }
    let kind_byte = bytes[6];
    let kind = MessageKind::from_u8(kind_byte).ok_or(DecodeError::UnknownKind(kind_byte))?;
    if bytes[7] != 0 {
        return Err(DecodeError::BadFlags(bytes[7]));
    }
    let header = Header {
        version,
        kind,
        seq: u64_at(bytes, 8),
        stamp_ns: u64_at(bytes, 16),
        sent_ns: u64_at(bytes, 24),
    };
    Ok((header, u32_at(bytes, 32) as usize))
}

/// Decode a message of kind `M`, checking everything (see the module docs for the order).
pub fn decode<M: Message>(bytes: &[u8]) -> Result<(Header, M), DecodeError> {
    if bytes.len() > HEADER_LEN + M::MAX_BODY {
        return Err(DecodeError::Oversized {
            kind: M::KIND,
            len: bytes.len(),
            max: HEADER_LEN + M::MAX_BODY,
        });
    }
    let (header, body_len) = peek_header(bytes)?;
    if header.kind != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            got: header.kind as u8,
        });
    }
    if body_len > M::MAX_BODY {
        return Err(DecodeError::Oversized {
            kind: M::KIND,
            len: body_len,
            max: M::MAX_BODY,
        });
    }
    let body = &bytes[HEADER_LEN..];
    if body.len() < body_len {
        return Err(DecodeError::Truncated {
            len: bytes.len(),
            need: HEADER_LEN + body_len,
        });
    }
    if body.len() > body_len {
        return Err(DecodeError::TrailingBytes(body.len() - body_len));
    }
    let (msg, used): (M, usize) =
        bincode::serde::decode_from_slice(body, wire_config()).map_err(|source| {
            DecodeError::Malformed {
                kind: M::KIND,
                source,
            }
        })?;
    if used != body_len {
        return Err(DecodeError::TrailingBytes(body_len - used));
    }
    msg.validate().map_err(|source| DecodeError::Invalid {
        kind: M::KIND,
        source,
    })?;
    Ok((header, msg))
}

/// Lock-free counters of dropped payloads, one per [`DropReason`]. Shared between a receive
/// callback and whoever reports health.
#[derive(Debug, Default)]
pub struct DropCounters {
    counts: [AtomicU64; DropReason::ALL.len()],
}

impl DropCounters {
    pub fn new() -> Self {
        Self::default()
    }

    /// Count one drop.
    pub fn record(&self, reason: DropReason) {
        self.counts[reason.index()].fetch_add(1, Ordering::Relaxed);
    }

    /// Drops counted under `reason` so far.
    pub fn get(&self, reason: DropReason) -> u64 {
        self.counts[reason.index()].load(Ordering::Relaxed)
    }

    /// All drops so far.
    pub fn total(&self) -> u64 {
        DropReason::ALL.iter().map(|r| self.get(*r)).sum()
    }

    /// `(reason, count)` for every reason with a non-zero count.
    pub fn nonzero(&self) -> Vec<(DropReason, u64)> {
        DropReason::ALL
            .iter()
            .map(|r| (*r, self.get(*r)))
            .filter(|(_, c)| *c > 0)
            .collect()
    }
}
