//! CI's short fuzz pass: 20,000 random + mutated inputs per parser, 0 panics allowed; and the
//! proof that the harness does find panics, on the `geonetworking` crate's own decoder (which
//! `v2x` replaced on receive because of them). The ≥ 10⁶-per-parser run is `bench/fuzz.sh`.

use std::process::Command;

fn run(args: &[&str]) -> (bool, serde_json::Value, String) {
    let dir = tempfile_dir();
    let json = dir.join("fuzz.json");
    let out = Command::new(env!("CARGO_BIN_EXE_fuzz-decoders"))
        .args(args)
        .arg("--json")
        .arg(&json)
        .output()
        .expect("fuzz-decoders runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let report =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap_or_else(|e| panic!("{e}; stderr:\n{stderr}")))
            .unwrap();
    (out.status.success(), report, stderr)
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("fuzz-short-{}-{:?}", std::process::id(), std::thread::current().id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn every_parser_survives_twenty_thousand_hostile_inputs() {
    let (ok, report, stderr) = run(&["--inputs", "20000", "--seed", "7"]);
    let targets = report["targets"].as_array().unwrap();
    let names: Vec<&str> = targets.iter().map(|t| t["target"].as_str().unwrap()).collect();
    for want in [
        "secured-gn",
        "gn",
        "btp",
        "datagram",
        "cpm",
        "cam",
        "denm",
        "merge",
        "polecam-config",
        "calibration",
        "robot-config",
        "gps-csv",
    ] {
        assert!(names.contains(&want), "target {want} missing from {names:?}");
    }
    for t in targets {
        assert_eq!(t["panics"], 0, "{}: {stderr}", t["target"]);
        assert_eq!(t["inputs"], 20000);
        // The inputs reach deep: some mutants still parse, most do not.
        let accepted = t["accepted"].as_u64().unwrap();
        assert!(accepted > 0 && accepted < 20000, "{}: {accepted} accepted", t["target"]);
    }
    assert!(ok, "{stderr}");
}

#[test]
fn the_harness_finds_the_panics_of_the_geonetworking_crates_decoder() {
    let (ok, report, _) = run(&["--inputs", "20000", "--only", "geonetworking-crate"]);
    assert!(!ok, "exit status must say panics were found");
    let panics = report["targets"][0]["panics"].as_u64().unwrap();
    assert!(panics > 0, "the reference decoder is known to panic on mutated GN frames");
}
