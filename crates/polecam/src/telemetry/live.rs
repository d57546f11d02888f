//! The live view on the telemetry server (`[telemetry] listen`), for the field engineer who
//! installs a pole: `GET /live` (the page: both cameras, a bird's-eye panel, the object list,
//! CPM rate, object ages, drops, health), `GET /live/camera/NAME.mjpg` (a
//! `multipart/x-mixed-replace` JPEG stream of camera NAME with the overlay of `--annotate`),
//! `GET /live/state.json` (objects, rates and health), beside `/health` and `/metrics`.
//!
//! Cost: a camera path renders and encodes a live frame only while someone watches it, at most
//! [`LIVE_FPS`] a second, downscaled to [`LIVE_MAX_WIDTH`]; with no viewer the camera path only
//! reads one atomic counter per frame. Plain HTML/JS, served by the binary: nothing is fetched
//! from anywhere at run time.

use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde_json::json;

use crate::emit::CameraGeometry;
use crate::output::object_json;
use crate::samples::Samples;
use crate::telemetry::health::Health;
use v2x::sync::Locked;

/// Live frames a second per camera, at most.
pub const LIVE_FPS: f64 = 5.0;
/// Live frames wider than this are scaled down.
pub const LIVE_MAX_WIDTH: i32 = 640;
/// Viewers per camera at once (each holds a thread).
const MAX_VIEWERS: usize = 8;

const PAGE: &str = include_str!("live_page.html");

/// One camera's live stream.
pub struct LiveCamera {
    pub name: String,
    viewers: AtomicUsize,
    /// (generation, JPEG, the camera's frame index) of the newest live frame.
    frame: Mutex<(u64, Arc<Vec<u8>>, u64)>,
    fresh: Condvar,
    last_rendered: Mutex<Option<Instant>>,
    /// How long rendering + encoding a live frame took (ms): the view's cost to the camera path.
    render_ms: Mutex<Samples>,
}

impl LiveCamera {
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            viewers: AtomicUsize::new(0),
            frame: Mutex::new((0, Arc::new(Vec::new()), 0)),
            fresh: Condvar::new(),
            last_rendered: Mutex::new(None),
            render_ms: Mutex::new(Samples::new(1024)),
        }
    }

    /// Whether the camera path should render a live frame now (someone watches, and the last
    /// one is 1/LIVE_FPS old). Without a viewer this is one atomic load.
    pub fn wants_frame(&self, now: Instant) -> bool {
        if self.viewers.load(Ordering::Relaxed) == 0 {
            return false;
        }
        let mut last = self.last_rendered.locked();
        if last.is_some_and(|t| now.saturating_duration_since(t) < Duration::from_secs_f64(1.0 / LIVE_FPS)) {
            return false;
        }
        *last = Some(now);
        true
    }

    /// Hands a new JPEG of camera frame `frame_index` to every viewer; `render_ms` is what
    /// making it cost.
    pub fn publish(&self, jpeg: Vec<u8>, frame_index: u64, render_ms: f64) {
        self.render_ms.locked().push(render_ms);
        let mut f = self.frame.locked();
        *f = (f.0 + 1, Arc::new(jpeg), frame_index);
        self.fresh.notify_all();
    }

    /// The newest frame after generation `seen`, waiting up to `timeout`.
    fn next_frame(&self, seen: u64, timeout: Duration) -> Option<(u64, Arc<Vec<u8>>, u64)> {
        let f = self.frame.locked();
        let (f, _) = self.fresh.wait_timeout_while(f, timeout, |f| f.0 <= seen).unwrap_or_else(|e| e.into_inner());
        (f.0 > seen).then(|| (f.0, f.1.clone(), f.2))
    }
}

/// What the live view shows besides the health counters.
pub struct Live {
    pub cameras: Vec<Arc<LiveCamera>>,
    /// Each camera's CPM sector (heading, opening, declared range) for the bird's-eye panel.
    pub sensors: Vec<(String, CameraGeometry)>,
}

impl Live {
    /// The `/live/state.json` document.
    pub fn state(&self, health: &Health) -> serde_json::Value {
        let (ok, reasons) = health.evaluate();
        let now = Instant::now();
        let mut objects = Vec::new();
        health.table.snapshot(now, Duration::from_millis(500), Duration::from_secs(10), &mut objects);
        let objs: Vec<serde_json::Value> = objects
            .iter()
            .map(|o| {
                let mut j = object_json(o);
                // East/North from the pole, as in the CPM.
                let offset = self
                    .sensors
                    .iter()
                    .find(|(_, g)| g.sensor_id == o.camera.sensor_id)
                    .map_or((0.0, 0.0), |(_, g)| g.origin_offset_m);
                if let Some(m) = j.as_object_mut() {
                    m.insert("age_ms".into(), json!(o.captured.age(now).as_millis() as u64));
                    m.insert("east_m".into(), json!(((o.east_m + offset.0) * 100.0).round() / 100.0));
                    m.insert("north_m".into(), json!(((o.north_m + offset.1) * 100.0).round() / 100.0));
                }
                j
            })
            .collect();
        let cameras: Vec<serde_json::Value> = health
            .cameras
            .iter()
            .map(|c| {
                let t = c.times.locked();
                let live = self.cameras.iter().find(|l| l.name == c.name());
                let render = live.map(|l| l.render_ms.locked().clone());
                json!({
                    "viewers": live.map_or(0, |l| l.viewers.load(Ordering::Relaxed)),
                    "live_frames": render.as_ref().map_or(0, |r| r.count()),
                    "live_render_ms_p50": render.as_ref().and_then(|r| r.percentile(50.0)),
                    "name": c.name(),
                    "frames_read": c.capture.frames_read.load(Ordering::Relaxed),
                    "frames_processed": t.frames,
                    "frames_dropped": c.queue.dropped(),
                    "queue_depth": c.queue.len(),
                    "fps": t.fps().map(|f| (f * 10.0).round() / 10.0),
                    "tracks": c.tracks_alive.load(Ordering::Relaxed),
                    "image_fault": c.image_fault().map(|f| f.name()),
                })
            })
            .collect();
        let e = health.emit.locked().clone();
        let sensors: Vec<serde_json::Value> = self
            .sensors
            .iter()
            .map(|(name, g)| json!({"name": name, "heading_deg": g.heading_deg, "range_m": g.sensor.range_m, "opening_start_deg": g.sensor.opening_start_deg, "opening_end_deg": g.sensor.opening_end_deg}))
            .collect();
        json!({
            "health": {"status": if ok { "ok" } else { "degraded" }, "reasons": reasons},
            "cameras": cameras,
            "sensors": sensors,
            "objects": objs,
            "cpm": {"cycles": e.cycles, "sent": e.cpms_sent, "send_failures": e.send_failures, "last_objects": e.last_cycle_objects,
                    "object_age_ms_p50": e.recent_object_age_ms.percentile(50.0), "object_age_ms_p99": e.recent_object_age_ms.percentile(99.0)},
        })
    }
}

/// Whether a request carries the token (none configured: every request). Compared in
/// constant time, so that the answer's timing does not give the token away byte by byte.
fn authorised(req: &tiny_http::Request, token: Option<&str>) -> bool {
    let Some(token) = token else { return true };
    let same = |given: &str| {
        given.len() == token.len() && given.bytes().zip(token.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
    };
    let query = req.url().split_once('?').map_or("", |(_, q)| q);
    let in_query = query.split('&').any(|kv| kv.strip_prefix("token=").is_some_and(same));
    let in_header = req
        .headers()
        .iter()
        .any(|h| h.field.equiv("Authorization") && h.value.as_str().strip_prefix("Bearer ").is_some_and(same));
    in_query || in_header
}

fn header(name: &str, value: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("static header")
}

/// Streams one camera to one viewer until the viewer goes (its own thread).
fn stream(req: tiny_http::Request, cam: Arc<LiveCamera>) {
    struct Viewer(Arc<LiveCamera>);
    impl Drop for Viewer {
        fn drop(&mut self) {
            self.0.viewers.fetch_sub(1, Ordering::Relaxed);
        }
    }
    let _viewer = Viewer(cam.clone());
    let mut w = req.into_writer();
    let head = "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\nCache-Control: no-cache\r\nConnection: close\r\n\r\n";
    if w.write_all(head.as_bytes()).and_then(|_| w.flush()).is_err() {
        return;
    }
    let mut seen = 0;
    loop {
        let Some((g, jpeg, index)) = cam.next_frame(seen, Duration::from_secs(2)) else { continue };
        seen = g;
        // The frame's index lets a client match the picture to the recording's detections.
        let part = format!(
            "--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\nX-Frame-Index: {index}\r\n\r\n",
            jpeg.len()
        );
        if w.write_all(part.as_bytes())
            .and_then(|_| w.write_all(&jpeg))
            .and_then(|_| w.write_all(b"\r\n"))
            .and_then(|_| w.flush())
            .is_err()
        {
            return;
        }
    }
}

/// Serves /health, /metrics and (with `live`) the live view on `addr` from a background thread.
pub fn serve(
    addr: &str,
    health: Arc<Health>,
    live: Option<Arc<Live>>,
    token: Option<String>,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let server = tiny_http::Server::http(addr).map_err(|e| anyhow::anyhow!("telemetry.listen {addr}: {e}"))?;
    tracing::info!("health, metrics and the live view on http://{}/live", server.server_addr());
    Ok(std::thread::Builder::new().name("telemetry".into()).spawn(move || {
        for req in server.incoming_requests() {
            let url = req.url().split('?').next().unwrap_or("").to_string();
            if url.starts_with("/live") && !authorised(&req, token.as_deref()) {
                let _ = req.respond(
                    tiny_http::Response::from_string(
                        "the live view needs the token (?token= or Authorization: Bearer)",
                    )
                    .with_status_code(401),
                );
                continue;
            }
            let resp = match (url.as_str(), &live) {
                ("/health", _) => {
                    let (ok, reasons) = health.evaluate();
                    let body = json!({"status": if ok { "ok" } else { "degraded" }, "reasons": reasons}).to_string();
                    tiny_http::Response::from_string(body).with_status_code(if ok { 200 } else { 503 })
                }
                ("/metrics", _) => tiny_http::Response::from_string(health.metrics())
                    .with_header(header("Content-Type", crate::telemetry::health::METRICS_CONTENT_TYPE)),
                ("/live", Some(_)) => tiny_http::Response::from_string(PAGE)
                    .with_header(header("Content-Type", "text/html; charset=utf-8")),
                ("/live/state.json", Some(l)) => tiny_http::Response::from_string(l.state(&health).to_string())
                    .with_header(header("Content-Type", "application/json")),
                (u, Some(l)) if u.starts_with("/live/camera/") && u.ends_with(".mjpg") => {
                    let name = &u["/live/camera/".len()..u.len() - ".mjpg".len()];
                    match l.cameras.iter().find(|c| c.name == name) {
                        Some(cam) if cam.viewers.fetch_add(1, Ordering::Relaxed) < MAX_VIEWERS => {
                            let (cam, count) = (cam.clone(), cam.clone());
                            if std::thread::Builder::new()
                                .name(format!("live-{name}"))
                                .spawn(move || stream(req, cam))
                                .is_err()
                            {
                                count.viewers.fetch_sub(1, Ordering::Relaxed);
                                tracing::warn!("live view: no thread for another viewer");
                            }
                            continue;
                        }
                        Some(cam) => {
                            cam.viewers.fetch_sub(1, Ordering::Relaxed);
                            tiny_http::Response::from_string("too many viewers").with_status_code(503)
                        }
                        None => tiny_http::Response::from_string(format!("no camera '{name}'")).with_status_code(404),
                    }
                }
                _ => tiny_http::Response::from_string("not found").with_status_code(404),
            };
            let _ = req.respond(resp);
        }
    })?)
}
