//! Recording, replay and privacy (issue 29), end to end on the demo: `polecam run --record`
//! writes an MCAP file that Foxglove's own Python reader reads through (JPEG frames as
//! foxglove.CompressedImage, the CPMs on /cpm equal to what the pcap shows was sent);
//! `polecam replay` rebuilds those CPMs byte for byte from the recorded detections; and no
//! image that leaves the process — recorded frames, annotated frames, the live MJPEG stream a
//! browser would show — shows a person or a number plate band of the detector unpixelated
//! (tests/record/check_recording.py, which also checks that its measure fails on unmasked
//! regions).

mod common;

use std::process::Command;

#[test]
fn the_demo_records_replays_to_the_same_cpms_and_shows_no_unmasked_person_or_plate() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let config = d.join("demo.toml");
    std::fs::write(&config, format!("{}\n[telemetry]\nlisten = \"127.0.0.1:{port}\"\n", common::demo_config_text()))
        .unwrap();
    // An OBU that listens, so that every CPM is sent (and recorded in the pcap) once.
    let obu = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let obu_url = format!("udp://{}", obu.local_addr().unwrap());
    let live = Command::new("python3")
        .arg(common::repo().join("tests/record/grab_live.py"))
        .arg(format!("http://127.0.0.1:{port}"))
        .arg("right")
        .arg(d.join("live"))
        .arg("40")
        .spawn()
        .expect("python3");
    let run = common::polecam()
        .args(["run", "--frames", "150", "--fast", "--obu", &obu_url, "--pcap"])
        .arg(d.join("run.pcap"))
        .arg("--record")
        .arg(d.join("run.mcap"))
        .arg("--annotate")
        .arg(d.join("annotated"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let grabbed = live.wait_with_output().unwrap();
    assert!(grabbed.status.success(), "the live stream: {grabbed:?}");

    let replay = common::polecam()
        .arg("replay")
        .arg(d.join("run.mcap"))
        .arg("--pcap")
        .arg(d.join("replay.pcap"))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&replay.stderr).to_string();
    assert!(replay.status.success() && said.contains("byte-identical"), "{said}");

    let check = Command::new("python3")
        .arg(common::repo().join("tests/record/check_recording.py"))
        .arg("--asn1")
        .arg(common::assets().join("asn1"))
        .arg("--mcap")
        .arg(d.join("run.mcap"))
        .arg("--pcap")
        .arg(d.join("run.pcap"))
        .arg("--replay-pcap")
        .arg(d.join("replay.pcap"))
        .arg("--annotated")
        .arg(d.join("annotated"))
        .arg("--live")
        .arg(d.join("live"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&check.stdout).to_string() + &String::from_utf8_lossy(&check.stderr);
    assert!(check.status.success(), "{text}");
    assert!(text.contains("privacy, live:") && text.contains("privacy, annotated:"), "{text}");
}

/// A recording whose calibration changed since is refused by name, not replayed into other CPMs.
#[test]
fn replay_refuses_a_recording_whose_calibration_changed() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cal = d.join("left.toml");
    std::fs::copy(common::repo().join("calibration/left.toml"), &cal).unwrap();
    let text = common::demo_config_text()
        .replace(&format!("{}/calibration/left.toml", common::repo().display()), &cal.display().to_string());
    let config = d.join("demo.toml");
    std::fs::write(&config, text).unwrap();
    let run = common::polecam()
        .args(["run", "--frames", "20", "--fast", "--camera", "left", "--record"])
        .arg(d.join("r.mcap"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    std::fs::write(&cal, std::fs::read_to_string(&cal).unwrap() + "\n# edited\n").unwrap();
    let replay = common::polecam().arg("replay").arg(d.join("r.mcap")).output().unwrap();
    let said = String::from_utf8_lossy(&replay.stderr);
    assert!(
        !replay.status.success() && said.contains("camera 'left'") && said.contains("changed since the recording"),
        "{said}"
    );
}

/// Camera images are personal data: a live view with a token answers `/live…` only with it
/// (query or bearer header), while `/health` stays open for monitoring; a live view bound
/// beyond this machine without a token is refused at load, naming the key.
#[test]
fn the_live_view_asks_for_its_token_and_a_wide_bind_needs_one() {
    use std::io::{Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let wide = dir.path().join("wide.toml");
    std::fs::write(&wide, format!("{}\n[telemetry]\nlisten = \"0.0.0.0:0\"\n", common::demo_config_text())).unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&wide).output().unwrap();
    let said = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && said.contains("telemetry.listen") && said.contains("telemetry.token"), "{said}");

    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let config = dir.path().join("token.toml");
    let token = "a-long-site-secret-0123";
    std::fs::write(
        &config,
        format!("{}\n[telemetry]\nlisten = \"127.0.0.1:{port}\"\ntoken = \"{token}\"\n", common::demo_config_text()),
    )
    .unwrap();
    let mut run = common::polecam().args(["run", "--frames", "150", "--config"]).arg(&config).spawn().unwrap();
    let get = |path: &str, header: &str| -> Option<u16> {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
        s.set_read_timeout(Some(std::time::Duration::from_secs(2))).ok()?;
        write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n{header}Connection: close\r\n\r\n").ok()?;
        let mut head = [0u8; 12];
        s.read_exact(&mut head).ok()?;
        std::str::from_utf8(&head[9..12]).ok()?.parse().ok()
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while get("/health", "").is_none() {
        assert!(std::time::Instant::now() < deadline, "no telemetry server on {port}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(matches!(get("/health", ""), Some(200 | 503)), "/health stays open");
    assert_eq!(get("/live/state.json", ""), Some(401));
    assert_eq!(get("/live/state.json?token=wrong-token-of-same-len", ""), Some(401));
    assert_eq!(get(&format!("/live/state.json?token={token}"), ""), Some(200));
    assert_eq!(get("/live", &format!("Authorization: Bearer {token}\r\n")), Some(200));
    let _ = run.kill();
    let _ = run.wait();
}

/// `polecam replay --from frames`: the detector runs again on the recorded images. From
/// lossless frames (PNG, every frame, `privacy = "off"` — a masked frame is not what the
/// detector saw) it finds exactly the recorded detections, and the CPMs come out byte for byte.
#[test]
fn replay_from_lossless_frames_detects_exactly_again() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = format!(
        "privacy = \"off\"\n{}",
        common::demo_config_text().replace("image_hz = 2.0", "image_hz = 60.0\nimage_format = \"png\"")
    );
    let config = d.join("png.toml");
    std::fs::write(&config, text).unwrap();
    let obu = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let run = common::polecam()
        .args([
            "run",
            "--frames",
            "40",
            "--fast",
            "--camera",
            "right",
            "--obu",
            &format!("udp://{}", obu.local_addr().unwrap()),
            "--record",
        ])
        .arg(d.join("png.mcap"))
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let replay = common::polecam().arg("replay").arg(d.join("png.mcap")).args(["--from", "frames"]).output().unwrap();
    let said = String::from_utf8_lossy(&replay.stderr).to_string();
    assert!(replay.status.success(), "{said}");
    let again = n_of(&said, "detector again on ");
    assert!(again[0] >= 38 && again[0] == again[1], "every frame detected again, each exactly: {said}");
    let cpms = n_of(&said, "CPMs rebuilt; ");
    assert!(cpms[0] > 0 && cpms[0] == cpms[1], "every CPM byte-identical: {said}");

    // The same model with a site's own label table — every class renamed, two of the road
    // users by names the built-in vocabulary does not know, mapped by [model.road_classes] —
    // detects the same and sends the same CPMs, byte for byte.
    let renamed: Vec<String> = (0..80)
        .map(|i| {
            let label = match i {
                0 => "human".to_string(),
                1 => "push bike".into(),
                2 => "automobile".into(),
                3 => "motorbike".into(),
                5 => "coach".into(),
                7 => "lorry".into(),
                i => format!("thing-{i}"),
            };
            format!("{i} = \"{label}\"")
        })
        .collect();
    let site = d.join("renamed.toml");
    std::fs::write(
        &site,
        format!(
            "{}\n[model.labels]\n{}\n[model.road_classes]\nhuman = \"pedestrian\"\n\"push bike\" = \"bicycle\"\n",
            std::fs::read_to_string(&config).unwrap(),
            renamed.join("\n")
        ),
    )
    .unwrap();
    let replay = common::polecam()
        .arg("replay")
        .arg(d.join("png.mcap"))
        .args(["--from", "frames", "--config"])
        .arg(&site)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&replay.stderr).to_string();
    assert!(replay.status.success(), "{said}");
    let renamed_cpms = n_of(&said, "CPMs rebuilt; ");
    assert_eq!(renamed_cpms, cpms, "the renamed labels send other CPMs: {said}");
}

/// The first three numbers after `pat` in what `polecam replay` said.
fn n_of(said: &str, pat: &str) -> Vec<u64> {
    let at = said.find(pat).unwrap_or_else(|| panic!("no '{pat}' in {said}"));
    said[at..]
        .split(|c: char| !c.is_ascii_digit())
        .filter(|t| !t.is_empty())
        .take(3)
        .map(|t| t.parse().unwrap())
        .collect()
}
