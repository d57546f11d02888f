//! Health and Prometheus metrics of the moderator over HTTP (`[telemetry] listen`): `GET
//! /health` answers `{"status": "ok"|"degraded", "state", "reasons"}` (HTTP 200 / 503), `GET
//! /metrics` the text format. Values are read from the live counters at scrape time.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::anyhow;
use serde_json::json;
use v2x::link::LinkStats;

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
}

/// Health and metrics of the moderator over HTTP (`[telemetry] listen`).
pub fn serve_telemetry(addr: &str, stats: Arc<ModeratorStats>, link: Arc<LinkStats>, stale_after: Duration) -> anyhow::Result<()> {
    use prometheus_client::metrics::{counter::Counter, family::Family, gauge::Gauge};
    let server = tiny_http::Server::http(addr).map_err(|e| anyhow!("telemetry.listen {addr}: {e}"))?;
    tracing::info!("health and metrics on http://{}/health and /metrics", server.server_addr());
    std::thread::Builder::new().name("telemetry".into()).spawn(move || {
        for req in server.incoming_requests() {
            let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
            let resp = match req.url() {
                "/health" => {
                    let mut reasons = Vec::new();
                    let age = l(&stats.cpm_age_ms);
                    if age == u64::MAX || age > stale_after.as_millis() as u64 {
                        reasons.push(if age == u64::MAX { "no CPM received yet".to_string() } else { format!("no CPM for {:.1} s", age as f64 / 1000.0) });
                    }
                    if l(&stats.pose_fallback) == 1 {
                        reasons.push("robot pose: no fresh pose, CAMs carry the standby point".to_string());
                    }
                    if l(&stats.gesture_errors) > 0 {
                        reasons.push(format!("{} gesture commands failed", l(&stats.gesture_errors)));
                    }
                    let ok = reasons.is_empty();
                    let body = json!({"status": if ok { "ok" } else { "degraded" }, "state": if l(&stats.state) == 1 { "DANGER" } else { "SAFE" }, "reasons": reasons});
                    tiny_http::Response::from_string(body.to_string()).with_status_code(if ok { 200 } else { 503 })
                }
                "/metrics" => {
                    let mut r = prometheus_client::registry::Registry::with_prefix("moderator");
                    let counter = |v: u64| { let c: Counter = Counter::default(); c.inc_by(v); c };
                    let gauge = |v: i64| { let g: Gauge = Gauge::default(); g.set(v); g };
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
                    let refused: Family<Vec<(String, String)>, Counter> = Family::default();
                    for (k, a) in [("too_old", &stats.rx_too_old), ("future", &stats.rx_future)] {
                        refused.get_or_create(&vec![("reason".into(), k.into())]).inc_by(l(a));
                    }
                    r.register("states_refused", "Received object states refused by measurement time", refused);
                    r.register("outside_destination_area", "GeoBroadcast CAMs/CPMs for an area the robot is not in", counter(l(&stats.rx_outside_area)));
                    r.register("denms_repeated", "DENMs repeated", counter(l(&stats.denms_repeated)));
                    r.register("cams_sent", "Own CAMs sent", counter(l(&stats.cams_sent)));
                    r.register("gesture_errors", "Gesture commands that failed", counter(l(&stats.gesture_errors)));
                    let mut out = String::new();
                    let _ = prometheus_client::encoding::text::encode(&mut out, &r);
                    tiny_http::Response::from_string(out)
                }
                _ => tiny_http::Response::from_string("not found").with_status_code(404),
            };
            let _ = req.respond(resp);
        }
    })?;
    Ok(())
}

