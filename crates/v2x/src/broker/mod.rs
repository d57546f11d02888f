//! The broker seam both units hold: a neutral publish/subscribe link — its drop-oldest outbox,
//! its stats, the failover choice between a cluster's connections, the topic scheme — with a
//! protocol backend behind it. ETSI messages go on geographic topics, for backends, dashboards
//! and cellular V2X, beside the ITS-G5 OBU. The units hold a [`BrokerLink`] / [`BrokerHandle`]
//! and never a client library's type; [`crate::mqtt`] (MQTT 3.1.1) is the one
//! backend today, and the next (NATS' own protocol, Kafka, Zenoh) is a module beside it that
//! starts its connections and returns a `BrokerLink` over the same outbox.
//!
//! Topics (`prefix` = `its/v1` unless configured; `<tile>` = the quadkey of the sender's
//! position at the configured zoom as one level per digit, see [`crate::tile`]):
//!
//! | topic | payload | QoS | retained |
//! |---|---|---|---|
//! | `<prefix>/cpm/<tile>/<station id>` | the CPM's UPER bytes, exactly as sent to the OBU | 0 | no |
//! | `<prefix>/cam/<tile>/<station id>` | CAM, UPER | 0 | no |
//! | `<prefix>/denm/<tile>/<station id>` | DENM, UPER | 1 | no |
//! | `<prefix>/json/<kind>/<tile>/<station id>` | the same message as JSON (dashboards) | 0 | no |
//! | `<prefix>/health/<tile>/<station id>` | `{"status": "ok"\|"degraded"\|"offline", …}` | 1 | yes (last will: offline) |
//! | `<prefix>/moderator/<station id>/state` | the moderator's log line L(t) | 0 | yes |
//! | `<prefix>/moderator/<station id>/gesture` | STOP / PASS commands | 1 | no |
//!
//! A subscriber takes an area with one wildcard per tile: `its/v1/cpm/1/2/0/2/#`.
//!
//! While the broker is away, outgoing messages wait in a bounded buffer that drops its oldest
//! message when full (each drop counted in [`BrokerStats`]); the link reconnects with exponential
//! back-off (0.2 s doubling to 5 s) and re-subscribes after every connect. Given a cluster's
//! nodes, a clean-session unit holds a connection to each and fails over without a reconnect
//! (a hot standby); a persistent-session unit walks the list (see [`crate::mqtt::spawn`]).

use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::framing::MessageKind;
use crate::sync::Locked;
use crate::tile;

mod topics;

pub use topics::*;

/// A message's delivery guarantee (MQTT 3.1.1 §4.3; the same two levels on every backend).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Fire and forget: the periodic CAM/CPM (the next one follows within a second).
    AtMostOnce,
    /// Acknowledged, resent until it is: DENMs, gestures, retained status.
    AtLeastOnce,
}

/// One message for the broker.
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub topic: String,
    pub payload: Vec<u8>,
    pub qos: Qos,
    pub retain: bool,
}

/// A received message: its topic and payload.
pub type Incoming = (String, Vec<u8>);

/// What the link has done, for health and metrics.
#[derive(Debug, Default)]
pub struct BrokerStats {
    pub connected: AtomicBool,
    /// Successful connects (CONNACK accepted); more than one = reconnects.
    pub connects: AtomicU64,
    pub connection_errors: AtomicU64,
    /// Messages written to the broker's socket.
    pub published: AtomicU64,
    /// QoS 1 messages the broker acknowledged.
    pub acknowledged: AtomicU64,
    /// Messages dropped from the full outgoing buffer (oldest first).
    pub dropped: AtomicU64,
    pub received: AtomicU64,
    /// SUBACKs received: a subscription applies from its SUBACK on (MQTT 3.1.1 §3.8.4), and a
    /// NATS node sends it only once the JetStream consumer of a QoS 1 subscription stands.
    pub subscribed: AtomicU64,
    /// Subscriptions the broker refused (SUBACK 0x80), each asked for again.
    pub subscriptions_refused: AtomicU64,
    /// Received messages dropped because the consumer was behind.
    pub received_dropped: AtomicU64,
    pub last_error: Mutex<Option<String>>,
    pub last_drop: Mutex<Option<Instant>>,
    /// The backend's name for health reasons ("mqtt"), set when the link starts.
    pub backend: std::sync::OnceLock<&'static str>,
}

impl BrokerStats {
    fn backend(&self) -> &'static str {
        self.backend.get().copied().unwrap_or("broker")
    }

    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed)
    }

    /// Why health should say degraded, if it should: disconnected, or dropping within `window`.
    pub fn degraded_reason(&self, window: Duration) -> Option<String> {
        if !self.is_connected() {
            let why = self.last_error.locked().clone().unwrap_or_else(|| "not connected yet".into());
            return Some(format!(
                "{}: broker unreachable ({why}); {} messages dropped so far",
                self.backend(),
                self.dropped.load(Ordering::Relaxed)
            ));
        }
        let last = *self.last_drop.locked();
        last.filter(|t| t.elapsed() < window).map(|_| {
            format!(
                "{}: {} messages dropped from the outgoing buffer",
                self.backend(),
                self.dropped.load(Ordering::Relaxed)
            )
        })
    }
}

/// The bounded drop-oldest buffer between the units and the broker.
pub(crate) struct Outbox {
    queue: Mutex<VecDeque<Outgoing>>,
    capacity: usize,
    /// Woken on every push, and by a backend that has something to do.
    pub(crate) ready: tokio::sync::Notify,
}

impl Outbox {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            queue: Mutex::new(VecDeque::with_capacity(capacity.min(4_096))),
            capacity: capacity.max(1),
            ready: tokio::sync::Notify::new(),
        }
    }

    pub(crate) fn push(&self, m: Outgoing, stats: &BrokerStats) {
        let mut q = self.queue.locked();
        if q.len() >= self.capacity {
            q.pop_front();
            stats.dropped.fetch_add(1, Ordering::Relaxed);
            *stats.last_drop.locked() = Some(Instant::now());
        }
        q.push_back(m);
        drop(q);
        self.ready.notify_one();
    }

    pub(crate) fn publish(&self, topic: &str, payload: &[u8], qos: Qos, retain: bool, stats: &BrokerStats) {
        self.push(Outgoing { topic: topic.to_string(), payload: payload.to_vec(), qos, retain }, stats);
    }

    /// Puts messages back at the head, in their order (taken from a lost connection). They are
    /// the oldest: when the buffer is full, it is they that are dropped (and counted).
    pub(crate) fn push_front(&self, ms: Vec<Outgoing>, stats: &BrokerStats) {
        let mut q = self.queue.locked();
        let room = self.capacity.saturating_sub(q.len());
        let skip = ms.len().saturating_sub(room);
        if skip > 0 {
            stats.dropped.fetch_add(skip as u64, Ordering::Relaxed);
            *stats.last_drop.locked() = Some(Instant::now());
        }
        for m in ms.into_iter().skip(skip).rev() {
            q.push_front(m);
        }
        drop(q);
        self.ready.notify_one();
    }

    pub(crate) fn pop(&self) -> Option<Outgoing> {
        self.queue.locked().pop_front()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.queue.locked().is_empty()
    }
}

/// Publishes into a link's buffer from anywhere; cheap to clone.
#[derive(Clone)]
pub struct BrokerHandle {
    outbox: Arc<Outbox>,
    stats: Arc<BrokerStats>,
}

impl BrokerHandle {
    /// As [`BrokerLink::publish`].
    pub fn publish(&self, topic: &str, payload: &[u8], qos: Qos, retain: bool) {
        self.outbox.publish(topic, payload, qos, retain, &self.stats);
    }

    pub fn stats(&self) -> &Arc<BrokerStats> {
        &self.stats
    }
}

/// What a protocol backend keeps running behind a [`BrokerLink`]: its connections and the task
/// that hands the outbox's messages to them.
pub trait Backend: Send {
    /// Ends the backend once the link's buffer was drained (or the time was up): what it still
    /// holds goes out where it can, then it disconnects and its tasks end.
    fn shutdown(self: Box<Self>) -> Pin<Box<dyn Future<Output = ()> + Send>>;
}

/// A running broker link: [`publish`](Self::publish) never blocks; received messages of the
/// subscriptions come out of [`recv`](Self::recv). Started by a backend
/// ([`crate::mqtt::spawn`]).
pub struct BrokerLink {
    outbox: Arc<Outbox>,
    stats: Arc<BrokerStats>,
    incoming: tokio::sync::mpsc::Receiver<Incoming>,
    broker: String,
    backend: Box<dyn Backend>,
}

impl BrokerLink {
    /// A link over a backend's connections; `broker` names them for logs and `check`.
    pub(crate) fn new(
        outbox: Arc<Outbox>,
        stats: Arc<BrokerStats>,
        incoming: tokio::sync::mpsc::Receiver<Incoming>,
        broker: String,
        backend: Box<dyn Backend>,
    ) -> Self {
        Self { outbox, stats, incoming, broker, backend }
    }

    pub fn stats(&self) -> &Arc<BrokerStats> {
        &self.stats
    }

    pub fn broker(&self) -> &str {
        &self.broker
    }

    /// Queues a message (drops the oldest queued one when the buffer is full).
    pub fn publish(&self, topic: &str, payload: &[u8], qos: Qos, retain: bool) {
        self.outbox.publish(topic, payload, qos, retain, &self.stats);
    }

    /// A publishing end for another task (the link itself stays with whoever closes it).
    pub fn handle(&self) -> BrokerHandle {
        BrokerHandle { outbox: self.outbox.clone(), stats: self.stats.clone() }
    }

    /// The next message of a subscription (waits; `None` once the link is closed).
    pub async fn recv(&mut self) -> Option<Incoming> {
        self.incoming.recv().await
    }

    /// Sends what is queued (up to `timeout`), then `last` (e.g. a retained "offline"
    /// status, since a clean disconnect suppresses the will), then ends the backend.
    pub async fn close(self, last: Option<Outgoing>, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        if let Some(m) = last {
            self.outbox.push(m, &self.stats);
        }
        while !self.outbox.is_empty() && self.stats.is_connected() && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        self.backend.shutdown().await;
    }
}

/// Why a probe failed, and whether retrying can help.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeError {
    /// The broker is not there (refused, unreachable, timed out): the unit starts anyway and
    /// keeps trying. Otherwise the broker answered and said no (TLS, credentials, protocol):
    /// a configuration fault.
    pub transient: bool,
    pub message: String,
}

impl std::fmt::Display for ProbeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

/// The connection the link publishes on: the current one while it is up, else the first one
/// up (no switching back while a connection works: its subscriptions are there).
pub(crate) fn choose(up: &[(u64, bool)], current: Option<usize>) -> Option<usize> {
    current.filter(|&i| up[i].0 > 0).or_else(|| up.iter().position(|&(e, _)| e > 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_carry_kind_tile_and_station_and_parse_back() {
        let t = Topics { prefix: "its/v1".into(), zoom: tile::DEFAULT_ZOOM };
        let topic = t.message(MessageKind::Cpm, 52.2689, 10.5268, 7);
        let q = tile::quadkey(52.2689, 10.5268, 16);
        assert_eq!(topic, format!("its/v1/cpm/{}/7", tile::topic_levels(&q)));
        assert_eq!(t.parse(&topic), Some((MessageKind::Cpm, 7)));
        assert_eq!(t.parse(&t.json(MessageKind::Cpm, 52.2689, 10.5268, 7)), None);
        assert_eq!(t.parse(&t.health(52.2689, 10.5268, 7)), None);
        assert_eq!(t.parse("its/v1/cpm/1/2/x/7"), None);
        let f = t.area_filters(&[MessageKind::Denm], &[q[..14].to_string()]);
        assert_eq!(f, vec![format!("its/v1/denm/{}/#", tile::topic_levels(&q[..14]))]);
    }

    #[test]
    fn the_full_outbox_drops_its_oldest_and_counts() {
        let stats = BrokerStats::default();
        let o = Outbox::new(3);
        for i in 0..5u8 {
            o.push(Outgoing { topic: "t".into(), payload: vec![i], qos: Qos::AtMostOnce, retain: false }, &stats);
        }
        assert_eq!(stats.dropped.load(Ordering::Relaxed), 2);
        let left: Vec<u8> = std::iter::from_fn(|| o.pop()).map(|m| m.payload[0]).collect();
        assert_eq!(left, vec![2, 3, 4]);
        // What a lost connection gives back goes first, in its order; being the oldest, it is
        // what a full buffer drops.
        let m = |i: u8| Outgoing { topic: "t".into(), payload: vec![i], qos: Qos::AtLeastOnce, retain: false };
        o.push(m(9), &stats);
        o.push_front(vec![m(5), m(6), m(7)], &stats);
        assert_eq!(stats.dropped.load(Ordering::Relaxed), 3);
        let left: Vec<u8> = std::iter::from_fn(|| o.pop()).map(|m| m.payload[0]).collect();
        assert_eq!(left, vec![6, 7, 9]);
    }

    #[test]
    fn the_link_publishes_on_the_connection_it_has_until_that_one_is_lost() {
        assert_eq!(choose(&[(0, false), (0, false)], None), None);
        assert_eq!(choose(&[(0, false), (3, false)], None), Some(1));
        // Node 1 comes back: no switching back while connection 2 works (its subscriptions).
        assert_eq!(choose(&[(4, false), (3, false)], Some(1)), Some(1));
        assert_eq!(choose(&[(4, false), (0, false)], Some(1)), Some(0));
    }
}
