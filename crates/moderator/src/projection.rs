//! Every received CAM and CPM object projected onto the road line as (x, v) — along-road
//! position and signed speed — at its *measurement* instant (CPM referenceTime +
//! measurementDeltaTime; a CAM's generationDeltaTime resolved against the receive time).
//! Messages from the future or older than the fusion age limit are refused and counted. A
//! speed the sender did not give is unknown, never zero; a confidence it did not give is
//! unbounded. Fusion of what comes out is [`crate::world`]'s.

use std::time::{Duration, Instant, SystemTime};

use serde::{Deserialize, Serialize};
use v2x::cam::Cam;
use v2x::cpm::Cpm;
use v2x::TimestampIts;

use crate::geo::{LocalFrame, RoadLine};
use crate::zone::{ThreatClass, STOPPED_MPS};

/// Where an object's state came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case", tag = "source")]
pub enum ObjectKey {
    /// A connected vehicle, by its CAM station id.
    V2x { station_id: u32 },
    /// A pole camera track, by the pole's station id and the CPM objectId.
    Camera { pole: u32, object_id: u16 },
    /// The far edge of what the poles perceive on one approach to the zone (`direction`: +1
    /// = traffic along the road line's direction, coming from before the zone): a road user
    /// may be just beyond it at the envelope's speed ([`crate::world::World::fuse`]).
    OpenEnd { direction: i8 },
}

/// One object on the road line, at its measurement instant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoadState {
    pub key: ObjectKey,
    /// Along-road position of the object (m) when it was measured.
    pub x_m: f64,
    /// Signed speed along the road (m/s), positive in the line's direction; `None` = unknown.
    pub v_mps: Option<f64>,
    pub lateral_m: f64,
    /// Half-width of the sender's 95 % interval of `x_m` and of `v_mps` (0 = none stated).
    pub x_conf_m: f64,
    pub v_conf_mps: f64,
    /// The direction of travel along the line (+1 with it, −1 against) where the sender
    /// stated it at 95 % on its own — a CPM's polar velocity whose direction confidence keeps
    /// the whole cone on one side of the road's perpendicular — whatever the speed's
    /// confidence; `None` = not stated.
    pub direction_of_travel: Option<f64>,
    pub class: ThreatClass,
    /// Its acceleration along the road and that value's 95 % half-width (the robot's own
    /// track of a pole object; None = not known: the envelope's bound from now on).
    pub accel: Option<(f64, f64)>,
    /// The measurement instant on the receiver's monotonic clock.
    #[serde(skip)]
    pub measured: Instant,
    /// Measurement time, Unix ms (from the message), for latency KPIs.
    pub measured_unix_ms: u64,
}

/// Why a received state was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Refused {
    /// Measured later than the receive time plus the clock tolerance.
    Future,
    /// Measured longer ago than the fusion age limit.
    TooOld,
}

/// When a message's measurement instant is acceptable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Freshness {
    pub max_age: Duration,
    pub max_future: Duration,
}

impl Freshness {
    /// The monotonic instant of a wall-clock measurement time received at (`now`, `now_sys`).
    pub fn measured_at(&self, measured: SystemTime, now: Instant, now_sys: SystemTime) -> Result<Instant, Refused> {
        match now_sys.duration_since(measured) {
            Ok(age) if age > self.max_age => Err(Refused::TooOld),
            Ok(age) => now.checked_sub(age).ok_or(Refused::TooOld),
            Err(e) if e.duration() > self.max_future => Err(Refused::Future),
            Err(e) => Ok(now + e.duration()),
        }
    }
}

/// Projects CAMs and CPM objects onto the road line.
pub struct Projector {
    pub frame: LocalFrame,
    pub road: RoadLine,
}

impl Projector {
    /// A CAM received at (`now`, `now_sys`): position → along/lateral; speed along the
    /// heading → signed speed along the line; measured at its generationDeltaTime. `None` when
    /// it has no position on the map.
    pub fn cam(
        &self,
        cam: &Cam,
        now: Instant,
        now_sys: SystemTime,
        fresh: &Freshness,
    ) -> Result<Option<RoadState>, Refused> {
        let rx_its = TimestampIts::from_system_time(now_sys);
        let measured_its = TimestampIts::resolve_generation_delta_time(
            cam.generation_delta_time,
            rx_its,
            fresh.max_future.as_millis() as u64,
        );
        let measured_sys = measured_its.to_system_time();
        let measured = fresh.measured_at(measured_sys, now, now_sys)?;
        let (e, n) = self.frame.to_local(cam.position.lat_deg, cam.position.lon_deg);
        if !(e.is_finite() && n.is_finite()) {
            return Ok(None);
        }
        let on = self.road.project(e, n);
        let v = match (cam.speed_mps, cam.heading_deg) {
            (Some(s), Some(h)) => {
                let h = h.to_radians();
                Some(s * (h.sin() * on.direction.0 + h.cos() * on.direction.1))
            }
            (Some(s), None) if s.abs() < STOPPED_MPS => Some(0.0),
            _ => None,
        };
        Ok(Some(RoadState {
            key: ObjectKey::V2x { station_id: cam.station_id },
            x_m: on.along_m,
            v_mps: v,
            lateral_m: on.lateral_m,
            x_conf_m: stated_or_unbounded(cam.position.semi_major_m),
            v_conf_mps: stated_or_unbounded(cam.speed_confidence_mps.unwrap_or(f64::NAN)),
            // A CAM's heading is the vehicle's, not its velocity's direction: its speed
            // confidence is what bounds it.
            direction_of_travel: None,
            class: ThreatClass::of_station_type(cam.station_type),
            accel: None,
            measured,
            measured_unix_ms: v2x::units::unix_ms(measured_sys),
        }))
    }

    /// Every perceived object of a CPM received at (`now`, `now_sys`): reference position +
    /// (x East, y North) offset, velocity (vx, vy) projected on the line direction, measured at
    /// referenceTime + measurementDeltaTime. Objects measured too long ago or in the future are
    /// left out and counted in the result (too old, future).
    /// What a pole with two cameras along the road states, one each way: a sector `range_m`
    /// deep and 90° wide around the road's direction `road_deg` (CDD CartesianAngle,
    /// counter-clockwise from East) and against it — polecam's per-camera sector. What
    /// `moderator check` assumes of a `[[map.poles]]` entry, and what the simulated poles send.
    pub fn along_road_sensors(range_m: f64, road_deg: f64) -> Vec<v2x::cpm::SensorDescription> {
        [(1u8, road_deg), (2u8, road_deg + 180.0)]
            .into_iter()
            .map(|(id, c)| v2x::cpm::SensorDescription {
                sensor_id: id,
                sensor_type: v2x::cpm::SENSOR_TYPE_MONOVIDEO,
                range_m,
                opening_start_deg: (c - 45.0).rem_euclid(360.0),
                opening_end_deg: (c + 45.0).rem_euclid(360.0),
                confidence_pct: 90,
            })
            .collect()
    }

    /// The stretches of the road line (along-road intervals, m) that a CPM's sensors state
    /// they perceive (TS 103 324 SensorInformation: each sensor's perception region, here the
    /// radial shape polecam sends — a sector from the reference position, CDD CartesianAngle
    /// counter-clockwise from East), sampled every metre along the road line (on its straight
    /// extension beyond the mapped ends). Empty when
    /// the CPM carries no sensor information.
    pub fn coverage(&self, cpm: &Cpm, out: &mut Vec<[f64; 2]>) {
        out.clear();
        if cpm.sensors.is_empty() {
            return;
        }
        let (pe, pn) = self.frame.to_local(cpm.reference_position.lat_deg, cpm.reference_position.lon_deg);
        let reach = cpm.sensors.iter().map(|s| s.range_m).fold(0.0, f64::max);
        let pole_s = self.road.project(pe, pn).along_m;
        let (lo, hi) = (pole_s - reach - 1.0, pole_s + reach + 1.0);
        let seen = |s: f64| {
            let (e, n) = self.road.point_at_extended(s);
            let (x, y) = (e - pe, n - pn);
            let a = y.atan2(x).to_degrees().rem_euclid(360.0);
            cpm.sensors.iter().any(|d| {
                x.hypot(y) <= d.range_m
                    && (a - d.opening_start_deg).rem_euclid(360.0)
                        <= (d.opening_end_deg - d.opening_start_deg).rem_euclid(360.0)
            })
        };
        let mut open: Option<f64> = None;
        let mut s = lo;
        while s <= hi {
            match (seen(s), open) {
                (true, None) => open = Some(s),
                (false, Some(a)) => {
                    out.push([a, s - 1.0]);
                    open = None;
                }
                _ => {}
            }
            s += 1.0;
        }
        if let Some(a) = open {
            out.push([a, s - 1.0]);
        }
    }

    pub fn cpm(
        &self,
        cpm: &Cpm,
        now: Instant,
        now_sys: SystemTime,
        fresh: &Freshness,
        out: &mut Vec<RoadState>,
    ) -> (usize, usize) {
        let (pe, pn) = self.frame.to_local(cpm.reference_position.lat_deg, cpm.reference_position.lon_deg);
        let reference_unix_ms = cpm.reference_time.to_unix_ms();
        let mut refused = (0, 0);
        for o in &cpm.objects {
            let measured_unix_ms = reference_unix_ms.saturating_add_signed(o.measurement_delta_ms as i64);
            let measured = match fresh.measured_at(v2x::units::from_unix_ms(measured_unix_ms), now, now_sys) {
                Ok(m) => m,
                Err(Refused::TooOld) => {
                    refused.0 += 1;
                    continue;
                }
                Err(Refused::Future) => {
                    refused.1 += 1;
                    continue;
                }
            };
            let (e, n) = (pe + o.x_m, pn + o.y_m);
            let on = self.road.project(e, n);
            out.push(RoadState {
                key: ObjectKey::Camera { pole: cpm.station_id, object_id: o.object_id },
                x_m: on.along_m,
                v_mps: o.velocity_mps.map(|(vx, vy)| vx * on.direction.0 + vy * on.direction.1),
                lateral_m: on.lateral_m,
                x_conf_m: stated_or_unbounded(o.position_confidence_m),
                v_conf_mps: stated_or_unbounded(o.velocity_confidence_mps),
                direction_of_travel: o
                    .velocity_mps
                    .and_then(|v| direction_along(v, o.velocity_direction_confidence_deg, on.direction)),
                class: ThreatClass::of_cpm_class(&o.class),
                accel: None,
                measured,
                measured_unix_ms,
            });
        }
        refused
    }
}

/// A sender's confidence as the robot may use it: "unavailable" (NaN after decoding) and "out
/// of range" (+∞) are both unbounded — never the largest code the CDD can carry, which would
/// make the robot surer than the sender, and never 0, which would read as certainty.
pub(crate) fn stated_or_unbounded(conf: f64) -> f64 {
    if conf.is_nan() {
        f64::INFINITY
    } else {
        conf.max(0.0)
    }
}

/// The direction of travel along a line of unit direction `line` that a velocity (East,
/// North) stated with a 95 % direction confidence `conf_deg` implies: +1 or −1 when the
/// whole cone of directions lies on one side of the line's perpendicular, else `None` (the
/// confidence unavailable or out of range, a standstill, or a direction across the road).
/// The speed's own confidence does not enter: a speed is a magnitude, never negative, so a
/// bounded direction alone says which way the object goes.
pub(crate) fn direction_along(v: (f64, f64), conf_deg: f64, line: (f64, f64)) -> Option<f64> {
    let speed = v.0.hypot(v.1);
    if !(conf_deg.is_finite() && conf_deg >= 0.0 && speed > 0.0) {
        return None;
    }
    let off_deg = ((v.0 * line.0 + v.1 * line.1) / speed).clamp(-1.0, 1.0).acos().to_degrees();
    if off_deg + conf_deg < 90.0 {
        Some(1.0)
    } else if off_deg - conf_deg > 90.0 {
        Some(-1.0)
    } else {
        None
    }
}
