//! # kubi-operator — the teaching system
//!
//! For: the decoupled-projection HMD renderer (wgpu: headless, window, OpenXR behind a feature),
//! head and eye tracking sources, leader-arm sources, the scripted expert operator for the
//! simulated robot, and the MCAP recorder.
//!
//! Must not: talk to the robot's hardware (it only speaks the protocol over the link).
//!
//! Status: **not built yet** — arrives with the operator-side and recording issues. This crate
//! only reserves its place in the workspace.
