//! The moderator on a real ROS 1 graph: `tests/ros/rosbridge.sh` starts roscore and
//! rosbridge_websocket (rosbridge_suite from ../shared/interop) on 127.0.0.1 and checks the
//! gestures of the seed run on a rospy subscriber, ROS pose and merge inputs (CAMs decoded with
//! asn1tools), and a rosbridge restart. The script installs the Debian ROS packages it needs.

use std::path::Path;
use std::process::Command;

#[test]
fn moderator_on_a_real_ros_graph() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = Command::new("bash")
        .arg(repo.join("tests/ros/rosbridge.sh"))
        .args(["--moderator", env!("CARGO_BIN_EXE_moderator")])
        .output()
        .expect("bash runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(out.status.success(), "ROS rig failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
}
