//! `polecam check` says what is wrong, line by line, before anything starts.

mod common;

#[test]
fn check_reports_each_problem_and_passes_a_good_config() {
    let repo = common::repo();
    let demo = common::demo_config_text();
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.toml");
    std::fs::write(&good, demo.replace("[obu]\n", "[obu]\nurl = \"udp://127.0.0.1:4400\"\n")).unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&good).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        text.contains("ok   model") && text.contains("camera 'right': source") && text.contains("ok   OBU"),
        "{text}"
    );
    // On a CPU-only ONNX Runtime the preferred TensorRT provider falls back: a warning.
    assert!(text.contains("warn execution provider") || text.contains("ok   execution provider"), "{text}");

    // The shipped demo config passes out of the box: its OBU is named on the command line by
    // scripts/demo.sh, so the missing [obu] url is a warning.
    let out = common::polecam().args(["check", "--config"]).arg(repo.join("configs/demo.toml")).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("warn OBU: no [obu] url") && !text.contains("FAIL"), "{text}");
    // The demo is meant for a CPU machine: it asks for the CPU provider and gets it, so its
    // health is not "degraded" by a TensorRT fallback from its first second.
    assert!(text.contains("ok   execution provider"), "{text}");

    // A missing OBU and a broken calibration: both reported, exit 1.
    let bad_cal = dir.path().join("bad.toml");
    std::fs::write(
        &bad_cal,
        std::fs::read_to_string(repo.join("calibration/right.toml"))
            .unwrap()
            .replace("format_version = 1", "format_version = 9"),
    )
    .unwrap();
    let bad = dir.path().join("bad-site.toml");
    std::fs::write(
        &bad,
        demo.replace(&format!("{}/calibration/right.toml", repo.display()), &bad_cal.to_string_lossy()),
    )
    .unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("format_version") && text.contains("bad.toml"), "{text}");

    // Three problems in one file: three lines, each naming its key.
    let three = dir.path().join("three.toml");
    let text3 = demo
        .replace("confidence = 0.25", "confidence = 1.5")
        .replace("rate_hz = 5.0", "rate_hz = 50.0")
        .replace("sensor_id = 2", "sensor_id = 1");
    std::fs::write(&three, text3).unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&three).output().unwrap();
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let fails: Vec<&str> = text.lines().filter(|l| l.starts_with("FAIL")).collect();
    assert_eq!(fails.len(), 3, "{text}");
    for key in ["model.confidence", "cpm.rate_hz", "camera[1].sensor_id"] {
        assert!(fails.iter().any(|l| l.contains(key) && l.contains("three.toml")), "{key} not reported: {text}");
    }
}

/// `[security]` and an `eth://` OBU are checked too: the ticket, key and chain load and
/// agree, the packet socket opens; a wrong key is a FAIL that names the file.
#[test]
fn check_tests_the_security_files_and_the_raw_ethernet_link() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    assert!(common::polecam().args(["pki", "init", "--days", "2", "--out"]).arg(d).status().unwrap().success());
    let site = |key: &str| {
        common::demo_config_text().replace("[obu]\nframing = \"btp-b\"\n", "[obu]\nurl = \"eth://lo\"\nframing = \"gn\"\n")
            + &format!("\n[security]\nmode = \"sign+verify\"\ncertificate = \"{0}/pole.cert\"\nkey = \"{0}/{key}\"\ntrust_dir = \"{0}\"\n", d.display())
    };
    let good = d.join("good.toml");
    std::fs::write(&good, site("pole.key")).unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&good).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("ok   OBU: eth://lo: raw GN frames"), "{text}");
    assert!(text.contains("ok   security: SignVerify: 2 trusted authorities; signing with ticket"), "{text}");
    let bad = d.join("bad.toml");
    std::fs::write(&bad, site("robot.key")).unwrap();
    let out = common::polecam().args(["check", "--config"]).arg(&bad).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!out.status.success());
    assert!(
        text.lines().any(|l| l.starts_with("FAIL security") && l.contains("pole.cert") && l.contains("robot.key")),
        "{text}"
    );
}
