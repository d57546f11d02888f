//! The robot's recording and its incident recorder on a live `moderator run` (issue 29): a
//! merge request with no pole heard makes the fail-safe show STOP — the incident file with the
//! seconds before it must be on disk within 1 s of that cycle; then DENMs arrive every 0.4 s,
//! each one an incident, far more than the small disk budget holds — the incident files must
//! never take more than the budget (sampled every 20 ms), the oldest going first. The full
//! recording (`[record] path`) of the same run replays to the same decisions.

use std::net::UdpSocket;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant, SystemTime};

const BUDGET: u64 = 150_000;

fn dir_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |r| r.flatten().filter_map(|e| e.metadata().ok()).map(|m| m.len()).sum())
}

fn http_request(port: u16, method: &str, path: &str) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    write!(s, "{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    Some(out)
}

fn free_udp() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn an_incident_is_on_disk_within_a_second_of_a_stop_and_the_files_keep_to_their_budget() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (obu, merge) = (free_udp(), free_udp());
    let http = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let incidents = d.join("incidents");
    let text = std::fs::read_to_string(repo.join("configs/robot.toml"))
        .unwrap()
        .replace("udp://0.0.0.0:4401", &format!("udp://127.0.0.1:{obu}"))
        .replace("udp://127.0.0.1:4410", &format!("udp://127.0.0.1:{merge}"))
        .replace("\"../out/moderator.jsonl\"", &format!("{:?}", d.join("moderator.jsonl").display().to_string()));
    let config = d.join("robot.toml");
    std::fs::write(
        &config,
        format!(
            "{text}\n[telemetry]\nlisten = \"127.0.0.1:{http}\"\n[record]\npath = {:?}\nincidents = {{ dir = {:?}, before_s = 2.0, after_s = 0.3, ring_bytes = 32768, disk_budget_bytes = {BUDGET}, max_age_h = 1.0 }}\n",
            d.join("robot.mcap").display().to_string(),
            incidents.display().to_string()
        ),
    )
    .unwrap();
    let mut robot = Command::new(env!("CARGO_BIN_EXE_moderator"))
        .args(["run", "--seconds", "11", "--config"])
        .arg(&config)
        .spawn()
        .unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    std::thread::sleep(Duration::from_millis(800));
    // A merge request; no pole is heard: the fail-safe's STOP.
    let mut first_stop_file: Option<SystemTime> = None;
    let started = Instant::now();
    let mut max_bytes = 0;
    let mut sent_denms = 0u16;
    let mut last_denm = Instant::now();
    let mut buf = Vec::new();
    let (mut operator, mut state): (Option<String>, Option<String>) = (None, None);
    let src = v2x::framing::GnSource::new(9001, 15, v2x::GeoPosition::new(52.2671, 10.5210));
    while started.elapsed() < Duration::from_secs(9) {
        tx.send_to(br#"{"merge": true}"#, ("127.0.0.1", merge)).unwrap();
        if first_stop_file.is_none() {
            first_stop_file = std::fs::read_dir(&incidents).ok().and_then(|r| {
                r.flatten()
                    .find(|e| e.file_name().to_string_lossy().ends_with("-stop.mcap"))
                    .and_then(|e| e.metadata().ok()?.modified().ok())
            });
        }
        // From 2 s on, a DENM every 0.4 s (each a new event: its own sequence number).
        if started.elapsed() > Duration::from_secs(2) && last_denm.elapsed() > Duration::from_millis(400) {
            let mut denm = v2x::denm::sample_denm(v2x::denm::DenmVersion::V2);
            denm.action_id.sequence_number = sent_denms;
            denm.detection_time = v2x::TimestampIts::from_system_time(SystemTime::now());
            denm.reference_time = denm.detection_time;
            let bytes = v2x::denm::encode_denm(&denm).unwrap();
            v2x::framing::frame_into(
                &mut buf,
                v2x::framing::Framing::BtpB,
                v2x::framing::MessageKind::Denm,
                &bytes,
                &src,
                denm.reference_time,
            )
            .unwrap();
            tx.send_to(&buf, ("127.0.0.1", obu)).unwrap();
            sent_denms += 1;
            last_denm = Instant::now();
        }
        max_bytes = max_bytes.max(dir_bytes(&incidents));
        if state.is_none() && started.elapsed() > Duration::from_secs(6) {
            // The operator's trigger, and the index on the live view's state.
            operator = http_request(http, "POST", "/record/incident");
            state = http_request(http, "GET", "/live/state.json");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = robot.wait().unwrap();
    assert!(status.success(), "moderator: {status}");
    max_bytes = max_bytes.max(dir_bytes(&incidents));

    // The STOP: its cycle's wall time in the log, against the incident file's.
    let log = std::fs::read_to_string(d.join("moderator.jsonl")).unwrap();
    let stop_ms = log
        .lines()
        .find(|l| l.contains("\"decision\":\"STOP\""))
        .and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["t_ms"].as_u64())
        .expect("a STOP in the log");
    let file_ms = first_stop_file
        .expect("an incident file for the STOP")
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64;
    // (A file's time comes from the kernel's coarse clock, a tick behind the wall clock.)
    assert!(
        file_ms + 20 >= stop_ms && file_ms <= stop_ms + 1000,
        "the STOP at {stop_ms} ms, its incident file at {file_ms} ms"
    );

    // Many more incidents than the budget holds: the oldest went, the budget held.
    let files: Vec<String> =
        std::fs::read_dir(&incidents).unwrap().flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect();
    eprintln!("incidents: STOP file {} ms after the STOP cycle; {} files at the end, at most {max_bytes} of {BUDGET} bytes on disk; {sent_denms} DENMs", file_ms as i64 - stop_ms as i64, files.len());
    assert!(sent_denms >= 15, "{sent_denms} DENMs sent");
    assert!(files.iter().any(|f| f.ends_with("-denm.mcap")), "{files:?}");
    assert!(
        !files.iter().any(|f| f.ends_with("-stop.mcap")),
        "the first incident should have made room by now: {files:?}"
    );
    assert!(max_bytes <= BUDGET, "the incident files took {max_bytes} bytes, the budget is {BUDGET}");

    let operator = operator.expect("an answer to POST /record/incident");
    assert!(operator.starts_with("HTTP/1.1 202"), "{operator}");
    let state = state.expect("the live state");
    let body: serde_json::Value =
        serde_json::from_str(state.split("\r\n\r\n").nth(1).unwrap_or("")).unwrap_or_else(|e| panic!("{e}: {state}"));
    let index = body["incidents"]["index"].as_array().unwrap_or_else(|| panic!("{body}"));
    assert!(!index.is_empty() && body["incidents"]["triggers"].as_u64().unwrap() >= 2, "{}", body["incidents"]);

    // The full recording replays to the same decisions.
    let out = Command::new(env!("CARGO_BIN_EXE_moderator")).arg("replay").arg(d.join("robot.mcap")).output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && said.contains("decisions identical"), "{said}");
}
