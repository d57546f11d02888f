//! `moderator check` reports every problem of a config at once, one FAIL line each (as
//! `polecam check` does), and exits non-zero; a good config passes.

use std::process::Command;

const GOOD: &str = r#"
station_id = 4242
[obu]
listen = "udp://127.0.0.1:0"
send = "udp://127.0.0.1:4400"
[map]
robot = [52.2670, 10.5210]
road = [[52.2672, 10.5180], [52.2672, 10.5240]]
"#;

fn check(text: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("robot.toml");
    std::fs::write(&path, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_moderator")).args(["check", "--config"]).arg(&path).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr))
}

#[test]
fn three_problems_give_three_fail_lines() {
    let (ok, text) = check(GOOD);
    assert!(ok, "{text}");
    // Three problems in three sections: a bad OBU URL, a negative τ_th, a ROS topic without '/'.
    let bad = GOOD.replace("udp://127.0.0.1:4400", "tcp://x:1")
        + "[decision]\ntau_th_s = -1.0\n[ros]\nurl = \"ws://127.0.0.1:9090\"\nstate_topic = \"state\"\n";
    let (ok, text) = check(&bad);
    assert!(!ok, "{text}");
    let fails: Vec<&str> = text.lines().filter(|l| l.starts_with("FAIL")).collect();
    assert_eq!(fails.len(), 3, "{text}");
    for key in ["obu.send", "decision.tau_th_s", "ros.state_topic"] {
        assert!(
            fails.iter().any(|l| l.contains(&format!("`{key}`")) && l.contains("robot.toml")),
            "{key} missing: {text}"
        );
    }
}
