//! Runs the scripted expert against a robot over the link, as the operator app would: it
//! subscribes to the robot's frames and state, switches the robot to teleop, and publishes
//! commands, gaze and head pose at the command rate until the task is done.

use std::time::{Duration, Instant};

use kubi_link::{Delivery, Link, LinkError};
use kubi_protocol::camera::Intrinsics;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{
    GazeSample, HeadPose, Mode, ModeRequest, RobotState, StereoFrame, TeleopCommand,
};
use kubi_protocol::time::now_ns;
use kubi_robot::kinematics::Ur5;
use nalgebra::Vector3;

use crate::expert::{Expert, ExpertConfig, ExpertError, Phase};

/// Errors of a scripted session.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    Expert(#[from] ExpertError),
    #[error("bad robot name: {0}")]
    Name(#[from] kubi_protocol::keys::NameError),
    #[error("{0}")]
    Timeout(String),
}

/// What a session measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionReport {
    pub finished: bool,
    pub duration_s: f64,
    pub frames: u64,
    pub states: u64,
    pub commands: u64,
    /// Capture stamp → receipt by the operator, ms (p50, p99).
    pub frame_latency_ms: (f64, f64),
    /// Frames the subscriber discarded as stale (Latest delivery) or missed in transit.
    pub frames_superseded: u64,
    pub frames_missed: u64,
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// Robot name (keys under `kubi/<robot>/`).
    pub robot: String,
    pub expert: ExpertConfig,
    /// The robot's arm as mounted (from the scene).
    pub ur5: Ur5,
    /// Command rate (Hz).
    pub rate_hz: f64,
    /// Give up after this long.
    pub timeout: Duration,
}

/// Run the expert until it is done or the timeout passes. `apple` gives the true apple position
/// (sim ground truth); `on_frame` sees every frame the operator received.
pub async fn run_scripted(
    link: &Link,
    session: SessionConfig,
    apple: &(dyn Fn() -> Vector3<f64> + Send + Sync),
    on_frame: &mut (dyn FnMut(&kubi_link::Received<StereoFrame>) + Send),
) -> Result<SessionReport, SessionError> {
    let SessionConfig {
        robot,
        expert: cfg,
        ur5,
        rate_hz,
        timeout,
    } = session;
    let keys = RobotKeys::new(&robot)?;
    let frames = link
        .subscribe::<StereoFrame>(&keys.stereo(), Delivery::Latest)
        .await?;
    let states = link
        .subscribe::<RobotState>(&keys.state(), Delivery::Latest)
        .await?;
    let cmd = link.publisher::<TeleopCommand>(&keys.command()).await?;
    let mode = link.publisher::<ModeRequest>(&keys.mode()).await?;
    let gaze = link.publisher::<GazeSample>(&keys.gaze()).await?;
    let head = link.publisher::<HeadPose>(&keys.head()).await?;
    let _alive = link.liveliness_token(&keys.operator_alive()).await?;

    let start = Instant::now();
    // The robot's joints, and teleop mode.
    let state = loop {
        mode.put(&ModeRequest { mode: Mode::Teleop }).await?;
        match tokio::time::timeout(Duration::from_millis(500), states.recv()).await {
            Ok(Some(s)) if s.msg.mode == Mode::Teleop => break s.msg,
            _ if start.elapsed() > timeout => {
                return Err(SessionError::Timeout(
                    "the robot never entered teleop".into(),
                ));
            }
            _ => {}
        }
    };
    let mut expert = Expert::new(cfg, ur5, state.joints);
    let dt = 1.0 / rate_hz;
    let mut frame_neck = state.neck;
    let mut frame_seq = 0;
    let mut intrinsics: Option<Intrinsics> = None;
    let mut latencies = Vec::new();
    let mut n_frames = 0;
    let mut commands = 0;
    let mut done_at: Option<Instant> = None;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(dt));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let t0 = Instant::now();
    loop {
        tick.tick().await;
        if let Some(f) = frames.try_recv() {
            latencies.push(now_ns().saturating_sub(f.header.stamp_ns) as f64 / 1e6);
            frame_neck = f.msg.neck;
            frame_seq = f.header.seq;
            intrinsics = Some(f.msg.intrinsics);
            n_frames += 1;
            on_frame(&f);
        }
        let Some(k) = intrinsics else {
            if start.elapsed() > timeout {
                return Err(SessionError::Timeout("no camera frame arrived".into()));
            }
            continue;
        };
        let out = expert.step(dt, apple(), frame_neck, frame_seq, &k)?;
        cmd.put(&out.command).await?;
        gaze.put(&out.gaze).await?;
        head.put(&out.head).await?;
        commands += 1;
        if out.phase == Phase::Done {
            // Let the arm settle on the last target.
            let at = *done_at.get_or_insert_with(Instant::now);
            if at.elapsed() > Duration::from_millis(800) {
                break;
            }
        }
        if start.elapsed() > timeout {
            break;
        }
    }
    let finished = expert.phase() == Phase::Done;
    Ok(SessionReport {
        finished,
        duration_s: t0.elapsed().as_secs_f64(),
        frames: n_frames,
        states: states.stats().received(),
        commands,
        frame_latency_ms: (
            percentile(&mut latencies, 0.5),
            percentile(&mut latencies, 0.99),
        ),
        frames_superseded: frames
            .stats()
            .drops
            .get(kubi_protocol::DropReason::QueueFull),
        frames_missed: frames.stats().missed(),
    })
}
