//! End to end over real DDS between processes: `flow_docking run` (child process) ←→ a
//! simulated camera + base (this process, its own participant) ←→ a probe participant
//! (subscriptions and service calls, like `ros2 topic echo` / `ros2 service call` /
//! `ros2 param set`).
//!
//! Checks: cmd_vel accelerates then decelerates toward the wall without collision; ~/tau and
//! ~/status τ close to the simulator's truth; a run-time `set_parameters` of divergence_ref is
//! applied from the next frames and a bad value refused with its reason (old value kept);
//! zero velocity on ~/stop, on a dead camera (watchdog) and on SIGTERM; latency image arrival
//! → cmd_vel published measured (printed; run with --nocapture).

mod ros_support;

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use flow_docking::app::demo::demo_world_sized;
use flow_docking::msgs;
use flow_docking::params::Params;
use flow_docking::ros::node::{make_context, median_p99};
use flow_docking::ros::sim_robot::{SimBase, SimConfig, SimShared};
use ros_support::*;

/// The simulated camera + base on its own participant and thread.
fn start_sim(
    domain: u16,
    distance: f64,
    stamped: bool,
) -> (Arc<SimShared>, std::thread::JoinHandle<()>) {
    start_sim_with(
        domain,
        distance,
        SimConfig {
            stamped,
            max_duration: 90.0,
            ..SimConfig::default()
        },
    )
}

fn start_sim_with(
    domain: u16,
    distance: f64,
    cfg: SimConfig,
) -> (Arc<SimShared>, std::thread::JoinHandle<()>) {
    let shared = Arc::new(SimShared::default());
    let s = shared.clone();
    let h = std::thread::spawn(move || {
        let ctx = make_context(domain, true).unwrap();
        let sim = SimBase::new(&ctx, cfg).unwrap();
        // 320x240 keeps the estimator's cost (and so the control period) low on a loaded CI machine;
        // the 640x480 30 Hz figures come from the Cyclone test.
        let mut world = demo_world_sized(distance, 320, 240, &Params::default()).unwrap();
        sim.run(world.as_mut(), &s).unwrap();
    });
    (shared, h)
}

/// Commands logged after an event must reach zero and stay there. The base logs commands when it
/// drains them (every frame period), so one or two already in flight may precede the zero.
fn assert_settles_to_zero(after: &[f64], what: &str) {
    let first_zero = after
        .iter()
        .position(|v| *v == 0.0)
        .unwrap_or_else(|| panic!("no zero cmd_vel after {what}: {after:?}"));
    assert!(
        first_zero <= 2,
        "{first_zero} non-zero commands after {what}: {after:?}"
    );
    assert!(
        after[first_zero..].iter().all(|v| *v == 0.0),
        "moved again after {what}: {after:?}"
    );
}

fn cmds_since(shared: &SimShared, t: Instant) -> Vec<f64> {
    shared
        .log
        .lock()
        .unwrap()
        .cmds
        .iter()
        .filter(|(a, _)| *a >= t)
        .map(|(_, v)| *v)
        .collect()
}

#[test]
fn docks_over_dds_with_runtime_parameters() {
    note_dds_isolation();
    let d = domain(0);
    // watchdog_timeout (also the largest frame interval the supervisor accepts) relaxed for a
    // loaded CI machine, where a frame may take a few hundred ms to process.
    // The simulated robot's bumper is `demo_front_offset` ahead of its camera: the node measures
    // the stand-off from there (left at 0 the robot docked with its camera, bumper on the wall).
    let offset = format!(
        "camera_front_offset:={}",
        flow_docking::app::demo::demo_front_offset(&Params::default())
    );
    let node = NodeProcess::spawn(d, &["-p", "watchdog_timeout:=1.5", "-p", &offset]);
    let probe = Probe::new(d, "/flow_docking");
    let (sim, sim_thread) = start_sim(d, 2.0, false);
    let mut statuses: Vec<(Instant, msgs::DockingStatus)> = Vec::new();

    // The node hears the camera and reports, but stays idle: no cmd_vel before ~/start.
    assert!(
        wait_until(Duration::from_secs(20), || {
            statuses.extend(probe.statuses());
            statuses.len() > 10
        }),
        "no ~/status from the node"
    );
    assert!(statuses.iter().all(|(_, s)| s.state == "idle"));
    assert!(
        sim.log.lock().unwrap().cmds.is_empty(),
        "idle node must not publish cmd_vel"
    );

    // Run-time parameters through the standard services.
    let r = probe.set_double("divergence_ref", 0.8);
    assert!(r.successful, "divergence_ref refused: {}", r.reason);
    assert_eq!(probe.get_double("divergence_ref"), 0.8);
    let r = probe.set_double("divergence_ref", -1.0);
    assert!(
        !r.successful && r.reason.contains("out of range"),
        "bad value accepted or no reason: {:?}",
        r.reason
    );
    assert_eq!(probe.get_double("divergence_ref"), 0.8, "old value kept");
    let r = probe.set_bool("autostart", true);
    assert!(
        !r.successful && r.reason.contains("read-only"),
        "{}",
        r.reason
    );
    let t_set = Instant::now();
    assert!(
        wait_until(Duration::from_secs(5), || {
            statuses.extend(probe.statuses());
            statuses
                .iter()
                .any(|(t, s)| *t > t_set && s.divergence_ref == 0.8)
        }),
        "new D_ref not applied to the following frames"
    );

    // Dock.
    let r = probe.start();
    assert!(r.success, "~/start: {}", r.message);
    let t_start = Instant::now();
    let docked = wait_until(Duration::from_secs(45), || {
        statuses.extend(probe.statuses());
        statuses
            .iter()
            .any(|(t, s)| *t > t_start && (s.state == "docked" || s.state == "aborted"))
    });
    std::thread::sleep(Duration::from_millis(500));
    statuses.extend(probe.statuses());
    let taus = probe.taus();
    let diags = probe.diagnostics();
    sim.stop.store(true, Ordering::SeqCst);
    sim_thread.join().unwrap();
    let log = sim.log.lock().unwrap();
    let last = *log.frames.last().unwrap();
    let final_state = statuses
        .last()
        .map(|(_, s)| format!("{} ({})", s.state, s.reason))
        .unwrap();
    println!(
        "final: front {:.3} m, camera {:.3} m from the wall, state {final_state}",
        last.front_distance, last.camera_distance
    );
    assert!(
        docked,
        "did not finish docking in 45 s; last state {final_state}"
    );
    assert!(final_state.starts_with("docked"), "ended {final_state}");
    assert!(last.front_distance > 0.0, "collided");
    assert!(
        last.camera_distance < 0.6,
        "stopped too far: camera {:.2} m from the wall",
        last.camera_distance
    );

    // cmd_vel: rises from rest to a peak, then falls to exactly zero.
    let v: Vec<f64> = log.cmds.iter().map(|(_, v)| *v).collect();
    let (ipk, vpk) = v
        .iter()
        .copied()
        .enumerate()
        .fold((0, 0.0), |a, (i, x)| if x > a.1 { (i, x) } else { a });
    println!(
        "cmd_vel: {} messages, peak {vpk:.3} m/s at #{ipk}, last {:.3}",
        v.len(),
        v.last().unwrap()
    );
    assert!(vpk > 0.05, "never moved");
    assert!(
        ipk > 5 && ipk + 5 < v.len(),
        "no acceleration or no deceleration phase"
    );
    assert!(
        v[..3].iter().all(|x| *x < 0.5 * vpk),
        "did not start from rest"
    );
    assert_eq!(*v.last().unwrap(), 0.0, "last command not zero");
    let before_stop: Vec<f64> = v.iter().copied().filter(|x| *x > 0.0).collect();
    assert!(
        *before_stop.last().unwrap() < 0.5 * vpk,
        "did not decelerate before stopping"
    );

    // τ against the truth, matched by frame stamp.
    let mut rel = Vec::new();
    for (_, s) in statuses
        .iter()
        .filter(|(_, s)| s.state == "approaching" && s.tau.is_finite())
    {
        let stamp = s.header.stamp.as_secs();
        if let Some(f) = log.frames.iter().find(|f| (f.stamp - stamp).abs() < 1e-6)
            && f.speed > 0.05
            && f.tau() < 30.0
        {
            rel.push((s.tau - f.tau()).abs() / f.tau());
        }
    }
    let (med_rel, p99_rel) = median_p99(&rel);
    println!(
        "tau vs truth: {} frames, median relative error {:.1} %, p99 {:.1} %",
        rel.len(),
        100.0 * med_rel,
        100.0 * p99_rel
    );
    // A loaded machine processes only some frames (the newest when several queued up).
    assert!(rel.len() >= 10, "too few comparable frames ({})", rel.len());
    assert!(med_rel < 0.25, "tau median relative error {med_rel:.3}");
    // ~/tau is NaN while there is no estimate (at rest before the first flow, after docking).
    let good = taus.iter().filter(|t| t.is_finite() && **t > 0.0).count();
    assert!(
        taus.len() >= 10 && good * 10 >= taus.len() * 9,
        "~/tau: {good} of {} finite and positive",
        taus.len()
    );

    // Latency: frame published (sim) → ~/status heard (probe); ~/status is published right
    // after cmd_vel, so this bounds the cmd_vel latency from above, transport both ways included.
    let mut lat = Vec::new();
    for (t, s) in &statuses {
        let stamp = s.header.stamp.as_secs();
        if let Some(f) = log.frames.iter().find(|f| (f.stamp - stamp).abs() < 1e-6) {
            lat.push(t.duration_since(f.published).as_secs_f64() * 1e3);
        }
    }
    let (m, p) = median_p99(&lat);
    println!(
        "640x480 rgb8 30 Hz: frame published -> ~/status received: median {m:.2} ms, p99 {p:.2} ms ({} frames)",
        lat.len()
    );
    let internal = diags
        .iter()
        .rev()
        .flat_map(|d| d.status.iter())
        .find_map(|s| {
            let g = |k: &str| {
                s.values
                    .iter()
                    .find(|kv| kv.key == k)
                    .map(|kv| kv.value.clone())
            };
            Some((g("latency_median_ms")?, g("latency_p99_ms")?))
        });
    println!("node-internal image arrival -> cmd_vel published (last diagnostics): {internal:?}");
    assert!(!diags.is_empty(), "no /diagnostics");
    // The diagnostics say which estimate the law acted on and what the field fit saw.
    let last = diags
        .last()
        .and_then(|d| d.status.first())
        .expect("a status");
    let value = |k: &str| {
        last.values
            .iter()
            .find(|kv| kv.key == k)
            .map(|kv| kv.value.clone())
    };
    println!(
        "diagnostics: tau_source {:?}, field {:?}",
        value("tau_source"),
        value("field")
    );
    assert!(
        value("tau_source").is_some(),
        "/diagnostics without tau_source"
    );
    assert!(
        value("field").is_some_and(|f| f.contains("vectors on the target")),
        "/diagnostics without the field fit: {:?}",
        value("field")
    );
    drop(node);
}

#[test]
fn zero_velocity_on_stop_watchdog_and_shutdown() {
    note_dds_isolation();
    let d = domain(1);
    // Also exercises remapping over DDS: namespace, node name, and the relative default names
    // (which the namespace moves to /robot1/...) remapped to the simulator's absolute ones.
    let mut node = NodeProcess::spawn(
        d,
        &[
            "-p",
            "watchdog_timeout:=1.5",
            "-p",
            "divergence_ref:=0.3",
            "-r",
            "__ns:=/robot1",
            "-r",
            "__node:=dock",
            "-r",
            "cmd_vel:=/base/cmd_vel",
            "-r",
            "camera/image_raw:=/camera/image_raw",
            "-r",
            "camera/camera_info:=/camera/camera_info",
        ],
    );
    let probe = Probe::new(d, "/robot1/dock");
    let (sim, sim_thread) = start_sim_with(
        d,
        6.0,
        SimConfig {
            cmd_topic: "/base/cmd_vel".into(),
            max_duration: 90.0,
            ..SimConfig::default()
        },
    );
    let moving = |since: Instant| cmds_since(&sim, since).iter().any(|v| *v > 0.02);

    // The node must hear the camera before ~/start (a start with no frame yet is, rightly,
    // aborted by the image watchdog; building the simulated world can take seconds under load).
    assert!(
        wait_until(Duration::from_secs(20), || !probe.statuses().is_empty()),
        "no ~/status from the node"
    );
    // ~/stop while moving → a zero command, then nothing but zeros.
    let t = Instant::now();
    assert!(probe.start().success);
    assert!(
        wait_until(Duration::from_secs(10), || moving(t)),
        "not moving after ~/start"
    );
    let r = probe.stop();
    let t_stop = Instant::now();
    assert!(r.success, "~/stop: {}", r.message);
    std::thread::sleep(Duration::from_millis(500));
    assert_settles_to_zero(&cmds_since(&sim, t_stop), "~/stop");

    // Camera dies while moving → watchdog zero within timeout (+ tick + transport).
    let t = Instant::now();
    assert!(probe.start().success);
    assert!(
        wait_until(Duration::from_secs(10), || moving(t)),
        "not moving after 2nd ~/start"
    );
    sim.camera_paused.store(true, Ordering::SeqCst);
    let t_dead = Instant::now();
    assert!(
        wait_until(Duration::from_secs(4), || cmds_since(&sim, t_dead)
            .contains(&0.0)),
        "no zero cmd_vel after the camera died"
    );
    let first_zero = sim
        .log
        .lock()
        .unwrap()
        .cmds
        .iter()
        .find(|(a, v)| *a >= t_dead && *v == 0.0)
        .unwrap()
        .0;
    let delay = first_zero.duration_since(t_dead).as_secs_f64();
    println!("watchdog: zero cmd_vel {delay:.3} s after the last frame (timeout 1.5 s)");
    assert!(delay < 1.5 + 0.5, "watchdog too slow: {delay:.3} s");
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        cmds_since(&sim, first_zero).iter().all(|v| *v == 0.0),
        "moved again with a dead camera"
    );

    // Camera back, dock again, SIGTERM → zero velocity and a clean exit.
    sim.camera_paused.store(false, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(300));
    let t = Instant::now();
    assert!(probe.start().success);
    assert!(
        wait_until(Duration::from_secs(10), || moving(t)),
        "not moving after 3rd ~/start"
    );
    let t_term = Instant::now();
    let status = node.terminate().expect("node exited");
    assert!(
        status.success(),
        "node exit status {status:?}\n{}",
        node.log_text()
    );
    std::thread::sleep(Duration::from_millis(200));
    assert_settles_to_zero(&cmds_since(&sim, t_term), "SIGTERM");
    assert!(node.log_text().contains("zero velocity sent"));
    sim.stop.store(true, Ordering::SeqCst);
    sim_thread.join().unwrap();
}

#[test]
fn use_sim_time_follows_clock_topic() {
    // /clock as rosgraph_msgs/Clock drives the node's time (its /diagnostics stamps).
    note_dds_isolation();
    let d = domain(3);
    let _node = NodeProcess::spawn(
        d,
        &["-p", "use_sim_time:=true", "-p", "diagnostics_period:=0.2"],
    );
    let probe = Probe::new(d, "/flow_docking");
    let mut pnode = probe
        .ctx
        .new_node(
            ros2_client::NodeName::new("/", "test_clock").unwrap(),
            ros2_client::NodeOptions::new().enable_rosout(false),
        )
        .unwrap();
    let cq = flow_docking::ros::qos::camera_output(1);
    let clock = pnode
        .create_publisher::<msgs::Clock>(
            &flow_docking::ros::node::topic::<msgs::Clock>(&pnode, "/clock", &cq).unwrap(),
            Some(cq),
        )
        .unwrap();
    let t0 = Instant::now();
    let mut stamps = Vec::new();
    let mut sim_t = 1000.0;
    while t0.elapsed() < Duration::from_secs(4) && stamps.len() < 5 {
        sim_t += 0.01;
        clock
            .publish(msgs::Clock {
                clock: msgs::Time::from_secs(sim_t),
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
        stamps.extend(probe.diagnostics().iter().map(|d| d.header.stamp.as_secs()));
    }
    println!("diagnostics stamps under /clock: {stamps:?} (clock at {sim_t:.2})");
    let sim: Vec<f64> = stamps.iter().copied().filter(|s| *s > 999.0).collect();
    assert!(
        sim.len() >= 2,
        "diagnostics not stamped with /clock time: {stamps:?}"
    );
    assert!(sim.iter().all(|s| *s <= sim_t + 1e-6) && sim.windows(2).all(|w| w[1] >= w[0]));
}

/// Malformed frames arriving at 30 Hz: /diagnostics says that frames arrive and are
/// rejected, with the count and the last reason — not that no image arrives.
#[test]
fn diagnostics_say_frames_are_rejected() {
    note_dds_isolation();
    let d = domain(9);
    let mut node = NodeProcess::spawn(d, &["-p", "diagnostics_period:=0.2"]);
    let mut probe = Probe::new(d, "/flow_docking");
    let q = flow_docking::ros::qos::camera_output(5);
    let t = flow_docking::ros::node::topic::<msgs::Image>(&probe.node, "/camera/image_raw", &q)
        .unwrap();
    let publisher = probe
        .node
        .create_publisher::<msgs::Image>(&t, Some(q))
        .unwrap();
    let bad = |i: u32| msgs::Image {
        header: msgs::Header {
            stamp: msgs::Time {
                sec: 100 + (i / 30) as i32,
                nanosec: (i % 30) * 33_333_333,
            },
            frame_id: "camera".into(),
        },
        height: 48,
        width: 64,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 100, // < 64 × 3
        data: vec![128; 100 * 48],
    };
    let mut found = None;
    let t0 = Instant::now();
    let mut i = 0;
    while t0.elapsed() < Duration::from_secs(15) && found.is_none() {
        let _ = publisher.publish(bad(i));
        i += 1;
        std::thread::sleep(Duration::from_millis(33));
        for a in probe.diagnostics() {
            for s in a.status {
                let get = |k: &str| {
                    s.values
                        .iter()
                        .find(|kv| kv.key == k)
                        .map(|kv| kv.value.clone())
                        .unwrap_or_default()
                };
                if s.message.contains("rejected") {
                    found = Some((
                        s.level,
                        s.message.clone(),
                        get("frames_rejected"),
                        get("last_rejection"),
                    ));
                }
            }
        }
    }
    println!("{found:?} after {i} malformed frames");
    let (level, message, count, last) = found.expect("no /diagnostics saying frames are rejected");
    assert!(!message.contains("no image"), "{message}");
    assert!(message.contains("/camera/image_raw"), "{message}");
    assert!(level >= 1, "level {level}");
    assert!(
        count.parse::<u64>().is_ok_and(|n| n > 0),
        "frames_rejected {count:?}"
    );
    assert!(last.contains("step"), "last_rejection {last:?}");
    node.terminate();
}

#[test]
fn two_namespaced_robots_each_dock_their_own() {
    // A multi-robot launch: one node in /robot1, one in /robot2, default (relative) topic
    // names, one simulated robot each on its namespaced topics, at different distances. Each
    // node must dock its own robot, and nothing may appear on the root namespace's cmd_vel.
    note_dds_isolation();
    // Domains 100..109 (domain() gives 110..209).
    let d = 100 + (domain(0) - 110);
    let offset = format!(
        "camera_front_offset:={}",
        flow_docking::app::demo::demo_front_offset(&Params::default())
    );
    let nodes: Vec<NodeProcess> = ["/robot1", "/robot2"]
        .iter()
        .map(|ns| {
            NodeProcess::spawn(
                d,
                &[
                    "-r",
                    &format!("__ns:={ns}"),
                    "-p",
                    "autostart:=true",
                    "-p",
                    "watchdog_timeout:=1.5",
                    "-p",
                    &offset,
                ],
            )
        })
        .collect();
    // A base on the root namespace's cmd_vel, with no camera of its own: it must hear nothing.
    let root = start_sim_with(
        d,
        3.0,
        SimConfig {
            image_topic: "/unused/image_raw".into(),
            info_topic: "/unused/camera_info".into(),
            fps: 2.0,
            max_duration: 90.0,
            ..SimConfig::default()
        },
    );
    let robots: Vec<_> = [("/robot1", 1.2), ("/robot2", 1.8)]
        .iter()
        .map(|(ns, dist)| {
            start_sim_with(
                d,
                *dist,
                SimConfig {
                    image_topic: format!("{ns}/camera/image_raw"),
                    info_topic: format!("{ns}/camera/camera_info"),
                    cmd_topic: format!("{ns}/cmd_vel"),
                    max_duration: 90.0,
                    ..SimConfig::default()
                },
            )
        })
        .collect();
    let done = |s: &SimShared| {
        let log = s.log.lock().unwrap();
        let moved = log.frames.iter().any(|f| f.speed > 0.05);
        let n = log.frames.len();
        moved && n > 45 && log.frames[n - 45..].iter().all(|f| f.speed.abs() < 1e-4)
    };
    let ok = wait_until(Duration::from_secs(80), || {
        robots.iter().all(|(s, _)| done(s))
    });
    for (i, (s, _)) in robots.iter().enumerate() {
        let log = s.log.lock().unwrap();
        let last = log.frames.last().copied();
        let front = last.map_or(f64::NAN, |f| f.front_distance);
        println!(
            "robot{}: final front distance {front:.4} m, {} commands received",
            i + 1,
            log.cmds.len()
        );
        assert!(
            ok && (front - 0.05).abs() <= 0.02,
            "robot{} did not dock at the stand-off: front {front:.4} m (both done: {ok})\n{}",
            i + 1,
            nodes[i].log_text()
        );
    }
    assert!(
        root.0.log.lock().unwrap().cmds.is_empty(),
        "a command reached /cmd_vel outside the namespaces"
    );
    for (s, h) in robots.into_iter().chain([root]) {
        s.stop.store(true, Ordering::SeqCst);
        h.join().unwrap();
    }
}

/// `~/debug_image` with `publish_debug_image`: nothing is drawn while nobody subscribes
/// (/diagnostics `debug_image`: "0 subscribers, 0 rendered" while frames are processed); a
/// subscriber gets 320×240 rgb8 images at no more than `debug_image_rate`; once it leaves,
/// drawing stops again.
#[test]
fn debug_image_only_while_subscribed() {
    note_dds_isolation();
    // Domains 90..99 (domain() gives 110..209; 100..109 the two-robot test, 210..219
    // tests/ros_drive.rs, 220..229 citizen.py, 230.. tests/ros_services.rs).
    let d = 90 + (domain(0) - 110);
    let _node = NodeProcess::spawn(
        d,
        &[
            "-p",
            "publish_debug_image:=true",
            "-p",
            "debug_image_rate:=4.0",
            "-p",
            "diagnostics_period:=0.2",
        ],
    );
    let mut probe = Probe::new(d, "/flow_docking");
    let (sim, sim_thread) = start_sim(d, 2.0, false);
    // The node's `debug_image` diagnostics value and frames processed, as last reported.
    let mut last = (String::new(), 0u64);
    let poll = |probe: &Probe, last: &mut (String, u64)| {
        for a in probe.diagnostics() {
            for s in a.status {
                let get = |k: &str| {
                    s.values
                        .iter()
                        .find(|kv| kv.key == k)
                        .map(|kv| kv.value.clone())
                        .unwrap_or_default()
                };
                *last = (
                    get("debug_image"),
                    get("frames_processed").parse().unwrap_or(0),
                );
            }
        }
        last.clone()
    };
    let rendered = |v: &str| -> u64 {
        v.split(", ")
            .nth(1)
            .and_then(|r| r.strip_suffix(" rendered"))
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("debug_image diagnostics {v:?}"))
    };
    // Frames flow, nobody subscribes: nothing rendered.
    assert!(
        wait_until(Duration::from_secs(30), || poll(&probe, &mut last).1 >= 30),
        "node processed no frames: {last:?}"
    );
    let (v, frames) = poll(&probe, &mut last);
    assert_eq!(v, "0 subscribers, 0 rendered", "after {frames} frames");

    // A subscriber: images arrive, at most at the rate.
    let q = flow_docking::ros::qos::camera_output(1);
    let t =
        flow_docking::ros::node::topic::<msgs::Image>(&probe.node, "/flow_docking/debug_image", &q)
            .unwrap();
    let sub = probe
        .node
        .create_subscription::<msgs::Image>(&t, Some(q))
        .unwrap();
    let mut got: Vec<(Instant, msgs::Image)> = Vec::new();
    assert!(
        wait_until(Duration::from_secs(20), || {
            while let Ok(Some((m, _))) = sub.take() {
                got.push((Instant::now(), m));
            }
            !got.is_empty()
        }),
        "no debug image with a subscriber: {last:?}"
    );
    let t0 = got[0].0;
    std::thread::sleep(Duration::from_secs(3));
    while let Ok(Some((m, _))) = sub.take() {
        got.push((Instant::now(), m));
    }
    let span = got.last().unwrap().0 - t0;
    println!(
        "{} debug images over {:.2} s after the first",
        got.len(),
        span.as_secs_f64()
    );
    let m = &got[0].1;
    assert_eq!(
        (m.width, m.height, m.encoding.as_str(), m.step, m.data.len()),
        (320, 240, "rgb8", 960, 320 * 240 * 3)
    );
    // Rate 4 Hz: over ~3 s at most 4 per second plus one; at least a few on a loaded machine.
    assert!(got.len() >= 4, "{} images", got.len());
    assert!(
        got.len() as f64 <= 4.0 * (span.as_secs_f64() + 0.3) + 1.0,
        "{} images in {span:?}",
        got.len()
    );
    assert!(
        wait_until(Duration::from_secs(5), || poll(&probe, &mut last)
            .0
            .starts_with("1 subscriber,")),
        "{last:?}"
    );

    // The subscriber leaves: the node stops drawing.
    drop(sub);
    assert!(
        wait_until(Duration::from_secs(10), || poll(&probe, &mut last)
            .0
            .starts_with("0 subscribers,")),
        "{last:?}"
    );
    let (v, f0) = poll(&probe, &mut last);
    let r0 = rendered(&v);
    assert!(r0 as usize >= got.len(), "{v}");
    assert!(
        wait_until(Duration::from_secs(20), || poll(&probe, &mut last).1
            >= f0 + 20),
        "{last:?}"
    );
    let (v, f1) = poll(&probe, &mut last);
    assert_eq!(
        rendered(&v),
        r0,
        "rendered without a subscriber ({f0} → {f1} frames)"
    );
    sim.stop.store(true, Ordering::SeqCst);
    sim_thread.join().unwrap();
}
