//! Every service of `flow_docking run` (`~/start`, `~/stop`, the six rcl_interfaces parameter
//! services) answers both ROS 2 request/reply layouts, chosen per request (src/ros/service.rs):
//!
//! * `cyclone_layout_client_calls_every_service`: a Cyclone DDS client in rmw_cyclonedds'
//!   layout (tests/peers/cyclone_services.py: 16-byte header `u64 guid, i64 seq` before the
//!   body, XCDR1, ROS 2 names) calls every service once. Each reply must echo the header
//!   exactly (the client keeps only replies with its own guid), come exactly once, and decode
//!   to the right values: a good parameter value accepted and read back, a bad one refused
//!   with its reason, atomic sets all-or-nothing, start/stop answered.
//! * `fast_dds_cyclone_and_rustdds_clients_at_once`: one node, four kinds of clients at the
//!   same time — real rclpy on Fast DDS (tests/peers/rclpy_services.py), the Cyclone peer, and
//!   ros2-client (RustDDS) clients in its Cyclone and Enhanced mappings — with overlapping
//!   call streams; every client gets its own answers, and the node's log shows the layout
//!   decided per client.
//! * `cyclone_layout_client_drives_the_dock_action`: the `~/dock` action from a Cyclone-layout
//!   action client (tests/peers/cyclone_action_lifecycle.py) against a node whose robot is the
//!   simulated camera + base: get_result of an unknown goal answered at once (UNKNOWN), a goal
//!   cancelled mid-approach (EXECUTING → CANCELED, CANCELLED 905, its get_result answered at
//!   the end), a cancel of the finished goal (GOAL_TERMINATED), a goal that docks (SUCCEEDED,
//!   its get_result answered at the end, again from the cache); feedback and status decoded on
//!   the Cyclone side with the goal ids and accept stamps.
//! * `cyclone_layout_client_walks_the_lifecycle`: a managed node (`lifecycle:=true`) walked
//!   unconfigured → inactive → active → inactive → unconfigured → finalized by the same peer,
//!   a refused transition in between, the five lifecycle services' replies and every
//!   `~/transition_event` decoded there.
//!
//! In every Cyclone-layout test each reply must echo its request's header and come exactly
//! once (every reply heard on the reply topics is kept), and the node's log must show the
//! Cyclone layout decided for every service.
//!
//! They need the venvs `tests/run.sh` creates (FLOW_DOCKING_PYTHON; tests/.venv-ros2 for the
//! second). Outside tests/run.sh without them the tests are skipped with a loud message; inside
//! it (FLOW_DOCKING_NETNS=1) a missing venv is a failure.

mod ros_support;

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use flow_docking::app::demo::{demo_front_offset, demo_world_sized};
use flow_docking::msgs;
use flow_docking::params::Params;
use flow_docking::ros::lifecycle::{Lifecycle, state_msg};
use flow_docking::ros::node::make_context;
use flow_docking::ros::params_service::ParamState;
use flow_docking::ros::qos;
use flow_docking::ros::sim_robot::{SimBase, SimConfig, SimShared};
use flow_docking::ros::types::trigger_service_type;
use ros_support::*;
use ros2_client::rcl_interfaces::{GetParametersRequest, GetParametersResponse};
use ros2_client::{Client, Name, NodeName, NodeOptions, ServiceMapping, ServiceTypeName};
use serde_json::Value;

const FQN: &str = "/robot1/flow_docking";
const SERVICES: [&str; 8] = [
    "list_parameters",
    "get_parameters",
    "get_parameter_types",
    "describe_parameters",
    "set_parameters",
    "set_parameters_atomically",
    "start",
    "stop",
];

fn in_netns() -> bool {
    std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1")
}

/// A domain of its own per test. In tests/run.sh's namespace: 230..=232 (the other DDS tests
/// use 100..229 and bag_play 87; 232 is the RTPS maximum), then 96.
fn test_domain(i: u16) -> u16 {
    const NETNS: [u16; 4] = [230, 231, 232, 96];
    if in_netns() {
        NETNS[usize::from(i)]
    } else {
        domain(i)
    }
}

fn cyclone_python() -> Option<String> {
    if let Ok(p) = std::env::var("FLOW_DOCKING_PYTHON") {
        return Some(p);
    }
    let venv = repo().join("tests/.venv/bin/python");
    venv.exists().then(|| venv.display().to_string())
}

fn skip_or_fail(what: &str) {
    if in_netns() {
        panic!("{what} missing inside tests/run.sh");
    }
    eprintln!(
        "\n\n!!!!!!!! SKIPPED service layout test: {what} missing (run `bash tests/run.sh`) !!!!!!!!\n\n"
    );
}

/// The node in `/robot1`, with the service module's per-client layout decisions in its log.
fn spawn_node(d: u16) -> NodeProcess {
    spawn_node_with(d, &["-r", "__ns:=/robot1"])
}

fn spawn_node_with(d: u16, ros_args: &[&str]) -> NodeProcess {
    let filter = format!(
        "{},flow_docking::ros::service=debug",
        flow_docking::ros::log_filter("info")
    );
    NodeProcess::spawn_with_log(d, ros_args, &filter)
}

fn spawn_cyclone_peer(py: &str, d: u16, soak: f64) -> Child {
    Command::new(py)
        .arg(repo().join("tests/peers/cyclone_services.py"))
        .args(["--domain", &d.to_string(), "--fqn", FQN, "--loopback"])
        .args(["--soak", &soak.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run the Cyclone service peer")
}

/// The peer's JSON report. Its stderr (when captured) is summarised: Cyclone's core logs each
/// reply sample it cannot deserialise — on a shared reply topic, the Fast DDS-layout replies
/// meant for other clients, which rmw_cyclonedds drops the same way.
fn report(child: Child, who: &str) -> Value {
    let out = child.wait_with_output().expect("peer output");
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    let is_undecodable = |l: &&str| l.contains("deserialization") && l.contains("failed");
    let undecodable = err.lines().filter(is_undecodable).count();
    let other: Vec<&str> = err.lines().filter(|l| !is_undecodable(l)).collect();
    if undecodable > 0 {
        println!(
            "{who}: {undecodable} reply samples of another layout not deserialisable (dropped, as by rmw_cyclonedds)"
        );
    }
    if !other.is_empty() {
        eprintln!("{who} stderr:\n{}", other.join("\n"));
    }
    assert!(
        out.status.success(),
        "{who} failed ({:?}): {text}",
        out.status
    );
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("{who}: no JSON report in {text}"));
    let v: Value = serde_json::from_str(line).expect("peer JSON report");
    assert!(v.get("error").is_none(), "{who}: {}", v["error"]);
    v
}

fn doubles(reply: &Value) -> Vec<f64> {
    reply["values"]
        .as_array()
        .expect("values")
        .iter()
        .map(|v| {
            assert_eq!(v["type"], 3, "a double: {v}");
            v["double_value"].as_f64().unwrap()
        })
        .collect()
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap_or_else(|| panic!("array expected: {v}"))
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

/// The parameter calls both peers make, in the same order (each peer on its own parameters:
/// `set` gets a good value then a bad one, `atomic` two good ones, then one good one plus the
/// read-only `autostart`).
struct Expect {
    who: &'static str,
    defaults: [f64; 3],
    set_good: f64,
    atomic: [f64; 2],
    alone: bool,
}

/// The decoded replies of one peer's call sequence (either layout: the bodies are the same).
fn check_call_values(calls: &[Value], e: &Expect) {
    let who = e.who;
    assert_eq!(calls.len(), 12, "{who}: calls");
    for c in calls {
        assert!(!c["reply"].is_null(), "{who}: no reply to {c}");
    }
    let r = |i: usize| &calls[i]["reply"];
    // list_parameters: every declared parameter, in declaration order, plus use_sim_time.
    let names: Vec<&str> = r(0)["result"]["names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(names, ParamState::names(), "{who}: list_parameters");
    assert!(
        r(0)["result"]["prefixes"]
            .as_array()
            .unwrap()
            .contains(&Value::from("patch")),
        "{who}: prefixes"
    );
    // get_parameter_types: DOUBLE, DOUBLE_ARRAY, BOOL, NOT_SET.
    assert_eq!(u64s(&r(1)["types"]), vec![3, 8, 1, 0], "{who}: types");
    // describe_parameters: type, range and read-only flag from the spec table.
    let d = r(2)["descriptors"].as_array().unwrap();
    assert_eq!(d.len(), 2, "{who}: descriptors");
    assert_eq!(d[0]["name"], "divergence_ref");
    assert_eq!(d[0]["type"], 3);
    assert_eq!(d[0]["read_only"], false);
    assert_eq!(d[0]["floating_point_range"][0]["from_value"], 0.01);
    assert_eq!(d[0]["floating_point_range"][0]["to_value"], 10.0);
    assert!(
        d[0]["description"]
            .as_str()
            .unwrap()
            .starts_with("[1/s] Reference divergence"),
        "{who}: {}",
        d[0]["description"]
    );
    assert_eq!(d[1]["name"], "autostart");
    assert_eq!(d[1]["type"], 1);
    assert_eq!(d[1]["read_only"], true);
    // Defaults, a good value accepted and read back, a bad one refused with its reason.
    assert_eq!(doubles(r(3)), e.defaults, "{who}: defaults");
    assert_eq!(r(4)["results"][0]["successful"], true, "{who}: {}", r(4));
    assert_eq!(r(4)["results"][0]["reason"], "");
    assert_eq!(r(5)["results"][0]["successful"], false, "{who}: {}", r(5));
    let why = r(5)["results"][0]["reason"].as_str().unwrap();
    assert!(why.contains("out of range"), "{who}: reason {why:?}");
    assert_eq!(doubles(r(6)), vec![e.set_good], "{who}: the good value");
    // Atomically: both, then none.
    assert_eq!(r(7)["result"]["successful"], true, "{who}: {}", r(7));
    assert_eq!(r(8)["result"]["successful"], false, "{who}: {}", r(8));
    let why = r(8)["result"]["reason"].as_str().unwrap();
    assert!(
        why.contains("autostart") && why.contains("read-only"),
        "{who}: {why:?}"
    );
    assert_eq!(
        doubles(r(9)),
        vec![e.set_good, e.atomic[0], e.atomic[1]],
        "{who}: atomic values visible, the refused set not applied"
    );
    // ~/start and ~/stop (std_srvs/Trigger).
    let (start, stop) = (r(10), r(11));
    let msg = start["message"].as_str().unwrap();
    if e.alone {
        assert_eq!(start["success"], true, "{who}: start {start}");
        assert_eq!(msg, "approaching (started)");
    } else {
        // Another client may start/stop the node concurrently: the answer is still consistent.
        assert_eq!(
            start["success"].as_bool().unwrap(),
            msg.starts_with("approaching"),
            "{who}: start {start}"
        );
    }
    assert_eq!(stop["success"], true, "{who}: stop {stop}");
    assert!(
        stop["message"].as_str().unwrap().starts_with("idle ("),
        "{who}: stop {stop}"
    );
}

/// The Cyclone-layout specifics: header echo, one reply per request, no one else's reply
/// taken, our endpoints as the foreign peer matched them.
fn check_cyclone_report(rep: &Value, e: &Expect) {
    let calls = rep["calls"].as_array().unwrap();
    for c in calls {
        let (guid, seq) = (c["guid"].as_u64().unwrap(), c["seq"].as_i64().unwrap());
        assert_eq!(
            c["reply_header"],
            serde_json::json!([guid, seq]),
            "header echoed: {c}"
        );
        assert_eq!(
            c["mine"],
            serde_json::json!([[guid, seq]]),
            "exactly one reply carrying our id: {c}"
        );
    }
    check_call_values(calls, e);
    let ids = &rep["ids"];
    for s in SERVICES {
        let id = ids[s].as_u64().unwrap();
        let sent: Vec<i64> = calls
            .iter()
            .filter(|c| c["service"] == s)
            .map(|c| c["seq"].as_i64().unwrap())
            .collect();
        // Every reply sample heard on the topic: those with our id answer our requests, once.
        let heard = rep["heard"][s].as_array().unwrap();
        let mut ours: Vec<i64> = heard
            .iter()
            .filter(|h| h["guid"].as_u64() == Some(id))
            .map(|h| h["seq"].as_i64().unwrap())
            .collect();
        ours.sort_unstable();
        if rep["soak"]["calls"].as_u64().unwrap_or(0) == 0 || s != "get_parameters" {
            assert_eq!(
                ours, sent,
                "{s}: replies with our id = our requests, once each"
            );
        } else {
            assert!(
                sent.iter().all(|q| ours.contains(q)) && ours.windows(2).all(|w| w[0] < w[1]),
                "{s}: replies with our id answer our requests, once each: {ours:?}"
            );
        }
        if e.alone {
            assert_eq!(
                heard.len(),
                ours.len(),
                "{s}: alone on the node, every reply heard is ours: {heard:?}"
            );
        }
        check_endpoints(rep, s, &["request_readers", "reply_writers"]);
    }
    let soak = &rep["soak"];
    if soak["calls"].as_u64().unwrap_or(0) > 0 {
        assert_eq!(soak["missing"], 0, "cyclone soak: {soak}");
        assert_eq!(soak["bad"], 0, "cyclone soak: {soak}");
    }
    check_participant(rep);
}

/// The node's endpoints as the Cyclone peer matched them: one of each `kinds` for `s` (one
/// request reader and one reply writer per service: Fast DDS's wait_for_service counts them),
/// all RustDDS (vendor 01.12).
fn check_endpoints(rep: &Value, s: &str, kinds: &[&str]) {
    let ep = &rep["endpoints"][s];
    for k in kinds {
        let g = ep[k]
            .as_array()
            .unwrap_or_else(|| panic!("{s}: no {k} in {ep}"));
        assert_eq!(g.len(), 1, "{s}: {k} {g:?}");
        assert!(
            g[0].as_str().unwrap_or("").starts_with("01.12."),
            "{s}: {k} {g:?}"
        );
    }
}

fn check_participant(rep: &Value) {
    assert!(
        rep["participant"]
            .as_str()
            .unwrap_or("01.10")
            .starts_with("01.10."),
        "the Cyclone peer's own GUID prefix: {}",
        rep["participant"]
    );
}

/// `service /robot1/flow_docking/<s>: client <guid> (...) uses the <layout> layout (<basis>`
/// lines of the node's log for service `s`.
fn layout_lines<'a>(log: &'a str, s: &str) -> Vec<&'a str> {
    layout_lines_of(log, FQN, s)
}

fn layout_lines_of<'a>(log: &'a str, fqn: &str, s: &str) -> Vec<&'a str> {
    let key = format!("service {fqn}/{s}: client ");
    log.lines()
        .filter(|l| l.contains(&key) && l.contains(" layout ("))
        .collect()
}

/// The node's log: the Cyclone layout decided once for each of `services` (one client each),
/// no request refused, no reply sent unmatched.
fn check_cyclone_decisions(log: &str, fqn: &str, services: &[&str]) {
    for s in services {
        let lines = layout_lines_of(log, fqn, s);
        assert!(
            lines.len() == 1
                && lines[0].contains("(Cyclone DDS, vendor 01.10)")
                && lines[0].contains("uses the cyclone layout (CycloneVendor"),
            "{s}: the node's decision: {lines:?}"
        );
    }
    assert!(!log.contains(" skipped: "), "bad requests logged:\n{log}");
    assert!(
        !log.contains("has not matched within"),
        "late replies:\n{log}"
    );
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn latencies(calls: &[Value]) -> Vec<f64> {
    calls.iter().filter_map(|c| c["ms"].as_f64()).collect()
}

const CYCLONE_EXPECT: Expect = Expect {
    who: "cyclone",
    defaults: [0.3, 0.66, 0.5],
    set_good: 0.7,
    atomic: [0.8, 0.6],
    alone: true,
};

#[test]
fn cyclone_layout_client_calls_every_service() {
    note_dds_isolation();
    let Some(py) = cyclone_python() else {
        return skip_or_fail("FLOW_DOCKING_PYTHON (the Cyclone DDS venv)");
    };
    let p = Params::default();
    assert_eq!(
        CYCLONE_EXPECT.defaults,
        [p.gain, p.divergence_ref, p.max_accel]
    );
    let d = test_domain(0);
    let mut node = spawn_node(d);
    let rep = report(spawn_cyclone_peer(&py, d, 0.0), "cyclone_services.py");
    check_cyclone_report(&rep, &CYCLONE_EXPECT);
    node.terminate();
    check_cyclone_decisions(&node.log_text(), FQN, &SERVICES);
    let calls = rep["calls"].as_array().unwrap();
    println!(
        "Cyclone layout: {} calls on 8 services answered, header echoed; request -> reply median {:.1} ms; node endpoints {}",
        calls.len(),
        median(latencies(calls)),
        rep["endpoints"]["start"]
    );
}

/// A ros2-client (RustDDS) client call, resent every 300 ms until answered.
fn rustdds_call<Req, Resp>(c: &Client<Req, Resp>, req: Req) -> Option<Resp>
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(15) {
        let id = c.send_request(req.clone()).ok()?;
        let sent = Instant::now();
        while sent.elapsed() < Duration::from_millis(300) {
            match c.receive_response() {
                Ok(Some((rid, resp))) if rid == id => return Some(resp),
                _ => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    }
    None
}

#[test]
fn fast_dds_cyclone_and_rustdds_clients_at_once() {
    note_dds_isolation();
    let Some(py) = cyclone_python() else {
        return skip_or_fail("FLOW_DOCKING_PYTHON (the Cyclone DDS venv)");
    };
    let env_sh = repo().join("tests/.venv-ros2/env.sh");
    if !env_sh.exists() {
        return skip_or_fail("tests/.venv-ros2 (tests/ros2/setup_jazzy.sh)");
    }
    let d = test_domain(1);
    let mut node = spawn_node(d);
    // rclpy needs a few seconds to start; the Cyclone peer's soak is long enough to overlap
    // the rclpy peer's own (checked below from both wall-clock windows).
    let mut rclpy = Command::new("bash");
    rclpy
        .arg("-c")
        .arg(format!(
            ". {} && exec python {} --domain {d} --fqn {FQN} --soak 4",
            env_sh.display(),
            repo().join("tests/peers/rclpy_services.py").display()
        ))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if !in_netns() {
        rclpy.env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST");
    }
    let rclpy = rclpy.spawn().expect("run the rclpy service peer");
    let cyclone = spawn_cyclone_peer(&py, d, 10.0);

    // Meanwhile, RustDDS clients in both of ros2-client's mappings, from this process.
    let ctx = make_context(d, true).unwrap();
    let mut probe = ctx
        .new_node(
            NodeName::new("/", "rustdds_services_probe").unwrap(),
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .unwrap();
    let sq = qos::service();
    let n = |s: &str| Name::parse(&format!("{FQN}/{s}")).unwrap();
    let get_t = ServiceTypeName::new("rcl_interfaces", "GetParameters");
    let mut rustdds_results = Vec::new();
    for m in [ServiceMapping::Cyclone, ServiceMapping::Enhanced] {
        let get: Client<GetParametersRequest, GetParametersResponse> = probe
            .create_client(m, &n("get_parameters"), &get_t, sq.clone(), sq.clone())
            .unwrap();
        let stop: Client<msgs::TriggerRequest, msgs::TriggerResponse> = probe
            .create_client(
                m,
                &n("stop"),
                &trigger_service_type(),
                sq.clone(),
                sq.clone(),
            )
            .unwrap();
        for _ in 0..3 {
            let r = rustdds_call(
                &get,
                GetParametersRequest {
                    names: vec!["max_speed".into(), "foe.method".into()],
                },
            )
            .unwrap_or_else(|| panic!("{m:?} get_parameters answered"));
            assert_eq!(r.values.len(), 2);
            assert_eq!(r.values[0].double_value, Params::default().max_speed);
            assert_eq!(r.values[1].string_value, Params::default().foe_method);
            let s = rustdds_call(&stop, msgs::TriggerRequest::default())
                .unwrap_or_else(|| panic!("{m:?} stop answered"));
            assert!(s.success && s.message.starts_with("idle ("), "{m:?}: {s:?}");
        }
        rustdds_results.push(format!("{m:?}: 3 get_parameters + 3 stop answered"));
    }

    let cy = report(cyclone, "cyclone_services.py");
    let rc = report(rclpy, "rclpy_services.py");
    node.terminate();
    let log = node.log_text();

    check_cyclone_report(
        &cy,
        &Expect {
            alone: false,
            ..CYCLONE_EXPECT
        },
    );
    let p = Params::default();
    check_call_values(
        rc["calls"].as_array().unwrap(),
        &Expect {
            who: "rclpy",
            defaults: [p.max_decel, p.min_speed, p.stop_latency],
            set_good: 1.2,
            atomic: [0.01, 0.15],
            alone: false,
        },
    );
    let (cs, rs) = (&cy["soak"], &rc["soak"]);
    for (who, s) in [("cyclone", cs), ("rclpy", rs)] {
        assert!(s["calls"].as_u64().unwrap() >= 10, "{who} soak: {s}");
        assert_eq!(s["missing"], 0, "{who} soak: {s}");
        assert_eq!(s["bad"], 0, "{who} soak: {s}");
    }
    let f = |v: &Value| v.as_f64().unwrap();
    let overlap = f(&cs["t_last"]).min(f(&rs["t_last"])) - f(&cs["t_first"]).max(f(&rs["t_first"]));
    assert!(
        overlap > 1.0,
        "the two peers' call streams overlapped only {overlap:.2} s (cyclone {cs}, rclpy {rs})"
    );

    // The node decided per client: Fast DDS → enhanced, Cyclone → cyclone, on every service.
    for s in SERVICES {
        let lines = layout_lines(&log, s);
        let has = |vendor: &str, layout: &str| {
            lines
                .iter()
                .any(|l| l.contains(vendor) && l.contains(&format!("uses the {layout} layout")))
        };
        assert!(
            has("(Fast DDS, vendor 01.0f)", "enhanced")
                && has("(Cyclone DDS, vendor 01.10)", "cyclone"),
            "{s}: {lines:?}"
        );
    }
    for s in ["get_parameters", "stop"] {
        let lines = layout_lines(&log, s);
        assert!(
            lines.iter().any(|l| l.contains("(RustDdsCycloneHeader"))
                && lines.iter().any(|l| l.contains("(RustDdsEnhanced")),
            "{s}: ros2-client's two mappings: {lines:?}"
        );
    }
    assert!(!log.contains(" skipped: "), "bad requests logged:\n{log}");
    assert!(
        !log.contains("has not matched within"),
        "late replies:\n{log}"
    );
    let fast_prefix = layout_lines(&log, "get_parameters")
        .iter()
        .find(|l| l.contains("vendor 01.0f"))
        .and_then(|l| l.split("client ").nth(1))
        .map(|l| l.split(' ').next().unwrap_or("").to_string());
    println!(
        "one node, at once: rclpy/Fast DDS ({} calls + {} soak, median {:.1} ms; its request writer {}), Cyclone ({} calls + {} soak, median {:.1} ms), {}; streams overlapped {overlap:.1} s",
        rc["calls"].as_array().unwrap().len(),
        rs["calls"],
        median(latencies(rc["calls"].as_array().unwrap())),
        fast_prefix.unwrap_or_default(),
        cy["calls"].as_array().unwrap().len(),
        cs["calls"],
        median(latencies(cy["calls"].as_array().unwrap())),
        rustdds_results.join(", ")
    );
}

// ---- The action and the lifecycle from a Cyclone-layout peer ---------------------------------

const ACTION_SERVICES: [&str; 3] = ["send_goal", "cancel_goal", "get_result"];
const LIFECYCLE_SERVICES: [&str; 5] = [
    "get_state",
    "change_state",
    "get_available_states",
    "get_available_transitions",
    "get_transition_graph",
];

/// tests/peers/cyclone_action_lifecycle.py `mode` against the node `fqn`.
fn spawn_action_lifecycle_peer(py: &str, d: u16, mode: &str, fqn: &str) -> Child {
    Command::new(py)
        .arg(repo().join("tests/peers/cyclone_action_lifecycle.py"))
        .arg(mode)
        .args(["--domain", &d.to_string(), "--fqn", fqn, "--loopback"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run the Cyclone action/lifecycle peer")
}

/// The call the peer named `what`.
fn call<'a>(rep: &'a Value, what: &str) -> &'a Value {
    rep["calls"]
        .as_array()
        .and_then(|c| c.iter().find(|c| c["what"] == what))
        .unwrap_or_else(|| panic!("no call {what} in {}", rep["calls"]))
}

/// The decoded reply to the call `what`.
fn reply<'a>(rep: &'a Value, what: &str) -> &'a Value {
    let c = call(rep, what);
    assert!(!c["reply"].is_null(), "{what}: no reply: {c}");
    &c["reply"]
}

fn f64_of(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what}: a finite number expected, got {v}"))
}

/// Every call answered once with its own header echoed; on each of `services` the replies
/// carrying our id are exactly our requests, no reply with our id and a seq we never sent, no
/// reply for anyone else (the peer is the only client); one request reader and one reply
/// writer of the node's per service.
fn check_echoed_once(rep: &Value, services: &[&str]) {
    let calls = rep["calls"].as_array().expect("calls");
    for c in calls {
        let (guid, seq) = (c["guid"].as_u64().unwrap(), c["seq"].as_i64().unwrap());
        assert_eq!(
            c["reply_header"],
            serde_json::json!([guid, seq]),
            "header echoed: {c}"
        );
        assert_eq!(
            c["mine"],
            serde_json::json!([[guid, seq]]),
            "exactly one reply carrying our id: {c}"
        );
    }
    for s in services {
        let id = rep["ids"][s]
            .as_u64()
            .unwrap_or_else(|| panic!("{s}: no client id"));
        let mut sent: Vec<i64> = calls
            .iter()
            .filter(|c| c["service"] == *s)
            .map(|c| c["seq"].as_i64().unwrap())
            .collect();
        sent.sort_unstable();
        assert!(!sent.is_empty(), "{s}: never called");
        let heard = rep["heard"][s].as_array().expect("heard");
        let mut ours: Vec<i64> = heard
            .iter()
            .filter(|h| h["guid"].as_u64() == Some(id))
            .map(|h| h["seq"].as_i64().unwrap())
            .collect();
        ours.sort_unstable();
        assert_eq!(
            ours, sent,
            "{s}: replies with our id = our requests, once each"
        );
        assert_eq!(
            heard.len(),
            ours.len(),
            "{s}: alone on the node, every reply heard is ours: {heard:?}"
        );
        assert_eq!(rep["strays"][s], serde_json::json!([]), "{s}: strays");
        check_endpoints(rep, s, &["request_readers", "reply_writers"]);
    }
    check_participant(rep);
}

/// The simulated camera + base (the demo's world, 320×240) `distance` m from the wall.
fn start_sim(d: u16, distance: f64) -> (Arc<SimShared>, std::thread::JoinHandle<()>) {
    let shared = Arc::new(SimShared::default());
    let s = shared.clone();
    let h = std::thread::spawn(move || {
        let ctx = make_context(d, true).unwrap();
        let cfg = SimConfig {
            max_duration: 120.0,
            ..SimConfig::default()
        };
        let sim = SimBase::new(&ctx, cfg).unwrap();
        let mut world = demo_world_sized(distance, 320, 240, &Params::default()).unwrap();
        sim.run(world.as_mut(), &s).unwrap();
    });
    (shared, h)
}

/// The goal `id`'s statuses as the status topic told them, repeats of the same one dropped.
fn statuses_of(status: &[Value], id: &str) -> Vec<i64> {
    let mut seen: Vec<i64> = Vec::new();
    for m in status {
        for g in m["status_list"].as_array().expect("status_list") {
            if g["goal_info"]["goal_id"]["uuid"] == id {
                let st = g["status"].as_i64().expect("status");
                if seen.last() != Some(&st) {
                    seen.push(st);
                }
            }
        }
    }
    seen
}

#[test]
fn cyclone_layout_client_drives_the_dock_action() {
    note_dds_isolation();
    let Some(py) = cyclone_python() else {
        return skip_or_fail("FLOW_DOCKING_PYTHON (the Cyclone DDS venv)");
    };
    let d = test_domain(2);
    let fqn = "/flow_docking";
    let offset = format!(
        "camera_front_offset:={}",
        demo_front_offset(&Params::default())
    );
    let mut node = spawn_node_with(d, &["-p", "watchdog_timeout:=1.5", "-p", &offset]);
    let (shared, sim) = start_sim(d, 1.2);
    let t0 = Instant::now();
    let rep = report(
        spawn_action_lifecycle_peer(&py, d, "action", fqn),
        "cyclone_action_lifecycle.py action",
    );
    let wall = t0.elapsed().as_secs_f64();
    shared.stop.store(true, Ordering::SeqCst);
    let _ = sim.join();
    node.terminate();
    let log = node.log_text();
    let action_paths = ACTION_SERVICES.map(|s| format!("dock/_action/{s}"));
    let paths: Vec<&str> = action_paths.iter().map(String::as_str).collect();
    check_cyclone_decisions(&log, fqn, &paths);
    check_echoed_once(&rep, &ACTION_SERVICES);
    for t in ["feedback", "status"] {
        check_endpoints(&rep, t, &["writers"]);
        assert_eq!(rep["undecodable"][t], 0, "{t}: undecodable samples");
    }
    let ids = &rep["goal_ids"];
    let (ga, gb, gu) = (&ids["a"], &ids["b"], &ids["unknown"]);

    // get_result of a goal the node never had: at once, UNKNOWN.
    let c = call(&rep, "result_unknown");
    let r = &c["reply"];
    assert_eq!(r["status"], 0, "unknown goal: {r}");
    assert_eq!(r["result"]["success"], false, "unknown goal: {r}");
    assert_eq!(r["result"]["error_code"], 999, "unknown goal: {r}");
    let unknown_ms = f64_of(&c["ms"], "result_unknown ms");
    assert!(unknown_ms < 1000.0, "unknown goal answered at once: {c}");

    // Goal A: accepted, cancelled by id, its get_result answered when it ended.
    let acc_a = reply(&rep, "goal_a");
    assert_eq!(acc_a["accepted"], true, "goal A: {acc_a}");
    let stamp_a = &acc_a["stamp"];
    assert!(
        stamp_a["sec"].as_i64().unwrap_or(0) > 0,
        "goal A's stamp: {stamp_a}"
    );
    let cancel = call(&rep, "cancel_a");
    assert_eq!(
        cancel["reply"],
        serde_json::json!({
            "return_code": 0,
            "goals_canceling": [{"goal_id": {"uuid": ga}, "stamp": stamp_a}],
        }),
        "cancel A: ERROR_NONE, A canceling"
    );
    let res_a = call(&rep, "result_a");
    let r = &res_a["reply"];
    assert_eq!(r["status"], 5, "goal A CANCELED: {r}");
    assert_eq!(r["result"]["success"], false, "goal A: {r}");
    assert_eq!(r["result"]["error_code"], 905, "goal A CANCELLED: {r}");
    assert_eq!(r["result"]["reason"], "cancel_requested", "goal A: {r}");
    assert!(
        f64_of(&res_a["t_reply"], "t_reply") >= f64_of(&cancel["t_sent"], "t_sent"),
        "goal A's get_result answered when it ended, not before the cancel: {res_a} {cancel}"
    );
    assert_eq!(
        reply(&rep, "cancel_a_again"),
        &serde_json::json!({"return_code": 3, "goals_canceling": []}),
        "a cancel of the finished goal: ERROR_GOAL_TERMINATED"
    );

    // Goal B: docks; get_result answered at its end, and again from the node's cache.
    let acc_b = reply(&rep, "goal_b");
    assert_eq!(acc_b["accepted"], true, "goal B: {acc_b}");
    let stamp_b = &acc_b["stamp"];
    let res_b = call(&rep, "result_b");
    let r = &res_b["reply"];
    assert_eq!(r["status"], 4, "goal B SUCCEEDED: {r}");
    assert_eq!(r["result"]["success"], true, "goal B: {r}");
    assert_eq!(r["result"]["error_code"], 0, "goal B: {r}");
    let reason = r["result"]["reason"].as_str().unwrap_or("");
    assert!(
        ["standoff_reached", "stalled"].contains(&reason),
        "goal B: {r}"
    );
    let standoff = f64_of(&r["result"]["standoff_estimate"], "standoff_estimate");
    assert!((0.0..0.2).contains(&standoff), "goal B: {r}");
    let dock_s = f64_of(&res_b["ms"], "result_b ms") / 1e3;
    assert!(
        dock_s > 2.0,
        "goal B's get_result waited for the approach: {res_b}"
    );
    let again = call(&rep, "result_b_again");
    assert_eq!(&again["reply"], r, "the same result from the cache");
    assert!(
        f64_of(&again["ms"], "result_b_again ms") < 1000.0,
        "a finished goal's result answered at once: {again}"
    );

    // Feedback: only the two goals', decoded, the approach visible in it.
    let fb = rep["topics"]["feedback"].as_array().expect("feedback");
    let of = |id: &Value| -> Vec<&Value> {
        fb.iter()
            .filter(|f| &f["goal_id"]["uuid"] == id)
            .map(|f| &f["feedback"])
            .collect()
    };
    let (fb_a, fb_b) = (of(ga), of(gb));
    assert_eq!(
        fb_a.len() + fb_b.len(),
        fb.len(),
        "feedback for other goal ids: {fb:?}"
    );
    assert!(
        fb_a.iter()
            .any(|f| f["speed"].as_f64().unwrap_or(0.0) > 0.05),
        "goal A moving: {fb_a:?}"
    );
    assert!(fb_b.len() >= 20, "goal B: {} feedback messages", fb_b.len());
    for f in &fb_b {
        let st = f["state"].as_str().unwrap_or("");
        assert!(
            ["approaching", "docked"].contains(&st),
            "goal B feedback {f}"
        );
    }
    let finite_tau = fb_b.iter().filter(|f| f["tau"].as_f64().is_some()).count();
    assert!(
        2 * finite_tau >= fb_b.len(),
        "goal B: finite tau in {finite_tau} of {} feedback messages",
        fb_b.len()
    );
    let last = fb_b[fb_b.len() - 1];
    let elapsed = last["elapsed"]["sec"].as_f64().unwrap_or(0.0)
        + last["elapsed"]["nanosec"].as_f64().unwrap_or(0.0) * 1e-9;
    assert!(elapsed > 1.0, "goal B's last feedback: {last}");

    // Status: A executing then canceled (canceling in between, if that array was not
    // overwritten first: keep last 1), B executing then succeeded; their accept stamps.
    let status = rep["topics"]["status"].as_array().expect("status");
    let sa = statuses_of(status, ga.as_str().unwrap());
    assert!(sa == [2, 5] || sa == [2, 3, 5], "goal A's statuses: {sa:?}");
    assert_eq!(
        statuses_of(status, gb.as_str().unwrap()),
        [2, 4],
        "goal B's statuses"
    );
    assert!(
        statuses_of(status, gu.as_str().unwrap()).is_empty(),
        "the unknown goal never in the status array"
    );
    for m in status {
        for g in m["status_list"].as_array().unwrap() {
            let info = &g["goal_info"];
            let want = if info["goal_id"]["uuid"] == *ga {
                stamp_a
            } else {
                stamp_b
            };
            assert_eq!(&info["stamp"], want, "accept stamp in the status: {g}");
        }
    }

    let immediate: Vec<f64> = rep["calls"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["what"] != "result_a" && c["what"] != "result_b")
        .filter_map(|c| c["ms"].as_f64())
        .collect();
    println!(
        "Cyclone-layout action client: {} calls on 3 services, each answered once with its header; immediate replies median {:.1} ms (unknown goal {unknown_ms:.1} ms); goal A cancelled while moving (CANCELED, 905), goal B docked in {dock_s:.1} s (standoff estimate {standoff:.3} m; {} feedback, {} with finite tau; statuses A {sa:?}, B [2, 4] over {} status arrays); peer {wall:.1} s",
        rep["calls"].as_array().unwrap().len(),
        median(immediate),
        fb_b.len(),
        finite_tau,
        status.len(),
    );
}

#[test]
fn cyclone_layout_client_walks_the_lifecycle() {
    note_dds_isolation();
    let Some(py) = cyclone_python() else {
        return skip_or_fail("FLOW_DOCKING_PYTHON (the Cyclone DDS venv)");
    };
    let d = test_domain(3);
    let mut node = spawn_node_with(d, &["-r", "__ns:=/robot1", "-p", "lifecycle:=true"]);
    let t0 = Instant::now();
    let rep = report(
        spawn_action_lifecycle_peer(&py, d, "lifecycle", FQN),
        "cyclone_action_lifecycle.py lifecycle",
    );
    let wall = t0.elapsed().as_secs_f64();
    node.terminate();
    let log = node.log_text();
    check_cyclone_decisions(&log, FQN, &LIFECYCLE_SERVICES);
    check_echoed_once(&rep, &LIFECYCLE_SERVICES);
    check_endpoints(&rep, "transition_event", &["writers"]);
    assert_eq!(rep["undecodable"]["transition_event"], 0);

    let st = |id: u8| serde_json::json!({"id": id, "label": state_msg(id).label});
    let desc = |id: u8, label: &str, from: u8, to: u8| {
        serde_json::json!({
            "transition": {"id": id, "label": label},
            "start_state": st(from),
            "goal_state": st(to),
        })
    };
    let state = |what: &str| &reply(&rep, what)["current_state"];
    let transitions = |what: &str| &reply(&rep, what)["available_transitions"];
    let changed = |what: &str| &reply(&rep, what)["success"];
    assert_eq!(state("state_initial"), &st(1), "starts unconfigured");
    assert_eq!(
        transitions("transitions_unconfigured"),
        &serde_json::json!([desc(1, "configure", 1, 10), desc(5, "shutdown", 1, 12)])
    );
    let states = reply(&rep, "states")["available_states"]
        .as_array()
        .expect("available_states");
    let ids: Vec<u64> = states.iter().map(|s| s["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, [0, 1, 2, 3, 4, 10, 11, 12, 13, 14, 15], "11 states");
    assert_eq!(
        states[4],
        serde_json::json!({"id": 4, "label": "finalized"})
    );
    assert_eq!(states[10]["label"], "errorprocessing");
    let graph = transitions("graph").as_array().expect("graph");
    assert_eq!(graph.len(), 25, "the transition graph");
    assert_eq!(graph[0], desc(1, "configure", 1, 10));
    assert_eq!(graph[24], desc(62, "transition_error", 15, 4));
    assert_eq!(
        transitions("graph"),
        &serde_json::to_value(Lifecycle::transition_graph()).unwrap(),
        "every transition decoded as the node holds it"
    );
    assert_eq!(changed("configure"), true);
    assert_eq!(state("state_configured"), &st(2), "inactive");
    assert_eq!(
        changed("deactivate_refused"),
        false,
        "deactivate from inactive"
    );
    assert_eq!(state("state_after_refusal"), &st(2), "still inactive");
    assert_eq!(changed("activate_by_label"), true);
    assert_eq!(state("state_active"), &st(3), "active");
    assert_eq!(
        transitions("transitions_active"),
        &serde_json::json!([desc(4, "deactivate", 3, 14), desc(7, "shutdown", 3, 12)])
    );
    assert_eq!(changed("deactivate"), true);
    assert_eq!(changed("cleanup"), true);
    assert_eq!(state("state_cleaned_up"), &st(1), "unconfigured");
    assert_eq!(changed("shutdown"), true);
    assert_eq!(state("state_final"), &st(4), "finalized");
    assert_eq!(transitions("transitions_finalized"), &serde_json::json!([]));
    assert!(
        log.contains("~/change_state refused: transition id 4 is not available in state inactive"),
        "the refusal logged:\n{log}"
    );

    // ~/transition_event: two per successful change, none for the refused one.
    let events = rep["topics"]["transition_event"]
        .as_array()
        .expect("transition_event");
    let want: [(u8, &str, u8, u8); 10] = [
        (1, "configure", 1, 10),
        (10, "transition_success", 10, 2),
        (3, "activate", 2, 13),
        (30, "transition_success", 13, 3),
        (4, "deactivate", 3, 14),
        (40, "transition_success", 14, 2),
        (2, "cleanup", 2, 11),
        (20, "transition_success", 11, 1),
        (5, "shutdown", 1, 12),
        (50, "transition_success", 12, 4),
    ];
    let got: Vec<Value> = events
        .iter()
        .map(|e| {
            serde_json::json!({
                "transition": e["transition"],
                "start_state": e["start_state"],
                "goal_state": e["goal_state"],
            })
        })
        .collect();
    let want_json: Vec<Value> = want.iter().map(|w| desc(w.0, w.1, w.2, w.3)).collect();
    assert_eq!(got, want_json, "every ~/transition_event, in order");
    let stamps: Vec<u64> = events
        .iter()
        .map(|e| e["timestamp"].as_u64().unwrap_or(0))
        .collect();
    assert!(
        stamps[0] > 0 && stamps.windows(2).all(|w| w[0] <= w[1]),
        "event timestamps (ns): {stamps:?}"
    );
    // No event before the request that caused it.
    for (i, what) in [
        "configure",
        "activate_by_label",
        "deactivate",
        "cleanup",
        "shutdown",
    ]
    .iter()
    .enumerate()
    {
        let sent = f64_of(&call(&rep, what)["t_sent"], "t_sent");
        for e in &events[2 * i..2 * i + 2] {
            assert!(
                f64_of(&e["t"], "t") >= sent,
                "{what}: event {e} before the request"
            );
        }
    }
    let calls = rep["calls"].as_array().unwrap();
    println!(
        "Cyclone-layout lifecycle client: {} calls on 5 services, each answered once with its header, median {:.1} ms; {} transition events decoded; peer {wall:.1} s",
        calls.len(),
        median(latencies(calls)),
        events.len()
    );
}
