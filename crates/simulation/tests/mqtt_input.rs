//! The moderator fed over MQTT alone (a real Mosquitto on a free port): the seed paper's V2X
//! run, played in real time by `simulate` onto the senders' tile topics, gives the live
//! moderator the same STOP decision as the simulated robot; the moderator publishes its state
//! and gestures; a CPM heard by both the OBU and the broker is used once.

#[path = "../../../tests/mqtt/broker.rs"]
mod broker;

use std::net::UdpSocket;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

use moderator::log::{RxEvent, Via};

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn via(e: &RxEvent) -> Via {
    match e {
        RxEvent::Cpm { via, .. } | RxEvent::Cam { via, .. } | RxEvent::Denm { via, .. } => *via,
    }
}

#[test]
fn the_seed_run_over_mqtt_alone_gives_the_live_moderator_the_simulated_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let broker = broker::Broker::plain(dir.path());
    let scenario = simulation::simulate::Scenario::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/scenarios/fmp-v2x-run.toml"),
    )
    .unwrap();
    // The reference: the seed run in virtual time (this also writes the robot's config).
    let virt_dir = dir.path().join("virtual");
    std::fs::create_dir_all(&virt_dir).unwrap();
    let reference = simulation::simulate::run(&scenario, &virt_dir).unwrap();
    assert_eq!(reference.stop_intervals.len(), 1, "{:?}", reference.stop_intervals);

    // The live moderator: the same map and decision settings, its OBU port silent, the
    // broker its only source of CPM/CAM/DENM; the merge signal over UDP as on the robot.
    let (obu_in, merge) = (free_udp(), free_udp());
    let log = dir.path().join("live.jsonl");
    let text = std::fs::read_to_string(virt_dir.join("robot.toml"))
        .unwrap()
        .replace("listen = \"udp://127.0.0.1:9\"", &format!("listen = \"udp://127.0.0.1:{obu_in}\""));
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(&cfg_path, format!("{text}[mqtt]\nurl = \"{}\"\nstate_every_s = 0.5\n[merge]\nlisten = \"udp://127.0.0.1:{merge}\"\n[log]\npath = \"{}\"\n", broker.url(), log.display())).unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let live = rt.spawn(moderator::runner::run(cfg, stop_rx));
    // An observer of what the moderator publishes.
    let observer = rt.block_on(async {
        let c = v2x::mqtt::MqttConfig { url: Some(broker.url()), ..Default::default() };
        let o = c.options("observer", None, |p: &str| p.into()).unwrap();
        v2x::mqtt::spawn(
            o,
            16,
            None,
            vec![("its/v1/moderator/#".into(), v2x::broker::Qos::AtLeastOnce)],
            std::sync::Arc::new(Default::default()),
        )
    });
    std::thread::sleep(Duration::from_millis(1500));

    let rt_dir = dir.path().join("realtime");
    std::fs::create_dir_all(&rt_dir).unwrap();
    let opts = simulation::simulate::SimOptions {
        realtime: true,
        mqtt: Some(broker.url()),
        merge_to: Some(format!("127.0.0.1:{merge}").parse().unwrap()),
        ..Default::default()
    };
    let played = simulation::simulate::run_with(&scenario, &rt_dir, &opts).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let _ = stop_tx.send(true);
    let stats = rt.block_on(live).unwrap().unwrap();

    let lines = moderator::log::read_log(&log).unwrap();
    let rx: Vec<&RxEvent> = lines.iter().flat_map(|l| l.rx.iter()).collect();
    assert!(rx.len() > 100, "only {} messages reached the live moderator", rx.len());
    assert!(rx.iter().all(|e| via(e) == Via::Mqtt), "something came by the OBU");
    assert_eq!(stats.mqtt_rejected.load(Ordering::Relaxed), 0);
    let report = simulation::kpi::from_lines(&lines, Some(scenario.car.station_id), Some(played.epoch_unix_ms));
    let (live_stops, sim_stops) = (&report.timeline.stop_intervals, &played.stop_intervals);
    // The robot simulated in the same real-time run decides as the seed run in virtual time.
    assert_eq!(sim_stops.len(), 1);
    for i in 0..2 {
        assert!(
            (sim_stops[0][i] - reference.stop_intervals[0][i]).abs() < 1e-6,
            "{sim_stops:?} vs {:?}",
            reference.stop_intervals
        );
    }
    // The live moderator, fed over MQTT only, decides the same, within a cycle (100 ms) plus
    // the broker's delivery time.
    eprintln!(
        "STOP intervals: live over MQTT {live_stops:?}, simulated {sim_stops:?}, seed run {:?}; ZoD {:?}",
        reference.stop_intervals, played.zod_intervals
    );
    assert_eq!(live_stops.len(), 1, "live STOP intervals {live_stops:?}, simulated {sim_stops:?}");
    for i in 0..2 {
        assert!(
            (live_stops[0][i] - sim_stops[0][i]).abs() <= 0.3,
            "live STOP {live_stops:?} vs simulated {sim_stops:?}"
        );
    }
    let (enter, leave) = (played.zod_intervals[0][0], played.zod_intervals[0][1]);
    assert!(
        live_stops[0][0] <= enter && live_stops[0][1] >= leave,
        "live STOP {live_stops:?} must cover the ZoD crossing {enter}..{leave}"
    );

    // The state (retained) and the STOP/PASS gestures reached the observer.
    let mut observer = observer;
    let got = rt.block_on(async {
        let mut got = Vec::new();
        while let Ok(Some((topic, payload))) = tokio::time::timeout(Duration::from_millis(300), observer.recv()).await {
            got.push((topic, String::from_utf8_lossy(&payload).to_string()));
        }
        got
    });
    assert!(
        got.iter().any(|(t, p)| t == "its/v1/moderator/4242/gesture" && p.contains("\"STOP\"")),
        "no STOP gesture on the broker: {:?}",
        got.iter().map(|g| &g.0).collect::<Vec<_>>()
    );
    assert!(got.iter().any(|(t, _)| t == "its/v1/moderator/4242/state"));
}

#[test]
fn a_cpm_heard_by_the_obu_and_the_broker_is_used_once() {
    use v2x::cpm::{self, Cpm, CpmEncoding};
    use v2x::framing::{frame_into, Framing, GnSource, MessageKind};
    use v2x::{GeoPosition, TimestampIts};
    let dir = tempfile::tempdir().unwrap();
    let broker = broker::Broker::plain(dir.path());
    let (obu_in, obu_out) = (free_udp(), free_udp());
    let log = dir.path().join("live.jsonl");
    let cfg_path = dir.path().join("robot.toml");
    std::fs::write(
        &cfg_path,
        format!(
            "station_id = 4242\n[obu]\nlisten = \"udp://127.0.0.1:{obu_in}\"\nsend = \"udp://127.0.0.1:{obu_out}\"\n\
             [map]\nrobot = [52.2670, 10.5210]\nroad = [[52.26707, 10.51880], [52.26707, 10.52390]]\n\
             [mqtt]\nurl = \"{}\"\n[log]\npath = \"{}\"\n",
            broker.url(),
            log.display()
        ),
    )
    .unwrap();
    let cfg = moderator::config::RobotConfig::load(&cfg_path).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let live = rt.spawn(moderator::runner::run(cfg, stop_rx));
    let pole = GeoPosition::new(52.2671, 10.5210);
    let publisher = rt.block_on(async {
        let c = v2x::mqtt::MqttConfig { url: Some(broker.url()), ..Default::default() };
        v2x::mqtt::spawn(
            c.options("pole", None, |p: &str| p.into()).unwrap(),
            16,
            None,
            Vec::new(),
            std::sync::Arc::new(Default::default()),
        )
    });
    std::thread::sleep(Duration::from_millis(1500));
    let topic = v2x::mqtt::MqttConfig::default().topics().message(MessageKind::Cpm, pole.lat_deg, pole.lon_deg, 1001);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let src = GnSource::new(1001, 15, pole);
    for i in 0..5u64 {
        let c = Cpm {
            station_id: 1001,
            reference_time: TimestampIts(TimestampIts::from_system_time(std::time::SystemTime::now()).0 + i),
            reference_position: pole,
            sensors: vec![],
            objects: vec![],
            total_objects: 0,
            segment: None,
            originating_rsu: false,
        };
        let bytes = cpm::encode_cpm(&c, CpmEncoding::Conformant).unwrap();
        let mut framed = Vec::new();
        frame_into(&mut framed, Framing::BtpB, MessageKind::Cpm, &bytes, &src, TimestampIts(0)).unwrap();
        // Radio first for even i, broker first for odd i.
        if i % 2 == 0 {
            tx.send_to(&framed, ("127.0.0.1", obu_in)).unwrap();
            publisher.publish(&topic, &bytes, v2x::broker::Qos::AtMostOnce, false);
        } else {
            publisher.publish(&topic, &bytes, v2x::broker::Qos::AtMostOnce, false);
            std::thread::sleep(Duration::from_millis(30));
            tx.send_to(&framed, ("127.0.0.1", obu_in)).unwrap();
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_millis(300));
    let _ = stop_tx.send(true);
    let stats = rt.block_on(live).unwrap().unwrap();
    let lines = moderator::log::read_log(&log).unwrap();
    let cpms: Vec<&RxEvent> =
        lines.iter().flat_map(|l| l.rx.iter()).filter(|e| matches!(e, RxEvent::Cpm { .. })).collect();
    assert_eq!(cpms.len(), 5, "each CPM once: {cpms:?}");
    let dups = stats.duplicates_obu.load(Ordering::Relaxed) + stats.duplicates_mqtt.load(Ordering::Relaxed);
    assert_eq!(dups, 5, "the second copy of each is dropped");
    assert!(
        cpms.iter().any(|e| via(e) == Via::Mqtt) && stats.duplicates_obu.load(Ordering::Relaxed) >= 2,
        "the broker won the odd ones: {cpms:?}"
    );
}
