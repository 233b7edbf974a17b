//! # kubi-models — the model contract and inference for the paper's three networks
//!
//! For: running the learned policy on a stereo observation. The ONNX graphs come from
//! `models/train/` (PyTorch: training, export, the `manifest.json` contract); this crate reads
//! and checks the manifest ([`manifest`]), opens the graphs with ONNX Runtime through `ort`
//! ([`runtime`], [`pipeline`]), and does the little glue the graphs leave out: integer crops
//! ([`crop`]), and the two-stage gaze's Eq. 1–2 ([`gaze`]). ACT's temporal ensemble is the
//! robot's (`kubi_robot::executor::ensemble`): the robot executes chunks, the server only makes
//! them. Resizing and all normalisation are inside the graphs ([`preprocess`]), so
//! Rust and Python cannot disagree about them. The contract is documented in `docs/models.md`.
//!
//! The inference server ([`server`]) answers `Observation` queries over `kubi-link` with the
//! keys of `kubi_protocol::keys`.
//!
//! Must not: know Zenoh key names or transports beyond what `kubi-protocol` defines, talk to
//! hardware, download anything (models are files; ONNX Runtime is the library `cargo xtask
//! setup` extracted), or panic on data from files or the network.

pub mod crop;
pub mod error;
pub mod gaze;
pub mod manifest;
pub mod pipeline;
pub mod preprocess;
pub mod runtime;
pub mod server;
pub mod testimage;

pub use error::ModelError;
pub use manifest::{Manifest, ManifestError, Variant};
pub use pipeline::{
    EyeGaze, Pipeline, PipelineOptions, PolicyInput, PolicyState, PolicyStep, StepTimings,
};
pub use preprocess::RgbImage;
