//! The operator app: receives the robot's stereo frames, renders the HMD view with decoupled
//! projection at display rate, reads the head, eyes and leader arm, and sends neck and arm
//! commands, gaze and head pose — one display frame at a time ([`OperatorApp::step`]).
//!
//! What "photon" means here: the moment the GPU has finished the HMD frame (headless) or the
//! frame was handed to the swapchain (window). An HMD's compositor and scan-out come after
//! that and are not measured on these machines.
//!
//! Time: on the wall clock (a person at the HMD), or on a virtual clock in step with a lockstep
//! robot ([`AppClock::Lockstep`]: `kubi collect`'s deterministic collection, see
//! [`LockstepClock`]).
//!
//! Must not: block on the network in wall-clock time (frames and states are taken as they are,
//! the newest wins; only the lockstep clock waits for the robot, by design), talk to the
//! robot's hardware or the agent (only the link), or own a clock of the robot's.

use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkError, Publisher, Subscriber};
use kubi_protocol::jpeg::{DecodeLimits, JpegCodec};
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{
    EpisodeInfo, GazeSample, HeadPose, Mode, ModeRequest, NeckPose, OperatorMode, Outcome,
    RecordControl, RobotState, StereoFrame, TeleopCommand,
};
use kubi_protocol::time::now_ns;

use crate::leader::LeaderArm;
use crate::projection::{EyeRig, ImageModel, Side, ViewMode, eye_pose, plane_for};
use crate::render::{EyeView, HeadlessHmd, HmdFrame, HmdRenderer, RenderError, rgba_from_rgb};
use crate::tracking::{
    DisplayedFrame, EyeTracker, HeadSample, HeadTracker, NeckCommander, gaze_sample,
};

/// Errors of the operator app.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("bad robot name: {0}")]
    Name(#[from] kubi_protocol::keys::NameError),
    #[error("{0}")]
    Timeout(String),
}

/// Where HMD frames go: offscreen, a window, an OpenXR swapchain.
pub trait HmdTarget {
    fn renderer(&mut self) -> &mut HmdRenderer;
    /// Draw `views` and finish the frame; with `read_back`, return its pixels.
    fn present(
        &mut self,
        views: &[EyeView; 2],
        read_back: bool,
    ) -> Result<Option<HmdFrame>, RenderError>;
}

impl HmdTarget for HeadlessHmd {
    fn renderer(&mut self) -> &mut HmdRenderer {
        &mut self.renderer
    }
    fn present(
        &mut self,
        views: &[EyeView; 2],
        read_back: bool,
    ) -> Result<Option<HmdFrame>, RenderError> {
        self.render(views, read_back)
    }
}

/// How the app behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct AppConfig {
    /// Robot name (keys under `kubi/<robot>/`).
    pub robot: String,
    pub rig: EyeRig,
    pub mode: ViewMode,
    /// Virtual plane distance, metres (the paper: 1 m).
    pub plane_distance: f64,
    /// Whether the head drives the neck (false: the paper's no-neck baseline; the neck part of
    /// each command is left out and the robot's neck stays where it is).
    pub drive_neck: bool,
    /// Neck command rate limit, rad/s.
    pub neck_rate: f64,
    /// Largest camera image accepted (per eye).
    pub max_image: DecodeLimits,
    /// Where the display frames' time comes from.
    pub clock: AppClock,
}

/// Where the app's display frames get their time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum AppClock {
    /// The wall clock: frames paced to the display rate (a person, real time).
    #[default]
    Wall,
    /// A virtual clock in step with a lockstep robot (`AgentConfig::teleop_lockstep` on the
    /// robot): a deterministic session, as fast as both sides compute.
    Lockstep(LockstepClock),
}

/// The virtual clock of a lockstep session, and what the app must know of the robot's to stay
/// in step with it.
///
/// The rule on both sides: the robot moves into its tick at sim time `s` only once the
/// operator's newest command-lane stamp (mode request, then one teleop command per display
/// frame) is `≥ s`, and applies each message at the first tick at or after its stamp. Display
/// frame `k` is at `start_ns + (k + 1)·frame_ns`. Before drawing it, the app waits for the
/// robot to have done every tick up to its previous frame's time `c` (the state of the last
/// tick `≤ c`) and for the camera frame of the newest exposure of those ticks. So what frame
/// `k` shows and commands is a function of the seed alone, not of delivery timing; the
/// operator sees the robot one display frame late at most, and its commands take effect at the
/// robot's next tick (zero network latency).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LockstepClock {
    /// The robot's sim clock at its tick 0 (ns); the app's mode request is stamped with it.
    pub start_ns: u64,
    /// Display frame period, ns.
    pub frame_ns: u64,
    /// The robot's control period and camera period, ns (the agent's `1e9 / state_hz` and
    /// `1e9 / camera_hz`, rounded): which ticks expose a camera frame.
    pub robot_tick_ns: u64,
    pub robot_camera_ns: u64,
    /// Longest wall-clock wait for one robot state or camera frame: a message that does not
    /// come is an error (lost on the way, or the robot stopped), never a hang.
    pub patience: Duration,
}

impl AppClock {
    /// The lockstep clock, if the app runs on one.
    pub fn lockstep(&self) -> Option<LockstepClock> {
        match self {
            AppClock::Lockstep(l) => Some(*l),
            AppClock::Wall => None,
        }
    }
}

impl LockstepClock {
    /// The sim time of the robot's last tick at or before `c`.
    pub fn robot_reached(&self, c: u64) -> u64 {
        let tick = self.robot_tick_ns.max(1);
        self.start_ns + c.saturating_sub(self.start_ns) / tick * tick
    }

    /// The sim time of the newest camera exposure at or before tick time `r` (the agent
    /// exposes frame `n` at its first tick at or after `start + n·camera period`).
    pub fn newest_exposure(&self, r: u64) -> u64 {
        let (tick, cam) = (self.robot_tick_ns.max(1), self.robot_camera_ns.max(1));
        let n = r.saturating_sub(self.start_ns) / cam;
        self.start_ns + (n * cam).div_ceil(tick) * tick
    }
}

impl AppConfig {
    pub fn new(robot: &str) -> Self {
        AppConfig {
            robot: robot.to_owned(),
            rig: EyeRig::default(),
            mode: ViewMode::Decoupled,
            plane_distance: 1.0,
            drive_neck: true,
            neck_rate: NeckCommander::default().max_rate,
            max_image: DecodeLimits::default(),
            clock: AppClock::Wall,
        }
    }
}

/// The operator's input devices.
pub struct Sources {
    pub head: Box<dyn HeadTracker>,
    pub eyes: Box<dyn EyeTracker>,
    pub leader: Box<dyn LeaderArm + Send>,
}

impl std::fmt::Debug for Sources {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Sources")
    }
}

/// What one display frame did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Display frames so far, this one included.
    pub index: u64,
    /// The frame's time, ns (the wall clock, or the lockstep clock's virtual time).
    pub t_ns: u64,
    /// Envelope seq of the camera frame on display, if any.
    pub frame_seq: Option<u64>,
    /// This display frame is the first to show that camera frame.
    pub new_frame: bool,
    /// Render (draw + finish) time, ms.
    pub render_ms: f64,
    pub head: Option<HeadSample>,
}

/// Counters and latencies, summarised by [`OperatorApp::report`].
#[derive(Debug, Default, Clone)]
struct Tally {
    display_frames: u64,
    frames_shown: u64,
    decode_errors: u64,
    tracker_errors: u64,
    leader_errors: u64,
    commands: u64,
    gaze: u64,
    heads: u64,
    render_ms: Vec<f64>,
    camera_to_photon_ms: Vec<f64>,
    head_to_photon_ms: Vec<f64>,
    periods_ms: Vec<f64>,
}

/// p50 and p99 of a sample (NaN when empty).
pub fn p50_p99(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99))
}

/// What a run of the app measured.
#[derive(Debug, Clone, PartialEq)]
pub struct AppReport {
    pub display_frames: u64,
    /// Display frame period, ms (p50, p99).
    pub display_period_ms: (f64, f64),
    pub render_ms: (f64, f64),
    /// Camera frames received, shown at least once, undecodable.
    pub frames_received: u64,
    pub frames_shown: u64,
    pub frames_superseded: u64,
    pub frames_missed: u64,
    pub decode_errors: u64,
    /// Capture stamp → the first finished HMD frame showing it, ms (p50, p99).
    pub camera_to_photon_ms: (f64, f64),
    /// Head sample → the finished HMD frame drawn with it, ms (p50, p99).
    pub head_to_photon_ms: (f64, f64),
    pub commands: u64,
    pub gaze: u64,
    pub heads: u64,
    pub tracker_errors: u64,
    pub leader_errors: u64,
}

/// The operator app, connected to one robot.
pub struct OperatorApp {
    cfg: AppConfig,
    frames: Subscriber<StereoFrame>,
    states: Subscriber<RobotState>,
    cmd: Publisher<TeleopCommand>,
    mode: Publisher<ModeRequest>,
    gaze: Publisher<GazeSample>,
    head: Publisher<HeadPose>,
    record: Publisher<RecordControl>,
    _alive: kubi_link::LivelinessToken,
    sources: Sources,
    neck: NeckCommander,
    displayed: Option<(u64, u64, NeckPose, ImageModel)>,
    pending_stamp: Option<u64>,
    last_head: Option<HeadSample>,
    last_step: Option<Instant>,
    /// The newest stamp this app put on the command lane (mode request, teleop command).
    sent_ns: Option<u64>,
    /// The newest robot state's stamp and camera frame's capture stamp received.
    state_ns: Option<u64>,
    frame_ns: Option<u64>,
    tally: Tally,
}

impl std::fmt::Debug for OperatorApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OperatorApp")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl OperatorApp {
    /// Subscribe to the robot's frames and state and open the command publishers.
    pub async fn connect(link: &Link, cfg: AppConfig, sources: Sources) -> Result<Self, AppError> {
        let keys = RobotKeys::new(&cfg.robot)?;
        let lockstep = cfg.clock.lockstep();
        if let Some(l) = lockstep {
            // The lockstep mode request is sent once: wait until the robot's subscriptions have
            // reached this session. Its liveliness token is declared after them, so seeing the
            // token means they are known (a publisher's matching status alone would be
            // satisfied by a recorder on the same keys).
            let until = Instant::now() + l.patience;
            while link
                .alive(&keys.alive(), Duration::from_millis(200))
                .await?
                .is_empty()
            {
                if Instant::now() > until {
                    return Err(AppError::Timeout(format!(
                        "lockstep: no robot {:?} alive within {:?}",
                        cfg.robot, l.patience
                    )));
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        Ok(OperatorApp {
            frames: link
                .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Latest)
                .await?,
            states: link
                .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
                .await?,
            cmd: link.publisher::<TeleopCommand>(&keys.command()).await?,
            mode: link.publisher::<ModeRequest>(&keys.mode()).await?,
            // On the lockstep clock the tracking streams are recorded as part of a run that
            // must equal its seed's: they wait out congestion instead of dropping.
            gaze: link
                .publisher_lossless_if(&keys.gaze(), lockstep.is_some())
                .await?,
            head: link
                .publisher_lossless_if(&keys.head(), lockstep.is_some())
                .await?,
            record: link
                .publisher::<RecordControl>(&keys.record_control())
                .await?,
            _alive: link.liveliness_token(&keys.operator_alive()).await?,
            neck: NeckCommander::new(cfg.neck_rate),
            cfg,
            sources,
            displayed: None,
            pending_stamp: None,
            last_head: None,
            last_step: None,
            sent_ns: None,
            state_ns: None,
            frame_ns: None,
            tally: Tally::default(),
        })
    }

    pub fn config(&self) -> &AppConfig {
        &self.cfg
    }

    /// The newest stamp this app put on the command lane (on the lockstep clock: the session's
    /// virtual time so far).
    pub fn clock_ns(&self) -> Option<u64> {
        self.sent_ns
    }

    /// Swap the input devices (e.g. once the robot's starting joints are known).
    pub fn set_sources(&mut self, sources: Sources) {
        self.sources = sources;
    }

    /// Tell the recorder(s) to start an episode of `task` (the operator mode comes from the
    /// app's configuration).
    pub fn start_episode(&self, task: &str, notes: &str) -> Result<(), AppError> {
        let info = EpisodeInfo {
            task: task.to_owned(),
            apple_position: None,
            operator_mode: if self.cfg.drive_neck {
                OperatorMode::Neck
            } else {
                OperatorMode::NoNeck
            },
            notes: notes.to_owned(),
        };
        self.record
            .put_stamped_blocking(&RecordControl::Start(info), now_ns())?;
        Ok(())
    }

    /// Tell the recorder(s) to end the episode with the operator's judgement.
    pub fn stop_episode(&self, outcome: Outcome) -> Result<(), AppError> {
        self.record
            .put_stamped_blocking(&RecordControl::Stop { outcome }, now_ns())?;
        Ok(())
    }

    /// Robot states received so far.
    pub fn states_received(&self) -> u64 {
        self.states.stats().received()
    }

    /// Ask the robot for teleop mode until its state says so (blocking, for up to `timeout`
    /// of wall time; on the lockstep clock, its `patience`), returning that state.
    pub fn enter_teleop(&mut self, timeout: Duration) -> Result<RobotState, AppError> {
        let start = Instant::now();
        if let Some(l) = self.cfg.clock.lockstep() {
            // One request, stamped with the robot's tick 0, where the robot waits for it (the
            // command lane is reliable, and `connect` waited for the robot's subscriptions). On
            // the wall clock the request is repeated; here a repeat would be applied, and
            // recorded, at a later tick, and two runs would differ.
            self.mode
                .put_stamped_blocking(&ModeRequest { mode: Mode::Teleop }, l.start_ns)?;
            self.sent_ns = Some(l.start_ns);
            while start.elapsed() <= l.patience {
                if let Some(s) = self.states.recv_timeout(Duration::from_millis(200)) {
                    self.state_ns = self.state_ns.max(Some(s.header.stamp_ns));
                    if s.msg.mode == Mode::Teleop {
                        return Ok(s.msg);
                    }
                }
            }
            return Err(AppError::Timeout(
                "the lockstep robot never entered teleop (is it running with \
                 teleop_lockstep, on this start time?)"
                    .into(),
            ));
        }
        loop {
            self.mode
                .put_stamped_blocking(&ModeRequest { mode: Mode::Teleop }, now_ns())?;
            if let Some(s) = self.states.recv_timeout(Duration::from_millis(200)) {
                self.state_ns = self.state_ns.max(Some(s.header.stamp_ns));
                if s.msg.mode == Mode::Teleop {
                    return Ok(s.msg);
                }
            }
            if start.elapsed() > timeout {
                return Err(AppError::Timeout("the robot never entered teleop".into()));
            }
        }
    }

    /// The latest robot state, if one arrived since the last call.
    pub fn latest_state(&self) -> Option<RobotState> {
        self.states.drain().pop().map(|s| s.msg)
    }

    /// Take the newest camera frame, decode and upload it. Bad JPEGs are counted and dropped.
    fn take_frame(&mut self, renderer: &mut HmdRenderer) {
        if let Some(f) = self.frames.try_recv() {
            self.show_frame(f, renderer);
        }
    }

    /// Lockstep clock: wait until the robot has done every tick up to `c` (this app's last
    /// command-lane stamp) and the newest camera frame exposed by then is shown.
    fn wait_for_robot(
        &mut self,
        l: &LockstepClock,
        c: u64,
        renderer: &mut HmdRenderer,
    ) -> Result<(), AppError> {
        let reached = l.robot_reached(c);
        let exposed = l.newest_exposure(reached);
        // Stamps come from the sim's float clock, rounded to ns: half a tick of slack.
        let slack = l.robot_tick_ns / 2;
        let deadline = Instant::now() + l.patience;
        let left = || deadline.saturating_duration_since(Instant::now());
        while self.state_ns.is_none_or(|t| t + slack < reached) {
            if left().is_zero() {
                return Err(AppError::Timeout(format!(
                    "lockstep: no robot state for sim time {reached} ns within {:?} (lost on \
                     the way, or the robot stopped)",
                    l.patience
                )));
            }
            if let Some(s) = self
                .states
                .recv_timeout(left().min(Duration::from_millis(100)))
            {
                self.state_ns = self.state_ns.max(Some(s.header.stamp_ns));
            }
        }
        while self.frame_ns.is_none_or(|t| t + slack < exposed) {
            if left().is_zero() {
                return Err(AppError::Timeout(format!(
                    "lockstep: no camera frame exposed at sim time {exposed} ns within {:?} \
                     (lost on the way, or the camera failed)",
                    l.patience
                )));
            }
            if let Some(f) = self
                .frames
                .recv_timeout(left().min(Duration::from_millis(100)))
            {
                self.show_frame(f, renderer);
            }
        }
        Ok(())
    }

    /// Decode and upload a received camera frame. Bad JPEGs are counted and dropped.
    fn show_frame(&mut self, f: kubi_link::Received<StereoFrame>, renderer: &mut HmdRenderer) {
        self.frame_ns = self.frame_ns.max(Some(f.header.stamp_ns));
        let limits = self.cfg.max_image;
        let decoded = JpegCodec::decode_rgb(&f.msg.left_jpeg, limits)
            .and_then(|l| Ok((l, JpegCodec::decode_rgb(&f.msg.right_jpeg, limits)?)));
        let (l, r) = match decoded {
            Ok(lr) => lr,
            Err(_) => {
                self.tally.decode_errors += 1;
                return;
            }
        };
        if l.width != f.msg.width
            || l.height != f.msg.height
            || r.width != l.width
            || r.height != l.height
        {
            self.tally.decode_errors += 1;
            return;
        }
        for (side, img) in [(Side::Left, &l), (Side::Right, &r)] {
            if renderer
                .upload(side, &rgba_from_rgb(&img.data), img.width, img.height)
                .is_err()
            {
                self.tally.decode_errors += 1;
                return;
            }
        }
        self.displayed = Some((
            f.header.seq,
            f.header.stamp_ns,
            f.msg.neck,
            ImageModel::of_frame(&f.msg),
        ));
        self.pending_stamp = Some(f.header.stamp_ns);
    }

    /// One display frame: newest camera frame in, head sampled, HMD frame rendered and finished,
    /// gaze, head pose and command out. With `read_back`, returns the rendered pixels.
    pub fn step(
        &mut self,
        target: &mut dyn HmdTarget,
        read_back: bool,
    ) -> Result<(StepInfo, Option<HmdFrame>), AppError> {
        let t_step = Instant::now();
        if let Some(last) = self.last_step.replace(t_step) {
            self.tally
                .periods_ms
                .push((t_step - last).as_secs_f64() * 1e3);
        }
        let lockstep = self.cfg.clock.lockstep();
        // The frame's time. On the lockstep clock every source reads it and every message is
        // stamped with it; on the wall clock each reads the clock when it is called, as a
        // device samples.
        let now = match lockstep {
            Some(l) => {
                let c = self.sent_ns.unwrap_or(l.start_ns);
                self.wait_for_robot(&l, c, target.renderer())?;
                c + l.frame_ns
            }
            None => now_ns(),
        };
        self.take_frame(target.renderer());
        let new_frame = self.pending_stamp.is_some();

        let at = |t: u64| if lockstep.is_some() { t } else { now_ns() };
        let head = match self.sources.head.head(at(now)) {
            Ok(h) => Some(h),
            Err(_) => {
                self.tally.tracker_errors += 1;
                self.last_head
            }
        };
        if head.is_some() {
            self.last_head = head;
        }
        let pose = head.map_or_else(HeadPose::default, |h| h.pose);
        let view = self.displayed.map(|(seq, _, neck, image)| DisplayedFrame {
            seq,
            neck,
            image,
            planes: Side::BOTH.map(|side| {
                plane_for(
                    self.cfg.mode,
                    &neck,
                    &pose,
                    &self.cfg.rig,
                    side,
                    image,
                    self.cfg.plane_distance,
                )
            }),
        });
        let views = Side::BOTH.map(|side| EyeView {
            plane: view.map(|v| v.planes[side.index()]),
            eye: eye_pose(&pose, &self.cfg.rig, side),
        });

        let t_render = Instant::now();
        let pixels = target.present(&views, read_back)?;
        let photon = now_ns();
        let render_ms = t_render.elapsed().as_secs_f64() * 1e3;
        self.tally.render_ms.push(render_ms);
        self.tally.display_frames += 1;
        if let Some(stamp) = self.pending_stamp.take() {
            self.tally.frames_shown += 1;
            // Photon latencies are wall-clock figures: not measured on a virtual clock.
            if lockstep.is_none() {
                self.tally
                    .camera_to_photon_ms
                    .push(photon.saturating_sub(stamp) as f64 / 1e6);
            }
        }
        if let (Some(h), None) = (head, lockstep) {
            self.tally
                .head_to_photon_ms
                .push(photon.saturating_sub(h.stamp_ns) as f64 / 1e6);
        }

        // Tracking and commands go out after the frame: the gaze refers to what was just shown.
        if let Some(h) = head {
            if let Some(v) = &view {
                match self.sources.eyes.eyes(at(now), &h, Some(v)) {
                    Ok(eyes) => {
                        let g = gaze_sample(&h, &eyes, v, &self.cfg.rig);
                        self.gaze.put_stamped_blocking(&g, eyes.stamp_ns)?;
                        self.tally.gaze += 1;
                    }
                    Err(_) => self.tally.tracker_errors += 1,
                }
            }
            self.head.put_stamped_blocking(&h.pose, h.stamp_ns)?;
            self.tally.heads += 1;
        }
        let neck = match (self.cfg.drive_neck, head) {
            (true, Some(h)) => Some(self.neck.command(&h)),
            _ => None,
        };
        let command = match self.sources.leader.read(at(now)) {
            Ok(arm) => TeleopCommand {
                arm_joints: Some(arm.joints),
                gripper: Some(arm.gripper),
                neck,
            },
            Err(_) => {
                // No arm reading: the arm keeps its last target; the neck still follows.
                self.tally.leader_errors += 1;
                TeleopCommand {
                    arm_joints: None,
                    gripper: None,
                    neck,
                }
            }
        };
        // On the lockstep clock every frame sends one, empty or not: it is the beat the robot
        // waits for, and it goes last.
        if command != TeleopCommand::default() || lockstep.is_some() {
            let stamp = at(now);
            self.cmd.put_stamped_blocking(&command, stamp)?;
            self.sent_ns = Some(stamp);
            self.tally.commands += 1;
        }
        Ok((
            StepInfo {
                index: self.tally.display_frames,
                t_ns: now,
                frame_seq: self.displayed.map(|d| d.0),
                new_frame,
                render_ms,
                head,
            },
            pixels,
        ))
    }

    /// Run display frames at `hz` until `done` says stop (checked after every frame) or
    /// `timeout` passes (on the lockstep clock: of virtual time, and frames follow each other
    /// without sleeping); `on_frame` sees every frame and, every `read_back_every` frames, its
    /// pixels. Blocking: run it on its own thread.
    pub fn run(
        &mut self,
        target: &mut dyn HmdTarget,
        hz: f64,
        timeout: Duration,
        read_back_every: Option<u64>,
        done: &mut dyn FnMut(&StepInfo) -> bool,
        on_frame: &mut dyn FnMut(&StepInfo, Option<&HmdFrame>),
    ) -> Result<bool, AppError> {
        let period = Duration::from_secs_f64(1.0 / hz);
        let start = Instant::now();
        let mut next = start;
        loop {
            let want_pixels = read_back_every
                .is_some_and(|n| n > 0 && self.tally.display_frames.is_multiple_of(n));
            let (info, pixels) = self.step(target, want_pixels)?;
            on_frame(&info, pixels.as_ref());
            let finished = done(&info);
            if let Some(l) = self.cfg.clock.lockstep() {
                // Virtual time: the timeout counts the session's time, and nothing sleeps.
                let over = info.t_ns.saturating_sub(l.start_ns) as u128 > timeout.as_nanos();
                if finished || over {
                    // The last frame's beat lets the robot run on to its time: wait until it
                    // has, so that it stands still (and the ground truth read after this is
                    // the same in every run).
                    self.wait_for_robot(&l, info.t_ns, target.renderer())?;
                    return Ok(finished);
                }
                continue;
            }
            if finished {
                return Ok(true);
            }
            if start.elapsed() > timeout {
                return Ok(false);
            }
            next += period;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                // Late: do not try to catch up with a burst of frames.
                next = now;
            }
        }
    }

    pub fn report(&self) -> AppReport {
        let t = &self.tally;
        AppReport {
            display_frames: t.display_frames,
            display_period_ms: p50_p99(&t.periods_ms),
            render_ms: p50_p99(&t.render_ms),
            frames_received: self.frames.stats().received(),
            frames_shown: t.frames_shown,
            frames_superseded: self
                .frames
                .stats()
                .drops
                .get(kubi_protocol::DropReason::QueueFull),
            frames_missed: self.frames.stats().missed(),
            decode_errors: t.decode_errors,
            camera_to_photon_ms: p50_p99(&t.camera_to_photon_ms),
            head_to_photon_ms: p50_p99(&t.head_to_photon_ms),
            commands: t.commands,
            gaze: t.gaze,
            heads: t.heads,
            tracker_errors: t.tracker_errors,
            leader_errors: t.leader_errors,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clock's arithmetic against the agent's own schedule: its loop exposes a camera frame
    /// at each tick where `now >= next_frame`, `next_frame` stepping by the camera period from
    /// tick 0 (`robot_side/src/agent.rs`).
    #[test]
    fn the_lockstep_clock_knows_which_tick_and_exposure_the_robot_has_reached() {
        let l = LockstepClock {
            start_ns: 1_767_225_600_000_000_000,
            frame_ns: 11_111_111,
            robot_tick_ns: 8_000_000,
            robot_camera_ns: 33_333_333,
            patience: Duration::from_secs(1),
        };
        let mut exposures = Vec::new();
        let mut next_frame = l.start_ns;
        for step in 0..2000u64 {
            let now = l.start_ns + step * l.robot_tick_ns;
            if now >= next_frame {
                exposures.push(now);
                next_frame += l.robot_camera_ns;
            }
        }
        for k in 0..1200u64 {
            let c = l.start_ns + k * l.frame_ns;
            let r = l.robot_reached(c);
            assert!(r <= c && c - r < l.robot_tick_ns, "frame {k}");
            assert_eq!((r - l.start_ns) % l.robot_tick_ns, 0);
            let newest = exposures.iter().copied().filter(|&e| e <= r).max();
            assert_eq!(Some(l.newest_exposure(r)), newest, "frame {k}");
        }
    }
}
