//! The city backend on a real three-node NATS cluster (MQTT listener on every node, JetStream
//! sessions): `polecam run --mqtt mqtt://A,mqtt://B` publishes CPMs via node A, an independent
//! subscriber (paho-mqtt + asn1tools) reads them on node C; node A is killed (SIGKILL) and the
//! pole republishes via node B within 5 s. QoS 1 DENMs published across the kill through the
//! product's own link (v2x::mqtt, failing over A → B) reach the robot's link on node C — a
//! persistent session, as `moderator run` opens it — none lost, including the ones published
//! while the robot was disconnected.

#[path = "mqtt/broker.rs"]
mod broker;
mod common;
#[path = "cluster/nats.rs"]
mod nats;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use v2x::broker::{BrokerLink, Qos};
use v2x::mqtt::MqttConfig;

/// How long a failover may take (the bound). The pole holds its connection to B from
/// the start (a hot standby, see `v2x::mqtt::spawn`): it never waits for a CONNECT, which NATS
/// 2.9 takes on no node while JetStream re-elects the session streams the killed node led
/// (4-9 s per round; the sequential failover this replaced measured 0.6-17.9 s over eleven
/// runs). Without the failover there would be no CPM at all after the kill: A never comes
/// back in this test.
const FAILOVER_BOUND_S: f64 = 5.0;

fn link_config(urls: &str, client_id: &str) -> MqttConfig {
    toml::from_str(&format!("url = \"{urls}\"\nclient_id = \"{client_id}\"\n")).unwrap()
}

async fn until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !ok() {
        assert!(Instant::now() < deadline, "{what}: not within {timeout:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Takes whatever the robot's link has received into `got`, for `d`.
async fn drain(robot: &mut BrokerLink, got: &mut BTreeSet<String>, d: Duration) {
    let deadline = tokio::time::Instant::now() + d;
    while let Ok(Some((_, payload))) = tokio::time::timeout_at(deadline, robot.recv()).await {
        got.insert(String::from_utf8_lossy(&payload).into_owned());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pole_fails_over_to_another_node_and_no_qos1_denm_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let mut cluster = tokio::task::block_in_place(|| nats::Cluster::start(dir.path()));
    // The pole's node A and its failover B are the two that do not lead JetStream's meta
    // group; the robot sits on the leader C. NATS keeps every MQTT session in JetStream
    // streams with Raft groups of their own: when A led one of them, no node takes a CONNECT
    // until the group has elected again (NATS 2.9: 4-9 s); the pole's standby connection to B
    // was made before and carries its CPMs on at once.
    let leader = tokio::task::block_in_place(|| cluster.meta_leader(Duration::from_secs(20)));
    let others: Vec<usize> = (0..3).filter(|&i| i != leader).collect();
    let (ia, ib, ic) = (others[0], others[1], leader);
    let (a, b, c) = (cluster.url(ia), cluster.url(ib), cluster.url(ic));

    // The robot's link on node C: persistent session, DENM topic at QoS 1.
    let topic = "its/v1/test/denm";
    let robot_cfg = link_config(&c, "moderator-cluster-test");
    let spawn_robot = || {
        v2x::mqtt::spawn(
            robot_cfg.options("x", None, |p: &str| std::path::PathBuf::from(p)).unwrap().persistent(),
            64,
            None,
            vec![(topic.to_string(), Qos::AtLeastOnce)],
            Default::default(),
        )
    };
    let mut robot = spawn_robot();
    // A subscription applies from its SUBACK on (MQTT 3.1.1 §3.8.4); NATS sends it once the
    // session's JetStream consumer stands (seconds on a loaded machine). A DENM published
    // before that is not the subscription's: the fleet bench counted such DENMs as "lost"
    // until it waited for the SUBACKs (deploy/FLEET.md).
    until("the robot subscribed on node C", Duration::from_secs(30), || {
        robot.stats().subscribed.load(std::sync::atomic::Ordering::Relaxed) >= 1
    })
    .await;

    // The independent subscriber on node C, and the pole on A (B as the failover).
    let rx = dir.path().join("rx.jsonl");
    let sub = tokio::task::block_in_place(|| {
        broker::Subscriber::start(
            &common::repo(),
            &common::assets().join("asn1"),
            cluster.nodes[ic].mqtt_port,
            &["its/v1/#"],
            90.0,
            rx,
            &[],
        )
    });
    let cfg = dir.path().join("pole.toml");
    std::fs::write(&cfg, format!("{}\n[mqtt]\nkeep_alive_s = 5\n", common::demo_config_text())).unwrap();
    let pole = common::polecam()
        .args(["run", "--frames", "900", "--mqtt", &format!("{a},{b}"), "--config"])
        .arg(&cfg)
        .env("RUST_LOG", "warn,v2x::mqtt=info")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();

    // DENMs at QoS 1 through the product's link, listing A then B, every 200 ms. A DENM
    // originator keeps a session too: a QoS 1 message not yet acknowledged when its node died is
    // sent again on the node it reaches (MQTT 3.1.1 §4.4 — the MQTT client drops it on a new session).
    let publisher = v2x::mqtt::spawn(
        link_config(&format!("{a},{b}"), "rsu-denm-test")
            .options("x", None, |p: &str| std::path::PathBuf::from(p))
            .unwrap()
            .persistent(),
        256,
        None,
        Vec::new(),
        Default::default(),
    );
    let mut sent = BTreeSet::new();
    let mut got = BTreeSet::new();
    let mut n = 0;
    let mut publish = |sent: &mut BTreeSet<String>| {
        let p = format!("denm-{n:03}");
        publisher.publish(topic, p.as_bytes(), Qos::AtLeastOnce, false);
        sent.insert(p);
        n += 1;
    };
    let cpms = |sub: &broker::Subscriber| sub.lines().into_iter().filter(|l| l["kind"] == "cpm").collect::<Vec<_>>();
    until("CPMs from the pole via node A on node C", Duration::from_secs(30), || cpms(&sub).len() >= 5).await;
    for _ in 0..10 {
        publish(&mut sent);
        drain(&mut robot, &mut got, Duration::from_millis(200)).await;
    }

    // Node A dies: the pole and the DENM publisher must go on via B.
    cluster.kill(ia);
    let killed = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    for _ in 0..10 {
        publish(&mut sent);
        drain(&mut robot, &mut got, Duration::from_millis(200)).await;
    }
    // The robot goes away (an orderly disconnect; its session stays), DENMs keep coming.
    robot.close(None, Duration::from_secs(1)).await;
    for _ in 0..10 {
        publish(&mut sent);
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // It comes back with the same client id and gets what was published meanwhile.
    let mut robot = spawn_robot();
    let deadline = Instant::now() + Duration::from_secs(40);
    while !sent.is_subset(&got) && Instant::now() < deadline {
        drain(&mut robot, &mut got, Duration::from_millis(500)).await;
    }
    let missing: Vec<_> = sent.difference(&got).collect();
    if !missing.is_empty() {
        // Where it went missing: did the broker acknowledge it to the publisher, and did the
        // independent subscriber on node C (paho, QoS 1, its own session) get it?
        let paho: BTreeSet<String> =
            sub.lines().into_iter().filter_map(|l| l["text"].as_str().map(str::to_string)).collect();
        let on_c: Vec<_> = missing.iter().filter(|m| paho.contains(m.as_str())).collect();
        panic!(
            "QoS 1 DENMs lost: {missing:?} of {} (received {}); the broker acknowledged {} to the publisher; the independent subscriber on node C got {on_c:?} of them; robot link: {} received, {} dropped",
            sent.len(),
            got.len(),
            publisher.stats().acknowledged.load(std::sync::atomic::Ordering::Relaxed),
            robot.stats().received.load(std::sync::atomic::Ordering::Relaxed),
            robot.stats().received_dropped.load(std::sync::atomic::Ordering::Relaxed),
        );
    }

    let out = tokio::task::block_in_place(|| pole.wait_with_output()).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    let lines = cpms(&sub);
    let after: Vec<f64> = lines.iter().filter_map(|l| l["t"].as_f64()).filter(|&t| t > killed).collect();
    let first_after = after.iter().cloned().fold(f64::INFINITY, f64::min);
    eprintln!("first CPM via node B {:.1} s after node A's death (killed at {killed:.3})", first_after - killed);
    for l in stderr.lines().filter(|l| l.contains("mqtt")) {
        eprintln!("  pole: {l}");
    }
    assert!(
        first_after - killed < FAILOVER_BOUND_S,
        "no CPM via node B within {FAILOVER_BOUND_S} s of node A's death (first after {:.1} s)\n{stderr}",
        first_after - killed
    );
    let published: u64 =
        stderr.lines().find_map(|l| l.strip_prefix("MQTT: ")?.split(' ').next()?.parse().ok()).expect("the MQTT line");
    assert!(
        lines.len() as f64 >= 0.8 * published as f64,
        "{} of {published} CPMs reached node C\n{stderr}",
        lines.len()
    );
    robot.close(None, Duration::from_millis(500)).await;
    publisher.close(None, Duration::from_millis(500)).await;
    let _ = sub.finish();
}
