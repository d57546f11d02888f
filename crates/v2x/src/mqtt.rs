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

/// `[mqtt]`, the same section on both units.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MqttConfig {
    /// `mqtt://HOST[:PORT]` (1883) or `mqtts://HOST[:PORT]` (8883); absent = no broker.
    #[serde(default)]
    pub url: Option<String>,
    /// Default: `<unit>-<station id>` (a broker drops an older session with the same id).
    #[serde(default)]
    pub client_id: Option<String>,
    #[serde(default)]
    pub username: Option<String>,
    /// A file holding the password (kept out of the config; the first line is used).
    #[serde(default)]
    pub password_file: Option<String>,
    /// PEM CA certificate(s) the broker's certificate must chain to (mqtts://).
    #[serde(default)]
    pub ca_file: Option<String>,
    /// PEM client certificate and its PKCS#8/SEC1/RSA key, for brokers that require them.
    #[serde(default)]
    pub client_cert: Option<String>,
    #[serde(default)]
    pub client_key: Option<String>,
    #[serde(default = "d_prefix")]
    pub topic_prefix: String,
    #[serde(default = "d_zoom")]
    pub tile_zoom: u8,
    /// Messages kept while the broker is away; the oldest is dropped when full.
    #[serde(default = "d_buffer")]
    pub buffer_messages: usize,
    #[serde(default = "d_keep_alive")]
    pub keep_alive_s: u64,
    /// polecam: also publish every CPM as JSON on `<prefix>/json/cpm/…`.
    #[serde(default)]
    pub json: bool,
    /// polecam: how often the retained health status is refreshed.
    #[serde(default = "d_health_every")]
    pub health_every_s: f64,
    /// moderator: how far beyond the approach distance the subscribed tiles reach (a pole
    /// reports objects up to its cameras' range away from itself, ≈ 120 m).
    #[serde(default = "d_margin")]
    pub margin_m: f64,
    /// moderator: how often the retained state topic is refreshed.
    #[serde(default = "d_state_every")]
    pub state_every_s: f64,
}
fn d_prefix() -> String {
    "its/v1".into()
}
fn d_zoom() -> u8 {
    tile::DEFAULT_ZOOM
}
fn d_buffer() -> usize {
    1_024
}
fn d_keep_alive() -> u64 {
    5
}
fn d_health_every() -> f64 {
    5.0
}
fn d_margin() -> f64 {
    150.0
}
fn d_state_every() -> f64 {
    1.0
}

impl Default for MqttConfig {
    fn default() -> Self {
        toml::from_str("").expect("mqtt defaults")
    }
}

/// A parsed broker URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BrokerUrl {
    pub tls: bool,
    pub host: String,
    pub port: u16,
}

impl std::fmt::Display for BrokerUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}://{}:{}", if self.tls { "mqtts" } else { "mqtt" }, self.host, self.port)
    }
}

/// `mqtt://HOST[:PORT]` or `mqtts://HOST[:PORT]`.
pub fn parse_broker_url(url: &str) -> Result<BrokerUrl, String> {
    let (tls, rest) = if let Some(r) = url.strip_prefix("mqtt://") {
        (false, r)
    } else if let Some(r) = url.strip_prefix("mqtts://") {
        (true, r)
    } else {
        return Err("must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT]".into());
    };
    let rest = rest.trim_end_matches('/');
    let (host, port) = match rest.rsplit_once(':') {
        Some((h, p)) if !h.ends_with(']') || h.starts_with('[') => (h, p.parse::<u16>().map_err(|_| format!("port {p:?} is not a number 1..65535"))?),
        _ => (rest, if tls { 8883 } else { 1883 }),
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || port == 0 {
        return Err("needs a host and a port above 0".into());
    }
    Ok(BrokerUrl { tls, host: host.to_string(), port })
}

impl MqttConfig {
    /// Adds every problem of the section to `out`.
    pub fn validate(&self, out: &mut Problems) {
        if let Some(u) = &self.url {
            match parse_broker_url(u) {
                Err(why) => out.push("mqtt.url", format!("{u:?}"), why),
                Ok(b) if !b.tls && (self.ca_file.is_some() || self.client_cert.is_some()) => {
                    out.push("mqtt.url", format!("{u:?}"), "ca_file / client_cert are given but the URL is not mqtts://".to_string())
                }
                Ok(_) => {}
            }
        }
        if self.client_cert.is_some() != self.client_key.is_some() {
            out.push("mqtt.client_key", format!("{:?}", self.client_key), "client_cert and client_key go together".to_string());
        }
        if self.password_file.is_some() && self.username.is_none() {
            out.push("mqtt.username", "absent", "a password needs a username (MQTT 3.1.1 §3.1.2.9)");
        }
        if self.topic_prefix.is_empty() || self.topic_prefix.contains(['+', '#']) || self.topic_prefix.ends_with('/') {
            out.push("mqtt.topic_prefix", format!("{:?}", self.topic_prefix), "must be a topic without wildcards or a trailing '/'".to_string());
        }
        if !(1..=tile::MAX_ZOOM).contains(&self.tile_zoom) {
            out.push("mqtt.tile_zoom", self.tile_zoom.to_string(), format!("must be within 1..{}", tile::MAX_ZOOM));
        }
        if self.buffer_messages == 0 {
            out.push("mqtt.buffer_messages", 0, "must be at least 1");
        }
        // rumqttc refuses a keep-alive below 5 s.
        if !(5..=3600).contains(&self.keep_alive_s) {
            out.push("mqtt.keep_alive_s", self.keep_alive_s.to_string(), "must be within 5..3600".to_string());
        }
        if !(self.health_every_s >= 0.5 && self.health_every_s <= 3600.0) {
            out.push("mqtt.health_every_s", self.health_every_s.to_string(), "must be within 0.5..3600".to_string());
        }
        if !(self.state_every_s >= 0.1 && self.state_every_s <= 3600.0) {
            out.push("mqtt.state_every_s", self.state_every_s.to_string(), "must be within 0.1..3600".to_string());
        }
        if !(self.margin_m >= 0.0 && self.margin_m <= 5_000.0) {
            out.push("mqtt.margin_m", self.margin_m.to_string(), "must be within 0..5000".to_string());
        }
    }

    pub fn topics(&self) -> Topics {
        Topics { prefix: self.topic_prefix.clone(), zoom: self.tile_zoom }
    }

    /// The client options: broker, id, credentials, TLS (files read now, each error naming
    /// its key and file) and the last will.
    pub fn options(&self, default_client_id: &str, will: Option<Outgoing>, resolve: impl Fn(&str) -> PathBuf) -> Result<MqttOptions, String> {
        let url = self.url.as_deref().ok_or("mqtt.url: no broker configured")?;
        let broker = parse_broker_url(url).map_err(|e| format!("mqtt.url {url:?}: {e}"))?;
        let id = self.client_id.clone().unwrap_or_else(|| default_client_id.to_string());
        let mut o = MqttOptions::new(id, broker.host.clone(), broker.port);
        o.set_keep_alive(Duration::from_secs(self.keep_alive_s));
        o.set_clean_session(true);
        o.set_max_packet_size(64 * 1024, 64 * 1024);
        let read = |key: &str, v: &str| -> Result<Vec<u8>, String> {
            let p = resolve(v);
            std::fs::read(&p).map_err(|e| format!("{key} {}: {e}", p.display()))
        };
        if let Some(user) = &self.username {
            let password = match &self.password_file {
                Some(f) => String::from_utf8_lossy(&read("mqtt.password_file", f)?).lines().next().unwrap_or("").to_string(),
                None => String::new(),
            };
            o.set_credentials(user.clone(), password);
        }
        if broker.tls {
            install_crypto_provider();
            let ca = match &self.ca_file {
                Some(f) => read("mqtt.ca_file", f)?,
                None => return Err("mqtt.ca_file: mqtts:// needs the CA that signed the broker's certificate".into()),
            };
            let client_auth = match (&self.client_cert, &self.client_key) {
                (Some(c), Some(k)) => Some((read("mqtt.client_cert", c)?, read("mqtt.client_key", k)?)),
                _ => None,
            };
            o.set_transport(Transport::tls_with_config(TlsConfiguration::Simple { ca, alpn: None, client_auth }));
        }
        if let Some(w) = will {
            o.set_last_will(LastWill::new(w.topic, w.payload, w.qos, w.retain));
        }
        Ok(o)
    }
}

/// rustls needs one process-wide crypto provider; ring builds everywhere Rust does.
#[allow(deprecated)] // ring has no post-quantum key exchange; the broker link does not need one.
fn install_crypto_provider() {
    let _ = rustls::crypto::ring::default_provider().install_default();
}

/// The topic names of [the scheme](self).
#[derive(Debug, Clone)]
pub struct Topics {
    pub prefix: String,
    pub zoom: u8,
}

/// A message kind's topic level.
pub fn kind_level(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::Cpm => "cpm",
        MessageKind::Cam => "cam",
        MessageKind::Denm => "denm",
    }
}

/// The QoS of a message kind: DENMs (warnings) are delivered at least once, the periodic
/// CAM/CPM at most once (the next one follows within 100 ms–1 s anyway).
pub fn kind_qos(kind: MessageKind) -> QoS {
    match kind {
        MessageKind::Denm => QoS::AtLeastOnce,
        MessageKind::Cam | MessageKind::Cpm => QoS::AtMostOnce,
    }
}

impl Topics {
    pub fn tile(&self, lat_deg: f64, lon_deg: f64) -> String {
        tile::topic_levels(&tile::quadkey(lat_deg, lon_deg, self.zoom))
    }

    /// Where a sender at (lat, lon) publishes a message of `kind`.
    pub fn message(&self, kind: MessageKind, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/{}/{}/{station_id}", self.prefix, kind_level(kind), self.tile(lat_deg, lon_deg))
    }

    pub fn json(&self, kind: MessageKind, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/json/{}/{}/{station_id}", self.prefix, kind_level(kind), self.tile(lat_deg, lon_deg))
    }

    pub fn health(&self, lat_deg: f64, lon_deg: f64, station_id: u32) -> String {
        format!("{}/health/{}/{station_id}", self.prefix, self.tile(lat_deg, lon_deg))
    }

    pub fn moderator_state(&self, station_id: u32) -> String {
        format!("{}/moderator/{station_id}/state", self.prefix)
    }

    pub fn moderator_gesture(&self, station_id: u32) -> String {
        format!("{}/moderator/{station_id}/gesture", self.prefix)
    }

    /// One wildcard filter per (kind, tile key): everything of that kind sent from inside.
    pub fn area_filters(&self, kinds: &[MessageKind], quadkeys: &[String]) -> Vec<String> {
        kinds.iter().flat_map(|k| quadkeys.iter().map(move |q| format!("{}/{}/{}/#", self.prefix, kind_level(*k), tile::topic_levels(q)))).collect()
    }

    /// The kind and sender of a message topic (`<prefix>/<kind>/<tile…>/<station>`); `None`
    /// for anything else (JSON, health, other prefixes).
    pub fn parse(&self, topic: &str) -> Option<(MessageKind, u32)> {
        let rest = topic.strip_prefix(&self.prefix)?.strip_prefix('/')?;
        let (kind, rest) = rest.split_once('/')?;
        let kind = match kind {
            "cpm" => MessageKind::Cpm,
            "cam" => MessageKind::Cam,
            "denm" => MessageKind::Denm,
            _ => return None,
        };
        let (tile, station) = rest.rsplit_once('/')?;
        if !tile.split('/').all(|d| matches!(d, "0" | "1" | "2" | "3")) {
            return None;
        }
        Some((kind, station.parse().ok()?))
    }
}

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

/// Back-off between connection attempts.
const BACKOFF_MIN: Duration = Duration::from_millis(200);
const BACKOFF_MAX: Duration = Duration::from_secs(5);
/// Requests between the drainer and rumqttc's event loop (the buffer that counts is ours).
const CLIENT_CHANNEL: usize = 64;
/// Received messages waiting for the consumer.
const INCOMING_QUEUE: usize = 1_024;

impl MqttLink {
    /// Starts the link (inside a tokio runtime). `birth` is published on every connect (a
    /// retained "online" status); `subscriptions` are (re-)subscribed on every connect.
    pub fn spawn(options: MqttOptions, buffer_messages: usize, birth: Option<Outgoing>, subscriptions: Vec<(String, QoS)>, stats: Arc<MqttStats>) -> Self {
        let broker = format!("{}:{}", options.broker_address().0, options.broker_address().1);
        let (client, mut eventloop) = AsyncClient::new(options, CLIENT_CHANNEL);
        no_delay(&mut eventloop);
        let outbox = Arc::new(Outbox { queue: Mutex::new(VecDeque::with_capacity(buffer_messages.min(4_096))), capacity: buffer_messages.max(1), ready: tokio::sync::Notify::new() });
        let (tx, incoming) = tokio::sync::mpsc::channel(INCOMING_QUEUE);
        let (closing, closing_rx) = tokio::sync::watch::channel(false);
        let (connected_tx, connected_rx) = tokio::sync::watch::channel(false);
        let connection = tokio::spawn(run_connection(eventloop, client.clone(), birth, subscriptions, stats.clone(), tx, connected_tx, closing_rx.clone(), broker.clone()));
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
    client: AsyncClient,
    birth: Option<Outgoing>,
    subscriptions: Vec<(String, QoS)>,
    stats: Arc<MqttStats>,
    incoming: tokio::sync::mpsc::Sender<Incoming>,
    connected: tokio::sync::watch::Sender<bool>,
    mut closing: tokio::sync::watch::Receiver<bool>,
    broker: String,
) {
    let mut backoff = BACKOFF_MIN;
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
                tokio::select! {
                    _ = tokio::time::sleep(backoff) => {}
                    _ = closing.changed() => {}
                }
                if *closing.borrow() {
                    break;
                }
                backoff = (backoff * 2).min(BACKOFF_MAX);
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

pub use rumqttc::QoS as MqttQos;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_urls() {
        assert_eq!(parse_broker_url("mqtt://127.0.0.1:1883").unwrap(), BrokerUrl { tls: false, host: "127.0.0.1".into(), port: 1883 });
        assert_eq!(parse_broker_url("mqtts://broker.city").unwrap().port, 8883);
        assert_eq!(parse_broker_url("mqtt://[::1]:1884").unwrap().host, "::1");
        for bad in ["udp://1.2.3.4:5", "mqtt://", "mqtt://host:99999", "mqtt://host:x"] {
            assert!(parse_broker_url(bad).is_err(), "{bad}");
        }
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
