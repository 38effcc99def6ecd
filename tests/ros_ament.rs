//! The node's ament package (`launch_scripts/ament/flow_docking`) built by colcon with ROS 2
//! Jazzy's ament_cmake (PyPI wheels, tests/ros2/setup_jazzy.sh), installed as `ros2 run` and
//! `ros2 launch` find it: the executable in lib/flow_docking/, the launch file and the params
//! YAML in share/flow_docking/, the package in the ament index — looked up with
//! ament_index_python as ros2run does, and run. (ros2cli and launch_ros have no wheels: the
//! lookup is made the way they make it.)
//!
//! cargo is not run by colcon here (`-DFLOW_DOCKING_CARGO=true`: this test's own cargo holds
//! the build lock); the package installs the binary this test was built with.

mod ros_support;

use std::process::Command;

use ros_support::*;

#[test]
fn colcon_builds_the_node_package_and_ros2_run_finds_it() {
    let env_sh = repo().join("tests/.venv-ros2/env.sh");
    if !env_sh.exists() {
        if std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1") {
            panic!(
                "tests/.venv-ros2 is missing inside tests/run.sh (tests/ros2/setup_jazzy.sh failed?)"
            );
        }
        eprintln!(
            "\n\n!!!!!!!! SKIPPED ament package test: no tests/.venv-ros2 (run `bash tests/ros2/setup_jazzy.sh`) !!!!!!!!\n\n"
        );
        return;
    }
    let bin = std::path::PathBuf::from(env!("CARGO_BIN_EXE_flow_docking"));
    let target_dir = bin.parent().unwrap().parent().unwrap();
    let ws = std::env::temp_dir().join(format!("flow_docking_ament_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&ws);
    std::fs::create_dir_all(&ws).unwrap();
    let script = format!(
        r#"set -e
. {env}
cd {ws}
export COLCON_HOME={ws}/colcon_home
colcon --log-base log build --merge-install --base-paths {pkg} --build-base build \
  --install-base install --event-handlers console_direct+ \
  --cmake-args -DBUILD_TESTING=OFF -DFLOW_DOCKING_CARGO=true -DFLOW_DOCKING_TARGET_DIR={target}
. install/local_setup.sh
# What `ros2 run flow_docking flow_docking` does: the package prefix from the ament index,
# then lib/<package>/<executable>.
exe=$(python -c 'from ament_index_python.packages import get_package_prefix; import os; print(os.path.join(get_package_prefix("flow_docking"), "lib", "flow_docking", "flow_docking"))')
echo "EXE $exe"
"$exe" --version
"$exe" run --help >/dev/null
share=$(python -c 'from ament_index_python.packages import get_package_share_directory as g; print(g("flow_docking"))')
echo "SHARE $share"
test -f "$share/launch/dock.launch.py"
test -f "$share/config/flow_docking.yaml"
test -f "$share/package.xml"
echo AMENT-OK
"#,
        env = env_sh.display(),
        ws = ws.display(),
        pkg = repo().join("launch_scripts/ament/flow_docking").display(),
        target = target_dir.display(),
    );
    let out = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .output()
        .expect("bash");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success() && text.contains("AMENT-OK"),
        "colcon build of the node package or the ros2-run lookup failed:\n{text}"
    );
    let exe = text
        .lines()
        .find_map(|l| l.strip_prefix("EXE "))
        .expect("EXE line");
    assert!(
        exe.ends_with("install/lib/flow_docking/flow_docking"),
        "{exe}"
    );
    // The installed binary is the one this test was built with.
    assert_eq!(
        std::fs::read(exe).unwrap(),
        std::fs::read(&bin).unwrap(),
        "installed binary differs from {}",
        bin.display()
    );
    // The installed parameters file is the repository's.
    let yaml = ws.join("install/share/flow_docking/config/flow_docking.yaml");
    assert_eq!(
        std::fs::read_to_string(yaml).unwrap(),
        std::fs::read_to_string(repo().join("config/flow_docking.yaml")).unwrap()
    );
    let _ = std::fs::remove_dir_all(&ws);
}
