//! Files mirroring the code must not drift from it: `msgs/msg/DockingStatus.msg` (field by
//! field `msgs::DockingStatus`, CDR is positional), and `config/flow_docking.yaml` must load
//! through the node's own `--params-file` path (its content is checked by tests/params_docs.rs).

use flow_docking::msgs::DockingStatus;
use flow_docking::params::Params;
use flow_docking::ros::args::RosArgs;

fn repo(p: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

#[test]
fn config_yaml_loads_through_ros_args() {
    let path = repo("config/flow_docking.yaml");
    let args: Vec<String> = ["--ros-args", "--params-file", path.to_str().unwrap()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let a = RosArgs::parse(
        &args,
        &|_| None,
        Params {
            gain: 42.0,
            ..Params::default()
        },
    )
    .unwrap();
    assert_eq!(a.params, Params::default());
}

/// (name, ROS type) of every field of the .msg file, comments and blank lines skipped.
fn msg_fields(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty())
        .map(|l| {
            let mut it = l.split_whitespace();
            let t = it.next().unwrap().to_string();
            (it.next().expect("field name").to_string(), t)
        })
        .collect()
}

/// The ROS type a serialised field value implies (our struct uses only these shapes).
fn ros_type(v: &serde_yaml::Value) -> &'static str {
    use serde_yaml::Value as Y;
    match v {
        Y::Bool(_) => "bool",
        Y::String(_) => "string",
        Y::Number(n) if n.is_u64() => "uint32",
        Y::Number(_) => "float64",
        Y::Sequence(_) => "float64[]",
        Y::Mapping(_) => "std_msgs/Header",
        _ => "?",
    }
}

#[test]
fn docking_status_msg_matches_the_struct_field_by_field() {
    let text = std::fs::read_to_string(repo("msgs/msg/DockingStatus.msg")).unwrap();
    let msg = msg_fields(&text);
    // Integers as integers, floats with a fraction, one patch value: the YAML shape of each
    // field then tells its type. serde_yaml keeps the struct's field order.
    let s = DockingStatus {
        valid_vectors: 3,
        total_vectors: 4,
        divergence: 0.5,
        patch_divergence: vec![0.5],
        ..Default::default()
    };
    let y = serde_yaml::to_value(&s).unwrap();
    let fields: Vec<(String, String)> = y
        .as_mapping()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.as_str().unwrap().to_string(), ros_type(v).to_string()))
        .collect();
    assert_eq!(
        msg, fields,
        "msgs/msg/DockingStatus.msg and src/msgs.rs::DockingStatus differ"
    );
}

/// `run`, `replay` and `simulate` read parameters with one parser (ros::args): a robot-wide
/// file's unknown keys are warned about with a near miss and ignored, files and `-p` apply in
/// command-line order, a bad value is refused with its reason.
#[test]
fn replay_reads_parameters_by_the_nodes_rules() {
    let dir = std::env::temp_dir().join(format!("flow_docking_rules_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let robot = dir.join("robot.yaml");
    std::fs::write(
        &robot,
        "/**:\n  ros__parameters:\n    gian: 0.3\n    wheel_radius: 0.1\n    gain: 0.4\n",
    )
    .unwrap();
    let bag = repo("tests/fixtures/bags/mcap_rgb8");
    let csv = dir.join("out.csv");
    let replay = |extra: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_flow_docking"))
            .arg("replay")
            .arg(&bag)
            .args(["--quiet", "--no-timing", "--max-frames", "3", "--csv"])
            .arg(&csv)
            .args(extra)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let r = robot.display().to_string();
    // The file's gain, then -p: the later wins; unknown keys only warned about.
    let (ok, err) = replay(&["--ros-args", "--params-file", &r, "-p", "gain:=0.2"]);
    assert!(ok, "{err}");
    assert!(
        err.contains("'gian'") && err.contains("did you mean 'gain'"),
        "{err}"
    );
    assert!(err.contains("wheel_radius"), "{err}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert!(!rows.is_empty());
    // -p before the file: the file wins (command-line order, as rcl).
    let (ok, err) = replay(&["--ros-args", "-p", "gain:=-3", "--params-file", &r]);
    assert!(
        !ok,
        "an out-of-range -p must be refused even if a later file sets it: {err}"
    );
    assert!(err.contains("out of range"), "{err}");
    let (ok, err) = replay(&["--ros-args", "-p", "gain:=abc"]);
    assert!(!ok && err.contains("gain"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
