//! `polecam run --mqtt` against a real Mosquitto on a free loopback port, with an independent
//! subscriber (paho-mqtt) that decodes every CPM with asn1tools: the tile topic, the exact
//! bytes the OBU got, JSON and retained health with its last word; a broker killed and
//! restarted mid-run (publishing resumes, the buffer's drops are counted); TLS with a test CA,
//! a client certificate and a password, and `polecam check` telling a good broker from a bad CA.

#[path = "mqtt/broker.rs"]
mod broker;
mod common;

use std::collections::HashSet;
use std::time::{Duration, Instant};

use broker::{Broker, Subscriber, TestPki};

fn config_with(dir: &std::path::Path, mqtt: &str) -> std::path::PathBuf {
    let p = dir.join("pole.toml");
    std::fs::write(&p, format!("{}\n[mqtt]\n{mqtt}\n", common::demo_config_text())).unwrap();
    p
}

fn pole_tile() -> String {
    // configs/demo.toml's pole, at the default zoom, as topic levels.
    v2x::tile::topic_levels(&v2x::tile::quadkey(52.2671, 10.5210, v2x::tile::DEFAULT_ZOOM))
}

fn subscriber(port: u16, dir: &std::path::Path, seconds: f64, extra: &[&str]) -> Subscriber {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let out = dir.join(format!("rx-{}.jsonl", N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
    Subscriber::start(&common::repo(), &common::assets().join("asn1"), port, &["its/v1/#"], seconds, out, extra)
}

#[test]
fn an_independent_subscriber_decodes_the_cpms_the_obu_gets_on_the_poles_tile() {
    let dir = tempfile::tempdir().unwrap();
    let broker = Broker::plain(dir.path());
    let sub = subscriber(broker.port, dir.path(), 120.0, &[]);
    let cfg = config_with(dir.path(), "json = true\nhealth_every_s = 1.0");
    let obu = common::run_and_receive(
        &[
            "run".as_ref(),
            "--config".as_ref(),
            cfg.as_os_str(),
            "--frames".as_ref(),
            "90".as_ref(),
            "--framing".as_ref(),
            "uper".as_ref(),
            "--mqtt".as_ref(),
            broker.url().as_ref(),
        ],
        Duration::from_secs(120),
    );
    std::thread::sleep(Duration::from_millis(500));
    let rx = sub.finish();
    let cpms: Vec<&serde_json::Value> = rx.iter().filter(|m| m["kind"] == "cpm").collect();
    assert!(cpms.len() >= 15, "only {} CPMs over MQTT ({} datagrams to the OBU)", cpms.len(), obu.len());
    let errors: Vec<&serde_json::Value> = rx.iter().filter(|m| m.get("error").is_some()).collect();
    assert!(errors.is_empty(), "asn1tools / JSON failures: {errors:?}");
    let topic = format!("its/v1/cpm/{}/1001", pole_tile());
    assert!(
        cpms.iter().all(|m| m["topic"] == topic.as_str() && m["station_id"] == 1001),
        "CPM topics: {:?}",
        cpms.iter().map(|m| &m["topic"]).collect::<HashSet<_>>()
    );
    assert!(cpms.iter().any(|m| m["objects"].as_u64() > Some(0)), "no CPM carried an object");
    // Exactly the OBU's bytes (uper framing = the bare CPM in the datagram).
    let sent: HashSet<String> = obu.iter().map(|(_, b)| b.iter().map(|x| format!("{x:02x}")).collect()).collect();
    let heard: HashSet<String> = cpms.iter().map(|m| m["hex"].as_str().unwrap().to_string()).collect();
    assert_eq!(heard, sent, "MQTT CPMs and OBU datagrams differ");
    // JSON for dashboards, on its own topic.
    let json: Vec<&serde_json::Value> = rx.iter().filter(|m| m["kind"] == "json").collect();
    assert!(
        !json.is_empty() && json.len() <= cpms.len(),
        "{} JSON CPMs for {} binary ones (one per cycle)",
        json.len(),
        cpms.len()
    );
    assert!(json.iter().all(|m| m["topic"] == format!("its/v1/json/cpm/{}/1001", pole_tile()).as_str()
        && m["payload"]["station_id"] == 1001));
    // Health: refreshed while running, "offline" (retained) as the last word of an orderly stop.
    let health: Vec<&serde_json::Value> = rx.iter().filter(|m| m["kind"] == "health").collect();
    assert!(
        health.iter().any(|m| m["payload"]["status"] == "ok" || m["payload"]["status"] == "degraded"),
        "{health:?}"
    );
    let last = health.last().expect("health messages");
    assert_eq!(last["payload"]["status"], "offline", "{health:?}");
    assert_eq!(last["payload"]["reasons"][0], "stopped");
    // A late subscriber still learns the pole's state from the retained status.
    let late = subscriber(broker.port, dir.path(), 2.0, &[]);
    std::thread::sleep(Duration::from_millis(500));
    let late = late.finish();
    assert!(
        late.iter().any(|m| m["kind"] == "health" && m["retained"] == true && m["payload"]["status"] == "offline"),
        "{late:?}"
    );
}

fn stderr_line<'a>(text: &'a str, prefix: &str) -> &'a str {
    text.lines().find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("no '{prefix}' line in:\n{text}"))
}

fn number_before(line: &str, word: &str) -> u64 {
    let i = line.find(word).unwrap_or_else(|| panic!("'{word}' not in {line}"));
    line[..i].split_whitespace().last().unwrap().parse().unwrap()
}

#[test]
fn a_broker_restart_mid_run_resumes_publishing_and_counts_the_drops() {
    let dir = tempfile::tempdir().unwrap();
    let mut broker = Broker::plain(dir.path());
    let sub = subscriber(broker.port, dir.path(), 120.0, &[]);
    // A small buffer, so that a 3 s outage at 5 Hz overflows it.
    let cfg = config_with(dir.path(), "buffer_messages = 4\nhealth_every_s = 1.0");
    let child = common::polecam()
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--frames", "240", "--mqtt", &broker.url()])
        .env("RUST_LOG", "polecam=info,v2x=info")
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for CPMs to flow, then kill the broker for 3 s.
    let deadline = Instant::now() + Duration::from_secs(60);
    while sub.lines().iter().filter(|m| m["kind"] == "cpm").count() < 5 {
        assert!(Instant::now() < deadline, "no CPMs before the restart");
        std::thread::sleep(Duration::from_millis(100));
    }
    broker.kill();
    let killed_at = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    std::thread::sleep(Duration::from_secs(3));
    broker.start();
    let restarted_at = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{stderr}");
    let rx = sub.finish();
    let before = rx.iter().filter(|m| m["kind"] == "cpm" && m["t"].as_f64().unwrap() < killed_at).count();
    let after = rx.iter().filter(|m| m["kind"] == "cpm" && m["t"].as_f64().unwrap() > restarted_at).count();
    assert!(before >= 5 && after >= 10, "CPMs before the kill {before}, after the restart {after}");
    let line = stderr_line(&stderr, "MQTT:");
    assert!(number_before(line, "dropped") >= 5, "3 s away at 5 Hz with a 4-message buffer must drop: {line}");
    assert!(number_before(line, "connects") >= 2, "{line}");
    assert!(stderr.contains("mqtt: lost"), "the log says the broker was lost:\n{stderr}");
    assert!(rx.iter().all(|m| m.get("error").is_none()));
    // The retained health after the restart says what was lost.
    let named = rx.iter().filter(|m| m["kind"] == "health" && m["t"].as_f64().unwrap() > restarted_at).any(|m| {
        m["payload"]["status"] == "degraded"
            && m["payload"]["reasons"].to_string().contains("dropped from the outgoing buffer")
    });
    assert!(
        named,
        "no degraded health naming the drops after the restart: {:?}",
        rx.iter().filter(|m| m["kind"] == "health").map(|m| &m["payload"]).collect::<Vec<_>>()
    );
}

#[test]
fn a_pole_that_dies_leaves_its_last_will_offline_and_retained() {
    let dir = tempfile::tempdir().unwrap();
    let broker = Broker::plain(dir.path());
    let sub = subscriber(broker.port, dir.path(), 120.0, &[]);
    let cfg = config_with(dir.path(), "");
    let mut child = common::polecam()
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--mqtt", &broker.url()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while sub.lines().iter().filter(|m| m["kind"] == "cpm").count() < 3 {
        assert!(Instant::now() < deadline, "no CPMs");
        std::thread::sleep(Duration::from_millis(100));
    }
    // SIGKILL: no orderly "offline"; the broker sees the socket close and publishes the will.
    child.kill().unwrap();
    let _ = child.wait();
    let deadline = Instant::now() + Duration::from_secs(15);
    let will = |rx: &[serde_json::Value]| {
        rx.iter().any(|m| {
            m["kind"] == "health"
                && m["payload"]["status"] == "offline"
                && m["payload"]["reasons"][0] == "connection lost"
        })
    };
    while !will(&sub.lines()) {
        assert!(
            Instant::now() < deadline,
            "no last will within 15 s: {:?}",
            sub.lines().iter().filter(|m| m["kind"] == "health").collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = sub.finish();
    let late = subscriber(broker.port, dir.path(), 2.0, &[]);
    std::thread::sleep(Duration::from_millis(500));
    let late = late.finish();
    assert!(
        late.iter()
            .any(|m| m["kind"] == "health" && m["retained"] == true && m["payload"]["reasons"][0] == "connection lost"),
        "{late:?}"
    );
}

#[test]
fn tls_with_a_client_certificate_and_password_and_check_refuses_a_wrong_ca() {
    let dir = tempfile::tempdir().unwrap();
    let pki = TestPki::generate(dir.path());
    let password = dir.path().join("mqtt-password");
    std::fs::write(&password, "s3cret\n").unwrap();
    let broker = Broker::tls(dir.path(), &pki, "pole1001", "s3cret");
    let url = format!("mqtts://127.0.0.1:{}", broker.port);
    let tls = |ca: &std::path::Path| {
        format!(
            "url = \"{url}\"\nca_file = \"{}\"\nclient_cert = \"{}\"\nclient_key = \"{}\"\nusername = \"pole1001\"\npassword_file = \"{}\"",
            ca.display(),
            pki.client_cert.display(),
            pki.client_key.display(),
            password.display()
        )
    };
    // `polecam check`: a good broker passes, a CA that did not sign the broker fails clearly.
    let good = config_with(dir.path(), &tls(&pki.ca));
    let out = common::polecam().args(["check", "--config"]).arg(&good).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let mqtt_line = text.lines().find(|l| l.contains("MQTT")).unwrap_or_else(|| panic!("{text}"));
    assert!(mqtt_line.starts_with("ok") && mqtt_line.contains("accepted"), "{text}");
    let bad_dir = dir.path().join("bad");
    std::fs::create_dir_all(&bad_dir).unwrap();
    let bad = config_with(&bad_dir, &tls(&pki.other_ca));
    let out = common::polecam().args(["check", "--config"]).arg(&bad).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let mqtt_line = text.lines().find(|l| l.contains("MQTT")).unwrap_or_else(|| panic!("{text}"));
    assert!(!out.status.success() && mqtt_line.starts_with("FAIL") && mqtt_line.contains(&url), "{text}");
    // The run publishes over TLS; the independent subscriber reads it over TLS too.
    let sub = subscriber(
        broker.port,
        dir.path(),
        120.0,
        &[
            "--ca",
            pki.ca.to_str().unwrap(),
            "--cert",
            pki.client_cert.to_str().unwrap(),
            "--key",
            pki.client_key.to_str().unwrap(),
            "--username",
            "pole1001",
            "--password",
            "s3cret",
        ],
    );
    let out = common::polecam().args(["run", "--config"]).arg(&good).args(["--frames", "45"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::thread::sleep(Duration::from_millis(300));
    let rx = sub.finish();
    let cpms = rx.iter().filter(|m| m["kind"] == "cpm" && m.get("error").is_none()).count();
    assert!(cpms >= 5, "{cpms} CPMs over TLS: {rx:?}\nbroker log: {}", broker.log_text());
}

#[test]
fn check_warns_but_passes_when_the_broker_is_away() {
    // Nothing listens there: the unit must still start (the OBU path does not wait for the
    // backend), so `check` — the service's ExecStartPre — warns instead of failing.
    let dir = tempfile::tempdir().unwrap();
    let port = broker::free_port();
    let cfg = config_with(dir.path(), &format!("url = \"mqtt://127.0.0.1:{port}\""));
    let out = common::polecam().args(["check", "--config"]).arg(&cfg).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let line = text.lines().find(|l| l.contains("MQTT")).unwrap_or_else(|| panic!("{text}"));
    assert!(
        out.status.success()
            && line.starts_with("warn")
            && line.contains("unreachable")
            && line.contains("keeps retrying"),
        "{text}"
    );
}
