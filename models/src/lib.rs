//! # kubi-models — the learned parts and their inference server
//!
//! For: the ONNX model contract (manifest), ONNX Runtime sessions, pre/post-processing (resize,
//! crop, the paper's Eq. 1–2, 6-D rotation), and the inference server. `models/train/` holds the
//! PyTorch package that trains from MCAP recordings and exports ONNX.
//!
//! Must not: know Zenoh key names beyond what `kubi-protocol` defines.
//!
//! Status: **not built yet** — arrives with the models issue. This crate only reserves its place
//! in the workspace.
