//! The orderly stop (issue 43): `polecam run --record F.mcap` on the demo footage at real time,
//! stopped as systemd stops it (SIGTERM), exits 0, says why it stopped, and leaves a file that
//! Foxglove's own Python reader opens with its summary and reads to its end
//! (tests/record/read_cut.py). Killed without a chance to finish (SIGKILL, as a power loss
//! would), the file still reads up to its last complete chunk, a few seconds before the kill.

mod common;

use std::net::UdpSocket;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

/// Starts the demo recording into `mcap`; returns once its first CPM reached the OBU socket
/// (the models are loaded and frames flow).
fn start_recording(d: &Path, mcap: &Path) -> (Child, UdpSocket) {
    let config = d.join("demo.toml");
    std::fs::write(&config, common::demo_config_text()).unwrap();
    let obu = UdpSocket::bind("127.0.0.1:0").unwrap();
    obu.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let child = common::polecam()
        .args(["run", "--obu", &format!("udp://{}", obu.local_addr().unwrap()), "--record"])
        .arg(mcap)
        .arg("--config")
        .arg(&config)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(d.join("stderr.txt")).unwrap())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 2048];
    obu.recv(&mut buf).expect("no CPM within 120 s of the start");
    (child, obu)
}

fn wait_exit(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Some(st) = child.try_wait().unwrap() {
            return Some(st);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    None
}

fn read_back(mcap: &Path, args: &[String]) -> String {
    let out = Command::new("python3")
        .arg(common::repo().join("tests/record/read_cut.py"))
        .arg("--mcap")
        .arg(mcap)
        .args(args)
        .output()
        .expect("python3");
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}: {text}", mcap.display());
    text
}

#[test]
fn sigterm_stops_in_order_and_the_recording_is_finished() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mcap = d.join("run.mcap");
    let (mut child, _obu) = start_recording(d, &mcap);
    std::thread::sleep(Duration::from_secs(5));
    let st = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let asked = Instant::now();
    let status = wait_exit(&mut child, Duration::from_secs(30)).expect("still running 30 s after SIGTERM");
    let stop_s = asked.elapsed().as_secs_f64();
    let log = std::fs::read_to_string(d.join("stderr.txt")).unwrap();
    assert_eq!(status.code(), Some(0), "{log}");
    assert!(log.contains("SIGTERM: stopping in order") && log.contains("stopped: SIGTERM"), "{log}");
    assert!(log.contains("recorded ") && !log.contains("panicked"), "{log}");
    let read = read_back(&mcap, &["--finished".into()]);
    assert!(read.contains("\"/health\"") && read.contains("\"/cpm\""), "{read}");
    eprintln!("stopped {stop_s:.2} s after SIGTERM; {read}");
}

#[test]
fn after_sigkill_the_recording_reads_up_to_its_last_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mcap = d.join("run.mcap");
    let (mut child, _obu) = start_recording(d, &mcap);
    std::thread::sleep(Duration::from_secs(7));
    child.kill().unwrap();
    let killed_at = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().as_secs_f64();
    child.wait().unwrap();
    // Chunks close every 2 s at the latest (v2x::recording::CHUNK_EVERY); a message is logged at
    // its frame's capture time, up to the pipeline's latency earlier than it is written.
    let read = read_back(&mcap, &["--cut-at".into(), format!("{killed_at:.3}"), "--within-s".into(), "4.5".into()]);
    eprintln!("{read}");
}
