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
//! - **policy** (only with [`AgentConfig::policy`]): in [`Mode::Policy`] the control loop asks
//!   the [`ChunkExecutor`] at each camera frame whether to send that frame as an observation
//!   (ask-ahead: before the chunks in hand run out, with up to three queries in flight when the
//!   latency is transport); the camera thread hands the frame, with the state at its trigger,
//!   to this thread as an [`Observation`], which queries `kubi/policy/<name>` (each query its
//!   own task) and passes each reply or failure to the control loop, which never waits for it —
//!   except in the deterministic evaluation ([`PolicyClient::wait_for_replies`] in lockstep
//!   time), where the loop waits for the reply to each observation it sent before its next
//!   tick. In real time it also watches the server's liveliness token. The loop files replies
//!   in the executor (after [`PolicyClient::reply_delay_steps`] frames when latency is
//!   injected) and, at each camera frame (the 30 Hz policy step), sends the ensembled targets
//!   through [`Safety`] as teleop commands are. Nothing covering the step → a decelerating
//!   hold; the server gone → the chunks are dropped and the robot holds, fault bit
//!   `POLICY_STALLED`.
//!
//! The agent holds the liveliness token `kubi/<robot>/alive` while it runs.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use kubi_link::{Delivery, Link, LinkError, Publisher, Subscriber};
use kubi_protocol::jpeg::JpegCodec;
use kubi_protocol::keys::{PolicyKeys, RobotKeys};
use kubi_protocol::messages::{
    EStop, Mode, ModeRequest, NeckPose, Observation, PolicyOutput, RobotState, StereoFrame,
    TeleopCommand, faults,
};
use kubi_protocol::rotation::Pose10;
use nalgebra::Isometry3;

use crate::executor::smoothness::{Smoothness, SmoothnessMeter};
use crate::executor::{
    ChunkExecutor, ExecutorConfig, Filed, HoldReason, MAX_IN_FLIGHT, StepAction,
};
use crate::hardware::{Arm, Clock, Gripper, HwError, Neck, StereoCamera, StereoImage};
use crate::safety::{Command, Safety, SafetyConfig, Setpoints};
use kubi_robot_model::kinematics::IkError;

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
    #[error("JPEG quality: {0}")]
    Jpeg(#[source] kubi_protocol::jpeg::JpegError),
    #[error("policy mode needs a tokio runtime: {0}")]
    NoRuntime(#[source] tokio::runtime::TryCurrentError),
    #[error("spawning the {thread} thread: {source}")]
    Spawn {
        thread: &'static str,
        #[source]
        source: std::io::Error,
    },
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
    /// The served policy that drives the robot in [`Mode::Policy`]; `None`: policy mode holds.
    pub policy: Option<PolicyClient>,
    /// Paced time: run the control thread under `SCHED_FIFO` at this priority (1–99) where
    /// the OS allows it (a warning where it does not); `None`: normal priority.
    pub realtime_priority: Option<u8>,
    /// Paced time: the part of each control period spun rather than slept
    /// ([`crate::pacing::Pacer`]); 0: sleep the whole wait.
    pub control_spin: Duration,
    /// Lockstep time only (`start` refuses it in paced time): run in step with an operator on
    /// the same virtual clock (lockstep collection, `kubi collect`): before the loop moves into the tick at sim time `s`, it
    /// waits until an operator message on the command lane (a [`TeleopCommand`] or a
    /// [`ModeRequest`]) stamped `≥ s` has arrived, and it applies each such message at the first
    /// tick at or after its stamp. The value is the longest wall-clock wait: an operator that
    /// sends nothing for that long is taken for gone, the loop stops waiting for the rest of
    /// the run and the safety layer's watchdog holds the robot (never a hang). A message
    /// stamped more than a second ahead of the sim clock is dropped and counted. `None`:
    /// commands are applied as they arrive (every other use). See
    /// `docs/design/lockstep-collection.md`.
    pub teleop_lockstep: Option<Duration>,
}

/// Which policy server the agent asks in policy mode, and how.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyClient {
    /// The policy's name (`kubi/policy/<name>`).
    pub name: String,
    /// Switch to policy mode at start (`kubi run`), rather than on a `ModeRequest`.
    pub start_in_policy: bool,
    /// Longest wait for one reply.
    pub query_timeout: Duration,
    /// Lockstep time only: the control loop waits for the reply to each observation before
    /// its next tick, and every observation is sent (none is replaced by a newer one): the
    /// same seeds and the same models give the same run, bit for bit (the deterministic
    /// evaluation). A query that fails or times out lets the loop go on without that reply.
    pub wait_for_replies: bool,
    /// **Latency injection, for tests, benches and evaluation only**: a reply is filed only
    /// this many policy steps (camera frames) after its observation, as if it had been that
    /// long on the way. 0: filed at once (the real behaviour).
    pub reply_delay_steps: u32,
    /// Most arm chunks the temporal ensemble averages per step
    /// ([`crate::executor::ARM_WINDOW`], 50, by default; the paper's 10 is available).
    pub arm_window: usize,
    /// How overlapping chunks combine: the paper's ensemble (default) or LeRobot's merge
    /// (issue #13's comparison).
    pub blend: crate::executor::ensemble::Blend,
}

impl PolicyClient {
    pub fn new(name: &str) -> Self {
        PolicyClient {
            name: name.to_owned(),
            start_in_policy: false,
            query_timeout: Duration::from_secs(2),
            wait_for_replies: false,
            reply_delay_steps: 0,
            arm_window: crate::executor::ARM_WINDOW,
            blend: crate::executor::ensemble::Blend::Ensemble,
        }
    }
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
            policy: None,
            realtime_priority: None,
            control_spin: Duration::ZERO,
            teleop_lockstep: None,
        }
    }
}

/// World pose of the tool point for joint angles `q` (kinematics of this arm and its mount).
pub type ToolPose = Arc<dyn Fn(&[f64; 6]) -> Isometry3<f64> + Send + Sync>;

/// Joints nearest `current` that put the tool point at a world pose (the arm's IK, e.g.
/// `Ur5::ik_world`): the policy executor's arm chunk goes through it.
pub type InverseKinematics =
    Arc<dyn Fn(&Isometry3<f64>, &[f64; 6]) -> Result<[f64; 6], IkError> + Send + Sync>;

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
    /// The arm's body points at given joints (`Ur5::body_points_world`), for the safety
    /// layer's workspace and keep-out checks.
    pub body_points: BodyPointsArc,
    pub ik: InverseKinematics,
}

/// Forward kinematics of the arm's body points, shared ([`crate::safety::BodyPoints`]).
pub type BodyPointsArc = Arc<dyn Fn(&[f64; 6]) -> crate::safety::BodyPoints + Send + Sync>;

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
    /// Policy mode: queries sent, replies received, queries that failed (no server, error
    /// reply, timeout).
    pub policy_queries: AtomicU64,
    pub policy_replies: AtomicU64,
    pub policy_errors: AtomicU64,
    /// Policy steps that commanded something, that no chunk covered, whose arm pose the IK
    /// could not reach (or was degenerate), and times the server was taken for gone (hold).
    pub policy_steps: AtomicU64,
    pub policy_uncovered: AtomicU64,
    pub policy_ik_failures: AtomicU64,
    pub policy_stalls: AtomicU64,
    /// Of the uncovered steps, those before the first reply (waiting at rest); gaps (the
    /// covered horizon ran out after replies had come: each a decelerating hold).
    pub policy_waiting: AtomicU64,
    pub policy_gaps: AtomicU64,
    /// Policy steps whose neck target was the newest neck chunk's endpoint (the latency was
    /// longer than the neck chunk).
    pub policy_neck_endpoint: AtomicU64,
    /// Replies not filed: duplicates, unsolicited (never asked or given up), and wholly past.
    pub policy_replies_dropped: AtomicU64,
    /// Lockstep teleoperation ([`AgentConfig::teleop_lockstep`]): waits for the operator that
    /// timed out (at most one: the loop then stops waiting), and operator messages dropped
    /// for a stamp more than a second ahead of the sim clock (an operator on another clock).
    pub teleop_wait_timeouts: AtomicU64,
    pub teleop_far_ahead: AtomicU64,
    /// Why the last failed policy query failed (for operators' logs).
    pub policy_last_error: std::sync::Mutex<String>,
    /// Policy mode's target steps and setpoint jerk (issue #13), stored when the control loop
    /// ends (the loop's own meter takes no lock).
    pub smoothness: std::sync::Mutex<Smoothness>,
}

/// The counters of [`AgentStats`] read at one moment, as plain numbers (for reports; `kubi
/// eval` writes them into each trial's line, and a counter added later reads as 0 from older
/// files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct AgentCounters {
    pub ticks: u64,
    pub states_published: u64,
    pub frames_published: u64,
    pub camera_errors: u64,
    pub hardware_errors: u64,
    pub overruns: u64,
    pub policy_queries: u64,
    pub policy_replies: u64,
    pub policy_errors: u64,
    pub policy_steps: u64,
    pub policy_uncovered: u64,
    pub policy_ik_failures: u64,
    pub policy_stalls: u64,
    pub policy_waiting: u64,
    pub policy_gaps: u64,
    pub policy_neck_endpoint: u64,
    pub policy_replies_dropped: u64,
    pub teleop_wait_timeouts: u64,
    pub teleop_far_ahead: u64,
}

impl AgentStats {
    /// Every counter, read now.
    pub fn snapshot(&self) -> AgentCounters {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        AgentCounters {
            ticks: get(&self.ticks),
            states_published: get(&self.states_published),
            frames_published: get(&self.frames_published),
            camera_errors: get(&self.camera_errors),
            hardware_errors: get(&self.hardware_errors),
            overruns: get(&self.overruns),
            policy_queries: get(&self.policy_queries),
            policy_replies: get(&self.policy_replies),
            policy_errors: get(&self.policy_errors),
            policy_steps: get(&self.policy_steps),
            policy_uncovered: get(&self.policy_uncovered),
            policy_ik_failures: get(&self.policy_ik_failures),
            policy_stalls: get(&self.policy_stalls),
            policy_waiting: get(&self.policy_waiting),
            policy_gaps: get(&self.policy_gaps),
            policy_neck_endpoint: get(&self.policy_neck_endpoint),
            policy_replies_dropped: get(&self.policy_replies_dropped),
            teleop_wait_timeouts: get(&self.teleop_wait_timeouts),
            teleop_far_ahead: get(&self.teleop_far_ahead),
        }
    }

    /// The smoothness of policy mode's motion so far ([`SmoothnessMeter`]).
    pub fn smoothness(&self) -> Smoothness {
        self.smoothness.lock().map(|s| *s).unwrap_or_default()
    }

    /// Why the last failed policy query failed, if any query has failed.
    pub fn last_policy_error(&self) -> Option<String> {
        if self.policy_errors.load(Ordering::Relaxed) == 0 {
            return None;
        }
        self.policy_last_error.lock().ok().map(|e| e.clone())
    }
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

    /// Whether the agent has ended (max_ticks reached, or a fatal error): the control loop and
    /// the threads it stops at its end (the camera publishes the last frame it exposed before it
    /// ends), so counters read after this are final.
    pub fn finished(&self) -> bool {
        self.threads.iter().all(|t| t.is_finished())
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

/// A camera trigger; in policy mode it carries the policy step and the state at the trigger.
struct Trigger {
    obs: Option<(u64, RobotState)>,
}

struct PolicyReply {
    out: PolicyOutput,
    obs_neck: NeckPose,
}

/// What the policy side tells the control loop.
enum PolicyEvent {
    Reply(PolicyReply),
    /// The query for this step failed (no server, an error reply, a timeout).
    Failed(u64),
    /// The observation of this step was never sent (the camera failed the frame).
    Withdrawn(u64),
}

struct Inputs {
    teleop: Subscriber<TeleopCommand>,
    estop: Subscriber<EStop>,
    mode: Subscriber<ModeRequest>,
}

/// Lockstep teleoperation's state ([`AgentConfig::teleop_lockstep`]): the operator's clock
/// (the newest stamp on the command lane) and the messages not yet due.
#[derive(Debug, Default)]
struct TeleopLockstep {
    operator_ns: Option<u64>,
    /// Received, stamped after the tick they arrived at: applied at their time, in order.
    modes: std::collections::VecDeque<(u64, ModeRequest)>,
    commands: std::collections::VecDeque<(u64, TeleopCommand)>,
    /// The operator was taken for gone (a wait timed out): no more waiting.
    gone: bool,
}

/// The messages of `q` stamped at or before `now`, taken off it in order.
fn due<M>(q: &mut std::collections::VecDeque<(u64, M)>, now: u64) -> Vec<M> {
    let n = q.iter().take_while(|(t, _)| *t <= now).count();
    q.drain(..n).map(|(_, m)| m).collect()
}

/// How far ahead of the sim clock a lockstep operator's stamp may be before it is reported as
/// an operator on another clock.
const TELEOP_FAR_AHEAD_NS: u64 = 1_000_000_000;

/// Start the agent on `link` with `hw`.
pub async fn start(cfg: AgentConfig, link: &Link, hw: Hardware) -> Result<AgentHandle, AgentError> {
    let keys = RobotKeys::new(&cfg.robot)?;
    if !(cfg.state_hz > 0.0 && cfg.camera_hz > 0.0 && cfg.camera_hz <= cfg.state_hz) {
        return Err(AgentError::Config(format!(
            "rates must satisfy 0 < camera_hz ({}) <= state_hz ({})",
            cfg.camera_hz, cfg.state_hz
        )));
    }
    if cfg.teleop_lockstep.is_some() && cfg.time != TimeMode::Lockstep {
        return Err(AgentError::Config(
            "teleop_lockstep needs lockstep time: in paced time commands are applied as they \
             arrive"
                .to_owned(),
        ));
    }
    let codec = JpegCodec::new(cfg.jpeg_quality).map_err(AgentError::Jpeg)?;
    let inputs = Inputs {
        // Commands: a short FIFO (the newest matter; a backlog is stale).
        teleop: link.subscribe(&keys.command(), Delivery::Fifo(64)).await?,
        estop: link.subscribe(&keys.estop(), Delivery::Fifo(64)).await?,
        mode: link.subscribe(&keys.mode(), Delivery::Fifo(16)).await?,
    };
    // In lockstep teleoperation a lost state or frame would make the run differ from its
    // seed's (and stall the operator that waits for it): they wait out congestion instead.
    let lossless = cfg.teleop_lockstep.is_some();
    let state_pub: Publisher<RobotState> =
        link.publisher_lossless_if(&keys.state(), lossless).await?;
    let frame_pub: Publisher<StereoFrame> =
        link.publisher_lossless_if(&keys.stereo(), lossless).await?;
    let token = link.liveliness_token(&keys.alive()).await?;

    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(AgentStats::default());
    let (trigger_tx, trigger_rx) = flume::bounded::<Trigger>(1);
    let (done_tx, done_rx) = flume::bounded::<()>(1);

    let Hardware {
        arm,
        gripper,
        neck,
        clock,
        camera,
        tool_pose,
        body_points,
        ik,
    } = hw;

    // The policy client thread (only when a policy is configured).
    let (event_tx, event_rx) = flume::bounded::<PolicyEvent>(64);
    // Every finished query (answered or not) by its step: what a lockstep loop waits on
    // (bounded: in paced time nobody reads it and the newest are dropped).
    let (answered_tx, answered_rx) = flume::bounded::<u64>(64);
    // At most the executor's queries in flight, and one more waiting.
    let (obs_tx, obs_rx) = flume::bounded::<Observation>(MAX_IN_FLIGHT + 1);
    let server_alive = Arc::new(AtomicBool::new(true));
    let mut policy_thread = None;
    if let Some(p) = &cfg.policy {
        let keys = PolicyKeys::new(&p.name)?;
        let rt = tokio::runtime::Handle::try_current().map_err(AgentError::NoRuntime)?;
        let (link, stop, stats) = (link.clone(), stop.clone(), stats.clone());
        let watch = (cfg.time == TimeMode::Paced).then(|| (keys.alive(), server_alive.clone()));
        let timeout = p.query_timeout;
        let out = PolicyOut {
            events: event_tx.clone(),
            answered: answered_tx.clone(),
        };
        policy_thread = Some(
            std::thread::Builder::new()
                .name("kubi-policy".to_owned())
                .spawn(move || {
                    rt.block_on(policy_loop(
                        link,
                        keys.query(),
                        timeout,
                        obs_rx,
                        out,
                        watch,
                        stop,
                        stats,
                    ));
                    Ok(())
                })
                .map_err(|source| AgentError::Spawn {
                    thread: "policy",
                    source,
                })?,
        );
    }
    let cam_policy = cfg.policy.is_some().then(|| CameraPolicy {
        observations: obs_tx,
        events: PolicyOut {
            events: event_tx,
            answered: answered_tx,
        },
    });

    let cam_stop = stop.clone();
    let cam_stats = stats.clone();
    let camera_thread = std::thread::Builder::new()
        .name("kubi-camera".to_owned())
        .spawn(move || {
            camera_loop(
                camera, codec, frame_pub, trigger_rx, done_tx, cam_stop, cam_stats, cam_policy,
            )
        })
        .map_err(|source| AgentError::Spawn {
            thread: "camera",
            source,
        })?;

    let ctl_stop = stop.clone();
    let ctl_stats = stats.clone();
    let control_thread = std::thread::Builder::new()
        .name("kubi-control".to_owned())
        .spawn(move || {
            if let (TimeMode::Paced, Some(p)) = (cfg.time, cfg.realtime_priority) {
                match crate::pacing::promote_current_thread(p) {
                    Ok(()) => tracing::info!(priority = p, "control thread at SCHED_FIFO"),
                    Err(e) => tracing::warn!("{e}"),
                }
            }
            let mut ctl = Control {
                cfg,
                arm,
                gripper,
                neck,
                clock,
                tool_pose,
                body_points,
                ik,
                events: event_rx,
                answered: answered_rx,
                server_alive,
                delayed: std::collections::VecDeque::new(),
                inputs,
                state_pub,
                trigger_tx,
                done_rx,
                stop: ctl_stop,
                stats: ctl_stats,
                smooth: SmoothnessMeter::new(),
                filed_since_step: false,
                hw_faulted: false,
                lockstep_teleop: TeleopLockstep::default(),
            };
            let r = ctl.run();
            if let Ok(mut s) = ctl.stats.smoothness.lock() {
                *s = ctl.smooth.result();
            }
            // The camera ends with the loop.
            ctl.stop.store(true, Ordering::SeqCst);
            r
        })
        .map_err(|source| AgentError::Spawn {
            thread: "control",
            source,
        })?;

    let mut threads = vec![control_thread, camera_thread];
    threads.extend(policy_thread);
    Ok(AgentHandle {
        stop,
        threads,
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
    body_points: BodyPointsArc,
    ik: InverseKinematics,
    events: flume::Receiver<PolicyEvent>,
    /// Steps whose query finished (answered or failed), for [`PolicyClient::wait_for_replies`].
    answered: flume::Receiver<u64>,
    /// The server's liveliness token, as the policy thread sees it (real time only).
    server_alive: Arc<AtomicBool>,
    /// Replies received but not yet due ([`PolicyClient::reply_delay_steps`]).
    delayed: std::collections::VecDeque<PolicyReply>,
    inputs: Inputs,
    state_pub: Publisher<RobotState>,
    trigger_tx: flume::Sender<Trigger>,
    done_rx: flume::Receiver<()>,
    stop: Arc<AtomicBool>,
    stats: Arc<AgentStats>,
    /// Policy mode's target steps and setpoint jerk, stored in [`AgentStats`] at the end.
    smooth: SmoothnessMeter,
    /// A reply was filed since the last policy step: the next one is a switch.
    filed_since_step: bool,
    /// A hardware read or write failed since the last reset: the next reset recovers it.
    hw_faulted: bool,
    /// Lockstep teleoperation ([`AgentConfig::teleop_lockstep`]).
    lockstep_teleop: TeleopLockstep,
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
        let body = self.body_points.clone();
        let mut safety = Safety::new(self.cfg.safety, Box::new(move |q| body(q)), start);
        let t0 = self.clock.now_ns();
        let mut next_frame = t0;
        let mut step: u64 = 0;
        // Policy steps are camera frames: frame `p` is observation `p`.
        let mut frame_index: u64 = 0;
        let mut executor = ChunkExecutor::new(self.executor_config(), t0);
        let mut server_alive = true;
        let mut prev_mode = safety.mode();
        if self.cfg.policy.as_ref().is_some_and(|p| p.start_in_policy) {
            safety.set_mode(Mode::Policy, t0);
        }
        let pacer = crate::pacing::Pacer::new(Duration::from_nanos(dt_ns), self.cfg.control_spin);
        self.wait_for_operator(t0);
        while !self.stop.load(Ordering::Relaxed) {
            if self.cfg.max_ticks.is_some_and(|m| step >= m) {
                break;
            }
            let now = self.clock.now_ns();
            self.apply_inputs(&mut safety, now);
            let mode = safety.mode();
            let frame_due = now >= next_frame;
            let alive = self.server_alive.load(Ordering::Relaxed);
            if alive != server_alive {
                server_alive = alive;
                executor.set_server_alive(alive);
            }
            if mode == Mode::Policy {
                if prev_mode != Mode::Policy {
                    executor.reset(now);
                    self.events.drain().for_each(drop);
                    self.delayed.clear();
                    self.smooth.reset_motion();
                    self.filed_since_step = false;
                }
                self.policy_tick(&mut safety, &mut executor, frame_index, frame_due, now);
            } else {
                self.events.drain().for_each(drop);
                self.delayed.clear();
            }
            prev_mode = mode;
            let sp = safety.tick(now);
            if mode == Mode::Policy {
                self.smooth.on_tick(&sp.arm, &sp.neck, dt_ns as f64 * 1e-9);
            }
            let mut hw_fault = false;
            if let Err(e) = self.write(&sp) {
                hw_fault = true;
                self.hw_faulted = true;
                self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "hardware write failed");
            }
            let mut last_state = None;
            match self.read_state(&safety, step) {
                Ok(mut state) => {
                    if hw_fault {
                        state.faults |= faults::HARDWARE;
                    }
                    if mode == Mode::Policy && executor.stalled() {
                        state.faults |= faults::POLICY_STALLED;
                    }
                    if self.state_pub.put_stamped_blocking(&state, now).is_ok() {
                        self.stats.states_published.fetch_add(1, Ordering::Relaxed);
                    }
                    last_state = Some(state);
                }
                Err(e) => {
                    self.hw_faulted = true;
                    self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(error = %e, "hardware read failed");
                }
            }
            if frame_due {
                next_frame += frame_ns;
                let obs = (mode == Mode::Policy
                    && self.cfg.policy.is_some()
                    && executor.want_query(frame_index))
                .then_some(last_state)
                .flatten()
                .map(|s| (frame_index, s));
                let asked = obs.is_some();
                if asked {
                    executor.sent(frame_index, now);
                }
                if !self.trigger_camera(Trigger { obs }) && asked {
                    // The camera was still busy: that observation never goes out.
                    executor.withdraw(frame_index);
                } else if asked {
                    self.wait_for_reply(frame_index);
                }
                frame_index += 1;
            }
            step += 1;
            self.stats.ticks.fetch_add(1, Ordering::Relaxed);
            // Lockstep teleoperation: the world stays as this tick left it (what the operator
            // is shown) until the operator's commands for the next tick are in.
            if self.cfg.max_ticks.is_none_or(|m| step < m) {
                self.wait_for_operator(now + dt_ns);
            }
            self.clock.advance(dt_ns)?;
            if self.cfg.time == TimeMode::Paced && pacer.wait(step).overrun {
                // The period held against the wall clock (the sim clock only steps physics).
                self.stats.overruns.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }

    /// The executor's settings from the policy client's and the time mode: in lockstep time
    /// the round trip is known to be the injected delay plus one step (the server's compute
    /// takes no simulated time), so the first replies are asked for as the measured ones are.
    fn executor_config(&self) -> ExecutorConfig {
        let lockstep = self.cfg.time == TimeMode::Lockstep;
        let p = self.cfg.policy.as_ref();
        let defaults = ExecutorConfig::default();
        ExecutorConfig {
            arm_window: p.map_or(crate::executor::ARM_WINDOW, |p| p.arm_window),
            blend: p.map_or(defaults.blend, |p| p.blend),
            ask: crate::executor::AskAhead {
                max_in_flight: MAX_IN_FLIGHT,
                use_server_share: !lockstep,
                initial_rtt_steps: if lockstep {
                    p.map_or(0, |p| u64::from(p.reply_delay_steps)) + 1
                } else {
                    defaults.ask.initial_rtt_steps
                },
                ..defaults.ask
            },
            stall: crate::executor::StallRules {
                // A model's first run may take up to the query timeout.
                first_reply_ns: p.map_or(defaults.stall.first_reply_ns, |p| {
                    (p.query_timeout.as_nanos() as u64).max(defaults.stall.first_reply_ns)
                }),
                ..defaults.stall
            },
            ..defaults
        }
    }

    /// Lockstep with [`PolicyClient::wait_for_replies`]: block until the query for observation
    /// `step` has finished (the reply is then in `replies`), so that the next tick sees it
    /// whatever the machine's speed. Paced time never waits.
    fn wait_for_reply(&mut self, step: u64) {
        let Some(p) = &self.cfg.policy else { return };
        if !(p.wait_for_replies && self.cfg.time == TimeMode::Lockstep) {
            return;
        }
        // The query's own timeout plus the camera's encode; a camera that failed to produce
        // the observation ends the wait here too.
        let deadline = std::time::Instant::now() + p.query_timeout + Duration::from_secs(1);
        while !self.stop.load(Ordering::Relaxed) {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self
                .answered
                .recv_timeout(left.min(Duration::from_millis(50)))
            {
                Ok(s) if s >= step => return,
                Ok(_) => {}
                Err(flume::RecvTimeoutError::Timeout) if left.is_zero() => {
                    tracing::warn!(step, "lockstep: no answer to the observation in time");
                    return;
                }
                Err(flume::RecvTimeoutError::Timeout) => {}
                Err(flume::RecvTimeoutError::Disconnected) => return,
            }
        }
    }

    /// Policy mode, every tick: file the replies that are due and watch for a stall; at a
    /// camera frame (`frame_due`), command the ensembled targets for policy step `frame`.
    /// A reply to observation `s` is due once `frame > s + reply_delay_steps`.
    fn policy_tick(
        &mut self,
        safety: &mut Safety,
        executor: &mut ChunkExecutor,
        frame: u64,
        frame_due: bool,
        now: u64,
    ) {
        let delay = self
            .cfg
            .policy
            .as_ref()
            .map_or(0, |p| u64::from(p.reply_delay_steps));
        for e in self.events.drain() {
            match e {
                PolicyEvent::Reply(r) => self.delayed.push_back(r),
                PolicyEvent::Failed(step) => executor.failed(step),
                PolicyEvent::Withdrawn(step) => executor.withdraw(step),
            }
        }
        let before = executor.stats();
        while let Some(i) = self
            .delayed
            .iter()
            .position(|r| frame > r.out.step.saturating_add(delay))
        {
            if let Some(r) = self.delayed.remove(i)
                && executor.insert(&r.out, r.obs_neck, frame, now) == Filed::Filed
            {
                self.filed_since_step = true;
            }
        }
        let action = match frame_due.then_some(frame) {
            Some(p) => {
                let ik = self.ik.clone();
                let q = safety.setpoints().arm;
                Some(executor.step(p, now, &q, &|pose, cur| ik(pose, cur)))
            }
            None if executor.check_stall(now) => Some(StepAction::Hold(HoldReason::Stalled)),
            None => None,
        };
        if let Some(StepAction::Act { arm, neck }) = &action {
            let switched = std::mem::take(&mut self.filed_since_step);
            self.smooth
                .on_step(arm.as_ref().map(|(q, _)| q), neck.as_ref(), switched);
        }
        match action {
            None => {}
            Some(StepAction::Hold(HoldReason::Waiting)) => safety.keep_still(now),
            Some(StepAction::Hold(_)) => safety.hold(),
            Some(StepAction::Act { arm, neck }) => {
                // Neck and arm separately: an unreachable arm target must not stop the neck.
                if let Some(n) = neck {
                    let cmd = Command {
                        neck: Some(n),
                        ..Command::default()
                    };
                    safety.command(Mode::Policy, &cmd, now);
                }
                if let Some((q, g)) = arm {
                    let cmd = Command {
                        arm_joints: Some(q),
                        gripper: Some(g),
                        neck: None,
                    };
                    safety.command(Mode::Policy, &cmd, now);
                }
            }
        }
        let after = executor.stats();
        if after == before {
            return;
        }
        let s = &self.stats;
        let add = |c: &AtomicU64, a: u64, b: u64| {
            c.fetch_add(a - b, Ordering::Relaxed);
        };
        add(&s.policy_steps, after.steps, before.steps);
        add(&s.policy_uncovered, after.uncovered, before.uncovered);
        add(
            &s.policy_ik_failures,
            after.ik_failures + after.bad_rotation,
            before.ik_failures + before.bad_rotation,
        );
        add(&s.policy_stalls, after.stalls, before.stalls);
        add(&s.policy_waiting, after.waiting, before.waiting);
        add(&s.policy_gaps, after.gaps, before.gaps);
        add(
            &s.policy_neck_endpoint,
            after.neck_endpoint,
            before.neck_endpoint,
        );
        let dropped = |x: &crate::executor::ExecutorStats| {
            x.replies_duplicate + x.replies_unsolicited + x.replies_stale
        };
        add(&s.policy_replies_dropped, dropped(&after), dropped(&before));
    }

    /// Trigger an exposure; false when the camera did not take it.
    fn trigger_camera(&mut self, trigger: Trigger) -> bool {
        match self.cfg.time {
            TimeMode::Lockstep => {
                if self.trigger_tx.send(trigger).is_ok() {
                    // Wait for the exposure (not the encode): deterministic frames.
                    let _ = self.done_rx.recv();
                    true
                } else {
                    false
                }
            }
            TimeMode::Paced => {
                // A camera still busy with the last frame skips this one.
                self.trigger_tx.try_send(trigger).is_ok()
            }
        }
    }

    /// Lockstep teleoperation: move what has arrived on the command lane into the queues of
    /// messages not yet due, advancing the operator's clock. `now` is the sim time of the tick
    /// about to run.
    fn take_operator_messages(&mut self, now: u64) {
        for m in self.inputs.mode.drain() {
            if self.operator_stamp(m.header.stamp_ns, now) {
                self.lockstep_teleop
                    .modes
                    .push_back((m.header.stamp_ns, m.msg));
            }
        }
        for c in self.inputs.teleop.drain() {
            self.file_operator_command(c, now);
        }
    }

    fn file_operator_command(&mut self, c: kubi_link::Received<TeleopCommand>, now: u64) {
        if self.operator_stamp(c.header.stamp_ns, now) {
            self.lockstep_teleop
                .commands
                .push_back((c.header.stamp_ns, c.msg));
        }
    }

    /// Whether a lockstep operator's message stamped `stamp` is taken (and its stamp advances
    /// the operator's clock). One stamped more than [`TELEOP_FAR_AHEAD_NS`] after the tick at
    /// `now` comes from an operator on another clock: it is dropped and counted, and so it
    /// neither drives the robot nor lets the loop run on (the wait then times out and the
    /// watchdog holds).
    fn operator_stamp(&mut self, stamp: u64, now: u64) -> bool {
        if stamp > now.saturating_add(TELEOP_FAR_AHEAD_NS) {
            let n = self.stats.teleop_far_ahead.fetch_add(1, Ordering::Relaxed);
            if n == 0 {
                tracing::warn!(
                    ahead_s = (stamp - now) as f64 * 1e-9,
                    "lockstep teleoperation: an operator message stamped far ahead of the sim \
                     clock (an operator on another clock?) is dropped: the robot holds"
                );
            }
            return false;
        }
        let l = &mut self.lockstep_teleop;
        l.operator_ns = l.operator_ns.max(Some(stamp));
        true
    }

    /// Lockstep teleoperation ([`AgentConfig::teleop_lockstep`]): block until the operator's
    /// clock has reached `t` (a command-lane message stamped `≥ t`), the loop is stopped, or the
    /// operator is taken for gone. Does nothing in every other mode.
    fn wait_for_operator(&mut self, t: u64) {
        // `start` accepts `teleop_lockstep` in lockstep time only.
        let Some(patience) = self.cfg.teleop_lockstep else {
            return;
        };
        if self.lockstep_teleop.gone {
            return;
        }
        let deadline = std::time::Instant::now() + patience;
        loop {
            self.take_operator_messages(t);
            if self.lockstep_teleop.operator_ns.is_some_and(|op| op >= t) {
                return;
            }
            if self.stop.load(Ordering::Relaxed) {
                return;
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                self.stats
                    .teleop_wait_timeouts
                    .fetch_add(1, Ordering::Relaxed);
                self.lockstep_teleop.gone = true;
                tracing::warn!(
                    waited_s = patience.as_secs_f64(),
                    "lockstep teleoperation: no operator message for the next tick: the \
                     operator is taken for gone, the loop runs on and the watchdog holds"
                );
                return;
            }
            // The operator's beat is its teleop command; a mode request (the first message)
            // is picked up within 20 ms.
            if let Some(c) = self
                .inputs
                .teleop
                .recv_timeout(left.min(Duration::from_millis(20)))
            {
                self.file_operator_command(c, t);
            }
        }
    }

    fn apply_inputs(&mut self, safety: &mut Safety, now: u64) {
        for e in self.inputs.estop.drain() {
            tracing::warn!(issuer = %e.msg.issuer, reason = %e.msg.reason, action = ?e.msg.action, "e-stop");
            safety.estop(&e.msg);
            if e.msg.action == kubi_protocol::messages::EStopAction::Reset && self.hw_faulted {
                self.recover(safety);
            }
        }
        let (modes, commands) = if self.cfg.teleop_lockstep.is_some() {
            self.take_operator_messages(now);
            let l = &mut self.lockstep_teleop;
            (due(&mut l.modes, now), due(&mut l.commands, now))
        } else {
            (
                self.inputs
                    .mode
                    .drain()
                    .into_iter()
                    .map(|m| m.msg)
                    .collect(),
                self.inputs
                    .teleop
                    .drain()
                    .into_iter()
                    .map(|c| c.msg)
                    .collect(),
            )
        };
        for m in modes {
            if !safety.set_mode(m.mode, now) {
                tracing::warn!(mode = ?m.mode, "mode change refused: e-stop latched");
            }
        }
        for c in commands {
            let cmd = Command {
                arm_joints: c.arm_joints,
                gripper: c.gripper,
                neck: c.neck,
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

    /// The operator's explicit reset: the arm recovers from a cleared fault (a real UR
    /// restarts its program, holding), then the safety layer starts again from the readings,
    /// in Hold — never chasing a setpoint from before the fault.
    fn recover(&mut self, safety: &mut Safety) {
        if let Err(e) = self.arm.recover() {
            self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
            tracing::error!(error = %e, "the arm did not recover: it stays faulted");
            return;
        }
        match (self.arm.read(), self.gripper.read(), self.neck.read()) {
            (Ok(arm), Ok(gripper), Ok(neck)) => {
                safety.resync(Setpoints {
                    arm: arm.q,
                    gripper,
                    neck,
                });
                self.hw_faulted = false;
                tracing::info!("reset: holding where the robot is");
            }
            (a, g, n) => {
                self.stats.hardware_errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!(
                    arm = ?a.err(),
                    gripper = ?g.err(),
                    neck = ?n.err(),
                    "reset: a device did not answer"
                );
            }
        }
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

#[allow(clippy::too_many_arguments)]
fn camera_loop(
    factory: CameraFactory,
    codec: JpegCodec,
    publisher: Publisher<StereoFrame>,
    triggers: flume::Receiver<Trigger>,
    done: flume::Sender<()>,
    stop: Arc<AtomicBool>,
    stats: Arc<AgentStats>,
    policy: Option<CameraPolicy>,
) -> Result<(), AgentError> {
    let mut camera = factory()?;
    while !stop.load(Ordering::Relaxed) {
        let Ok(trigger) = triggers.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        let shot = camera.capture();
        let _ = done.try_send(());
        let asked = trigger.obs.as_ref().map(|(step, _)| *step);
        match shot.and_then(|img| encode_frame(&codec, &img).map(|f| (f, img.stamp_ns))) {
            Ok((frame, stamp)) => {
                if publisher.put_stamped_blocking(&frame, stamp).is_ok() {
                    stats.frames_published.fetch_add(1, Ordering::Relaxed);
                }
                if let (Some((step, state)), Some(p)) = (trigger.obs, &policy) {
                    let obs = Observation {
                        step,
                        frame_stamp_ns: stamp,
                        state,
                        frame,
                    };
                    if p.observations.try_send(obs).is_err() {
                        p.events.withdraw(step);
                    }
                }
            }
            Err(e) => {
                stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "camera capture failed");
                if let (Some(step), Some(p)) = (asked, &policy) {
                    p.events.withdraw(step);
                }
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

/// The policy client: each observation the control loop chose → its own query task → the
/// reply (or the failure) to the control loop. In real time it also polls the server's
/// liveliness token every 250 ms: once seen, absent twice in a row → gone; present → back.
#[allow(clippy::too_many_arguments)]
async fn policy_loop(
    link: Link,
    key: String,
    timeout: Duration,
    observations: flume::Receiver<Observation>,
    out: PolicyOut,
    watch: Option<(String, Arc<AtomicBool>)>,
    stop: Arc<AtomicBool>,
    stats: Arc<AgentStats>,
) {
    // Failures are warned about at most once per `WARN_EVERY`, with the count since the last
    // warning, so a dead server does not flood the log at 30 Hz (the counters have every one).
    const WARN_EVERY: Duration = Duration::from_secs(5);
    const POLL: Duration = Duration::from_millis(250);
    let (done_tx, done_rx) = flume::unbounded::<(u64, Result<PolicyOutput, String>, NeckPose)>();
    let mut last_warn: Option<std::time::Instant> = None;
    let mut unwarned = 0u64;
    if let Some((alive_key, alive)) = watch {
        let (link, stop, key) = (link.clone(), stop.clone(), key.clone());
        tokio::spawn(async move {
            // A server that never showed a token is judged by its replies alone (a plain
            // queryable may not declare one); one that did is gone when it is absent twice.
            let (mut misses, mut seen) = (0u32, false);
            while !stop.load(Ordering::Relaxed) {
                let present = link
                    .alive(&alive_key, Duration::from_millis(200))
                    .await
                    .is_ok_and(|k| !k.is_empty());
                seen |= present;
                misses = if present { 0 } else { misses + 1 };
                if present {
                    alive.store(true, Ordering::Relaxed);
                } else if seen && misses >= 2 && alive.swap(false, Ordering::Relaxed) {
                    tracing::warn!(policy = %key, "the policy server's liveliness token is gone: the robot holds");
                }
                tokio::time::sleep(POLL).await;
            }
        });
    }
    while !stop.load(Ordering::Relaxed) {
        tokio::select! {
            obs = observations.recv_async() => {
                let Ok(obs) = obs else { break };
                stats.policy_queries.fetch_add(1, Ordering::Relaxed);
                let (link, key, done) = (link.clone(), key.clone(), done_tx.clone());
                tokio::spawn(async move {
                    let r = link
                        .query::<Observation, PolicyOutput>(&key, &obs, timeout)
                        .await
                        .map(|rep| rep.msg)
                        .map_err(|e| e.to_string());
                    let _ = done.send((obs.step, r, obs.frame.neck));
                });
            }
            done = done_rx.recv_async() => {
                let Ok((step, r, obs_neck)) = done else { break };
                match r {
                    Ok(msg) if msg.step == step => {
                        stats.policy_replies.fetch_add(1, Ordering::Relaxed);
                        out.send(PolicyEvent::Reply(PolicyReply {
                            out: msg,
                            obs_neck,
                        }));
                    }
                    other => {
                        stats.policy_errors.fetch_add(1, Ordering::Relaxed);
                        let e = match other {
                            Ok(msg) => format!("reply for step {} to the query of step {step}", msg.step),
                            Err(e) => e,
                        };
                        unwarned += 1;
                        if last_warn.is_none_or(|t| t.elapsed() >= WARN_EVERY) {
                            tracing::warn!(
                                error = %e,
                                failures = unwarned,
                                policy = %key,
                                "policy query failed"
                            );
                            last_warn = Some(std::time::Instant::now());
                            unwarned = 0;
                        }
                        if let Ok(mut last) = stats.policy_last_error.lock() {
                            *last = e;
                        }
                        out.send(PolicyEvent::Failed(step));
                    }
                }
                let _ = out.answered.try_send(step);
            }
            () = tokio::time::sleep(Duration::from_millis(50)) => {}
        }
    }
}

/// Where the policy side hands its results to the control loop.
struct PolicyOut {
    events: flume::Sender<PolicyEvent>,
    answered: flume::Sender<u64>,
}

impl PolicyOut {
    fn send(&self, e: PolicyEvent) {
        // Bounded: the control loop drains it every tick; a full queue means the loop is gone.
        let _ = self.events.try_send(e);
    }

    /// The observation of `step` never went out: the executor stops waiting for it, and so
    /// does a lockstep loop.
    fn withdraw(&self, step: u64) {
        self.send(PolicyEvent::Withdrawn(step));
        let _ = self.answered.try_send(step);
    }
}

/// The camera thread's side of the policy client.
struct CameraPolicy {
    observations: flume::Sender<Observation>,
    events: PolicyOut,
}
