//! The robot's ROS graph, through one rosbridge v2 WebSocket (rosbridge_suite's
//! ROSBRIDGE_PROTOCOL.md): the moderator *publishes* its gestures (latched `std_msgs/String`,
//! JSON) and, optionally, its state (the log line L(t), JSON in `std_msgs/String`), and
//! *subscribes* to the robot's pose (`sensor_msgs/NavSatFix`, `geometry_msgs/PoseStamped` or
//! `nav_msgs/Odometry`) and to merge requests (`std_msgs/Bool` or the merge datagram's JSON in
//! `std_msgs/String`).
//!
//! Delivery is acknowledged, not assumed: rosbridge v2 has no publish acknowledgement, so every
//! gesture publish is followed by a WebSocket ping whose pong (RFC 6455 §5.5.3: answered in
//! order, after everything sent before it was read) proves that rosbridge took the publish in.
//! Only then is the gesture counted as delivered. A gesture decided while rosbridge is away, or
//! whose pong does not come within [`ACK_TIMEOUT`], is counted and logged as *not delivered*.
//! The link reconnects with exponential back-off ([`MIN_BACKOFF`]..[`MAX_BACKOFF`]), advertises
//! and subscribes again, and re-publishes the latest gesture (marked `"resent": true`): the
//! gesture topic is latched, so a gesture node that (re)connects always gets the current command.
//!
//! Frames (REP 103/105): `PoseStamped`/`Odometry` positions are in a world-fixed frame
//! (`pose_frame`, default `map`) whose origin is at `map_anchor` (WGS84) and whose x axis points
//! to the compass heading `map_x_heading_deg` (90 = East, the ENU convention of REP 103).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;

mod input;
pub use input::{InputDecoder, RosInput};

use crate::gesture::GestureCommand;

/// How long a gesture publish may wait for rosbridge's pong before it counts as not delivered.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(1);
pub const MIN_BACKOFF: Duration = Duration::from_millis(100);
pub const MAX_BACKOFF: Duration = Duration::from_secs(2);
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// Inputs waiting for the decision loop; more are dropped (counted) — the loop reads them every
/// cycle, so this only fills when a publisher floods the topic.
const INPUT_QUEUE: usize = 64;
/// Gestures waiting for the link (transitions are seconds apart; this never fills in practice).
const GESTURE_QUEUE: usize = 16;

/// The robot's pose message type on ROS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum PoseType {
    #[serde(rename = "sensor_msgs/NavSatFix")]
    NavSatFix,
    #[serde(rename = "geometry_msgs/PoseStamped")]
    PoseStamped,
    #[serde(rename = "nav_msgs/Odometry")]
    Odometry,
}

impl PoseType {
    pub fn ros_name(self) -> &'static str {
        match self {
            Self::NavSatFix => "sensor_msgs/NavSatFix",
            Self::PoseStamped => "geometry_msgs/PoseStamped",
            Self::Odometry => "nav_msgs/Odometry",
        }
    }
}

/// The merge request message type on ROS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum MergeType {
    /// `data: true` = a road user at the gate wants to merge (held `merge.hold_s`).
    #[serde(rename = "std_msgs/Bool")]
    Bool,
    /// `data` is the UDP merge datagram's JSON, e.g. `{"merge": true, "camera": "gate"}`.
    #[serde(rename = "std_msgs/String")]
    JsonString,
}

impl MergeType {
    pub fn ros_name(self) -> &'static str {
        match self {
            Self::Bool => "std_msgs/Bool",
            Self::JsonString => "std_msgs/String",
        }
    }
}

/// `[ros]`: the rosbridge connection and the topics (see the module documentation).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RosSection {
    /// `ws://HOST:PORT` of rosbridge_websocket; absent = no ROS link (unless `gesture.sink`
    /// names one as `ws://HOST:PORT/TOPIC`).
    pub url: Option<String>,
    /// Where gestures go when `gesture.sink = "ros"`.
    pub gesture_topic: String,
    /// The moderator's state (the log line L(t) as JSON in `std_msgs/String`); absent = off.
    pub state_topic: Option<String>,
    pub state_rate_hz: f64,
    pub pose_topic: Option<String>,
    pub pose_type: PoseType,
    /// The frame `PoseStamped`/`Odometry` positions must be in (their `header.frame_id`).
    pub pose_frame: String,
    /// WGS84 [lat, lon] of that frame's origin; absent = `map.robot` (the standby point).
    pub map_anchor: Option<[f64; 2]>,
    /// Compass heading of the frame's x axis (90 = East: REP 103 ENU).
    pub map_x_heading_deg: f64,
    pub merge_topic: Option<String>,
    pub merge_type: MergeType,
}
impl Default for RosSection {
    fn default() -> Self {
        Self {
            url: Default::default(),
            gesture_topic: "/moderator/gesture".into(),
            state_topic: Default::default(),
            state_rate_hz: 2.0,
            pose_topic: Default::default(),
            pose_type: PoseType::PoseStamped,
            pose_frame: "map".into(),
            map_anchor: Default::default(),
            map_x_heading_deg: 90.0,
            merge_topic: Default::default(),
            merge_type: MergeType::Bool,
        }
    }
}

impl RosSection {
    /// The section's own checks (its wiring with `[gesture]` is checked by the config).
    pub fn validate(&self, out: &mut v2x::problems::Problems) {
        use v2x::problems::quoted;
        if let Some(u) = &self.url {
            let ok = u.strip_prefix("ws://").is_some_and(|h| !h.is_empty() && !h.contains('/'));
            out.require(ok, "ros.url", quoted(u), "is ws://HOST:PORT (rosbridge_websocket)");
        }
        for (k, t) in [
            ("ros.gesture_topic", Some(&self.gesture_topic)),
            ("ros.state_topic", self.state_topic.as_ref()),
            ("ros.pose_topic", self.pose_topic.as_ref()),
            ("ros.merge_topic", self.merge_topic.as_ref()),
        ] {
            if let Some(t) = t {
                out.require(
                    t.starts_with('/') && t.len() >= 2 && !t.contains(char::is_whitespace),
                    k,
                    quoted(t),
                    "a ROS topic name starts with / and has no spaces",
                );
            }
        }
        out.require(
            self.state_rate_hz > 0.0 && self.state_rate_hz <= 50.0,
            "ros.state_rate_hz",
            self.state_rate_hz,
            "must be within (0, 50]",
        );
        if let Some(a) = self.map_anchor {
            out.require(
                a[0].abs() <= 90.0 && a[1].abs() <= 180.0 && a[0].is_finite() && a[1].is_finite(),
                "ros.map_anchor",
                format!("{a:?}"),
                "not a [lat, lon] in degrees",
            );
        }
        out.require(
            self.map_x_heading_deg.is_finite(),
            "ros.map_x_heading_deg",
            self.map_x_heading_deg,
            "must be a finite number",
        );
    }
}

/// What the link needs, resolved from the config (see `RobotConfig::ros_link`).
#[derive(Debug, Clone)]
pub struct RosLinkConfig {
    pub url: String,
    /// Gestures are published here (None = gestures go elsewhere).
    pub gesture_topic: Option<String>,
    pub state_topic: Option<String>,
    pub state_every: Duration,
    pub inputs: InputDecoder,
}

/// Counters of the ROS link, for health and metrics.
#[derive(Debug, Default)]
pub struct RosStats {
    /// 1 once a link is started.
    pub configured: AtomicU64,
    /// 1 while the most recent gesture outcome is "not delivered".
    pub last_undelivered: AtomicU64,
    /// 1 while connected to rosbridge.
    pub connected: AtomicU64,
    /// Unix ms since when the link has been down (0 while up, or before the first attempt).
    pub down_since_unix_ms: AtomicU64,
    pub reconnects: AtomicU64,
    /// Total time without rosbridge after the first connection, ms.
    pub gap_ms: AtomicU64,
    pub gestures_delivered: AtomicU64,
    pub gestures_undelivered: AtomicU64,
    pub gestures_resent: AtomicU64,
    pub pose_received: AtomicU64,
    pub merge_received: AtomicU64,
    /// Inputs refused (wrong frame, no fix, bad values), with the last reason for health.
    pub inputs_rejected: AtomicU64,
    pub state_published: AtomicU64,
}

/// The decision loop's end of the link.
pub struct RosLink {
    gestures: Option<mpsc::Sender<GestureCommand>>,
    state: Option<mpsc::Sender<String>>,
    /// Keeps the gesture queue open while the link lives, even when gestures go elsewhere.
    _gestures_open: mpsc::Sender<GestureCommand>,
    state_every: Duration,
    last_state: Option<Instant>,
    pub inputs: mpsc::Receiver<RosInput>,
    stats: Arc<RosStats>,
    task: tokio::task::JoinHandle<()>,
}

impl RosLink {
    /// Starts the link task on the current tokio runtime; it connects in the background.
    pub fn spawn(cfg: RosLinkConfig, stats: Arc<RosStats>) -> Self {
        let (gtx, grx) = mpsc::channel(GESTURE_QUEUE);
        let (stx, srx) = mpsc::channel(2);
        let (itx, irx) = mpsc::channel(INPUT_QUEUE);
        let has_gestures = cfg.gesture_topic.is_some();
        let has_state = cfg.state_topic.is_some();
        let state_every = cfg.state_every;
        stats.configured.store(1, Ordering::Relaxed);
        let task = tokio::spawn(link_task(cfg, stats.clone(), grx, srx, itx));
        Self {
            gestures: has_gestures.then(|| gtx.clone()),
            _gestures_open: gtx,
            state: has_state.then_some(stx),
            state_every,
            last_state: None,
            inputs: irx,
            stats,
            task,
        }
    }

    /// Hands a gesture to the link (never blocks). The link counts it delivered or not.
    pub fn send_gesture(&self, cmd: &GestureCommand) {
        if let Some(tx) = &self.gestures {
            if tx.try_send(cmd.clone()).is_err() {
                self.stats.gestures_undelivered.fetch_add(1, Ordering::Relaxed);
                self.stats.last_undelivered.store(1, Ordering::Relaxed);
                tracing::warn!(
                    "gesture {} at {} ms NOT delivered: the ROS link's queue is full",
                    cmd.command,
                    cmd.t_unix_ms
                );
            }
        }
    }

    /// Whether the state topic is due at `now` (at most `state_rate_hz`).
    pub fn state_due(&mut self, now: Instant) -> bool {
        if self.state.is_none() || self.last_state.is_some_and(|t| now.saturating_duration_since(t) < self.state_every)
        {
            return false;
        }
        self.last_state = Some(now);
        true
    }

    /// Publishes the state JSON (dropped while the link is busy or away: it is periodic).
    pub fn send_state(&self, json: String) {
        if let Some(tx) = &self.state {
            let _ = tx.try_send(json);
        }
    }

    /// Closes the gesture and state queues and waits (at most `limit`) until the link has
    /// delivered or given up on what it holds.
    pub async fn close(self, limit: Duration) {
        let Self { gestures, state, _gestures_open, task, .. } = self;
        drop((gestures, state, _gestures_open));
        if tokio::time::timeout(limit, task).await.is_err() {
            tracing::warn!("ROS link: still busy after {:.1} s at shutdown", limit.as_secs_f64());
        }
    }
}

fn unix_ms_now() -> u64 {
    v2x::units::unix_ms(std::time::SystemTime::now())
}

#[derive(Serialize)]
struct Wire<'a> {
    #[serde(flatten)]
    cmd: &'a GestureCommand,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    resent: bool,
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A gesture published and waiting for its pong.
struct Pending {
    seq: u64,
    cmd: GestureCommand,
    sent: Instant,
}

struct LinkState {
    cfg: RosLinkConfig,
    stats: Arc<RosStats>,
    /// The latest gesture decided: re-published on every reconnection.
    latest: Option<GestureCommand>,
    pending: VecDeque<Pending>,
    seq: u64,
    /// The gesture queue closed: deliver what is pending, then end.
    closing: bool,
}

impl LinkState {
    fn undelivered(&self, cmd: &GestureCommand, why: &str) {
        self.stats.gestures_undelivered.fetch_add(1, Ordering::Relaxed);
        self.stats.last_undelivered.store(1, Ordering::Relaxed);
        tracing::warn!("gesture {} decided at {} ms NOT delivered: {why}", cmd.command, cmd.t_unix_ms);
    }

    fn fail_pending(&mut self, why: &str) {
        while let Some(p) = self.pending.pop_front() {
            self.undelivered(&p.cmd, why);
        }
    }

    async fn publish_gesture(&mut self, ws: &mut Ws, cmd: GestureCommand, resent: bool) -> Result<(), String> {
        let topic = self.cfg.gesture_topic.as_deref().unwrap_or_default();
        let data = serde_json::to_string(&Wire { cmd: &cmd, resent }).map_err(|e| e.to_string())?;
        let op = serde_json::json!({"op": "publish", "topic": topic, "msg": {"data": data}});
        self.seq += 1;
        let seq = self.seq;
        self.pending.push_back(Pending { seq, cmd, sent: Instant::now() });
        ws.feed(Message::text(op.to_string())).await.map_err(|e| e.to_string())?;
        ws.send(Message::Ping(seq.to_be_bytes().to_vec().into())).await.map_err(|e| e.to_string())?;
        if resent {
            self.stats.gestures_resent.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    }

    fn on_pong(&mut self, payload: &[u8]) {
        let Ok(b) = <[u8; 8]>::try_from(payload) else { return };
        let seq = u64::from_be_bytes(b);
        while self.pending.front().is_some_and(|p| p.seq <= seq) {
            let p = self.pending.pop_front().expect("checked");
            self.stats.gestures_delivered.fetch_add(1, Ordering::Relaxed);
            if self.pending.is_empty() {
                self.stats.last_undelivered.store(0, Ordering::Relaxed);
            }
            tracing::debug!(
                "gesture {} delivered to rosbridge in {:.1} ms",
                p.cmd.command,
                p.sent.elapsed().as_secs_f64() * 1e3
            );
        }
    }

    /// One connection: advertise, subscribe, re-publish the latest gesture, then serve until
    /// the connection fails (Err) or the gesture queue closed and nothing is pending (Ok).
    async fn session(
        &mut self,
        ws: &mut Ws,
        gestures: &mut mpsc::Receiver<GestureCommand>,
        state: &mut mpsc::Receiver<String>,
        inputs: &mpsc::Sender<RosInput>,
    ) -> Result<(), String> {
        let err = |e: tokio_tungstenite::tungstenite::Error| e.to_string();
        if let Some(t) = &self.cfg.gesture_topic {
            // Latched: a gesture node that subscribes later still gets the current command.
            let adv = serde_json::json!({"op": "advertise", "topic": t, "type": "std_msgs/String", "latch": true, "queue_size": 10});
            ws.feed(Message::text(adv.to_string())).await.map_err(err)?;
        }
        if let Some(t) = &self.cfg.state_topic {
            let adv = serde_json::json!({"op": "advertise", "topic": t, "type": "std_msgs/String", "queue_size": 2});
            ws.feed(Message::text(adv.to_string())).await.map_err(err)?;
        }
        for (t, ty) in self.cfg.inputs.subscriptions() {
            let sub = serde_json::json!({"op": "subscribe", "topic": t, "type": ty, "queue_length": 10});
            ws.feed(Message::text(sub.to_string())).await.map_err(err)?;
        }
        ws.flush().await.map_err(err)?;
        if let Some(cmd) = self.latest.clone() {
            self.publish_gesture(ws, cmd, true).await?;
        }
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        loop {
            if self.closing && self.pending.is_empty() {
                let _ = ws.close(None).await;
                return Ok(());
            }
            tokio::select! {
                g = gestures.recv(), if !self.closing => match g {
                    Some(cmd) => {
                        self.latest = Some(cmd.clone());
                        self.publish_gesture(ws, cmd, false).await?;
                    }
                    None => self.closing = true,
                },
                s = state.recv(), if !self.closing && self.cfg.state_topic.is_some() => {
                    if let (Some(json), Some(t)) = (s, &self.cfg.state_topic) {
                        let op = serde_json::json!({"op": "publish", "topic": t, "msg": {"data": json}});
                        ws.send(Message::text(op.to_string())).await.map_err(err)?;
                        self.stats.state_published.fetch_add(1, Ordering::Relaxed);
                    }
                },
                m = ws.next() => match m {
                    None => return Err("connection closed by rosbridge".into()),
                    Some(Err(e)) => return Err(e.to_string()),
                    Some(Ok(Message::Pong(p))) => self.on_pong(&p),
                    Some(Ok(Message::Close(_))) => return Err("rosbridge closed the connection".into()),
                    Some(Ok(Message::Text(t))) => match self.cfg.inputs.decode(t.as_str()) {
                        Some(Ok(input)) => {
                            let counter = match input { RosInput::Pose(_) => &self.stats.pose_received, RosInput::Merge(_) => &self.stats.merge_received };
                            counter.fetch_add(1, Ordering::Relaxed);
                            if inputs.try_send(input).is_err() {
                                self.stats.inputs_rejected.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Some(Err(why)) => {
                            self.stats.inputs_rejected.fetch_add(1, Ordering::Relaxed);
                            tracing::debug!("ROS input refused: {why}");
                        }
                        None => tracing::debug!("rosbridge: {}", t.as_str()),
                    },
                    Some(Ok(_)) => {}
                },
                _ = tick.tick() => {
                    if self.pending.front().is_some_and(|p| p.sent.elapsed() > ACK_TIMEOUT) {
                        return Err(format!("no pong from rosbridge within {} ms", ACK_TIMEOUT.as_millis()));
                    }
                }
            }
        }
    }
}

async fn link_task(
    cfg: RosLinkConfig,
    stats: Arc<RosStats>,
    mut gestures: mpsc::Receiver<GestureCommand>,
    mut state: mpsc::Receiver<String>,
    inputs: mpsc::Sender<RosInput>,
) {
    let url = cfg.url.clone();
    let mut s = LinkState { cfg, stats: stats.clone(), latest: None, pending: VecDeque::new(), seq: 0, closing: false };
    let mut backoff = MIN_BACKOFF;
    let mut ever_connected = false;
    let mut down_since = Instant::now();
    stats.down_since_unix_ms.store(unix_ms_now(), Ordering::Relaxed);
    loop {
        let connected =
            match tokio::time::timeout(CONNECT_TIMEOUT, tokio_tungstenite::connect_async(url.as_str())).await {
                Ok(Ok((ws, _))) => Ok(ws),
                Ok(Err(e)) => Err(e.to_string()),
                Err(_) => Err("connect timed out".to_string()),
            };
        match connected {
            Ok(mut ws) => {
                backoff = MIN_BACKOFF;
                stats.connected.store(1, Ordering::Relaxed);
                stats.down_since_unix_ms.store(0, Ordering::Relaxed);
                if ever_connected {
                    let gap = down_since.elapsed();
                    stats.reconnects.fetch_add(1, Ordering::Relaxed);
                    stats.gap_ms.fetch_add(gap.as_millis() as u64, Ordering::Relaxed);
                    tracing::info!("rosbridge {url}: reconnected after {:.1} s", gap.as_secs_f64());
                } else {
                    tracing::info!("rosbridge {url}: connected");
                }
                ever_connected = true;
                let r = s.session(&mut ws, &mut gestures, &mut state, &inputs).await;
                stats.connected.store(0, Ordering::Relaxed);
                stats.down_since_unix_ms.store(unix_ms_now(), Ordering::Relaxed);
                down_since = Instant::now();
                match r {
                    Ok(()) => return,
                    Err(e) => {
                        tracing::warn!("rosbridge {url}: {e}; reconnecting");
                        s.fail_pending(&format!("rosbridge {url}: {e}"));
                    }
                }
            }
            Err(e) => {
                if s.closing {
                    return;
                }
                tracing::debug!("rosbridge {url}: {e}; next try in {} ms", backoff.as_millis());
            }
        }
        if s.closing {
            return;
        }
        // Wait out the back-off; gestures decided meanwhile cannot be delivered, state
        // messages are dropped (they are periodic).
        let until = tokio::time::Instant::now() + backoff;
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(until) => break,
                g = gestures.recv() => match g {
                    Some(cmd) => {
                        s.undelivered(&cmd, &format!("rosbridge {url} is not connected"));
                        s.latest = Some(cmd);
                    }
                    None => return,
                },
                // Guarded: a closed state queue (no state topic) would be ready for ever.
                Some(_) = state.recv(), if s.cfg.state_topic.is_some() => {}
            }
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use v2x::geo::LocalFrame;

    /// With rosbridge unreachable a gesture is counted as not delivered, never as delivered,
    /// and the link keeps trying (the rig in tests/ros/ checks the same against real rosbridge).
    #[tokio::test(flavor = "current_thread")]
    async fn unreachable_rosbridge_counts_undelivered() {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port(); // closed after drop
        let stats = Arc::new(RosStats::default());
        let cfg = RosLinkConfig {
            url: format!("ws://127.0.0.1:{port}"),
            gesture_topic: Some("/g".into()),
            state_topic: None,
            state_every: Duration::from_secs(1),
            inputs: InputDecoder {
                pose: None,
                pose_frame: "map".into(),
                anchor: LocalFrame::new(52.267, 10.521),
                x_heading_deg: 90.0,
                merge: None,
            },
        };
        let link = RosLink::spawn(cfg, stats.clone());
        tokio::time::sleep(Duration::from_millis(50)).await;
        link.send_gesture(&GestureCommand { command: "STOP", reason: "car".into(), t_unix_ms: 1 });
        tokio::time::sleep(Duration::from_millis(400)).await;
        assert_eq!(stats.gestures_delivered.load(Ordering::Relaxed), 0);
        assert_eq!(stats.gestures_undelivered.load(Ordering::Relaxed), 1);
        assert_eq!((stats.connected.load(Ordering::Relaxed), stats.last_undelivered.load(Ordering::Relaxed)), (0, 1));
        link.close(Duration::from_secs(1)).await;
    }
}
