//! The node as a ROS 2 citizen, checked by real ROS 2 Jazzy: rclpy on rmw_fastrtps_cpp (PyPI
//! wheels installed by tests/ros2/setup_jazzy.sh, which `tests/run.sh` runs) drives
//! tests/ros2/citizen.py against `flow_docking run -r __ns:=/robot1`: /rosout under the
//! logger name robot1.flow_docking, /parameter_events on an accepted change (and none on a
//! refused one), the default topics moved by the namespace, no ROS_DISTRO warning.
//!
//! Outside tests/run.sh without the ROS 2 venv the test is skipped with a loud message;
//! inside it (FLOW_DOCKING_NETNS=1) a missing venv is a failure.

mod ros_support;

use std::process::Command;

use ros_support::*;

#[test]
fn rclpy_sees_rosout_parameter_events_and_namespaced_topics() {
    note_dds_isolation();
    let env_sh = repo().join("tests/.venv-ros2/env.sh");
    if !env_sh.exists() {
        if std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1") {
            panic!(
                "tests/.venv-ros2 is missing inside tests/run.sh (tests/ros2/setup_jazzy.sh failed?)"
            );
        }
        eprintln!(
            "\n\n!!!!!!!! SKIPPED rclpy citizen test: no tests/.venv-ros2 (run `bash tests/ros2/setup_jazzy.sh`) !!!!!!!!\n\n"
        );
        return;
    }
    // A domain of its own (the other DDS tests use 110..209).
    let d = 220 + domain(0) % 10;
    let mut script = format!(
        ". {} && exec python {} --node {} --domain {d}",
        env_sh.display(),
        repo().join("tests/ros2/citizen.py").display(),
        env!("CARGO_BIN_EXE_flow_docking"),
    );
    if std::env::var("FLOW_DOCKING_NETNS").as_deref() != Ok("1") {
        script = format!("export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST && {script}");
    }
    let out = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .output()
        .expect("bash");
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success() && text.contains(" 0 failed"),
        "citizen.py failed:\n{text}"
    );
}
