//! An empty road is known only as far as the poles perceive it (issue 41): through the real
//! encoder, framing, decoder and decision cycle in virtual time, CPMs without a single object
//! whose sensor information (TS 103 324 SensorInformation, a sector per camera) ends short of
//! what the horizon and the envelope need on one approach make the robot show STOP for a merge;
//! the same CPMs stating a region long enough give PASS. (`moderator check` naming the
//! approach and both ranges: crates/moderator-cli/tests/check.rs.)

use simulation::campaign::CampaignConfig;
use simulation::harness::VirtualRobot;
use simulation::pole::{pole_cpm, pole_sensors};
use v2x::cpm::{self, CpmEncoding};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::geo::LocalFrame;
use v2x::merge::Manoeuvre;
use v2x::GeoPosition;

use moderator::decision::State;

/// The campaign's site: robot at the origin, the road 8 m north, a 50 m zone; the pole 20 m
/// west of the robot, 6 m beyond the road; limit 80 km/h, cap 33.3 m/s.
const ORIGIN: (f64, f64) = (52.2670, 10.5210);

/// Whether the robot, in place (no walk), shows STOP for a right turn after 2 s of empty CPMs
/// whose cameras state `range_m`.
fn stop_for_a_right_turn_on_an_empty_road(range_m: f64) -> (bool, String) {
    let mut cfg = CampaignConfig::default();
    cfg.moderator.decision = Some(toml::from_str("standby_to_block_s = 0.0").unwrap());
    let robot = cfg.robot_config().unwrap();
    let mut bot = VirtualRobot::new(&robot, Framing::Uper).unwrap();
    let (lat, lon) = LocalFrame::new(ORIGIN.0, ORIGIN.1).to_wgs84(-20.0, 14.0);
    let pole = GnSource::new(1001, v2x::cam::station_type::ROAD_SIDE_UNIT, GeoPosition::new(lat, lon));
    let mut t = 0.0;
    let mut last = (false, String::new());
    while t < 2.0 {
        let (_, now_sys) = bot.clock(t);
        let c = pole_cpm(pole.station_id, pole.position, now_sys, &[], &pole_sensors(range_m));
        let bytes = cpm::encode_cpm(&c, CpmEncoding::Conformant).unwrap();
        bot.deliver(t + 0.1, MessageKind::Cpm, &bytes, &pole).unwrap();
        bot.merge_signal_for(t + 0.15, Some(Manoeuvre::RightTurn));
        let c = bot.cycle(t + 0.15);
        last = (c.outcome.state == State::Danger, c.outcome.reason.clone());
        bot.end_cycle();
        t += 0.2;
    }
    last
}

#[test]
fn a_region_short_of_the_horizon_is_an_open_approach() {
    // A right turn crosses the eastbound lane only: its traffic comes from the west, before
    // the zone (x < −25 m). In place its horizon is 4.3 + 0.5 = 4.8 s: at the cap, 160 m.
    // Cameras stating 100 m from the pole at −20 m perceive 75 m before the zone: a road user
    // just beyond could enter in 2.3 s. STOP, and the reason names the approach.
    let (stop, reason) = stop_for_a_right_turn_on_an_empty_road(100.0);
    assert!(stop, "an empty road seen to 75 m before the zone is not a free one: {reason}");
    assert!(reason.contains("approach before the zone") && reason.contains("perceived only to x"), "{reason}");
    // 250 m: 225 m before the zone, 6.8 s at the cap. PASS. (The other approach, 205 m after
    // the zone, is not crossed by a right turn either way.)
    let (stop, reason) = stop_for_a_right_turn_on_an_empty_road(250.0);
    assert!(!stop, "{reason}");
}
