//! Real hardware backends of the [`crate::hardware`] traits.
//!
//! - [`ur`]: the UR arm over RTDE with kubi's servo program (built; tested against a fake
//!   controller only, never run on a real UR or URSim).
//! - [`dynamixel_neck`]: the neck on two Dynamixel X-series servos, Protocol 2.0 (built; tested
//!   on the simulated servo bus only, never run on real servos).
//!
//! - [`uvc`]: the UVC stereo camera — the side-by-side YUYV split into two RGB eyes, the ZED
//!   factory calibration file, V4L2 stamps onto the robot's clock, and `UvcCamera` on
//!   [`v4l2`], the mmap streaming capture on the kernel's ioctl ABI (the frame path tested on
//!   frames the tests make; the capture only on its error paths: never run on a device).
//!
//! - [`robotiq`]: a Robotiq gripper through the Robotiq URCap's socket (tcp 63352) on the UR
//!   controller (built; tested against a fake URCap socket only, never run on a real gripper).
//!
//! - [`check`]: `kubi robot check`, a look at each device `robot.toml` names, moving nothing.
//!
//! Not built yet (issue #14): running the agent
//! on the backends `robot.toml` names (`kubi robot` runs only the simulated robot).
//!
//! Must not: limit motion (the safety layer does), or be reached but through the traits.

pub mod dynamixel_neck;
pub mod robotiq;
pub mod ur;
pub mod uvc;
pub mod v4l2;

use crate::config::{ArmBackend, CameraBackend, GripperBackend, NeckBackend, RobotConfig};

/// What `kubi robot check` found: per device named in the config, its probe or why it failed
/// (`None`: the device is the simulator's).
#[derive(Debug, Clone, PartialEq)]
pub struct CheckReport {
    pub arm: Option<Result<ur::UrProbe, String>>,
    pub neck: Option<Result<[dynamixel_neck::ServoProbe; 2], String>>,
    pub gripper: Option<Result<robotiq::RobotiqProbe, String>>,
    pub camera: Option<Result<v4l2::DeviceInfo, String>>,
}

/// State packages the arm's probe reads (0.1 s at 500 Hz).
pub const CHECK_PACKAGES: usize = 50;

/// Probe each real device of `cfg` ([`ur::probe`], [`dynamixel_neck::probe`],
/// [`robotiq::probe`], [`v4l2::probe`]); nothing moves,
/// nothing is written to a servo, no program is sent.
pub fn check(cfg: &RobotConfig) -> CheckReport {
    let arm = match &cfg.arm {
        ArmBackend::Sim(_) => None,
        ArmBackend::Ur(u) => {
            Some(ur::probe(&u.driver(), CHECK_PACKAGES).map_err(|e| e.to_string()))
        }
    };
    let neck = match &cfg.neck {
        NeckBackend::Sim(_) => None,
        NeckBackend::Dynamixel(n) => Some(probe_neck(n)),
    };
    let gripper = match &cfg.gripper {
        GripperBackend::Sim(_) => None,
        GripperBackend::Robotiq(g) => Some(robotiq::probe(&g.driver()).map_err(|e| e.to_string())),
    };
    let camera = match &cfg.camera {
        CameraBackend::Sim(_) => None,
        CameraBackend::Uvc(c) => Some(
            c.driver()
                .map_err(|e| e.to_string())
                .and_then(|d| v4l2::probe(&d.device).map_err(|e| e.to_string())),
        ),
    };
    CheckReport {
        arm,
        neck,
        gripper,
        camera,
    }
}

#[cfg(feature = "dynamixel")]
fn probe_neck(
    n: &dynamixel_neck::DynamixelNeckConfig,
) -> Result<[dynamixel_neck::ServoProbe; 2], String> {
    let mut bus =
        kubi_dynamixel::serial::open(&n.bus).map_err(|e| format!("opening {}: {e}", n.bus.port))?;
    dynamixel_neck::probe(&mut bus, n).map_err(|e| e.to_string())
}

#[cfg(not(feature = "dynamixel"))]
fn probe_neck(
    n: &dynamixel_neck::DynamixelNeckConfig,
) -> Result<[dynamixel_neck::ServoProbe; 2], String> {
    Err(format!(
        "this kubi was built without serial ports, so {} cannot be opened: build with \
         `--features dynamixel`",
        n.bus.port
    ))
}
