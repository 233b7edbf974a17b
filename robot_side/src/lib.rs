//! # kubi-robot — the robot agent
//!
//! For: owning the robot's hardware (UR5 arm, 1-DOF gripper, 2-DOF neck, stereo camera) behind
//! small traits, the simulated MuJoCo backend, the safety layer between every command source and
//! the hardware, the control loop, and the chunk executor (temporal ensemble).
//!
//! Must not: render the operator's view, or load ONNX models.
//!
//! Status: [`kinematics`] (UR5 forward and closed-form inverse kinematics, joint limits,
//! singularities) and [`scene`] (the desk scene as data: dimensions, mounts, rest pose, home, the
//! 44 evaluation positions; `assets/kubi_desk.xml` is built from it) are in; the agent, the safety
//! layer and the simulated robot arrive with the rest of the robot-side issue.

pub mod kinematics;
pub mod scene;
