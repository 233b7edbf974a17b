//! # kubi-link — the typed Zenoh link
//!
//! For: opening Zenoh sessions configured for kubi (loopback peers for tests and demos, or
//! configured endpoints for real networks), and typed publishers, subscribers, queryables and
//! queries that encode and decode through `kubi-protocol`'s codec, apply each message kind's
//! QoS (frames drop under congestion; commands and e-stop block at real-time priority, express)
//! and count everything they drop, and why; raw (undecoded) subscriptions for recorders.
//!
//! Must not: define messages or their wire format (that is `kubi-protocol`), or hold robot,
//! operator or model logic. It is a separate crate so that the message types, codec and math
//! build, test and fuzz without Zenoh (a ~4 min build), and so that the transport can be
//! replaced without touching the vocabulary (the bridge pattern of copper-rs).

mod config;
mod pubsub;
mod query;
mod stats;

use std::time::Duration;

pub use config::{LinkConfig, SessionMode};
pub use pubsub::{Delivery, Publisher, RawSample, RawSubscriber, Received, Subscriber};
pub use query::{IncomingQuery, QueryError, QueryServer};
pub use stats::{PublisherStats, SubscriberStats};
/// Held for as long as a participant should be seen alive.
pub use zenoh::liveliness::LivelinessToken;

use kubi_protocol::{Message, QosClass};
use zenoh::qos::{CongestionControl, Priority};

/// Errors of the link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// A configuration kubi refuses before Zenoh sees it (e.g. an endpoint without a protocol).
    #[error("bad link configuration: {0}")]
    Config(String),
    /// Zenoh refused one configuration value.
    #[error("bad link configuration: {key} = {value}: {source}")]
    ConfigValue {
        key: String,
        value: String,
        #[source]
        source: zenoh::Error,
    },
    /// A Zenoh operation failed (open, declare, put, query, close).
    #[error("zenoh: {0}")]
    Zenoh(#[source] zenoh::Error),
    #[error(transparent)]
    Encode(#[from] kubi_protocol::EncodeError),
    #[error(transparent)]
    Name(#[from] kubi_protocol::keys::NameError),
}

/// The Zenoh settings for a protocol QoS class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ZenohQos {
    pub congestion: CongestionControl,
    pub priority: Priority,
    pub express: bool,
}

/// How each [`QosClass`] travels on Zenoh.
pub fn zenoh_qos(class: QosClass) -> ZenohQos {
    let (congestion, priority, express) = match class {
        QosClass::Stream => (CongestionControl::Drop, Priority::Data, false),
        QosClass::Telemetry => (CongestionControl::Drop, Priority::DataHigh, true),
        QosClass::Tracking => (CongestionControl::Drop, Priority::InteractiveHigh, true),
        QosClass::Control => (CongestionControl::Block, Priority::RealTime, true),
        QosClass::Query => (CongestionControl::Block, Priority::InteractiveLow, false),
    };
    ZenohQos {
        congestion,
        priority,
        express,
    }
}

/// QoS of a message type.
pub fn qos_of<M: Message>() -> ZenohQos {
    zenoh_qos(M::QOS)
}

/// An open Zenoh session with kubi's typed helpers.
#[derive(Debug, Clone)]
pub struct Link {
    session: zenoh::Session,
}

impl Link {
    /// Open a session with `config`.
    pub async fn open(config: &LinkConfig) -> Result<Link, LinkError> {
        let zc = config.to_zenoh()?;
        let session = zenoh::open(zc).await.map_err(LinkError::Zenoh)?;
        Ok(Link { session })
    }

    /// A loopback peer listening on an ephemeral port of 127.0.0.1, multicast scouting off.
    pub async fn loopback() -> Result<Link, LinkError> {
        Self::open(&LinkConfig::loopback()).await
    }

    /// The locators this session really listens on (the ephemeral port resolved), e.g.
    /// `tcp/127.0.0.1:40123`.
    pub async fn locators(&self) -> Vec<String> {
        self.session
            .info()
            .locators()
            .await
            .into_iter()
            .map(|l| l.to_string())
            .collect()
    }

    /// Ids of the peers this session is connected to.
    pub async fn peer_count(&self) -> usize {
        self.session.info().peers_zid().await.count()
    }

    /// Wait until at least `n` peers are connected, or `timeout` passes. Returns whether it
    /// happened.
    pub async fn wait_for_peers(&self, n: usize, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if self.peer_count().await >= n {
                return true;
            }
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// The underlying session, for what the typed layer does not cover.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Declare a typed publisher of `M` on `key`, with `M`'s QoS.
    pub async fn publisher<M: Message>(&self, key: &str) -> Result<Publisher<M>, LinkError> {
        Publisher::declare(&self.session, key).await
    }

    /// A publisher of `M` on `key`; with `lossless`, its puts wait under congestion instead of
    /// dropping (at the priority of `M`'s class): for lockstep runs, where a message lost to
    /// congestion would make the run differ from its seed's (telemetry, frames and tracking
    /// otherwise drop by design). A slow subscriber then slows the publisher down. Without
    /// `lossless` it is [`Link::publisher`].
    pub async fn publisher_lossless_if<M: Message>(
        &self,
        key: &str,
        lossless: bool,
    ) -> Result<Publisher<M>, LinkError> {
        let congestion = if lossless {
            CongestionControl::Block
        } else {
            qos_of::<M>().congestion
        };
        Publisher::declare_with(&self.session, key, congestion).await
    }

    /// Subscribe to `M` on `key` (a key expression; may contain wildcards).
    pub async fn subscribe<M: Message>(
        &self,
        key: &str,
        delivery: Delivery,
    ) -> Result<Subscriber<M>, LinkError> {
        Subscriber::declare(&self.session, key, delivery).await
    }

    /// Subscribe to raw payloads on `key`: `callback` sees every sample undecoded, on Zenoh's
    /// thread (see [`RawSubscriber`]). For recorders, which must count every message exactly.
    pub async fn subscribe_raw<F>(&self, key: &str, callback: F) -> Result<RawSubscriber, LinkError>
    where
        F: Fn(RawSample) + Send + Sync + 'static,
    {
        RawSubscriber::declare(&self.session, key, callback).await
    }

    /// Serve queries `Req` → `Rep` on `key`. Queries arrive on a bounded queue (see
    /// [`QueryServer`]), so a slow handler never blocks Zenoh's threads.
    pub async fn serve<Req: Message, Rep: Message>(
        &self,
        key: &str,
        capacity: usize,
    ) -> Result<QueryServer<Req, Rep>, LinkError> {
        QueryServer::declare(&self.session, key, capacity).await
    }

    /// Send one query and wait for the first valid reply.
    pub async fn query<Req: Message, Rep: Message>(
        &self,
        key: &str,
        request: &Req,
        timeout: Duration,
    ) -> Result<Received<Rep>, QueryError> {
        query::query(&self.session, key, request, timeout).await
    }

    /// Declare a liveliness token (visible to others while this session holds it).
    pub async fn liveliness_token(
        &self,
        key: &str,
    ) -> Result<zenoh::liveliness::LivelinessToken, LinkError> {
        self.session
            .liveliness()
            .declare_token(key.to_owned())
            .await
            .map_err(LinkError::Zenoh)
    }

    /// The liveliness tokens currently alive under `key_expr`.
    pub async fn alive(&self, key_expr: &str, timeout: Duration) -> Result<Vec<String>, LinkError> {
        let replies = self
            .session
            .liveliness()
            .get(key_expr.to_owned())
            .timeout(timeout)
            .await
            .map_err(LinkError::Zenoh)?;
        let mut keys = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                keys.push(sample.key_expr().to_string());
            }
        }
        keys.sort();
        keys.dedup();
        Ok(keys)
    }

    /// Close the session (undeclares everything it holds).
    pub async fn close(self) -> Result<(), LinkError> {
        self.session.close().await.map_err(LinkError::Zenoh)
    }
}
