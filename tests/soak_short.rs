//! The short soak of CI: the left recording looped past its end (905 frames) as fast as
//! possible; memory, descriptors, queues, tracker and object table stay flat. The long run
//! (≥ 50 000 frames) is a benchmark: bench/RESULTS.md.

mod common;

#[test]
fn looping_the_demo_video_stays_flat() {
    let out = common::polecam()
        .args(["soak", "--camera", "left", "--frames", "960", "--config"])
        .arg(common::repo().join("configs/demo.toml"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(r["flat"], true, "{r}");
    assert_eq!(r["frames_total"], 960, "every frame processed across the loop: {r}");
    assert!(r["max_queue_depth"].as_u64().unwrap() <= r["queue_capacity"].as_u64().unwrap());
}
