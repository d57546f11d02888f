//! Emit, the last stage: the [`ObjectTable`] holds the freshest state of every live track of
//! both cameras, and the CPM scheduler, every 1/rate seconds (200 ms at 5 Hz), builds one CPM
//! (TS 103 324 V2.1.1) from it, splits it when it exceeds the configured size, and sends it to
//! the OBU ([`connect_obu`] opens that link and its pcap).
//!
//! Geometry (pole → CPM frame): the CPM's perceived-object frame has x East, y North, origin at
//! the reference position (the pole). An object's position is its centre on the ground from the
//! calibration's ground model (East/North from the calibration origin, shifted by that origin's
//! offset from the pole); its signed along-road speed v (positive = receding) becomes v times
//! the road direction there. Confidences are the estimator's standard deviations at the 95 %
//! level (TS 103 324 / CDD: CoordinateConfidence, SpeedConfidence), with the CDD's "out of
//! range" and "unavailable" codes where they apply; the dimensions are class-typical.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use serde::Deserialize;
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind, PerceivedObjectReport, SensorDescription};
use v2x::framing::MessageKind;
use v2x::link::ObuSender;
use v2x::{GeoPosition, TimestampIts};

use crate::samples::Samples;
use crate::types::{CaptureTime, RoadObject};
use crate::validation::{quoted, Problems};

pub mod object_table;

pub use object_table::ObjectTable;

mod config;
pub mod inclusion;
mod objects;

pub use config::*;
pub use objects::*;
use v2x::sync::Locked;

/// Where the CPMs go: `[obu]` with the command line's overrides applied.
pub struct ObuEndpoint {
    pub url: Option<String>,
    pub framing: v2x::framing::Framing,
    pub pcap: Option<String>,
    /// Signs every CPM (TS 103 097) when set.
    pub signer: Option<v2x::security::SigningIdentity>,
}

/// Opens the OBU sender (and its pcap), or says that CPMs are built but not sent.
pub async fn connect_obu(endpoint: ObuEndpoint, cfg: &EmitConfig) -> anyhow::Result<Option<ObuSender>> {
    let Some(url) = &endpoint.url else {
        tracing::info!("no OBU configured ([obu] url / --obu): CPMs are built but not sent");
        return Ok(None);
    };
    let target = v2x::link::parse_obu_url(url).map_err(|e| anyhow::anyhow!("--obu: {e}"))?;
    let pcap = match &endpoint.pcap {
        Some(p) => Some(v2x::pcap::PcapWriter::create(std::path::Path::new(p))?),
        None => None,
    };
    // The GN position vector says how well the pole's position is known: its survey (PAI).
    let source = v2x::framing::GnSource::new(cfg.station_id, v2x::cam::station_type::ROAD_SIDE_UNIT, cfg.pole)
        .with_position_accuracy_m(cfg.pole.semi_major_m);
    let mut sender = ObuSender::open(&target, endpoint.framing, source, Arc::new(Default::default()), pcap)
        .await
        .map_err(|e| anyhow::anyhow!("OBU {target}: {e}"))?;
    if let Some(id) = endpoint.signer {
        sender.sign_with(id).map_err(|e| anyhow::anyhow!("security: {e}"))?;
        tracing::info!("signing CPMs (TS 103 097, ECDSA P-256)");
    }
    tracing::info!(
        "sending CPMs at {} Hz to {target} ({:?} framing)",
        1.0 / cfg.period.as_secs_f64(),
        endpoint.framing
    );
    Ok(Some(sender))
}

/// The broker side of emit: the pole's CPM topics (fixed, the pole does not move) and a
/// publishing handle into the link's drop-oldest buffer.
#[derive(Clone)]
pub struct MqttOut {
    pub handle: v2x::broker::BrokerHandle,
    pub cpm_topic: String,
    /// `[mqtt] json = true`: the CPM as JSON for dashboards, once per cycle.
    pub json_topic: Option<String>,
}

impl MqttOut {
    pub fn new(handle: v2x::broker::BrokerHandle, mqtt: &v2x::mqtt::MqttConfig, cfg: &EmitConfig) -> Self {
        let t = mqtt.topics();
        let (lat, lon) = (cfg.pole.lat_deg, cfg.pole.lon_deg);
        Self {
            handle,
            cpm_topic: t.message(MessageKind::Cpm, lat, lon, cfg.station_id),
            json_topic: mqtt.json.then(|| t.json(MessageKind::Cpm, lat, lon, cfg.station_id)),
        }
    }

    /// Every segment's UPER bytes (exactly what the OBU gets), QoS 0.
    fn publish(&self, segments: &[Vec<u8>], cpm: &Cpm, json: &mut Vec<u8>) {
        let qos = v2x::broker::kind_qos(MessageKind::Cpm);
        for seg in segments {
            self.handle.publish(&self.cpm_topic, seg, qos, false);
        }
        if let Some(topic) = &self.json_topic {
            json.clear();
            if serde_json::to_writer(&mut *json, cpm).is_ok() {
                self.handle.publish(topic, json, qos, false);
            }
        }
    }
}

/// What the scheduler has done, for health, metrics and the benchmark.
#[derive(Debug, Clone)]
pub struct EmitStats {
    pub cycles: u64,
    pub cpms_sent: u64,
    pub send_failures: u64,
    pub encode_errors: u64,
    pub objects_sent: u64,
    /// Ages (ms) of the oldest and newest object of recent CPMs at send time (bounded).
    pub recent_oldest_age_ms: Samples,
    pub recent_newest_age_ms: Samples,
    /// Every sent object state's age at send (ms): send time − the time the state refers to
    /// (its last measurement, or the reference capture a coasting object was predicted to).
    pub recent_object_age_ms: Samples,
    /// Split of the above: send time − capture of the frame the state refers to (detection
    /// latency), and for coasting objects the prediction horizon (reference − last measurement).
    pub recent_measurement_age_ms: Samples,
    pub recent_prediction_horizon_ms: Samples,
    pub objects_coasted: u64,
    /// Speedless objects missed longer than `coast_after`, left out (see [`coast_to_reference`]).
    pub objects_withheld: u64,
    /// Cycles whose CPM would have carried no reference time newer than the last one sent (no
    /// frame arrived in between): not sent, since it would repeat the last CPM as if new.
    pub repeats_withheld: u64,
    /// Objects the inclusion rules (`object_inclusion = "etsi"`) left out of a CPM.
    pub objects_not_due: u64,
    pub encode_ms: Samples,
    pub last_cycle_objects: usize,
    /// Steps of the host's UTC clock against the monotonic one seen between two cycles (NTP
    /// stepping it): how many, and the latest (when, on the monotonic clock, and by how much).
    pub clock_steps: u64,
    pub last_clock_step: Option<(Instant, f64)>,
}

/// A change of UTC − monotonic between two cycles beyond this is a step of the wall clock (a
/// slew of NTP moves it by at most 0.5 ms per second).
pub const CLOCK_STEP_S: f64 = 0.05;

/// How many recent samples the emit statistics keep.
const RECENT: usize = 4_096;

impl Default for EmitStats {
    fn default() -> Self {
        Self {
            cycles: 0,
            cpms_sent: 0,
            send_failures: 0,
            encode_errors: 0,
            objects_sent: 0,
            recent_oldest_age_ms: Samples::new(RECENT),
            recent_newest_age_ms: Samples::new(RECENT),
            recent_object_age_ms: Samples::new(RECENT),
            recent_measurement_age_ms: Samples::new(RECENT),
            recent_prediction_horizon_ms: Samples::new(RECENT),
            objects_coasted: 0,
            objects_withheld: 0,
            repeats_withheld: 0,
            objects_not_due: 0,
            encode_ms: Samples::new(RECENT),
            last_cycle_objects: 0,
            clock_steps: 0,
            last_clock_step: None,
        }
    }
}

/// What a cycle reuses: the object snapshot, the coasting horizons, the JSON buffer.
#[derive(Default)]
pub struct Scratch {
    pub objects: Vec<RoadObject>,
    pub horizons_ms: Vec<(u16, f64)>,
    pub json: Vec<u8>,
    /// The reference time of the last CPM built: the next must be newer.
    pub last_reference: Option<TimestampIts>,
    /// What each object looked like when last sent (for `object_inclusion = "etsi"`).
    pub inclusion: inclusion::InclusionState,
    /// The sensors that perceive in this cycle ([`ObjectTable::perceiving`]).
    pub perceiving: Vec<(u8, crate::types::SeenSpan)>,
    /// The previous cycle's two clocks, to see the wall clock step between cycles.
    pub last_clocks: Option<(Instant, SystemTime)>,
}

impl Scratch {
    pub fn new() -> Self {
        Self {
            objects: Vec::with_capacity(64),
            horizons_ms: Vec::with_capacity(64),
            perceiving: Vec::with_capacity(8),
            last_clocks: None,
            json: Vec::with_capacity(4_096),
            last_reference: None,
            inclusion: Default::default(),
        }
    }
}

/// What one cycle built: the CPM, its encoded segments (none when withheld — no frame since
/// the last CPM — or not encodable), its reference capture, and the last landing in the object
/// table it saw ([`ObjectTable::update_frame`]).
pub struct BuiltCycle {
    pub cpm: Cpm,
    pub segments: Vec<Vec<u8>>,
    pub reference: CaptureTime,
    pub landing: u64,
}

/// Who watches every cycle (the recorder): its clock, when it was sent, what it built.
pub type CycleObserver = Box<dyn FnMut(Instant, SystemTime, &BuiltCycle) + Send>;

/// Snapshot at `now`, build, encode (segmenting). A function of the table, `now` and the
/// scratch state alone — no clock is read — so that `polecam replay` rebuilds the same bytes.
pub fn build_cycle(
    cfg: &EmitConfig,
    table: &ObjectTable,
    now: Instant,
    now_utc: SystemTime,
    stats: &Mutex<EmitStats>,
    scratch: &mut Scratch,
) -> BuiltCycle {
    let Scratch { objects: scratch, horizons_ms, last_reference, inclusion, perceiving, last_clocks, .. } = scratch;
    // Every CPM time is UTC: a step of the wall clock between two cycles is told (health, the
    // log), here where both clocks are given (a test or a replay passes its own).
    if let Some((mono, utc)) = last_clocks.replace((now, now_utc)) {
        let wall_s = match now_utc.duration_since(utc) {
            Ok(d) => d.as_secs_f64(),
            Err(e) => -e.duration().as_secs_f64(),
        };
        let step_s = wall_s - now.saturating_duration_since(mono).as_secs_f64();
        if step_s.abs() > CLOCK_STEP_S {
            tracing::warn!("the host's UTC clock stepped by {step_s:+.3} s between two CPM cycles: CPM times are UTC");
            let mut st = stats.locked();
            st.clock_steps += 1;
            st.last_clock_step = Some((now, step_s));
        }
    }
    let (newest, landing) =
        table.snapshot_counted(now, cfg.max_object_age, cfg.max_object_age.max(Duration::from_secs(10)), scratch);
    // A camera whose newest frame is older than an object may be, or could not see, claims
    // nothing: within one CPM period of its fault being known.
    table.perceiving(now, cfg.max_object_age, perceiving);
    // No frame landed yet: the cycle's own time is the reference — the one it was given, never
    // a clock read here (a replay passes the recorded one).
    let newest = newest.or(Some(CaptureTime { mono: now, utc: now_utc, stream_us: 0 }));
    let reference = reference_capture(cfg, scratch, newest);
    let withheld = coast_to_reference(cfg, scratch, reference, horizons_ms);
    let t0 = Instant::now();
    let mut cpm = build_cpm(cfg, scratch, newest, perceiving);
    // One CPM per reference time: with no frame since the last one there is nothing new to
    // say, and the receiver's own staleness rules (the moderator's fail-safe) take over.
    if last_reference.is_some_and(|last| cpm.reference_time.0 <= last.0) {
        let mut st = stats.locked();
        st.cycles += 1;
        st.repeats_withheld += 1;
        return BuiltCycle { cpm, segments: Vec::new(), reference, landing };
    }
    *last_reference = Some(cpm.reference_time);
    let left_out = inclusion.apply(cfg.object_inclusion, cpm.reference_time, &mut cpm.objects);
    cpm.total_objects = cpm.objects.len() as u8;
    let segments = cpm::encode_cpm_segmented(&cpm, cfg.max_message_bytes, cfg.encoding);
    let mut st = stats.locked();
    st.cycles += 1;
    st.objects_withheld += withheld as u64;
    st.objects_not_due += left_out as u64;
    let segments = match segments {
        Ok(s) => {
            st.encode_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            s
        }
        Err(e) => {
            st.encode_errors += 1;
            tracing::warn!("CPM not sent: {e}");
            Vec::new()
        }
    };
    BuiltCycle { cpm, segments, reference, landing }
}

/// One cycle: [`build_cycle`] now, send to the OBU and the broker, tell the observer. Returns
/// the encoded segments.
pub async fn run_cycle(
    cfg: &EmitConfig,
    table: &ObjectTable,
    sender: Option<&mut ObuSender>,
    mqtt: Option<&MqttOut>,
    stats: &Mutex<EmitStats>,
    scratch: &mut Scratch,
    observer: Option<&mut CycleObserver>,
) -> Vec<Vec<u8>> {
    let (now, at) = clocks_together();
    let built = build_cycle(cfg, table, now, at, stats, scratch);
    if built.segments.is_empty() {
        if let Some(f) = observer {
            f(now, at, &built);
        }
        return Vec::new();
    }
    let Scratch { objects: scratch, horizons_ms, json, .. } = scratch;
    let BuiltCycle { cpm, segments, reference, .. } = &built;
    let reference = *reference;
    let mut failures = 0;
    if let Some(m) = mqtt {
        m.publish(segments, cpm, json);
    }
    if let Some(tx) = sender {
        for seg in segments {
            if !tx.send(MessageKind::Cpm, seg, at).await {
                failures += 1;
            }
        }
    }
    let sent_at = Instant::now();
    let mut st = stats.locked();
    st.cpms_sent += segments.len() as u64 - failures;
    st.send_failures += failures;
    st.objects_sent += cpm.objects.len() as u64;
    st.last_cycle_objects = cpm.objects.len();
    let included: Vec<f64> = scratch
        .iter()
        .filter(|o| cpm.objects.iter().any(|r| r.object_id == o.track_id))
        .map(|o| sent_at.saturating_duration_since(o.captured.mono).as_secs_f64() * 1e3)
        .collect();
    if let (Some(oldest), Some(newest)) =
        (included.iter().cloned().reduce(f64::max), included.iter().cloned().reduce(f64::min))
    {
        st.recent_oldest_age_ms.push(oldest);
        st.recent_newest_age_ms.push(newest);
        tracing::debug!(
            objects = cpm.objects.len(),
            segments = segments.len(),
            oldest_age_ms = oldest,
            newest_age_ms = newest,
            "CPM sent"
        );
    }
    for a in included {
        st.recent_object_age_ms.push(a);
    }
    let detection_latency_ms = sent_at.saturating_duration_since(reference.mono).as_secs_f64() * 1e3;
    for o in scratch.iter().filter(|o| cpm.objects.iter().any(|r| r.object_id == o.track_id)) {
        match horizons_ms.iter().find(|(id, _)| *id == o.track_id) {
            Some(&(_, h)) => {
                st.recent_measurement_age_ms.push(detection_latency_ms + h);
                st.recent_prediction_horizon_ms.push(h);
                st.objects_coasted += 1;
            }
            None => st
                .recent_measurement_age_ms
                .push(sent_at.saturating_duration_since(o.captured.mono).as_secs_f64() * 1e3),
        }
    }
    drop(st);
    if let Some(f) = observer {
        f(now, at, &built);
    }
    built.segments
}

/// The monotonic and the UTC clock read as one instant: a read pair that a preemption split by
/// more than 2 ms is read again (the step check compares their difference cycle to cycle).
fn clocks_together() -> (Instant, SystemTime) {
    let mut pair = (Instant::now(), SystemTime::now());
    for _ in 0..3 {
        if pair.0.elapsed() < Duration::from_millis(2) {
            break;
        }
        pair = (Instant::now(), SystemTime::now());
    }
    pair
}

/// Runs cycles until `stop` turns true, and one last one then. A CPM is due every period on the clock and goes out —
/// frame-aligned — as soon as a frame's objects land after that, or when the alignment window
/// has passed without one (a stalled camera never stops the CPMs). So the mean rate is
/// rate_hz and consecutive CPMs are at least period − window (≥ 100 ms) apart. A frame that
/// landed before the CPM was due does not trigger it: the CPM waits for the next, fresher one.
pub async fn run_scheduler(
    cfg: EmitConfig,
    table: Arc<ObjectTable>,
    mut sender: Option<ObuSender>,
    mqtt: Option<MqttOut>,
    stats: Arc<Mutex<EmitStats>>,
    mut stop: tokio::sync::watch::Receiver<bool>,
    mut observer: Option<CycleObserver>,
) {
    let mut scratch = Scratch::new();
    let mut due = tokio::time::Instant::now() + cfg.period;
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(due) => {}
            _ = stop.changed() => {}
        }
        if *stop.borrow() {
            break;
        }
        if !cfg.align_window.is_zero() {
            let landed = table.landed().notified();
            tokio::pin!(landed);
            landed.as_mut().enable();
            tokio::select! {
                _ = &mut landed => {}
                _ = tokio::time::sleep(cfg.align_window) => {}
                _ = stop.changed() => {}
            }
            if *stop.borrow() {
                break;
            }
        }
        let started = tokio::time::Instant::now();
        run_cycle(&cfg, &table, sender.as_mut(), mqtt.as_ref(), &stats, &mut scratch, observer.as_mut()).await;
        // The schedule stays on the clock (exactly rate_hz on average); two CPMs are at least
        // period − window ≥ 100 ms apart. A late cycle is not made up with a burst.
        due += cfg.period;
        if due < started {
            due = started + cfg.period;
        }
    }
    // An orderly stop sends what the table holds now: the last picture the pole had.
    run_cycle(&cfg, &table, sender.as_mut(), mqtt.as_ref(), &stats, &mut scratch, observer.as_mut()).await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::{CameraId, SeenSpan};

    fn cam(sensor_id: u8, heading: f64) -> CameraGeometry {
        CameraGeometry::new(sensor_id, heading, 90.0, 0, 640, 640, 120.0)
    }

    fn emit_cfg(cameras: Vec<CameraGeometry>) -> EmitConfig {
        EmitConfig {
            station_id: 1,
            pole: GeoPosition::new(48.0, 11.0),
            cameras,
            period: Duration::from_millis(200),
            max_object_age: Duration::from_millis(500),
            coast_after: Duration::from_millis(100),
            align_window: Duration::from_millis(100),
            max_message_bytes: 1100,
            encoding: CpmEncoding::Conformant,
            include_stationary: true,
            confirm_track: Duration::ZERO,
            confirm_within_m: 40.0,
            object_inclusion: inclusion::ObjectInclusion::All,
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn cpms_go_out_when_a_frame_lands_and_keep_the_rate() {
        // Frames land every 70 ms (not a divisor of the 200 ms period). Aligned, each CPM
        // leaves right after a landing: its newest object is ~0 ms old, and the rate stays 5 Hz.
        for (window_ms, aligned) in [(100, true), (0, false)] {
            let cfg = EmitConfig { align_window: Duration::from_millis(window_ms), ..emit_cfg(vec![cam(1, 90.0)]) };
            let table = Arc::new(ObjectTable::new());
            let stats = Arc::new(Mutex::new(EmitStats::default()));
            let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
            let t = table.clone();
            let frames = std::thread::spawn(move || {
                for _ in 0..29 {
                    let now = CaptureTime::now();
                    t.update_frame(1, Some(SeenSpan::FULL), now, &[obj(1, 1, 20.0, Some(-10.0), now)]);
                    std::thread::sleep(Duration::from_millis(70));
                }
            });
            let sched = tokio::spawn(run_scheduler(cfg, table, None, None, stats.clone(), stop_rx, None));
            tokio::time::sleep(Duration::from_millis(2_010)).await;
            let _ = stop_tx.send(true);
            sched.await.unwrap();
            frames.join().unwrap();
            let st = stats.lock().unwrap();
            assert!((9..=11).contains(&st.cycles), "{} cycles in 2 s", st.cycles);
            let p90 = st.recent_newest_age_ms.percentile(90.0).unwrap();
            if aligned {
                assert!(p90 < 25.0, "aligned: newest object {p90:.1} ms old at send (p90)");
            } else {
                assert!(
                    p90 > 30.0,
                    "clock-only: newest object {p90:.1} ms old at send (p90) — the test would not tell"
                );
            }
        }
    }

    fn obj(id: u16, sensor: u8, d: f64, v: Option<f64>, captured: CaptureTime) -> RoadObject {
        let heading = if sensor == 2 { 0.0 } else { 90.0 };
        RoadObject::on_ray(CameraId { name: "c".into(), sensor_id: sensor }, id, d, v, heading, captured)
    }

    #[test]
    fn positions_follow_camera_heading() {
        let east = cam(1, 90.0);
        let c = CaptureTime::now();
        let r = object_report(&obj(5, 1, 40.0, Some(-10.0), c), &east, &c).unwrap();
        assert!((r.x_m - 40.0).abs() < 1e-9 && r.y_m.abs() < 1e-9);
        let (vx, vy) = r.velocity_mps.unwrap();
        assert!((vx + 10.0).abs() < 1e-9 && vy.abs() < 1e-9, "approaching from the east moves west");
        let north = cam(2, 0.0);
        let r = object_report(&obj(6, 2, 40.0, None, c), &north, &c).unwrap();
        assert!(r.x_m.abs() < 1e-9 && (r.y_m - 40.0).abs() < 1e-9);
        // A full-width sector of a camera looking east spans bearings 45..135, i.e. cartesian -45..45.
        assert_eq!((east.sensor.opening_start_deg, east.sensor.opening_end_deg), (315.0, 45.0));
    }

    #[test]
    fn a_new_track_is_sent_once_its_direction_is_known_or_it_is_old_enough() {
        let cfg = EmitConfig { confirm_track: Duration::from_millis(500), ..emit_cfg(vec![cam(1, 90.0)]) };
        let born = CaptureTime::now();
        let young = CaptureTime::after(&born, Duration::from_millis(120));
        let mut o = obj(5, 1, 40.0, None, young);
        // First detected long ago (the image tracker held it tentative), followed for 120 ms.
        o.first_seen = CaptureTime::after(&born, Duration::ZERO);
        o.tracked_s = 0.12;
        assert!(!objects::included(&cfg, &o), "two detections, no direction: not yet");
        // The same 60 m out: most likely a car approaching from afar, sent at once.
        assert!(objects::included(&cfg, &obj(6, 1, 60.0, None, young)));
        // With the direction of travel (speed not converged): sent, its velocity polar with the
        // lane's direction confidence and the speed's out of range.
        o.travel = Some(crate::types::Travel { speed_mps: -14.0, speed_sd_mps: 5.0 });
        assert!(objects::included(&cfg, &o));
        let r = object_report(&o, &cam(1, 90.0), &young).unwrap();
        let (vx, vy) = r.velocity_mps.unwrap();
        assert!((vx + 14.0).abs() < 1e-9 && vy.abs() < 1e-9);
        assert_eq!(
            (r.velocity_confidence_mps, r.velocity_direction_confidence_deg),
            (1.96 * 5.0, v2x::cpm::LANE_HEADING_CONFIDENCE_DEG)
        );
        // Without a direction but 0.5 s old (a far, slow or parked car): sent, velocity unknown.
        o.travel = None;
        o.captured = CaptureTime::after(&born, Duration::from_millis(500));
        o.tracked_s = 0.5;
        assert!(objects::included(&cfg, &o));
        assert_eq!(object_report(&o, &cam(1, 90.0), &o.captured).unwrap().velocity_mps, None);
    }

    #[test]
    fn a_wall_clock_step_between_cycles_is_counted_with_its_size() {
        // The pole's clock, injected: cycles 200 ms apart on the monotonic clock, UTC stepped
        // forward by 1 s between the second and the third.
        let cfg = emit_cfg(vec![cam(1, 90.0)]);
        let table = ObjectTable::new();
        let stats = Mutex::new(EmitStats::default());
        let mut scratch = Scratch::new();
        let (m0, u0) = (Instant::now(), SystemTime::now());
        for (k, step) in [(0u64, 0.0), (1, 0.0), (2, 1.0), (3, 1.0)] {
            let now = m0 + Duration::from_millis(200 * k);
            let utc = u0 + Duration::from_millis(200 * k) + Duration::from_secs_f64(step);
            build_cycle(&cfg, &table, now, utc, &stats, &mut scratch);
        }
        let st = stats.locked();
        assert_eq!(st.clock_steps, 1);
        let (at, by) = st.last_clock_step.unwrap();
        assert_eq!(at, m0 + Duration::from_millis(400));
        assert!((by - 1.0).abs() < 1e-6, "{by}");
    }

    #[test]
    fn a_wall_clock_step_does_not_corrupt_measurement_deltas() {
        let now = Instant::now();
        let reference = CaptureTime { mono: now, utc: SystemTime::now(), stream_us: 0 };
        // Captured 120 ms earlier on the monotonic clock, but NTP stepped UTC back by an hour
        // in between: the object's UTC stamp reads an hour *later* than it was.
        let object = CaptureTime {
            mono: now - Duration::from_millis(120),
            utc: reference.utc + Duration::from_secs(3600),
            stream_us: 0,
        };
        assert_eq!(measurement_delta_ms(&object, &reference), -120);
        // Without a step, the UTC stamps decide (to the millisecond).
        let object = CaptureTime {
            mono: now - Duration::from_millis(120),
            utc: reference.utc - Duration::from_millis(120),
            stream_us: 0,
        };
        assert!((-121..=-119).contains(&measurement_delta_ms(&object, &reference)));
        // Durations (speed, ages) come from the monotonic clock alone.
        assert!((reference.seconds_since(&object) - 0.12).abs() < 1e-9);
    }

    #[test]
    fn reference_time_is_newest_contributing_frame() {
        let cfg = emit_cfg(vec![cam(1, 90.0), cam(2, 0.0)]);
        let old = CaptureTime::now().earlier(Duration::from_millis(80));
        let new = CaptureTime::now();
        let c = build_cpm(
            &cfg,
            &[obj(1, 1, 30.0, Some(-12.0), old), obj(2, 2, 50.0, Some(8.0), new)],
            None,
            &[(1, SeenSpan::FULL), (2, SeenSpan::FULL)],
        );
        assert_eq!(c.reference_time, TimestampIts::from_system_time(new.utc));
        let o1 = c.objects.iter().find(|o| o.object_id == 1).unwrap();
        assert!((-81..=-79).contains(&o1.measurement_delta_ms), "{}", o1.measurement_delta_ms);
        assert_eq!(c.objects.iter().find(|o| o.object_id == 2).unwrap().measurement_delta_ms, 0);
        assert_eq!(c.sensors.len(), 2);
        // Round trip through the codec.
        let bytes = cpm::encode_cpm(&c, CpmEncoding::Conformant).unwrap();
        assert_eq!(cpm::decode_cpm(&bytes).unwrap().objects.len(), 2);
    }

    /// The sector from the ground footprint holds every footprint point (also across 0°/360°),
    /// and objects outside it are not sent.
    #[test]
    fn the_sector_is_the_footprint_seen_from_the_pole() {
        // A road running East from 10 m to 115 m (within the 120 m range), ±6 m across:
        // bearings about −31°..+31°.
        let footprint: Vec<(f64, f64)> =
            (0..=21).flat_map(|i| [-6.0, 0.0, 6.0].map(|y| (10.0 + 5.0 * i as f64, y))).collect();
        let g = cam(1, 90.0).with_footprint(&footprint).unwrap();
        for &(x, y) in &footprint {
            assert!(g.contains(x, y), "({x}, {y}) outside {:?}", g.sensor);
        }
        let start = g.sensor.opening_start_deg;
        assert!((start - (360.0 - 6f64.atan2(10.0).to_degrees() - SECTOR_MARGIN_DEG)).abs() < 1e-9, "start {start}");
        assert!(!g.contains(10.0, 12.0) && !g.contains(-20.0, 0.0), "beside and behind the footprint");
        // An object reported 40° off the road is left out of the CPM.
        let cfg = emit_cfg(vec![g]);
        let now = CaptureTime::now();
        let mut off = obj(2, 1, 30.0, Some(-5.0), now);
        (off.east_m, off.north_m) = (30.0, 25.0);
        let c = build_cpm(
            &cfg,
            &[obj(1, 1, 30.0, Some(-5.0), now), off],
            None,
            &[(1, SeenSpan::FULL), (2, SeenSpan::FULL)],
        );
        assert_eq!(c.objects.iter().map(|o| o.object_id).collect::<Vec<_>>(), vec![1]);
    }

    /// A camera whose left half is covered claims the sector of the ground its right half
    /// sees, and its objects in the covered half (none detected there, but a coasting one) are
    /// not sent; with nothing of the ground left it claims nothing.
    #[test]
    fn a_partly_covered_camera_claims_the_sector_of_the_columns_it_still_sees() {
        // Looking East along a road 12 m wide: the image's left edge is the North side.
        let footprint: Vec<(f64, f64, f64)> = (0..=21)
            .flat_map(|i| [-6.0, -3.0, 0.0, 3.0, 6.0].map(|y| (0.5 - y / 12.0, 10.0 + 5.0 * i as f64, y)))
            .collect();
        let g = cam(1, 90.0).with_column_footprint(footprint).unwrap();
        let right = g.narrowed(SeenSpan { from: 0.5625, to: 1.0 }).unwrap();
        assert!(right.contains(30.0, -4.0) && !right.contains(30.0, 3.0), "{:?}", right.sensor);
        let full_width = (g.sensor.opening_end_deg - g.sensor.opening_start_deg).rem_euclid(360.0);
        let width = (right.sensor.opening_end_deg - right.sensor.opening_start_deg).rem_euclid(360.0);
        assert!(width < 0.6 * full_width, "{width}° of {full_width}°");
        assert!(g.narrowed(SeenSpan { from: 0.02, to: 0.03 }).is_none(), "no ground in those columns");
        let cfg = emit_cfg(vec![g]);
        let now = CaptureTime::now();
        let mut north = obj(1, 1, 30.0, Some(-5.0), now);
        (north.east_m, north.north_m) = (30.0, 3.0);
        let mut south = obj(2, 1, 30.0, Some(-5.0), now);
        (south.east_m, south.north_m) = (30.0, -4.0);
        let c = build_cpm(&cfg, &[north, south], None, &[(1, SeenSpan { from: 0.5625, to: 1.0 })]);
        assert_eq!(c.objects.iter().map(|o| o.object_id).collect::<Vec<_>>(), vec![2]);
        assert_eq!(c.sensors.len(), 1);
        assert_eq!(
            (c.sensors[0].opening_start_deg, c.sensors[0].opening_end_deg),
            (right.sensor.opening_start_deg, right.sensor.opening_end_deg)
        );
    }

    /// Every included object hidden for 300 ms while the camera kept delivering frames: the
    /// newest frame is the reference and they coast to it, so that successive CPMs never
    /// repeat one reference time (the demo once sent three identical CPMs, the third 484 ms
    /// after the reference); a newer object within `coast_after` of the frame keeps its own.
    #[test]
    fn the_reference_moves_with_the_frames_while_every_object_is_hidden() {
        let cfg = emit_cfg(vec![cam(1, 90.0)]);
        let now = CaptureTime::now();
        let hidden = now.earlier(Duration::from_millis(300));
        let objects = vec![obj(1, 1, 40.0, Some(-10.0), hidden)];
        assert_eq!(reference_capture(&cfg, &objects, Some(now)).mono, now.mono);
        let fresh = now.earlier(Duration::from_millis(60));
        let objects = vec![obj(1, 1, 40.0, Some(-10.0), fresh)];
        assert_eq!(
            reference_capture(&cfg, &objects, Some(now)).mono,
            fresh.mono,
            "within coast_after: the object's own frame"
        );
        // No frame since the last CPM: the next would repeat its reference time, and is not sent.
        let table = ObjectTable::new();
        let stats = Mutex::new(EmitStats::default());
        let mut scratch = Scratch::new();
        let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
        let frame = CaptureTime::now();
        table.update_frame(1, Some(SeenSpan::FULL), frame, &[obj(1, 1, 40.0, Some(-10.0), frame)]);
        assert!(
            !rt.block_on(run_cycle(&cfg, &table, None, None, &stats, &mut scratch, None)).is_empty(),
            "the first CPM goes out"
        );
        assert!(
            rt.block_on(run_cycle(&cfg, &table, None, None, &stats, &mut scratch, None)).is_empty(),
            "no frame since: no second CPM with the same reference time"
        );
        let later = CaptureTime {
            mono: frame.mono + Duration::from_millis(70),
            utc: frame.utc + Duration::from_millis(70),
            stream_us: 0,
        };
        table.update_frame(1, Some(SeenSpan::FULL), later, &[obj(1, 1, 39.3, Some(-10.0), later)]);
        assert!(
            !rt.block_on(run_cycle(&cfg, &table, None, None, &stats, &mut scratch, None)).is_empty(),
            "a new frame: a new CPM"
        );
        assert_eq!(stats.lock().unwrap().repeats_withheld, 1);
    }

    /// A track missed for 300 ms is sent predicted to the reference time, its position moved
    /// by v·h along the road and its confidences grown; a fresh one (80 ms) and one without a
    /// speed are sent as measured.
    #[test]
    fn coasting_objects_are_predicted_with_grown_confidence() {
        let cfg = emit_cfg(vec![cam(1, 90.0)]);
        let now = CaptureTime::now();
        let (lost, fresh) = (now.earlier(Duration::from_millis(300)), now.earlier(Duration::from_millis(80)));
        let mut objects = vec![
            obj(1, 1, 40.0, Some(-10.0), lost),
            obj(2, 1, 30.0, Some(5.0), fresh),
            obj(3, 1, 60.0, None, lost),
            obj(4, 1, 20.0, Some(1.0), now),
        ];
        let before = objects[0].clone();
        let reference = reference_capture(&cfg, &objects, None);
        assert_eq!(reference.mono, now.mono);
        let mut h = Vec::new();
        assert_eq!(coast_to_reference(&cfg, &mut objects, reference, &mut h), 1);
        assert_eq!(h.len(), 1);
        assert_eq!(h[0].0, 1);
        assert!((h[0].1 - 300.0).abs() < 1.0);
        let o = &objects[0];
        assert!(
            (o.distance_m - (40.0 - 3.0)).abs() < 0.02,
            "moved 10 m/s x 0.3 s towards the camera: {}",
            o.distance_m
        );
        assert!((o.east_m - (before.east_m - 3.0)).abs() < 0.02);
        // sd: sqrt(0.5² + (0.5·0.3)² + (½·3·0.09)²) = sqrt(0.25 + 0.0225 + 0.018225)
        assert!((o.distance_sd_m - (0.25f64 + 0.0225 + 0.018225).sqrt()).abs() < 1e-3, "{}", o.distance_sd_m);
        assert!(o.speed_sd_mps.unwrap() > before.speed_sd_mps.unwrap());
        assert_eq!(o.captured.mono, now.mono);
        assert_eq!(objects[1].captured.mono, fresh.mono, "80 ms is not coasting");
        assert!(!objects[2].reportable, "no speed: nothing to predict with, withheld");
        assert!(build_cpm(&cfg, &objects, None, &[(1, SeenSpan::FULL), (2, SeenSpan::FULL)])
            .objects
            .iter()
            .all(|r| r.object_id != 3));
        // Receding at 10 m/s from 119 m for 0.3 s: beyond the sensor's 120 m, so not sent.
        let mut leaving = vec![obj(5, 1, 119.0, Some(10.0), lost), obj(4, 1, 20.0, Some(1.0), now)];
        coast_to_reference(&cfg, &mut leaving, reference, &mut Vec::new());
        assert!(
            !leaving[0].reportable
                && build_cpm(&cfg, &leaving, None, &[(1, SeenSpan::FULL), (2, SeenSpan::FULL)])
                    .objects
                    .iter()
                    .all(|r| r.object_id != 5)
        );
        let c = build_cpm(&cfg, &objects, None, &[(1, SeenSpan::FULL), (2, SeenSpan::FULL)]);
        let r = c.objects.iter().find(|r| r.object_id == 1).unwrap();
        assert_eq!(r.measurement_delta_ms, 0);
        assert!(r.position_confidence_m > crate::types::Z95 * 0.5);
    }
}
