//! Shared helpers of the DDS tests (tests/ros_*.rs): the node as a child process, a probe
//! participant (subscriptions + service calls), safe DDS settings.
//!
//! DDS safety: `tests/run.sh` runs the suite in a private network namespace
//! (FLOW_DOCKING_NETNS=1). Every participant here is in any case localhost-only, on a domain id
//! distinct per test (a killed process's endpoints linger in discovery).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use flow_docking::msgs;
use flow_docking::ros::node::{make_context, topic};
use flow_docking::ros::qos;
use flow_docking::ros::types::trigger_service_type;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    GetParametersRequest, GetParametersResponse, SetParametersRequest, SetParametersResponse,
};
use ros2_client::{
    Client, Context, Name, Node, NodeName, NodeOptions, ServiceMapping, ServiceTypeName,
    Subscription,
};

/// A domain id for test number `n` (0..=9; the others: 90..109 in tests/ros_e2e.rs, 210..219
/// tests/ros_drive.rs, 220..229 tests/ros_rclpy.rs, 230..232 tests/ros_services.rs): distinct per test, and per process outside a
/// private namespace (lingering endpoints of an earlier run must not be heard).
pub fn domain(n: u16) -> u16 {
    let in_netns = std::env::var("FLOW_DOCKING_NETNS").as_deref() == Ok("1");
    let run = if in_netns {
        0
    } else {
        (std::process::id() % 10) as u16
    };
    110 + n * 10 + run
}

pub fn note_dds_isolation() {
    if std::env::var("FLOW_DOCKING_NETNS").as_deref() != Ok("1") {
        eprintln!(
            "note: not in tests/run.sh's private network namespace; DDS restricted to localhost (127.0.0.1)"
        );
    }
}

/// The node binary as a child process; SIGTERM and wait on drop.
pub struct NodeProcess {
    pub child: Child,
    pub log: PathBuf,
}

impl NodeProcess {
    pub fn spawn(domain: u16, ros_args: &[&str]) -> Self {
        let rust_log =
            std::env::var("RUST_LOG").unwrap_or_else(|_| flow_docking::ros::log_filter("info"));
        Self::spawn_with_log(domain, ros_args, &rust_log)
    }

    /// As [`Self::spawn`], with the node's `RUST_LOG` filter given.
    pub fn spawn_with_log(domain: u16, ros_args: &[&str], rust_log: &str) -> Self {
        let log = std::env::temp_dir().join(format!(
            "flow_docking_node_{}_{domain}.log",
            std::process::id()
        ));
        let f = std::fs::File::create(&log).unwrap();
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_flow_docking"));
        cmd.arg("run").arg("--ros-args").args(ros_args);
        cmd.env("ROS_DOMAIN_ID", domain.to_string())
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .env("RUST_LOG", rust_log)
            .stdout(Stdio::null())
            .stderr(f);
        let child = cmd.spawn().expect("spawn flow_docking run");
        Self { child, log }
    }

    /// SIGTERM (what `ros2 launch` and systemd send); returns the exit status.
    pub fn terminate(&mut self) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        self.child.wait().ok()
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for NodeProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.terminate();
        }
        if std::thread::panicking() {
            eprintln!(
                "---- node log ({}) ----\n{}",
                self.log.display(),
                self.log_text()
            );
        }
    }
}

/// A test participant that listens to the node and calls its services.
pub struct Probe {
    pub ctx: Context,
    pub node: Node,
    pub status: Subscription<msgs::DockingStatus>,
    pub tau: Subscription<msgs::Float64>,
    pub diag: Subscription<msgs::DiagnosticArray>,
    start: Client<msgs::TriggerRequest, msgs::TriggerResponse>,
    stop: Client<msgs::TriggerRequest, msgs::TriggerResponse>,
    set: Client<SetParametersRequest, SetParametersResponse>,
    get: Client<GetParametersRequest, GetParametersResponse>,
}

impl Probe {
    pub fn new(domain: u16, node_fqn: &str) -> Self {
        let ctx = make_context(domain, true).unwrap();
        let mut node = ctx
            .new_node(
                NodeName::new("/", "test_probe").unwrap(),
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .unwrap();
        let rq = qos::reliable_output();
        let status = node
            .create_subscription(
                &topic::<msgs::DockingStatus>(&node, &format!("{node_fqn}/status"), &rq).unwrap(),
                Some(rq.clone()),
            )
            .unwrap();
        let tau = node
            .create_subscription(
                &topic::<msgs::Float64>(&node, &format!("{node_fqn}/tau"), &rq).unwrap(),
                Some(rq.clone()),
            )
            .unwrap();
        let diag = node
            .create_subscription(
                &topic::<msgs::DiagnosticArray>(&node, "/diagnostics", &rq).unwrap(),
                Some(rq),
            )
            .unwrap();
        let sq = qos::service();
        let m = ServiceMapping::Enhanced;
        let n = |s: &str| Name::parse(&format!("{node_fqn}/{s}")).unwrap();
        let start = node
            .create_client(
                m,
                &n("start"),
                &trigger_service_type(),
                sq.clone(),
                sq.clone(),
            )
            .unwrap();
        let stop = node
            .create_client(
                m,
                &n("stop"),
                &trigger_service_type(),
                sq.clone(),
                sq.clone(),
            )
            .unwrap();
        let set = node
            .create_client(
                m,
                &n("set_parameters"),
                &ServiceTypeName::new("rcl_interfaces", "SetParameters"),
                sq.clone(),
                sq.clone(),
            )
            .unwrap();
        let get = node
            .create_client(
                m,
                &n("get_parameters"),
                &ServiceTypeName::new("rcl_interfaces", "GetParameters"),
                sq.clone(),
                sq,
            )
            .unwrap();
        Self {
            ctx,
            node,
            status,
            tau,
            diag,
            start,
            stop,
            set,
            get,
        }
    }

    /// Calls a service: (re)sends the request every 300 ms until a response arrives (requests
    /// sent before discovery matched are lost; all our requests are idempotent).
    fn call<Req: ros2_client::Message + Clone + 'static, Resp: ros2_client::Message + 'static>(
        client: &Client<Req, Resp>,
        req: Req,
        timeout: Duration,
    ) -> Option<Resp> {
        let t = Instant::now();
        while t.elapsed() < timeout {
            let id = client.send_request(req.clone()).ok()?;
            let sent = Instant::now();
            while sent.elapsed() < Duration::from_millis(300) {
                match client.receive_response() {
                    Ok(Some((rid, resp))) if rid == id => return Some(resp),
                    _ => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        }
        None
    }

    pub fn start(&self) -> msgs::TriggerResponse {
        Self::call(
            &self.start,
            msgs::TriggerRequest::default(),
            Duration::from_secs(15),
        )
        .expect("~/start answered")
    }

    pub fn stop(&self) -> msgs::TriggerResponse {
        Self::call(
            &self.stop,
            msgs::TriggerRequest::default(),
            Duration::from_secs(15),
        )
        .expect("~/stop answered")
    }

    pub fn set_double(&self, name: &str, v: f64) -> raw::SetParametersResult {
        let value =
            flow_docking::ros::params_service::to_ros(&flow_docking::params::ParamValue::Double(v));
        let req = SetParametersRequest {
            parameter: vec![raw::Parameter {
                name: name.into(),
                value,
            }],
        };
        let r =
            Self::call(&self.set, req, Duration::from_secs(15)).expect("set_parameters answered");
        r.results.into_iter().next().expect("one result")
    }

    pub fn set_bool(&self, name: &str, v: bool) -> raw::SetParametersResult {
        let value =
            flow_docking::ros::params_service::to_ros(&flow_docking::params::ParamValue::Bool(v));
        let req = SetParametersRequest {
            parameter: vec![raw::Parameter {
                name: name.into(),
                value,
            }],
        };
        let r =
            Self::call(&self.set, req, Duration::from_secs(15)).expect("set_parameters answered");
        r.results.into_iter().next().expect("one result")
    }

    pub fn get_double(&self, name: &str) -> f64 {
        let r = Self::call(
            &self.get,
            GetParametersRequest {
                names: vec![name.into()],
            },
            Duration::from_secs(15),
        )
        .expect("get_parameters answered");
        assert_eq!(
            r.values[0].ptype,
            raw::ParameterType::DOUBLE,
            "{name} is a double"
        );
        r.values[0].double_value
    }

    /// Drains ~/status (with arrival instants).
    pub fn statuses(&self) -> Vec<(Instant, msgs::DockingStatus)> {
        let mut v = Vec::new();
        while let Ok(Some((m, _))) = self.status.take() {
            v.push((Instant::now(), m));
        }
        v
    }

    pub fn taus(&self) -> Vec<f64> {
        let mut v = Vec::new();
        while let Ok(Some((m, _))) = self.tau.take() {
            v.push(m.data);
        }
        v
    }

    pub fn diagnostics(&self) -> Vec<msgs::DiagnosticArray> {
        let mut v = Vec::new();
        while let Ok(Some((m, _))) = self.diag.take() {
            v.push(m);
        }
        v
    }
}

/// Waits until `f` holds (polling every 10 ms) or `timeout` passes.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    f()
}

/// The repository root (for tests/peers, msgs/, config/).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}
