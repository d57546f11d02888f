//! The MQTT 3.1.1 backend of the broker seam ([`crate::broker`]: the topics, the outbox, the
//! stats and the link the units hold): `rumqttc` on tokio, TLS through rustls, `[mqtt]`.
//! Nothing outside this folder names `rumqttc`.
//!
//! While the broker is away, outgoing messages wait in a bounded buffer that drops its oldest
//! message when full (each drop counted in [`BrokerStats`]); the link reconnects with exponential
//! back-off (0.2 s doubling to 5 s) and re-subscribes after every connect. Given a cluster's
//! nodes, a clean-session unit holds a connection to each and fails over without a reconnect
//! (a hot standby); a persistent-session unit walks the list (see [`spawn`]).

use std::collections::VecDeque;
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rumqttc::{AsyncClient, Event, EventLoop, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport};
use serde::Deserialize;

use crate::broker::{choose, Backend, BrokerLink, BrokerStats, Incoming, Outbox, Outgoing, ProbeError, Qos, Topics};
use crate::problems::Problems;
use crate::sync::Locked;
use crate::tile;

mod config;

pub use config::*;

/// rumqttc's level of one of ours.
fn qos_of(q: Qos) -> QoS {
    match q {
        Qos::AtMostOnce => QoS::AtMostOnce,
        Qos::AtLeastOnce => QoS::AtLeastOnce,
    }
}

/// A publish rumqttc gives back (a lost connection's, or one its full channel refused). The
/// units never publish at exactly-once.
fn outgoing_of(p: rumqttc::Publish) -> Outgoing {
    let qos = if p.qos == QoS::AtMostOnce { Qos::AtMostOnce } else { Qos::AtLeastOnce };
    Outgoing { topic: p.topic, payload: p.payload.to_vec(), qos, retain: p.retain }
}

/// What runs behind the [`BrokerLink`] [`spawn`] returns: one client and task per
/// connection, and the drainer that hands the outbox to the publishing one.
struct Running {
    stats: Arc<BrokerStats>,
    outbox: Arc<Outbox>,
    /// One client per connection: one, or one per node of a hot-standby list.
    clients: Vec<AsyncClient>,
    closing: tokio::sync::watch::Sender<bool>,
    connections: Vec<tokio::task::JoinHandle<()>>,
    drainer: tokio::task::JoinHandle<()>,
}

impl Backend for Running {
    fn shutdown(self: Box<Self>) -> Pin<Box<dyn Future<Output = ()> + Send>> {
        Box::pin(async move {
            let _ = self.closing.send(true);
            self.outbox.ready.notify_one();
            let _ = tokio::time::timeout(Duration::from_millis(500), self.drainer).await;
            if self.stats.is_connected() {
                for c in &self.clients {
                    let _ = tokio::time::timeout(Duration::from_millis(500), c.disconnect()).await;
                }
            }
            for mut connection in self.connections {
                if tokio::time::timeout(Duration::from_secs(1), &mut connection).await.is_err() {
                    connection.abort();
                }
            }
        })
    }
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
pub struct Brokers(Vec<MqttOptions>);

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

    /// How many brokers (a cluster's nodes) the list names.
    pub fn nodes(&self) -> usize {
        self.0.len()
    }

    /// Every broker's client id with `suffix` appended: a second session of the same unit.
    pub fn with_client_id_suffix(mut self, suffix: &str) -> Self {
        for o in &mut self.0 {
            let id = format!("{}{suffix}", o.client_id());
            o.set_client_id(id);
        }
        self
    }

    fn first(&self) -> &MqttOptions {
        &self.0[0]
    }

    /// Whether the link keeps a connection to every node at once (see [`spawn`]).
    pub fn hot_standby(&self) -> bool {
        self.0.len() > 1 && self.0[0].clean_session()
    }

    fn describe(&self) -> String {
        self.0.iter().map(address).collect::<Vec<_>>().join(",")
    }
}

fn address(o: &MqttOptions) -> String {
    format!("{}:{}", o.broker_address().0, o.broker_address().1)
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

/// Which connections are up: per connection 0 (down) or the number of its latest connect, so
/// that a reconnect of the same connection is a change the drainer sees, and whether the broker
/// still held the session then (CONNACK session present).
type Up = tokio::sync::watch::Sender<Vec<(u64, bool)>>;

/// After a hot-standby failover, retained messages wait this long. NATS 2.9 stores a retained
/// message in a JetStream stream before it reads the connection's next packet; while the
/// cluster re-elects the streams the dead node led (Raft election timeout 4-9 s), that store
/// times out after 4 s and the node drops the connection (measured: "Readloop processing
/// time: 4.0 s", then a reset, 4.0 s after the failover — and no CPM for another 4 s). QoS 0
/// CPMs need no JetStream and go on at once; the retained status follows once the election is
/// over.
const FAILOVER_RETAINED_HOLD: Duration = Duration::from_secs(10);
/// Retained messages held at most meanwhile (the oldest dropped, counted).
const FAILOVER_HELD_MAX: usize = 64;

/// Starts an MQTT link (inside a tokio runtime). `birth` is published on every connect (a
/// retained "online" status); `subscriptions` are (re-)subscribed on every connect.
///
/// With several brokers (one cluster's nodes):
/// - **clean session** (the pole): a *hot standby*. The link holds a connection to every
///   listed node and publishes on one of them, the first that came up, until it is lost;
///   then on the next one up, at once. A failover never waits for a CONNECT: NATS 2.9 takes
///   none on any node while JetStream re-elects the session streams the dead node led (4-9 s,
///   measured), while a connection made before the loss carries QoS 0 publishes through
///   core NATS routes without a pause (measured: first CPM on node C 0.0 s after node A's
///   SIGKILL). Birth and subscriptions go to the publishing connection only. List the nodes
///   a unit should hold open (its own and one failover), not the whole cluster.
/// - **persistent session** (the moderator): one connection at a time, since a session id is
///   connected once; a lost or refused connection moves on to the next node in the list.
///
/// Messages the lost connection had taken but not had acknowledged (QoS 1) or not written
/// go back to the head of the buffer and out through the next connection, except on a
/// persistent session, whose broker gets them again from rumqttc on session resume.
pub fn spawn(
    brokers: impl Into<Brokers>,
    buffer_messages: usize,
    birth: Option<Outgoing>,
    subscriptions: Vec<(String, Qos)>,
    stats: Arc<BrokerStats>,
) -> BrokerLink {
    let brokers: Brokers = brokers.into();
    let broker = brokers.describe();
    let cluster = brokers.0.len() > 1;
    // One connection per node (hot standby), or one that walks the list.
    let plan: Vec<Brokers> =
        if brokers.hot_standby() { brokers.0.iter().cloned().map(Brokers::from).collect() } else { vec![brokers] };
    let _ = stats.backend.set("mqtt");
    let outbox = Arc::new(Outbox::new(buffer_messages));
    let (tx, incoming) = tokio::sync::mpsc::channel(INCOMING_QUEUE);
    let (closing, closing_rx) = tokio::sync::watch::channel(false);
    let up = Arc::new(tokio::sync::watch::channel(vec![(0u64, false); plan.len()]).0);
    let mut clients = Vec::with_capacity(plan.len());
    let mut connections = Vec::with_capacity(plan.len());
    let mut requests = Vec::with_capacity(plan.len());
    for (i, nodes) in plan.into_iter().enumerate() {
        let (client, mut eventloop) = AsyncClient::new(nodes.first().clone(), CLIENT_CHANNEL);
        no_delay(&mut eventloop);
        if cluster {
            let mut n = eventloop.network_options();
            n.set_connection_timeout(CLUSTER_CONNECT_TIMEOUT_S);
            eventloop.set_network_options(n);
        }
        let subs = Arc::new(Subscriptions::default());
        requests.push(subs.clone());
        let link = Connection {
            index: i,
            nodes,
            cluster,
            stats: stats.clone(),
            incoming: tx.clone(),
            up: up.clone(),
            outbox: outbox.clone(),
            subscriptions: subs,
        };
        connections.push(tokio::spawn(link.run(eventloop, closing_rx.clone())));
        clients.push(client);
    }
    let drainer = tokio::spawn(run_drainer(
        clients.clone(),
        requests,
        outbox.clone(),
        stats.clone(),
        up.subscribe(),
        closing_rx,
        birth,
        subscriptions,
    ));
    let backend = Running { stats: stats.clone(), outbox: outbox.clone(), clients, closing, connections, drainer };
    BrokerLink::new(outbox, stats, incoming, broker, Box::new(backend))
}

/// One connection's task: polls its event loop, reports up/down, reconnects with back-off.
struct Connection {
    index: usize,
    /// The nodes this connection may use: one (a single broker, or a hot-standby slot), or a
    /// cluster's list walked in order (persistent session).
    nodes: Brokers,
    /// Part of a cluster link (shorter back-off).
    cluster: bool,
    stats: Arc<BrokerStats>,
    incoming: tokio::sync::mpsc::Sender<Incoming>,
    up: Arc<Up>,
    outbox: Arc<Outbox>,
    subscriptions: Arc<Subscriptions>,
}

/// The subscriptions one connection has asked for, by packet id once sent, so that one the
/// broker refused (SUBACK 0x80) is asked for again: a NATS node refuses a QoS 1 subscription
/// whose JetStream consumer it cannot make in time, as while the cluster re-elects after a
/// node failure (measured: 282 DENMs of 1,620 missed by subscribers that failed over).
#[derive(Default)]
struct Subscriptions {
    /// Handed to the client, not yet seen going out (in order).
    asked: Mutex<VecDeque<(String, Qos)>>,
    sent: Mutex<std::collections::HashMap<u16, (String, Qos)>>,
    refused: Mutex<Vec<(String, Qos)>>,
    any_refused: AtomicBool,
}

/// How long a refused subscription waits before it is asked for again.
const SUBSCRIBE_RETRY: Duration = Duration::from_secs(1);

impl Connection {
    fn set_up(&self, epoch: u64, session_present: bool) {
        self.up.send_modify(|v| v[self.index] = (epoch, session_present));
        let any = self.up.borrow().iter().any(|&(e, _)| e > 0);
        self.stats.connected.store(any, Ordering::Relaxed);
    }

    async fn run(self, mut eventloop: EventLoop, mut closing: tokio::sync::watch::Receiver<bool>) {
        let mut backoff = BACKOFF_MIN;
        let backoff_max = if self.cluster { CLUSTER_BACKOFF_MAX } else { BACKOFF_MAX };
        let mut current = 0;
        let mut broker = address(&self.nodes.0[0]);
        let clean = self.nodes.first().clean_session();
        let mut is_up = false;
        loop {
            let event = tokio::select! {
                e = eventloop.poll() => e,
                _ = closing.changed() => {
                    if *closing.borrow() && !is_up { break; }
                    continue;
                }
            };
            match event {
                Ok(Event::Incoming(Packet::ConnAck(ack))) => {
                    backoff = BACKOFF_MIN;
                    let n = self.stats.connects.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::info!(
                        "mqtt: connected to {broker}{}",
                        if n > 1 { format!(" (connect {n})") } else { String::new() }
                    );
                    is_up = true;
                    self.set_up(n, ack.session_present);
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    self.stats.received.fetch_add(1, Ordering::Relaxed);
                    if self.incoming.try_send((p.topic, p.payload.to_vec())).is_err() {
                        self.stats.received_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(Event::Incoming(Packet::PubAck(_))) => {
                    self.stats.acknowledged.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Event::Outgoing(rumqttc::Outgoing::Subscribe(pkid))) => {
                    let asked = self.subscriptions.asked.locked().pop_front();
                    if let Some(sub) = asked {
                        self.subscriptions.sent.locked().insert(pkid, sub);
                    }
                }
                Ok(Event::Incoming(Packet::SubAck(ack))) => {
                    let sub = self.subscriptions.sent.locked().remove(&ack.pkid);
                    if ack.return_codes.iter().any(|c| matches!(c, rumqttc::SubscribeReasonCode::Failure)) {
                        if let Some(sub) = sub {
                            tracing::warn!(
                                "mqtt: {broker} refused the subscription {:?}; asking again in {SUBSCRIBE_RETRY:?}",
                                sub.0
                            );
                            self.subscriptions.refused.locked().push(sub);
                            self.subscriptions.any_refused.store(true, Ordering::Relaxed);
                            self.stats.subscriptions_refused.fetch_add(1, Ordering::Relaxed);
                            // The drainer asks again; it may be idle (a unit that only listens).
                            self.outbox.ready.notify_one();
                        }
                    } else {
                        self.stats.subscribed.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(Event::Outgoing(rumqttc::Outgoing::Publish(_))) => {
                    self.stats.published.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => {
                    self.set_up(0, false);
                    break;
                }
                Ok(_) => {}
                Err(e) => {
                    let was = std::mem::replace(&mut is_up, false);
                    self.set_up(0, false);
                    self.subscriptions.asked.locked().clear();
                    self.subscriptions.sent.locked().clear();
                    self.subscriptions.refused.locked().clear();
                    self.stats.connection_errors.fetch_add(1, Ordering::Relaxed);
                    let text = e.to_string();
                    if was {
                        tracing::warn!("mqtt: lost {broker}: {text}; reconnecting");
                    } else {
                        tracing::debug!("mqtt: {broker}: {text}; retrying in {backoff:?}");
                    }
                    *self.stats.last_error.locked() = Some(text);
                    // A clean session starts empty (rumqttc clears what it kept when the
                    // CONNACK says no session is present): what this connection had taken,
                    // unacknowledged QoS 1 or not yet written, goes back to the buffer's head
                    // and out through whichever connection is up next.
                    if clean {
                        let back: Vec<Outgoing> = eventloop
                            .pending
                            .drain(..)
                            .filter_map(|r| match r {
                                rumqttc::Request::Publish(p) => Some(outgoing_of(p)),
                                _ => None,
                            })
                            .collect();
                        if !back.is_empty() {
                            tracing::info!("mqtt: {} messages taken back from {broker}", back.len());
                            self.outbox.push_front(back, &self.stats);
                        }
                    }
                    if *closing.borrow() {
                        break;
                    }
                    if self.nodes.0.len() > 1 {
                        current = (current + 1) % self.nodes.0.len();
                        eventloop.mqtt_options = self.nodes.0[current].clone();
                        broker = address(&self.nodes.0[current]);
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
                    if current == 0 {
                        backoff = (backoff * 2).min(backoff_max);
                    }
                }
            }
        }
    }
}

fn subscribe(client: &AsyncClient, requests: &Subscriptions, filter: &str, qos: Qos) {
    // Recorded before it is handed over: the connection task sees it go out in this order.
    let mut a = requests.asked.locked();
    a.push_back((filter.to_string(), qos));
    if let Err(e) = client.try_subscribe(filter, qos_of(qos)) {
        a.pop_back();
        tracing::warn!("mqtt: subscribe {filter}: {e}");
    }
}

/// Hands queued messages to the publishing connection while one is up; leaves them in the
/// buffer otherwise. On every (re)connect of the publishing connection it publishes the birth
/// message, and subscribes — on a reconnect only where the broker did not keep the session,
/// which holds the subscriptions (MQTT 3.1.1 §3.1.2.4).
#[allow(clippy::too_many_arguments)]
async fn run_drainer(
    clients: Vec<AsyncClient>,
    requests: Vec<Arc<Subscriptions>>,
    outbox: Arc<Outbox>,
    stats: Arc<BrokerStats>,
    mut up: tokio::sync::watch::Receiver<Vec<(u64, bool)>>,
    closing: tokio::sync::watch::Receiver<bool>,
    birth: Option<Outgoing>,
    subscriptions: Vec<(String, Qos)>,
) {
    let mut active: Option<usize> = None;
    let mut born: Option<(usize, u64)> = None;
    // After a failover: retained messages wait (see FAILOVER_RETAINED_HOLD).
    let mut hold_until: Option<tokio::time::Instant> = None;
    let mut held: VecDeque<Outgoing> = VecDeque::new();
    let hold = |held: &mut VecDeque<Outgoing>, m: Outgoing| {
        if held.len() >= FAILOVER_HELD_MAX {
            held.pop_front();
            stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
        held.push_back(m);
    };
    loop {
        if *closing.borrow() {
            // Held retained messages (the last "offline" status among them) go now: the unit
            // is leaving, and a clean DISCONNECT suppresses its will.
            if let Some(c) = active.map(|i| &clients[i]) {
                for m in held.drain(..) {
                    let _ = c.try_publish(m.topic, qos_of(m.qos), m.retain, m.payload);
                }
            }
            break;
        }
        let before = active;
        let chosen = {
            let state = up.borrow_and_update();
            active = choose(&state, active);
            active.map(|i| (i, state[i]))
        };
        if let (Some(b), Some(a)) = (before, active) {
            if a != b {
                hold_until = Some(tokio::time::Instant::now() + FAILOVER_RETAINED_HOLD);
                tracing::info!(
                    "mqtt: failed over to connection {}; retained messages wait {FAILOVER_RETAINED_HOLD:?}",
                    a + 1
                );
            }
        }
        if hold_until.is_some_and(|t| t <= tokio::time::Instant::now()) {
            hold_until = None;
            outbox.push_front(held.drain(..).collect(), &stats);
        }
        let holding = hold_until.is_some();
        let wake = async {
            match hold_until {
                Some(t) => tokio::time::sleep_until(t).await,
                None => std::future::pending().await,
            }
        };
        let Some((i, (epoch, session_present))) = chosen else {
            tokio::select! {
                _ = up.changed() => {}
                _ = outbox.ready.notified() => {}
                _ = wake => {}
            }
            continue;
        };
        let client = &clients[i];
        if born != Some((i, epoch)) {
            // The link's first connect subscribes whatever the broker kept: the configured
            // area may have changed since the session was made.
            let first = born.is_none();
            born = Some((i, epoch));
            if let Some(b) = &birth {
                if holding && b.retain {
                    hold(&mut held, b.clone());
                } else {
                    let _ = client.try_publish(b.topic.clone(), qos_of(b.qos), b.retain, b.payload.clone());
                }
            }
            if first || !session_present {
                for (filter, qos) in &subscriptions {
                    subscribe(client, &requests[i], filter, *qos);
                }
            }
        }
        if requests[i].any_refused.swap(false, Ordering::Relaxed) {
            let again: Vec<(String, Qos)> = std::mem::take(&mut *requests[i].refused.locked());
            let (client, requests) = (client.clone(), requests[i].clone());
            tokio::spawn(async move {
                tokio::time::sleep(SUBSCRIBE_RETRY).await;
                for (filter, qos) in again {
                    subscribe(&client, &requests, &filter, qos);
                }
            });
        }
        match outbox.pop() {
            Some(m) if holding && m.retain => hold(&mut held, m),
            Some(m) => {
                // Never wait inside a send to one connection: when it is lost, the message
                // goes to the next one instead of sitting in the dead one's channel.
                if let Err(
                    rumqttc::ClientError::TryRequest(rumqttc::Request::Publish(p))
                    | rumqttc::ClientError::Request(rumqttc::Request::Publish(p)),
                ) = client.try_publish(m.topic, qos_of(m.qos), m.retain, m.payload)
                {
                    outbox.push_front(vec![outgoing_of(p)], &stats);
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_millis(5)) => {}
                        _ = up.changed() => {}
                    }
                }
            }
            None => {
                tokio::select! {
                    _ = outbox.ready.notified() => {}
                    _ = up.changed() => {}
                    _ = wake => {}
                }
            }
        }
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
                    let transient = matches!(
                        e,
                        rumqttc::ConnectionError::Io(_)
                            | rumqttc::ConnectionError::NetworkTimeout
                            | rumqttc::ConnectionError::FlushTimeout
                    );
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_urls() {
        assert_eq!(
            parse_broker_url("mqtt://127.0.0.1:1883").unwrap(),
            BrokerUrl { tls: false, host: "127.0.0.1".into(), port: 1883 }
        );
        assert_eq!(parse_broker_url("mqtts://broker.city").unwrap().port, 8883);
        assert_eq!(parse_broker_url("mqtt://[::1]:1884").unwrap().host, "::1");
        // A list is refused with its reason (one broker per URL), not accepted as one odd host.
        for bad in [
            "udp://1.2.3.4:5",
            "mqtt://",
            "mqtt://host:99999",
            "mqtt://host:x",
            "mqtt://127.0.0.1:1883,mqtt://127.0.0.1:1884",
            "mqtt://a b:1883",
        ] {
            assert!(parse_broker_url(bad).is_err(), "{bad}");
        }
        // A cluster's nodes, in the order they are tried; the wrong one is named.
        let nodes = parse_broker_urls("mqtt://a:1883, mqtt://b:1884").unwrap();
        assert_eq!(nodes.iter().map(|b| b.port).collect::<Vec<_>>(), vec![1883, 1884]);
        assert!(parse_broker_urls("mqtt://a,mqtt://b:x").unwrap_err().contains("broker 2 of 2"));
        assert!(parse_broker_urls("mqtt://a,mqtts://b").unwrap_err().contains("mix"));
        let cfg: MqttConfig = toml::from_str("url = [\"mqtt://a\", \"mqtt://b\"]").unwrap();
        assert_eq!(
            cfg.url.as_deref(),
            Some("mqtt://a,mqtt://b"),
            "a TOML list is the same as --mqtt's comma-separated one"
        );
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
}
