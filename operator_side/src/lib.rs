//! # kubi-operator — the teaching system
//!
//! For: the operator's side of teleoperation —
//! - the HMD view with decoupled projection: the math ([`projection`]), the wgpu renderer
//!   ([`render`]: headless offscreen; a desktop window in [`window`] with feature `window`; an
//!   OpenXR swapchain in `xr` with feature `openxr`, never run on hardware), and the display loop
//!   that ties frames, trackers and commands together ([`app`]);
//! - head and eye tracking sources, the neck command and the 4-D gaze ([`tracking`]);
//! - leader-arm sources ([`leader`]: scripted, and a Dynamixel Protocol 2.0 reader on the
//!   `kubi-dynamixel` crate, tested against its simulated servo bus, never on hardware);
//! - the scripted expert operator for the simulated robot ([`expert`]) and its session runner
//!   ([`session`]).
//!
//! The MCAP recorder, replay and dataset tools are the crate `kubi-record`
//! (`operator_side/record/`), which builds without the renderer.
//!
//! Must not: talk to the robot's hardware (it only speaks the protocol over the link), or load
//! models.

pub mod app;
pub mod expert;
pub mod leader;
pub mod projection;
pub mod render;
pub mod session;
pub mod tracking;
#[cfg(feature = "window")]
pub mod window;
#[cfg(feature = "openxr")]
pub mod xr;
