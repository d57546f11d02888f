//! `moderator sumo` as CI runs it: one short seed of the closed loop with Eclipse SUMO on the
//! site of configs/robot.toml (the full sweep: bench/RESULTS.md). SUMO's own devices judge it:
//! its SSM conflicts and collision detection, its waiting times.

use std::path::Path;
use std::process::Command;

#[test]
fn one_short_seed_in_sumo_against_the_baselines() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = repo.join("target/sumo-ci");
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(env!("CARGO_BIN_EXE_moderator"))
        .args([
            "sumo",
            "--site",
            "configs/robot.toml",
            "--demand",
            "400",
            "--seeds",
            "1",
            "--duration-s",
            "240",
            "--json",
            "--out",
        ])
        .arg(&out)
        .current_dir(&repo)
        .output()
        .expect("the moderator binary runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "moderator sumo failed (is SUMO installed? scripts/setup.sh):\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let last = stdout.lines().last().expect("a JSON line");
    let r: serde_json::Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {last}"));
    // Every run finished (SUMO 1.15's SSM device can abort on an assertion: such a run is
    // listed, not hidden).
    assert_eq!(r["failed_runs"].as_array().map(Vec::len), Some(0), "{}", r["failed_runs"]);
    let level = &r["by_demand"][0];
    for gate in [level, &level["baseline_no_robot"], &level["baseline_signal"], &level["never_stop"]] {
        for key in ["conflicts_on_pass", "collisions", "wait_mean_s", "wait_p95_s", "interventions_per_h", "merges"] {
            assert!(gate.get(key).is_some(), "{key} missing in {gate}");
        }
    }
    // The measurement sees an unsafe gate: one that always shows PASS to drivers who trust it
    // causes conflicts or collisions in four minutes of 400 veh/h each way.
    let never = &level["never_stop"];
    assert!(never["conflicts_on_pass"].as_u64().unwrap() + never["collisions"].as_u64().unwrap() > 0, "{never}");
    // The robot let side-road traffic through, stopped it when it had to, and every merge it
    // allowed was free of conflicts and collisions.
    assert!(level["merges"].as_u64().unwrap() > 0 && level["interventions_per_h"].as_f64().unwrap() > 0.0, "{level}");
    assert_eq!((level["conflicts_on_pass"].as_u64(), level["collisions"].as_u64()), (Some(0), Some(0)), "{level}");
    assert_eq!(r["collisions"].as_u64(), Some(0));
    // The site acceptance report and its plot are written.
    for f in ["REPORT.md", "sumo.png", "sumo.json", "worst.json", "network/site.net.xml"] {
        assert!(out.join(f).is_file(), "{f} in {}", out.display());
    }
}
