//! # kubi-operator — the teaching system
//!
//! For: the operator's side of teleoperation: head and eye tracking sources, leader-arm sources,
//! the scripted expert operator for the simulated robot ([`expert`]), the decoupled-projection
//! HMD renderer, and the MCAP recorder.
//!
//! Must not: talk to the robot's hardware (it only speaks the protocol over the link).
//!
//! Status: the scripted expert and its session runner ([`session`]) are built. **Not built yet**: the decoupled-projection renderer
//! (wgpu: headless, window, OpenXR), the OpenXR / mouse head and eye sources, the Dynamixel
//! leader arm, and the recorder.

pub mod expert;
pub mod session;
