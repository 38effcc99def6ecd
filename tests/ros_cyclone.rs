//! Interop with an independent DDS implementation: a Python peer on Eclipse Cyclone DDS
//! (tests/peers/cyclone_camera_base.py, PyPI cyclonedds 11.0.1) is the robot — it publishes
//! sensor_msgs/Image (640×480 rgb8, 30 Hz) + CameraInfo with ROS 2 type names and XCDR1,
//! integrates the cmd_vel (geometry_msgs/TwistStamped) it receives from `flow_docking run`,
//! and decodes our ~/tau and ~/status (flow_docking_msgs/msg/DockingStatus built from the .msg
//! file). Values are checked, not just counts.
//!
//! Needs the venv `tests/run.sh` creates (its python in FLOW_DOCKING_PYTHON). Outside
//! tests/run.sh without the venv the test is skipped with a loud message; inside it
//! (FLOW_DOCKING_NETNS=1) a missing venv is a failure.

mod ros_support;

use std::process::{Command, Stdio};

use flow_docking::ros::node::median_p99;
use ros_support::*;

fn python() -> Option<String> {
    if let Ok(p) = std::env::var("FLOW_DOCKING_PYTHON") {
        return Some(p);
    }
    let venv = repo().join("tests/.venv/bin/python");
    venv.exists().then(|| venv.display().to_string())
}

fn num(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or(f64::NAN)
}

#[test]
fn cyclone_camera_and_base_dock_with_the_node() {
    note_dds_isolation();
    let Some(py) = python() else {
        if std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1") {
            panic!(
                "FLOW_DOCKING_PYTHON unset inside tests/run.sh: the Cyclone DDS venv is missing"
            );
        }
        eprintln!(
            "\n\n!!!!!!!! SKIPPED cyclone interop test: no tests/.venv (run `bash tests/run.sh`, which installs cyclonedds==11.0.1) !!!!!!!!\n\n"
        );
        return;
    };
    let d = domain(2);
    let node = NodeProcess::spawn(
        d,
        &[
            "-p",
            "enable_stamped_cmd_vel:=true",
            "-p",
            "autostart:=true",
            "-p",
            "cmd_vel_frame_id:=base_footprint",
        ],
    );
    let out = Command::new(&py)
        .arg(repo().join("tests/peers/cyclone_camera_base.py"))
        .args([
            "--domain",
            &d.to_string(),
            "--distance",
            "2.0",
            "--duration",
            "40",
            "--stamped",
            "--loopback",
        ])
        .arg("--msg")
        .arg(repo().join("msgs/msg/DockingStatus.msg"))
        .stderr(Stdio::inherit())
        .output()
        .expect("run the Cyclone peer");
    assert!(
        out.status.success(),
        "Cyclone peer failed: {:?}",
        out.status
    );
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("peer JSON report");
    let log_path = node.log.clone();
    drop(node);
    let node_log = std::fs::read_to_string(&log_path).unwrap_or_default();

    let frames = rep["frames"].as_array().unwrap();
    let cmds = rep["cmds"].as_array().unwrap();
    let taus = rep["taus"].as_array().unwrap();
    let statuses = rep["statuses"].as_array().unwrap();
    let final_z = rep["final_z"].as_f64().unwrap();
    println!(
        "cyclone peer: {} frames (render {:.1} ms), {} cmd_vel, {} tau, {} status; final camera distance {final_z:.3} m",
        frames.len(),
        rep["render_ms_median"].as_f64().unwrap_or(f64::NAN),
        cmds.len(),
        taus.len(),
        statuses.len()
    );
    assert!(frames.len() > 60, "peer published too few frames");
    assert!(
        !cmds.is_empty(),
        "no cmd_vel reached the Cyclone peer (type names / QoS / XCDR1?)"
    );
    assert!(
        statuses.len() >= 10,
        "~/status not decoded by Cyclone with the .msg layout"
    );

    // TwistStamped content: our frame id, a current stamp, pure forward motion.
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    for c in cmds {
        assert_eq!(c["frame_id"], "base_footprint");
        assert!(
            (num(c, "stamp") - wall).abs() < 120.0,
            "stamp {} not current",
            num(c, "stamp")
        );
        assert_eq!(num(c, "wz"), 0.0);
    }
    // Accelerate, then decelerate to zero, without touching the wall.
    let v: Vec<f64> = cmds.iter().map(|c| num(c, "v")).collect();
    let (ipk, vpk) = v
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |a, (i, x)| if x > a.1 { (i, x) } else { a });
    println!("cmd_vel peak {vpk:.3} m/s at #{ipk} of {}", v.len());
    assert!(
        vpk > 0.05 && ipk > 5 && ipk + 5 < v.len(),
        "no accelerate-then-decelerate profile"
    );
    assert_eq!(*v.last().unwrap(), 0.0, "last command not zero");
    let end = statuses
        .iter()
        .rev()
        .find(|s| s["state"] != "approaching")
        .map(|s| format!("{} ({})", s["state"], s["reason"]));
    println!("end state {end:?}, camera {final_z:.3} m from the wall");
    // README (4 runs, 2026-12-21): docked (standoff_reached), camera 4.1–4.5 cm from the wall
    // for the 5 cm stand-off; asserted: docked, within ±2 cm.
    assert!(
        end.as_deref().is_some_and(|e| e.contains("docked")),
        "ended {end:?}"
    );
    assert!(
        (final_z - 0.05).abs() <= 0.02,
        "stopped {final_z:.3} m from the wall for a 0.05 m stand-off"
    );

    // The status decoded by Cyclone carries the values: τ against the peer's truth (by stamp).
    let mut rel = Vec::new();
    for s in statuses.iter().filter(|s| s["state"] == "approaching") {
        let stamp = num(s, "stamp");
        if let Some(f) = frames
            .iter()
            .find(|f| (num(f, "stamp") - stamp).abs() < 1e-6)
        {
            let (z, vel) = (num(f, "z"), num(f, "v"));
            let tau = num(s, "tau");
            if vel > 0.05 && tau.is_finite() && z / vel < 30.0 {
                rel.push((tau - z / vel).abs() / (z / vel));
            }
        }
        assert_eq!(
            num(s, "divergence_ref"),
            flow_docking::params::Params::default().divergence_ref
        );
        if num(s, "tau").is_finite() {
            // A frame with an estimate says where τ came from and carries its flow statistics,
            // and the patches of a patch estimate.
            let source = s["tau_source"].as_str().unwrap_or("");
            assert!(
                ["field", "foe", "centre", "prediction"].contains(&source),
                "{s}"
            );
            assert!(s["total_vectors"].as_u64().unwrap() > 0, "{s}");
            if source == "foe" || source == "centre" {
                assert!(s["n_patches"].as_u64().unwrap() > 0, "{s}");
            }
        }
    }
    let (m, p) = median_p99(&rel);
    println!(
        "tau (decoded by Cyclone) vs truth: {} frames, median relative error {:.1} %, p99 {:.1} %",
        rel.len(),
        100.0 * m,
        100.0 * p
    );
    // README (4 runs): median 0.6–0.7 % over ~240 frames; asserted < 2 % over ≥ 150 frames.
    assert!(
        rel.len() >= 150 && m < 0.02,
        "tau error median {m:.3} over {} frames",
        rel.len()
    );
    // Latency at 640x480 rgb8 30 Hz from a foreign camera: frame written (Cyclone) → ~/status
    // read (Cyclone), both on the peer's clock; ~/status follows cmd_vel, so this bounds the
    // cmd_vel latency from above, DDS transport both ways included. The node's own figure
    // (image arrival → cmd_vel published) is in its shutdown log line.
    let mut lat = Vec::new();
    for s in statuses {
        let stamp = num(s, "stamp");
        if let Some(f) = frames
            .iter()
            .find(|f| (num(f, "stamp") - stamp).abs() < 1e-6)
        {
            lat.push((num(s, "t") - num(f, "t")) * 1e3);
        }
    }
    let (lm, lp) = median_p99(&lat);
    println!(
        "640x480 rgb8 30 Hz, Cyclone camera: frame written -> ~/status read: median {lm:.1} ms, p99 {lp:.1} ms ({} frames)",
        lat.len()
    );
    if let Some(line) = node_log.lines().find(|l| l.contains("latency median")) {
        println!("node: {}", line.split("shutdown: ").nth(1).unwrap_or(line));
    }
    // ~/tau carries every valid estimate; on approach nearly all are finite and positive (at
    // rest, after the dock, τ is rightly infinite or negative: those are not counted).
    let t_end = statuses
        .iter()
        .filter(|s| s["state"] != "approaching" && s["state"] != "idle")
        .map(|s| num(s, "t"))
        .fold(f64::INFINITY, f64::min);
    let tau_vals: Vec<f64> = taus
        .iter()
        .filter(|t| num(t, "t") < t_end)
        .map(|t| num(t, "tau"))
        .collect();
    let good = tau_vals
        .iter()
        .filter(|t| t.is_finite() && **t > 0.0)
        .count();
    assert!(
        good * 10 >= tau_vals.len() * 9,
        "{good} of {} ~/tau values finite and positive",
        tau_vals.len()
    );
}
