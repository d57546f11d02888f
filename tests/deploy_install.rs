//! deploy/install.sh into a temporary root: files land where the units expect them, and
//! `systemd-analyze verify` (where the machine has it) accepts both units.

mod common;

use std::process::Command;

#[test]
fn install_into_a_temporary_root_and_verify_the_units() {
    let root = tempfile::tempdir().unwrap();
    let repo = common::repo();
    // The moderator binary of this workspace build, if the test run built it; the install
    // script needs both for `both`.
    let what = if repo.join("target/release/moderator").is_file() { "both" } else { "polecam" };
    let st = Command::new("bash")
        .arg(repo.join("deploy/install.sh"))
        .arg("--root")
        .arg(root.path())
        .arg(what)
        .status()
        .unwrap();
    assert!(st.success());
    let r = root.path();
    for f in [
        "usr/local/bin/polecam",
        "etc/systemd/system/polecam.service",
        "etc/polecam/polecam.toml",
        "etc/polecam/polecam.env",
        "etc/udev/rules.d/99-realsense-d455.rules",
    ] {
        assert!(r.join(f).is_file(), "{f} not installed");
    }
    // Each unit's Documentation= page is installed (it names a page in docs/ that exists).
    let documented = |unit: &str| {
        let text = std::fs::read_to_string(r.join(format!("etc/systemd/system/{unit}.service"))).unwrap();
        let url = text.lines().find_map(|l| l.strip_prefix("Documentation=file:///")).expect("a Documentation= line");
        assert!(r.join(url).is_file(), "{unit}.service documents {url}, which is not installed");
    };
    documented("polecam");
    let mut units = vec!["polecam"];
    if what == "both" {
        for f in ["usr/local/bin/moderator", "etc/systemd/system/moderator.service", "etc/moderator/robot.toml"] {
            assert!(r.join(f).is_file(), "{f} not installed");
        }
        let robot = std::fs::read_to_string(r.join("etc/moderator/robot.toml")).unwrap();
        assert!(robot.contains("/var/lib/moderator/moderator.jsonl"), "site log path not set");
        documented("moderator");
        units.push("moderator");
    }
    // A second run keeps the site's edited configs.
    std::fs::write(r.join("etc/polecam/polecam.toml"), "# edited by the site\n").unwrap();
    assert!(Command::new("bash")
        .arg(repo.join("deploy/install.sh"))
        .arg("--root")
        .arg(r)
        .arg(what)
        .status()
        .unwrap()
        .success());
    assert_eq!(std::fs::read_to_string(r.join("etc/polecam/polecam.toml")).unwrap(), "# edited by the site\n");
    if Command::new("systemd-analyze").arg("--version").output().is_ok_and(|o| o.status.success()) {
        for u in units {
            // Point the unit at the binaries inside the temporary root, then verify it.
            let text = std::fs::read_to_string(r.join(format!("etc/systemd/system/{u}.service"))).unwrap();
            let unit = r.join(format!("{u}.service"));
            std::fs::write(&unit, text.replace("/usr/local/bin", &r.join("usr/local/bin").to_string_lossy())).unwrap();
            let out = Command::new("systemd-analyze").args(["verify", "--man=no"]).arg(&unit).output().unwrap();
            assert!(out.status.success(), "systemd-analyze verify {u}: {}", String::from_utf8_lossy(&out.stderr));
        }
    } else {
        eprintln!("systemd-analyze not on this machine: unit syntax not verified");
    }
}
