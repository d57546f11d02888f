//! The merge signal for the moderator, when polecam runs on the robot's head camera: a vehicle
//! or cyclist whose bottom-centre lies inside the gate ROI is a local road user about to merge.
//! While one is there, `{"merge": true, ...}` datagrams go to the moderator at a fixed rate; the
//! moderator holds the signal for a moment after the last one, so silence means "no merge".

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use serde::Deserialize;
use v2x::merge::MergeSignal;

use crate::detect::labels::road_class_named;
use crate::roi::{point_in_polygon, RoiConfig};
use crate::types::RoadObject;
use crate::validation::{quoted, Problems};
use v2x::road_class::RoadClass;
use v2x::sync::Locked;

/// `[merge]`: when polecam runs on the robot's head camera, a vehicle or cyclist inside the
/// gate ROI is a local road user about to merge; the moderator gets `{"merge": true}`
/// datagrams at `rate_hz` while one is there.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MergeOutputConfig {
    pub camera: String,
    pub gate: RoiConfig,
    pub url: String,
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    #[serde(default = "default_classes")]
    pub classes: Vec<String>,
}
fn default_rate_hz() -> f64 {
    10.0
}
fn default_classes() -> Vec<String> {
    ["bicycle", "car", "van", "motorcycle", "bus", "truck"].iter().map(|s| s.to_string()).collect()
}

impl MergeOutputConfig {
    /// Checks `[merge]`; `cameras` are the configured camera names.
    pub fn validate(&self, cameras: &[&str], problems: &mut Problems) {
        problems.require(
            cameras.contains(&self.camera.as_str()),
            "merge.camera",
            quoted(&self.camera),
            "no [[camera]] has this name",
        );
        if let Err(why) = v2x::link::parse_udp_url(&self.url) {
            problems.push("merge.url", quoted(&self.url), why);
        }
        problems.require(
            self.rate_hz > 0.0 && self.rate_hz <= 50.0,
            "merge.rate_hz",
            self.rate_hz,
            "must be within (0, 50]",
        );
        for (i, c) in self.classes.iter().enumerate() {
            problems.require(
                road_class_named(c).is_some(),
                format!("merge.classes[{i}]"),
                quoted(c),
                "not a road class (pedestrian, bicycle, motorcycle, car, van, bus, truck)",
            );
        }
        self.gate.validate("merge.gate", problems);
    }
}

pub struct MergeGate {
    pub camera: String,
    gate: RoiConfig,
    classes: Vec<RoadClass>,
    last_seen: Mutex<Option<(Instant, u16, Option<RoadClass>)>>,
}

/// What the gate camera can tell of the manoeuvre from the road user's class: a pedestrian
/// or a cyclist crosses; a vehicle's turn it cannot see (no indicator is read), so that stays
/// unknown — the robot then takes the most demanding one.
pub fn manoeuvre_of(class: Option<RoadClass>) -> Option<v2x::merge::Manoeuvre> {
    use v2x::merge::Manoeuvre;
    match class? {
        RoadClass::Pedestrian => Some(Manoeuvre::PedestrianCrossing),
        RoadClass::Bicycle => Some(Manoeuvre::CyclistCrossing),
        _ => None,
    }
}

impl MergeGate {
    pub fn new(cfg: &MergeOutputConfig) -> Self {
        Self {
            camera: cfg.camera.clone(),
            gate: cfg.gate.clone(),
            classes: cfg.classes.iter().filter_map(|c| road_class_named(c)).collect(),
            last_seen: Mutex::new(None),
        }
    }

    /// Whether an object of a merging class stands in the gate.
    pub fn inside(&self, o: &RoadObject) -> bool {
        let (u, v) = o.bbox.bottom_centre();
        let g = &self.gate;
        o.class.is_some_and(|c| self.classes.contains(&c))
            && u >= g.x as f32
            && u <= (g.x + g.width) as f32
            && v >= g.y as f32
            && v <= (g.y + g.height) as f32
            && (g.polygon.len() < 3 || point_in_polygon(u, v, &g.polygon))
    }

    /// Called with each frame's objects of the gate camera.
    pub fn observe(&self, objects: &[RoadObject]) {
        if let Some(o) = objects.iter().find(|o| self.inside(o)) {
            *self.last_seen.locked() = Some((o.captured.mono, o.track_id, o.class));
        }
    }

    /// The track seen in the gate within `within` of `now`, if any, and its class.
    pub fn present(&self, now: Instant, within: Duration) -> Option<(u16, Option<RoadClass>)> {
        let g = self.last_seen.locked();
        g.filter(|(t, _, _)| now.saturating_duration_since(*t) <= within).map(|(_, id, c)| (id, c))
    }
}

/// Sends the merge datagrams at `rate_hz` until `stop` turns true.
pub async fn run_sender(
    gate: Arc<MergeGate>,
    target: SocketAddr,
    rate_hz: f64,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let socket = match tokio::net::UdpSocket::bind(v2x::link::ephemeral_bind_for(target)).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("merge output: {e}");
            return;
        }
    };
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut ticker = tokio::time::interval(period);
    let mut errors = 0u64;
    let mut datagram = Vec::with_capacity(128);
    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = stop.changed() => if *stop.borrow() { break },
        }
        // A detection counts for two periods, so one missed frame does not drop the signal.
        if let Some((track, class)) = gate.present(Instant::now(), period * 2) {
            let signal = MergeSignal {
                merge: true,
                manoeuvre: manoeuvre_of(class),
                camera: Some(gate.camera.clone()),
                track_id: Some(track),
                t_unix_ms: Some(v2x::units::unix_ms(SystemTime::now())),
            };
            signal.write_datagram(&mut datagram);
            if socket.send_to(&datagram, target).await.is_err() {
                errors += 1;
                if errors == 1 {
                    tracing::warn!("merge output to {target}: send failed (counted, retried every period)");
                }
            }
        }
    }
}
