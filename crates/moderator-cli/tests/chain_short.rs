//! The chain as CI runs it: one short generated scene (9 s) through the real `polecam run`
//! (wizard calibration from noisy GPS points, real time, CPMs over UDP) into a live
//! `moderator run`, scored against the generator's trajectories by bench/chain/run.py — the
//! same scorer as `bash bench/chain.sh` (its figures: bench/RESULTS.md). It lives with the
//! `moderator` binary it drives; `cargo test --workspace` builds `polecam` beside it.

use std::path::Path;
use std::process::Command;

#[test]
fn a_short_scene_through_the_whole_chain() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let repo = repo.as_path();
    let moderator = Path::new(env!("CARGO_BIN_EXE_moderator"));
    for bin in [moderator, &repo.join("target/release/polecam")] {
        assert!(bin.is_file(), "{} is built by `cargo test --release --workspace`", bin.display());
    }
    let python = repo.join(".venv/bin/python");
    assert!(python.is_file(), "scripts/setup.sh makes the venv");
    let out = Command::new(&python)
        .args(["bench/chain/run.py", "--scenes", "2", "--frames", "225", "--json", "--out", "target/chain-ci"])
        .current_dir(repo)
        .env("ORT_DYLIB_PATH", std::env::var("ORT_DYLIB_PATH").expect("scripts/test.sh sets ORT_DYLIB_PATH"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "bench/chain/run.py failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let last = stdout.lines().last().expect("a JSON line");
    let r: serde_json::Value = serde_json::from_str(last).unwrap_or_else(|e| panic!("{e}: {last}"));
    let s = &r["per_scene"][0];
    // The robot decided every 100 ms through the scene and heard the pole's CPMs.
    assert!(s["cycles"].as_u64().unwrap() >= 80, "{s}");
    assert!(s["cpms"].as_u64().unwrap() >= 30, "{s}");
    assert!(r["capture_to_decision_ms_p99"].as_f64().is_some(), "{r}");
    // The scene is a real test: a robot that never stops would show PASS into a threat.
    assert!(r["unsafe_pass_s_if_never_stop"].as_f64().unwrap() > 1.0, "{r}");
    // And this robot does not.
    assert_eq!(r["unsafe_pass_s"].as_f64().unwrap(), 0.0, "{r}");
    // The robot recorded itself (`moderator run --record`): `moderator replay` feeds the
    // recorded inputs to a fresh decision core and every cycle decides as it did live.
    let (cycles, identical) = (s["replay_cycles"].as_u64().unwrap(), s["replay_identical"].as_u64().unwrap());
    assert!(cycles >= 80 && identical == cycles && s["replay_ok"] == true, "{s}");
}
