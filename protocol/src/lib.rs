//! # kubi-protocol — the shared vocabulary of kubi
//!
//! For: every message that crosses a process boundary (robot agent, operator app, recorder,
//! inference server), as plain serde data ([`messages`]); the versioned envelope and bincode
//! codec with per-kind size limits ([`wire`]); Zenoh key expressions and name validation
//! ([`keys`]); the JPEG stereo codec ([`jpeg`]); and the shared math as pure functions:
//! pinhole intrinsics from a field of view ([`camera`]), 6-D rotation and the 10-D end-effector
//! pose, neck yaw/pitch → camera orientation ([`rotation`]), the robot's fixed geometry and
//! frames ([`geometry`]).
//!
//! ACT's temporal ensemble is not here: it lives with its only user, the robot's chunk
//! executor (`kubi_robot::executor::ensemble`).
//!
//! Must not: know hardware, open sockets or name a transport (the typed Zenoh link lives in
//! `kubi-link`), render, or load models. Everything here is deterministic and panic-free on any
//! input, so it can be fuzzed and used from every side.

pub mod camera;
pub mod geometry;
pub mod jpeg;
pub mod keys;
pub mod messages;
pub mod rand;
pub mod rotation;
/// Synthetic camera images for tests and benches (feature `test-support`; the root crate
/// enables it for `kubi link-check`, which sends a synthetic frame by design).
#[cfg(any(test, feature = "test-support"))]
pub mod test_scene;
pub mod time;
pub mod validate;
pub mod wire;

pub use messages::*;
pub use wire::{
    DecodeError, DropCounters, DropReason, EncodeError, Header, Message, MessageKind,
    PROTOCOL_VERSION, QosClass, decode, encode,
};
