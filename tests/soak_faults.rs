//! The soak under faults, the 2-minute case of CI (issue 43; `bash bench/soak.sh --minutes 60`
//! is the long one): the pole, a live robot and mosquitto at real time, the left camera's
//! footage carrying a frozen stream, a black frame run, a half cover and a 2° pan every
//! minute, the wall clock stepped by 1 s each minute (libfaketime), the OBU unreachable in the
//! first minute and the broker killed in the second
//! (bench/soak_faults.py, which judges from the units' public outputs only). Each fault is
//! detected and recovered without a restart, the robot does not show SAFE while the camera
//! that watches its zone cannot see, no CPM cycle is missed outside the link faults, and the
//! recording stopped with SIGTERM reads to its end with Foxglove's reader.

mod common;

use std::process::Command;

#[test]
fn two_minutes_of_faults_each_detected_and_recovered_with_the_robot_stopped_while_blind() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let moderator = repo.join("target/release/moderator");
    assert!(moderator.is_file(), "{}: built by cargo test --release --workspace", moderator.display());
    let out = Command::new("python3")
        .arg(repo.join("bench/soak_faults.py"))
        .args(["--minutes", "2", "--json", "--polecam", env!("CARGO_BIN_EXE_polecam")])
        .arg("--moderator")
        .arg(&moderator)
        .env("POLECAM_ASSETS", common::assets())
        .output()
        .expect("python3");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the soak failed:\n{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}:\n{stderr}"));
    eprintln!("{r:#}");
    // The bounds (0.5 s for a frozen or black stream, 2 s for a half cover and a pan),
    // plus what judging from outside adds: the 0.25 s poll and the loop origin's estimate.
    let bounds = [("frozen", 1.0), ("black", 1.0), ("half cover", 2.5), ("pan 2 deg", 2.5)];
    for (fault, bound) in bounds {
        let occ = r["faults"][fault].as_array().unwrap();
        assert!(occ.len() >= 2, "{fault}: {occ:?}");
        for o in occ {
            let (d, c) = (o["detect_s"].as_f64(), o["recover_s"].as_f64());
            assert!(d.is_some_and(|d| d <= bound), "{fault}: detected after {d:?} s");
            assert!(c.is_some_and(|c| c <= bound), "{fault}: recovered after {c:?} s");
            // A camera that cannot see its stretch leaves the robot's approach open: STOP.
            if fault != "half cover" {
                assert_eq!(o["robot_stop_share"].as_f64(), Some(1.0), "{fault}: the robot showed SAFE while blind");
            }
        }
    }
    for link in ["obu", "broker"] {
        let occ = r["faults"][link].as_array().unwrap();
        assert_eq!(occ.len(), 1, "{link}: {occ:?}");
        let (d, c) = (occ[0]["detect_s"].as_f64(), occ[0]["recover_s"].as_f64());
        assert!(d.is_some_and(|d| d <= 1.0), "{link}: detected after {d:?} s");
        assert!(c.is_some_and(|c| c <= 5.0), "{link}: recovered after {c:?} s");
    }
    // A 1 s step of the wall clock each minute (libfaketime re-reads its offset once a
    // second): seen within the 2 s after it takes effect.
    let steps = r["faults"]["clock step"].as_array().unwrap();
    assert_eq!(steps.len(), 2, "{steps:?}");
    for s in steps {
        let d = s["detect_s"].as_f64();
        assert!(d.is_some_and(|d| d <= 3.0), "a clock step seen after {d:?} s");
    }
    // No fault beyond those injected, on either camera (the right one's footage is unaltered).
    assert_eq!(r["false_alarms"], 0, "raised: {}", r["image_faults_raised"]);
    assert_eq!(r["cpm_cycles_missed_outside_link_faults"], 0);
    assert_eq!(r["pole_ran_to_the_end"], true);
    assert_eq!(r["pole_exit"], 0);
    assert_eq!(r["recording"]["readable"], true, "{}", r["recording"]);
}
