//! The oracle policy: a policy server that answers each `Observation` with the scripted
//! expert's own actions for the steps ahead, through the same `Observation` → `PolicyOutput`
//! contract, executor, ensemble, IK and safety layer as a learned policy. It sees the
//! simulator's ground truth (the apple), so it separates execution from learning: if the oracle
//! fails at a grid position, the fault is in execution (frames, units, step alignment, ensemble,
//! IK), not in a model (issue #12).
//!
//! The expert is stepped at the policy rate (one camera frame, 1/30 s): the expert that answers
//! observation `p` has lived `p − p₀` frames since the first observation `p₀` of the episode;
//! entry `i` of its chunks is what it does `i + 1` frames later (a clone stepped ahead). Arm
//! entries are the 10-D pose (world frame, as `RobotState::ee_pose`) of the expert's joints; neck
//! entries are deltas from the neck pose at the observation's capture.
//!
//! **With the neck only** ([`OracleServer::start_with`] given a model pipeline, `kubi eval
//! --models DIR --oracle-neck`): the models answer each observation (arm chunk, gaze), and
//! only the neck chunk is replaced by the expert's. A diagnosis, not a policy: it tells a
//! failure of ACT and the gaze nets from one of the neck net (issue #12); its hash in
//! `trials.jsonl` says `oracle-neck+<model hash>`.
//!
//! Must not: be mistaken for a learned policy (its name says oracle in every report), or run
//! anywhere but against a simulator (it needs the ground truth).

use std::sync::{Arc, Mutex, PoisonError};

use anyhow::{Context, Result};
use kubi_link::{Link, QueryServer};
use kubi_models::Pipeline;
// The chunk lengths of the model contract (ACT's 50 arm poses, the paper's 10 neck deltas).
use kubi_models::manifest::{ARM_CHUNK, NECK_CHUNK};
use kubi_operator::expert::{Expert, ExpertConfig};
use kubi_protocol::keys::PolicyKeys;
use kubi_protocol::messages::{Observation, PolicyOutput, PolicyTimings};
use kubi_protocol::rotation::Pose10;
use kubi_protocol::time::now_ns;
use kubi_robot::sim::Sim;
use kubi_robot_model::RobotModel;
use nalgebra::Vector3;

/// One episode's expert and the truth it plans on.
struct Episode {
    sim: Sim,
    expert: Option<(u64, Expert)>,
}

/// What a query is answered from.
struct Source {
    cfg: ExpertConfig,
    model: RobotModel,
    /// The models that give the arm chunk and the gaze (`None`: the expert gives all).
    pipeline: Option<Pipeline>,
}

/// A running oracle policy server. Give it each episode's simulator with
/// [`OracleServer::begin_episode`] before the robot starts asking.
pub struct OracleServer {
    episode: Arc<Mutex<Option<Episode>>>,
    task: tokio::task::JoinHandle<()>,
    _token: kubi_link::LivelinessToken,
}

impl std::fmt::Debug for OracleServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OracleServer").finish_non_exhaustive()
    }
}

impl OracleServer {
    /// Serve the oracle as policy `name` on `link` (expert settings `cfg`, the robot's body
    /// `model`). Must be called within a tokio runtime.
    pub async fn start(
        link: &Link,
        name: &str,
        cfg: ExpertConfig,
        model: RobotModel,
    ) -> Result<OracleServer> {
        Self::start_with(link, name, cfg, model, None).await
    }

    /// [`OracleServer::start`], and with `pipeline` the oracle gives only the neck chunk: the
    /// arm chunk and the gaze are the models' answer to the same observation.
    pub async fn start_with(
        link: &Link,
        name: &str,
        cfg: ExpertConfig,
        model: RobotModel,
        pipeline: Option<Pipeline>,
    ) -> Result<OracleServer> {
        let keys = PolicyKeys::new(name)?;
        let server: QueryServer<Observation, PolicyOutput> = link
            .serve(&keys.query(), 16)
            .await
            .context("declaring the oracle's queryable")?;
        let token = link.liveliness_token(&keys.alive()).await?;
        let episode: Arc<Mutex<Option<Episode>>> = Arc::new(Mutex::new(None));
        let ep = episode.clone();
        let mut source = Source {
            cfg,
            model,
            pipeline,
        };
        let task = tokio::spawn(async move {
            while let Some(q) = server.recv().await {
                let t0 = now_ns();
                // The models' run is CPU work of up to a few hundred ms: off the async workers.
                let answer = tokio::task::block_in_place(|| {
                    let mut guard = ep.lock().unwrap_or_else(PoisonError::into_inner);
                    match guard.as_mut() {
                        Some(e) => answer(e, &mut source, &q.request.msg),
                        None => Err("no episode: the oracle has no simulator to look at".into()),
                    }
                });
                // A refusal (no episode yet, or the expert's IK failed) reaches the robot as
                // a failed query: it counts it and holds, as it would for any server error.
                let stamp = now_ns();
                let _ = match answer {
                    Ok(mut out) => {
                        let us = ((stamp - t0) / 1000).min(u64::from(u32::MAX)) as u32;
                        out.timings.total_us = us;
                        out.timings.inference_us = us;
                        q.reply(&out, stamp).await
                    }
                    Err(e) => q.reply_err(&e).await,
                };
            }
        });
        Ok(OracleServer {
            episode,
            task,
            _token: token,
        })
    }

    /// A new episode on this simulator: the expert starts afresh at the next observation.
    pub fn begin_episode(&self, sim: &Sim) {
        *self.episode.lock().unwrap_or_else(PoisonError::into_inner) = Some(Episode {
            sim: sim.clone(),
            expert: None,
        });
    }

    /// The episode is over: queries are refused until the next one.
    pub fn end_episode(&self) {
        *self.episode.lock().unwrap_or_else(PoisonError::into_inner) = None;
    }

    /// Stop answering (the queryable goes with the task).
    pub fn stop(self) {
        self.task.abort();
    }
}

/// The answer to one observation: the expert's chunks, or the models' with the expert's neck.
fn answer(e: &mut Episode, src: &mut Source, obs: &Observation) -> Result<PolicyOutput, String> {
    match src.pipeline.as_mut() {
        None => expert_answer(e, &src.cfg, &src.model, obs, ARM_CHUNK),
        Some(pipeline) => {
            // Only the neck chunk is used: the expert looks no further ahead than it.
            let expert = expert_answer(e, &src.cfg, &src.model, obs, NECK_CHUNK)?;
            let mut out = kubi_models::server::infer(pipeline, obs)
                .map_err(|(kind, msg)| format!("models ({}): {msg}", kind.code()))?;
            out.neck_chunk = expert.neck_chunk;
            Ok(out)
        }
    }
}

/// The expert's chunks for one observation, `horizon` steps ahead (the arm chunk's length;
/// at least the neck chunk's).
fn expert_answer(
    e: &mut Episode,
    cfg: &ExpertConfig,
    model: &RobotModel,
    obs: &Observation,
    horizon: usize,
) -> Result<PolicyOutput, String> {
    let dt = 1.0 / kubi_protocol::geometry::CAMERA_RATE_HZ;
    let apple = e.sim.world().apple_position();
    let (p, expert) = e
        .expert
        .get_or_insert_with(|| (obs.step, Expert::new(*cfg, model, obs.state.joints)));
    while *p < obs.step {
        expert
            .step(dt, apple)
            .map_err(|err| format!("expert: {err}"))?;
        *p += 1;
    }
    let ur5 = model.ur5();
    let mut ahead = expert.clone();
    let mut arm_chunk = Vec::with_capacity(horizon);
    let mut necks = Vec::with_capacity(NECK_CHUNK);
    let mut gaze_target: Option<Vector3<f64>> = None;
    for i in 0..horizon.max(NECK_CHUNK) {
        let o = ahead
            .step(dt, apple)
            .map_err(|err| format!("expert: {err}"))?;
        let pose = Pose10::from_isometry(&ur5.fk_world(&o.arm_joints), o.gripper).to_array();
        arm_chunk.push(pose.map(|v| v as f32));
        if i < NECK_CHUNK {
            necks.push(o.neck);
        }
        gaze_target.get_or_insert(o.fixation);
    }
    let mut last = obs.frame.neck;
    let neck_chunk = necks
        .iter()
        .map(|n| {
            let d = [(n.yaw - last.yaw) as f32, (n.pitch - last.pitch) as f32];
            last = *n;
            d
        })
        .collect();
    // The gaze: where the fixated point is in each image of the observation.
    let mut gaze = [0.0f32; 4];
    if let Some(t) = gaze_target {
        for (k, eye) in kubi_robot_model::Eye::BOTH.iter().enumerate() {
            let cam = model.camera_pose(&obs.frame.neck, *eye);
            let local = cam.inverse_transform_point(&nalgebra::Point3::from(t));
            if let Some(px) = obs.frame.intrinsics.project(&local.coords) {
                gaze[2 * k] = px.x as f32;
                gaze[2 * k + 1] = px.y as f32;
            }
        }
    }
    Ok(PolicyOutput {
        step: obs.step,
        arm_chunk,
        neck_chunk,
        gaze,
        timings: PolicyTimings {
            batch_size: 1,
            ..Default::default()
        },
    })
}
