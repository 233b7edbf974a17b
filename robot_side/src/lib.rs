//! # kubi-robot — the robot agent
//!
//! For: owning the robot's hardware (UR5 arm, 1-DOF gripper, 2-DOF neck, stereo camera) behind
//! small traits, the simulated MuJoCo backend, the safety layer between every command source and
//! the hardware, the control loop, and the chunk executor (temporal ensemble).
//!
//! Must not: render the operator's view, or load ONNX models.
//!
//! Status: **not built yet** — the agent, the safety layer and the simulated robot arrive with
//! the robot-side issue. This crate only reserves its place in the workspace.
