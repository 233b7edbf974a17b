//! # kubi-robot-model — the robot as data
//!
//! For: what both sides of the link must agree on about a robot's body, as pure values and
//! functions: UR5 forward and closed-form inverse kinematics ([`kinematics`]), the head's
//! geometry (neck pivot, camera mount, stereo baseline, intrinsics) and the arm's mount, as one
//! [`RobotModel`] value per robot ([`model`]), and the paper's desk scene (desk, apple, plate,
//! the 44 evaluation positions, the rest pose's view) that the simulator builds and the scripted
//! expert plans in ([`scene`]).
//!
//! Must not: do I/O, hold a clock, talk to hardware or Zenoh, render, or load models. The
//! operator side and the recorder depend on this crate, not on the agent (`kubi-robot`): a
//! dependency on this crate cannot reach the hardware traits or the control loop.

pub mod kinematics;
pub mod model;
pub mod scene;

pub use model::{Eye, HeadGeometry, RobotModel};
