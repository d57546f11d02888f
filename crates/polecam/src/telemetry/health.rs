//! Health of the running stages: the live [`CameraHandle`] of each camera path, the systemd
//! watchdog ([`spawn_watchdog`]), and what `/health` and `/metrics` answer on the telemetry
//! server ([`crate::telemetry::live::serve`]): `{"status": "ok"|"degraded", "reasons": [...]}` (HTTP 200 /
//! 503) and the Prometheus text format (encoded with `prometheus-client`). Values are read from
//! the live counters of the pipeline at scrape time.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

use serde::Deserialize;

use crate::capture::diagnosis::ImageFault;
use crate::capture::CaptureStats;
use crate::detect::ProviderChoice;
use crate::emit::{EmitStats, ObjectTable};
use crate::queue::DropOldestQueue;
use crate::samples::{Stage, StageTimes};
use crate::types::{CameraId, Frame};
use v2x::sync::Locked;

/// What `/metrics` answers with: the OpenMetrics text that `prometheus-client` encodes (it
/// ends in `# EOF`, which the Prometheus 0.0.4 text format does not have).
pub const METRICS_CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// `[telemetry]`: health and Prometheus metrics over HTTP on a local address.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// e.g. "127.0.0.1:9100"; absent = no endpoint.
    pub listen: Option<String>,
    /// No frame for longer than this = health degraded (ms).
    pub stale_after_ms: u64,
    /// The live view shows camera images: bound beyond this machine it answers only requests
    /// that carry this token (`?token=` or `Authorization: Bearer`); `/health` and `/metrics`
    /// (no pixels) stay open for monitoring.
    pub token: Option<String>,
    /// `"required"` (configs/site-example.toml, what a pole runs with): a host clock that the
    /// kernel does not call synchronised degrades health, since every CPM time is UTC;
    /// `"reported"` (the default, for benches and demo machines, which often run without
    /// NTP): `/health` and `/metrics` state it and nothing degrades.
    pub clock_sync: ClockSync,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockSync {
    Required,
    #[default]
    Reported,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        Self {
            listen: Default::default(),
            stale_after_ms: 1_000,
            token: Default::default(),
            clock_sync: ClockSync::default(),
        }
    }
}

/// How long a step of the wall clock keeps health degraded (the step itself is over at once;
/// `clock_steps_total` and the log keep it).
pub const CLOCK_STEP_SHOWN_FOR: Duration = Duration::from_secs(2);

/// The host clock as the kernel sees it (adjtimex(2) with no modes: read-only, no privilege):
/// whether NTP/chrony/PTP keep it synchronised (not `TIME_ERROR`, `STA_UNSYNC` clear) and the
/// kernel's maximum error estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostClock {
    pub synchronised: bool,
    pub max_error_ms: f64,
}

impl HostClock {
    pub fn read() -> Option<Self> {
        // SAFETY: adjtimex only writes into the zeroed struct it is given; modes = 0 asks for
        // the state and changes nothing.
        let mut t: libc::timex = unsafe { std::mem::zeroed() };
        let state = unsafe { libc::adjtimex(&mut t) };
        if state < 0 {
            return None;
        }
        Some(Self {
            synchronised: state != libc::TIME_ERROR && t.status & libc::STA_UNSYNC == 0,
            max_error_ms: t.maxerror as f64 / 1e3,
        })
    }
}

impl TelemetryConfig {
    pub fn validate(&self, p: &mut crate::validation::Problems) {
        let Some(listen) = &self.listen else { return };
        let local = match listen.parse::<std::net::SocketAddr>() {
            Ok(a) => a.ip().is_loopback(),
            // A host name: only "localhost" is known to stay on this machine.
            Err(_) => listen.starts_with("localhost:"),
        };
        if let Some(t) = &self.token {
            p.require(t.len() >= 16, "telemetry.token", "(hidden)", "must be at least 16 characters");
        } else if !local {
            p.push(
                "telemetry.listen",
                format!("{listen:?}"),
                "bound beyond this machine, the live view would show camera images to anyone who can reach it: set telemetry.token (or listen on 127.0.0.1)",
            );
        }
    }
}

pub struct Health {
    pub cameras: Vec<CameraHandle>,
    pub emit: Arc<Mutex<EmitStats>>,
    pub link: Option<Arc<v2x::link::LinkStats>>,
    pub table: Arc<ObjectTable>,
    /// No frame for longer than this = the object table is stale.
    pub stale_after: Duration,
    pub clock_sync: ClockSync,
    pub started: Instant,
    last_send_errors: Mutex<(u64, Instant)>,
    /// The broker link, when `[mqtt]` names one.
    pub mqtt: Option<Arc<v2x::broker::BrokerStats>>,
}

/// Live state of one camera path: written by its capture and inference threads, read by
/// health, metrics, the benchmark and the soak test.
#[derive(Clone)]
pub struct CameraHandle {
    pub id: CameraId,
    pub queue: Arc<DropOldestQueue<Frame>>,
    pub capture: Arc<CaptureStats>,
    pub times: Arc<Mutex<StageTimes>>,
    pub providers: Arc<Mutex<Option<ProviderChoice>>>,
    pub input_size: Arc<Mutex<Option<(u32, u32)>>>,
    pub tracks_alive: Arc<AtomicUsize>,
    /// Frames still queued when the run was stopped, dropped unprocessed.
    pub frames_dropped_at_stop: Arc<std::sync::atomic::AtomicU64>,
    /// The camera's image fault standing now (`capture::diagnosis`), and how many were raised.
    image_fault: Arc<Mutex<Option<ImageFault>>>,
    pub image_faults_raised: Arc<std::sync::atomic::AtomicU64>,
}

impl CameraHandle {
    pub fn new(id: CameraId, queue: Arc<DropOldestQueue<Frame>>, capture: Arc<CaptureStats>) -> Self {
        Self {
            id,
            queue,
            capture,
            times: Default::default(),
            providers: Default::default(),
            input_size: Default::default(),
            tracks_alive: Default::default(),
            frames_dropped_at_stop: Default::default(),
            image_fault: Default::default(),
            image_faults_raised: Default::default(),
        }
    }

    pub fn set_image_fault(&self, fault: Option<ImageFault>) {
        if fault.is_some() {
            self.image_faults_raised.fetch_add(1, Ordering::Relaxed);
        }
        *self.image_fault.locked() = fault;
    }

    pub fn image_fault(&self) -> Option<ImageFault> {
        *self.image_fault.locked()
    }

    pub fn name(&self) -> &str {
        &self.id.name
    }

    /// Frames through the whole path so far.
    pub fn frames_processed(&self) -> u64 {
        lock(&self.times).frames
    }
}

/// A poisoned lock still holds the last counters; health reads them anyway.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.locked()
}

/// systemd: a keep-alive only while frames keep flowing (or every source has ended), so that a
/// hung pipeline stops the keep-alives and WatchdogSec restarts it. No thread without a watchdog.
pub fn spawn_watchdog(cameras: &[CameraHandle], stop: Arc<AtomicBool>) -> std::io::Result<()> {
    let Some(interval) = sd_notify::watchdog_enabled() else { return Ok(()) };
    let cameras = cameras.to_vec();
    std::thread::Builder::new().name("watchdog".into()).spawn(move || {
        let mut last = 0u64;
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(interval / 3);
            let frames: u64 = cameras.iter().map(CameraHandle::frames_processed).sum();
            let all_ended = cameras.iter().all(|c| c.capture.ended.load(Ordering::Relaxed));
            if frames > last || all_ended {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
            last = frames;
        }
    })?;
    Ok(())
}

impl Health {
    pub fn new(
        cameras: Vec<CameraHandle>,
        emit: Arc<Mutex<EmitStats>>,
        link: Option<Arc<v2x::link::LinkStats>>,
        table: Arc<ObjectTable>,
        stale_after: Duration,
    ) -> Self {
        Self {
            cameras,
            emit,
            link,
            table,
            stale_after,
            clock_sync: ClockSync::Reported,
            started: Instant::now(),
            last_send_errors: Mutex::new((0, Instant::now())),
            mqtt: None,
        }
    }

    /// What an unsynchronised host clock does to health (`[telemetry] clock_sync`; a bare
    /// `Health` only reports it).
    pub fn with_clock_sync(mut self, c: ClockSync) -> Self {
        self.clock_sync = c;
        self
    }

    pub fn with_mqtt(mut self, stats: Arc<v2x::broker::BrokerStats>) -> Self {
        self.mqtt = Some(stats);
        self
    }

    /// The status document of `/health` and of the retained MQTT health topic.
    pub fn status_json(&self, station_id: u32) -> serde_json::Value {
        let (ok, reasons) = self.evaluate();
        let e = self.emit.locked();
        serde_json::json!({
            "station_id": station_id,
            "status": if ok { "ok" } else { "degraded" },
            "reasons": reasons,
            "cpms_sent": e.cpms_sent,
            "clock": HostClock::read().map(|c| serde_json::json!({"synchronised": c.synchronised, "max_error_ms": c.max_error_ms})),
            "uptime_s": (self.started.elapsed().as_secs_f64() * 10.0).round() / 10.0,
            "t_utc": v2x::units::rfc3339_millis(std::time::SystemTime::now()),
        })
    }

    /// ok, or degraded with every reason.
    pub fn evaluate(&self) -> (bool, Vec<String>) {
        let mut reasons = Vec::new();
        for c in &self.cameras {
            if c.capture.failing.load(Ordering::Relaxed) {
                reasons.push(format!("camera '{}': source failing, retrying", c.name()));
            } else if c.capture.ended.load(Ordering::Relaxed) {
                reasons.push(format!("camera '{}': source ended", c.name()));
            }
            match c.image_fault() {
                Some(f) if !f.blinds() => reasons.push(format!(
                    "camera '{}': {}: the CPMs claim only the part of its region it still sees",
                    c.name(),
                    f.name()
                )),
                Some(f) => {
                    reasons.push(format!("camera '{}': {}: its region is not claimed in the CPMs", c.name(), f.name()))
                }
                None => {}
            }
            if let Some(p) = c.providers.locked().as_ref() {
                if p.fell_back() {
                    reasons.push(format!("camera '{}': fell back to {}", c.name(), p.summary()));
                }
            }
        }
        let now = Instant::now();
        match self.table.newest_capture() {
            Some(t) if t.age(now) > self.stale_after => {
                reasons.push(format!("no frame for {:.1} s: CPMs carry no objects", t.age(now).as_secs_f64()))
            }
            None if now.duration_since(self.started) > self.stale_after => reasons.push("no frame yet".into()),
            _ => {}
        }
        if let Some(l) = &self.link {
            let errors = l.send_errors.load(Ordering::Relaxed);
            let mut last = self.last_send_errors.locked();
            if errors > last.0 {
                *last = (errors, now);
            }
            if last.0 > 0 && now.duration_since(last.1) < Duration::from_secs(5) {
                reasons.push(format!(
                    "OBU: {} send errors, the latest {:.1} s ago",
                    last.0,
                    now.duration_since(last.1).as_secs_f64()
                ));
            }
        }
        if let Some(m) = &self.mqtt {
            if let Some(why) = m.degraded_reason(Duration::from_secs(30)) {
                reasons.push(why);
            }
        }
        if let Some((at, by)) = self.emit.locked().last_clock_step {
            let ago = now.saturating_duration_since(at);
            if ago < CLOCK_STEP_SHOWN_FOR {
                reasons.push(format!(
                    "host clock stepped by {by:+.2} s {:.1} s ago: CPM times are UTC",
                    ago.as_secs_f64()
                ));
            }
        }
        if self.clock_sync == ClockSync::Required {
            match HostClock::read() {
                Some(c) if !c.synchronised => reasons.push(format!(
                    "host clock not synchronised (kernel: maximum error {:.0} ms): every CPM time is UTC",
                    c.max_error_ms
                )),
                None => reasons.push("host clock: the kernel's synchronisation state cannot be read".into()),
                _ => {}
            }
        }
        (reasons.is_empty(), reasons)
    }

    /// The Prometheus exposition text.
    pub fn metrics(&self) -> String {
        let mut r = Registry::with_prefix("polecam");
        type L = Vec<(String, String)>;
        let frames: Family<L, Counter> = Family::default();
        let dropped: Family<L, Counter> = Family::default();
        let processed: Family<L, Counter> = Family::default();
        let read_errors: Family<L, Counter> = Family::default();
        let queue_depth: Family<L, Gauge> = Family::default();
        let tracks: Family<L, Gauge> = Family::default();
        let provider: Family<L, Gauge> = Family::default();
        let image_fault: Family<L, Gauge> = Family::default();
        let image_faults: Family<L, Counter> = Family::default();
        let stage: Family<L, Histogram> = Family::new_with_constructor(|| {
            Histogram::new([0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0])
        });
        for c in &self.cameras {
            let l = vec![("camera".to_string(), c.name().to_string())];
            frames.get_or_create(&l).inc_by(c.capture.frames_read.load(Ordering::Relaxed));
            dropped.get_or_create(&l).inc_by(c.queue.dropped());
            read_errors.get_or_create(&l).inc_by(c.capture.read_errors.load(Ordering::Relaxed));
            queue_depth.get_or_create(&l).set(c.queue.len() as i64);
            tracks.get_or_create(&l).set(c.tracks_alive.load(Ordering::Relaxed) as i64);
            image_faults.get_or_create(&l).inc_by(c.image_faults_raised.load(Ordering::Relaxed));
            for f in ImageFault::ALL {
                image_fault
                    .get_or_create(&vec![
                        ("camera".to_string(), c.name().to_string()),
                        ("fault".to_string(), f.name().replace(' ', "_")),
                    ])
                    .set(i64::from(c.image_fault() == Some(f)));
            }
            let t = c.times.locked();
            processed.get_or_create(&l).inc_by(t.frames);
            for s in Stage::ALL {
                let h = stage.get_or_create(&vec![
                    ("camera".to_string(), c.name().to_string()),
                    ("stage".to_string(), s.name().to_string()),
                ]);
                for v in t.get(s).values() {
                    h.observe(v);
                }
            }
            drop(t);
            if let Some(p) = c.providers.locked().as_ref() {
                provider
                    .get_or_create(&vec![
                        ("camera".to_string(), c.name().to_string()),
                        ("provider".to_string(), p.active.clone()),
                    ])
                    .set(1);
            }
        }
        r.register("frames_read", "Frames read from the camera source", frames);
        r.register("frames_processed", "Frames through inference, tracking and projection", processed);
        r.register("frames_dropped", "Frames dropped by the drop-oldest queue", dropped);
        r.register("capture_read_errors", "Failed reads of the camera source", read_errors);
        r.register("queue_depth", "Frames waiting between capture and inference", queue_depth);
        r.register("tracks_alive", "Tracks held by the tracker", tracks);
        r.register("execution_provider", "Active ONNX Runtime execution provider (1 = active)", provider);
        r.register(
            "camera_image_fault",
            "1 while the camera cannot see for this reason (its region is not claimed)",
            image_fault,
        );
        r.register(
            "camera_image_faults",
            "Image faults raised (frozen, dark or covered, blinded, moved)",
            image_faults,
        );
        r.register("stage_latency_ms", "Per-stage latency of recent frames, milliseconds", stage);
        let e = self.emit.locked().clone();
        let cpms: Counter = Counter::default();
        cpms.inc_by(e.cpms_sent);
        r.register("cpms_sent", "CPMs sent to the OBU", cpms);
        let cpm_fail: Counter = Counter::default();
        cpm_fail.inc_by(e.send_failures);
        r.register("cpm_send_failures", "CPMs whose send failed", cpm_fail);
        let age = Histogram::new([10.0, 25.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 500.0, 1000.0]);
        for v in e.recent_object_age_ms.values() {
            age.observe(v);
        }
        r.register("cpm_object_age_ms", "Capture-to-send age of objects in recent CPMs, milliseconds", age);
        let steps: Counter = Counter::default();
        steps.inc_by(e.clock_steps);
        r.register("clock_steps", "Steps of the host's UTC clock seen between two CPM cycles", steps);
        let objects: Gauge = Gauge::default();
        objects.set(self.table.len() as i64);
        r.register("object_table_entries", "Entries in the object table", objects);
        if let Some(c) = HostClock::read() {
            let synced: Gauge = Gauge::default();
            synced.set(i64::from(c.synchronised));
            r.register("clock_synchronised", "1 while the kernel calls the host clock synchronised", synced);
            let max_error: Gauge = Gauge::default();
            max_error.set(c.max_error_ms.round() as i64);
            r.register("clock_max_error_ms", "The kernel's maximum error estimate of the host clock, ms", max_error);
        }
        if let Some(l) = &self.link {
            let send_errors: Counter = Counter::default();
            send_errors.inc_by(l.send_errors.load(Ordering::Relaxed));
            r.register("udp_send_errors", "UDP sends to the OBU that failed", send_errors);
            let sent: Counter = Counter::default();
            sent.inc_by(l.sent.load(Ordering::Relaxed));
            r.register("udp_datagrams_sent", "Datagrams sent to the OBU", sent);
        }
        if let Some(m) = &self.mqtt {
            use std::sync::atomic::Ordering::Relaxed;
            let connected: Gauge = Gauge::default();
            connected.set(i64::from(m.is_connected()));
            r.register("mqtt_connected", "1 while the broker link is up", connected);
            for (name, help, v) in [
                ("mqtt_published", "Messages written to the broker", m.published.load(Relaxed)),
                (
                    "mqtt_dropped",
                    "Messages dropped from the full outgoing buffer while the broker was away",
                    m.dropped.load(Relaxed),
                ),
                ("mqtt_connects", "Successful broker connects (more than one = reconnects)", m.connects.load(Relaxed)),
                ("mqtt_connection_errors", "Failed or lost broker connections", m.connection_errors.load(Relaxed)),
            ] {
                let c: Counter = Counter::default();
                c.inc_by(v);
                r.register(name, help, c);
            }
        }
        let mut out = String::new();
        let _ = encode(&mut out, &r);
        out
    }
}

#[cfg(test)]
mod tests {

    /// The kernel answers without privilege, and a required sync degrades health exactly when
    /// the kernel says the clock is not synchronised (this machine's state, whichever it is).
    #[test]
    fn the_host_clock_state_is_read_and_a_required_sync_follows_it() {
        let c = HostClock::read().expect("adjtimex");
        assert!(c.max_error_ms >= 0.0);
        let table = Arc::new(ObjectTable::new());
        let h = |sync| {
            Health::new(Vec::new(), Default::default(), None, table.clone(), Duration::from_secs(3600))
                .with_clock_sync(sync)
                .evaluate()
                .1
        };
        let says = |r: &Vec<String>| r.iter().any(|r| r.contains("host clock not synchronised"));
        assert_eq!(says(&h(ClockSync::Required)), !c.synchronised, "{c:?}");
        assert!(!says(&h(ClockSync::Reported)));
    }

    use super::*;
    use crate::types::{CaptureTime, RoadObject};

    #[test]
    fn stale_object_table_degrades_health_and_empties_the_cpm() {
        let table = Arc::new(ObjectTable::new());
        let old = CaptureTime::now().earlier(Duration::from_secs(3));
        let o = RoadObject::on_ray(CameraId { name: "left".into(), sensor_id: 1 }, 5, 20.0, Some(-10.0), 90.0, old);
        table.update_frame(1, Some(crate::types::SeenSpan::FULL), old, &[o]);
        let h = Health::new(
            vec![],
            Arc::new(Mutex::new(EmitStats::default())),
            None,
            table.clone(),
            Duration::from_secs(1),
        );
        let (ok, reasons) = h.evaluate();
        assert!(!ok && reasons.iter().any(|r| r.contains("no frame for 3.0 s")), "{reasons:?}");
        // The CPM of this cycle carries no stale object.
        let mut out = Vec::new();
        table.snapshot(Instant::now(), Duration::from_millis(500), Duration::from_secs(10), &mut out);
        assert!(out.is_empty());
    }
}
