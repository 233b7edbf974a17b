//! The robot agent: one control loop between the link and the hardware.
//!
//! Threads:
//! - **control** (125 Hz): reads the hardware, applies e-stop / mode / teleop messages through
//!   the [`Safety`] layer, sends the setpoints, publishes [`RobotState`], and triggers the camera
//!   at 30 Hz. In lockstep time it waits for each exposure, so runs are deterministic; in paced
//!   time it never waits for the camera.
//! - **camera**: owns the [`StereoCamera`] (built on that thread: GL contexts are thread-bound),
//!   captures on each trigger, JPEG-encodes both eyes and publishes the [`StereoFrame`] stamped
//!   with the capture time and the neck pose at capture.
//!
//! The agent holds the liveliness token `kubi/<robot>/alive` while it runs.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use kubi_link::{Delivery, Link, LinkError, Publisher, Subscriber};
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{EStop, ModeRequest, RobotState, StereoFrame, TeleopCommand, faults};
use kubi_protocol::rotation::Pose10;
use nalgebra::Isometry3;

use crate::hardware::{Arm, Clock, Gripper, HwError, Neck, StereoCamera, StereoImage};
use crate::safety::{Command, Safety, SafetyConfig, Setpoints};

/// Errors starting or running the agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Hardware(#[from] HwError),
    #[error("bad robot name: {0}")]
    Name(#[from] kubi_protocol::keys::NameError),
    #[error("{0}")]
    Config(String),
}

/// How time passes for the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeMode {
    /// Real time: the loop sleeps to hold its rate (teleoperation, hardware).
    Paced,
    /// As fast as it goes, camera exposures synchronous: deterministic runs (data collection,
    /// evaluation). Only meaningful with a simulated clock.
    Lockstep,
}

/// Settings of the agent.
#[derive(Debug, Clone, PartialEq)]
pub struct AgentConfig {
    pub robot: String,
    /// Control and state rate (Hz).
    pub state_hz: f64,
    /// Camera rate (Hz).
    pub camera_hz: f64,
    pub jpeg_quality: u8,
    pub time: TimeMode,
    pub safety: SafetyConfig,
    /// Stop after this many control ticks (lockstep runs, tests); `None` runs until stopped.
    pub max_ticks: Option<u64>,
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            robot: "sim".to_owned(),
            state_hz: kubi_protocol::geometry::STATE_RATE_HZ,
            camera_hz: kubi_protocol::geometry::CAMERA_RATE_HZ,
            jpeg_quality: kubi_protocol::jpeg::DEFAULT_QUALITY,
            time: TimeMode::Paced,
            safety: SafetyConfig::default(),
            max_ticks: None,
        }
    }
}

/// World pose of the tool point for joint angles `q` (kinematics of this arm and its mount).
pub type ToolPose = Arc<dyn Fn(&[f64; 6]) -> Isometry3<f64> + Send + Sync>;

/// Builds the camera on the camera thread.
pub type CameraFactory = Box<dyn FnOnce() -> Result<Box<dyn StereoCamera>, HwError> + Send>;

/// The hardware of one robot, as the loop sees it.
pub struct Hardware {
    pub arm: Box<dyn Arm>,
    pub gripper: Box<dyn Gripper>,
    pub neck: Box<dyn Neck>,
    pub clock: Box<dyn Clock>,
    pub camera: CameraFactory,
    pub tool_pose: ToolPose,
}

impl std::fmt::Debug for Hardware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hardware").finish_non_exhaustive()
    }
}

/// Live counters of a running agent.
#[derive(Debug, Default)]
pub struct AgentStats {
    pub ticks: AtomicU64,
    pub states_published: AtomicU64,
    pub frames_published: AtomicU64,
    pub camera_errors: AtomicU64,
    pub hardware_errors: AtomicU64,
    /// Control periods that overran their budget (paced mode).
    pub overruns: AtomicU64,
}

/// A running agent. Dropping it stops the threads (without waiting); [`AgentHandle::stop`]
/// stops and joins them.
#[derive(Debug)]
pub struct AgentHandle {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<Result<(), AgentError>>>,
    pub stats: Arc<AgentStats>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl AgentHandle {
    /// Stop the loop and the camera, and wait for both.
    pub fn stop(mut self) -> Result<(), AgentError> {
        self.stop.store(true, Ordering::SeqCst);
        self.join_all()
    }

    /// Wait until the loop ends by itself (`max_ticks`).
    pub fn join(mut self) -> Result<(), AgentError> {
        self.join_all()
    }

    /// Whether the control loop has ended (max_ticks reached, or a fatal error).
    pub fn finished(&self) -> bool {
        self.threads.first().is_none_or(|t| t.is_finished())
    }

    fn join_all(&mut self) -> Result<(), AgentError> {
        let mut first_err = Ok(());
        for t in self.threads.drain(..) {
            let r = t
                .join()
                .map_err(|_| AgentError::Config("an agent thread panicked".to_owned()))
                .and_then(|r| r);
            if first_err.is_ok() {
                first_err = r;
            }
        }
        first_err
    }
}

impl Drop for AgentHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

struct Inputs {
    teleop: Subscriber<TeleopCommand>,
    estop: Subscriber<EStop>,
    mode: Subscriber<ModeRequest>,
}

/// Start the agent on `link` with `hw`.
pub async fn start(cfg: AgentConfig, link: &Link, hw: Hardware) -> Result<AgentHandle, AgentError> {
    let keys = RobotKeys::new(&cfg.robot)?;
    if !(cfg.state_hz > 0.0 && cfg.camera_hz > 0.0 && cfg.camera_hz <= cfg.state_hz) {
        return Err(AgentError::Config(format!(
            "rates must satisfy 0 < camera_hz ({}) <= state_hz ({})",
            cfg.camera_hz, cfg.state_hz
        )));
    }
    let codec = JpegCodec::new(cfg.jpeg_quality)
        .map_err(|e| AgentError::Config(format!("jpeg quality: {e}")))?;
    let inputs = Inputs {
        // Commands: a short FIFO (the newest matter; a backlog is stale).
        teleop: link.subscribe(&keys.command(), Delivery::Fifo(64)).await?,
        estop: link.subscribe(&keys.estop(), Delivery::Fifo(64)).await?,
        mode: link.subscribe(&keys.mode(), Delivery::Fifo(16)).await?,
    };
    let state_pub: Publisher<RobotState> = link.publisher(&keys.state()).await?;
    let frame_pub: Publisher<StereoFrame> = link.publisher(&keys.stereo()).await?;
    let token = link.liveliness_token(&keys.alive()).await?;

    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(AgentStats::default());
    let (trigger_tx, trigger_rx) = flume::bounded::<u64>(1);
    let (done_tx, done_rx) = flume::bounded::<()>(1);

    let Hardware {
        arm,
        gripper,
        neck,
        clock,
        camera,
        tool_pose,
    } = hw;

    let cam_stop = stop.clone();
    let cam_stats = stats.clone();
    let camera_thread = std::thread::Builder::new()
        .name("kubi-camera".to_owned())
        .spawn(move || {
            camera_loop(
                camera, codec, frame_pub, trigger_rx, done_tx, cam_stop, cam_stats,
            )
        })
        .map_err(|e| AgentError::Config(format!("spawning the camera thread: {e}")))?;

    let ctl_stop = stop.clone();
    let ctl_stats = stats.clone();
    let control_thread = std::thread::Builder::new()
        .name("kubi-control".to_owned())
        .spawn(move || {
            let mut ctl = Control {
                cfg,
                arm,
                gripper,
                neck,
                clock,
                tool_pose,
                inputs,
                state_pub,
                trigger_tx,
                done_rx,
                stop: ctl_stop,
                stats: ctl_stats,
            };
            let r = ctl.run();
            // The camera ends with the loop.
            ctl.stop.store(true, Ordering::SeqCst);
            r
        })
        .map_err(|e| AgentError::Config(format!("spawning the control thread: {e}")))?;

    Ok(AgentHandle {
        stop,
        threads: vec![control_thread, camera_thread],
        stats,
        _token: token,
    })
}

struct Control {
    cfg: AgentConfig,
    arm: Box<dyn Arm>,
    gripper: Box<dyn Gripper>,
    neck: Box<dyn Neck>,
    clock: Box<dyn Clock>,
    tool_pose: ToolPose,
    inputs: Inputs,
    state_pub: Publisher<RobotState>,
    trigger_tx: flume::Sender<u64>,
    done_rx: flume::Receiver<()>,
    stop: Arc<AtomicBool>,
    stats: Arc<AgentStats>,
}

impl Control {
    fn run(&mut self) -> Result<(), AgentError> {
        let dt_ns = (1e9 / self.cfg.state_hz).round() as u64;
        let frame_ns = (1e9 / self.cfg.camera_hz).round() as u64;
        let reading = self.arm.read()?;
        let start = Setpoints {
            arm: reading.q,
            gripper: self.gripper.read()?,
            neck: self.neck.read()?,
        };
        let tool = self.tool_pose.clone();
        let mut safety = Safety::new(
            self.cfg.safety,
            Box::new(move |q: &[f64; 6]| tool(q).translation.vector),
            start,
        );
        let t0 = self.clock.now_ns();
        let mut next_frame = t0;
        let mut step: u64 = 0;
        let wall_start = std::time::Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            if self.cfg.max_ticks.is_some_and(|m| step >= m) {
                break;
            }
            let now = self.clock.now_ns();
            self.apply_inputs(&mut safety, now);
            let sp = safety.tick(now);
            let mut hw_fault = false;
            if let Err(e) = self.write(&sp) {
                hw_fault = true;
                self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "hardware write failed");
            }
            match self.read_state(&safety, step) {
                Ok(mut state) => {
                    if hw_fault {
                        state.faults |= faults::HARDWARE;
                    }
                    if self.state_pub.put_stamped_blocking(&state, now).is_ok() {
                        self.stats.states_published.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(e) => {
                    self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(error = %e, "hardware read failed");
                }
            }
            if now >= next_frame {
                next_frame += frame_ns;
                self.trigger_camera(now);
            }
            step += 1;
            self.stats.ticks.fetch_add(1, Ordering::Relaxed);
            self.clock.advance(dt_ns)?;
            if self.cfg.time == TimeMode::Paced {
                // Hold the period against the wall clock (the sim clock only steps physics).
                let due = wall_start + Duration::from_nanos(step * dt_ns);
                let now_wall = std::time::Instant::now();
                if due > now_wall {
                    std::thread::sleep(due - now_wall);
                } else if now_wall - due > Duration::from_nanos(dt_ns) {
                    self.stats.overruns.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        Ok(())
    }

    fn trigger_camera(&mut self, now: u64) {
        match self.cfg.time {
            TimeMode::Lockstep => {
                if self.trigger_tx.send(now).is_ok() {
                    // Wait for the exposure (not the encode): deterministic frames.
                    let _ = self.done_rx.recv();
                }
            }
            TimeMode::Paced => {
                // A camera still busy with the last frame skips this one.
                let _ = self.trigger_tx.try_send(now);
            }
        }
    }

    fn apply_inputs(&mut self, safety: &mut Safety, now: u64) {
        for e in self.inputs.estop.drain() {
            tracing::warn!(issuer = %e.msg.issuer, reason = %e.msg.reason, action = ?e.msg.action, "e-stop");
            safety.estop(&e.msg);
        }
        for m in self.inputs.mode.drain() {
            if !safety.set_mode(m.msg.mode, now) {
                tracing::warn!(mode = ?m.msg.mode, "mode change refused: e-stop latched");
            }
        }
        for c in self.inputs.teleop.drain() {
            let cmd = Command {
                arm_joints: c.msg.arm_joints,
                gripper: c.msg.gripper,
                neck: c.msg.neck,
            };
            safety.command(kubi_protocol::messages::Mode::Teleop, &cmd, now);
        }
        // Payloads on the command keys that failed to decode (counted by the link) are
        // reported through the safety counters too.
        let malformed = self.inputs.teleop.stats().drops.total()
            + self.inputs.estop.stats().drops.total()
            + self.inputs.mode.stats().drops.total();
        safety.set_malformed_total(malformed);
    }

    fn write(&mut self, sp: &Setpoints) -> Result<(), HwError> {
        self.arm.set_target(&sp.arm)?;
        self.gripper.set_target(sp.gripper)?;
        self.neck.set_target(sp.neck)
    }

    fn read_state(&mut self, safety: &Safety, step: u64) -> Result<RobotState, HwError> {
        let arm = self.arm.read()?;
        let gripper = self.gripper.read()?;
        let neck = self.neck.read()?;
        let pose = (self.tool_pose)(&arm.q);
        Ok(RobotState {
            step,
            joints: arm.q,
            joint_velocities: arm.qd,
            ee_pose: Pose10::from_isometry(&pose, gripper).to_array(),
            gripper: gripper.clamp(0.0, 1.0),
            neck,
            mode: safety.mode(),
            faults: safety.faults(),
            safety: safety.counters(),
        })
    }
}

fn camera_loop(
    factory: CameraFactory,
    codec: JpegCodec,
    publisher: Publisher<StereoFrame>,
    triggers: flume::Receiver<u64>,
    done: flume::Sender<()>,
    stop: Arc<AtomicBool>,
    stats: Arc<AgentStats>,
) -> Result<(), AgentError> {
    let mut camera = factory()?;
    while !stop.load(Ordering::Relaxed) {
        let Ok(_stamp) = triggers.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        let shot = camera.capture();
        let _ = done.try_send(());
        match shot.and_then(|img| encode_frame(&codec, &img).map(|f| (f, img.stamp_ns))) {
            Ok((frame, stamp)) => {
                if publisher.put_stamped_blocking(&frame, stamp).is_ok() {
                    stats.frames_published.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(e) => {
                stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "camera capture failed");
            }
        }
    }
    Ok(())
}

/// JPEG-encode a stereo exposure into the wire message.
pub fn encode_frame(codec: &JpegCodec, img: &StereoImage) -> Result<StereoFrame, HwError> {
    let (w, h) = (img.left.width, img.left.height);
    if (img.right.width, img.right.height) != (w, h) {
        return Err(HwError::new("camera", "left and right eye sizes differ"));
    }
    let (left_jpeg, right_jpeg) = codec
        .encode_stereo(&img.left.data, &img.right.data, w, h)
        .map_err(|e| HwError::new("camera", format!("jpeg: {e}")))?;
    Ok(StereoFrame {
        width: w,
        height: h,
        intrinsics: img.intrinsics,
        baseline_m: img.baseline_m,
        neck: img.neck,
        left_jpeg,
        right_jpeg,
    })
}
