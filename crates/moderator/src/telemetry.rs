//! Health, Prometheus metrics and the live view of the moderator over HTTP (`[telemetry]
//! listen`): `GET /health` answers `{"status": "ok"|"degraded", "state", "reasons"}` (HTTP 200 /
//! 503), `GET /metrics` the text format, `GET /live` the page (the road and the Zone of Danger
//! with the fused objects, the state and gesture, a timeline of STOP/PASS and merge requests,
//! message rates) and `GET /live/state.json` its data. Values are read at request time.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::anyhow;
use serde_json::json;
use v2x::link::LinkStats;

use crate::decision::State;
use crate::log::{LogLine, RxEvent};
use crate::ros::RosStats;
use v2x::sync::Locked;

/// Counters for health, metrics and the end-of-run summary.
#[derive(Debug, Default)]
pub struct ModeratorStats {
    pub cycles: AtomicU64,
    pub stops: AtomicU64,
    pub passes: AtomicU64,
    pub cams_sent: AtomicU64,
    pub denms_repeated: AtomicU64,
    pub gesture_errors: AtomicU64,
    pub cpms: AtomicU64,
    pub cams: AtomicU64,
    pub denms: AtomicU64,
    /// 0 = SAFE, 1 = DANGER.
    pub state: AtomicU64,
    /// Milliseconds since the last CPM (u64::MAX = never), updated every cycle.
    pub cpm_age_ms: AtomicU64,
    pub merge: AtomicU64,
    /// Received states refused: measured longer ago than the fusion age limit / in the future.
    pub rx_too_old: AtomicU64,
    pub rx_future: AtomicU64,
    /// GeoBroadcasts (CAM/CPM) for an area the robot is not in.
    pub rx_outside_area: AtomicU64,
    /// 1 while a configured pose feed is stale and CAMs carry the standby point.
    pub pose_fallback: AtomicU64,
    /// Per approach (0: before the zone, 1: after it): how far the poles' CPMs state they
    /// perceive beyond the zone, and how far the horizon and the envelope need (m; updated
    /// every cycle, u64::MAX before the first).
    pub approach_perceived_m: [AtomicU64; 2],
    pub approach_needed_m: [AtomicU64; 2],
    /// The ROS link's counters (all zero without one).
    pub ros: Arc<RosStats>,
    /// The broker link's counters, once `[mqtt]` opened one.
    pub mqtt: std::sync::OnceLock<Arc<v2x::broker::BrokerStats>>,
    /// Messages that arrived by both paths and were used once (counted on the later path).
    pub duplicates_obu: AtomicU64,
    pub duplicates_mqtt: AtomicU64,
    /// Messages taken from the broker (after de-duplication).
    pub mqtt_messages: AtomicU64,
    /// Broker messages that did not decode (or had an unknown topic).
    pub mqtt_rejected: AtomicU64,
}

/// What the live page shows: the last cycle's log line, a timeline of recent cycles, and the
/// messages received in the last seconds. Updated once per cycle by the loop.
#[derive(Default)]
pub struct LiveBoard {
    inner: Mutex<Board>,
    /// The incident recorder, when `[record] incidents` is on: its index on the page, and
    /// the operator's trigger (`POST /record/incident`).
    incidents: Mutex<Option<v2x::recording::IncidentHandle>>,
}

#[derive(Default)]
struct Board {
    line: Option<LogLine>,
    /// (t_s, DANGER?, merge?) of the last TIMELINE_S seconds of cycles.
    timeline: VecDeque<(f64, bool, bool)>,
    /// (t_s, cpm, cam, denm) received per cycle, same window.
    received: VecDeque<(f64, u32, u32, u32)>,
}

const TIMELINE_S: f64 = 60.0;

impl LiveBoard {
    pub fn set_incidents(&self, handle: v2x::recording::IncidentHandle) {
        *self.incidents.locked() = Some(handle);
    }

    fn incidents(&self) -> Option<v2x::recording::IncidentHandle> {
        self.incidents.locked().clone()
    }

    pub fn update(&self, l: &LogLine) {
        let mut b = self.inner.locked();
        let count = |k: &str| {
            l.rx.iter()
                .filter(|e| {
                    matches!(
                        (k, e),
                        ("cpm", RxEvent::Cpm { .. }) | ("cam", RxEvent::Cam { .. }) | ("denm", RxEvent::Denm { .. })
                    )
                })
                .count() as u32
        };
        b.timeline.push_back((l.t_s, l.state == State::Danger, l.merge));
        b.received.push_back((l.t_s, count("cpm"), count("cam"), count("denm")));
        while b.timeline.front().is_some_and(|f| l.t_s - f.0 > TIMELINE_S) {
            b.timeline.pop_front();
        }
        while b.received.front().is_some_and(|f| l.t_s - f.0 > 5.0) {
            b.received.pop_front();
        }
        match &mut b.line {
            Some(old) => old.clone_from(l),
            None => b.line = Some(l.clone()),
        }
    }

    fn state(&self) -> serde_json::Value {
        let b = self.inner.locked();
        let span = match (b.received.front(), b.received.back()) {
            (Some(a), Some(z)) if z.0 > a.0 => z.0 - a.0,
            _ => 1.0,
        };
        let rate = |f: fn(&(f64, u32, u32, u32)) -> u32| {
            (b.received.iter().map(f).sum::<u32>() as f64 / span * 10.0).round() / 10.0
        };
        json!({
            "now": b.line,
            "timeline": b.timeline.iter().map(|&(t, d, m)| json!([t, if d { "DANGER" } else { "SAFE" }, m])).collect::<Vec<_>>(),
            "rates_per_s": {"cpm": rate(|r| r.1), "cam": rate(|r| r.2), "denm": rate(|r| r.3)},
        })
    }
}

const PAGE: &str = include_str!("live_page.html");

/// What `/metrics` answers with: the OpenMetrics text that `prometheus-client` encodes.
pub const METRICS_CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

fn health(stats: &ModeratorStats, stale_after: Duration) -> (bool, serde_json::Value) {
    let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let mut reasons = Vec::new();
    let age = l(&stats.cpm_age_ms);
    if age == u64::MAX || age > stale_after.as_millis() as u64 {
        reasons.push(if age == u64::MAX {
            "no CPM received yet".to_string()
        } else {
            format!("no CPM for {:.1} s", age as f64 / 1000.0)
        });
    }
    if l(&stats.pose_fallback) == 1 {
        reasons.push("robot pose: no fresh pose, CAMs carry the standby point".to_string());
    }
    for (i, side) in ["before", "after"].iter().enumerate() {
        let (have, need) = (l(&stats.approach_perceived_m[i]), l(&stats.approach_needed_m[i]));
        if need != u64::MAX && have < need {
            reasons.push(format!(
                "the poles perceive {have} m beyond the zone on the approach {side} it; the horizon and the envelope need {need} m: merges that cross it see STOP"
            ));
        }
    }
    if l(&stats.gesture_errors) > 0 {
        reasons.push(format!("{} gesture commands failed", l(&stats.gesture_errors)));
    }
    let ros = &stats.ros;
    if l(&ros.configured) == 1 && l(&ros.connected) == 0 {
        let since = l(&ros.down_since_unix_ms);
        let down_s = v2x::units::unix_ms(std::time::SystemTime::now()).saturating_sub(since) as f64 / 1000.0;
        reasons.push(format!("rosbridge not connected for {down_s:.1} s ({} reconnects so far)", l(&ros.reconnects)));
    }
    if l(&ros.last_undelivered) == 1 {
        reasons.push(format!(
            "the latest gesture was not delivered to ROS ({} undelivered in all)",
            l(&ros.gestures_undelivered)
        ));
    }
    if let Some(m) = stats.mqtt.get() {
        if let Some(why) = m.degraded_reason(Duration::from_secs(30)) {
            reasons.push(why);
        }
    }
    let ok = reasons.is_empty();
    (
        ok,
        json!({"status": if ok { "ok" } else { "degraded" }, "state": if l(&stats.state) == 1 { "DANGER" } else { "SAFE" }, "reasons": reasons}),
    )
}

fn metrics(stats: &ModeratorStats, link: &LinkStats) -> String {
    use prometheus_client::metrics::{counter::Counter, family::Family, gauge::Gauge};
    let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let mut r = prometheus_client::registry::Registry::with_prefix("moderator");
    let counter = |v: u64| {
        let c: Counter = Counter::default();
        c.inc_by(v);
        c
    };
    let gauge = |v: i64| {
        let g: Gauge = Gauge::default();
        g.set(v);
        g
    };
    r.register("cycles", "Decision cycles", counter(l(&stats.cycles)));
    r.register("stops", "STOP decisions", counter(l(&stats.stops)));
    r.register("passes", "PASS decisions", counter(l(&stats.passes)));
    r.register("state_danger", "1 while in DANGER (STOP shown)", gauge(l(&stats.state) as i64));
    r.register("merge_signal", "1 while a merge is signalled", gauge(l(&stats.merge) as i64));
    let rx: Family<Vec<(String, String)>, Counter> = Family::default();
    for (k, a) in [("cpm", &stats.cpms), ("cam", &stats.cams), ("denm", &stats.denms)] {
        rx.get_or_create(&vec![("type".into(), k.into())]).inc_by(l(a));
    }
    r.register("messages_received", "V2X messages received", rx);
    let rej: Family<Vec<(String, String)>, Counter> = Family::default();
    for k in v2x::message::RejectKind::ALL {
        rej.get_or_create(&vec![("kind".into(), k.as_str().into())]).inc_by(link.rejected(k));
    }
    r.register("decode_errors", "Rejected datagrams by kind", rej);
    let sec: Family<Vec<(String, String)>, Counter> = Family::default();
    for reason in v2x::security::SecurityReject::ALL {
        sec.get_or_create(&vec![("reason".into(), reason.as_str().into())]).inc_by(link.security_rejected(reason));
    }
    r.register("security_rejected", "Messages refused by TS 103 097 verification, by reason", sec);
    r.register(
        "security_verified",
        "Messages whose signature, chain and permissions verified",
        counter(l(&link.verified)),
    );
    let refused: Family<Vec<(String, String)>, Counter> = Family::default();
    for (k, a) in [("too_old", &stats.rx_too_old), ("future", &stats.rx_future)] {
        refused.get_or_create(&vec![("reason".into(), k.into())]).inc_by(l(a));
    }
    r.register("states_refused", "Received object states refused by measurement time", refused);
    r.register(
        "outside_destination_area",
        "GeoBroadcast CAMs/CPMs for an area the robot is not in",
        counter(l(&stats.rx_outside_area)),
    );
    r.register("denms_repeated", "DENMs repeated", counter(l(&stats.denms_repeated)));
    r.register("cams_sent", "Own CAMs sent", counter(l(&stats.cams_sent)));
    r.register("gesture_errors", "Gesture commands that failed (log/UDP sinks)", counter(l(&stats.gesture_errors)));
    let ros = &stats.ros;
    let g: Family<Vec<(String, String)>, Counter> = Family::default();
    for (k, a) in [
        ("delivered", &ros.gestures_delivered),
        ("undelivered", &ros.gestures_undelivered),
        ("resent", &ros.gestures_resent),
    ] {
        g.get_or_create(&vec![("outcome".into(), k.into())]).inc_by(l(a));
    }
    r.register(
        "ros_gestures",
        "Gestures to ROS: acknowledged by rosbridge, not delivered, re-published on reconnection",
        g,
    );
    r.register("ros_connected", "1 while connected to rosbridge", gauge(l(&ros.connected) as i64));
    r.register("ros_reconnects", "Reconnections to rosbridge", counter(l(&ros.reconnects)));
    r.register("ros_gap_ms", "Time without rosbridge after the first connection, ms", counter(l(&ros.gap_ms)));
    let inputs: Family<Vec<(String, String)>, Counter> = Family::default();
    for (k, a) in [("pose", &ros.pose_received), ("merge", &ros.merge_received), ("rejected", &ros.inputs_rejected)] {
        inputs.get_or_create(&vec![("kind".into(), k.into())]).inc_by(l(a));
    }
    r.register("ros_inputs", "Messages from ROS topics: poses, merge requests, refused", inputs);
    if let Some(m) = stats.mqtt.get() {
        r.register("mqtt_connected", "1 while the broker link is up", gauge(i64::from(m.is_connected())));
        r.register("mqtt_connects", "Successful broker connects (more than one = reconnects)", counter(l(&m.connects)));
        r.register("mqtt_received", "Messages received from the broker", counter(l(&m.received)));
        r.register("mqtt_published", "Messages written to the broker (state, gestures)", counter(l(&m.published)));
        r.register(
            "mqtt_dropped",
            "Outgoing broker messages dropped while the broker was away",
            counter(l(&m.dropped)),
        );
    }
    r.register(
        "mqtt_messages_used",
        "Broker messages taken into fusion (after de-duplication)",
        counter(l(&stats.mqtt_messages)),
    );
    r.register("mqtt_rejected", "Broker messages that did not decode", counter(l(&stats.mqtt_rejected)));
    let dups = prometheus_client::metrics::family::Family::<
        Vec<(String, String)>,
        prometheus_client::metrics::counter::Counter,
    >::default();
    for (via, a) in [("obu", &stats.duplicates_obu), ("mqtt", &stats.duplicates_mqtt)] {
        dups.get_or_create(&vec![("via".to_string(), via.to_string())]).inc_by(l(a));
    }
    r.register("rx_duplicates", "Messages heard by both paths, dropped on the later one", dups);
    r.register("ros_state_published", "State messages published on ROS", counter(l(&ros.state_published)));
    let mut out = String::new();
    let _ = prometheus_client::encoding::text::encode(&mut out, &r);
    out
}

/// Health, metrics and the live view of the moderator over HTTP (`[telemetry] listen`).
pub fn serve_telemetry(
    addr: &str,
    stats: Arc<ModeratorStats>,
    link: Arc<LinkStats>,
    board: Arc<LiveBoard>,
    stale_after: Duration,
) -> anyhow::Result<()> {
    let server = tiny_http::Server::http(addr).map_err(|e| anyhow!("telemetry.listen {addr}: {e}"))?;
    tracing::info!("health, metrics and the live view on http://{}/live", server.server_addr());
    let content_type =
        |v: &str| tiny_http::Header::from_bytes(&b"Content-Type"[..], v.as_bytes()).expect("static header");
    std::thread::Builder::new().name("telemetry".into()).spawn(move || {
        for req in server.incoming_requests() {
            let resp = match req.url().split('?').next().unwrap_or("") {
                // The operator's "record this": from this machine only (an action, no token).
                "/record/incident" if *req.method() == tiny_http::Method::Post => {
                    match (board.incidents(), req.remote_addr().is_some_and(|a| a.ip().is_loopback())) {
                        (Some(i), true) => {
                            i.trigger("operator");
                            tiny_http::Response::from_string("incident recorded\n").with_status_code(202)
                        }
                        (None, _) => tiny_http::Response::from_string("no incident recorder ([record] incidents)\n")
                            .with_status_code(404),
                        (_, false) => {
                            tiny_http::Response::from_string("from this machine only\n").with_status_code(403)
                        }
                    }
                }
                "/health" => {
                    let (ok, body) = health(&stats, stale_after);
                    tiny_http::Response::from_string(body.to_string())
                        .with_status_code(if ok { 200 } else { 503 })
                        .with_header(content_type("application/json"))
                }
                // The text exposition format's media type, as Prometheus negotiates it.
                "/metrics" => tiny_http::Response::from_string(metrics(&stats, &link))
                    .with_header(content_type(METRICS_CONTENT_TYPE)),
                "/live" => tiny_http::Response::from_string(PAGE).with_header(content_type("text/html; charset=utf-8")),
                "/live/state.json" => {
                    let mut s = board.state();
                    s["health"] = health(&stats, stale_after).1;
                    if let Some(i) = board.incidents() {
                        s["incidents"] = i.stats.json();
                    }
                    tiny_http::Response::from_string(s.to_string()).with_header(content_type("application/json"))
                }
                _ => tiny_http::Response::from_string("not found").with_status_code(404),
            };
            let _ = req.respond(resp);
        }
    })?;
    Ok(())
}
