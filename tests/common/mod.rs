//! Helpers shared by the integration tests: where the shared assets and the ONNX Runtime
//! library are, and how to run the binary and the independent ASN.1 checker.
#![allow(dead_code)]

pub mod browser;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

pub fn assets() -> PathBuf {
    polecam::assets::default_assets_dir()
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The ONNX Runtime library the tests run against. A missing library fails the test with the
/// fix, rather than skipping it: `.ci/run` installs the wheel and sets ORT_DYLIB_PATH.
pub fn ort_lib() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from).expect(
        "ORT_DYLIB_PATH is not set: run the tests through .ci/run, or `pip install onnxruntime` and export \
         ORT_DYLIB_PATH to its capi/libonnxruntime.so.1.*",
    );
    assert!(p.is_file(), "ORT_DYLIB_PATH={} is not a file", p.display());
    p
}

pub fn polecam() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_polecam"));
    c.env("ORT_DYLIB_PATH", ort_lib()).env("RUST_LOG", "warn");
    c
}

/// configs/demo.toml as text, with its relative calibration paths made absolute and without its
/// `[telemetry]` section (a test that wants one adds it on a free port), so that a test can
/// append sections and write it anywhere.
pub fn demo_config_text() -> String {
    let repo = repo();
    let text = std::fs::read_to_string(repo.join("configs/demo.toml"))
        .unwrap()
        .replace("../calibration/", &format!("{}/calibration/", repo.display()));
    let start = text.find("[telemetry]\n").expect("demo.toml has a [telemetry] section");
    let end = start + text[start..].find("\n\n").expect("a blank line after [telemetry]");
    format!("{}{}", &text[..start], &text[end + 2..])
}

/// Extracts frame `index` of a video losslessly to PNG with ffmpeg (as tests/golden/reference.py does).
pub fn extract_frame(video: &Path, index: u32, dest: &Path) {
    let st = Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-i"])
        .arg(video)
        .args(["-vf", &format!("select=eq(n\\,{index})"), "-vframes", "1"])
        .arg(dest)
        .status()
        .expect("ffmpeg must be installed (apt-get install ffmpeg)");
    assert!(st.success(), "ffmpeg failed on {}", video.display());
}

/// Runs tests/asn1/crosscheck.py on the cases; panics with its report unless all pass.
pub fn crosscheck(cases: &serde_json::Value) -> String {
    let mut child = Command::new("python3")
        .arg(repo().join("tests/asn1/crosscheck.py"))
        .arg("--asn1")
        .arg(assets().join("asn1"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3");
    use std::io::Write;
    child.stdin.take().unwrap().write_all(cases.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "asn1tools crosscheck failed:\n{text}");
    text
}

/// Runs `polecam` with `args` plus `--obu udp://127.0.0.1:PORT` on a socket of the test, and
/// returns every datagram it sent, with its arrival time, once the process has exited
/// successfully (panics on failure or after `limit`).
pub fn run_and_receive(args: &[&std::ffi::OsStr], limit: std::time::Duration) -> Vec<(std::time::Instant, Vec<u8>)> {
    use std::time::{Duration, Instant};
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let port = sock.local_addr().unwrap().port();
    let mut child = polecam().args(args).args(["--obu", &format!("udp://127.0.0.1:{port}")]).spawn().unwrap();
    let mut got = Vec::new();
    let mut buf = vec![0u8; 65_536];
    let deadline = Instant::now() + limit;
    loop {
        match sock.recv(&mut buf) {
            Ok(n) => got.push((Instant::now(), buf[..n].to_vec())),
            Err(_) => {
                if let Some(status) = child.try_wait().unwrap() {
                    assert!(status.success(), "polecam failed: {status}");
                    return got;
                }
                assert!(Instant::now() < deadline, "polecam did not finish within {limit:?}");
            }
        }
    }
}
