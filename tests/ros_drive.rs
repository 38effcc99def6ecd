//! The node driven as Nav2 drives a docking server, from real ROS 2 Jazzy (rclpy on
//! rmw_fastrtps_cpp, tests/ros2/drive.py): the `~/dock` action (feedback, success within 2 cm,
//! cancel → zero within a frame period, stale camera → ABORTED with STALE_INPUT) and the
//! managed-node walk through the lifecycle services. The robot is the simulated camera + base
//! of the demo, on its own participant in this process; drive.py asks for a fresh world, a
//! dead camera or the truth through its stdout, answered on its stdin.
//!
//! Outside tests/run.sh without the ROS 2 venv the tests are skipped with a loud message;
//! inside it (FLOW_DOCKING_NETNS=1) a missing venv is a failure.

mod ros_support;

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use flow_docking::app::demo::{demo_front_offset, demo_world_sized};
use flow_docking::params::Params;
use flow_docking::ros::node::make_context;
use flow_docking::ros::sim_robot::{SimBase, SimConfig, SimShared};
use ros_support::*;

/// The simulated robot, restartable at a new distance.
struct World {
    shared: Arc<SimShared>,
    reset: Mutex<mpsc::Sender<f64>>,
}

impl World {
    fn start(domain: u16) -> Arc<Self> {
        let shared = Arc::new(SimShared::default());
        let (tx, rx) = mpsc::channel::<f64>();
        let s = shared.clone();
        std::thread::spawn(move || {
            let ctx = make_context(domain, true).unwrap();
            let sim = SimBase::new(
                &ctx,
                SimConfig {
                    max_duration: 300.0,
                    ..SimConfig::default()
                },
            )
            .unwrap();
            for distance in rx {
                s.stop.store(false, Ordering::SeqCst);
                s.camera_paused.store(false, Ordering::SeqCst);
                let mut world = demo_world_sized(distance, 320, 240, &Params::default()).unwrap();
                sim.run(world.as_mut(), &s).unwrap();
            }
        });
        Arc::new(Self {
            shared,
            reset: Mutex::new(tx),
        })
    }

    fn answer(&self, line: &str) -> Option<String> {
        let mut it = line.split_whitespace();
        match it.next()? {
            "@reset" => {
                let d: f64 = it.next()?.parse().ok()?;
                self.shared.stop.store(true, Ordering::SeqCst);
                self.reset.lock().unwrap().send(d).ok()?;
                // The new world's first frames reach the node.
                std::thread::sleep(Duration::from_millis(800));
                Some("ok".into())
            }
            "@camera_off" => {
                self.shared.camera_paused.store(true, Ordering::SeqCst);
                Some("ok".into())
            }
            "@truth" => {
                let log = self.shared.log.lock().unwrap();
                let f = log.states.last().or(log.frames.last()).copied();
                Some(f.map_or("nan nan".into(), |f| {
                    format!("{} {}", f.front_distance, f.speed)
                }))
            }
            _ => None,
        }
    }
}

fn ros2_env() -> Option<std::path::PathBuf> {
    let env_sh = repo().join("tests/.venv-ros2/env.sh");
    if env_sh.exists() {
        return Some(env_sh);
    }
    if std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1") {
        panic!(
            "tests/.venv-ros2 is missing inside tests/run.sh (tests/ros2/setup_jazzy.sh failed?)"
        );
    }
    eprintln!(
        "\n\n!!!!!!!! SKIPPED rclpy drive test: no tests/.venv-ros2 (run `bash tests/ros2/setup_jazzy.sh`) !!!!!!!!\n\n"
    );
    None
}

/// Runs drive.py `mode` against a node started with `node_args`; returns its output.
fn drive(mode: &str, domain_slot: u16, node_args: &[&str]) {
    note_dds_isolation();
    let Some(env_sh) = ros2_env() else { return };
    // Domains 210..219 are this file's (domain() gives 110..209, citizen.py 220..229).
    let d = 210 + domain_slot + (domain(0) - 110) % 5;
    let offset = format!(
        "camera_front_offset:={}",
        demo_front_offset(&Params::default())
    );
    let mut args = vec!["-p", "watchdog_timeout:=1.0", "-p", &offset];
    args.extend_from_slice(node_args);
    let mut node = NodeProcess::spawn(d, &args);
    let world = World::start(d);
    let mut script = format!(
        ". {} && exec python {} {mode} --domain {d}",
        env_sh.display(),
        repo().join("tests/ros2/drive.py").display(),
    );
    if std::env::var("FLOW_DOCKING_NETNS").as_deref() != Ok("1") {
        script = format!("export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST && {script}");
    }
    let mut py = Command::new("bash")
        .arg("-c")
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("bash");
    let mut stdin = py.stdin.take().unwrap();
    let mut text = String::new();
    for line in BufReader::new(py.stdout.take().unwrap()).lines() {
        let Ok(line) = line else { break };
        if line.starts_with('@') {
            let a = world.answer(&line).unwrap_or_else(|| "error".into());
            let _ = writeln!(stdin, "{a}");
            let _ = stdin.flush();
        } else {
            println!("{line}");
            text.push_str(&line);
            text.push('\n');
        }
    }
    let status = py.wait().expect("drive.py");
    world.shared.stop.store(true, Ordering::SeqCst);
    let log = node.log_text();
    node.terminate();
    assert!(
        status.success() && text.contains(" 0 failed"),
        "drive.py {mode} failed:\n{text}\n---- node log ----\n{log}"
    );
}

#[test]
fn dock_action_succeeds_cancels_and_aborts_on_a_dead_camera() {
    drive("action", 0, &[]);
}

#[test]
fn lifecycle_walk_from_unconfigured_to_finalized() {
    drive(
        "lifecycle",
        5,
        &["-p", "lifecycle:=true", "-p", "autostart:=true"],
    );
}
