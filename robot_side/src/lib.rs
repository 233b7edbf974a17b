//! # kubi-robot — the robot agent
//!
//! For: owning the robot's hardware (UR5 arm, 1-DOF gripper, 2-DOF neck, stereo camera) behind
//! small traits, the simulated MuJoCo backend, the safety layer between every command source and
//! the hardware, the control loop, and the chunk executor (temporal ensemble).
//!
//! Must not: render the operator's view, or load ONNX models.
//!
//! The robot's body as data (UR5 kinematics, head geometry, the desk scene) is the crate
//! `kubi-robot-model` (`robot_side/model/`), shared with the operator side.
//!
//! Layout: [`hardware`] (the traits), [`safety`] (the only path from a command to the hardware),
//! [`agent`] (the control loop and camera thread on the link, and the policy client),
//! [`executor`] (policy replies → commands: temporal ensemble, IK), [`sim`] (the MuJoCo backend, feature `sim`, on by
//! default).
//! Real drivers ([`drivers`]): the UR arm over RTDE, the Dynamixel neck, the Robotiq gripper and
//! the UVC stereo camera are built and tested against fakes of their devices' protocols (never
//! run on real hardware); `kubi robot` does not run the agent on them yet. [`pacing`] holds the
//! control period (and takes real-time priority where allowed).

pub mod agent;
pub mod config;
pub mod drivers;
pub mod executor;
pub mod hardware;
pub mod pacing;
pub mod real;
pub mod safety;
#[cfg(feature = "sim")]
pub mod sim;
