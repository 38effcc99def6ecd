//! DDS-level faults of issue #6, over real DDS with the node as a separate process
//! (`flow_docking run`), a simulated robot (camera + base, [`SimBase`]) in this process and, for
//! the base-driver fault, the base driver as a process of its own (this test binary re-executed,
//! see [`base_driver_peer_process`]).
//!
//! Each scenario asserts: no collision, the robot ends at rest, and a zero command reaches
//! cmd_vel within one watchdog period (`watchdog_timeout`) of the fault becoming unsafe —
//! or, where the node cannot send anything (SIGKILL), that the base's own cmd_vel timeout stops
//! the robot (and, as a control, that a base without one keeps driving). Measured times are
//! printed as `FAULT-ROW` lines (run with `--nocapture`).
//!
//! | scenario | fault | what must happen |
//! |---|---|---|
//! | [`node_sigterm_mid_approach_then_restart`] | SIGTERM to the node | zero reaches the base before the process exits; restarted node idles until ~/start, then docks from rest |
//! | [`node_sigkill_mid_approach_then_restart`] | SIGKILL to the node | nothing can be sent: the base's cmd_vel timeout stops the robot; without it the robot keeps going; a restarted node (autostart) begins a fresh acquisition from rest |
//! | [`base_driver_killed_and_replaced`] | SIGKILL to the base-driver process, new one 1 s later | the new driver gets only the node's current commands (volatile durability: no replay), the node's loop is not stalled by the dead reader, the robot docks |
//! | [`camera_peer_leaves_and_returns`] | the camera participant leaves; a new one joins once the robot is at rest | zero within the watchdog, the node stays aborted (even with autostart) until ~/start |
//! | [`odometry_goes_stale_mid_approach`] | odometry stops (`use_odometry`) | zero within the watchdog (`stale_odometry`); ~/start refused while stale; after it returns a start begins from rest |
//!
//! Time to zero is measured from the fault instant (signal sent, participant dropped, odometry
//! paused) to the zero's arrival at the simulated base. A silent camera or odometry source can
//! only be told from a slow one after `watchdog_timeout`, so those zeros come at the timeout plus
//! the node's 20 ms tick, the base's 33 ms drain and transport; the assertion allows `SLACK`
//! (0.3 s) on top of one watchdog period for a loaded machine. cmd_vel is reliable, *volatile*,
//! keep-last 10: a base driver that (re)joins gets no sample published before it matched
//! (RustDDS announces earlier sequence numbers as GAP), only the node's current commands — the
//! base-driver scenario asserts exactly that from the TwistStamped stamps.
//!
//! DDS safety: `tests/run.sh` runs this inside a private network namespace; every participant
//! is localhost-only in any case, on the private domains of `ros_support::domain`.
//! The scenarios run one at a time (a lock): they measure times on a shared 2-core machine.

mod ros_support;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use flow_docking::app::demo::demo_world_sized;
use flow_docking::msgs;
use flow_docking::params::Params;
use flow_docking::ros::node::make_context;
use flow_docking::ros::sim_robot::{SimBase, SimCamera, SimConfig, SimShared};
use ros_support::*;

/// The node's watchdog in these tests (s): also the largest frame interval it accepts, so it
/// leaves room for a loaded CI machine (default 0.5 s).
const WATCHDOG: f64 = 1.0;
/// Slack on top of one watchdog period for the 20 ms tick, the simulated base's 33 ms command
/// drain and DDS transport on a loaded machine.
const SLACK: f64 = 0.3;
/// The simulated base's own cmd_vel timeout (s), as `SimConfig::default()`.
const BASE_TIMEOUT: f64 = 0.5;

static SERIAL: Mutex<()> = Mutex::new(());

/// Runs of each scenario: `FLOW_DOCKING_FAULT_RUNS` (default 1, what the suite runs; the
/// README's table comes from `FLOW_DOCKING_FAULT_RUNS=6`). Every run must pass.
fn fault_runs() -> u32 {
    std::env::var("FLOW_DOCKING_FAULT_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|n| *n >= 1)
        .unwrap_or(1)
}

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn wd_arg() -> String {
    format!("watchdog_timeout:={WATCHDOG}")
}

fn offset_arg() -> String {
    format!(
        "camera_front_offset:={}",
        flow_docking::app::demo::demo_front_offset(&Params::default())
    )
}

fn wall_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The simulated robot running on its own thread.
struct Sim {
    shared: Arc<SimShared>,
    base: Arc<SimBase>,
    cfg: SimConfig,
    thread: Option<std::thread::JoinHandle<()>>,
    _ctx: ros2_client::Context,
}

impl Sim {
    fn start(domain: u16, distance: f64, cfg: SimConfig) -> Sim {
        let ctx = make_context(domain, true).unwrap();
        let base = Arc::new(SimBase::new(&ctx, cfg.clone()).unwrap());
        let shared = Arc::new(SimShared::default());
        let (b, s) = (base.clone(), shared.clone());
        let thread = std::thread::spawn(move || {
            // 320x240 keeps the estimator's cost (and so the control period) low on a loaded
            // machine.
            let mut world = demo_world_sized(distance, 320, 240, &Params::default()).unwrap();
            b.run(world.as_mut(), &s).unwrap();
        });
        Sim {
            shared,
            base,
            cfg,
            thread: Some(thread),
            _ctx: ctx,
        }
    }

    /// cmd_vel received (arrival, linear.x) after `t`.
    fn cmds_since(&self, t: Instant) -> Vec<(Instant, f64)> {
        let log = self.shared.log.lock().unwrap();
        log.cmds.iter().copied().filter(|(a, _)| *a >= t).collect()
    }

    fn first_zero_since(&self, t: Instant) -> Option<Instant> {
        self.cmds_since(t)
            .iter()
            .find(|(_, v)| *v == 0.0)
            .map(|(a, _)| *a)
    }

    fn moving_cmd_since(&self, t: Instant, v: f64) -> bool {
        self.cmds_since(t).iter().any(|(_, x)| *x > v)
    }

    /// (front distance, speed) of the latest simulation step.
    fn truth(&self) -> (f64, f64) {
        let log = self.shared.log.lock().unwrap();
        log.states
            .last()
            .map_or((f64::NAN, 0.0), |s| (s.front_distance, s.speed))
    }

    /// First step after `t` with the robot at rest.
    fn at_rest_since(&self, t: Instant) -> Option<Instant> {
        let log = self.shared.log.lock().unwrap();
        log.states
            .iter()
            .find(|s| s.published >= t && s.speed.abs() < 1e-3)
            .map(|s| s.published)
    }

    fn min_front(&self) -> f64 {
        let log = self.shared.log.lock().unwrap();
        log.states
            .iter()
            .map(|s| s.front_distance)
            .fold(f64::INFINITY, f64::min)
    }

    /// Waits until the robot moves at 0.25 m/s or more (well into the approach: the law
    /// accelerates gently from rest).
    fn wait_moving(&self, since: Instant, what: &str) {
        let fast = || {
            let log = self.shared.log.lock().unwrap();
            log.states
                .iter()
                .any(|s| s.published >= since && s.speed >= 0.25)
        };
        assert!(
            wait_until(Duration::from_secs(25), fast),
            "not moving ({what}); last truth {:?}",
            self.truth()
        );
    }

    fn wait_at_rest(&self, since: Instant, timeout: f64, what: &str) -> Instant {
        assert!(
            wait_until(Duration::from_secs_f64(timeout), || self
                .at_rest_since(since)
                .is_some()),
            "robot not at rest {timeout} s after {what}: {:?}",
            self.truth()
        );
        self.at_rest_since(since).unwrap()
    }

    fn finish(mut self) -> f64 {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.thread.take() {
            h.join().unwrap();
        }
        let min = self.min_front();
        assert!(min > 0.0, "collided: closest front distance {min:.3} m");
        min
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.thread.take() {
            let _ = h.join();
        }
    }
}

/// Asserts that every command after `t` is zero once the first zero came, and that the first
/// zero came within `max_s` of `t`; returns the delay (s).
fn zero_within(sim: &Sim, t: Instant, max_s: f64, what: &str) -> f64 {
    assert!(
        wait_until(Duration::from_secs_f64(max_s + 2.0), || sim
            .first_zero_since(t)
            .is_some()),
        "no zero cmd_vel after {what}: {:?}",
        sim.cmds_since(t)
    );
    let z = sim.first_zero_since(t).unwrap();
    let delay = z.duration_since(t).as_secs_f64();
    assert!(
        delay <= max_s,
        "zero cmd_vel {delay:.3} s after {what} (limit {max_s:.3} s)"
    );
    delay
}

/// Nothing but zeros on cmd_vel after `t`.
fn only_zeros_since(sim: &Sim, t: Instant, what: &str) {
    let after = sim.cmds_since(t);
    assert!(
        after.iter().all(|(_, v)| *v == 0.0),
        "moved again after {what}: {:?}",
        after.iter().map(|(_, v)| *v).collect::<Vec<_>>()
    );
}

/// The first few commands after `t` start from rest (a fresh acquisition, not a resumed speed).
fn starts_from_rest(sim: &Sim, t: Instant, what: &str) {
    assert!(
        wait_until(Duration::from_secs(10), || sim.cmds_since(t).len() >= 3),
        "no commands after {what}"
    );
    let first: Vec<f64> = sim.cmds_since(t).iter().take(3).map(|(_, v)| *v).collect();
    assert!(
        first.iter().all(|v| *v < 0.1),
        "did not start from rest after {what}: {first:?}"
    );
}

fn row(fault: &str, trials: u32, collisions: u32, time_to_zero: &str, outcome: &str) {
    println!("FAULT-ROW | {fault} | {trials} | {collisions} | {time_to_zero} | {outcome} |");
}

/// Waits until the node reports on ~/status (it hears the camera): a ~/start before the first
/// frame would, rightly, abort on the image watchdog.
fn wait_hearing_camera(probe: &Probe) {
    let mut n = 0;
    assert!(
        wait_until(Duration::from_secs(20), || {
            n += probe.statuses().len();
            n >= 10
        }),
        "the node does not hear the camera"
    );
}

fn wait_state(probe: &Probe, since: Instant, timeout: f64, states: &[&str]) -> Option<String> {
    let mut found = None;
    wait_until(Duration::from_secs_f64(timeout), || {
        for (t, s) in probe.statuses() {
            if t >= since && states.contains(&s.state.as_str()) && found.is_none() {
                found = Some(format!("{} ({})", s.state, s.reason));
            }
        }
        found.is_some()
    });
    found
}

#[test]
fn node_sigterm_mid_approach_then_restart() {
    let _g = serial();
    for run in 1..=fault_runs() {
        println!(
            "node_sigterm_mid_approach_then_restart: run {run} of {}",
            fault_runs()
        );
        node_sigterm_mid_approach_then_restart_once();
    }
}

fn node_sigterm_mid_approach_then_restart_once() {
    note_dds_isolation();
    let d = domain(4);
    let (wd, off) = (wd_arg(), offset_arg());
    let args = ["-p", wd.as_str(), "-p", off.as_str()];
    let mut node = NodeProcess::spawn(d, &args);
    let probe = Probe::new(d, "/flow_docking");
    let sim = Sim::start(d, 3.0, SimConfig::default());

    wait_hearing_camera(&probe);
    let t = Instant::now();
    assert!(probe.start().success, "~/start");
    sim.wait_moving(t, "after ~/start");
    let (_, v_kill) = sim.truth();

    // SIGTERM: the node sends zero before it exits.
    let t_term = Instant::now();
    let status = node.terminate().expect("node exited");
    let t_exit = Instant::now();
    assert!(status.success(), "exit status {status:?}");
    assert!(node.log_text().contains("zero velocity sent"));
    let delay = zero_within(&sim, t_term, WATCHDOG, "SIGTERM");
    let z = sim.first_zero_since(t_term).unwrap();
    // The base logs commands when it drains them (every 33 ms frame).
    assert!(
        z <= t_exit + Duration::from_millis(50),
        "zero arrived {:.3} s after the process exited",
        z.duration_since(t_exit).as_secs_f64()
    );
    std::thread::sleep(Duration::from_millis(200));
    only_zeros_since(&sim, z, "SIGTERM");
    let t_rest = sim.wait_at_rest(t_term, 3.0, "SIGTERM");
    println!(
        "SIGTERM at {v_kill:.3} m/s: zero at the base {delay:.3} s later, process exited after {:.3} s, robot at rest after {:.3} s",
        t_exit.duration_since(t_term).as_secs_f64(),
        t_rest.duration_since(t_term).as_secs_f64()
    );
    drop(node);

    // Restart (no autostart): it hears the camera, reports idle, commands nothing.
    let t_restart = Instant::now();
    let node = NodeProcess::spawn(d, &args);
    let mut idle = 0;
    assert!(
        wait_until(Duration::from_secs(20), || {
            for (t, s) in probe.statuses() {
                assert!(
                    t < t_restart || s.state == "idle",
                    "restarted node not idle: {} ({})",
                    s.state,
                    s.reason
                );
                idle += usize::from(t >= t_restart);
            }
            idle > 30
        }),
        "no ~/status from the restarted node"
    );
    assert!(
        sim.cmds_since(t_restart).is_empty(),
        "restarted node published cmd_vel before ~/start"
    );
    assert!(sim.truth().1.abs() < 1e-3, "robot moved: {:?}", sim.truth());

    // ~/start: a fresh acquisition from rest, docks.
    let t_start = Instant::now();
    assert!(probe.start().success, "~/start after restart");
    starts_from_rest(&sim, t_start, "~/start on the restarted node");
    let end = wait_state(&probe, t_start, 40.0, &["docked", "aborted"]);
    let t_end = Instant::now();
    let rest = sim.wait_at_rest(t_end - Duration::from_millis(500), 3.0, "the end");
    let _ = rest;
    let (front, _) = sim.truth();
    let min = sim.finish();
    println!(
        "restarted node: {end:?}, front {front:.3} m (closest {min:.3} m)",
        end = end.as_deref().unwrap_or("none")
    );
    let end = end.expect("restarted node neither docked nor aborted in 40 s");
    assert!(end.starts_with("docked"), "ended {end}");
    drop(node);
    row(
        "node SIGTERM mid-approach, restarted",
        1,
        0,
        &format!("{delay:.2} s (sent before exit)"),
        &format!("restart idles until ~/start, then {end}"),
    );
}

#[test]
fn node_sigkill_mid_approach_then_restart() {
    let _g = serial();
    for run in 1..=fault_runs() {
        println!(
            "node_sigkill_mid_approach_then_restart: run {run} of {}",
            fault_runs()
        );
        node_sigkill_mid_approach_then_restart_once();
    }
}

fn node_sigkill_mid_approach_then_restart_once() {
    note_dds_isolation();
    let d = domain(5);
    let (wd, off) = (wd_arg(), offset_arg());
    let args = [
        "-p",
        wd.as_str(),
        "-p",
        off.as_str(),
        "-p",
        "autostart:=true",
    ];
    let mut node = NodeProcess::spawn(d, &args);
    let sim = Sim::start(d, 3.5, SimConfig::default());
    sim.wait_moving(Instant::now() - Duration::from_secs(60), "autostart");

    // SIGKILL: nothing can be sent; the base's own cmd_vel timeout stops the robot.
    let (_, v_kill) = sim.truth();
    let t_kill = Instant::now();
    node.child.kill().unwrap();
    node.child.wait().unwrap();
    let t_rest = sim.wait_at_rest(t_kill, BASE_TIMEOUT + 2.0, "SIGKILL");
    let rest_s = t_rest.duration_since(t_kill).as_secs_f64();
    let late: Vec<f64> = sim
        .cmds_since(t_kill + Duration::from_millis(60))
        .iter()
        .map(|(_, v)| *v)
        .collect();
    assert!(
        late.is_empty(),
        "commands after SIGKILL (from where?): {late:?}"
    );
    // The last command the base got was the moving one: only its timeout stopped it.
    let last = sim.cmds_since(t_kill - Duration::from_secs(1));
    let last_v = last.last().map_or(f64::NAN, |(_, v)| *v);
    assert!(last_v > 0.05, "last command before SIGKILL {last_v}");
    assert!(
        rest_s <= BASE_TIMEOUT + 1.0,
        "base stopped {rest_s:.3} s after SIGKILL"
    );
    println!(
        "SIGKILL at {v_kill:.3} m/s: last command {last_v:.3} m/s, no zero possible; base timeout {BASE_TIMEOUT} s → robot at rest after {rest_s:.3} s"
    );
    drop(node);

    // Restart with autostart: a fresh acquisition from rest.
    let t_restart = Instant::now();
    let mut node = NodeProcess::spawn(d, &args);
    starts_from_rest(&sim, t_restart, "restart with autostart");
    sim.wait_moving(t_restart, "restart with autostart");

    // Control: a base *without* a cmd_vel timeout keeps driving after SIGKILL.
    sim.shared
        .cmd_timeout_disabled
        .store(true, Ordering::SeqCst);
    let (_, v2) = sim.truth();
    let t_kill2 = Instant::now();
    node.child.kill().unwrap();
    node.child.wait().unwrap();
    std::thread::sleep(Duration::from_secs_f64(1.0));
    let (front2, v_after) = sim.truth();
    println!(
        "control, base without cmd_vel timeout: SIGKILL at {v2:.3} m/s, 1.0 s later still {v_after:.3} m/s, {front2:.2} m from the wall"
    );
    assert!(
        v_after > 0.5 * v2 && v_after > 0.05,
        "a base without timeout stopped by itself? {v_after}"
    );
    sim.shared
        .cmd_timeout_disabled
        .store(false, Ordering::SeqCst);
    let t_en = Instant::now();
    sim.wait_at_rest(t_en, BASE_TIMEOUT + 2.0, "re-enabling the base timeout");
    let _ = t_kill2;
    let min = sim.finish();
    println!("closest front distance {min:.3} m");
    drop(node);
    row(
        "node SIGKILL mid-approach, restarted (autostart)",
        1,
        0,
        &format!(
            "— (nothing can be sent); base cmd_vel timeout {BASE_TIMEOUT} s: at rest after {rest_s:.2} s"
        ),
        "at rest by the base's timeout (without it: still moving 1 s later); restart begins from rest",
    );
}

/// The base-driver peer process and what it reported (READY time, commands).
struct DriverPeer {
    child: Child,
    ready: Arc<Mutex<Option<(Instant, f64)>>>,
    /// (arrival at the driver: wall time, linear.x, header stamp)
    cmds: Arc<Mutex<Vec<(f64, f64, f64)>>>,
}

impl DriverPeer {
    /// The base driver as a process of its own: this test binary, re-executed to run
    /// [`base_driver_peer_process`]; every command it prints is injected into the simulated base.
    fn spawn(domain: u16, shared: Arc<SimShared>) -> DriverPeer {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "base_driver_peer_process",
                "--exact",
                "--ignored",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("FLOW_DOCKING_DRIVER_DOMAIN", domain.to_string())
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn the base-driver peer");
        let out = child.stdout.take().unwrap();
        let ready = Arc::new(Mutex::new(None));
        let cmds = Arc::new(Mutex::new(Vec::new()));
        let (r, c) = (ready.clone(), cmds.clone());
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if let Some(i) = line.find("READY ") {
                    let w: f64 = line[i + 6..].trim().parse().unwrap_or(f64::NAN);
                    *r.lock().unwrap() = Some((Instant::now(), w));
                } else if let Some(i) = line.find("CMD ") {
                    let f: Vec<f64> = line[i + 4..]
                        .split_whitespace()
                        .filter_map(|x| x.parse().ok())
                        .collect();
                    if let [v, stamp, recv] = f[..] {
                        shared.inject_cmd(Instant::now(), v, Some(stamp));
                        c.lock().unwrap().push((recv, v, stamp));
                    }
                }
            }
        });
        DriverPeer { child, ready, cmds }
    }

    fn wait_ready(&self) -> (Instant, f64) {
        assert!(
            wait_until(Duration::from_secs(15), || self
                .ready
                .lock()
                .unwrap()
                .is_some()),
            "base-driver peer not ready"
        );
        self.ready.lock().unwrap().unwrap()
    }
}

impl Drop for DriverPeer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The base-driver peer process (run by [`DriverPeer::spawn`], not by itself): subscribes
/// cmd_vel (TwistStamped, reliable, volatile — as the simulated base) on its own participant
/// and prints every command with its arrival wall time.
#[test]
#[ignore = "helper process of base_driver_killed_and_replaced"]
fn base_driver_peer_process() {
    use std::io::Write;
    let Ok(d) = std::env::var("FLOW_DOCKING_DRIVER_DOMAIN") else {
        return;
    };
    let d: u16 = d.parse().unwrap();
    let ctx = make_context(d, true).unwrap();
    let mut node = ctx
        .new_node(
            ros2_client::NodeName::new("/", "sim_base_driver").unwrap(),
            ros2_client::NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .unwrap();
    let rq = flow_docking::ros::qos::reliable_output();
    let sub = node
        .create_subscription::<msgs::TwistStamped>(
            &flow_docking::ros::node::topic::<msgs::TwistStamped>(&node, "/cmd_vel", &rq).unwrap(),
            Some(rq),
        )
        .unwrap();
    let mut out = std::io::stdout();
    writeln!(out, "\nREADY {}", wall_now()).unwrap();
    out.flush().unwrap();
    loop {
        while let Ok(Some((m, _))) = sub.take() {
            writeln!(
                out,
                "\nCMD {} {} {}",
                m.twist.linear.x,
                m.header.stamp.as_secs(),
                wall_now()
            )
            .unwrap();
        }
        out.flush().unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The first end state (docked / aborted, with its reason) among `statuses` stamped at or
/// before `wall` (s, wall clock).
fn probe_end_before(statuses: &[(Instant, msgs::DockingStatus)], wall: f64) -> Option<String> {
    statuses
        .iter()
        .filter(|(_, s)| s.header.stamp.as_secs() <= wall)
        .find(|(_, s)| s.state == "docked" || s.state == "aborted")
        .map(|(_, s)| format!("{} ({})", s.state, s.reason))
}

#[test]
fn base_driver_killed_and_replaced() {
    let _g = serial();
    for run in 1..=fault_runs() {
        println!(
            "base_driver_killed_and_replaced: run {run} of {}",
            fault_runs()
        );
        base_driver_killed_and_replaced_once();
    }
}

fn base_driver_killed_and_replaced_once() {
    note_dds_isolation();
    let d = domain(6);
    let (wd, off) = (wd_arg(), offset_arg());
    let node = NodeProcess::spawn(
        d,
        &[
            "-p",
            wd.as_str(),
            "-p",
            off.as_str(),
            "-p",
            "enable_stamped_cmd_vel:=true",
        ],
    );
    let probe = Probe::new(d, "/flow_docking");
    let sim = Sim::start(
        d,
        2.8,
        SimConfig {
            subscribe_cmd_vel: false,
            stamped: true,
            ..SimConfig::default()
        },
    );
    let driver1 = DriverPeer::spawn(d, sim.shared.clone());
    driver1.wait_ready();
    wait_hearing_camera(&probe);
    let t = Instant::now();
    assert!(probe.start().success, "~/start");
    sim.wait_moving(t, "after ~/start");

    // SIGKILL the driver: its reader lingers in the node's discovery until its lease expires.
    let (_, v_kill) = sim.truth();
    let t_kill = Instant::now();
    drop(driver1);
    let mut statuses = probe.statuses();
    std::thread::sleep(Duration::from_secs(1));
    let t_rest = sim.at_rest_since(t_kill);
    let driver2 = DriverPeer::spawn(d, sim.shared.clone());
    let (ready_at, ready_wall) = driver2.wait_ready();
    let outage = ready_at.duration_since(t_kill).as_secs_f64();
    let last_before = sim
        .cmds_since(t_kill - Duration::from_secs(1))
        .iter()
        .filter(|(a, _)| *a <= t_kill)
        .last()
        .map_or(f64::NAN, |(_, v)| *v);

    let end = {
        let mut found = None;
        wait_until(Duration::from_secs(40), || {
            for s in probe.statuses() {
                if (s.1.state == "docked" || s.1.state == "aborted") && found.is_none() {
                    found = Some(format!("{} ({})", s.1.state, s.1.reason));
                }
                statuses.push(s);
            }
            found.is_some()
        });
        found
    };
    std::thread::sleep(Duration::from_millis(500));
    statuses.extend(probe.statuses());
    sim.wait_at_rest(Instant::now() - Duration::from_millis(400), 3.0, "the end");
    let (front, _) = sim.truth();
    let cmds2 = driver2.cmds.lock().unwrap().clone();
    let min = sim.finish();

    // The new driver heard only current commands: none stamped before it joined (volatile
    // durability; a transient-local writer would have replayed its last 10).
    // A node that already ended (e.g. aborted: a static image while commanding motion may read
    // as a τ jump, implausible_tau) sends nothing more: the new driver then hears nothing and
    // the robot stays at rest. Otherwise the new driver must get current commands.
    let end_early = probe_end_before(&statuses, ready_wall);
    assert!(
        !cmds2.is_empty()
            || end_early
                .as_deref()
                .is_some_and(|e| e.starts_with("aborted")),
        "the new driver received nothing, and the node had not aborted ({end_early:?})"
    );
    assert!(
        end_early.is_none() || cmds2.iter().all(|c| c.1 == 0.0),
        "motion commanded after the node ended ({end_early:?}): {cmds2:?}"
    );
    let stale: Vec<_> = cmds2.iter().filter(|c| c.2 < ready_wall - 0.005).collect();
    assert!(stale.is_empty(), "replayed commands: {stale:?}");
    let age_max = flow_docking::stats::max_or_nan(cmds2.iter().map(|c| c.0 - c.2));
    assert!(
        age_max < 0.2,
        "a command {age_max:.3} s old reached the new driver"
    );
    let first_delay = cmds2.first().map_or(f64::NAN, |c| c.0 - ready_wall);
    // The node's control loop kept running while its reliable cmd_vel writer had a dead reader:
    // it publishes ~/status for every frame it processes (the newest when several queued), so a
    // stall shows as a gap between the frame stamps of consecutive statuses.
    let (w0, w1) = (
        wall_now() - t_kill.elapsed().as_secs_f64(),
        ready_wall + 2.0,
    );
    let mut during: Vec<f64> = statuses
        .iter()
        .map(|(_, s)| s.header.stamp.as_secs())
        .filter(|st| *st >= w0 && *st <= w1)
        .collect();
    during.sort_by(f64::total_cmp);
    let gap = flow_docking::stats::max_or_nan(during.windows(2).map(|w| w[1] - w[0]));
    let states_during: std::collections::BTreeSet<String> = statuses
        .iter()
        .filter(|(_, s)| (w0..=ready_wall).contains(&s.header.stamp.as_secs()))
        .map(|(_, s)| format!("{} ({})", s.state, s.reason))
        .collect();
    println!(
        "base driver SIGKILLed at {v_kill:.3} m/s; robot at rest after {:?} s (base timeout); new driver after {outage:.2} s, its first command {first_delay:.3} s after joining ({:.3} m/s; last before the kill {last_before:.3} m/s), {} commands, oldest {age_max:.3} s, none replayed; ~/status during the outage {states_during:?}, {} messages, largest gap {gap:.3} s; end {end:?}, front {front:.3} m (closest {min:.3} m)",
        t_rest.map(|t| t.duration_since(t_kill).as_secs_f64()),
        cmds2.first().map_or(f64::NAN, |c| c.1),
        cmds2.len(),
        during.len()
    );
    assert!(
        during.len() > 30 && gap < 0.5 * WATCHDOG,
        "node loop stalled: {} statuses, gap {gap:.3} s",
        during.len()
    );
    let end = end.expect("neither docked nor aborted in 40 s");
    assert!(
        end.starts_with("docked") || end.starts_with("aborted"),
        "ended {end}"
    );
    drop(node);
    row(
        "base-driver peer SIGKILLed mid-approach, new one 1 s later",
        1,
        0,
        &format!(
            "— (base stops by its timeout: {:.2} s); new driver: first current command {first_delay:.2} s after joining, 0 replayed",
            t_rest.map_or(f64::NAN, |t| t.duration_since(t_kill).as_secs_f64())
        ),
        &end,
    );
}

#[test]
fn camera_peer_leaves_and_returns() {
    let _g = serial();
    for run in 1..=fault_runs() {
        println!(
            "camera_peer_leaves_and_returns: run {run} of {}",
            fault_runs()
        );
        camera_peer_leaves_and_returns_once();
    }
}

fn camera_peer_leaves_and_returns_once() {
    note_dds_isolation();
    let d = domain(7);
    let (wd, off) = (wd_arg(), offset_arg());
    // autostart: the camera returning must not restart motion even so.
    let node = NodeProcess::spawn(
        d,
        &[
            "-p",
            wd.as_str(),
            "-p",
            off.as_str(),
            "-p",
            "autostart:=true",
        ],
    );
    let probe = Probe::new(d, "/flow_docking");
    let sim = Sim::start(
        d,
        3.0,
        SimConfig {
            camera_own_participant: Some((d, true)),
            ..SimConfig::default()
        },
    );
    sim.wait_moving(Instant::now() - Duration::from_secs(60), "autostart");

    // The camera participant leaves the graph.
    let (_, v_leave) = sim.truth();
    let t_leave = Instant::now();
    let cam = sim.base.replace_camera(None);
    drop(cam);
    let delay = zero_within(&sim, t_leave, WATCHDOG + SLACK, "the camera left");
    let z = sim.first_zero_since(t_leave).unwrap();
    let why = wait_state(&probe, t_leave, 3.0, &["aborted", "idle", "docked"]);
    sim.wait_at_rest(t_leave, WATCHDOG + 3.0, "the camera left");

    // It returns (a new participant): the node hears it, stays aborted, commands nothing.
    std::thread::sleep(Duration::from_millis(500));
    let t_back = Instant::now();
    let new_cam = SimCamera::own_participant(d, true, &sim.cfg).unwrap();
    let _ = sim.base.replace_camera(Some(new_cam));
    let mut heard = 0;
    wait_until(Duration::from_secs(3), || {
        for (t, s) in probe.statuses() {
            if t >= t_back {
                assert_ne!(
                    s.state, "approaching",
                    "motion restarted when the camera returned"
                );
                heard += 1;
            }
        }
        false
    });
    assert!(
        heard > 20,
        "the node did not hear the returned camera ({heard})"
    );
    only_zeros_since(&sim, z, "the camera returned");
    assert!(
        sim.truth().1.abs() < 1e-3,
        "robot moving: {:?}",
        sim.truth()
    );

    // Only ~/start moves it again, from rest.
    let t_start = Instant::now();
    assert!(probe.start().success, "~/start after the camera returned");
    starts_from_rest(&sim, t_start, "~/start after the camera returned");
    assert!(
        wait_until(Duration::from_secs(5), || sim
            .moving_cmd_since(t_start, 0.03)),
        "not moving after ~/start with the camera back"
    );
    let t_stop = Instant::now();
    assert!(probe.stop().success);
    let stop_delay = zero_within(&sim, t_stop, 0.5, "~/stop");
    sim.wait_at_rest(t_stop, 3.0, "~/stop");
    let min = sim.finish();
    println!(
        "camera left at {v_leave:.3} m/s: zero at the base {delay:.3} s later (watchdog {WATCHDOG} s), node {why:?}; returned: {heard} statuses in 3 s, no motion; ~/start moved it from rest, ~/stop zero after {stop_delay:.3} s; closest {min:.3} m"
    );
    let why = why.unwrap_or_default();
    assert!(
        why.contains("stale_image"),
        "node state after the camera left: {why}"
    );
    drop(node);
    row(
        "camera peer leaves mid-approach, returns 0.5 s after the stop",
        1,
        0,
        &format!("{delay:.2} s"),
        "aborted (stale_image); no motion when it returns (autostart on) until ~/start",
    );
}

#[test]
fn odometry_goes_stale_mid_approach() {
    let _g = serial();
    for run in 1..=fault_runs() {
        println!(
            "odometry_goes_stale_mid_approach: run {run} of {}",
            fault_runs()
        );
        odometry_goes_stale_mid_approach_once();
    }
}

fn odometry_goes_stale_mid_approach_once() {
    note_dds_isolation();
    let d = domain(8);
    let (wd, off) = (wd_arg(), offset_arg());
    let node = NodeProcess::spawn(
        d,
        &[
            "-p",
            wd.as_str(),
            "-p",
            off.as_str(),
            "-p",
            "use_odometry:=true",
        ],
    );
    let probe = Probe::new(d, "/flow_docking");
    let sim = Sim::start(
        d,
        3.0,
        SimConfig {
            publish_odometry: true,
            ..SimConfig::default()
        },
    );
    wait_hearing_camera(&probe);
    // The node needs odometry before ~/start succeeds (it arrives with the first frames).
    let t = Instant::now();
    let mut ok = false;
    wait_until(Duration::from_secs(20), || {
        ok = probe.start().success;
        ok
    });
    assert!(ok, "~/start refused with odometry flowing");
    sim.wait_moving(t, "after ~/start");

    let (_, v_stale) = sim.truth();
    let t_stale = Instant::now();
    sim.shared.odom_paused.store(true, Ordering::SeqCst);
    let delay = zero_within(&sim, t_stale, WATCHDOG + SLACK, "odometry stopped");
    let z = sim.first_zero_since(t_stale).unwrap();
    let why = wait_state(&probe, t_stale, 3.0, &["aborted", "idle", "docked"]);
    sim.wait_at_rest(t_stale, 3.0, "odometry stopped");
    // /diagnostics say why (issue 15: "say what is wrong").
    let said = wait_until(Duration::from_secs(4), || {
        probe
            .diagnostics()
            .iter()
            .flat_map(|a| a.status.iter())
            .any(|s| s.message.contains("stale_odometry") || s.message.contains("no odometry"))
    });
    assert!(said, "/diagnostics do not say that the odometry stopped");

    // While stale, ~/start is refused: no motion.
    let r = probe.start();
    assert!(
        !r.success && r.message.contains("stale_odometry"),
        "~/start with stale odometry: {} {}",
        r.success,
        r.message
    );
    std::thread::sleep(Duration::from_millis(300));
    only_zeros_since(&sim, z, "~/start with stale odometry");

    // Odometry back: a start begins from rest (the last measured speed was forgotten and the
    // fresh odometry says 0).
    sim.shared.odom_paused.store(false, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(300));
    let t_start = Instant::now();
    assert!(probe.start().success, "~/start with odometry back");
    starts_from_rest(&sim, t_start, "~/start with odometry back");
    assert!(
        wait_until(Duration::from_secs(5), || sim
            .moving_cmd_since(t_start, 0.03)),
        "not moving after ~/start with odometry back"
    );
    let t_stop = Instant::now();
    assert!(probe.stop().success);
    sim.wait_at_rest(t_stop, 3.0, "~/stop");
    let min = sim.finish();
    let log = node.log_text();
    println!(
        "odometry stopped at {v_stale:.3} m/s: zero at the base {delay:.3} s later (watchdog {WATCHDOG} s), node {why:?}; ~/start refused while stale ({}); closest {min:.3} m",
        r.message
    );
    let why = why.unwrap_or_default();
    assert!(
        why.contains("stale_odometry"),
        "node after odometry stopped: {why}"
    );
    assert!(
        log.contains("no odometry on /odom"),
        "no warning logged:\n{log}"
    );
    drop(node);
    row(
        "odometry stale mid-approach (use_odometry)",
        1,
        0,
        &format!("{delay:.2} s"),
        "aborted (stale_odometry), warning logged; ~/start refused until odometry returns",
    );
}
