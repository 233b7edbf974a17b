//! The agent's TOML configuration file (`kubi robot --config FILE`).
//!
//! ```toml
//! robot = "sim"            # robot name: keys live under kubi/<robot>/
//! time = "paced"           # "paced" (real time) or "lockstep" (sim only: as fast as it goes)
//! state_hz = 125.0
//! camera_hz = 30.0
//! width = 1280             # per-eye render size of the simulated camera (the ZED Mini's;
//! height = 720             # a 2-core CPU renders 320×180 stereo at 30 Hz, 1280×720 at ~14 Hz)
//! jpeg_quality = 80
//! watchdog_ms = 200        # no fresh command for this long → hold
//! max_joint_speed = 1.5    # rad/s, arm setpoint speed limit
//! neck_max_speed = 3.0     # rad/s
//! max_joint_accel = 5.0    # rad/s², a hold's deceleration and the ramp on resume (arm)
//! neck_max_accel = 20.0    # rad/s², the same for the neck
//! min_tool_z_above_desk = 0.01  # m: the tool point never goes lower than desk top + this
//! # desk_top_z = 0.72       # m, world: the desk surface (the sim's is fixed; a real robot must set it)
//! # realtime_priority = 80  # the control thread under SCHED_FIFO (1–99) where allowed; real arms
//! # control_spin_us = 200   # the end of each control period spun, not slept (0: sleep it all)
//!
//! # The tool point stays in this box (world, m). Default: the sim desk's, from its near edge
//! # −15 cm to its far edge +10 cm, its right edge −15 cm to its left edge +5 cm, up to 60 cm
//! # above it. A real desk needs its own.
//! [workspace]
//! min = [0.15, -0.60, 0.72]
//! max = [1.00, 0.50, 1.32]
//! # No point of the arm's body (elbow, wrists, flange, the links' midpoints, the tool point)
//! # enters this box (world, m): the torso, neck and head. Default: from the neck pivot
//! # (`[model.head] neck_pivot`) 30 cm back, 20 cm forward, ±20 cm sideways, from the floor to
//! # 25 cm above it (the head reaches ~13 cm forward of the pivot; the rest is the links'
//! # radius and a margin).
//! [keep_out]
//! min = [-0.30, -0.20, 0.0]
//! max = [0.20, 0.20, 1.52]
//!
//! [link]
//! mode = "peer"            # or "client" (through a router)
//! listen = ["tcp/127.0.0.1:7447"]
//! connect = []
//!
//! # The robot's body (kubi_robot_model::RobotModel); these are the sim desk's numbers, the
//! # default. The simulator refuses any other (its MJCF is built from them).
//! [model.arm]
//! base_position = [0.25, -0.51, 0.97]   # m, world: the UR5's DH frame 0
//! base_yaw = 3.141592653589793          # rad about world z
//! tool_length = 0.145                   # m, flange → tool centre point
//! [model.head]
//! neck_pivot = [0.0, 0.0, 1.27]         # m, world: where the yaw and pitch axes meet
//! camera_offset = [0.06, 0.0, 0.08]     # m, head frame: the stereo camera's midpoint
//! stereo_baseline_m = 0.063
//! ```
//!
//! Real devices (issue #14) are named by `[arm]`, `[neck]`, `[gripper]` and `[camera]` with a `backend` (default
//! `"sim"`). `kubi robot check` probes them; `kubi robot` itself still runs only the simulated
//! robot; `kubi robot --config FILE` with every device real runs the agent on them
//! (`crate::real`, never run on hardware):
//!
//! ```toml
//! [arm]
//! backend = "ur"
//! host = "192.168.1.10"    # the controller (RTDE on 30004, programs on 30002)
//! frequency = 500.0        # Hz: 500 e-Series, 125 CB3
//! [neck]
//! backend = "dynamixel"
//! bus = { port = "/dev/ttyUSB0", baud = 1000000 }
//! yaw = { id = 1, zero_ticks = 2048, min_rad = -1.2, max_rad = 1.2 }
//! pitch = { id = 2, zero_ticks = 2048, direction = -1, min_rad = 0.0, max_rad = 1.2 }
//! [gripper]
//! backend = "robotiq"      # through the Robotiq URCap's socket on the controller (tcp 63352)
//! host = "192.168.1.10"
//! speed = 255              # 0–255, the gripper's units
//! force = 100
//! [camera]
//! backend = "uvc"          # a side-by-side UVC stereo camera (the ZED Mini) on V4L2
//! device = "/dev/video0"
//! width = 2560             # both eyes: 2 × 1280×720
//! height = 720
//! fps = 30
//! # calibration = "/etc/kubi/SN12345.conf"   # the ZED's factory file (else 108°×57°, 63 mm)
//! ```

use std::path::Path;

use kubi_link::{LinkConfig, SessionMode};
use kubi_robot_model::RobotModel;
use serde::Deserialize;

use crate::agent::{AgentConfig, TimeMode};
use crate::drivers::dynamixel_neck::DynamixelNeckConfig;
use crate::drivers::ur::UrConfig;
use crate::safety::{JointLimits, SafetyConfig};

/// Errors reading the configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("parsing {path}: {source}")]
    Parse {
        path: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("robot: {0}")]
    Name(#[source] kubi_protocol::keys::NameError),
    #[error("{0}")]
    Invalid(String),
}

/// The file's contents. Every field has a default.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    pub robot: String,
    pub time: TimeSetting,
    pub state_hz: f64,
    pub camera_hz: f64,
    pub width: u32,
    pub height: u32,
    pub jpeg_quality: u8,
    pub watchdog_ms: u64,
    pub max_joint_speed: f64,
    pub neck_max_speed: f64,
    pub max_joint_accel: f64,
    pub neck_max_accel: f64,
    pub min_tool_z_above_desk: f64,
    /// The desk surface's height in the world frame, m. The simulator's desk is fixed (0.72:
    /// absent, or that value); the real robot needs it measured and written here.
    pub desk_top_z: Option<f64>,
    /// The control thread under `SCHED_FIFO` at this priority (1–99); absent: normal priority.
    pub realtime_priority: Option<u8>,
    /// The end of each control period spun rather than slept, µs.
    pub control_spin_us: u32,
    /// The tool point's box (default [`RobotConfig::default_workspace`]).
    pub workspace: Option<BoxSection>,
    /// The box the arm's body stays out of (default [`RobotConfig::default_keep_out`]).
    pub keep_out: Option<BoxSection>,
    pub link: LinkSection,
    /// The robot's body: arm mount, head geometry (default: the sim desk's).
    pub model: RobotModel,
    /// Which arm: the simulator's (default) or a UR controller.
    pub arm: ArmBackend,
    /// Which neck: the simulator's (default) or two Dynamixel servos.
    pub neck: NeckBackend,
    /// Which gripper: the simulator's (default) or a Robotiq gripper through its URCap.
    pub gripper: GripperBackend,
    /// Which camera: the simulator's (default) or a UVC side-by-side stereo camera.
    pub camera: CameraBackend,
}

/// `[camera]`: the stereo camera's backend.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "backend", rename_all = "lowercase")]
pub enum CameraBackend {
    /// The simulator's (the default).
    Sim(SimSection),
    /// A UVC side-by-side stereo camera on a V4L2 device (the ZED Mini: 2560×720 YUYV at 30 Hz;
    /// [`crate::drivers::uvc`]).
    Uvc(UvcSection),
}

impl Default for CameraBackend {
    fn default() -> Self {
        CameraBackend::Sim(SimSection {})
    }
}

/// `[camera]` with `backend = "uvc"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UvcSection {
    /// The V4L2 device.
    pub device: std::path::PathBuf,
    /// The side-by-side frame, both eyes (the ZED Mini at HD: 2560×720).
    #[serde(default = "uvc_width")]
    pub width: u32,
    #[serde(default = "uvc_height")]
    pub height: u32,
    #[serde(default = "uvc_fps")]
    pub fps: u32,
    /// The ZED's factory calibration (`SN<serial>.conf`): the intrinsics and the baseline for
    /// this resolution. Without it: the paper's 108°×57° and `baseline_m`.
    pub calibration: Option<std::path::PathBuf>,
    #[serde(default = "uvc_baseline")]
    pub baseline_m: f64,
}

fn uvc_width() -> u32 {
    2560
}
fn uvc_height() -> u32 {
    720
}
fn uvc_fps() -> u32 {
    30
}
fn uvc_baseline() -> f64 {
    kubi_protocol::geometry::STEREO_BASELINE_M
}

impl UvcSection {
    /// The driver's settings, the calibration file read (an unreadable or incomplete file is
    /// an error: a guess at the intrinsics would misplace every gaze label).
    pub fn driver(&self) -> Result<crate::drivers::uvc::UvcConfig, ConfigError> {
        use crate::drivers::uvc::{Resolution, SideBySide, ZedCalibration};
        let frame = SideBySide {
            width: self.width,
            height: self.height,
        };
        let (eye_w, eye_h) = (frame.eye_width(), self.height);
        let (intrinsics, baseline_m) = match &self.calibration {
            Some(path) => {
                let res = Resolution::for_eye(eye_w, eye_h).ok_or_else(|| {
                    ConfigError::Invalid(format!(
                        "[camera] a ZED calibration has no {eye_w}×{eye_h} per eye (2K, FHD, HD, VGA)"
                    ))
                })?;
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                    path: path.display().to_string(),
                    source,
                })?;
                let c = ZedCalibration::parse(&text, res).map_err(|e| {
                    ConfigError::Invalid(format!("[camera] {}: {e}", path.display()))
                })?;
                (c.left.intrinsics, c.baseline_m)
            }
            None => (
                kubi_protocol::camera::Intrinsics::zed_mini(eye_w, eye_h),
                self.baseline_m,
            ),
        };
        Ok(crate::drivers::uvc::UvcConfig {
            device: self.device.clone(),
            frame,
            fps: self.fps,
            intrinsics,
            baseline_m,
            timeout: std::time::Duration::from_secs(1),
        })
    }
}

/// `[gripper]`: the gripper's backend.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "backend", rename_all = "lowercase")]
pub enum GripperBackend {
    /// The simulator's (the default).
    Sim(SimSection),
    /// A Robotiq gripper through the Robotiq URCap's socket on the UR controller
    /// ([`crate::drivers::robotiq`]).
    Robotiq(RobotiqSection),
}

impl Default for GripperBackend {
    fn default() -> Self {
        GripperBackend::Sim(SimSection {})
    }
}

/// `[gripper]` with `backend = "robotiq"`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotiqSection {
    /// The UR controller's address (the URCap listens there).
    pub host: std::net::IpAddr,
    #[serde(default = "urcap_port")]
    pub port: u16,
    /// Finger speed and grip force, 0–255.
    #[serde(default = "robotiq_speed")]
    pub speed: u8,
    #[serde(default = "robotiq_force")]
    pub force: u8,
    /// The position counts kubi's open (0) and closed (1) map onto.
    #[serde(default)]
    pub open_count: u8,
    #[serde(default = "robotiq_closed")]
    pub closed_count: u8,
}

fn urcap_port() -> u16 {
    crate::drivers::robotiq::URCAP_PORT
}
fn robotiq_speed() -> u8 {
    255
}
fn robotiq_force() -> u8 {
    100
}
fn robotiq_closed() -> u8 {
    255
}

impl RobotiqSection {
    /// The driver's settings.
    pub fn driver(&self) -> crate::drivers::robotiq::RobotiqConfig {
        crate::drivers::robotiq::RobotiqConfig {
            speed: self.speed,
            force: self.force,
            open_count: self.open_count,
            closed_count: self.closed_count,
            ..crate::drivers::robotiq::RobotiqConfig::new(std::net::SocketAddr::new(
                self.host, self.port,
            ))
        }
    }
}

/// `[workspace]`, `[keep_out]`: an axis-aligned box, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSection {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl BoxSection {
    fn aabb(&self, name: &str) -> Result<crate::safety::Aabb, ConfigError> {
        if self.min.iter().chain(&self.max).any(|v| !v.is_finite()) {
            return Err(ConfigError::Invalid(format!(
                "[{name}] min and max must be finite (got {:?}, {:?})",
                self.min, self.max
            )));
        }
        crate::safety::Aabb::new(self.min, self.max).ok_or_else(|| {
            ConfigError::Invalid(format!(
                "[{name}] min must be below max on every axis (got {:?}, {:?})",
                self.min, self.max
            ))
        })
    }
}

/// `backend = "sim"`: no other keys (a unit variant would let serde skip them silently).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {}

/// `[arm]`: the arm's backend.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "backend", rename_all = "lowercase")]
pub enum ArmBackend {
    /// The simulator's (the default).
    Sim(SimSection),
    /// A Universal Robots controller over RTDE ([`crate::drivers::ur`]).
    Ur(UrSection),
}

/// `[arm]` with `backend = "ur"`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UrSection {
    /// The controller's IP address.
    pub host: std::net::IpAddr,
    #[serde(default = "rtde_port")]
    pub rtde_port: u16,
    #[serde(default = "script_port")]
    pub script_port: u16,
    /// State rate asked for (Hz): 500 e-Series, 125 CB3.
    #[serde(default = "ur_frequency")]
    pub frequency: f64,
    /// servoj lookahead (s, 0.03–0.2) and gain (100–2000).
    #[serde(default = "ur_lookahead")]
    pub lookahead_s: f64,
    #[serde(default = "ur_gain")]
    pub gain: f64,
    /// Each start-up step and each read waits at most this long.
    #[serde(default = "ur_timeout_ms")]
    pub timeout_ms: u64,
}

fn rtde_port() -> u16 {
    kubi_rtde::RTDE_PORT
}
fn script_port() -> u16 {
    30002
}
fn ur_frequency() -> f64 {
    500.0
}
fn ur_lookahead() -> f64 {
    0.1
}
fn ur_gain() -> f64 {
    300.0
}
fn ur_timeout_ms() -> u64 {
    1000
}

impl UrSection {
    /// The driver's settings.
    pub fn driver(&self) -> UrConfig {
        UrConfig {
            rtde: std::net::SocketAddr::new(self.host, self.rtde_port),
            script: std::net::SocketAddr::new(self.host, self.script_port),
            frequency: self.frequency,
            lookahead_s: self.lookahead_s,
            gain: self.gain,
            timeout: std::time::Duration::from_millis(self.timeout_ms),
        }
    }
}

impl Default for ArmBackend {
    fn default() -> Self {
        ArmBackend::Sim(SimSection {})
    }
}

/// `[neck]`: the neck's backend.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "backend", rename_all = "lowercase")]
pub enum NeckBackend {
    /// The simulator's (the default).
    Sim(SimSection),
    /// Two Dynamixel X-series servos ([`crate::drivers::dynamixel_neck`]).
    Dynamixel(DynamixelNeckConfig),
}

impl Default for NeckBackend {
    fn default() -> Self {
        NeckBackend::Sim(SimSection {})
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeSetting {
    Paced,
    Lockstep,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkSection {
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

impl Default for LinkSection {
    fn default() -> Self {
        LinkSection {
            mode: "peer".to_owned(),
            listen: vec!["tcp/127.0.0.1:7447".to_owned()],
            connect: Vec::new(),
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            robot: "sim".to_owned(),
            time: TimeSetting::Paced,
            state_hz: kubi_protocol::geometry::STATE_RATE_HZ,
            camera_hz: kubi_protocol::geometry::CAMERA_RATE_HZ,
            width: kubi_protocol::geometry::CAMERA_WIDTH,
            height: kubi_protocol::geometry::CAMERA_HEIGHT,
            jpeg_quality: kubi_protocol::jpeg::DEFAULT_QUALITY,
            watchdog_ms: 200,
            max_joint_speed: 1.5,
            neck_max_speed: 3.0,
            max_joint_accel: 5.0,
            neck_max_accel: 20.0,
            min_tool_z_above_desk: 0.01,
            desk_top_z: None,
            realtime_priority: None,
            control_spin_us: 0,
            workspace: None,
            keep_out: None,
            link: LinkSection::default(),
            model: RobotModel::desk(),
            arm: ArmBackend::default(),
            neck: NeckBackend::default(),
            gripper: GripperBackend::default(),
            camera: CameraBackend::default(),
        }
    }
}

impl RobotConfig {
    /// Each device section (`[arm]`, `[gripper]`, `[neck]`, `[camera]`) with whether its
    /// backend is the simulated one.
    pub fn sections_simulated(&self) -> [(&'static str, bool); 4] {
        [
            ("[arm]", matches!(self.arm, ArmBackend::Sim(_))),
            ("[gripper]", matches!(self.gripper, GripperBackend::Sim(_))),
            ("[neck]", matches!(self.neck, NeckBackend::Sim(_))),
            ("[camera]", matches!(self.camera, CameraBackend::Sim(_))),
        ]
    }

    /// Whether every device is the simulated robot's (no real device named).
    pub fn all_simulated(&self) -> bool {
        self.sections_simulated().iter().all(|&(_, sim)| sim)
    }

    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse { source, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                source,
            },
            other => other,
        })
    }

    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: RobotConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "<string>".to_owned(),
            source: e,
        })?;
        cfg.check()?;
        Ok(cfg)
    }

    fn check(&self) -> Result<(), ConfigError> {
        kubi_protocol::keys::validate_name(&self.robot).map_err(ConfigError::Name)?;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::Invalid(format!(
                    "{name} must be > 0 (got {v})"
                )))
            }
        };
        positive("state_hz", self.state_hz)?;
        positive("camera_hz", self.camera_hz)?;
        positive("max_joint_speed", self.max_joint_speed)?;
        positive("neck_max_speed", self.neck_max_speed)?;
        positive("max_joint_accel", self.max_joint_accel)?;
        positive("neck_max_accel", self.neck_max_accel)?;
        if self.max_joint_speed > kubi_robot_model::kinematics::UR5_MAX_JOINT_SPEED {
            return Err(ConfigError::Invalid(format!(
                "max_joint_speed {} exceeds the UR5's {} rad/s",
                self.max_joint_speed,
                kubi_robot_model::kinematics::UR5_MAX_JOINT_SPEED
            )));
        }
        if self.camera_hz > self.state_hz {
            return Err(ConfigError::Invalid(
                "camera_hz must not exceed state_hz".into(),
            ));
        }
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return Err(ConfigError::Invalid(format!(
                "image size {}×{} out of 1..4096",
                self.width, self.height
            )));
        }
        if let Some(b) = &self.workspace {
            b.aabb("workspace")?;
        }
        if self
            .desk_top_z
            .is_some_and(|z| !(z.is_finite() && (0.0..=3.0).contains(&z)))
        {
            return Err(ConfigError::Invalid(format!(
                "desk_top_z must be 0–3 m (got {:?})",
                self.desk_top_z
            )));
        }
        if self
            .realtime_priority
            .is_some_and(|p| !(1..=99).contains(&p))
        {
            return Err(ConfigError::Invalid(format!(
                "realtime_priority must be 1–99 (got {:?})",
                self.realtime_priority
            )));
        }
        if f64::from(self.control_spin_us) * 1e-6 >= 1.0 / self.state_hz {
            return Err(ConfigError::Invalid(format!(
                "control_spin_us {} is not shorter than the control period",
                self.control_spin_us
            )));
        }
        if let Some(b) = &self.keep_out {
            b.aabb("keep_out")?;
        }
        if let ArmBackend::Ur(u) = &self.arm {
            let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
            if !ok(u.frequency, 1.0, 500.0)
                || !ok(u.lookahead_s, 0.03, 0.2)
                || !ok(u.gain, 100.0, 2000.0)
                || !(1..=60_000).contains(&u.timeout_ms)
            {
                return Err(ConfigError::Invalid(format!(
                    "[arm] ur: frequency {} (1–500 Hz), lookahead_s {} (0.03–0.2), gain {} \
                     (100–2000), timeout_ms {} (1–60000)",
                    u.frequency, u.lookahead_s, u.gain, u.timeout_ms
                )));
            }
        }
        if let CameraBackend::Uvc(c) = &self.camera {
            if c.width == 0
                || c.height == 0
                || !c.width.is_multiple_of(4)
                || c.width > 8192
                || c.height > 4096
            {
                return Err(ConfigError::Invalid(format!(
                    "[camera] uvc: {}×{} must be two even eyes side by side (width a multiple of 4, \
                     at most 8192×4096)",
                    c.width, c.height
                )));
            }
            if !((1..=120).contains(&c.fps) && c.baseline_m.is_finite() && c.baseline_m > 0.0) {
                return Err(ConfigError::Invalid(format!(
                    "[camera] uvc: fps {} (1–120), baseline_m {} (> 0)",
                    c.fps, c.baseline_m
                )));
            }
        }
        if let GripperBackend::Robotiq(g) = &self.gripper {
            g.driver()
                .validate()
                .map_err(|e| ConfigError::Invalid(format!("[gripper] robotiq: {e}")))?;
        }
        if let NeckBackend::Dynamixel(n) = &self.neck {
            n.validate()
                .map_err(|e| ConfigError::Invalid(format!("[neck] dynamixel: {}", e.detail)))?;
        }
        if !matches!(self.link.mode.as_str(), "peer" | "client") {
            return Err(ConfigError::Invalid(format!(
                "link.mode must be \"peer\" or \"client\", not {:?}",
                self.link.mode
            )));
        }
        Ok(())
    }

    /// The tool point's box when the file names none: the sim desk's (its x and y from
    /// `kubi_robot_model::scene`), up to 60 cm above `desk_top_z`.
    pub fn default_workspace(desk_top_z: f64) -> crate::safety::Aabb {
        use kubi_robot_model::scene::{DESK_DEPTH, DESK_NEAR_X, DESK_WIDTH};
        crate::safety::Aabb {
            min: [DESK_NEAR_X - 0.15, -DESK_WIDTH / 2.0 - 0.15, desk_top_z],
            max: [
                DESK_NEAR_X + DESK_DEPTH + 0.10,
                DESK_WIDTH / 2.0 + 0.05,
                desk_top_z + 0.60,
            ],
        }
    }

    /// The keep-out box when the file names none: around the torso, neck and head, from the
    /// model's neck pivot.
    pub fn default_keep_out(model: &RobotModel) -> crate::safety::Aabb {
        let p = model.head.neck_pivot;
        crate::safety::Aabb {
            min: [p[0] - 0.30, p[1] - 0.20, 0.0],
            max: [p[0] + 0.20, p[1] + 0.20, p[2] + 0.25],
        }
    }

    /// The tool point's box and the keep-out box this file sets (or the defaults).
    pub fn boxes(&self, desk_top_z: f64) -> (crate::safety::Aabb, crate::safety::Aabb) {
        let or = |b: &Option<BoxSection>, d| {
            b.map_or(d, |b| crate::safety::Aabb {
                min: b.min,
                max: b.max,
            })
        };
        (
            or(&self.workspace, Self::default_workspace(desk_top_z)),
            or(&self.keep_out, Self::default_keep_out(&self.model)),
        )
    }

    /// The agent settings; `desk_top_z` is the desk surface height of the scene and `limits` the
    /// arm's joint range for the task (the speed limit comes from this file).
    pub fn agent(&self, desk_top_z: f64, limits: JointLimits) -> AgentConfig {
        let (workspace, keep_out) = self.boxes(desk_top_z);
        AgentConfig {
            robot: self.robot.clone(),
            state_hz: self.state_hz,
            camera_hz: self.camera_hz,
            jpeg_quality: self.jpeg_quality,
            time: match self.time {
                TimeSetting::Paced => TimeMode::Paced,
                TimeSetting::Lockstep => TimeMode::Lockstep,
            },
            safety: SafetyConfig {
                arm: JointLimits {
                    max_velocity: [self.max_joint_speed; 6],
                    ..limits
                },
                neck_max_speed: self.neck_max_speed,
                min_tool_z: desk_top_z + self.min_tool_z_above_desk,
                workspace,
                keep_out: Some(keep_out),
                watchdog_ns: self.watchdog_ms * 1_000_000,
                arm_max_accel: [self.max_joint_accel; 6],
                neck_max_accel: self.neck_max_accel,
            },
            max_ticks: None,
            policy: None,
            realtime_priority: self.realtime_priority,
            control_spin: std::time::Duration::from_micros(u64::from(self.control_spin_us)),
            teleop_lockstep: None,
        }
    }

    pub fn link(&self) -> LinkConfig {
        LinkConfig {
            mode: if self.link.mode == "client" {
                SessionMode::Client
            } else {
                SessionMode::Peer
            },
            listen: self.link.listen.clone(),
            connect: self.link.connect.clone(),
            multicast_scouting: false,
            ..LinkConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `n`-th ```toml block of this file's docs.
    fn doc_example(n: usize) -> String {
        let lines: Vec<&str> = include_str!("config.rs").lines().collect();
        let start = lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.starts_with("//! ```toml"))
            .nth(n)
            .map(|(i, _)| i + 1)
            .unwrap();
        lines[start..]
            .iter()
            .take_while(|l| !l.starts_with("//! ```"))
            .map(|l| l.trim_start_matches("//!").trim_start())
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn a_config_is_all_simulated_until_one_section_names_a_real_device() {
        let sim = RobotConfig::default();
        assert!(sim.all_simulated());
        let c = RobotConfig::from_toml("[camera]\nbackend = \"uvc\"\ndevice = \"/dev/video0\"\n")
            .unwrap();
        assert!(!c.all_simulated());
        let sections = c.sections_simulated();
        assert_eq!(sections[3], ("[camera]", false));
        assert!(sections[..3].iter().all(|&(_, s)| s), "{sections:?}");
    }

    #[test]
    fn the_documented_hardware_sections_parse_and_bad_ones_are_refused() {
        let c = RobotConfig::from_toml(&doc_example(1)).unwrap();
        let ArmBackend::Ur(u) = &c.arm else {
            panic!("{:?}", c.arm)
        };
        let d = u.driver();
        assert_eq!(d.rtde.to_string(), "192.168.1.10:30004");
        assert_eq!(d.script.port(), 30002);
        assert_eq!(d.frequency, 500.0);
        let NeckBackend::Dynamixel(n) = &c.neck else {
            panic!("{:?}", c.neck)
        };
        assert_eq!((n.yaw.id, n.pitch.id, n.pitch.direction), (1, 2, -1));
        assert_eq!(n.bus.baud, 1_000_000);
        let GripperBackend::Robotiq(g) = &c.gripper else {
            panic!("{:?}", c.gripper)
        };
        let d = g.driver();
        assert_eq!(d.addr.to_string(), "192.168.1.10:63352");
        assert_eq!(
            (d.speed, d.force, d.open_count, d.closed_count),
            (255, 100, 0, 255)
        );
        let CameraBackend::Uvc(cam) = &c.camera else {
            panic!("{:?}", c.camera)
        };
        let d = cam.driver().unwrap();
        assert_eq!(d.device, std::path::PathBuf::from("/dev/video0"));
        assert_eq!((d.frame.width, d.frame.height, d.fps), (2560, 720, 30));
        assert_eq!(
            d.intrinsics,
            kubi_protocol::camera::Intrinsics::zed_mini(1280, 720)
        );
        // A calibration file that is not there is an error, not a guess.
        let missing = UvcSection {
            calibration: Some("/nonexistent/SN1.conf".into()),
            ..cam.clone()
        };
        assert!(matches!(missing.driver(), Err(ConfigError::Io { .. })));
        let odd = UvcSection {
            calibration: Some("/nonexistent/SN1.conf".into()),
            width: 2000,
            ..cam.clone()
        };
        assert!(
            matches!(odd.driver(), Err(ConfigError::Invalid(_))),
            "no ZED mode 1000×720"
        );
        let sim =
            RobotConfig::from_toml("[arm]\nbackend = \"sim\"\n[neck]\nbackend = \"sim\"").unwrap();
        assert_eq!(sim, RobotConfig::default());
        // Unknown keys, unknown backends, values the drivers refuse.
        for bad in [
            "[arm]\nbackend = \"ur\"\nhost = \"10.0.0.2\"\nspeed = 1",
            "[arm]\nbackend = \"kuka\"",
            "realtime_priority = 0",
            "control_spin_us = 9000",
            "[camera]\nbackend = \"uvc\"\ndevice = \"/dev/video0\"\nwidth = 2562",
            "[camera]\nbackend = \"uvc\"\ndevice = \"/dev/video0\"\nfps = 0",
            "[camera]\nbackend = \"uvc\"\ndevice = \"/dev/video0\"\nexposure = 3",
            "[gripper]\nbackend = \"robotiq\"\nhost = \"10.0.0.2\"\nopen_count = 255",
            "[gripper]\nbackend = \"robotiq\"\nhost = \"10.0.0.2\"\nforce = 300",
            "[gripper]\nbackend = \"robotiq\"\nhost = \"10.0.0.2\"\nwidth = 85",
            "[workspace]\nmin = [1.0, 0.0, 0.0]\nmax = [0.0, 1.0, 1.0]",
            "[keep_out]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 1.0, nan]",
            "[keep_out]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 1.0, 1.0]\nmargin = 0.1",
            "[neck]\nbackend = \"sim\"\nyaw = 1",
            "[arm]\nbackend = \"ur\"\nhost = \"not an address\"",
            "[arm]\nbackend = \"ur\"\nhost = \"10.0.0.2\"\ngain = 5000.0",
            "[neck]\nbackend = \"dynamixel\"\nyaw = { id = 1, zero_ticks = 0, min_rad = -2.0, max_rad = 1.0 }\npitch = { id = 2, zero_ticks = 0, min_rad = 0.0, max_rad = 1.0 }",
        ] {
            assert!(RobotConfig::from_toml(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn documented_example_parses() {
        let text = doc_example(0);
        let c = RobotConfig::from_toml(&text).unwrap();
        // The documented boxes are the defaults (the file names them; the default derives them).
        let close = |a: crate::safety::Aabb, b: crate::safety::Aabb| {
            (0..3).all(|i| (a.min[i] - b.min[i]).abs() < 1e-9 && (a.max[i] - b.max[i]).abs() < 1e-9)
        };
        let (w, k) = c.boxes(0.72);
        let (dw, dk) = RobotConfig::default().boxes(0.72);
        assert!(close(w, dw) && close(k, dk), "{w:?} {dw:?} {k:?} {dk:?}");
        let plain = RobotConfig {
            workspace: None,
            keep_out: None,
            ..c.clone()
        };
        assert_eq!(plain, RobotConfig::default());
        let safety = c.agent(0.72, JointLimits::UR5).safety;
        assert_eq!(safety.min_tool_z, 0.73);
        assert!(safety.keep_out.is_some() && safety.workspace != crate::safety::Aabb::EVERYWHERE);
    }

    /// The default workspace and keep-out boxes leave the task its room: every pose of the
    /// desk task (home; above each of the 44 cells from the apple's centre up to 20 cm, the
    /// expert's lift is 15; the same over the plate), reached by the IK and on a joint-space
    /// path from home, keeps the tool point inside the workspace box and every body point at
    /// least 5 cm outside the keep-out box (9 cm, measured) — and a box drawn 10 cm further out
    /// would be hit, so the box is not so loose that it guards nothing near the arm.
    #[test]
    fn the_default_boxes_leave_the_desk_task_its_room() {
        use kubi_robot_model::scene;
        use nalgebra::{Isometry3, Translation3, Vector3};
        let c = RobotConfig::default();
        let (work, keep) = c.boxes(scene::DESK_TOP_Z);
        let ur5 = scene::arm();
        let mut targets = vec![Vector3::from(scene::HOME_TCP)];
        let plate = scene::apple_centre(scene::PLATE_CENTRE[0], scene::PLATE_CENTRE[1]);
        for base in scene::GRID
            .iter()
            .map(|g| scene::apple_centre(g.x, g.y))
            .chain([plate])
        {
            for dz in [0.0, 0.05, 0.10, 0.15, 0.20] {
                targets.push(base + Vector3::new(0.0, 0.0, dz));
            }
        }
        let (mut tool_margin, mut body_clearance) = (f64::INFINITY, f64::INFINITY);
        let grown = crate::safety::Aabb {
            min: keep.min.map(|v| v - 0.10),
            max: keep.max.map(|v| v + 0.10),
        };
        let mut grown_hit = false;
        for t in &targets {
            let pose = Isometry3::from_parts(Translation3::from(*t), scene::grasp_rotation());
            let q = ur5.ik_world(&pose, &scene::HOME_Q).unwrap();
            for k in 0..=20 {
                let a = f64::from(k) / 20.0;
                let qq: [f64; 6] =
                    std::array::from_fn(|i| scene::HOME_Q[i] + a * (q[i] - scene::HOME_Q[i]));
                let points = ur5.body_points_world(&qq);
                let tool = points[points.len() - 1];
                assert!(work.contains(&tool), "{tool:?} outside {work:?}");
                tool_margin = tool_margin.min(
                    (0..3)
                        .map(|i| (tool[i] - work.min[i]).min(work.max[i] - tool[i]))
                        .fold(f64::INFINITY, f64::min),
                );
                for p in &points {
                    body_clearance = body_clearance.min(keep.outside_by(p));
                    grown_hit |= grown.contains(p);
                }
            }
        }
        assert!(
            tool_margin >= 0.03,
            "tool within {tool_margin} m of the box"
        );
        assert!(
            body_clearance >= 0.05,
            "a body point {body_clearance} m from the keep-out box"
        );
        assert!(
            grown_hit,
            "the keep-out box guards nothing near the arm's path"
        );
    }

    #[test]
    fn bad_values_are_clear_errors() {
        assert!(matches!(
            RobotConfig::from_toml("robot = \"A/B\""),
            Err(ConfigError::Name(_))
        ));
        assert!(matches!(
            RobotConfig::from_toml("state_hz = -1.0"),
            Err(ConfigError::Invalid(_))
        ));
        assert!(matches!(
            RobotConfig::from_toml("max_joint_speed = 10.0"),
            Err(ConfigError::Invalid(_))
        ));
        assert!(matches!(
            RobotConfig::from_toml("typo = 1"),
            Err(ConfigError::Parse { .. })
        ));
        assert!(matches!(
            RobotConfig::from_toml("[link]\nmode = \"router\""),
            Err(ConfigError::Invalid(_))
        ));
    }
}
