//! The robot's fixed geometry and rates (from the paper and the ZED Mini datasheet).
//!
//! Frames (right-handed, metres, radians):
//! - **world / robot base**: x forward (from the robot towards the desk), y left, z up (ROS REP-103).
//! - **neck**: yaw about +z (positive turns the head to its left), then pitch about the yawed +y
//!   (positive tilts the view *down*). Rest pose is yaw 0, pitch 0: looking straight ahead.
//! - **camera optical** (OpenCV): x right, y down, z forward along the optical axis. Image pixel
//!   `(u, v)` has `u` to the right and `v` down, with the centre of the top-left pixel at (0.5, 0.5).

/// Neck yaw limit, both directions (paper §III-A).
pub const NECK_YAW_LIMIT: f64 = 1.2;
/// Neck pitch range: 0 (level) to 1.2 rad down (paper §III-A).
pub const NECK_PITCH_MIN: f64 = 0.0;
pub const NECK_PITCH_MAX: f64 = 1.2;

/// ZED Mini per-eye resolution used by the paper.
pub const CAMERA_WIDTH: u32 = 1280;
pub const CAMERA_HEIGHT: u32 = 720;
/// Field of view (paper §III-B, from the datasheet): 108° horizontal, 57° vertical.
pub const CAMERA_HFOV_DEG: f64 = 108.0;
pub const CAMERA_VFOV_DEG: f64 = 57.0;
/// ZED Mini stereo baseline (datasheet).
pub const STEREO_BASELINE_M: f64 = 0.063;

/// Camera frame rate (paper).
pub const CAMERA_RATE_HZ: f64 = 30.0;
/// Robot state rate (UR RTDE runs at 125 Hz on the CB-series UR5).
pub const STATE_RATE_HZ: f64 = 125.0;
/// HMD display rate (HTC Vive Pro Eye, paper).
pub const HMD_RATE_HZ: f64 = 90.0;
/// Policy control step (the models are trained at the camera rate).
pub const POLICY_RATE_HZ: f64 = 30.0;

/// Distance of the decoupled-projection virtual plane (paper: Z = 1 m).
pub const VIRTUAL_PLANE_DISTANCE_M: f64 = 1.0;

/// Clamp a neck pose into the mechanical range.
pub fn clamp_neck(yaw: f64, pitch: f64) -> (f64, f64) {
    (
        yaw.clamp(-NECK_YAW_LIMIT, NECK_YAW_LIMIT),
        pitch.clamp(NECK_PITCH_MIN, NECK_PITCH_MAX),
    )
}
