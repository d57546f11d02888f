//! `configs/reference-polecam.toml` holds every section and key of the pole's config, and
//! cannot drift from the code: it loads as a config (unknown keys refused, required keys
//! given), and with its optional keys uncommented (`v2x::problems::with_optional_keys`) it writes every key the config's serde types
//! declare (`v2x::problems::keys_missing_from`, which reads the field lists serde's derive
//! hands the deserializer). A key added to a config struct without the reference fails here.
//! `polecam check` passes on it. The robot's reference is checked the same way in
//! `crates/moderator-cli/tests/reference_config.rs`.

mod common;

#[test]
fn the_pole_reference_loads_and_names_every_key_the_code_has() {
    let path = common::repo().join("configs/reference-polecam.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    if let Err(e) = polecam::config::Config::load(&path) {
        panic!("configs/reference-polecam.toml does not load as it is: {e}");
    }
    let full = v2x::problems::with_optional_keys(&text);
    let missing = v2x::problems::keys_missing_from::<polecam::config::ConfigFile>(&full)
        .unwrap_or_else(|e| panic!("configs/reference-polecam.toml with its optional keys uncommented: {e}"));
    assert!(
        missing.is_empty(),
        "keys the code has and configs/reference-polecam.toml does not (add each with its default, unit and why):\n  {}",
        missing.join("\n  ")
    );
}

#[test]
fn polecam_check_passes_on_the_reference() {
    let out = common::polecam()
        .args(["check", "--config"])
        .arg(common::repo().join("configs/reference-polecam.toml"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "polecam check on the reference failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
