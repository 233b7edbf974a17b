//! The inference server: answers `Observation` queries on `kubi/policy/<name>` with
//! `PolicyOutput`, and holds the liveliness token `kubi/policy/<name>/alive` while it runs.
//!
//! Zenoh's callback only decodes and queues (that is `kubi_link::QueryServer`: undecodable or
//! invalid payloads are answered with an error there and counted in its drop counters, a full
//! queue answers "busy"). One dedicated thread owns the [`Pipeline`] and runs ONNX Runtime
//! (blocking). **Batching**: when it takes the next query it also takes every other query
//! already waiting, up to [`ServerOptions::max_batch`], and runs them as one batch
//! ([`Pipeline::infer_batch`]; the graphs have a dynamic batch axis). It never waits for a batch
//! to fill: a lone robot is answered at once, and several robots share each run of the models
//! that their requests overlap. `PolicyTimings::queue_us` says how long each waited and
//! `batch_size` how many observations shared its run.
//!
//! Observations that decode but cannot be run (JPEGs that do not decode, an image size the
//! models do not take, non-finite state, a model failure) get an error reply whose text starts
//! with a [`ServeErrorKind`] code (`kubi-policy/<code>: …`, see [`ServeErrorKind::parse`]) and
//! are counted in [`ServerStats`]. Nothing here panics on network data.
//!
//! **Answer hook** (an evaluation hook): [`PolicyServer::start_observed`] takes an
//! [`AnswerHook`] that the inference thread calls with each observation and the `PolicyOutput`
//! it is answered with, just before that reply is sent (so a querier that has its reply finds
//! the call made). `kubi eval` uses it to log the predicted gaze against the simulator's ground
//! truth; it must stay cheap (it delays the reply), and it sees only the observations this
//! process serves.
//!
//! **Latency injection** ([`InjectedLatency`], `kubi serve --inject-latency-ms`): for tests,
//! benches and evaluation only, every reply is held back by a delay plus a seeded jitter after
//! its answer is ready, as a WAN would; it is logged as a warning at start.
//!
//! Must not: know key names beyond `kubi_protocol::keys`, block Zenoh's threads, or talk to a
//! robot.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kubi_link::{IncomingQuery, Link, LinkError, LivelinessToken, QueryServer, SubscriberStats};
use kubi_protocol::jpeg::{DecodeLimits, JpegCodec};
use kubi_protocol::keys::PolicyKeys;
use kubi_protocol::messages::{Observation, PolicyOutput};
use kubi_protocol::time::now_ns;

use crate::error::ModelError;
use crate::pipeline::{Pipeline, PolicyInput, PolicyState};
use crate::preprocess::RgbImage;

/// Queries waiting for the inference thread before new ones are answered "busy".
pub const QUEUE_CAPACITY: usize = 16;

/// How the server batches, and whether it holds its replies back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerOptions {
    /// Most observations run together (1: no batching).
    pub max_batch: usize,
    /// **Latency injection, for tests, benches and evaluation only** (never a robot's
    /// server): every successful reply is held back this long after its answer is ready.
    pub inject: Option<InjectedLatency>,
}

impl Default for ServerOptions {
    /// Batches of up to 8: more robots than one inference server usually serves, and within
    /// the request queue ([`QUEUE_CAPACITY`]). No injected latency.
    fn default() -> Self {
        ServerOptions {
            max_batch: 8,
            inject: None,
        }
    }
}

/// **Latency injection, for tests, benches and evaluation only**: a network's latency added to
/// a server's replies, as a WAN link between robot and server would (issue #13). The reply to
/// observation `step` leaves `delay + jitter · u` after its answer is ready, `u` uniform in
/// (0, 1) from a SplitMix64 of `seed ^ step` (so a run repeats, and with jitter replies
/// overtake each other). The server's own timings (`PolicyTimings::total_us`) do not include
/// it: to the robot it is transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InjectedLatency {
    pub delay: Duration,
    pub jitter: Duration,
    pub seed: u64,
}

impl InjectedLatency {
    /// From milliseconds (`--inject-latency-ms`, `--inject-jitter-ms`); `None` when both are 0.
    /// Negative or non-finite values are an error.
    pub fn from_ms(delay_ms: f64, jitter_ms: f64, seed: u64) -> Result<Option<Self>, String> {
        for (name, v) in [("latency", delay_ms), ("jitter", jitter_ms)] {
            if !v.is_finite() || !(0.0..=60_000.0).contains(&v) {
                return Err(format!("injected {name} must be 0 to 60000 ms, not {v} ms"));
            }
        }
        if delay_ms == 0.0 && jitter_ms == 0.0 {
            return Ok(None);
        }
        Ok(Some(InjectedLatency {
            delay: Duration::from_secs_f64(delay_ms / 1e3),
            jitter: Duration::from_secs_f64(jitter_ms / 1e3),
            seed,
        }))
    }

    /// How long the reply to observation `step` is held back.
    pub fn hold_for(&self, step: u64) -> Duration {
        let u = kubi_protocol::rand::SplitMix64::new(self.seed ^ step).uniform();
        self.delay + self.jitter.mul_f64(u)
    }
}

/// Called on the inference thread with each observation and its successful answer, before the
/// reply is sent (an evaluation hook: keep it cheap, it delays the reply).
pub type AnswerHook = Arc<dyn Fn(&Observation, &PolicyOutput) + Send + Sync>;

/// Errors starting the server.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("bad policy name: {0}")]
    Name(#[from] kubi_protocol::keys::NameError),
    #[error("no tokio runtime: start the server from within one ({0})")]
    Runtime(#[source] tokio::runtime::TryCurrentError),
    #[error("spawning the inference thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// Why an observation got an error reply (the code leads the reply's text).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServeErrorKind {
    /// A JPEG of the frame does not decode.
    Jpeg,
    /// The observation does not fit the models (image size, state, neck).
    Input,
    /// ONNX Runtime or a graph failed.
    Model,
}

impl ServeErrorKind {
    pub fn code(self) -> &'static str {
        match self {
            ServeErrorKind::Jpeg => "jpeg",
            ServeErrorKind::Input => "input",
            ServeErrorKind::Model => "model",
        }
    }

    /// The kind of an error reply's text, if it is one of this server's.
    pub fn parse(text: &str) -> Option<ServeErrorKind> {
        let code = text.strip_prefix("kubi-policy/")?.split(':').next()?;
        [Self::Jpeg, Self::Input, Self::Model]
            .into_iter()
            .find(|k| k.code() == code)
    }

    fn of(e: &ModelError) -> ServeErrorKind {
        match e {
            ModelError::ImageSize { .. }
            | ModelError::ImageBuffer { .. }
            | ModelError::NonFiniteState { .. }
            | ModelError::NeckMismatch(_) => ServeErrorKind::Input,
            _ => ServeErrorKind::Model,
        }
    }
}

/// Live counters of a server.
#[derive(Debug, Default)]
pub struct ServerStats {
    /// Observations answered with a `PolicyOutput`.
    pub served: AtomicU64,
    /// Observations answered with an error (see [`ServeErrorKind`]), all kinds.
    pub errors: AtomicU64,
    pub jpeg_errors: AtomicU64,
    pub input_errors: AtomicU64,
    pub model_errors: AtomicU64,
    /// Replies Zenoh refused (the querier gone).
    pub reply_failures: AtomicU64,
    /// Runs of the models (one per batch).
    pub batches: AtomicU64,
    /// Largest batch run so far.
    pub max_batch_seen: AtomicU64,
    /// Sum of the pipeline's inference time, µs (for means).
    pub inference_us_total: AtomicU64,
}

impl ServerStats {
    pub fn served(&self) -> u64 {
        self.served.load(Ordering::Relaxed)
    }
    pub fn errors(&self) -> u64 {
        self.errors.load(Ordering::Relaxed)
    }
}

/// A running server. Dropping it stops the inference thread (without waiting) and withdraws
/// the liveliness token; [`PolicyServer::stop`] also waits.
#[derive(Debug)]
pub struct PolicyServer {
    keys: PolicyKeys,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<ServerStats>,
    link_stats: Arc<SubscriberStats>,
    token: Option<LivelinessToken>,
}

impl PolicyServer {
    /// Serve `pipeline` as policy `name` on `link`. Must be called within a tokio runtime (the
    /// inference thread uses its handle to answer).
    pub async fn start(
        link: &Link,
        name: &str,
        pipeline: Pipeline,
    ) -> Result<PolicyServer, ServerError> {
        Self::start_with(link, name, pipeline, ServerOptions::default()).await
    }

    /// [`PolicyServer::start`] with batching options.
    pub async fn start_with(
        link: &Link,
        name: &str,
        pipeline: Pipeline,
        opts: ServerOptions,
    ) -> Result<PolicyServer, ServerError> {
        Self::start_observed(link, name, pipeline, opts, None).await
    }

    /// [`PolicyServer::start_with`], calling `on_answer` (if any) with each observation and its
    /// successful answer before the reply is sent (see [`AnswerHook`]).
    pub async fn start_observed(
        link: &Link,
        name: &str,
        pipeline: Pipeline,
        opts: ServerOptions,
        on_answer: Option<AnswerHook>,
    ) -> Result<PolicyServer, ServerError> {
        let keys = PolicyKeys::new(name)?;
        let handle = tokio::runtime::Handle::try_current().map_err(ServerError::Runtime)?;
        if let Some(i) = opts.inject {
            tracing::warn!(
                policy = name,
                delay_ms = i.delay.as_secs_f64() * 1e3,
                jitter_ms = i.jitter.as_secs_f64() * 1e3,
                "LATENCY INJECTION: every reply is held back (tests and benches only)"
            );
        }
        let server: QueryServer<Observation, PolicyOutput> =
            link.serve(&keys.query(), QUEUE_CAPACITY).await?;
        let link_stats = server.stats().clone();
        let token = link.liveliness_token(&keys.alive()).await?;
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(ServerStats::default());
        let (t_stop, t_stats) = (stop.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name(format!("kubi-serve-{name}"))
            .spawn(move || {
                serve_loop(handle, server, pipeline, opts, t_stop, t_stats, on_answer);
            })
            .map_err(ServerError::Thread)?;
        Ok(PolicyServer {
            keys,
            stop,
            thread: Some(thread),
            stats,
            link_stats,
            token: Some(token),
        })
    }

    pub fn keys(&self) -> &PolicyKeys {
        &self.keys
    }

    pub fn stats(&self) -> &Arc<ServerStats> {
        &self.stats
    }

    /// The queryable's counters: payloads that failed to decode or validate (answered with an
    /// error by the link, never reaching the models) are in `drops`.
    pub fn link_stats(&self) -> &Arc<SubscriberStats> {
        &self.link_stats
    }

    /// Stop answering and wait for the inference thread (at most one inference long). Call it
    /// from a blocking context or `spawn_blocking` when inside a runtime.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.token.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PolicyServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.token.take();
    }
}

fn serve_loop(
    rt: tokio::runtime::Handle,
    server: QueryServer<Observation, PolicyOutput>,
    mut pipeline: Pipeline,
    opts: ServerOptions,
    stop: Arc<AtomicBool>,
    stats: Arc<ServerStats>,
    on_answer: Option<AnswerHook>,
) {
    let max_batch = opts.max_batch.max(1);
    let mut batch = Vec::with_capacity(max_batch);
    while !stop.load(Ordering::Relaxed) {
        let next = rt.block_on(async {
            tokio::time::timeout(Duration::from_millis(50), server.recv()).await
        });
        match next {
            Ok(Some(q)) => batch.push(q),
            Ok(None) => break,
            Err(_) => continue,
        }
        // Whatever else is already waiting shares this run; nothing waits for more.
        while batch.len() < max_batch {
            match server.try_recv() {
                Some(q) => batch.push(q),
                None => break,
            }
        }
        let answers = Answers {
            rt: &rt,
            stats: &stats,
            on_answer: on_answer.as_ref(),
            inject: opts.inject,
        };
        answer_batch(&answers, &mut pipeline, std::mem::take(&mut batch));
    }
    // The queryable is undeclared when `server` drops here.
}

type Refusal = (ServeErrorKind, String);

/// Where the worker's answers go, and what it counts and calls on the way.
struct Answers<'a> {
    rt: &'a tokio::runtime::Handle,
    stats: &'a Arc<ServerStats>,
    on_answer: Option<&'a AnswerHook>,
    inject: Option<InjectedLatency>,
}

fn answer_batch(
    to: &Answers<'_>,
    pipeline: &mut Pipeline,
    queries: Vec<IncomingQuery<Observation, PolicyOutput>>,
) {
    let stats = to.stats;
    let started = Instant::now();
    let queue_us: Vec<u32> = queries
        .iter()
        .map(|q| micros_since_ns(q.request.recv_ns))
        .collect();
    // Decode every observation's JPEGs (timed: part of each one's preprocessing); the ones
    // that fail are answered alone.
    let mut decode_us = Vec::with_capacity(queries.len());
    let decoded: Vec<Result<Decoded, Refusal>> = queries
        .iter()
        .map(|q| {
            let t = Instant::now();
            let d = decode(&q.request.msg);
            decode_us.push(u32::try_from(t.elapsed().as_micros()).unwrap_or(u32::MAX));
            d
        })
        .collect();
    let mut results: Vec<Option<Result<PolicyOutput, Refusal>>> =
        decoded.iter().map(|_| None).collect();
    let mut inputs = Vec::with_capacity(queries.len());
    let mut which = Vec::with_capacity(queries.len());
    for (k, d) in decoded.iter().enumerate() {
        match d {
            Ok(d) => match d.input(&queries[k].request.msg) {
                Ok(input) => {
                    inputs.push(input);
                    which.push(k);
                }
                Err(e) => results[k] = Some(Err(e)),
            },
            Err(e) => results[k] = Some(Err(e.clone())),
        }
    }
    let n = inputs.len();
    if n > 0 {
        match pipeline.infer_batch(&inputs) {
            Ok(steps) => {
                for (&k, step) in which.iter().zip(steps) {
                    results[k] = Some(
                        step.map(|s| s.to_output(queries[k].request.msg.step))
                            .map_err(refusal),
                    );
                }
            }
            Err(e) => {
                let r = refusal(e);
                for &k in &which {
                    results[k] = Some(Err(r.clone()));
                }
            }
        }
        stats.batches.fetch_add(1, Ordering::Relaxed);
        stats.max_batch_seen.fetch_max(n as u64, Ordering::Relaxed);
    }
    drop(inputs);
    for (((query, result), queue_us), decode_us) in queries
        .into_iter()
        .zip(results)
        .zip(queue_us)
        .zip(decode_us)
    {
        let result = result
            .unwrap_or_else(|| {
                Err((
                    ServeErrorKind::Model,
                    "no answer for this observation".into(),
                ))
            })
            .map(|mut out| {
                out.timings.preprocess_us = out.timings.preprocess_us.saturating_add(decode_us);
                out
            });
        reply(to, query, result, queue_us, n);
    }
    tracing::trace!(
        us = started.elapsed().as_micros() as u64,
        batch = n,
        "answered"
    );
}

fn reply(
    to: &Answers<'_>,
    query: IncomingQuery<Observation, PolicyOutput>,
    result: Result<PolicyOutput, Refusal>,
    queue_us: u32,
    batch: usize,
) {
    let Answers {
        rt,
        stats,
        on_answer,
        inject,
    } = *to;
    let recv_ns = query.request.recv_ns;
    let sent = match result {
        Ok(mut out) => {
            out.timings.queue_us = queue_us;
            out.timings.batch_size = u16::try_from(batch).unwrap_or(u16::MAX);
            out.timings.total_us = micros_since_ns(recv_ns);
            stats
                .inference_us_total
                .fetch_add(u64::from(out.timings.inference_us), Ordering::Relaxed);
            stats.served.fetch_add(1, Ordering::Relaxed);
            if let Some(hook) = on_answer {
                hook(&query.request.msg, &out);
            }
            let stamp = query.request.header.stamp_ns;
            if let Some(inject) = inject {
                // Held back on the runtime, not here: the next batch runs meanwhile, and
                // replies with more jitter are overtaken.
                let hold = inject.hold_for(query.request.msg.step);
                let stats = stats.clone();
                rt.spawn(async move {
                    tokio::time::sleep(hold).await;
                    if query.reply(&out, stamp).await.is_err() {
                        stats.reply_failures.fetch_add(1, Ordering::Relaxed);
                    }
                });
                return;
            }
            rt.block_on(query.reply(&out, stamp))
        }
        Err((kind, text)) => {
            stats.errors.fetch_add(1, Ordering::Relaxed);
            let counter = match kind {
                ServeErrorKind::Jpeg => &stats.jpeg_errors,
                ServeErrorKind::Input => &stats.input_errors,
                ServeErrorKind::Model => &stats.model_errors,
            };
            counter.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(%text, "observation refused");
            rt.block_on(query.reply_err(&format!("kubi-policy/{}: {text}", kind.code())))
        }
    };
    if sent.is_err() {
        stats.reply_failures.fetch_add(1, Ordering::Relaxed);
    }
}

fn refusal(e: ModelError) -> Refusal {
    (ServeErrorKind::of(&e), e.to_string())
}

/// An observation's two decoded eye images.
struct Decoded {
    left: kubi_protocol::jpeg::RgbImage,
    right: kubi_protocol::jpeg::RgbImage,
}

fn decode(obs: &Observation) -> Result<Decoded, Refusal> {
    let limits = DecodeLimits::default();
    let jpeg = |which: &str, data: &[u8]| {
        // libjpeg-turbo, as Pillow decodes the training data: identical pixels
        // (tests/decode_parity.rs).
        JpegCodec::decode_rgb_libjpeg(data, limits)
            .map_err(|e| (ServeErrorKind::Jpeg, format!("{which} eye: {e}")))
    };
    Ok(Decoded {
        left: jpeg("left", &obs.frame.left_jpeg)?,
        right: jpeg("right", &obs.frame.right_jpeg)?,
    })
}

impl Decoded {
    fn input(&self, obs: &Observation) -> Result<PolicyInput<'_>, Refusal> {
        let l = RgbImage::from_decoded(&self.left).map_err(refusal)?;
        let r = RgbImage::from_decoded(&self.right).map_err(refusal)?;
        Ok(PolicyInput {
            left: l,
            right: r,
            state: PolicyState {
                ee_pose: obs.state.ee_pose.map(|v| v as f32),
                neck: Some([obs.frame.neck.yaw as f32, obs.frame.neck.pitch as f32]),
            },
        })
    }
}

/// One observation through the pipeline (decode both eyes, state, infer).
pub fn infer(pipeline: &mut Pipeline, obs: &Observation) -> Result<PolicyOutput, Refusal> {
    let decoded = decode(obs)?;
    let input = decoded.input(obs)?;
    let step = pipeline
        .infer(&input.left, &input.right, &input.state)
        .map_err(refusal)?;
    Ok(step.to_output(obs.step))
}

fn micros_since_ns(t_ns: u64) -> u32 {
    u32::try_from(now_ns().saturating_sub(t_ns) / 1000).unwrap_or(u32::MAX)
}

/// A valid observation of `width × height` test images (the deterministic
/// [`crate::testimage::test_image`], JPEG-encoded at quality 90) at a reachable pose, for
/// tests and benches.
pub fn synthetic_observation(
    width: u32,
    height: u32,
    step: u64,
) -> Result<Observation, kubi_protocol::jpeg::JpegError> {
    use kubi_protocol::camera::Intrinsics;
    use kubi_protocol::messages::{NeckPose, RobotState, StereoFrame};
    let codec = JpegCodec::new(90)?;
    let l = crate::testimage::test_image(width, height, 0);
    let r = crate::testimage::test_image(width, height, 1);
    let (left_jpeg, right_jpeg) = codec.encode_stereo(&l, &r, width, height)?;
    let neck = NeckPose::new(0.15, 0.4);
    Ok(Observation {
        step,
        frame_stamp_ns: now_ns(),
        state: RobotState {
            step,
            ee_pose: [0.42, -0.18, 0.31, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.25],
            gripper: 0.25,
            neck,
            ..RobotState::default()
        },
        frame: StereoFrame {
            width,
            height,
            intrinsics: Intrinsics::zed_mini(width, height),
            baseline_m: 0.063,
            neck,
            left_jpeg,
            right_jpeg,
        },
    })
}
