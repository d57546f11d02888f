//! Fleet benchmark: N simulated poles publish CPMs at 5 Hz (and a DENM a second at QoS 1)
//! through one broker to M subscribers that take the city by tiles. Run by
//! `bash bench/fleet/run.sh` (which starts the broker); see bench/README.md.
//!
//! Each pole has its own MQTT connection and topic (its quadkey tile at zoom 16, its station
//! id) and replays the object tracks `polecam run` recorded from the demo footage
//! (bench/fleet/tracks.jsonl), each cycle encoded with the real encoder (v2x::cpm, rasn UPER)
//! at a reference time of "now". Subscribers decode every message with the real decoder; the
//! latency is decode time − reference time (both truncated to whole ms by TimestampIts, so
//! ±1 ms), i.e. encode + client buffer + broker + delivery + decode.

use std::collections::{BTreeMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use v2x::broker::{BrokerStats, Qos};
use v2x::cpm::{self, Cpm, CpmEncoding, ObjectClassKind, PerceivedObjectReport, SensorDescription};
use v2x::denm::{self, ActionId, Denm, DenmVersion};
use v2x::framing::MessageKind;
use v2x::message::V2xMessage;
use v2x::mqtt::MqttConfig;
use v2x::{GeoPosition, TimestampIts};

#[derive(serde::Deserialize)]
struct TrackRow {
    t_ms: u64,
    sensor: u8,
    id: u16,
    class_id: u32,
    conf: f64,
    x: f64,
    y: f64,
    v: Option<f64>,
    heading_deg: f64,
    pos_conf: f64,
    length: f64,
    width: f64,
}

/// The recorded tracks as 5 Hz snapshots: the latest state of each track in each 200 ms.
/// One line of a plot: its name, its points and its colour.
type Series<'a> = (&'a str, Vec<(f64, f64)>, plotters::style::RGBColor);

fn snapshots(text: &str) -> Vec<Vec<PerceivedObjectReport>> {
    let rows: Vec<TrackRow> =
        text.lines().filter(|l| !l.trim().is_empty()).map(|l| serde_json::from_str(l).expect("tracks.jsonl")).collect();
    let mut by_cycle: BTreeMap<u64, BTreeMap<(u8, u16), &TrackRow>> = BTreeMap::new();
    for r in &rows {
        by_cycle.entry(r.t_ms / 200).or_default().insert((r.sensor, r.id), r);
    }
    // The demo's objects are COCO-labelled (the shared model).
    let coco = polecam::detect::Labels::coco();
    by_cycle
        .values()
        .map(|objs| {
            objs.values()
                .filter_map(|r| {
                    let (de, dn) = (r.heading_deg.to_radians().sin(), r.heading_deg.to_radians().cos());
                    Some(PerceivedObjectReport {
                        object_id: r.id,
                        measurement_delta_ms: -((r.t_ms % 200) as i32),
                        x_m: r.x,
                        y_m: r.y,
                        position_confidence_m: r.pos_conf,
                        velocity_mps: r.v.map(|v| (v * de, v * dn)),
                        velocity_confidence_mps: 0.8,
                        velocity_direction_confidence_deg: 5.0,
                        age_ms: 500,
                        class: ObjectClassKind::of(coco.road_class(r.class_id)?),
                        class_confidence_pct: (r.conf * 100.0).round().clamp(1.0, 100.0) as u8,
                        sensor_ids: vec![r.sensor],
                        dimensions: Some(cpm::ObjectDimensions {
                            length_m: r.length,
                            width_m: r.width,
                            length_confidence_m: 0.5,
                            width_confidence_m: 0.2,
                        }),
                        heading_deg: None,
                    })
                })
                .collect()
        })
        .collect()
}

fn cpu_ticks(pid: &str) -> f64 {
    // /proc/PID/stat fields 14 and 15: utime, stime in clock ticks (100 Hz on Linux).
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = s.rsplit_once(')').map_or("", |x| x.1);
    let f: Vec<&str> = after.split_whitespace().collect();
    let t = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    t(11) + t(12)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[(((v.len() - 1) as f64) * p / 100.0).round() as usize]
}

struct Args {
    /// One broker, or the nodes of a cluster (`--port A,B,C`): pole k connects to node k mod n
    /// (the others as its failover list), subscriber s to node s + 1 mod n, so that most
    /// messages cross a cluster route.
    ports: Vec<u16>,
    /// The broker processes whose CPU is measured (one per node).
    broker_pids: Vec<String>,
    broker: String,
    /// Subscribers with a persistent session, as the moderator opens one.
    persistent_subscribers: bool,
    /// The node-failure run: SIGKILL the first node this long into the measured window.
    kill_node_at_s: Option<f64>,
    poles: Vec<usize>,
    subscribers: usize,
    seconds: f64,
    out: String,
    plot: String,
}

fn args() -> Args {
    let mut a = Args {
        ports: vec![1883],
        broker_pids: Vec::new(),
        broker: "mosquitto".into(),
        persistent_subscribers: false,
        kill_node_at_s: None,
        poles: vec![10, 100, 1000],
        subscribers: 10,
        seconds: 10.0,
        out: "bench/fleet/results.json".into(),
        plot: "bench/fleet.png".into(),
    };
    let v: Vec<String> = std::env::args().skip(1).filter(|s| s != "--bench").collect();
    let mut i = 0;
    while i + 1 < v.len() {
        let val = v[i + 1].clone();
        match v[i].as_str() {
            "--port" => a.ports = val.split(',').map(|x| x.parse().expect("--port N[,N…]")).collect(),
            "--broker-pid" => a.broker_pids = val.split(',').map(str::to_string).collect(),
            "--broker" => a.broker = val,
            "--persistent-subscribers" => a.persistent_subscribers = val == "true",
            "--kill-node-at-s" => a.kill_node_at_s = Some(val.parse().expect("--kill-node-at-s SECONDS")),
            "--poles" => a.poles = val.split(',').map(|x| x.parse().expect("--poles N,N,…")).collect(),
            "--subscribers" => a.subscribers = val.parse().expect("--subscribers"),
            "--seconds" => a.seconds = val.parse().expect("--seconds"),
            "--out" => a.out = val,
            "--plot" => a.plot = val,
            other => panic!("unknown argument {other}"),
        }
        i += 2;
    }
    a
}

/// What the subscribers saw.
#[derive(Default)]
struct Seen {
    cpm_latency_ms: Vec<f64>,
    denm_latency_ms: Vec<f64>,
    denms: HashSet<(u32, u16)>,
    decode_errors: u64,
    /// (pole, unix ms) of every CPM received in the window, for the node-failure run.
    cpm_rx: Vec<(u32, f64)>,
}

fn main() {
    let a = args();
    // The killed node stays dead: a second pole count would run on a cluster of two.
    assert!(
        a.kill_node_at_s.is_none() || a.poles.len() == 1,
        "--kill-node-at-s takes one --poles count per run (the killed node does not come back)"
    );
    let tracks = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/bench/fleet/tracks.jsonl"))
        .expect("bench/fleet/tracks.jsonl");
    let snaps = Arc::new(snapshots(&tracks));
    let mut results = Vec::new();
    for &n in &a.poles {
        let r = run_fleet(&a, n, snaps.clone());
        eprintln!("{}", serde_json::to_string(&r).unwrap());
        results.push(r);
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&results).unwrap()).expect("write results");
    plot(&results, &a.plot);
    println!("{}", serde_json::to_string(&results).unwrap());
}

fn run_fleet(a: &Args, n: usize, snaps: Arc<Vec<Vec<PerceivedObjectReport>>>) -> serde_json::Value {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    // The node list as unit k sees it: its own node first, the next one as its failover (a
    // clean-session unit holds a connection to each listed node: a hot standby).
    let cfg_for = |k: usize| {
        let n = a.ports.len();
        let url =
            (0..n.min(2)).map(|j| format!("mqtt://127.0.0.1:{}", a.ports[(k + j) % n])).collect::<Vec<_>>().join(",");
        MqttConfig { url: Some(url), buffer_messages: 64, ..Default::default() }
    };
    let cfg = cfg_for(0);
    let topics = cfg.topics();
    // Poles spread over a 10 km × 10 km city (deterministic positions).
    let centre = v2x::geo::LocalFrame::new(52.2600, 10.5200);
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let poles: Vec<(u32, f64, f64)> = (0..n)
        .map(|i| {
            let (lat, lon) = centre.to_wgs84((rnd() - 0.5) * 10_000.0, (rnd() - 0.5) * 10_000.0);
            (100_000 + i as u32, lat, lon)
        })
        .collect();
    // Subscribers take the city by zoom-14 tiles (≈ 1.5 km), dealt round-robin: each
    // message reaches exactly one subscriber.
    let mut regions: Vec<String> = poles
        .iter()
        .map(|p| v2x::tile::quadkey(p.1, p.2, 14))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    regions.sort();
    let m = a.subscribers.min(regions.len()).max(1);
    let seen = Arc::new(Mutex::new(Seen::default()));
    let measuring = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let delivered = Arc::new(AtomicU64::new(0));
    let mut subs = Vec::new();
    let mut sub_stats = Vec::new();
    // Each subscriber's filter count: one SUBACK each (complete sibling tiles merge into one).
    let mut filters: Vec<u64> = Vec::new();
    for s in 0..m {
        let mine: Vec<String> =
            regions.iter().enumerate().filter(|(i, _)| i % m == s).map(|(_, q)| q.clone()).collect();
        let mut subscriptions: Vec<(String, Qos)> =
            topics.area_filters(&[MessageKind::Cpm], &mine).into_iter().map(|f| (f, Qos::AtMostOnce)).collect();
        subscriptions
            .extend(topics.area_filters(&[MessageKind::Denm], &mine).into_iter().map(|f| (f, Qos::AtLeastOnce)));
        let mut opts = cfg_for(s + 1).options(&format!("fleet-sub-{s}"), None, |p: &str| p.into()).unwrap();
        if a.persistent_subscribers {
            opts = opts.persistent();
        }
        let _g = rt.enter();
        let stats = Arc::new(BrokerStats::default());
        sub_stats.push(stats.clone());
        filters.push(subscriptions.len() as u64);
        let mut link = v2x::mqtt::spawn(opts, 64, None, subscriptions, stats);
        let (seen, measuring, delivered, topics) = (seen.clone(), measuring.clone(), delivered.clone(), topics.clone());
        subs.push(rt.spawn(async move {
            while let Some((topic, payload)) = link.recv().await {
                let Some((kind, _)) = topics.parse(&topic) else { continue };
                let decoded = v2x::message::decode_message(kind, &payload);
                let now_ms = v2x::units::unix_ms(SystemTime::now()) as f64;
                let mut s = seen.lock().unwrap();
                match decoded {
                    Ok(V2xMessage::Cpm { cpm, .. }) => {
                        if measuring.load(Ordering::Relaxed) {
                            s.cpm_latency_ms.push(now_ms - cpm.reference_time.to_unix_ms() as f64);
                            s.cpm_rx.push((cpm.station_id, now_ms));
                            delivered.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Ok(V2xMessage::Denm { denm }) => {
                        s.denms.insert((denm.station_id, denm.action_id.sequence_number));
                        if measuring.load(Ordering::Relaxed) {
                            s.denm_latency_ms.push(now_ms - denm.reference_time.to_unix_ms() as f64);
                            delivered.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    _ => s.decode_errors += 1,
                }
            }
            link
        }));
    }
    // Poles: one connection each.
    let links: Vec<v2x::broker::BrokerLink> = poles
        .iter()
        .enumerate()
        .map(|(k, (id, _, _))| {
            let _g = rt.enter();
            v2x::mqtt::spawn(
                cfg_for(k).options(&format!("pole-{id}"), None, |p: &str| p.into()).unwrap(),
                64,
                None,
                Vec::new(),
                Arc::new(BrokerStats::default()),
            )
        })
        .collect();
    let connect_deadline = Instant::now() + Duration::from_secs(60);
    // Every subscription stands (its SUBACK is back) before any pole publishes: a message
    // published earlier is not the subscription's (MQTT 3.1.1 §3.8.4), and a NATS node answers
    // a QoS 1 SUBSCRIBE only once it has made the JetStream consumer (seconds under load here).
    let t_sub = Instant::now();
    while sub_stats.iter().zip(&filters).any(|(st, &f)| st.subscribed.load(Ordering::Relaxed) < f)
        && Instant::now() < connect_deadline
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let subscribe_s = t_sub.elapsed().as_secs_f64();
    while links.iter().any(|l| !l.stats().is_connected()) && Instant::now() < connect_deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let connected = links.iter().filter(|l| l.stats().is_connected()).count();
    std::thread::sleep(Duration::from_millis(500));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let denms_sent = Arc::new(Mutex::new(HashSet::<(u32, u16)>::new()));
    let cpms_published = Arc::new(AtomicU64::new(0));
    let mut tasks = Vec::new();
    for (k, ((id, lat, lon), link)) in poles.iter().cloned().zip(links.iter()).enumerate() {
        let handle = link.handle();
        let (snaps, stop, denms_sent, cpms_published) =
            (snaps.clone(), stop.clone(), denms_sent.clone(), cpms_published.clone());
        let cpm_topic = topics.message(MessageKind::Cpm, lat, lon, id);
        let denm_topic = topics.message(MessageKind::Denm, lat, lon, id);
        tasks.push(rt.spawn(async move {
            // Phases spread over the period, as independent poles would be.
            tokio::time::sleep(Duration::from_micros((k as u64 * 200_000 / n as u64) % 200_000)).await;
            let mut ticker = tokio::time::interval(Duration::from_millis(200));
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let position = GeoPosition::new(lat, lon);
            let sensors = vec![
                SensorDescription {
                    sensor_id: 1,
                    sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                    range_m: 120.0,
                    opening_start_deg: 320.0,
                    opening_end_deg: 40.0,
                    confidence_pct: 90,
                },
                SensorDescription {
                    sensor_id: 2,
                    sensor_type: cpm::SENSOR_TYPE_MONOVIDEO,
                    range_m: 120.0,
                    opening_start_deg: 140.0,
                    opening_end_deg: 220.0,
                    confidence_pct: 90,
                },
            ];
            let mut cycle = k;
            let mut seq = 0u16;
            while !stop.load(Ordering::Relaxed) {
                ticker.tick().await;
                let now = TimestampIts::from_system_time(SystemTime::now());
                let objects = snaps[cycle % snaps.len()].clone();
                let total = objects.len() as u8;
                let c = Cpm {
                    station_id: id,
                    reference_time: now,
                    reference_position: position,
                    sensors: sensors.clone(),
                    objects,
                    total_objects: total,
                    segment: None,
                    originating_rsu: true,
                };
                if let Ok(bytes) = cpm::encode_cpm(&c, CpmEncoding::Conformant) {
                    handle.publish(&cpm_topic, &bytes, Qos::AtMostOnce, false);
                    cpms_published.fetch_add(1, Ordering::Relaxed);
                }
                if cycle % 5 == 0 {
                    seq = seq.wrapping_add(1);
                    let d = Denm {
                        version: DenmVersion::V1,
                        station_id: id,
                        action_id: ActionId { originating_station_id: id, sequence_number: seq },
                        detection_time: now,
                        reference_time: now,
                        termination: None,
                        event_position: position,
                        validity_duration_s: denm::DEFAULT_VALIDITY_S,
                        transmission_interval_ms: Some(1000),
                        station_type: v2x::cam::station_type::ROAD_SIDE_UNIT,
                        cause: Some((99, 0)),
                        information_quality: 3,
                    };
                    if let Ok(bytes) = denm::encode_denm(&d) {
                        denms_sent.lock().unwrap().insert((id, seq));
                        handle.publish(&denm_topic, &bytes, Qos::AtLeastOnce, false);
                    }
                }
                cycle += 1;
            }
        }));
    }
    // Warm-up, then the measured window.
    std::thread::sleep(Duration::from_secs(2));
    let me = std::process::id().to_string();
    let node_ticks = || a.broker_pids.iter().map(|p| cpu_ticks(p)).collect::<Vec<f64>>();
    let (cpu0, nodes0, t0) = (cpu_ticks(&me), node_ticks(), Instant::now());
    let pub0 = cpms_published.load(Ordering::Relaxed);
    measuring.store(true, Ordering::Relaxed);
    let mut killed_ms = None;
    match a.kill_node_at_s.filter(|&k| k < a.seconds) {
        Some(k) => {
            std::thread::sleep(Duration::from_secs_f64(k));
            let pid = a.broker_pids.first().expect("--kill-node-at-s needs --broker-pid");
            let _ = std::process::Command::new("kill").args(["-KILL", pid]).status();
            killed_ms = Some(v2x::units::unix_ms(SystemTime::now()) as f64);
            eprintln!("killed node 0 (pid {pid}) {k} s into the window");
            std::thread::sleep(Duration::from_secs_f64(a.seconds - k));
        }
        None => std::thread::sleep(Duration::from_secs_f64(a.seconds)),
    }
    measuring.store(false, Ordering::Relaxed);
    let window_s = t0.elapsed().as_secs_f64();
    let (cpu1, nodes1) = (cpu_ticks(&me), node_ticks());
    let published_in_window = cpms_published.load(Ordering::Relaxed) - pub0;
    stop.store(true, Ordering::Relaxed);
    for t in tasks {
        let _ = rt.block_on(t);
    }
    // Let QoS 1 finish: every DENM sent must arrive.
    let sent: HashSet<(u32, u16)> = denms_sent.lock().unwrap().clone();
    let drain_deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < drain_deadline && !sent.iter().all(|d| seen.lock().unwrap().denms.contains(d)) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let dropped: u64 = links.iter().map(|l| l.stats().dropped.load(Ordering::Relaxed)).sum();
    // PUBACKs the poles got: the broker took responsibility for that many QoS 1 DENMs.
    let acknowledged: u64 = links.iter().map(|l| l.stats().acknowledged.load(Ordering::Relaxed)).sum();
    let pole_errors: u64 = links.iter().map(|l| l.stats().connection_errors.load(Ordering::Relaxed)).sum();
    rt.block_on(async {
        for l in links {
            l.close(None, Duration::from_millis(200)).await;
        }
    });
    for s in subs {
        s.abort();
    }
    let mut s = seen.lock().unwrap();
    let lost = sent.iter().filter(|d| !s.denms.contains(d)).count();
    // Each pole's DENMs are numbered from 1 once a second: the first two fall in the 2 s
    // warm-up, while a cluster may still be propagating the subscriptions' interest.
    let lost_after_warmup = sent.iter().filter(|d| d.1 > 2 && !s.denms.contains(d)).count();
    let msgs = delivered.load(Ordering::Relaxed) as f64 / window_s;
    let client_cpu = (cpu1 - cpu0) / window_s; // percent of one core (ticks at 100 Hz)
    let node_cpu: Vec<f64> = nodes0.iter().zip(&nodes1).map(|(a, b)| (b - a) / window_s).collect();
    let broker_cpu: f64 = node_cpu.iter().sum();
    let (p50, p99, max) = (
        percentile(&mut s.cpm_latency_ms, 50.0),
        percentile(&mut s.cpm_latency_ms, 99.0),
        percentile(&mut s.cpm_latency_ms, 100.0),
    );
    let denm_p99 = percentile(&mut s.denm_latency_ms, 99.0);
    let node_failure = killed_ms
        .map(|kill| node_failure(&s.cpm_rx, &poles, a.ports.len(), kill, a.seconds - a.kill_node_at_s.unwrap_or(0.0)));
    serde_json::json!({
        "broker": a.broker, "nodes": a.ports.len(), "persistent_subscribers": a.persistent_subscribers,
        "poles": n, "connected": connected, "subscribers": m,
        "window_s": (window_s * 100.0).round() / 100.0,
        "cpms_published_per_s": (published_in_window as f64 / window_s).round(),
        "messages_delivered_per_s": msgs.round(),
        "cpm_latency_p50_ms": p50, "cpm_latency_p99_ms": p99, "cpm_latency_max_ms": max,
        "denm_latency_p99_ms": denm_p99,
        "denms_sent": sent.len(), "denms_lost": lost, "denms_lost_after_warmup": lost_after_warmup, "denms_acknowledged_by_broker": acknowledged,
        "client_buffer_drops": dropped,
        "subscriptions_standing_s": (subscribe_s * 100.0).round() / 100.0,
        "node_failure": node_failure,
        // Messages the subscribers' links took but their consumer queue could not hold.
        "subscriber_queue_drops": sub_stats.iter().map(|s| s.received_dropped.load(Ordering::Relaxed)).sum::<u64>(),
        "decode_errors": s.decode_errors,
        // Connects beyond the first, and lost or refused connections: a subscriber that the
        // broker dropped and that came back (a clean session comes back without its queue).
        "subscriber_reconnects": sub_stats.iter().map(|s| s.connects.load(Ordering::Relaxed).saturating_sub(if a.persistent_subscribers { 1 } else { a.ports.len().min(2) as u64 })).sum::<u64>(),
        "subscriptions_refused": sub_stats.iter().map(|s| s.subscriptions_refused.load(Ordering::Relaxed)).sum::<u64>(),
        "subscriber_connection_errors": sub_stats.iter().map(|s| s.connection_errors.load(Ordering::Relaxed)).sum::<u64>(),
        "pole_connection_errors": pole_errors,
        "broker_cpu_pct_of_core": (broker_cpu * 10.0).round() / 10.0,
        "broker_cpu_pct_of_core_per_node": node_cpu.iter().map(|c| (c * 10.0).round() / 10.0).collect::<Vec<_>>(),
        "client_cpu_pct_of_core": (client_cpu * 10.0).round() / 10.0,
        "broker_cpu_ms_per_1000_msgs": if msgs > 0.0 { (broker_cpu * 10.0 / msgs * 1000.0 * 100.0).round() / 100.0 } else { f64::NAN },
        "client_cpu_ms_per_1000_msgs": if msgs > 0.0 { (client_cpu * 10.0 / msgs * 1000.0 * 100.0).round() / 100.0 } else { f64::NAN },
    })
}

/// The node-failure run: for the poles whose own node was killed and for the others, the time
/// from the kill to each pole's first CPM received after it, and the share of the CPMs they
/// published after the kill (5 Hz) that reached a subscriber.
fn node_failure(
    rx: &[(u32, f64)],
    poles: &[(u32, f64, f64)],
    nodes: usize,
    kill_ms: f64,
    after_s: f64,
) -> serde_json::Value {
    let mut first: std::collections::HashMap<u32, f64> = std::collections::HashMap::new();
    let mut count: std::collections::HashMap<u32, u64> = std::collections::HashMap::new();
    for &(id, t) in rx.iter().filter(|r| r.1 > kill_ms) {
        let f = first.entry(id).or_insert(t);
        *f = f.min(t);
        *count.entry(id).or_default() += 1;
    }
    let group = |on_killed: bool| {
        let ids: Vec<u32> =
            poles.iter().enumerate().filter(|(k, _)| (k % nodes == 0) == on_killed).map(|(_, p)| p.0).collect();
        let mut recovery: Vec<f64> =
            ids.iter().filter_map(|id| first.get(id)).map(|t| (t - kill_ms) / 1000.0).collect();
        let never = ids.len() - recovery.len();
        let delivered: u64 = ids.iter().filter_map(|id| count.get(id)).sum();
        let expected = ids.len() as f64 * after_s * 5.0;
        serde_json::json!({
            "poles": ids.len(), "never_recovered": never,
            "first_cpm_after_kill_s_p50": (percentile(&mut recovery, 50.0) * 100.0).round() / 100.0,
            "first_cpm_after_kill_s_max": (percentile(&mut recovery, 100.0) * 100.0).round() / 100.0,
            "cpm_delivery_after_kill": if expected > 0.0 { (delivered as f64 / expected * 1000.0).round() / 1000.0 } else { f64::NAN },
        })
    };
    serde_json::json!({ "killed_node": 0, "after_kill_s": after_s, "poles_on_killed_node": group(true), "other_poles": group(false) })
}

fn plot(results: &[serde_json::Value], path: &str) {
    use plotters::prelude::*;
    let pts = |k: &str| -> Vec<(f64, f64)> {
        results.iter().filter_map(|r| Some((r["poles"].as_f64()?, r[k].as_f64()?))).collect()
    };
    let root = BitMapBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE).unwrap();
    let (l, r) = root.split_horizontally(500);
    let xmax = results.iter().filter_map(|r| r["poles"].as_f64()).fold(10.0, f64::max) * 1.5;
    let draw = |area: &DrawingArea<BitMapBackend, plotters::coord::Shift>, title: &str, y: &str, series: &[Series]| {
        let ymax = series.iter().flat_map(|s| s.1.iter().map(|p| p.1)).fold(1.0, f64::max) * 1.2;
        let mut c = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d((5.0..xmax).log_scale(), 0.0..ymax)
            .unwrap();
        c.configure_mesh().x_desc("poles (5 Hz CPM each)").y_desc(y).draw().unwrap();
        for (name, p, col) in series {
            let col = *col;
            c.draw_series(LineSeries::new(p.clone(), col.stroke_width(2)))
                .unwrap()
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 15, y)], col));
            c.draw_series(p.iter().map(|&q| Circle::new(q, 4, col.filled()))).unwrap();
        }
        c.configure_series_labels()
            .background_style(WHITE)
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .unwrap();
    };
    draw(
        &l,
        "publish -> subscriber decode latency",
        "ms",
        &[("p50", pts("cpm_latency_p50_ms"), BLUE), ("p99", pts("cpm_latency_p99_ms"), RED)],
    );
    let broker = results.first().and_then(|r| r["broker"].as_str()).unwrap_or("broker").to_string();
    draw(
        &r,
        "CPU (% of one core)",
        "%",
        &[
            (broker.as_str(), pts("broker_cpu_pct_of_core"), RED),
            ("poles + subscribers", pts("client_cpu_pct_of_core"), BLUE),
        ],
    );
    root.present().unwrap();
}
