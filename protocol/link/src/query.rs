//! Typed request/reply (the inference server's queryable and the robot's query).

use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use kubi_protocol::time::now_ns;
use kubi_protocol::{DecodeError, DropReason, Header, Message, decode, encode};

use crate::pubsub::Received;
use crate::stats::SubscriberStats;
use crate::{LinkError, qos_of};

/// Why a query got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error("no reply within {0:?} (is the server up?)")]
    NoReply(Duration),
    #[error("server answered with an error: {0}")]
    Remote(String),
    #[error("undecodable reply: {0}")]
    Decode(#[from] DecodeError),
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// A query that arrived at a [`QueryServer`], decoded. Answer it with [`IncomingQuery::reply`]
/// or [`IncomingQuery::reply_err`]; dropping it unanswered makes the client time out.
#[derive(Debug)]
pub struct IncomingQuery<Req, Rep> {
    query: zenoh::query::Query,
    pub request: Received<Req>,
    _rep: PhantomData<fn(Rep)>,
}

impl<Req: Message, Rep: Message> IncomingQuery<Req, Rep> {
    /// Send the reply, stamped `stamp_ns`.
    pub async fn reply(self, rep: &Rep, stamp_ns: u64) -> Result<(), LinkError> {
        let header = Header::new::<Rep>(self.request.header.seq, stamp_ns, now_ns());
        let bytes = encode(rep, &header)?;
        self.query
            .reply(self.query.key_expr().clone(), bytes)
            .await
            .map_err(LinkError::Zenoh)
    }

    /// Answer with an error text (e.g. the model failed).
    pub async fn reply_err(self, message: &str) -> Result<(), LinkError> {
        self.query
            .reply_err(message.to_owned())
            .await
            .map_err(LinkError::Zenoh)
    }
}

/// A typed queryable. Queries are decoded in Zenoh's callback; malformed ones are answered with
/// an error at once and counted; good ones wait on a bounded queue for the server loop (a full
/// queue answers "busy" and counts [`DropReason::QueueFull`]).
#[derive(Debug)]
pub struct QueryServer<Req: Message, Rep: Message> {
    _inner: zenoh::query::Queryable<()>,
    rx: flume::Receiver<IncomingQuery<Req, Rep>>,
    stats: Arc<SubscriberStats>,
}

impl<Req: Message, Rep: Message> QueryServer<Req, Rep> {
    pub(crate) async fn declare(
        session: &zenoh::Session,
        key: &str,
        capacity: usize,
    ) -> Result<Self, LinkError> {
        use zenoh::Wait;
        let (tx, rx) = flume::bounded(capacity.max(1));
        let stats = Arc::new(SubscriberStats::default());
        let cb_stats = stats.clone();
        let inner = session
            .declare_queryable(key.to_owned())
            .callback(move |query| {
                let bytes = query
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                cb_stats
                    .bytes
                    .fetch_add(bytes.len() as u64, Ordering::Relaxed);
                match decode::<Req>(&bytes) {
                    Ok((header, msg)) => {
                        let request = Received {
                            header,
                            msg,
                            recv_ns: now_ns(),
                            key: query.key_expr().to_string(),
                        };
                        let incoming = IncomingQuery {
                            query,
                            request,
                            _rep: PhantomData,
                        };
                        match tx.try_send(incoming) {
                            Ok(()) => {
                                cb_stats.received.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(flume::TrySendError::Full(q))
                            | Err(flume::TrySendError::Disconnected(q)) => {
                                cb_stats.drops.record(DropReason::QueueFull);
                                let _ = q.query.reply_err("busy: request queue full").wait();
                            }
                        }
                    }
                    Err(e) => {
                        cb_stats.drops.record(e.reason());
                        let _ = query.reply_err(format!("rejected: {e}")).wait();
                    }
                }
            })
            .await
            .map_err(LinkError::Zenoh)?;
        Ok(QueryServer {
            _inner: inner,
            rx,
            stats,
        })
    }

    /// The next query (waits). `None` once closed.
    pub async fn recv(&self) -> Option<IncomingQuery<Req, Rep>> {
        self.rx.recv_async().await.ok()
    }

    /// The oldest queued query, if one is waiting (never waits).
    pub fn try_recv(&self) -> Option<IncomingQuery<Req, Rep>> {
        self.rx.try_recv().ok()
    }

    /// Everything queued now (for batching), oldest first.
    pub fn drain(&self) -> Vec<IncomingQuery<Req, Rep>> {
        self.rx.drain().collect()
    }

    pub fn stats(&self) -> &Arc<SubscriberStats> {
        &self.stats
    }
}

pub(crate) async fn query<Req: Message, Rep: Message>(
    session: &zenoh::Session,
    key: &str,
    request: &Req,
    timeout: Duration,
) -> Result<Received<Rep>, QueryError> {
    let header = Header::new::<Req>(0, now_ns(), now_ns());
    let bytes = encode(request, &header).map_err(LinkError::from)?;
    let q = qos_of::<Req>();
    let replies = session
        .get(key.to_owned())
        .payload(bytes)
        .congestion_control(q.congestion)
        .priority(q.priority)
        .express(q.express)
        .timeout(timeout)
        .await
        .map_err(LinkError::Zenoh)?;
    let mut last_err = None;
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => {
                let payload = sample.payload().to_bytes();
                match decode::<Rep>(&payload) {
                    Ok((header, msg)) => {
                        return Ok(Received {
                            header,
                            msg,
                            recv_ns: now_ns(),
                            key: sample.key_expr().to_string(),
                        });
                    }
                    Err(e) => last_err = Some(QueryError::Decode(e)),
                }
            }
            Err(err) => {
                let text = String::from_utf8_lossy(&err.payload().to_bytes()).into_owned();
                last_err = Some(QueryError::Remote(text));
            }
        }
    }
    Err(last_err.unwrap_or(QueryError::NoReply(timeout)))
}
