//! The moderator's live loop: receive (CPM, CAM, DENM from the OBU; the merge signal), and
//! every cycle fuse, time the ZoD, decide, command the gesture, repeat DENMs, send the own
//! CAM, and write one JSON log line L(t).

use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{anyhow, Context};
use serde_json::json;
use tokio::net::UdpSocket;
use v2x::cam::{self, Cam};
use v2x::framing::{GnSource, MessageKind};
use v2x::link::{LinkStats, ObuReceiver, ObuSender};
use v2x::message::V2xMessage;
use v2x::{GeoPosition, TimestampIts};

use crate::beacon::{CamTrigger, Kinematics};
use crate::config::RobotConfig;
use crate::decision::{Decision, DecisionMachine, State};
use crate::gesture::{GestureCommand, GestureSink, SinkSpec};
use crate::repeater::{DenmRepeater, RepeaterConfig};
use crate::world::{FusedObject, Projector, World, ZoneOfDanger};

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

pub fn unix_ms(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// The merge signal: true while a `true` arrived within `hold`.
struct MergeState {
    last_true: Option<Instant>,
    hold: Duration,
    replay: Vec<(f64, bool)>,
    replay_next: usize,
    replay_value: bool,
}

impl MergeState {
    fn active(&mut self, now: Instant, since_start_s: f64) -> bool {
        while self.replay_next < self.replay.len() && self.replay[self.replay_next].0 <= since_start_s {
            self.replay_value = self.replay[self.replay_next].1;
            self.replay_next += 1;
        }
        self.replay_value || self.last_true.is_some_and(|t| now.saturating_duration_since(t) <= self.hold)
    }
}

/// Reads a merge replay file: JSON lines `{"t_s": …, "merge": …}`; errors name the line.
pub fn read_merge_replay(path: &std::path::Path) -> anyhow::Result<Vec<(f64, bool)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("merge replay {}", path.display()))?;
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let j: serde_json::Value = serde_json::from_str(line).map_err(|e| anyhow!("merge replay {}:{}: {e}", path.display(), i + 1))?;
        let t = j["t_s"].as_f64().ok_or_else(|| anyhow!("merge replay {}:{}: key `t_s` missing or not a number", path.display(), i + 1))?;
        let m = j["merge"].as_bool().ok_or_else(|| anyhow!("merge replay {}:{}: key `merge` missing or not true/false", path.display(), i + 1))?;
        v.push((t, m));
    }
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(v)
}

/// Runs until `shutdown` turns true. Returns the stats.
pub async fn run(cfg: RobotConfig, mut shutdown: tokio::sync::watch::Receiver<bool>) -> anyhow::Result<Arc<ModeratorStats>> {
    let stats = Arc::new(ModeratorStats::default());
    let frame = cfg.frame();
    let road = cfg.road().map_err(|e| anyhow!("map.road: {e}"))?;
    let robot_on_road = road.project(0.0, 0.0);
    let zod = ZoneOfDanger::around(robot_on_road.along_m, cfg.map.zod_length_m).with_width(robot_on_road.lateral_m, cfg.map.zod_width_m);
    let lane_centre = road.point_at(robot_on_road.along_m);
    let road_heading = road.heading_at(robot_on_road.along_m);
    let projector = Projector { frame, road };
    let mut world = World::default();
    let mut machine = DecisionMachine::new(cfg.decision_config());
    let mut repeater = DenmRepeater::new(RepeaterConfig {
        own_station_id: cfg.station_id,
        min_interval: Duration::from_millis(cfg.repeater.min_interval_ms),
        hop_limit: cfg.repeater.hop_limit,
    });
    let mut beacon = CamTrigger::default();
    let link_stats = Arc::new(LinkStats::default());
    let pcap = match &cfg.obu.pcap {
        Some(p) => Some(v2x::pcap::PcapWriter::create(&cfg.resolve(p))?),
        None => None,
    };
    stats.cpm_age_ms.store(u64::MAX, Ordering::Relaxed);
    if let Some(addr) = &cfg.telemetry.listen {
        serve_telemetry(addr, stats.clone(), link_stats.clone(), Duration::from_secs_f64(cfg.decision.stale_after_s))?;
    }
    let mut receiver = ObuReceiver::bind(v2x::link::parse_udp_url(&cfg.obu.listen).map_err(|e| anyhow!("obu.listen: {e}"))?, link_stats.clone(), pcap).await?;
    let robot_pos = GeoPosition::new(cfg.map.robot[0], cfg.map.robot[1]);
    let source = GnSource { station_id: cfg.station_id, station_type: cam::station_type::PEDESTRIAN, position: robot_pos };
    let mut sender = ObuSender::connect(v2x::link::parse_udp_url(&cfg.obu.send).map_err(|e| anyhow!("obu.send: {e}"))?, cfg.obu.framing, source, Arc::new(LinkStats::default()), None).await?;
    let spec: SinkSpec = cfg.gesture.sink.parse().map_err(|e: String| anyhow!("gesture.sink: {e}"))?;
    let mut gesture = GestureSink::open(&spec).await?;
    let merge_socket = match &cfg.merge.listen {
        Some(u) => Some(UdpSocket::bind(v2x::link::parse_udp_url(u).map_err(|e| anyhow!("merge.listen: {e}"))?).await.with_context(|| format!("merge.listen {u}"))?),
        None => None,
    };
    let mut merge = MergeState {
        last_true: None,
        hold: Duration::from_secs_f64(cfg.merge.hold_s),
        replay: match &cfg.merge.replay {
            Some(r) => read_merge_replay(&cfg.resolve(r))?,
            None => Vec::new(),
        },
        replay_next: 0,
        replay_value: false,
    };
    let mut log: Option<Box<dyn Write + Send>> = match cfg.log.path.as_deref() {
        None => None,
        Some("-") => Some(Box::new(std::io::stdout())),
        Some(p) => Some(Box::new(std::io::BufWriter::new(std::fs::File::create(cfg.resolve(p)).with_context(|| format!("log.path {p}"))?))),
    };
    tracing::info!("moderator: listening on {}, ZoD [{:.1}, {:.1}] m along the road, τ_th {} s", receiver.local_addr()?, zod.start_m, zod.end_m, cfg.decision.tau_th_s);

    let start = Instant::now();
    // systemd: ready; keep-alives from the decision loop itself (a hung loop gets restarted).
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    let watchdog = sd_notify::watchdog_enabled();
    let mut last_keepalive = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_millis(cfg.decision.cycle_ms));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut merge_buf = vec![0u8; 2048];
    let mut rx_events: Vec<serde_json::Value> = Vec::with_capacity(64);
    let mut tx_events: Vec<serde_json::Value> = Vec::with_capacity(16);
    let mut fused: Vec<FusedObject> = Vec::with_capacity(64);
    let mut cpm_states = Vec::with_capacity(64);
    let mut due = Vec::new();
    let mut seq_cam_gdt;

    loop {
        tokio::select! {
            _ = shutdown.changed() => {
                if *shutdown.borrow() { break; }
            }
            r = receiver.recv() => {
                let (_from, result) = r?;
                let now = Instant::now();
                let now_sys = SystemTime::now();
                let t_rx = unix_ms(now_sys);
                let Ok(msg) = result else { continue };
                match &msg.message {
                    V2xMessage::Cpm { cpm, .. } => {
                        stats.cpms.fetch_add(1, Ordering::Relaxed);
                        cpm_states.clear();
                        projector.cpm(cpm, now, &mut cpm_states);
                        world.update_from_cpm(cpm.station_id, &cpm_states, now, cpm.segment);
                        rx_events.push(json!({"type": "CPM", "station": cpm.station_id, "t_rx_ms": t_rx, "ref_ms": cpm.reference_time.to_unix_ms(), "objects": cpm.objects.len()}));
                    }
                    V2xMessage::Cam { cam } => {
                        if cam.station_id == cfg.station_id { continue; }
                        stats.cams.fetch_add(1, Ordering::Relaxed);
                        if let Some(s) = projector.cam(cam, now, t_rx) {
                            world.update(s);
                        }
                        world.last_cam = Some(now);
                        rx_events.push(json!({"type": "CAM", "station": cam.station_id, "t_rx_ms": t_rx, "gdt": cam.generation_delta_time,
                            "lat": cam.position.lat_deg, "lon": cam.position.lon_deg, "speed_mps": cam.speed_mps, "heading_deg": cam.heading_deg}));
                    }
                    V2xMessage::Denm { denm } => {
                        stats.denms.fetch_add(1, Ordering::Relaxed);
                        let taken = if cfg.repeater.enabled {
                            Some(repeater.on_received(denm, msg.payload, msg.gn.as_ref(), TimestampIts::from_system_time(now_sys)))
                        } else { None };
                        rx_events.push(json!({"type": "DENM", "station": denm.station_id, "t_rx_ms": t_rx,
                            "action": [denm.action_id.originating_station_id, denm.action_id.sequence_number], "cause": denm.cause, "repeater": taken}));
                    }
                }
            }
            m = async {
                match &merge_socket { Some(s) => s.recv(&mut merge_buf).await, None => std::future::pending().await }
            } => {
                if let Ok(n) = m {
                    match serde_json::from_slice::<serde_json::Value>(&merge_buf[..n]).ok().and_then(|v| v["merge"].as_bool()) {
                        Some(true) => merge.last_true = Some(Instant::now()),
                        Some(false) => merge.last_true = None,
                        None => tracing::debug!("merge input: datagram without a boolean `merge`"),
                    }
                }
            }
            _ = ticker.tick() => {
                let now = Instant::now();
                let now_sys = SystemTime::now();
                let t_ms = unix_ms(now_sys);
                let since = now.saturating_duration_since(start).as_secs_f64();
                stats.cycles.fetch_add(1, Ordering::Relaxed);
                world.fuse(now, Duration::from_secs_f64(cfg.fusion.max_age_s), cfg.fusion.epsilon, cfg.fusion.speed_scale_s, &zod, &mut fused);
                let merging = merge.active(now, since);
                let outcome = machine.step(now, &fused, merging, world.last_cpm);
                stats.state.store(u64::from(outcome.state == State::Danger), Ordering::Relaxed);
                stats.merge.store(u64::from(merging), Ordering::Relaxed);
                stats.cpm_age_ms.store(world.last_cpm.map_or(u64::MAX, |t| now.saturating_duration_since(t).as_millis() as u64), Ordering::Relaxed);
                if let Some(w) = watchdog {
                    if now.saturating_duration_since(last_keepalive) >= w / 3 {
                        let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                        last_keepalive = now;
                    }
                }
                if let Some(cmd) = GestureCommand::from_decision(outcome.decision, &outcome.reason, t_ms) {
                    match outcome.decision {
                        Decision::Stop => { stats.stops.fetch_add(1, Ordering::Relaxed); }
                        Decision::Pass => { stats.passes.fetch_add(1, Ordering::Relaxed); }
                        Decision::Hold => {}
                    }
                    tracing::info!("{} — {}", cmd.command, cmd.reason);
                    if let Err(e) = gesture.send(&cmd).await {
                        stats.gesture_errors.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("gesture: {e}");
                    }
                }
                if cfg.repeater.enabled {
                    due.clear();
                    repeater.due(now, TimestampIts::from_system_time(now_sys), &mut due);
                    for p in &due {
                        if sender.send(MessageKind::Denm, p, now_sys).await {
                            stats.denms_repeated.fetch_add(1, Ordering::Relaxed);
                        }
                        tx_events.push(json!({"type": "DENM", "t_ms": t_ms, "bytes": p.len()}));
                    }
                }
                if cfg.cam.enabled {
                    // Standby at the gate; during STOP at the lane centre, facing the traffic.
                    let (e, n) = if machine.state() == State::Danger { lane_centre } else { (0.0, 0.0) };
                    let k = Kinematics { east_m: e, north_m: n, heading_deg: road_heading, speed_mps: 0.0 };
                    if beacon.due(now, k) {
                        let (lat, lon) = frame.to_wgs84(e, n);
                        seq_cam_gdt = TimestampIts::from_system_time(now_sys).generation_delta_time();
                        let c = Cam { station_id: cfg.station_id, station_type: cam::station_type::PEDESTRIAN, generation_delta_time: seq_cam_gdt,
                            position: GeoPosition::new(lat, lon), heading_deg: Some(road_heading), speed_mps: Some(0.0), length_m: None, width_m: None };
                        match cam::encode_cam(&c) {
                            Ok(bytes) => {
                                if sender.send(MessageKind::Cam, &bytes, now_sys).await { stats.cams_sent.fetch_add(1, Ordering::Relaxed); }
                                tx_events.push(json!({"type": "CAM", "t_ms": t_ms, "gdt": seq_cam_gdt}));
                            }
                            Err(e) => tracing::warn!("own CAM: {e}"),
                        }
                    }
                }
                if let Some(w) = log.as_mut() {
                    let line = json!({
                        "t_ms": t_ms, "t_s": (since * 1000.0).round() / 1000.0,
                        "state": outcome.state, "decision": outcome.decision, "reason": outcome.reason,
                        "merge": merging,
                        "cpm_age_s": world.last_cpm.map(|t| (now.saturating_duration_since(t).as_secs_f64() * 1000.0).round() / 1000.0),
                        "zod": zod, "objects": fused, "rx": rx_events, "tx": tx_events,
                    });
                    if writeln!(w, "{line}").and_then(|_| w.flush()).is_err() {
                        tracing::warn!("log: write failed; logging stops");
                        log = None;
                    }
                }
                rx_events.clear();
                tx_events.clear();
            }
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_replay_errors_name_the_line() {
        let dir = std::env::temp_dir().join(format!("merge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("m.jsonl");
        std::fs::write(&p, "{\"t_s\": 1.0, \"merge\": true}\n{\"t_s\": \"x\", \"merge\": false}\n").unwrap();
        let e = read_merge_replay(&p).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2") && e.contains("t_s"), "{e}");
        std::fs::write(&p, "{\"t_s\": 2.0, \"merge\": false}\n{\"t_s\": 1.0, \"merge\": true}\n").unwrap();
        let r = read_merge_replay(&p).unwrap();
        assert_eq!(r, vec![(1.0, true), (2.0, false)]);
        let mut m = MergeState { last_true: None, hold: Duration::from_millis(500), replay: r, replay_next: 0, replay_value: false };
        let now = Instant::now();
        assert!(!m.active(now, 0.5));
        assert!(m.active(now, 1.5));
        assert!(!m.active(now, 2.5));
        m.last_true = Some(now);
        assert!(m.active(now + Duration::from_millis(400), 3.0));
        assert!(!m.active(now + Duration::from_millis(600), 3.0));
    }
}
