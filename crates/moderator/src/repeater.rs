//! DENM repeater: the robot stands where a car coming down the main road may not yet hear a
//! roadside unit further on, so it re-broadcasts the DENMs it hears from others.
//!
//! Rules, after the keep-alive forwarding (KAF) of EN 302 637-3 V1.3.1 clause 8 (DENM
//! protocol operation; the transmission interval and validity duration of the management
//! container, clause 7.1 / annex A):
//! - only DENMs that carry `transmissionInterval` are repeated (a station that does not ask for
//!   repetition does not get it), at that interval, never faster than `min_interval`;
//! - the DENM payload is forwarded byte for byte, inside a fresh GN/BTP packet;
//! - one entry per event (`actionId`): a newer `referenceTime` replaces the stored payload,
//!   an equal one is a duplicate (this is also how our own repetitions, echoed back, are
//!   recognised), an older one is ignored;
//! - the event expires at detectionTime + validityDuration (default 600 s);
//! - a termination (cancellation or negation) removes the event and is forwarded once;
//! - DENMs originated by this station are never repeated, and copies that already went through
//!   `hop_limit` repeaters are not taken up (a copy whose GN source is not its originator has
//!   made one hop).
//!
//! Unlike strict KAF, which forwards only once the originator has gone quiet, the robot keeps
//! repeating while the originator still sends: the car it serves is out of the originator's
//! range, so the originator's own repetitions do not reach it (the simulator shows this).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use v2x::denm::{ActionId, Denm};
use v2x::framing::GnInfo;
use v2x::TimestampIts;

#[derive(Debug, Clone)]
pub struct RepeaterConfig {
    pub own_station_id: u32,
    pub min_interval: Duration,
    pub hop_limit: u8,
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
}

struct Event {
    payload: Vec<u8>,
    reference_time: TimestampIts,
    expiry: TimestampIts,
    interval: Duration,
    last_sent: Option<Instant>,
}

pub struct DenmRepeater {
    cfg: RepeaterConfig,
    events: HashMap<ActionId, Event>,
    /// Terminations to forward once on the next `due`.
    terminations: Vec<Vec<u8>>,
    pub repeated: u64,
}

/// The GN address our framing gives a station (see `v2x::framing`): [0, 0, id (4 bytes)].
fn gn_address_of(station_id: u32) -> [u8; 6] {
    let mut a = [0u8; 6];
    a[2..].copy_from_slice(&station_id.to_be_bytes());
    a
}

impl DenmRepeater {
    pub fn new(cfg: RepeaterConfig) -> Self {
        Self { cfg, events: HashMap::new(), terminations: Vec::new(), repeated: 0 }
    }

    pub fn active_events(&self) -> usize {
        self.events.len()
    }

    /// Takes note of a received DENM; `payload` is its UPER bytes as received.
    pub fn on_received(&mut self, d: &Denm, payload: &[u8], gn: Option<&GnInfo>, now_its: TimestampIts) -> Taken {
        if d.action_id.originating_station_id == self.cfg.own_station_id {
            return Taken::OwnMessage;
        }
        let hops = match gn {
            Some(g) if g.source_address != gn_address_of(d.action_id.originating_station_id) => 1,
            _ => 0,
        };
        if d.termination.is_some() {
            if self.events.remove(&d.action_id).is_some() {
                self.terminations.push(payload.to_vec());
            }
            return Taken::Terminated;
        }
        let Some(interval_ms) = d.transmission_interval_ms else { return Taken::NoTransmissionInterval };
        if d.expiry() <= now_its {
            return Taken::Expired;
        }
        match self.events.get_mut(&d.action_id) {
            Some(e) if d.reference_time == e.reference_time => Taken::Duplicate,
            Some(e) if d.reference_time < e.reference_time => Taken::Stale,
            Some(e) => {
                e.payload.clear();
                e.payload.extend_from_slice(payload);
                e.reference_time = d.reference_time;
                e.expiry = d.expiry();
                e.interval = Duration::from_millis(interval_ms as u64);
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

    /// Payloads due now (pending terminations first), appended to `out`.
    pub fn due(&mut self, now: Instant, now_its: TimestampIts, out: &mut Vec<Vec<u8>>) {
        out.append(&mut self.terminations);
        self.events.retain(|_, e| e.expiry > now_its);
        let min = self.cfg.min_interval;
        for e in self.events.values_mut() {
            let period = e.interval.max(min);
            if e.last_sent.is_none_or(|t| now.saturating_duration_since(t) >= period) {
                out.push(e.payload.clone());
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
        DenmRepeater::new(RepeaterConfig { own_station_id: 4242, min_interval: Duration::from_millis(100), hop_limit: 1 })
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
        assert_eq!(out, vec![b"a".to_vec()]);
        out.clear();
        r.due(t0 + Duration::from_millis(200), now_its, &mut out);
        assert!(out.is_empty(), "repeated before the 500 ms interval");
        assert_eq!(r.on_received(&denm(1, 1_000_500), b"b", None, now_its), Taken::Updated);
        r.due(t0 + Duration::from_millis(500), now_its, &mut out);
        assert_eq!(out, vec![b"b".to_vec()], "the newest payload, unchanged");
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
        assert_eq!(out, vec![b"cancel".to_vec()], "termination forwarded once, event gone");
        out.clear();
        r.due(Instant::now() + Duration::from_secs(1), now_its, &mut out);
        assert!(out.is_empty());

        let mut own = denm(4, 1_000_000);
        own.action_id.originating_station_id = 4242;
        assert_eq!(r.on_received(&own, b"o", None, now_its), Taken::OwnMessage);
        let mut no_interval = denm(5, 1_000_000);
        no_interval.transmission_interval_ms = None;
        assert_eq!(r.on_received(&no_interval, b"n", None, now_its), Taken::NoTransmissionInterval);
        // A copy relayed by another station (GN source ≠ originator) has made a hop.
        let relayed = GnInfo { source_address: [0, 0, 0, 0, 0x13, 0x88], lat_deg: 0.0, lon_deg: 0.0, remaining_hop_limit: 1 };
        assert_eq!(r.on_received(&denm(6, 1_000_000), b"r", Some(&relayed), now_its), Taken::HopLimit);
        let direct = GnInfo { source_address: gn_address_of(300), ..relayed };
        assert_eq!(r.on_received(&denm(6, 1_000_000), b"r", Some(&direct), now_its), Taken::New);
    }
}
