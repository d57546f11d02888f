//! The safety campaign as CI runs it: 500 randomized scenarios in virtual time through the
//! real decision cycle and codec; none of those within their stated confidence, and none of
//! those whose only excursion is an occlusion of a perceived road user, may see an unsafe PASS. (The 10,000-scenario run and its figures: bench/RESULTS.md.)

use std::path::Path;

use simulation::campaign::{self, CampaignConfig};

#[test]
fn five_hundred_scenarios_without_an_unsafe_pass_within_confidence() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let cfg = CampaignConfig::load(&repo.join("configs/campaign.toml")).unwrap();
    let results = campaign::run_all(&cfg, 500, 1, 2).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let r = campaign::report(&results, 1, 0.0, Some(dir.path())).unwrap();
    assert_eq!(r.scenarios, 500);
    assert_eq!(r.unsafe_pass_scenarios, 0, "unsafe PASS within confidence: {:?}", r.failing);
    assert_eq!(r.unsafe_pass_scenarios_occlusion, 0, "unsafe PASS in occlusion: {:?}", r.failing);
    // CAM errors are Gaussian inside their stated 95 % (5 % of the values outside put a
    // connected scenario beyond confidence), so about one scenario in eighteen is within.
    assert!(
        r.scenarios - r.scenarios_beyond >= 20,
        "too few scenarios within confidence to mean anything: {}",
        r.scenarios - r.scenarios_beyond
    );
    // Every failing scenario (beyond confidence) is written as a replayable file that replays.
    for f in &r.failing {
        let s = campaign::read_scenario(Path::new(f)).unwrap();
        let again = campaign::replay(&s, &cfg, None).unwrap();
        assert!(again.unsafe_pass_s > 0.0, "{f} does not replay its failure");
    }
    let json = serde_json::to_value(&r).unwrap();
    for key in [
        "scenarios",
        "unsafe_pass_scenarios",
        "unsafe_pass_s",
        "unsafe_pass_scenarios_beyond",
        "min_warning_margin_s",
        "p5_warning_margin_s",
        "false_stop_share",
        "availability",
        "availability_oracle",
        "unsafe_pass_per_million_requests",
        "by_excursion",
        "runtime_s",
        "by_condition",
    ] {
        assert!(json.get(key).is_some(), "JSON lacks {key}");
    }
}

#[test]
fn the_shipped_config_is_the_built_in_distribution() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let file = CampaignConfig::load(&repo.join("configs/campaign.toml")).unwrap();
    assert_eq!(serde_json::to_value(&file).unwrap(), serde_json::to_value(CampaignConfig::default()).unwrap());
    let bad = repo.join("target/campaign-bad.toml");
    std::fs::write(&bad, "[traffic]\nspeed_mps = [30.0, 2.0]\n").unwrap();
    let e = CampaignConfig::load(&bad).unwrap_err().to_string();
    assert!(e.contains("traffic.speed_mps") && e.contains("campaign-bad.toml"), "{e}");
}
