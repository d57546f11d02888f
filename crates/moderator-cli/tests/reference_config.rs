//! `configs/reference-robot.toml` holds every section and key of the robot's config and
//! cannot drift from the code: it loads as a config (unknown keys refused, required keys
//! given), with its optional keys uncommented it writes every key the config's serde types
//! declare (`v2x::problems::keys_missing_from`), and `moderator check` passes on it. The
//! pole's reference is checked the same way in the root's `tests/reference_configs.rs`.

use std::path::PathBuf;
use std::process::Command;

fn reference() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/reference-robot.toml")
}

#[test]
fn the_robot_reference_loads_and_names_every_key_the_code_has() {
    if let Err(e) = moderator::config::RobotConfig::load(&reference()) {
        panic!("configs/reference-robot.toml does not load as it is: {e}");
    }
    let text = std::fs::read_to_string(reference()).unwrap();
    let missing =
        v2x::problems::keys_missing_from::<moderator::config::RobotConfig>(&v2x::problems::with_optional_keys(&text))
            .unwrap_or_else(|e| panic!("configs/reference-robot.toml with its optional keys uncommented: {e}"));
    assert!(
        missing.is_empty(),
        "keys the code has and configs/reference-robot.toml does not (add each with its default, unit and why):\n  {}",
        missing.join("\n  ")
    );
}

#[test]
fn moderator_check_passes_on_the_reference() {
    let out =
        Command::new(env!("CARGO_BIN_EXE_moderator")).args(["check", "--config"]).arg(reference()).output().unwrap();
    assert!(
        out.status.success(),
        "moderator check on the reference failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
