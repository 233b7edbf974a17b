//! The recorder: subscribes to one robot's keys, queues every payload, and a writer thread
//! writes episodes to MCAP files (one file per episode).
//!
//! ```text
//! Zenoh callbacks ──(raw payload, never blocks)──▶ bounded queue ──▶ writer thread ──▶ episode file
//!   over budget? count a drop per topic, warn (≤ 1/s)     (messages and bytes)   decode, encode, write
//! kubi/<robot>/record/control ─┐
//! Recorder::start_episode/stop ┴──▶ the same queue, never dropped (so control stays in order with data)
//! ```
//!
//! Nothing is lost silently: every payload that arrives is counted as written, malformed,
//! dropped (queue over its message or byte budget: the disk or the writer cannot keep up),
//! outside an episode, or failed (the file could not be written). A stop keeps the episode open
//! for [`RecorderConfig::stop_linger`] to take in what was captured before the stop but is still
//! on its way.
//!
//! Must not: block in a Zenoh callback (a full queue drops and counts instead), publish on
//! the robot's keys, or lay out channels itself (the writer does).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kubi_link::{Link, RawSample, RawSubscriber};
use kubi_protocol::decode;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{EpisodeInfo, Outcome, RecordControl};
use kubi_protocol::time::now_ns;
use kubi_protocol::wire::peek_header;
use kubi_robot_model::RobotModel;

use super::writer::{EpisodeMeta, EpisodeSummary, EpisodeWriter, WriterOptions, Written};
use super::{RecordError, Topic};

/// How a recorder runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// The robot whose keys are recorded.
    pub robot: String,
    /// Folder for the episode files (created if missing).
    pub out_dir: PathBuf,
    /// Most payloads waiting for the writer.
    pub queue_messages: usize,
    /// Most bytes waiting for the writer.
    pub queue_bytes: usize,
    pub writer: WriterOptions,
    /// Written into every file's metadata.
    pub software_version: String,
    /// How long an episode stays open after a stop for messages captured before it.
    pub stop_linger: Duration,
    /// Take start/stop from `kubi/<robot>/record/control` too (besides [`Recorder::start_episode`]).
    pub listen_for_control: bool,
    /// The recorded robot's body: where `/tf` puts the neck, the cameras and the arm.
    pub model: RobotModel,
}

impl RecorderConfig {
    /// Defaults for `robot` writing into `out_dir`: a queue of 2048 messages / 64 MiB (about
    /// 10 s of the live stream, 2×30 Hz 1280×720 JPEG + 125 Hz state + 90 Hz gaze: 5.7 MB/s and
    /// 245 messages/s, see docs/benchmarks.md), chunks flushed every second, 0.5 s stop linger,
    /// the simulated robot's body ([`RobotModel::desk`]; see [`RecorderConfig::with_model`]).
    pub fn new(robot: &str, out_dir: impl Into<PathBuf>) -> Self {
        RecorderConfig {
            robot: robot.to_owned(),
            out_dir: out_dir.into(),
            queue_messages: 2048,
            queue_bytes: 64 << 20,
            writer: WriterOptions::default(),
            software_version: super::default_software_version(),
            stop_linger: Duration::from_millis(500),
            listen_for_control: true,
            model: RobotModel::desk(),
        }
    }

    /// Record a robot with this body (its `/tf` uses `model`'s geometry).
    pub fn with_model(mut self, model: RobotModel) -> Self {
        self.model = model;
        self
    }
}

/// Counts of one topic since the recorder started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Payloads that arrived.
    pub received: u64,
    /// Written into an episode.
    pub written: u64,
    /// Not a valid message (counted, not written).
    pub malformed: u64,
    /// Dropped because the queue was over budget (the writer or the disk fell behind).
    pub dropped: u64,
    /// Arrived while no episode was open.
    pub outside_episode: u64,
    /// Could not be written (the file failed).
    pub write_failed: u64,
}

impl TopicCounts {
    /// Payloads accounted for by the writer (all of `received` once the queue is empty).
    pub fn settled(&self) -> u64 {
        self.written + self.malformed + self.dropped + self.outside_episode + self.write_failed
    }
}

/// A snapshot of the recorder.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecorderReport {
    /// Per topic, indexed by [`Topic::index`].
    pub topics: [TopicCounts; Topic::COUNT],
    /// Bytes of payload written into episode files.
    pub payload_bytes: u64,
    /// Most bytes that waited in the queue at once.
    pub queue_high_water_bytes: usize,
    /// Payloads waiting now.
    pub queued: usize,
    /// The file being written, if an episode is open.
    pub recording: Option<PathBuf>,
    /// Finished episodes, oldest first.
    pub episodes: Vec<EpisodeSummary>,
    /// Control payloads that failed to decode.
    pub control_malformed: u64,
    /// Write failures, as text.
    pub errors: Vec<String>,
}

impl RecorderReport {
    pub fn topic(&self, t: Topic) -> &TopicCounts {
        &self.topics[t.index()]
    }
    pub fn total_dropped(&self) -> u64 {
        self.topics.iter().map(|t| t.dropped).sum()
    }
    pub fn total_written(&self) -> u64 {
        self.topics.iter().map(|t| t.written).sum()
    }
}

/// What the recorder tells whoever listens (the CLI prints these).
#[derive(Debug, Clone, PartialEq)]
pub enum RecorderEvent {
    Started(PathBuf),
    Finished(Box<EpisodeSummary>),
    /// The queue is dropping: the writer or the disk cannot keep up (at most one a second).
    Dropping {
        topic: Topic,
        total_dropped: u64,
    },
    Failed(String),
}

enum Job {
    Data {
        topic: Topic,
        payload: Vec<u8>,
        recv_ns: u64,
    },
    Start(EpisodeInfo),
    Stop(Outcome, u64),
    Shutdown,
}

#[derive(Default)]
struct PerTopic([AtomicU64; Topic::COUNT]);

impl PerTopic {
    fn add(&self, t: Topic) -> u64 {
        self.0[t.index()].fetch_add(1, Ordering::Relaxed) + 1
    }
    fn get(&self, t: Topic) -> u64 {
        self.0[t.index()].load(Ordering::Relaxed)
    }
    fn all(&self) -> [u64; Topic::COUNT] {
        std::array::from_fn(|i| self.0[i].load(Ordering::Relaxed))
    }
}

#[derive(Default)]
struct Shared {
    received: PerTopic,
    written: PerTopic,
    malformed: PerTopic,
    dropped: PerTopic,
    outside: PerTopic,
    failed: PerTopic,
    queued_msgs: AtomicUsize,
    queued_bytes: AtomicUsize,
    high_water: AtomicUsize,
    payload_bytes: AtomicU64,
    control_malformed: AtomicU64,
    last_warn_ns: AtomicU64,
    recording: Mutex<Option<PathBuf>>,
    episodes: Mutex<Vec<EpisodeSummary>>,
    errors: Mutex<Vec<String>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A running recorder. Stop it with [`Recorder::finish`] (an open episode is closed with outcome
/// unknown).
#[derive(Debug)]
pub struct Recorder {
    subscriptions: Vec<RawSubscriber>,
    tx: flume::Sender<Job>,
    events: flume::Receiver<RecorderEvent>,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    robot: String,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shared").finish_non_exhaustive()
    }
}

impl Recorder {
    /// Subscribe to `cfg.robot`'s keys on `link` and start the writer thread. No episode is open
    /// until a start arrives (from the control key or [`Recorder::start_episode`]).
    pub async fn start(link: &Link, cfg: RecorderConfig) -> Result<Recorder, RecordError> {
        let keys = RobotKeys::new(&cfg.robot)?;
        std::fs::create_dir_all(&cfg.out_dir).map_err(|e| RecordError::io(&cfg.out_dir, e))?;
        let (tx, rx) = flume::unbounded::<Job>();
        let (etx, erx) = flume::bounded::<RecorderEvent>(1024);
        let shared = Arc::new(Shared::default());
        let thread = {
            let shared = shared.clone();
            let etx = etx.clone();
            let thread_cfg = cfg.clone();
            std::thread::Builder::new()
                .name(format!("kubi-record-{}", cfg.robot))
                .spawn(move || writer_thread(thread_cfg, rx, shared, etx))
                .map_err(|e| RecordError::io(&cfg.out_dir, e))?
        };
        let mut subscriptions = Vec::new();
        for topic in Topic::ALL {
            let shared = shared.clone();
            let tx = tx.clone();
            let etx = etx.clone();
            let (max_msgs, max_bytes) = (cfg.queue_messages.max(1), cfg.queue_bytes.max(1));
            let sub = link
                .subscribe_raw(&topic.key(&keys), move |s: RawSample| {
                    enqueue(&shared, &tx, &etx, topic, s, max_msgs, max_bytes)
                })
                .await?;
            subscriptions.push(sub);
        }
        if cfg.listen_for_control {
            let shared = shared.clone();
            let tx = tx.clone();
            let sub = link
                .subscribe_raw(&keys.record_control(), move |s: RawSample| {
                    match decode::<RecordControl>(&s.payload) {
                        Ok((_, RecordControl::Start(info))) => {
                            let _ = tx.send(Job::Start(info));
                        }
                        Ok((_, RecordControl::Stop { outcome })) => {
                            let _ = tx.send(Job::Stop(outcome, s.recv_ns));
                        }
                        Err(e) => {
                            shared.control_malformed.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!(error = %e, "malformed record control message");
                        }
                    }
                })
                .await?;
            subscriptions.push(sub);
        }
        Ok(Recorder {
            subscriptions,
            tx,
            events: erx,
            shared,
            thread: Some(thread),
            robot: cfg.robot,
        })
    }

    pub fn robot(&self) -> &str {
        &self.robot
    }

    /// Open a new episode (closing an open one with outcome unknown). Ordered with the data:
    /// what arrives after this call goes into the new episode.
    pub fn start_episode(&self, info: EpisodeInfo) -> Result<(), RecordError> {
        self.tx
            .send(Job::Start(info))
            .map_err(|_| RecordError::WriterGone)
    }

    /// Close the open episode with `outcome` (after the stop linger).
    pub fn stop_episode(&self, outcome: Outcome) -> Result<(), RecordError> {
        self.tx
            .send(Job::Stop(outcome, now_ns()))
            .map_err(|_| RecordError::WriterGone)
    }

    /// The recorder's events (episode started / finished, drops, failures).
    pub fn events(&self) -> flume::Receiver<RecorderEvent> {
        self.events.clone()
    }

    /// A snapshot of the counters.
    pub fn report(&self) -> RecorderReport {
        report(&self.shared)
    }

    /// Undeclare the subscriptions, write out what is queued, close an open episode (outcome of
    /// a pending stop, else unknown) and stop the writer thread. Blocks until the file is closed.
    pub fn finish(mut self) -> Result<RecorderReport, RecordError> {
        self.subscriptions.clear();
        let _ = self.tx.send(Job::Shutdown);
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| RecordError::WriterGone)?;
        }
        Ok(report(&self.shared))
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.subscriptions.clear();
        let _ = self.tx.send(Job::Shutdown);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn report(s: &Shared) -> RecorderReport {
    let topics = std::array::from_fn(|i| {
        let t = Topic::ALL[i];
        TopicCounts {
            received: s.received.get(t),
            written: s.written.get(t),
            malformed: s.malformed.get(t),
            dropped: s.dropped.get(t),
            outside_episode: s.outside.get(t),
            write_failed: s.failed.get(t),
        }
    });
    RecorderReport {
        topics,
        payload_bytes: s.payload_bytes.load(Ordering::Relaxed),
        queue_high_water_bytes: s.high_water.load(Ordering::Relaxed),
        queued: s.queued_msgs.load(Ordering::Relaxed),
        recording: lock(&s.recording).clone(),
        episodes: lock(&s.episodes).clone(),
        control_malformed: s.control_malformed.load(Ordering::Relaxed),
        errors: lock(&s.errors).clone(),
    }
}

/// Zenoh's callback: reserve room in the queue or count a drop. Never blocks.
fn enqueue(
    shared: &Shared,
    tx: &flume::Sender<Job>,
    events: &flume::Sender<RecorderEvent>,
    topic: Topic,
    s: RawSample,
    max_msgs: usize,
    max_bytes: usize,
) {
    shared.received.add(topic);
    let len = s.payload.len();
    let msgs = shared.queued_msgs.fetch_add(1, Ordering::AcqRel);
    let bytes = shared.queued_bytes.fetch_add(len, Ordering::AcqRel);
    if msgs >= max_msgs || bytes.saturating_add(len) > max_bytes {
        shared.queued_msgs.fetch_sub(1, Ordering::AcqRel);
        shared.queued_bytes.fetch_sub(len, Ordering::AcqRel);
        let total = shared.dropped.add(topic);
        let now = now_ns();
        let last = shared.last_warn_ns.load(Ordering::Relaxed);
        if now.saturating_sub(last) >= 1_000_000_000
            && shared
                .last_warn_ns
                .compare_exchange(last, now, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            let all: u64 = shared.dropped.all().iter().sum();
            tracing::warn!(
                topic = topic.name(),
                dropped = all,
                "recorder queue full (the writer or the disk cannot keep up): dropping and counting"
            );
            let _ = events.try_send(RecorderEvent::Dropping {
                topic,
                total_dropped: total,
            });
        }
        return;
    }
    shared
        .high_water
        .fetch_max(bytes.saturating_add(len), Ordering::Relaxed);
    let job = Job::Data {
        topic,
        payload: s.payload,
        recv_ns: s.recv_ns,
    };
    if tx.send(job).is_err() {
        // The writer is gone (shutting down): nothing will write it.
        shared.queued_msgs.fetch_sub(1, Ordering::AcqRel);
        shared.queued_bytes.fetch_sub(len, Ordering::AcqRel);
        shared.failed.add(topic);
    }
}

struct Open {
    writer: EpisodeWriter,
    drops_at_start: [u64; Topic::COUNT],
    /// Outcome, stop time (ns) and when to close.
    stopping: Option<(Outcome, u64, Instant)>,
}

/// `YYYYmmddTHHMMSSZ` of a UNIX time in ns (UTC, proleptic Gregorian).
pub fn utc_stamp(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

fn create_episode(
    cfg: &RecorderConfig,
    info: EpisodeInfo,
    index: &mut u32,
) -> Result<EpisodeWriter, RecordError> {
    let start_ns = now_ns();
    let meta = EpisodeMeta {
        robot: cfg.robot.clone(),
        info,
        software_version: cfg.software_version.clone(),
        start_ns,
        model: cfg.model,
    };
    loop {
        *index += 1;
        let path: PathBuf = cfg.out_dir.join(format!(
            "{}-{}-{:03}.mcap",
            cfg.robot,
            utc_stamp(start_ns),
            index
        ));
        match EpisodeWriter::create(&path, meta.clone(), &cfg.writer) {
            Err(RecordError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::AlreadyExists && *index < 100_000 =>
            {
                continue;
            }
            other => return other,
        }
    }
}

fn writer_thread(
    cfg: RecorderConfig,
    rx: flume::Receiver<Job>,
    shared: Arc<Shared>,
    events: flume::Sender<RecorderEvent>,
) {
    let mut open: Option<Open> = None;
    // After a write failure, data is counted as failed until the next start.
    let mut broken = false;
    let mut index = 0u32;
    let fail = |shared: &Shared, events: &flume::Sender<RecorderEvent>, e: String| {
        tracing::error!(error = %e, "recording failed");
        lock(&shared.errors).push(e.clone());
        let _ = events.try_send(RecorderEvent::Failed(e));
    };
    let close =
        |o: Open, outcome: Outcome, shared: &Shared, events: &flume::Sender<RecorderEvent>| {
            let drops_now = shared.dropped.all();
            let drops: [u64; Topic::COUNT] =
                std::array::from_fn(|i| drops_now[i].saturating_sub(o.drops_at_start[i]));
            let path = o.writer.path().to_owned();
            *lock(&shared.recording) = None;
            match o.writer.finish(outcome, now_ns(), drops) {
                Ok(summary) => {
                    lock(&shared.episodes).push(summary.clone());
                    let _ = events.try_send(RecorderEvent::Finished(Box::new(summary)));
                }
                Err(e) => fail(shared, events, format!("closing {}: {e}", path.display())),
            }
        };
    loop {
        let timeout = match open.as_ref().and_then(|o| o.stopping) {
            Some((_, _, at)) => at.saturating_duration_since(Instant::now()),
            None => Duration::from_millis(200),
        };
        match rx.recv_timeout(timeout) {
            Ok(Job::Data {
                topic,
                payload,
                recv_ns,
            }) => {
                shared.queued_msgs.fetch_sub(1, Ordering::AcqRel);
                shared
                    .queued_bytes
                    .fetch_sub(payload.len(), Ordering::AcqRel);
                let Some(o) = open.as_mut() else {
                    if broken {
                        shared.failed.add(topic);
                    } else {
                        shared.outside.add(topic);
                    }
                    continue;
                };
                if let Some((_, stop_ns, _)) = o.stopping {
                    // Closing: only what was captured before the stop belongs to the episode.
                    if peek_header(&payload).is_ok_and(|(h, _)| h.stamp_ns > stop_ns) {
                        shared.outside.add(topic);
                        continue;
                    }
                }
                match o.writer.write_payload(topic, &payload, recv_ns) {
                    Ok(Written::Ok) => {
                        shared.written.add(topic);
                        shared
                            .payload_bytes
                            .fetch_add(payload.len() as u64, Ordering::Relaxed);
                    }
                    Ok(Written::Malformed(e)) => {
                        shared.malformed.add(topic);
                        tracing::debug!(topic = topic.name(), error = %e, "malformed payload");
                    }
                    Err(e) => {
                        shared.failed.add(topic);
                        let path = o.writer.path().display().to_string();
                        fail(&shared, &events, format!("writing {path}: {e}"));
                        // Dropping the writer closes what can be closed; the file is repairable.
                        open = None;
                        *lock(&shared.recording) = None;
                        broken = true;
                    }
                }
            }
            Ok(Job::Start(info)) => {
                if let Some(o) = open.take() {
                    let outcome = o.stopping.map(|s| s.0).unwrap_or_default();
                    close(o, outcome, &shared, &events);
                }
                match create_episode(&cfg, info, &mut index) {
                    Ok(writer) => {
                        broken = false;
                        let path = writer.path().to_owned();
                        *lock(&shared.recording) = Some(path.clone());
                        tracing::info!(path = %path.display(), "episode started");
                        let _ = events.try_send(RecorderEvent::Started(path));
                        open = Some(Open {
                            writer,
                            drops_at_start: shared.dropped.all(),
                            stopping: None,
                        });
                    }
                    Err(e) => {
                        broken = true;
                        fail(&shared, &events, format!("starting an episode: {e}"));
                    }
                }
            }
            Ok(Job::Stop(outcome, at_ns)) => {
                if let Some(o) = open.as_mut() {
                    o.stopping = Some((outcome, at_ns, Instant::now() + cfg.stop_linger));
                }
                broken = false;
            }
            Ok(Job::Shutdown) | Err(flume::RecvTimeoutError::Disconnected) => {
                if let Some(o) = open.take() {
                    let outcome = o.stopping.map(|s| s.0).unwrap_or_default();
                    close(o, outcome, &shared, &events);
                }
                break;
            }
            Err(flume::RecvTimeoutError::Timeout) => {}
        }
        if let Some(o) = open.as_mut() {
            match o.stopping {
                Some((outcome, _, at)) if Instant::now() >= at => {
                    if let Some(o) = open.take() {
                        close(o, outcome, &shared, &events);
                    }
                }
                _ => {
                    if let Err(e) = o.writer.maybe_flush() {
                        let path = o.writer.path().display().to_string();
                        fail(&shared, &events, format!("flushing {path}: {e}"));
                        open = None;
                        *lock(&shared.recording) = None;
                        broken = true;
                    }
                }
            }
        }
    }
}

/// The `.mcap` files in `dir`, sorted by name.
pub fn episode_files(dir: &Path) -> Result<Vec<PathBuf>, RecordError> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| RecordError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_are_right() {
        assert_eq!(utc_stamp(0), "19700101T000000Z");
        // 2024-02-29 12:34:56 UTC = 1709210096 s.
        assert_eq!(utc_stamp(1_709_210_096_000_000_000), "20240229T123456Z");
        // 2000-03-01 00:00:00 UTC = 951868800 s.
        assert_eq!(utc_stamp(951_868_800_999_999_999), "20000301T000000Z");
    }
}

#[cfg(test)]
mod queue_tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_and_counts_and_never_blocks() {
        let shared = Shared::default();
        let (tx, rx) = flume::unbounded();
        let (etx, erx) = flume::bounded(4);
        let sample = |n: usize| RawSample {
            key: "kubi/x/state".into(),
            payload: vec![0; n],
            recv_ns: 1,
        };
        // Budget: 3 messages or 100 bytes.
        for _ in 0..5 {
            enqueue(&shared, &tx, &etx, Topic::State, sample(10), 3, 100);
        }
        enqueue(&shared, &tx, &etx, Topic::Stereo, sample(1000), 10, 100);
        let r = report(&shared);
        assert_eq!(r.topic(Topic::State).received, 5);
        assert_eq!(r.topic(Topic::State).dropped, 2);
        assert_eq!(r.topic(Topic::Stereo).dropped, 1);
        assert_eq!(r.queued, 3);
        assert_eq!(rx.len(), 3);
        assert!(matches!(erx.try_recv(), Ok(RecorderEvent::Dropping { .. })));
        // Room again once the writer takes some.
        drop(rx.recv().unwrap());
        shared.queued_msgs.fetch_sub(1, Ordering::AcqRel);
        shared.queued_bytes.fetch_sub(10, Ordering::AcqRel);
        enqueue(&shared, &tx, &etx, Topic::State, sample(10), 3, 100);
        assert_eq!(report(&shared).topic(Topic::State).dropped, 2);
    }
}
