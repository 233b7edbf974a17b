//! Replay: publish a recording back onto Zenoh, at the recorded pace or faster, so that the
//! operator app, a recorder or the inference server can be driven from it.
//!
//! A reader thread rebuilds the typed messages (frames from their three channels) and puts
//! them in capture-time order through a small reordering window; the async side paces them by
//! their capture stamps and publishes each with its recorded sequence number (and, unless
//! restamped, its recorded stamp) on the robot's keys with the usual QoS.
//!
//! Safety: a recording holds teleop commands, mode requests and e-stops. Replay refuses to run
//! while a robot agent of the same name is alive on the network (replay under another name
//! with [`ReplayConfig::robot`]).
//!
//! Must not: write or change recordings, or publish while a live robot of the same name is
//! there unless told to.

use std::collections::{BTreeMap, BinaryHeap};
use std::path::Path;
use std::time::{Duration, Instant};

use kubi_link::{Link, Publisher};
use kubi_protocol::Message;
use kubi_protocol::keys::RobotKeys;
use kubi_protocol::messages::{
    EStop, EpisodeInfo, GazeSample, HeadPose, ModeRequest, OperatorMode, Outcome, RecordControl,
    RobotState, StereoFrame, TeleopCommand,
};
use kubi_protocol::time::now_ns;

use super::reader::{EpisodeReader, ReadReport, Recorded};
use super::{RecordError, Topic, meta};

/// How to replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Speed factor against the recorded pace (1 = as recorded, 4 = four times faster);
    /// 0 = as fast as it goes.
    pub rate: f64,
    /// Publish under this robot name instead of the recorded one.
    pub robot: Option<String>,
    /// Shift every stamp so that the first message is stamped now (for consumers that measure
    /// latency against their clock). Off: the recorded capture stamps go out unchanged.
    pub restamp: bool,
    /// Publish a record-control start (with the recording's episode metadata) before the first
    /// message and a stop (with its outcome) after the last, so a recorder listening records
    /// the same episode.
    pub control: bool,
    /// Wait up to this long for subscribers before the first message.
    pub wait_for_subscribers: Duration,
    /// Replay even though a robot agent of that name is alive (it would act on the commands).
    pub allow_live_robot: bool,
    /// Pause after the last message (and after the stop) so that what is still queued in the
    /// session reaches the subscribers before the stop or before the session closes.
    pub drain: Duration,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            rate: 1.0,
            robot: None,
            restamp: false,
            control: false,
            wait_for_subscribers: Duration::from_secs(3),
            allow_live_robot: false,
            drain: Duration::from_millis(300),
        }
    }
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayReport {
    pub robot: String,
    /// Messages published, per topic ([`Topic::index`]).
    pub published: [u64; Topic::COUNT],
    /// Messages the link refused (transport closed), per topic.
    pub failed: [u64; Topic::COUNT],
    /// Capture-time span of the recording (s).
    pub recorded_s: f64,
    /// Wall time the replay took (s).
    pub wall_s: f64,
    /// Topics that had no subscriber when publishing began.
    pub unmatched: Vec<Topic>,
    /// What reading the file found (undecodable messages, incomplete frames, truncation).
    pub read: ReadReport,
}

impl ReplayReport {
    pub fn total_published(&self) -> u64 {
        self.published.iter().sum()
    }
}

/// Capture-time ordering of the reader's output: the smallest stamp first, file order on ties.
struct Pending {
    stamp: u64,
    order: u64,
    item: Recorded,
}

impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        (self.stamp, self.order) == (o.stamp, o.order)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.stamp, o.order).cmp(&(self.stamp, self.order))
    }
}

enum Item {
    Start(BTreeMap<String, String>),
    End(BTreeMap<String, String>),
    Message(Recorded),
    Done(Result<ReadReport, RecordError>),
}

/// How far out of capture order messages can be in the file (they are written in arrival
/// order; capture-to-arrival latency differs between kinds). Larger gaps are published as they
/// come.
const REORDER_WINDOW_NS: u64 = 2_000_000_000;

fn read_thread(path: &Path, tx: &flume::Sender<Item>) -> Result<ReadReport, RecordError> {
    let reader = EpisodeReader::open(path)?;
    let mut heap = BinaryHeap::new();
    let mut order = 0u64;
    let mut newest = 0u64;
    let send = |i: Item| tx.send(i).is_ok();
    let report = reader.messages_and_metadata(
        |m| {
            if m.name == meta::EPISODE {
                send(Item::Start(m.metadata.clone()));
            } else if m.name == meta::EPISODE_END {
                send(Item::End(m.metadata.clone()));
            }
        },
        |r, _recv| {
            let stamp = r.header().stamp_ns;
            newest = newest.max(stamp);
            order += 1;
            heap.push(Pending {
                stamp,
                order,
                item: r,
            });
            while heap
                .peek()
                .is_some_and(|p| newest.saturating_sub(p.stamp) > REORDER_WINDOW_NS)
            {
                if let Some(p) = heap.pop() {
                    send(Item::Message(p.item));
                }
            }
        },
    )?;
    while let Some(p) = heap.pop() {
        send(Item::Message(p.item));
    }
    Ok(report)
}

struct Publishers {
    stereo: Publisher<StereoFrame>,
    state: Publisher<RobotState>,
    command: Publisher<TeleopCommand>,
    gaze: Publisher<GazeSample>,
    head: Publisher<HeadPose>,
    mode: Publisher<ModeRequest>,
    estop: Publisher<EStop>,
}

impl Publishers {
    async fn declare(link: &Link, keys: &RobotKeys) -> Result<Self, RecordError> {
        Ok(Publishers {
            stereo: link.publisher(&keys.stereo()).await?,
            state: link.publisher(&keys.state()).await?,
            command: link.publisher(&keys.command()).await?,
            gaze: link.publisher(&keys.gaze()).await?,
            head: link.publisher(&keys.head()).await?,
            mode: link.publisher(&keys.mode()).await?,
            estop: link.publisher(&keys.estop()).await?,
        })
    }

    async fn matched(&self, t: Topic) -> bool {
        let r = match t {
            Topic::Stereo => self.stereo.is_matched().await,
            Topic::State => self.state.is_matched().await,
            Topic::Command => self.command.is_matched().await,
            Topic::Gaze => self.gaze.is_matched().await,
            Topic::Head => self.head.is_matched().await,
            Topic::Mode => self.mode.is_matched().await,
            Topic::EStop => self.estop.is_matched().await,
        };
        r.unwrap_or(false)
    }

    async fn put(&self, r: &Recorded, offset: i128) -> Result<(), kubi_link::LinkError> {
        async fn go<M: Message>(
            p: &Publisher<M>,
            h: &kubi_protocol::Header,
            m: &M,
            offset: i128,
        ) -> Result<(), kubi_link::LinkError> {
            let stamp = (i128::from(h.stamp_ns) + offset).clamp(0, i128::from(u64::MAX)) as u64;
            p.put_as(m, h.seq, stamp).await.map(|_| ())
        }
        match r {
            Recorded::Frame(h, m) => go(&self.stereo, h, m, offset).await,
            Recorded::State(h, m) => go(&self.state, h, m, offset).await,
            Recorded::Command(h, m) => go(&self.command, h, m, offset).await,
            Recorded::Gaze(h, m) => go(&self.gaze, h, m, offset).await,
            Recorded::Head(h, m) => go(&self.head, h, m, offset).await,
            Recorded::Mode(h, m) => go(&self.mode, h, m, offset).await,
            Recorded::EStop(h, m) => go(&self.estop, h, m, offset).await,
        }
    }
}

/// The episode start a recording's `kubi.episode` metadata describes.
pub fn episode_info(meta: &BTreeMap<String, String>) -> EpisodeInfo {
    let get = |k: &str| meta.get(k).cloned().unwrap_or_default();
    EpisodeInfo {
        task: get("task"),
        apple_position: meta
            .get("apple_position")
            .and_then(|s| serde_json::from_str::<[f64; 3]>(s).ok()),
        operator_mode: OperatorMode::from_name(&get("operator_mode")).unwrap_or_default(),
        notes: get("notes"),
    }
}

/// Replay the recording at `path` on `link`.
pub async fn replay(
    link: &Link,
    path: &Path,
    cfg: &ReplayConfig,
) -> Result<ReplayReport, RecordError> {
    if !(cfg.rate >= 0.0 && cfg.rate.is_finite()) {
        return Err(RecordError::Format(format!(
            "rate must be a finite number ≥ 0, not {}",
            cfg.rate
        )));
    }
    let (tx, rx) = flume::bounded::<Item>(64);
    let file = path.to_owned();
    let reader = std::thread::Builder::new()
        .name("kubi-replay-read".into())
        .spawn(move || {
            let r = read_thread(&file, &tx);
            let _ = tx.send(Item::Done(r));
        })
        .map_err(|e| RecordError::io(path, e))?;

    // The episode's start metadata comes first in a kubi recording.
    let mut first = rx.recv_async().await.ok();
    if matches!(first, Some(Item::Done(Err(_))))
        && let Some(Item::Done(Err(e))) = first.take()
    {
        let _ = reader.join();
        return Err(e);
    }
    let start_meta = match &first {
        Some(Item::Start(m)) => {
            let m = m.clone();
            first = None;
            Some(m)
        }
        _ => None,
    };
    let robot = match (&cfg.robot, start_meta.as_ref().and_then(|m| m.get("robot"))) {
        (Some(r), _) => r.clone(),
        (None, Some(r)) => r.clone(),
        (None, None) => {
            return Err(RecordError::Format(format!(
                "{} names no robot (no kubi.episode metadata): pass one",
                path.display()
            )));
        }
    };
    let keys = RobotKeys::new(&robot)?;
    if !cfg.allow_live_robot {
        let alive = link
            .alive(&keys.alive(), Duration::from_millis(500))
            .await?;
        if !alive.is_empty() {
            return Err(RecordError::Format(format!(
                "a robot agent {robot:?} is alive on this network and would act on the recorded \
                 commands: replay under another name"
            )));
        }
    }
    let pubs = Publishers::declare(link, &keys).await?;
    let control = if cfg.control {
        Some(
            link.publisher::<RecordControl>(&keys.record_control())
                .await?,
        )
    } else {
        None
    };

    // Wait for subscribers (a recorder subscribes to every topic; an operator app to some).
    let deadline = tokio::time::Instant::now() + cfg.wait_for_subscribers;
    let mut unmatched: Vec<Topic> = Topic::ALL.to_vec();
    loop {
        let mut still = Vec::new();
        for t in unmatched {
            if !pubs.matched(t).await {
                still.push(t);
            }
        }
        unmatched = still;
        let control_ok = match &control {
            Some(c) => c.is_matched().await.unwrap_or(false),
            None => true,
        };
        if (unmatched.is_empty() && control_ok) || tokio::time::Instant::now() >= deadline {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    if let Some(c) = &control {
        let info = start_meta.as_ref().map(episode_info).unwrap_or_default();
        c.put(&RecordControl::Start(info)).await?;
        // Let the recorder open its file before the data (control and data travel on different
        // priorities).
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    let mut report = ReplayReport {
        robot: robot.clone(),
        unmatched,
        ..Default::default()
    };
    let mut end_meta = None;
    let mut read_result = None;
    let t0 = Instant::now();
    let mut first_stamp: Option<u64> = None;
    let mut last_stamp = 0u64;
    let mut offset: i128 = 0;
    loop {
        let item = match first.take() {
            Some(i) => i,
            None => match rx.recv_async().await {
                Ok(i) => i,
                Err(_) => break,
            },
        };
        match item {
            Item::Start(_) => {}
            Item::End(m) => end_meta = Some(m),
            Item::Done(r) => {
                read_result = Some(r);
                break;
            }
            Item::Message(r) => {
                let stamp = r.header().stamp_ns;
                let s0 = *first_stamp.get_or_insert_with(|| {
                    if cfg.restamp {
                        offset = i128::from(now_ns()) - i128::from(stamp);
                    }
                    stamp
                });
                last_stamp = last_stamp.max(stamp);
                if cfg.rate > 0.0 {
                    let due =
                        Duration::from_secs_f64(stamp.saturating_sub(s0) as f64 / 1e9 / cfg.rate);
                    let now = t0.elapsed();
                    if due > now {
                        tokio::time::sleep(due - now).await;
                    }
                }
                let t = r.topic();
                match pubs.put(&r, offset).await {
                    Ok(()) => report.published[t.index()] += 1,
                    Err(e) => {
                        report.failed[t.index()] += 1;
                        tracing::warn!(topic = t.name(), error = %e, "replay publish failed");
                    }
                }
            }
        }
    }
    let _ = reader.join();
    report.wall_s = t0.elapsed().as_secs_f64();
    report.recorded_s = first_stamp
        .map(|s0| last_stamp.saturating_sub(s0) as f64 / 1e9)
        .unwrap_or(0.0);
    report.read = match read_result {
        Some(r) => r?,
        None => return Err(RecordError::Format("the replay reader stopped".into())),
    };
    // Let the last messages leave before the stop (which travels at a higher priority and could
    // overtake them) and before the caller closes the session (which discards what is queued).
    tokio::time::sleep(cfg.drain).await;
    if let Some(c) = &control {
        let outcome = end_meta
            .as_ref()
            .and_then(|m| m.get("outcome"))
            .and_then(|o| Outcome::from_name(o))
            .unwrap_or_default();
        c.put(&RecordControl::Stop { outcome }).await?;
        tokio::time::sleep(cfg.drain).await;
    }
    Ok(report)
}
