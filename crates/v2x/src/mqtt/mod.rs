//! The broker link both units share: ETSI messages over MQTT 3.1.1 (`rumqttc` on tokio) on
//! geographic topics, for backends, dashboards and cellular V2X, beside the ITS-G5 OBU.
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
//! message when full (each drop counted in [`MqttStats`]); the link reconnects with exponential
//! back-off (0.2 s doubling to 5 s) and re-subscribes after every connect.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rumqttc::{AsyncClient, Event, EventLoop, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport};
use serde::Deserialize;

use crate::framing::MessageKind;
use crate::problems::Problems;
use crate::tile;

mod config;
mod topics;

pub use config::*;
pub use topics::*;

/// One message for the broker.
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub topic: String,
    pub payload: Vec<u8>,
    pub qos: QoS,
    pub retain: bool,
}

/// What the link has done, for health and metrics.
#[derive(Debug, Default)]
pub struct MqttStats {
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
    /// Received messages dropped because the consumer was behind.
    pub received_dropped: AtomicU64,
    pub last_error: Mutex<Option<String>>,
    pub last_drop: Mutex<Option<Instant>>,
}

impl MqttStats {
    pub fn is_connected(&self) -> bool {
        self.connected.load(Ordering::Relaxed)
    }

    /// Why health should say degraded, if it should: disconnected, or dropping within `window`.
    pub fn degraded_reason(&self, window: Duration) -> Option<String> {
        if !self.is_connected() {
            let why = self.last_error.lock().unwrap_or_else(|e| e.into_inner()).clone().unwrap_or_else(|| "not connected yet".into());
            return Some(format!("mqtt: broker unreachable ({why}); {} messages dropped so far", self.dropped.load(Ordering::Relaxed)));
        }
        let last = *self.last_drop.lock().unwrap_or_else(|e| e.into_inner());
        last.filter(|t| t.elapsed() < window).map(|_| format!("mqtt: {} messages dropped from the outgoing buffer", self.dropped.load(Ordering::Relaxed)))
    }
}

/// The bounded drop-oldest buffer between the units and the broker.
struct Outbox {
    queue: Mutex<VecDeque<Outgoing>>,
    capacity: usize,
    ready: tokio::sync::Notify,
}

impl Outbox {
    fn push(&self, m: Outgoing, stats: &MqttStats) {
        let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
        if q.len() >= self.capacity {
            q.pop_front();
            stats.dropped.fetch_add(1, Ordering::Relaxed);
            *stats.last_drop.lock().unwrap_or_else(|e| e.into_inner()) = Some(Instant::now());
        }
        q.push_back(m);
        drop(q);
        self.ready.notify_one();
    }

    fn publish(&self, topic: &str, payload: &[u8], qos: QoS, retain: bool, stats: &MqttStats) {
        self.push(Outgoing { topic: topic.to_string(), payload: payload.to_vec(), qos, retain }, stats);
    }

    fn pop(&self) -> Option<Outgoing> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front()
    }

    fn is_empty(&self) -> bool {
        self.queue.lock().unwrap_or_else(|e| e.into_inner()).is_empty()
    }
}

/// Publishes into a link's buffer from anywhere; cheap to clone.
#[derive(Clone)]
pub struct MqttHandle {
    outbox: Arc<Outbox>,
    stats: Arc<MqttStats>,
}

impl MqttHandle {
    /// As [`MqttLink::publish`].
    pub fn publish(&self, topic: &str, payload: &[u8], qos: QoS, retain: bool) {
        self.outbox.publish(topic, payload, qos, retain, &self.stats);
    }

    pub fn stats(&self) -> &Arc<MqttStats> {
        &self.stats
    }
}

/// A received message: its topic and payload.
pub type Incoming = (String, Vec<u8>);

/// A running broker link: [`publish`](Self::publish) never blocks; received messages of the
/// subscriptions come out of [`recv`](Self::recv).
pub struct MqttLink {
    outbox: Arc<Outbox>,
    stats: Arc<MqttStats>,
    client: AsyncClient,
    incoming: tokio::sync::mpsc::Receiver<Incoming>,
    closing: tokio::sync::watch::Sender<bool>,
    connection: tokio::task::JoinHandle<()>,
    drainer: tokio::task::JoinHandle<()>,
    broker: String,
}

/// TCP_NODELAY: a CPM is one small write; with Nagle it waits for the ACK of the previous
/// one, which delayed ACK holds for 40 ms (measured: DENM p99 44 ms → see bench/RESULTS.md).
fn no_delay(eventloop: &mut EventLoop) {
    let mut n = eventloop.network_options();
    n.set_tcp_nodelay(true);
    eventloop.set_network_options(n);
}

/// The client options of each broker of a unit, in the order they are tried (one cluster's
/// nodes; one entry for a single broker).
#[derive(Debug, Clone)]
pub struct Brokers(pub Vec<MqttOptions>);

impl From<MqttOptions> for Brokers {
    fn from(o: MqttOptions) -> Self {
        Self(vec![o])
    }
}

impl Brokers {
    /// A persistent session on every broker (MQTT 3.1.1 §3.1.2.4 CleanSession = 0, with the
    /// configured stable client id): QoS 1 messages published while the unit was away are
    /// delivered when it comes back — to any node of a cluster that shares session state.
    pub fn persistent(mut self) -> Self {
        let id = self.0[0].client_id();
        for o in &mut self.0 {
            o.set_clean_session(false);
            // The session is the id's: the same one on every node.
            o.set_client_id(id.clone());
        }
        self
    }

    pub fn first(&self) -> &MqttOptions {
        &self.0[0]
    }

    fn describe(&self) -> String {
        self.0.iter().map(|o| format!("{}:{}", o.broker_address().0, o.broker_address().1)).collect::<Vec<_>>().join(",")
    }
}

/// Back-off between connection attempts.
const BACKOFF_MIN: Duration = Duration::from_millis(200);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// With a cluster's nodes to try, a node that does not answer the CONNECT within this long is
/// left for the next one (rumqttc's default waits 5 s), and a round of the list backs off at
/// most this much: the other nodes are the way out, not waiting.
const CLUSTER_CONNECT_TIMEOUT_S: u64 = 2;
const CLUSTER_BACKOFF_MAX: Duration = Duration::from_secs(1);
/// Requests between the drainer and rumqttc's event loop (the buffer that counts is ours).
const CLIENT_CHANNEL: usize = 64;
/// Received messages waiting for the consumer.
const INCOMING_QUEUE: usize = 1_024;

impl MqttLink {
    /// Starts the link (inside a tokio runtime). `birth` is published on every connect (a
    /// retained "online" status); `subscriptions` are (re-)subscribed on every connect.
    /// With several brokers, a lost or refused connection moves on to the next one in the list
    /// (round robin), so that a unit whose node died reconnects to another within the back-off.
    pub fn spawn(brokers: impl Into<Brokers>, buffer_messages: usize, birth: Option<Outgoing>, subscriptions: Vec<(String, QoS)>, stats: Arc<MqttStats>) -> Self {
        let brokers: Brokers = brokers.into();
        let broker = brokers.describe();
        let (client, mut eventloop) = AsyncClient::new(brokers.first().clone(), CLIENT_CHANNEL);
        no_delay(&mut eventloop);
        if brokers.0.len() > 1 {
            let mut n = eventloop.network_options();
            n.set_connection_timeout(CLUSTER_CONNECT_TIMEOUT_S);
            eventloop.set_network_options(n);
        }
        let outbox = Arc::new(Outbox { queue: Mutex::new(VecDeque::with_capacity(buffer_messages.min(4_096))), capacity: buffer_messages.max(1), ready: tokio::sync::Notify::new() });
        let (tx, incoming) = tokio::sync::mpsc::channel(INCOMING_QUEUE);
        let (closing, closing_rx) = tokio::sync::watch::channel(false);
        let (connected_tx, connected_rx) = tokio::sync::watch::channel(false);
        let connection = tokio::spawn(run_connection(eventloop, brokers, client.clone(), birth, subscriptions, stats.clone(), tx, connected_tx, closing_rx.clone()));
        let drainer = tokio::spawn(run_drainer(client.clone(), outbox.clone(), connected_rx, closing_rx));
        Self { outbox, stats, client, incoming, closing, connection, drainer, broker }
    }

    pub fn stats(&self) -> &Arc<MqttStats> {
        &self.stats
    }

    pub fn broker(&self) -> &str {
        &self.broker
    }

    /// Queues a message (drops the oldest queued one when the buffer is full).
    pub fn publish(&self, topic: &str, payload: &[u8], qos: QoS, retain: bool) {
        self.outbox.publish(topic, payload, qos, retain, &self.stats);
    }

    /// A publishing end for another task (the link itself stays with whoever closes it).
    pub fn handle(&self) -> MqttHandle {
        MqttHandle { outbox: self.outbox.clone(), stats: self.stats.clone() }
    }

    /// The next message of a subscription (waits; `None` once the link is closed).
    pub async fn recv(&mut self) -> Option<Incoming> {
        self.incoming.recv().await
    }

    /// Sends what is queued (up to `timeout`), then `last` (e.g. a retained "offline"
    /// status, since a clean DISCONNECT suppresses the will), then disconnects.
    pub async fn close(self, last: Option<Outgoing>, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        if let Some(m) = last {
            self.outbox.push(m, &self.stats);
        }
        while !self.outbox.is_empty() && self.stats.is_connected() && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = self.closing.send(true);
        self.outbox.ready.notify_one();
        let _ = tokio::time::timeout(Duration::from_millis(500), self.drainer).await;
        if self.stats.is_connected() {
            let _ = tokio::time::timeout(Duration::from_millis(500), self.client.disconnect()).await;
        }
        let mut connection = self.connection;
        if tokio::time::timeout(Duration::from_secs(1), &mut connection).await.is_err() {
            connection.abort();
        }
    }
}

#[allow(clippy::too_many_arguments)]
async fn run_connection(
    mut eventloop: EventLoop,
    brokers: Brokers,
    client: AsyncClient,
    birth: Option<Outgoing>,
    subscriptions: Vec<(String, QoS)>,
    stats: Arc<MqttStats>,
    incoming: tokio::sync::mpsc::Sender<Incoming>,
    connected: tokio::sync::watch::Sender<bool>,
    mut closing: tokio::sync::watch::Receiver<bool>,
) {
    let mut backoff = BACKOFF_MIN;
    let backoff_max = if brokers.0.len() > 1 { CLUSTER_BACKOFF_MAX } else { BACKOFF_MAX };
    let mut current = 0;
    let address = |i: usize| format!("{}:{}", brokers.0[i].broker_address().0, brokers.0[i].broker_address().1);
    let mut broker = address(0);
    loop {
        let event = tokio::select! {
            e = eventloop.poll() => e,
            _ = closing.changed() => {
                if *closing.borrow() && !stats.is_connected() { break; }
                continue;
            }
        };
        match event {
            Ok(Event::Incoming(Packet::ConnAck(_))) => {
                backoff = BACKOFF_MIN;
                let n = stats.connects.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::info!("mqtt: connected to {broker}{}", if n > 1 { format!(" (reconnect {})", n - 1) } else { String::new() });
                if let Some(b) = &birth {
                    let _ = client.try_publish(b.topic.clone(), b.qos, b.retain, b.payload.clone());
                }
                for (filter, qos) in &subscriptions {
                    if let Err(e) = client.try_subscribe(filter.clone(), *qos) {
                        tracing::warn!("mqtt: subscribe {filter}: {e}");
                    }
                }
                stats.connected.store(true, Ordering::Relaxed);
                let _ = connected.send(true);
            }
            Ok(Event::Incoming(Packet::Publish(p))) => {
                stats.received.fetch_add(1, Ordering::Relaxed);
                if incoming.try_send((p.topic, p.payload.to_vec())).is_err() {
                    stats.received_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            Ok(Event::Incoming(Packet::PubAck(_))) => {
                stats.acknowledged.fetch_add(1, Ordering::Relaxed);
            }
            Ok(Event::Outgoing(rumqttc::Outgoing::Publish(_))) => {
                stats.published.fetch_add(1, Ordering::Relaxed);
            }
            Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => {
                stats.connected.store(false, Ordering::Relaxed);
                let _ = connected.send(false);
                break;
            }
            Ok(_) => {}
            Err(e) => {
                let was = stats.connected.swap(false, Ordering::Relaxed);
                let _ = connected.send(false);
                stats.connection_errors.fetch_add(1, Ordering::Relaxed);
                let text = e.to_string();
                if was {
                    tracing::warn!("mqtt: lost {broker}: {text}; reconnecting");
                } else {
                    tracing::debug!("mqtt: {broker}: {text}; retrying in {backoff:?}");
                }
                *stats.last_error.lock().unwrap_or_else(|e| e.into_inner()) = Some(text);
                if *closing.borrow() {
                    break;
                }
                // The next broker of the list; the lost one's inflight QoS 1 messages are sent
                // again there (rumqttc keeps them in its state across connections).
                if brokers.0.len() > 1 {
                    current = (current + 1) % brokers.0.len();
                    eventloop.mqtt_options = brokers.0[current].clone();
                    broker = address(current);
                    if was {
                        backoff = BACKOFF_MIN;
                    }
                    tracing::info!("mqtt: trying {broker}");
                }
                tokio::select! {
                    _ = tokio::time::sleep(backoff) => {}
                    _ = closing.changed() => {}
                }
                if *closing.borrow() {
                    break;
                }
                // Back off once a whole round of the list has failed.
                if current == 0 || brokers.0.len() == 1 {
                    backoff = (backoff * 2).min(backoff_max);
                }
            }
        }
    }
}

/// Hands queued messages to the client while connected; leaves them in the buffer otherwise.
async fn run_drainer(client: AsyncClient, outbox: Arc<Outbox>, mut connected: tokio::sync::watch::Receiver<bool>, closing: tokio::sync::watch::Receiver<bool>) {
    loop {
        if *closing.borrow() {
            break;
        }
        if !*connected.borrow() {
            tokio::select! {
                _ = connected.changed() => {}
                _ = outbox.ready.notified() => {}
            }
            continue;
        }
        match outbox.pop() {
            Some(m) => {
                if client.publish(m.topic, m.qos, m.retain, m.payload).await.is_err() {
                    break;
                }
            }
            None => {
                tokio::select! {
                    _ = outbox.ready.notified() => {}
                    _ = connected.changed() => {}
                }
            }
        }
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

/// Connects once and waits for the broker's CONNACK (for `check`): Ok with the broker
/// address, or what went wrong.
pub async fn probe(options: MqttOptions, timeout: Duration) -> Result<String, ProbeError> {
    let broker = format!("{}:{}", options.broker_address().0, options.broker_address().1);
    let (client, mut eventloop) = AsyncClient::new(options, 4);
    no_delay(&mut eventloop);
    let result = tokio::time::timeout(timeout, async {
        loop {
            match eventloop.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => return Ok(()),
                Ok(_) => {}
                Err(e) => {
                    let transient = matches!(e, rumqttc::ConnectionError::Io(_) | rumqttc::ConnectionError::NetworkTimeout | rumqttc::ConnectionError::FlushTimeout);
                    return Err(ProbeError { transient, message: e.to_string() });
                }
            }
        }
    })
    .await
    .unwrap_or_else(|_| Err(ProbeError { transient: true, message: format!("no CONNACK within {timeout:?}") }));
    if result.is_ok() {
        let _ = client.try_disconnect();
        let _ = tokio::time::timeout(Duration::from_millis(300), eventloop.poll()).await;
    }
    result.map(|()| broker)
}

/// [`probe`] for every broker of a list: Ok with the addresses that answered (all must).
pub async fn probe_all(brokers: &Brokers, timeout: Duration) -> Result<String, ProbeError> {
    let mut ok = Vec::new();
    for o in &brokers.0 {
        ok.push(probe(o.clone(), timeout).await?);
    }
    Ok(ok.join(", "))
}

pub use rumqttc::QoS as MqttQos;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_urls() {
        assert_eq!(parse_broker_url("mqtt://127.0.0.1:1883").unwrap(), BrokerUrl { tls: false, host: "127.0.0.1".into(), port: 1883 });
        assert_eq!(parse_broker_url("mqtts://broker.city").unwrap().port, 8883);
        assert_eq!(parse_broker_url("mqtt://[::1]:1884").unwrap().host, "::1");
        // A list is refused with its reason (one broker per URL), not accepted as one odd host.
        for bad in ["udp://1.2.3.4:5", "mqtt://", "mqtt://host:99999", "mqtt://host:x", "mqtt://127.0.0.1:1883,mqtt://127.0.0.1:1884", "mqtt://a b:1883"] {
            assert!(parse_broker_url(bad).is_err(), "{bad}");
        }
        // A cluster's nodes, in the order they are tried; the wrong one is named.
        let nodes = parse_broker_urls("mqtt://a:1883, mqtt://b:1884").unwrap();
        assert_eq!(nodes.iter().map(|b| b.port).collect::<Vec<_>>(), vec![1883, 1884]);
        assert!(parse_broker_urls("mqtt://a,mqtt://b:x").unwrap_err().contains("broker 2 of 2"));
        assert!(parse_broker_urls("mqtt://a,mqtts://b").unwrap_err().contains("mix"));
        let cfg: MqttConfig = toml::from_str("url = [\"mqtt://a\", \"mqtt://b\"]").unwrap();
        assert_eq!(cfg.url.as_deref(), Some("mqtt://a,mqtt://b"), "a TOML list is the same as --mqtt's comma-separated one");
    }

    #[test]
    fn topics_carry_kind_tile_and_station_and_parse_back() {
        let t = MqttConfig::default().topics();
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
    fn config_problems_name_their_keys() {
        let c: MqttConfig = toml::from_str("url = \"mqtt://h\"\nca_file = \"ca.pem\"\nclient_cert = \"c.pem\"\ntile_zoom = 30\nkeep_alive_s = 1\ntopic_prefix = \"its/#\"").unwrap();
        let mut p = Problems::default();
        c.validate(&mut p);
        let keys: Vec<&str> = p.iter().map(|p| p.key.as_str()).collect();
        for k in ["mqtt.url", "mqtt.client_key", "mqtt.tile_zoom", "mqtt.keep_alive_s", "mqtt.topic_prefix"] {
            assert!(keys.contains(&k), "{k} missing from {keys:?}");
        }
        let mut none = Problems::default();
        MqttConfig::default().validate(&mut none);
        assert!(none.is_empty());
    }

    #[test]
    fn the_full_outbox_drops_its_oldest_and_counts() {
        let stats = MqttStats::default();
        let o = Outbox { queue: Mutex::new(VecDeque::new()), capacity: 3, ready: tokio::sync::Notify::new() };
        for i in 0..5u8 {
            o.push(Outgoing { topic: "t".into(), payload: vec![i], qos: QoS::AtMostOnce, retain: false }, &stats);
        }
        assert_eq!(stats.dropped.load(Ordering::Relaxed), 2);
        let left: Vec<u8> = std::iter::from_fn(|| o.pop()).map(|m| m.payload[0]).collect();
        assert_eq!(left, vec![2, 3, 4]);
    }
}
