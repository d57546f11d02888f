//! What the robot makes of what the pole cannot say, through the real encoder, framing,
//! decoder and decision cycle in virtual time: a speed confidence the CDD cannot carry (126)
//! is unbounded, and a road user that stops being reported while it may still reach the zone
//! is remembered — it holds STOP until it is seen again, and its re-observation releases it.

use simulation::campaign::CampaignConfig;
use simulation::harness::VirtualRobot;
use simulation::pole::{pole_cpm, SeenObject};
use v2x::cpm::{self, CpmEncoding, ObjectClassKind};
use v2x::framing::{Framing, GnSource, MessageKind};
use v2x::geo::LocalFrame;
use v2x::GeoPosition;

use moderator::decision::State;

/// The campaign's site: robot at the origin, the main road 8 m north of it, a 50 m zone
/// centred on the robot; the pole stands 20 m west of the robot, 6 m beyond the road.
const ORIGIN: (f64, f64) = (52.2670, 10.5210);
const POLE_EAST_M: f64 = -20.0;
const POLE_NORTH_M: f64 = 14.0;
const ROAD_NORTH_M: f64 = 8.0;

struct Site {
    bot: VirtualRobot,
    pole: GnSource,
}

impl Site {
    fn new(fusion: &str) -> Self {
        Self::with(fusion, "")
    }

    /// `car_envelope`: `[envelope.car]` keys. The robot is in place (no walk) and every
    /// request is a left turn (5.2 s + the 0.5 s gesture: both directions).
    fn with(fusion: &str, car_envelope: &str) -> Self {
        let mut cfg = CampaignConfig::default();
        cfg.moderator.fusion = Some(toml::from_str(fusion).unwrap());
        cfg.moderator.decision = Some(toml::from_str("standby_to_block_s = 0.0").unwrap());
        let mut envelope = toml::Table::new();
        envelope.insert("car".into(), toml::Value::Table(toml::from_str(car_envelope).unwrap()));
        cfg.moderator.envelope = Some(envelope);
        let robot = cfg.robot_config().unwrap();
        let frame = LocalFrame::new(ORIGIN.0, ORIGIN.1);
        let (lat, lon) = frame.to_wgs84(POLE_EAST_M, POLE_NORTH_M);
        let pole = GnSource::new(1001, v2x::cam::station_type::ROAD_SIDE_UNIT, GeoPosition::new(lat, lon));
        Self { bot: VirtualRobot::new(&robot, Framing::Uper).unwrap(), pole }
    }

    /// A CPM measured at `t` about a car at `east_m` on the road moving east at `v` (or none).
    fn cpm(&mut self, t: f64, car: Option<(f64, Option<f64>, f64)>) {
        self.cpm_with_direction(t, car, f64::NAN);
    }

    /// The same, its polar velocity's direction stated to `direction_conf_deg` (NaN = not).
    fn cpm_with_direction(&mut self, t: f64, car: Option<(f64, Option<f64>, f64)>, direction_conf_deg: f64) {
        let objects: Vec<SeenObject> = car
            .map(|(east_m, v, v_conf)| SeenObject {
                object_id: 7,
                x_m: east_m - POLE_EAST_M,
                y_m: ROAD_NORTH_M - POLE_NORTH_M,
                position_confidence_m: 3.0,
                velocity_mps: v.map(|v| (v, 0.0)),
                velocity_confidence_mps: v_conf,
                velocity_direction_confidence_deg: direction_conf_deg,
                age_ms: 0,
                class: ObjectClassKind::PASSENGER_CAR,
                class_confidence_pct: 80,
            })
            .into_iter()
            .collect();
        let (_, now_sys) = self.bot.clock(t);
        let bytes = cpm::encode_cpm(
            // The pole states it perceives 400 m each way: no approach is open nearer.
            &pole_cpm(
                self.pole.station_id,
                self.pole.position,
                now_sys,
                &objects,
                &simulation::pole::pole_sensors(400.0),
            ),
            CpmEncoding::Conformant,
        )
        .unwrap();
        let src = self.pole;
        // 100 ms from the pole to the robot.
        self.bot.deliver(t + 0.1, MessageKind::Cpm, &bytes, &src).unwrap();
    }

    /// The car approaching at 8 m/s from 60 m before the zone (east −85 m), reported with a
    /// bounded speed for 2 s (10 CPMs); returns the time of the next CPM.
    fn see_the_car_approach(&mut self) -> f64 {
        let mut t = 0.0;
        while t < 2.0 - 1e-9 {
            self.cpm(t, Some((-85.0 + 8.0 * t, Some(8.0), 1.0)));
            t += 0.2;
        }
        t
    }

    /// Merge requested, one cycle at `t`: whether the robot shows STOP.
    fn stop_at(&mut self, t: f64) -> bool {
        self.bot.merge_signal_for(t, Some(v2x::merge::Manoeuvre::LeftTurn));
        let stop = self.bot.cycle(t).outcome.state == State::Danger;
        self.bot.end_cycle();
        stop
    }
}

#[test]
fn a_speed_confidence_beyond_the_cdd_is_unbounded() {
    // The pole's 95 % speed interval is 1.5 m/s: the CDD carries it as 126 ("more than
    // 1.25 m/s"). The decoder says so ...
    let (_, now_sys) = (0, v2x::units::from_unix_ms(simulation::harness::VIRTUAL_EPOCH_UNIX_MS));
    let seen = SeenObject {
        object_id: 1,
        x_m: 10.0,
        y_m: 0.0,
        position_confidence_m: 2.0,
        velocity_mps: Some((5.0, 0.0)),
        velocity_confidence_mps: 1.5,
        velocity_direction_confidence_deg: f64::NAN,
        age_ms: 0,
        class: ObjectClassKind::PASSENGER_CAR,
        class_confidence_pct: 80,
    };
    let bytes = cpm::encode_cpm(
        &pole_cpm(1, GeoPosition::new(ORIGIN.0, ORIGIN.1), now_sys, &[seen], &[]),
        CpmEncoding::Conformant,
    )
    .unwrap();
    assert_eq!(cpm::decode_cpm(&bytes).unwrap().objects[0].velocity_confidence_mps, f64::INFINITY);
    // ... and the robot acts on it: a car 60 m before the zone stated at 5 m/s. Without
    // acceleration in the worst case, 5 m/s + 1.26 m/s (the code's lower bound) would enter in
    // 9.6 s (PASS); unbounded, the speed is unknown until the robot's own track bounds it, and
    // the cap (50 km/h × 1.5 = 20.8 m/s) enters in 2.9 s: STOP.
    let mut site = Site::with("", "max_accel_mps2 = 0.0");
    site.cpm(0.0, Some((-85.0, Some(5.0), 1.5)));
    assert!(site.stop_at(0.2), "a first report with an unbounded speed interval must be a threat at 60 m");
    // The same report with a bounded interval (1.2 m/s) is PASS: it is the code, not the car.
    let mut site = Site::with("", "max_accel_mps2 = 0.0");
    site.cpm(0.0, Some((-85.0, Some(5.0), 1.2)));
    assert!(!site.stop_at(0.2), "5 ± 1.2 m/s at 60 m enters after 9.6 s: no threat");
}

#[test]
fn an_occluded_car_holds_stop_until_it_is_seen_again() {
    let mut site = Site::new("max_age_s = 1.5\npermanence_s = 6.0");
    // Seen approaching for 2 s: entering within τ_th in the worst case → STOP.
    let mut t = site.see_the_car_approach();
    assert!(site.stop_at(2.1));
    // Hidden behind a truck for 3 s: CPMs keep coming, without it. It is remembered.
    while t < 5.0 - 1e-9 {
        site.cpm(t, None);
        assert!(site.stop_at(t + 0.15), "the occluded car was forgotten at {t:.1} s");
        t += 0.2;
    }
    // Seen again: it had braked and stands 40 m before the zone. No threat: PASS.
    let mut passed_at = None;
    while t < 7.0 - 1e-9 {
        site.cpm(t, Some((-65.0, Some(0.0), 0.3)));
        if !site.stop_at(t + 0.15) && passed_at.is_none() {
            passed_at = Some(t);
        }
        t += 0.2;
    }
    let at = passed_at.expect("the re-observed, stopped car must release the STOP");
    assert!(at < 6.0, "released only at {at:.1} s");
}

#[test]
fn a_hypothesis_ends_when_its_interval_has_passed_the_zone() {
    // The same car, never seen again (it drove on through a gap between sensors): STOP is
    // held while its interval may be in the zone, and released once even its slowest speed
    // inside the confidence has carried it past the zone's far edge — not forever.
    let mut site = Site::new("max_age_s = 1.5\npermanence_s = 6.0");
    let mut t = site.see_the_car_approach();
    let mut released_at = None;
    while t < 40.0 {
        site.cpm(t, None);
        let stop = site.stop_at(t + 0.15);
        // At 8 m/s it reaches the zone's far edge (east +25 m) about 12 s after its last report.
        if t < 12.0 {
            assert!(stop, "released at {t:.1} s while the car may still be in the zone");
        }
        if !stop && released_at.is_none() {
            released_at = Some(t);
        }
        t += 0.2;
    }
    let at = released_at.expect("a hypothesis must end once its interval has passed the zone");
    assert!(at < 25.0, "held until {at:.1} s");
}

#[test]
fn a_car_stated_to_drive_away_is_no_threat_whatever_its_speed_confidence() {
    // A new track 15 m beyond the zone's east edge, driving east (away) at 12 m/s, its speed
    // not yet bounded (out of range): its first two CPMs. Without a stated direction the robot
    // cannot tell which way it goes — a road user of unbounded speed 15 m from the zone: STOP.
    // With the pole's direction of travel (polar velocity, ±5°) it is receding: PASS.
    for (direction_conf, want_stop) in [(f64::NAN, true), (5.0, false)] {
        let mut site = Site::new("max_age_s = 1.5");
        site.cpm_with_direction(0.0, Some((40.0, Some(12.0), f64::INFINITY)), direction_conf);
        site.cpm_with_direction(0.2, Some((42.4, Some(12.0), f64::INFINITY)), direction_conf);
        assert_eq!(site.stop_at(0.35), want_stop, "direction confidence {direction_conf}°");
    }
}
