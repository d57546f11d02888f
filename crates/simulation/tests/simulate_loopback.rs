//! The simulator drives the real moderator in virtual time (seed paper's V2X run): the STOP
//! interval must start before the car enters the Zone of Danger and end after it leaves, and
//! at the start the car hears the RSU's DENMs only through the robot's repeater. (The live loop
//! over real UDP sockets in real time is tested in `failsafe_telemetry.rs`.)

use std::path::Path;

#[test]
fn stop_covers_the_cars_passage_and_the_repeater_reaches_the_car() {
    let scenario = simulation::simulate::Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/scenarios/fmp-v2x-run.toml"),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let r = simulation::simulate::run(&scenario, dir.path()).unwrap();
    assert_eq!(r.zod_intervals.len(), 1, "the car crosses the ZoD once: {:?}", r.zod_intervals);
    let (enter, leave) = (r.zod_intervals[0][0], r.zod_intervals[0][1]);
    assert!(leave - enter > 3.0, "ZoD crossing too short: {enter}..{leave}");
    let covering: Vec<&[f64; 2]> = r.stop_intervals.iter().filter(|s| s[0] <= enter && s[1] >= leave).collect();
    assert_eq!(covering.len(), 1, "STOP {:?} must start before {enter} and end after {leave}", r.stop_intervals);
    // STOP starts no earlier than τ_th before the entry (plus a cycle and a CAM period).
    assert!(enter - covering[0][0] <= 5.0 + 0.7, "STOP too early: {:?} vs entry {enter}", covering[0]);
    // The first DENMs the car hears come through the robot (the RSU is 217 m away).
    assert_eq!(
        r.denm_heard_by_car_via.first().copied(),
        Some("robot"),
        "{:?}",
        &r.denm_heard_by_car_via[..5.min(r.denm_heard_by_car_via.len())]
    );
    assert!(r.denm_heard_by_car_via.contains(&"rsu"), "the car never came into the RSU's range");
    let k = &r.kpis;
    assert!((k.vw_ipg_s.unwrap() - 0.5).abs() < 0.1, "CAM IPG {:?}", k.vw_ipg_s);
    assert!((k.ari_igg_s.unwrap() - 1.0).abs() < 0.15, "robot CAM IGG {:?}", k.ari_igg_s);
    assert!(k.cpm_latency_s.unwrap() > 0.09 && k.cpm_latency_s.unwrap() < 0.3, "CPM latency {:?}", k.cpm_latency_s);
    assert!((k.distance_m.unwrap() - 185.5).abs() < 10.0, "distance {:?}", k.distance_m);
    assert!(dir.path().join("timeline.png").is_file());
}
