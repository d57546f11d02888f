//! DENM repeater: the robot stands where a car coming down the main road may not yet hear a
//! roadside unit further on, so it re-broadcasts the DENMs it hears from others.
//!
//! Rules, after the keep-alive forwarding (KAF) of EN 302 637-3 V1.3.1 clause 8 (DENM
//! protocol operation; the transmission interval and validity duration of the management
//! container, clause 7.1 / annex A):
//! - only DENMs that carry `transmissionInterval` are repeated (a station that does not ask for
//!   repetition does not get it), at that interval, never faster than `min_interval`;
//! - the DENM payload is forwarded byte for byte, inside a fresh GN/BTP packet: a GeoBroadcast
//!   to the same destination area when it came as one, else a single-hop broadcast;
//! - one entry per event (`actionId`): a newer `referenceTime` replaces the stored payload,
//!   an equal one is a duplicate (this is also how our own repetitions, echoed back, are
//!   recognised), an older one is ignored;
//! - the event expires at detectionTime + validityDuration (default 600 s);
//! - a termination ends the event and is forwarded once; the event is then kept as a
//!   *tombstone* until its validity would have ended, so a late copy of a pre-termination DENM
//!   is not taken for a new event. A cancellation is accepted only from the originating station
//!   (ItsPduHeader.stationId = actionId.originatingStationId); a negation, which by definition
//!   comes from another station, only from a road-side unit (our decision: an authority);
//! - DENMs originated by this station are never repeated, and copies that already went through
//!   `hop_limit` GeoAdhoc routers (MHL − RHL of the GN headers, EN 302 636-4-1 §9.7.4) are not
//!   taken up. The GN source address is not compared with the station id: real stacks put a
//!   MAC-derived address there;
//! - relevance: a GeoBroadcast is repeated only while the robot is inside its destination area
//!   or within `near_area_m` of it (Annex D's F ≥ 0 on the area grown by that margin); a DENM
//!   without an area only while its event position is within `relevance_m` of the robot.
//!
//! Unlike strict KAF, which forwards only once the originator has gone quiet, the robot keeps
//! repeating while the originator still sends: the car it serves is out of the originator's
//! range, so the originator's own repetitions do not reach it (the simulator shows this).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use v2x::denm::{ActionId, Denm, Termination};
use v2x::framing::{GeoArea, GnInfo};
use v2x::TimestampIts;

#[derive(Debug, Clone)]
pub struct RepeaterConfig {
    pub own_station_id: u32,
    pub min_interval: Duration,
    pub hop_limit: u8,
    /// Where the robot stands (WGS84), for the relevance checks.
    pub robot_lat_deg: f64,
    pub robot_lon_deg: f64,
    pub relevance_m: f64,
    pub near_area_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Taken {
    New,
    Updated,
    Duplicate,
    Stale,
    OwnMessage,
    NoTransmissionInterval,
    Expired,
    HopLimit,
    Terminated,
    /// A termination from a station that may not end this event.
    TerminationRefused,
    /// A copy of an event that was terminated (tombstone).
    AfterTermination,
    /// The robot is outside the GeoBroadcast area (and not near it).
    OutsideArea,
    /// The event is farther from the robot than the relevance distance.
    NotRelevant,
}

struct Event {
    payload: Vec<u8>,
    area: Option<GeoArea>,
    reference_time: TimestampIts,
    expiry: TimestampIts,
    interval: Duration,
    last_sent: Option<Instant>,
}

pub struct DenmRepeater {
    cfg: RepeaterConfig,
    events: HashMap<ActionId, Event>,
    /// Terminated events: the termination's reference time, kept until the event's expiry.
    tombstones: HashMap<ActionId, (TimestampIts, TimestampIts)>,
    /// Terminations to forward once on the next `due`.
    terminations: Vec<(Vec<u8>, Option<GeoArea>)>,
    pub repeated: u64,
}

/// ItsPduHeader StationType of a road-side unit (CDD).
const STATION_TYPE_RSU: u8 = 15;

impl DenmRepeater {
    pub fn new(cfg: RepeaterConfig) -> Self {
        Self { cfg, events: HashMap::new(), tombstones: HashMap::new(), terminations: Vec::new(), repeated: 0 }
    }

    pub fn active_events(&self) -> usize {
        self.events.len()
    }

    /// Moves the robot (its pose input), for the relevance checks.
    pub fn set_robot_position(&mut self, lat_deg: f64, lon_deg: f64) {
        (self.cfg.robot_lat_deg, self.cfg.robot_lon_deg) = (lat_deg, lon_deg);
    }

    fn relevant(&self, d: &Denm, area: Option<&GeoArea>) -> Option<Taken> {
        let (lat, lon) = (self.cfg.robot_lat_deg, self.cfg.robot_lon_deg);
        match area {
            Some(a) => {
                let grown = GeoArea { a_m: a.a_m + self.cfg.near_area_m, b_m: a.b_m + self.cfg.near_area_m, ..*a };
                (!grown.contains(lat, lon)).then_some(Taken::OutsideArea)
            }
            None => {
                let d_m = v2x::geo::geodesic_distance_m(lat, lon, d.event_position.lat_deg, d.event_position.lon_deg);
                (d_m.is_finite() && d_m > self.cfg.relevance_m).then_some(Taken::NotRelevant)
            }
        }
    }

    /// Takes note of a received DENM; `payload` is its UPER bytes as received.
    pub fn on_received(&mut self, d: &Denm, payload: &[u8], gn: Option<&GnInfo>, now_its: TimestampIts) -> Taken {
        let originator = d.action_id.originating_station_id;
        if originator == self.cfg.own_station_id {
            return Taken::OwnMessage;
        }
        self.tombstones.retain(|_, (_, expiry)| *expiry > now_its);
        if self.tombstones.contains_key(&d.action_id) {
            return Taken::AfterTermination;
        }
        let area = gn.and_then(|g| g.destination_area);
        if let Some(t) = d.termination {
            let allowed = match t {
                Termination::Cancellation => d.station_id == originator,
                Termination::Negation => d.station_id != originator && d.station_type == STATION_TYPE_RSU,
            };
            if !allowed {
                return Taken::TerminationRefused;
            }
            let expiry = self.events.remove(&d.action_id).map_or_else(|| d.expiry(), |e| e.expiry);
            self.tombstones.insert(d.action_id, (d.reference_time, expiry));
            self.terminations.push((payload.to_vec(), area));
            return Taken::Terminated;
        }
        let Some(interval_ms) = d.transmission_interval_ms else { return Taken::NoTransmissionInterval };
        if d.expiry() <= now_its {
            return Taken::Expired;
        }
        if let Some(why) = self.relevant(d, area.as_ref()) {
            return why;
        }
        let hops = gn.map_or(0, GnInfo::hops);
        match self.events.get_mut(&d.action_id) {
            Some(e) if d.reference_time == e.reference_time => Taken::Duplicate,
            Some(e) if d.reference_time < e.reference_time => Taken::Stale,
            Some(e) => {
                e.payload.clear();
                e.payload.extend_from_slice(payload);
                e.reference_time = d.reference_time;
                e.expiry = d.expiry();
                e.interval = Duration::from_millis(interval_ms as u64);
                e.area = area.or(e.area);
                Taken::Updated
            }
            None => {
                if hops >= self.cfg.hop_limit {
                    return Taken::HopLimit;
                }
                self.events.insert(
                    d.action_id,
                    Event {
                        payload: payload.to_vec(),
                        area,
                        reference_time: d.reference_time,
                        expiry: d.expiry(),
                        interval: Duration::from_millis(interval_ms as u64),
                        last_sent: None,
                    },
                );
                Taken::New
            }
        }
    }

    /// Payloads due now with their destination areas (pending terminations first), appended
    /// to `out`.
    pub fn due(&mut self, now: Instant, now_its: TimestampIts, out: &mut Vec<(Vec<u8>, Option<GeoArea>)>) {
        out.append(&mut self.terminations);
        self.events.retain(|_, e| e.expiry > now_its);
        let min = self.cfg.min_interval;
        for e in self.events.values_mut() {
            let period = e.interval.max(min);
            if e.last_sent.is_none_or(|t| now.saturating_duration_since(t) >= period) {
                out.push((e.payload.clone(), e.area));
                e.last_sent = Some(now);
                self.repeated += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use v2x::denm::{DenmVersion, Termination};
    use v2x::GeoPosition;

    fn denm(seq: u16, reference_ms: u64) -> Denm {
        Denm {
            version: DenmVersion::V1,
            station_id: 300,
            action_id: ActionId { originating_station_id: 300, sequence_number: seq },
            detection_time: TimestampIts(1_000_000),
            reference_time: TimestampIts(reference_ms),
            termination: None,
            event_position: GeoPosition::new(1.0, 1.0),
            validity_duration_s: 600,
            transmission_interval_ms: Some(500),
            station_type: 15,
            cause: Some((3, 0)),
            information_quality: 1,
        }
    }

    fn rep() -> DenmRepeater {
        DenmRepeater::new(RepeaterConfig {
            own_station_id: 4242,
            min_interval: Duration::from_millis(100),
            hop_limit: 1,
            robot_lat_deg: 1.0,
            robot_lon_deg: 1.0,
            relevance_m: 2_000.0,
            near_area_m: 200.0,
        })
    }

    fn payloads(out: &[(Vec<u8>, Option<GeoArea>)]) -> Vec<Vec<u8>> {
        out.iter().map(|(p, _)| p.clone()).collect()
    }

    #[test]
    fn dedupe_update_and_rate() {
        let mut r = rep();
        let now_its = TimestampIts(1_000_100);
        assert_eq!(r.on_received(&denm(1, 1_000_000), b"a", None, now_its), Taken::New);
        assert_eq!(r.on_received(&denm(1, 1_000_000), b"a", None, now_its), Taken::Duplicate);
        assert_eq!(r.on_received(&denm(1, 999_000), b"old", None, now_its), Taken::Stale);
        let t0 = Instant::now();
        let mut out = Vec::new();
        r.due(t0, now_its, &mut out);
        assert_eq!(payloads(&out), vec![b"a".to_vec()]);
        out.clear();
        r.due(t0 + Duration::from_millis(200), now_its, &mut out);
        assert!(out.is_empty(), "repeated before the 500 ms interval");
        assert_eq!(r.on_received(&denm(1, 1_000_500), b"b", None, now_its), Taken::Updated);
        r.due(t0 + Duration::from_millis(500), now_its, &mut out);
        assert_eq!(payloads(&out), vec![b"b".to_vec()], "the newest payload, unchanged");
    }

    #[test]
    fn expiry_termination_own_and_hops() {
        let mut r = rep();
        let mut d = denm(2, 1_000_000);
        d.validity_duration_s = 1;
        assert_eq!(r.on_received(&d, b"x", None, TimestampIts(1_000_500)), Taken::New);
        let mut out = Vec::new();
        r.due(Instant::now(), TimestampIts(1_001_000), &mut out);
        assert!(out.is_empty() && r.active_events() == 0, "expired at detection + validity");
        assert_eq!(r.on_received(&d, b"x", None, TimestampIts(1_002_000)), Taken::Expired);

        let now_its = TimestampIts(1_000_100);
        r.on_received(&denm(3, 1_000_000), b"y", None, now_its);
        let mut t = denm(3, 1_000_200);
        t.termination = Some(Termination::Cancellation);
        assert_eq!(r.on_received(&t, b"cancel", None, now_its), Taken::Terminated);
        r.due(Instant::now(), now_its, &mut out);
        assert_eq!(payloads(&out), vec![b"cancel".to_vec()], "termination forwarded once, event gone");
        out.clear();
        r.due(Instant::now() + Duration::from_secs(1), now_its, &mut out);
        assert!(out.is_empty());

        let mut own = denm(4, 1_000_000);
        own.action_id.originating_station_id = 4242;
        assert_eq!(r.on_received(&own, b"o", None, now_its), Taken::OwnMessage);
        let mut no_interval = denm(5, 1_000_000);
        no_interval.transmission_interval_ms = None;
        assert_eq!(r.on_received(&no_interval, b"n", None, now_its), Taken::NoTransmissionInterval);
        // A copy forwarded by a GeoAdhoc router (MHL 10, RHL 9) has made a hop; one straight
        // from a stack that puts its MAC address in the GN source (Vanetza) has not.
        let relayed = GnInfo {
            source_address: [0x02, 0x11, 0x22, 0x33, 0x44, 0x55],
            lat_deg: 0.0,
            lon_deg: 0.0,
            remaining_hop_limit: 9,
            max_hop_limit: 10,
            destination_area: None,
        };
        assert_eq!(r.on_received(&denm(6, 1_000_000), b"r", Some(&relayed), now_its), Taken::HopLimit);
        let direct = GnInfo { remaining_hop_limit: 10, ..relayed };
        assert_eq!(r.on_received(&denm(6, 1_000_000), b"r", Some(&direct), now_its), Taken::New);
    }

    #[test]
    fn tombstones_and_who_may_terminate() {
        let mut r = rep();
        let now_its = TimestampIts(1_000_100);
        assert_eq!(r.on_received(&denm(7, 1_000_000), b"ev", None, now_its), Taken::New);
        // A cancellation from someone else than the originator is refused.
        let mut forged = denm(7, 1_000_300);
        (forged.termination, forged.station_id) = (Some(Termination::Cancellation), 999);
        assert_eq!(r.on_received(&forged, b"forged", None, now_its), Taken::TerminationRefused);
        assert_eq!(r.active_events(), 1);
        // A negation from a car is refused; from a road-side unit accepted.
        let mut negation = denm(7, 1_000_300);
        (negation.termination, negation.station_id, negation.station_type) = (Some(Termination::Negation), 555, 5);
        assert_eq!(r.on_received(&negation, b"neg", None, now_its), Taken::TerminationRefused);
        negation.station_type = 15;
        assert_eq!(r.on_received(&negation, b"neg", None, now_its), Taken::Terminated);
        // A late copy of the pre-termination DENM does not bring the event back.
        assert_eq!(r.on_received(&denm(7, 1_000_000), b"ev", None, now_its), Taken::AfterTermination);
        assert_eq!(r.on_received(&denm(7, 1_000_200), b"ev2", None, now_its), Taken::AfterTermination);
        assert_eq!(r.active_events(), 0);
        // The tombstone lasts until the event's validity would have ended (600 s), then goes.
        assert_eq!(
            r.on_received(&denm(7, 1_000_000), b"ev", None, TimestampIts(1_000_000 + 599_000)),
            Taken::AfterTermination
        );
        assert_eq!(r.on_received(&denm(7, 1_000_000), b"ev", None, TimestampIts(1_000_000 + 601_000)), Taken::Expired);
    }

    #[test]
    fn relevance_and_destination_areas() {
        use v2x::framing::AreaShape;
        let mut r = rep();
        let now_its = TimestampIts(1_000_100);
        // An event 5 km away, without an area: not relevant here.
        let mut far = denm(8, 1_000_000);
        far.event_position = GeoPosition::new(1.045, 1.0);
        assert_eq!(r.on_received(&far, b"far", None, now_its), Taken::NotRelevant);
        // A GeoBroadcast whose area (1 km circle 3 km north) the robot is not near.
        let area = GeoArea {
            shape: AreaShape::Circle,
            lat_deg: 1.027,
            lon_deg: 1.0,
            a_m: 1_000.0,
            b_m: 1_000.0,
            angle_deg: 0.0,
        };
        let gn = GnInfo {
            source_address: [0; 6],
            lat_deg: 1.0,
            lon_deg: 1.0,
            remaining_hop_limit: 10,
            max_hop_limit: 10,
            destination_area: Some(area),
        };
        assert_eq!(r.on_received(&denm(9, 1_000_000), b"gbc", Some(&gn), now_its), Taken::OutsideArea);
        // Once the robot stands inside, it is taken, and repeated to the same area.
        r.set_robot_position(1.025, 1.0);
        assert_eq!(r.on_received(&denm(9, 1_000_000), b"gbc", Some(&gn), now_its), Taken::New);
        let mut out = Vec::new();
        r.due(Instant::now(), now_its, &mut out);
        assert_eq!(out, vec![(b"gbc".to_vec(), Some(area))]);
    }
}
