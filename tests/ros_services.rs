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
//!
//! Both need the venvs `tests/run.sh` creates (FLOW_DOCKING_PYTHON; tests/.venv-ros2 for the
//! second). Outside tests/run.sh without them the tests are skipped with a loud message; inside
//! it (FLOW_DOCKING_NETNS=1) a missing venv is a failure.

mod ros_support;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use flow_docking::msgs;
use flow_docking::params::Params;
use flow_docking::ros::node::make_context;
use flow_docking::ros::params_service::ParamState;
use flow_docking::ros::qos;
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

/// A domain of its own per test (the other DDS tests use 110..229; 232 is the RTPS maximum).
fn test_domain(i: u16) -> u16 {
    if in_netns() { 230 + i } else { domain(i) }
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

/// The node, with the service module's per-client layout decisions in its log.
fn spawn_node(d: u16) -> NodeProcess {
    let filter = format!(
        "{},flow_docking::ros::service=debug",
        flow_docking::ros::log_filter("info")
    );
    NodeProcess::spawn_with_log(d, &["-r", "__ns:=/robot1"], &filter)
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
        // One request reader and one reply writer per service (Fast DDS's wait_for_service
        // counts them), both RustDDS (vendor 01.12).
        let ep = &rep["endpoints"][s];
        for k in ["request_readers", "reply_writers"] {
            let g = ep[k].as_array().unwrap_or_else(|| panic!("{s}: no {k}"));
            assert_eq!(g.len(), 1, "{s}: {k} {g:?}");
            assert!(
                g[0].as_str().unwrap().starts_with("01.12."),
                "{s}: {k} {g:?}"
            );
        }
    }
    let soak = &rep["soak"];
    if soak["calls"].as_u64().unwrap_or(0) > 0 {
        assert_eq!(soak["missing"], 0, "cyclone soak: {soak}");
        assert_eq!(soak["bad"], 0, "cyclone soak: {soak}");
    }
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
    let key = format!("service {FQN}/{s}: client ");
    log.lines()
        .filter(|l| l.contains(&key) && l.contains(" layout ("))
        .collect()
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
    let log = node.log_text();
    for s in SERVICES {
        let lines = layout_lines(&log, s);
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
