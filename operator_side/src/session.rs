//! Runs the scripted expert through the operator app against a robot over the link, exactly as
//! a person at the teaching system would be run: the expert drives the head tracker, the eye
//! tracker and the leader arm ([`crate::expert::ScriptedOperator`]); the app renders the HMD view,
//! derives the neck command and the gaze, and publishes everything.
//!
//! Must not: start or stop the robot (the caller owns it), or decide the task's outcome (the
//! caller reads the sim's ground truth).

use std::time::{Duration, Instant};

use kubi_link::Link;
use kubi_robot_model::RobotModel;
use nalgebra::Vector3;

use crate::app::{
    AppClock, AppConfig, AppError, AppReport, LockstepClock, OperatorApp, Sources, StepInfo,
};
use crate::expert::{Expert, ExpertConfig, ExpertError, NeckMode, Phase, ScriptedOperator};
use crate::projection::{EyeDisplay, ViewMode};
use crate::render::{Gpu, HeadlessHmd, HmdFrame};

/// Errors of a scripted session.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    App(#[from] AppError),
    #[error(transparent)]
    Expert(#[from] ExpertError),
    #[error(transparent)]
    Render(#[from] crate::render::RenderError),
    #[cfg(feature = "window")]
    #[error(transparent)]
    Window(#[from] crate::window::WindowError),
    #[error("this build has no window support (build with the `window` feature)")]
    NoWindow,
    #[error("a lockstep session renders offscreen: a window shows real time")]
    LockstepWindow,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// Robot name (keys under `kubi/<robot>/`).
    pub robot: String,
    pub expert: ExpertConfig,
    /// The robot's body (arm mount, head geometry): the expert plans and fixates with it.
    pub model: RobotModel,
    /// The HMD eye displays rendered headless.
    pub display: EyeDisplay,
    pub view: ViewMode,
    /// Display rate (Hz).
    pub display_hz: f64,
    /// Hand every n-th display frame's pixels to `on_frame`.
    pub read_back_every: Option<u64>,
    /// Give up after this long.
    pub timeout: Duration,
    /// Show the HMD view live in a desktop window instead of rendering offscreen (feature
    /// `window`; must run on the main thread).
    pub window: bool,
    /// Run on this virtual clock, in step with a lockstep robot, instead of the wall clock
    /// (`display_hz` is then unused: the clock has its own frame period; `timeout` counts
    /// virtual time). Not with `window`.
    pub lockstep: Option<LockstepClock>,
}

/// What a session measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionReport {
    pub finished: bool,
    /// The session's length: wall-clock, or on the lockstep clock its virtual time.
    pub duration_s: f64,
    /// Wall-clock time it took.
    pub wall_s: f64,
    pub states: u64,
    pub gpu: String,
    pub app: AppReport,
}

/// Run the expert until it is done (plus a short settle) or the timeout passes. `apple` gives
/// the true apple position (sim ground truth); `on_frame` sees every display frame and, every
/// `read_back_every` frames, its pixels.
pub async fn run_scripted(
    link: &Link,
    session: SessionConfig,
    apple: Box<dyn Fn() -> Vector3<f64> + Send>,
    on_frame: &mut (dyn FnMut(&StepInfo, Option<&HmdFrame>) + Send),
) -> Result<SessionReport, SessionError> {
    let mut cfg = AppConfig::new(&session.robot);
    cfg.mode = session.view;
    cfg.drive_neck = session.expert.neck == NeckMode::Active;
    if session.window && !cfg!(feature = "window") {
        return Err(SessionError::NoWindow);
    }
    if session.window && session.lockstep.is_some() {
        return Err(SessionError::LockstepWindow);
    }
    if let Some(l) = session.lockstep {
        cfg.clock = AppClock::Lockstep(l);
    }

    // The expert starts from the robot's joints: connect with placeholder sources first, read
    // the state, then hand the app the expert.
    let placeholder = Expert::new(
        session.expert,
        &session.model,
        kubi_robot_model::scene::HOME_Q,
    );
    let probe = ScriptedOperator::new(placeholder, cfg.rig, Box::new(Vector3::zeros));
    let mut app = OperatorApp::connect(
        link,
        cfg.clone(),
        Sources {
            head: probe.head_tracker(),
            eyes: probe.eye_tracker(),
            leader: probe.leader(),
        },
    )
    .await?;
    let displays = [session.display, session.display];
    // The offscreen HMD is made before the robot is asked for teleop: on the lockstep clock the
    // robot waits from then on for the first display frame.
    let mut headless = if session.window {
        None
    } else {
        let gpu = std::sync::Arc::new(tokio::task::block_in_place(Gpu::headless)?);
        let name = gpu.describe();
        Some((HeadlessHmd::new(gpu, displays), name))
    };
    let start = Instant::now();
    let state = tokio::task::block_in_place(|| app.enter_teleop(session.timeout))?;
    let expert = Expert::new(session.expert, &session.model, state.joints);
    let op = ScriptedOperator::new(expert, cfg.rig, apple);
    app.set_sources(Sources {
        head: op.head_tracker(),
        eyes: op.eye_tracker(),
        leader: op.leader(),
    });

    let t0 = Instant::now();
    let mut done_at: Option<u64> = None;
    let remaining = match session.lockstep {
        // Virtual time: the whole budget is the session's.
        Some(_) => session.timeout,
        None => session.timeout.saturating_sub(start.elapsed()),
    };
    const SETTLE_NS: u64 = 800_000_000;
    let mut done = |info: &StepInfo| {
        if op.error().is_some() {
            return true;
        }
        if op.phase() == Phase::Done {
            // Let the arm settle on the last target (on the frames' clock).
            let at = *done_at.get_or_insert(info.t_ns);
            return info.t_ns.saturating_sub(at) > SETTLE_NS;
        }
        false
    };
    let (finished, gpu_name) = tokio::task::block_in_place(|| -> Result<_, SessionError> {
        #[cfg(feature = "window")]
        if session.window {
            let finished = crate::window::run(crate::window::WindowRun {
                app: &mut app,
                displays,
                hz: session.display_hz,
                timeout: remaining,
                mouse: None,
                task: "pick-apple-to-plate".to_owned(),
                done: &mut done,
                on_frame,
            })?;
            return Ok((finished, "window".to_owned()));
        }
        let Some((hmd, name)) = headless.as_mut() else {
            return Err(SessionError::NoWindow);
        };
        let name = name.clone();
        let finished = app.run(
            hmd,
            session.display_hz,
            remaining,
            session.read_back_every,
            &mut done,
            on_frame,
        )?;
        Ok((finished, name))
    })?;
    if let Some(e) = op.error() {
        return Err(e.into());
    }
    let wall_s = t0.elapsed().as_secs_f64();
    Ok(SessionReport {
        finished: finished && op.phase() == Phase::Done,
        duration_s: match (session.lockstep, app.clock_ns()) {
            (Some(l), Some(t)) => t.saturating_sub(l.start_ns) as f64 * 1e-9,
            _ => wall_s,
        },
        wall_s,
        states: app.states_received(),
        gpu: gpu_name,
        app: app.report(),
    })
}
