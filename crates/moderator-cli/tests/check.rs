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
    // Three problems in three sections: a bad OBU URL, a negative gesture time, a ROS topic
    // without '/'.
    let bad = GOOD.replace("udp://127.0.0.1:4400", "tcp://x:1")
        + "[decision]\ngesture_s = -1.0\n[ros]\nurl = \"ws://127.0.0.1:9090\"\nstate_topic = \"state\"\n";
    let (ok, text) = check(&bad);
    assert!(!ok, "{text}");
    let fails: Vec<&str> = text.lines().filter(|l| l.starts_with("FAIL")).collect();
    assert_eq!(fails.len(), 3, "{text}");
    for key in ["obu.send", "decision.gesture_s", "ros.state_topic"] {
        assert!(
            fails.iter().any(|l| l.contains(&format!("`{key}`")) && l.contains("robot.toml")),
            "{key} missing: {text}"
        );
    }
}

/// A site whose poles see too little is told so, per approach, with both ranges (issue 41; the
/// robot's STOP on such a site: crates/simulation/tests/open_ends.rs).
#[test]
fn check_names_the_approach_and_both_ranges() {
    let dir = tempfile::tempdir().unwrap();
    let robot = |range_m: f64| {
        format!(
            r#"station_id = 4242
[obu]
listen = "udp://127.0.0.1:0"
send = "udp://127.0.0.1:4400"
[map]
robot = [52.2670, 10.5210]
road = [[52.26707, 10.51880], [52.26707, 10.52390]]
[[map.poles]]
position = [52.26712, 10.52071]
range_m = {range_m}
"#
        )
    };
    let run = |text: String| {
        let path = dir.path().join("robot.toml");
        std::fs::write(&path, text).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_moderator")).args(["check", "--config"]).arg(&path).output().unwrap();
        (o.status.success(), String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let (ok, text) = run(robot(80.0));
    assert!(ok, "{text}");
    // The pole 20 m west of the robot, 80 m each way; a 50 m zone: 35 m perceived after the
    // zone (east) and 75 m before it (west); the site's cap 20.8 m/s × the longest horizon
    // in place (pedestrian crossing 7.8 + 0.5 s) = 173 m.
    let warn: Vec<&str> = text.lines().filter(|l| l.starts_with("WARN approach")).collect();
    assert_eq!(warn.len(), 2, "{text}");
    // (The region is sampled every metre along the road.)
    let stated = |l: &str| -> f64 { l.split("state ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap() };
    let west = warn.iter().find(|l| l.contains("from the west")).expect("the west approach named");
    assert!((stated(west) - 75.0).abs() <= 2.0 && west.contains("need 173 m"), "{text}");
    let east = warn.iter().find(|l| l.contains("from the east")).expect("the east approach named");
    assert!((stated(east) - 35.0).abs() <= 2.0 && east.contains("need 173 m"), "{text}");
    let (ok, text) = run(robot(300.0));
    assert!(ok && !text.contains("WARN approach"), "{text}");
}
