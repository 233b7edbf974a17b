//! Typed publishers and subscribers.

use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use kubi_protocol::time::now_ns;
use kubi_protocol::{DropReason, Header, Message, decode, encode};

use crate::stats::{PublisherStats, SubscriberStats};
use crate::{LinkError, qos_of};

/// A typed publisher: encodes `M` in a versioned envelope with a per-publisher sequence number
/// and sends it with `M`'s QoS.
#[derive(Debug)]
pub struct Publisher<M: Message> {
    inner: zenoh::pubsub::Publisher<'static>,
    seq: AtomicU64,
    stats: Arc<PublisherStats>,
    _m: PhantomData<fn(M)>,
}

impl<M: Message> Publisher<M> {
    pub(crate) async fn declare(session: &zenoh::Session, key: &str) -> Result<Self, LinkError> {
        Self::declare_with(session, key, qos_of::<M>().congestion).await
    }

    /// [`Publisher::declare`] with the message class's congestion control replaced.
    pub(crate) async fn declare_with(
        session: &zenoh::Session,
        key: &str,
        congestion: zenoh::qos::CongestionControl,
    ) -> Result<Self, LinkError> {
        let q = qos_of::<M>();
        let inner = session
            .declare_publisher(key.to_owned())
            .congestion_control(congestion)
            .priority(q.priority)
            .express(q.express)
            .await
            .map_err(LinkError::Zenoh)?;
        Ok(Publisher {
            inner,
            seq: AtomicU64::new(0),
            stats: Arc::new(PublisherStats::default()),
            _m: PhantomData,
        })
    }

    /// Publish `msg`, stamped now.
    pub async fn put(&self, msg: &M) -> Result<Header, LinkError> {
        self.put_stamped(msg, now_ns()).await
    }

    /// Publish `msg` whose data was true at `stamp_ns` (e.g. the camera's capture time).
    pub async fn put_stamped(&self, msg: &M, stamp_ns: u64) -> Result<Header, LinkError> {
        let (header, bytes) = self.encode(msg, stamp_ns)?;
        let len = bytes.len();
        let sent = self.inner.put(bytes).await;
        self.account(header, len, sent)
    }

    /// Publish `msg` with an explicit sequence number and stamp: replay of a recording keeps the
    /// recorded numbering (gaps included), so references by sequence number (a gaze sample's
    /// `frame_seq`) still hold. The publisher's own numbering continues after `seq`.
    pub async fn put_as(&self, msg: &M, seq: u64, stamp_ns: u64) -> Result<Header, LinkError> {
        self.seq.fetch_max(seq.saturating_add(1), Ordering::Relaxed);
        let header = Header::new::<M>(seq, stamp_ns, now_ns());
        let bytes = match encode(msg, &header) {
            Ok(b) => b,
            Err(e) => {
                self.stats.encode_errors.fetch_add(1, Ordering::Relaxed);
                return Err(e.into());
            }
        };
        let len = bytes.len();
        let sent = self.inner.put(bytes).await;
        self.account(header, len, sent)
    }

    /// Blocking flavour of [`Publisher::put_stamped`], for control loops on plain threads.
    pub fn put_stamped_blocking(&self, msg: &M, stamp_ns: u64) -> Result<Header, LinkError> {
        use zenoh::Wait;
        let (header, bytes) = self.encode(msg, stamp_ns)?;
        let len = bytes.len();
        let sent = self.inner.put(bytes).wait();
        self.account(header, len, sent)
    }

    /// Count the outcome of one put.
    fn account(
        &self,
        header: Header,
        len: usize,
        sent: zenoh::Result<()>,
    ) -> Result<Header, LinkError> {
        match sent {
            Ok(()) => {
                self.stats.sent.fetch_add(1, Ordering::Relaxed);
                self.stats.bytes.fetch_add(len as u64, Ordering::Relaxed);
                Ok(header)
            }
            Err(e) => {
                self.stats.transport_errors.fetch_add(1, Ordering::Relaxed);
                Err(LinkError::Zenoh(e))
            }
        }
    }

    fn encode(&self, msg: &M, stamp_ns: u64) -> Result<(Header, Vec<u8>), LinkError> {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        let header = Header::new::<M>(seq, stamp_ns, now_ns());
        match encode(msg, &header) {
            Ok(b) => Ok((header, b)),
            Err(e) => {
                self.stats.encode_errors.fetch_add(1, Ordering::Relaxed);
                Err(e.into())
            }
        }
    }

    /// Counters of this publisher.
    pub fn stats(&self) -> &Arc<PublisherStats> {
        &self.stats
    }

    pub fn key(&self) -> String {
        self.inner.key_expr().to_string()
    }

    /// Whether this session knows of at least one subscriber matching the key (a put now would
    /// reach someone). Subscriptions take a moment to propagate after sessions connect.
    pub async fn is_matched(&self) -> Result<bool, LinkError> {
        Ok(self
            .inner
            .matching_status()
            .await
            .map_err(LinkError::Zenoh)?
            .matching())
    }

    /// Wait until [`Publisher::is_matched`] holds, or `timeout` passes. Returns whether it did.
    pub async fn wait_matched(&self, timeout: Duration) -> Result<bool, LinkError> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if self.is_matched().await? {
                return Ok(true);
            }
            if tokio::time::Instant::now() >= deadline {
                return Ok(false);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// A decoded message with its envelope.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<M> {
    pub header: Header,
    pub msg: M,
    /// When this process decoded it, ns since the UNIX epoch.
    pub recv_ns: u64,
    /// The key it arrived on.
    pub key: String,
}

/// How a subscriber hands messages to its reader.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// A bounded FIFO of this many messages; when full, the *oldest* is discarded and counted as
    /// [`DropReason::QueueFull`] (a fresh command or frame beats a stale one).
    Fifo(usize),
    /// Only the newest message is kept (`Fifo(1)`): for frames and state a reader samples.
    Latest,
}

impl Delivery {
    fn capacity(self) -> usize {
        match self {
            Delivery::Fifo(n) => n.max(1),
            Delivery::Latest => 1,
        }
    }
}

/// A typed subscriber. Decoding happens in Zenoh's callback; payloads that fail are counted by
/// reason in [`SubscriberStats::drops`] and never reach the reader. Read with
/// [`Subscriber::recv`] (async), [`Subscriber::recv_timeout`] (blocking) or
/// [`Subscriber::try_recv`].
#[derive(Debug)]
pub struct Subscriber<M: Message> {
    _inner: zenoh::pubsub::Subscriber<()>,
    rx: flume::Receiver<Received<M>>,
    stats: Arc<SubscriberStats>,
}

impl<M: Message> Subscriber<M> {
    pub(crate) async fn declare(
        session: &zenoh::Session,
        key: &str,
        delivery: Delivery,
    ) -> Result<Self, LinkError> {
        let (tx, rx) = flume::bounded::<Received<M>>(delivery.capacity());
        let stats = Arc::new(SubscriberStats::default());
        let cb_stats = stats.clone();
        let evict = rx.clone();
        let inner = session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                cb_stats
                    .bytes
                    .fetch_add(payload.len() as u64, Ordering::Relaxed);
                match decode::<M>(&payload) {
                    Ok((header, msg)) => {
                        cb_stats.note_seq(header.seq);
                        let mut item = Received {
                            header,
                            msg,
                            recv_ns: now_ns(),
                            key: sample.key_expr().to_string(),
                        };
                        loop {
                            match tx.try_send(item) {
                                Ok(()) => {
                                    cb_stats.received.fetch_add(1, Ordering::Relaxed);
                                    break;
                                }
                                Err(flume::TrySendError::Full(back)) => {
                                    item = back;
                                    if evict.try_recv().is_ok() {
                                        cb_stats.drops.record(DropReason::QueueFull);
                                    }
                                }
                                // Reader gone: nothing to deliver to.
                                Err(flume::TrySendError::Disconnected(_)) => break,
                            }
                        }
                    }
                    Err(e) => {
                        cb_stats.drops.record(e.reason());
                        tracing::debug!(key = %sample.key_expr(), error = %e, "dropped payload");
                    }
                }
            })
            .await
            .map_err(LinkError::Zenoh)?;
        Ok(Subscriber {
            _inner: inner,
            rx,
            stats,
        })
    }

    /// The next message (waits). `None` once the subscriber is closed.
    pub async fn recv(&self) -> Option<Received<M>> {
        self.rx.recv_async().await.ok()
    }

    /// The next message, waiting at most `timeout` (blocking the thread).
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Received<M>> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// A message if one is queued.
    pub fn try_recv(&self) -> Option<Received<M>> {
        self.rx.try_recv().ok()
    }

    /// Everything queued now, oldest first.
    pub fn drain(&self) -> Vec<Received<M>> {
        self.rx.drain().collect()
    }

    /// Counters of this subscriber.
    pub fn stats(&self) -> &Arc<SubscriberStats> {
        &self.stats
    }
}

/// One payload as it arrived, undecoded (for recorders and bridges that must see every byte).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    /// The key it arrived on.
    pub key: String,
    /// The payload exactly as sent (a kubi envelope, if the sender is well behaved).
    pub payload: Vec<u8>,
    /// When Zenoh handed it to this process, ns since the UNIX epoch.
    pub recv_ns: u64,
}

/// A subscription that hands every payload, undecoded, to a callback on Zenoh's thread. The
/// callback must return quickly and never block (push to a bounded queue and count what does
/// not fit). Dropping it undeclares the subscription.
#[derive(Debug)]
pub struct RawSubscriber {
    _inner: zenoh::pubsub::Subscriber<()>,
    key: String,
}

impl RawSubscriber {
    pub(crate) async fn declare<F>(
        session: &zenoh::Session,
        key: &str,
        callback: F,
    ) -> Result<Self, LinkError>
    where
        F: Fn(RawSample) + Send + Sync + 'static,
    {
        let inner = session
            .declare_subscriber(key.to_owned())
            .callback(move |sample| {
                callback(RawSample {
                    key: sample.key_expr().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    recv_ns: now_ns(),
                })
            })
            .await
            .map_err(LinkError::Zenoh)?;
        Ok(RawSubscriber {
            _inner: inner,
            key: key.to_owned(),
        })
    }

    /// The key expression subscribed to.
    pub fn key(&self) -> &str {
        &self.key
    }
}
