//! The `flow_docking` ROS 2 node: subscriptions → [`Pipeline`] → publications.
//!
//! One thread, one async loop (smol): image frames are handled as they arrive (the newest one
//! when several queued up — older ones are counted as dropped, never processed late); a 20 ms
//! tick answers services, runs the watchdog (`Pipeline::on_tick`) and publishes diagnostics.
//!
//! # Time
//! Frame stamps come from the images' headers (the estimator's Δt). The watchdog and
//! start/stop need "now" *in the camera's time base*, which may be offset from the node's
//! clock (a camera stamping with its own clock, or a bag replayed live). The node therefore
//! maps its own clock to stamp time through the last frame: `now_stamp = last_stamp +
//! (now − arrival_of_last_frame)`. The watchdog thus measures time since the last frame
//! *arrived*, independent of clock offsets. With `use_sim_time` the node's clock is `/clock`
//! (`rosgraph_msgs/Clock`, subscribed here; ros2-client's own subscription uses a wrong type).
//! A frame stamped exactly zero (an unconfigured driver) is stamped on arrival, with a warning.
//!
//! # Commands
//! `cmd_vel` is published for every frame while approaching, and a zero command whenever the
//! state leaves `approaching` (stop, abort, docked, stale camera, shutdown) — repeated for
//! three outputs so a lost sample cannot leave the base moving. While idle nothing is
//! published (the node does not fight teleop).
//!
//! # Goals and the lifecycle
//! `~/dock` ([`super::dock_action`]) drives one approach per goal, as Nav2's docking server is
//! driven: accepted goals start the approach with the goal's overrides, every processed frame
//! sends feedback, the supervisor's end state ends the goal; a cancel or a new goal commands
//! zero at once (the next 20 ms tick). `~/start`/`~/stop` stay and act on the same approach
//! (`~/stop` ends a running goal ABORTED, code CANCELLED). With `lifecycle:=true`
//! ([`super::lifecycle`]) the node starts unconfigured: frames are ignored until `configure`;
//! inactive, frames are processed and diagnostics published but `~/start` and goals are
//! refused; `activate` allows motion (and runs `autostart`); `deactivate`, `cleanup` and
//! `shutdown` command zero first and end a running goal.
//!
//! # Odometry (`use_odometry`)
//! The measured speed of a frame is the latest odometry twist if it arrived within
//! `watchdog_timeout`; older odometry is stale and never used. Stale odometry while approaching
//! aborts the approach with zero velocity (`stale_odometry`, logged as a warning and reported
//! on /diagnostics) — the same budget as the image watchdog; it usually means the base driver
//! that publishes it died or hung. A stale source also makes the supervisor forget the last
//! measured speed, so a later `~/start` begins from rest, not from a speed the robot may no
//! longer have; `~/start` (and autostart) with stale or missing odometry is refused the same way.

use std::collections::HashMap;
use std::net::Ipv4Addr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use futures::{FutureExt, StreamExt};
use ros2_client::dds::rustdds;
use ros2_client::{
    Context, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};

use super::args::RosArgs;
use super::dock_action::{DockActionServer, NewGoal, error_code, goal_params};
use super::lifecycle::{Callback, CallbackResult, state as lc_state};
use super::lifecycle_service::LifecycleServer;
use super::params_service::{ParamServers, ParamState};
use super::qos;
use super::service::{RequestId, Service};
use super::types::RosMessage;
use crate::camera::Intrinsics;
use crate::control::command::{Command, DockState, Reason, TauSource};
use crate::estimator::types::Estimate;
use crate::msgs;
use crate::params::Params;
use crate::pipeline::{Frame, FrameImage, Output, Pipeline};

/// Default topic names (all remappable with `-r`). The robot's own topics are relative, so a
/// namespace (`-r __ns:=/robot1`, a launch file's `namespace=`) moves them with the node
/// (`/robot1/camera/image_raw`, `/robot1/cmd_vel`); `/clock` and `/diagnostics` stay absolute as
/// in ROS 2.
pub mod topics {
    pub const IMAGE: &str = "camera/image_raw";
    pub const CAMERA_INFO: &str = "camera/camera_info";
    pub const ODOM: &str = "odom";
    pub const CMD_VEL: &str = "cmd_vel";
    pub const CLOCK: &str = "/clock";
    pub const DIAGNOSTICS: &str = "/diagnostics";
    pub const TAU: &str = "~/tau";
    pub const STATUS: &str = "~/status";
    pub const DEBUG_IMAGE: &str = "~/debug_image";
    pub const START: &str = "~/start";
    pub const STOP: &str = "~/stop";
    pub const DOCK: &str = "~/dock";
}

/// Period of the service / watchdog tick.
const TICK: Duration = Duration::from_millis(20);
/// Zero commands sent after leaving `approaching`.
const ZERO_REPEATS: u32 = 3;

/// A DDS participant wrapped as a ROS 2 context on `domain_id`; `localhost_only` restricts
/// discovery and traffic to 127.0.0.1 (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST).
pub fn make_context(domain_id: u16, localhost_only: bool) -> anyhow::Result<Context> {
    let mut b = rustdds::DomainParticipantBuilder::new(domain_id);
    if localhost_only {
        b = b.with_only_networks([Ipv4Addr::LOCALHOST]);
    }
    let dp = b
        .build()
        .map_err(|e| anyhow::anyhow!("DDS participant on domain {domain_id}: {e:?}"))?;
    Context::from_domain_participant(dp).map_err(|e| anyhow::anyhow!("ROS context: {e:?}"))
}

/// Creates a topic of message type `M` under the resolved (remapped) name of `name`.
pub fn topic<M: RosMessage>(
    node: &Node,
    fq_name: &str,
    qos: &QosProfile,
) -> anyhow::Result<rustdds::Topic> {
    let n = Name::parse(fq_name).map_err(|e| anyhow::anyhow!("topic name '{fq_name}': {e}"))?;
    node.create_topic(&n, M::type_name(), qos)
        .map_err(|e| anyhow::anyhow!("topic {fq_name}: {e:?}"))
}

/// What the node did, returned when it shuts down.
#[derive(Clone, Debug, Default)]
pub struct NodeSummary {
    pub frames_received: u64,
    pub frames_processed: u64,
    /// Frames skipped because a newer one was already queued.
    pub frames_dropped: u64,
    /// Processed frames the pipeline could not use at all (malformed, unknown encoding, no
    /// intrinsics, a bad stamp).
    pub frames_rejected: u64,
    /// Image arrival → cmd_vel published (ms), per processed frame that published.
    pub latencies_ms: Vec<f64>,
    pub final_state: Option<DockState>,
}

pub use crate::stats::median_p99;

fn wall_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

enum CmdPub {
    Plain(Publisher<msgs::Twist>),
    Stamped(Publisher<msgs::TwistStamped>),
}

enum Incoming {
    Raw(msgs::Image),
    Compressed(msgs::CompressedImage),
}

/// Logs a message at most once per 5 s per kind.
#[derive(Default)]
struct Throttle(HashMap<String, Instant>);

impl Throttle {
    fn warn(&mut self, key: &str, msg: &str) {
        let now = Instant::now();
        let due = self
            .0
            .get(key)
            .is_none_or(|t| now.duration_since(*t) > Duration::from_secs(5));
        if due {
            log::warn!("{msg}");
            self.0.insert(key.to_string(), now);
        }
    }
}

/// Everything but the frame subscription (whose stream borrows it for the loop's life).
struct Core {
    /// The node's DDS endpoints: what it publishes, subscribes to and serves.
    io: Endpoints,
    /// What `/diagnostics` reports about the frames (rates, last warning, rejections).
    health: Health,
    args: RosArgs,
    state: ParamState,
    pipeline: Pipeline,
    image_topic: String,
    info_topic: String,

    sim_now: Option<f64>,
    last_stamp: Option<f64>,
    last_arrival_node_time: f64,
    last_frame_instant: Option<Instant>,
    intrinsics: Option<Result<Intrinsics, String>>,
    measured_speed: Option<(f64, Instant)>,
    /// Odometry currently reported stale (logged once per episode).
    odom_stale: bool,
    last_state: DockState,
    zeros_left: u32,
    last_output: Option<Output>,
    throttle: Throttle,
    autostart_pending: bool,
    summary: NodeSummary,
}

/// The node's publishers, subscriptions and services (besides the camera image's).
struct Endpoints {
    cmd: CmdPub,
    tau: Publisher<msgs::Float64>,
    status: Publisher<msgs::DockingStatus>,
    diag: Publisher<msgs::DiagnosticArray>,
    debug: Publisher<msgs::Image>,
    debug_gate: super::debug_image::DebugImageGate,
    info_sub: Subscription<msgs::CameraInfo>,
    odom_sub: Option<Subscription<msgs::Odometry>>,
    clock_sub: Option<Subscription<msgs::Clock>>,
    start_srv: Service<msgs::TriggerRequest, msgs::TriggerResponse>,
    stop_srv: Service<msgs::TriggerRequest, msgs::TriggerResponse>,
    param_srv: ParamServers,
    action: DockActionServer,
    /// The lifecycle services when `lifecycle:=true` (a managed node).
    lifecycle: Option<LifecycleServer>,
    rosout: Option<RosoutOut>,
}

/// The frame statistics `/diagnostics` reports.
struct Health {
    last_processing_ms: f64,
    last_warning: Option<(String, Instant)>,
    /// The last rejected frame's reason and when.
    last_rejection: Option<(String, Instant)>,
    /// Frames processed and rejected since the last /diagnostics.
    diag_window: (u64, u64),
    last_diag: Instant,
    rate_window: (u64, Instant),
    image_rate: f64,
}

/// The node's `/rosout` publisher and the records queued for it ([`super::rosout`]).
struct RosoutOut {
    publisher: Publisher<msgs::Log>,
    records: std::sync::mpsc::Receiver<super::rosout::Record>,
    /// rcl's logger name of the node (`robot1.flow_docking`).
    name: String,
}

impl RosoutOut {
    /// Publishes every queued record.
    fn flush(&self) {
        while let Ok(r) = self.records.try_recv() {
            if let Err(e) = self.publisher.publish(super::rosout::to_msg(r, &self.name)) {
                // Not through `log`: that would queue another record.
                eprintln!("/rosout publish failed: {e:?}");
                break;
            }
        }
    }
}

impl Drop for RosoutOut {
    fn drop(&mut self) {
        self.flush();
        super::rosout::detach();
    }
}

/// Checks ROS_DISTRO the way an integrator needs it: unset is normal (no ROS install is
/// needed), another distribution than the messages' is worth a warning.
fn check_ros_distro() {
    match std::env::var("ROS_DISTRO") {
        Err(_) => {
            log::debug!("ROS_DISTRO is not set (no ROS 2 install needed; messages are Jazzy's)")
        }
        Ok(d) if d == "jazzy" || d == "rolling" => {}
        Ok(d) => log::warn!(
            "ROS_DISTRO={d}: the node speaks ROS 2 Jazzy's messages and graph conventions; peers of other distributions may not match"
        ),
    }
}

/// Runs the node until `shutdown` becomes true (Ctrl-C / SIGTERM in `flow_docking run`).
pub fn run(args: RosArgs, shutdown: Arc<AtomicBool>) -> anyhow::Result<NodeSummary> {
    let ctx = make_context(args.domain_id, args.localhost_only)?;
    smol::block_on(run_on(&ctx, args, shutdown))
}

/// Runs the node on an existing context.
pub async fn run_on(
    ctx: &Context,
    args: RosArgs,
    shutdown: Arc<AtomicBool>,
) -> anyhow::Result<NodeSummary> {
    // Records from here on reach /rosout once its publisher exists.
    let rosout_records = args.rosout_logs.then(super::rosout::attach);
    check_ros_distro();
    for n in &args.notes {
        log::warn!("{n}");
    }
    let p = args.params.clone();
    let node_name = NodeName::new(&args.namespace, &args.node_name)
        .map_err(|e| anyhow::anyhow!("node name: {e}"))?;
    // No ros2-client Spinner: we serve the parameter services and /clock ourselves.
    let mut node = ctx
        .new_node(
            node_name,
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| anyhow::anyhow!("creating node: {e}"))?;
    let fqn = args.fully_qualified_name();

    let image_depth = p.image_qos_depth.max(1) as usize;
    let sensor = qos::sensor(
        image_depth,
        qos::reliability_from_param(&p.image_qos_reliability),
    );
    let base_image = args.resolve(topics::IMAGE);
    let (raw_sub, comp_sub, image_topic) = if p.use_compressed {
        let t = args.resolve(&format!("{base_image}/compressed"));
        let tp = topic::<msgs::CompressedImage>(&node, &t, &sensor)?;
        (
            None,
            Some(node.create_subscription::<msgs::CompressedImage>(&tp, Some(sensor.clone()))?),
            t,
        )
    } else {
        let tp = topic::<msgs::Image>(&node, &base_image, &sensor)?;
        (
            Some(node.create_subscription::<msgs::Image>(&tp, Some(sensor.clone()))?),
            None,
            base_image.clone(),
        )
    };
    let info_topic = args.resolve(topics::CAMERA_INFO);
    let info_sub = {
        let tp = topic::<msgs::CameraInfo>(&node, &info_topic, &sensor)?;
        node.create_subscription(&tp, Some(sensor.clone()))?
    };
    let odom_sub = if p.use_odometry {
        let tp = topic::<msgs::Odometry>(&node, &args.resolve(topics::ODOM), &qos::odometry())?;
        Some(node.create_subscription(&tp, Some(qos::odometry()))?)
    } else {
        None
    };
    let clock_sub = if args.use_sim_time {
        let tp = topic::<msgs::Clock>(&node, &args.resolve(topics::CLOCK), &qos::clock())?;
        Some(node.create_subscription(&tp, Some(qos::clock()))?)
    } else {
        None
    };

    let out = qos::reliable_output();
    let cmd_topic = args.resolve(topics::CMD_VEL);
    let cmd = if p.enable_stamped_cmd_vel {
        let tp = topic::<msgs::TwistStamped>(&node, &cmd_topic, &out)?;
        CmdPub::Stamped(node.create_publisher(&tp, Some(out.clone()))?)
    } else {
        let tp = topic::<msgs::Twist>(&node, &cmd_topic, &out)?;
        CmdPub::Plain(node.create_publisher(&tp, Some(out.clone()))?)
    };
    let tau = node.create_publisher(
        &topic::<msgs::Float64>(&node, &args.resolve(topics::TAU), &out)?,
        Some(out.clone()),
    )?;
    let status = node.create_publisher(
        &topic::<msgs::DockingStatus>(&node, &args.resolve(topics::STATUS), &out)?,
        Some(out.clone()),
    )?;
    let diag = node.create_publisher(
        &topic::<msgs::DiagnosticArray>(&node, &args.resolve(topics::DIAGNOSTICS), &out)?,
        Some(out.clone()),
    )?;
    let dbg_qos = qos::camera_output(1);
    let debug = node.create_publisher(
        &topic::<msgs::Image>(&node, &args.resolve(topics::DEBUG_IMAGE), &dbg_qos)?,
        Some(dbg_qos),
    )?;
    let debug_gate =
        super::debug_image::DebugImageGate::new(debug.guid(), Some(&ctx.domain_participant()));

    let start_srv = Service::new_srv(
        &mut node,
        &args.resolve(topics::START),
        "std_srvs",
        "Trigger",
    )?;
    let stop_srv = Service::new_srv(
        &mut node,
        &args.resolve(topics::STOP),
        "std_srvs",
        "Trigger",
    )?;
    let param_srv = ParamServers::new(&mut node, &fqn)?;
    let action = DockActionServer::new(ctx, &mut node, &args.resolve(topics::DOCK))?;
    let lifecycle = if p.lifecycle {
        Some(LifecycleServer::new(&mut node, &fqn)?)
    } else {
        None
    };
    let rosout = match rosout_records {
        Some(records) => {
            let q = qos::rosout();
            let t = topic::<msgs::Log>(&node, "/rosout", &q)?;
            Some(RosoutOut {
                publisher: node.create_publisher(&t, Some(q))?,
                records,
                name: super::rosout::logger_name(&args.namespace, &args.node_name),
            })
        }
        None => None,
    };

    let pipeline = Pipeline::new(p.clone()).map_err(|e| anyhow::anyhow!("parameters: {e}"))?;
    log::info!(
        "{fqn}: listening on {image_topic} (+ {info_topic}), commanding {cmd_topic} ({}), domain {}{}{}",
        if p.enable_stamped_cmd_vel {
            "TwistStamped"
        } else {
            "Twist"
        },
        args.domain_id,
        if args.localhost_only {
            ", localhost only"
        } else {
            ""
        },
        match (p.lifecycle, p.autostart) {
            (true, _) => "; managed node (lifecycle): unconfigured until configure",
            (false, true) => ", autostart",
            (false, false) => "; call ~/start or send a ~/dock goal to dock",
        },
    );

    if !p.use_odometry && p.min_drive_speed == 0.0 {
        log::info!(
            "no odometry and min_drive_speed 0: on a base with a motor deadband the slow final approach stalls and the speed model loses track (simulated: collisions); set min_drive_speed at or above the deadband, or use_odometry (README \"Tuning\")"
        );
    }
    let mut core = Core {
        io: Endpoints {
            cmd,
            tau,
            status,
            diag,
            debug,
            debug_gate,
            info_sub,
            odom_sub,
            clock_sub,
            start_srv,
            stop_srv,
            param_srv,
            action,
            lifecycle,
            rosout,
        },
        health: Health {
            last_processing_ms: f64::NAN,
            last_warning: None,
            last_rejection: None,
            diag_window: (0, 0),
            last_diag: Instant::now(),
            rate_window: (0, Instant::now()),
            image_rate: 0.0,
        },
        state: ParamState {
            params: p,
            use_sim_time: args.use_sim_time,
        },
        args,
        pipeline,
        image_topic,
        info_topic,
        sim_now: None,
        last_stamp: None,
        last_arrival_node_time: 0.0,
        last_frame_instant: None,
        intrinsics: None,
        measured_speed: None,
        odom_stale: false,
        last_state: DockState::Idle,
        zeros_left: 0,
        last_output: None,
        throttle: Throttle::default(),
        autostart_pending: false,
        summary: NodeSummary::default(),
    };
    // autostart: begin the approach with the first frame (when the camera is live and the
    // stamp base known), not at launch, so a slow camera cannot trip the watchdog at once.
    // A managed node runs autostart on activation.
    core.autostart_pending = core.state.params.autostart && core.io.lifecycle.is_none();
    // The declarations on /parameter_events, as rclcpp announces them.
    core.io
        .param_srv
        .announce(&core.state, msgs::Time::from_secs(core.node_now()));

    // The frame stream: exactly one of the two subscriptions exists.
    let mut frames: futures::stream::LocalBoxStream<'_, Incoming> = match (&raw_sub, &comp_sub) {
        (Some(s), _) => s
            .async_stream()
            .filter_map(|r| async move {
                r.map_err(|e| log::warn!("image receive error: {e:?}"))
                    .ok()
                    .map(|(m, _)| Incoming::Raw(m))
            })
            .boxed_local(),
        (None, Some(s)) => s
            .async_stream()
            .filter_map(|r| async move {
                r.map_err(|e| log::warn!("image receive error: {e:?}"))
                    .ok()
                    .map(|(m, _)| Incoming::Compressed(m))
            })
            .boxed_local(),
        (None, None) => unreachable!("one image subscription is always created"),
    };
    let mut tick = async_io::Timer::interval(TICK);

    while !shutdown.load(Ordering::SeqCst) {
        futures::select! {
            f = frames.next().fuse() => {
                let Some(mut f) = f else { break };
                let arrival = Instant::now();
                core.summary.frames_received += 1;
                // Process only the newest queued frame.
                loop {
                    let newer = match (&raw_sub, &comp_sub) {
                        (Some(s), _) => s.take().ok().flatten().map(|(m, _)| Incoming::Raw(m)),
                        (_, Some(s)) => s.take().ok().flatten().map(|(m, _)| Incoming::Compressed(m)),
                        _ => None,
                    };
                    match newer {
                        Some(n) => {
                            f = n;
                            core.summary.frames_received += 1;
                            core.summary.frames_dropped += 1;
                        }
                        None => break,
                    }
                }
                core.on_image(f, arrival);
            }
            _ = tick.next().fuse() => core.on_tick(),
        }
    }
    core.shutdown();
    Ok(core.summary)
}

impl Core {
    /// The node's clock (s): `/clock` with use_sim_time, else the system clock.
    fn node_now(&self) -> f64 {
        if self.args.use_sim_time {
            self.sim_now.unwrap_or(0.0)
        } else {
            wall_now()
        }
    }

    /// "Now" in the time base of the frame stamps (see the module docs).
    fn now_stamp(&self) -> f64 {
        let now = self.node_now();
        match self.last_stamp {
            Some(s) => s + (now - self.last_arrival_node_time).max(0.0),
            None => now,
        }
    }

    fn poll_inputs(&mut self) {
        if let Some(c) = &self.io.clock_sub {
            while let Ok(Some((m, _))) = c.take() {
                self.sim_now = Some(m.clock.as_secs());
            }
        }
        while let Ok(Some((m, _))) = self.io.info_sub.take() {
            let rectified = self.state.params.camera_rectified;
            self.intrinsics = Some(m.camera_model(rectified).map_err(|e| e.to_string()));
        }
        if let Some(o) = &self.io.odom_sub {
            while let Ok(Some((m, _))) = o.take() {
                self.measured_speed = Some((m.twist.twist.linear.x, Instant::now()));
                if self.odom_stale {
                    self.odom_stale = false;
                    log::info!("odometry on {} back", self.args.resolve(topics::ODOM));
                }
            }
        }
    }

    /// With `use_odometry`: odometry arrived within `watchdog_timeout`. Always true without.
    fn odometry_fresh(&self) -> bool {
        self.io.odom_sub.is_none()
            || self.measured_speed.is_some_and(|(_, t)| {
                t.elapsed().as_secs_f64() <= self.state.params.watchdog_timeout
            })
    }

    /// The odometry watchdog (module docs): stale odometry → the supervisor forgets the
    /// measured speed, and an approach aborts with zero velocity (`stale_odometry`).
    fn check_odometry(&mut self, now: f64) {
        if self.odometry_fresh() {
            return;
        }
        if !self.odom_stale && self.measured_speed.is_some() {
            log::warn!(
                "odometry on {} stale (none for more than {} s): not used",
                self.args.resolve(topics::ODOM),
                self.state.params.watchdog_timeout
            );
        }
        self.odom_stale = true;
        if let Some(c) = self.pipeline.odometry_lost(now) {
            let msg = format!(
                "no odometry on {} for more than {} s while approaching: zero velocity, approach aborted ({})",
                self.args.resolve(topics::ODOM),
                self.state.params.watchdog_timeout,
                c.reason.as_str()
            );
            log::warn!("{msg}");
            self.health.last_warning = Some((msg, Instant::now()));
            self.publish_command(&c, false);
            self.publish_status_change(c, now);
        }
    }

    /// Reports a state change that no frame carries (watchdogs) on ~/status.
    fn publish_status_change(&self, c: Command, now: f64) {
        let header = msgs::Header {
            stamp: msgs::Time::from_secs(now),
            frame_id: String::new(),
        };
        let out = Output {
            estimate: None,
            command: c,
            warning: None,
            process_ms: f64::NAN,
        };
        let _ = self.io.status.publish(self.status_msg(&header, &out, None));
    }

    /// Intrinsics for an image of `w`×`h`: camera_info K (scaled when the image is a uniformly
    /// resized version of the calibrated one), else `None` — the pipeline then uses the
    /// camera.* parameters — with a warning.
    fn camera_intrinsics(&mut self) -> Option<Intrinsics> {
        match &self.intrinsics {
            None => {
                self.throttle.warn(
                    "no_info",
                    &format!(
                        "no camera_info on {} yet: using the camera.* parameters as intrinsics",
                        self.info_topic
                    ),
                );
                None
            }
            Some(Err(e)) => {
                let msg = format!(
                    "unusable camera_info on {} ({e}): using the camera.* parameters",
                    self.info_topic
                );
                self.throttle.warn("bad_info", &msg);
                None
            }
            // Another resolution of the same camera is rescaled by the pipeline
            // (`Intrinsics::for_image`, the one rule for every producer).
            Some(Ok(k)) => Some(*k),
        }
    }

    fn on_image(&mut self, f: Incoming, arrival: Instant) {
        self.poll_inputs();
        if !self.processing_enabled() {
            // Unconfigured or finalized (lifecycle): frames are not looked at.
            return;
        }
        let node_now = self.node_now();
        let (header, image) = match &f {
            Incoming::Raw(m) => (
                &m.header,
                FrameImage::Raw {
                    width: m.width,
                    height: m.height,
                    encoding: m.encoding.as_str(),
                    is_bigendian: m.is_bigendian != 0,
                    step: m.step,
                    data: &m.data,
                },
            ),
            // Decompressed inside the pipeline (`vision::decode::decompress`), as from bags.
            Incoming::Compressed(m) => (
                &m.header,
                FrameImage::Compressed {
                    format: m.format.as_str(),
                    data: &m.data,
                },
            ),
        };
        let header = header.clone();
        let mut stamp = header.stamp.as_secs();
        if header.stamp == msgs::Time::default() {
            self.throttle.warn(
                "zero_stamp",
                "image header stamp is zero: stamping frames on arrival",
            );
            stamp = node_now;
        }
        let intrinsics = self.camera_intrinsics();
        let wd = self.state.params.watchdog_timeout;
        let measured_speed = self
            .measured_speed
            .filter(|(_, t)| t.elapsed().as_secs_f64() <= wd)
            .map(|(v, _)| v);
        self.check_odometry(stamp);
        let frame = Frame {
            stamp,
            image,
            intrinsics,
            measured_speed,
        };
        // With use_odometry, autostart waits for odometry (a start without it is refused).
        if self.autostart_pending && self.motion_enabled() && self.odometry_fresh() {
            self.autostart_pending = false;
            let c = self.pipeline.start(stamp);
            log::info!("autostart: {} ({})", c.state.as_str(), c.reason.as_str());
            self.publish_command(&c, false);
        }
        let t0 = Instant::now();
        let out = self.pipeline.on_frame(&frame);
        self.health.last_processing_ms = t0.elapsed().as_secs_f64() * 1e3;
        self.last_stamp = Some(stamp);
        self.last_arrival_node_time = node_now;
        self.last_frame_instant = Some(arrival);
        self.summary.frames_processed += 1;

        if self.publish_command(&out.command, false) {
            self.summary
                .latencies_ms
                .push(arrival.elapsed().as_secs_f64() * 1e3);
        }
        if let Some(w) = &out.warning {
            let key: String = w.chars().take(24).collect();
            self.throttle.warn(&key, w);
            self.health.last_warning = Some((w.clone(), Instant::now()));
        }
        self.health.diag_window.0 += 1;
        if let (None, Some(w)) = (&out.estimate, &out.warning) {
            self.summary.frames_rejected += 1;
            self.health.diag_window.1 += 1;
            self.health.last_rejection = Some((w.clone(), Instant::now()));
        }
        // ~/tau: the τ the law acted on, whichever estimate supplied it.
        if out.command.tau.is_finite() {
            let _ = self.io.tau.publish(msgs::Float64 {
                data: out.command.tau,
            });
        }
        let st = self.status_msg(&header, &out, measured_speed);
        if let Err(e) = self.io.status.publish(st) {
            log::debug!("status publish: {e:?}");
        }
        self.send_feedback(&out.command);
        // Drawn only while someone subscribes, at most debug_image_rate per second.
        if self.state.params.publish_debug_image
            && self
                .io
                .debug_gate
                .should_render(arrival, self.state.params.debug_image_rate)
            && let Some(img) = super::debug_image::render(
                &header,
                &frame.image,
                &crate::plot::overlay::Overlay {
                    estimate: out.estimate.as_ref(),
                    // The grid flow is this frame's only when the frame gave an estimate.
                    flow: out
                        .estimate
                        .as_ref()
                        .map(|_| self.pipeline.estimator().grid_flow()),
                    command: Some(&out.command),
                    warning: out.warning.as_deref(),
                },
            )
            && let Err(e) = self.io.debug.publish(img)
        {
            log::debug!("debug image publish: {e:?}");
        }
        self.last_output = Some(out);
        self.health.rate_window.0 += 1;
    }

    /// Publishes a command if the rules of the module docs say so; returns whether it did.
    fn publish_command(&mut self, c: &Command, force: bool) -> bool {
        self.sync_goal(c);
        let mut c = *c;
        if c.state == DockState::Approaching && !self.motion_enabled() {
            // Never reached (start and goals are refused unless active); kept as the last
            // guard that an inactive managed node cannot command motion.
            c = self.pipeline.stop(c.stamp);
        }
        let c = &c;
        let moving = c.state == DockState::Approaching;
        if c.state != self.last_state && !moving {
            self.zeros_left = ZERO_REPEATS;
        }
        if self.last_state != c.state {
            log::info!(
                "state {} → {} ({})",
                self.last_state.as_str(),
                c.state.as_str(),
                c.reason.as_str()
            );
        }
        self.last_state = c.state;
        let send = force || moving || self.zeros_left > 0;
        if !send {
            return false;
        }
        let speed = if moving && c.speed.is_finite() {
            c.speed
        } else {
            0.0
        };
        if !moving {
            self.zeros_left = self.zeros_left.saturating_sub(1);
        }
        let twist = msgs::Twist::forward(speed);
        let r = match &self.io.cmd {
            CmdPub::Plain(p) => p.publish(twist).map_err(|e| format!("{e:?}")),
            CmdPub::Stamped(p) => p
                .publish(msgs::TwistStamped {
                    header: msgs::Header {
                        stamp: msgs::Time::from_secs(self.node_now()),
                        frame_id: self.state.params.cmd_vel_frame_id.clone(),
                    },
                    twist,
                })
                .map_err(|e| format!("{e:?}")),
        };
        if let Err(e) = r {
            self.throttle
                .warn("cmd_pub", &format!("cmd_vel publish failed: {e}"));
        }
        true
    }

    fn status_msg(
        &self,
        header: &msgs::Header,
        out: &Output,
        measured: Option<f64>,
    ) -> msgs::DockingStatus {
        let c = &out.command;
        let nan = f64::NAN;
        let mut s = msgs::DockingStatus {
            header: header.clone(),
            state: c.state.as_str().into(),
            reason: c.reason.as_str().into(),
            divergence: nan,
            divergence_ref: self.pipeline.params().divergence_ref,
            tau: nan,
            tau_foe: nan,
            tau_centre: nan,
            divergence_foe: nan,
            divergence_centre: nan,
            foe_x: nan,
            foe_y: nan,
            foe_valid: false,
            patch_divergence: vec![],
            valid_vectors: 0,
            total_vectors: 0,
            commanded_speed: if c.state == DockState::Approaching {
                c.speed
            } else {
                0.0
            },
            measured_speed: measured.unwrap_or(nan),
            standoff_estimate: c.standoff_estimate.unwrap_or(nan),
            processing_ms: self.health.last_processing_ms,
            tau_source: String::new(),
            tau_field: nan,
            divergence_field: nan,
            heading_x: nan,
            heading_y: nan,
            gain: self.pipeline.params().gain,
        };
        if let Some(e) = &out.estimate {
            fill_estimate(&mut s, e, c.tau_source);
        }
        // The τ the law acted on, whichever estimate (or the prediction) supplied it.
        s.tau = c.tau;
        s.tau_source = c.tau_source.as_str().into();
        s
    }

    /// Frames are processed (and diagnostics published): always, or when a managed node is
    /// inactive or active.
    fn processing_enabled(&self) -> bool {
        self.io.lifecycle.as_ref().is_none_or(|l| {
            !matches!(
                l.machine().current_id(),
                lc_state::UNCONFIGURED | lc_state::FINALIZED | lc_state::CONFIGURING
            )
        })
    }

    /// Motion may be commanded: always, or when a managed node is active.
    fn motion_enabled(&self) -> bool {
        self.io
            .lifecycle
            .as_ref()
            .is_none_or(|l| l.machine().is_active())
    }

    fn lifecycle_label(&self) -> String {
        self.io
            .lifecycle
            .as_ref()
            .map_or("unmanaged".into(), |l| l.machine().current().label)
    }

    /// Ends the running goal with `status`; the parameters without the goal's overrides are
    /// back in force.
    fn end_goal(&mut self, status: i8, error_code: u16, reason: &str, standoff: Option<f64>) {
        let Some(g) = self.io.action.active() else {
            return;
        };
        let result = msgs::DockResult {
            success: status == msgs::goal_status::SUCCEEDED,
            error_code,
            standoff_estimate: standoff
                .or_else(|| self.pipeline.standoff_estimate())
                .unwrap_or(f64::NAN),
            reason: reason.to_string(),
        };
        self.io.action.finish(&g.goal_id, status, result);
        if let Err(e) = self.pipeline.set_params(self.state.params.clone()) {
            log::warn!("restoring the parameters after a goal: {e}");
        }
    }

    /// A command's state ends the running goal: docked → SUCCEEDED; aborted → ABORTED with
    /// the failure's code; idle (stop, shutdown) → ABORTED, CANCELLED.
    fn sync_goal(&mut self, c: &Command) {
        if self.io.action.active().is_none() {
            return;
        }
        use msgs::{dock_error, goal_status};
        let (status, code) = match c.state {
            DockState::Approaching => return,
            DockState::Docked => (goal_status::SUCCEEDED, dock_error::NONE),
            DockState::Aborted => (
                goal_status::ABORTED,
                error_code(c.reason, self.pipeline.acquiring()),
            ),
            DockState::Idle => (goal_status::ABORTED, dock_error::CANCELLED),
        };
        self.end_goal(status, code, c.reason.as_str(), c.standoff_estimate);
    }

    /// Feedback for the running goal after a processed frame.
    fn send_feedback(&mut self, c: &Command) {
        if self.io.action.active().is_none() {
            return;
        }
        let moving = c.state == DockState::Approaching;
        self.io.action.send_feedback(msgs::DockFeedback {
            state: c.state.as_str().into(),
            reason: c.reason.as_str().into(),
            tau: c.tau,
            distance: c
                .standoff_estimate
                .or_else(|| self.pipeline.standoff_estimate())
                .unwrap_or(f64::NAN),
            speed: if moving { c.speed } else { 0.0 },
            elapsed: msgs::Duration::from_secs(self.node_now() - self.io.action.accepted_at),
        });
    }

    /// `~/dock`: cancels, new goals, results.
    fn poll_action(&mut self, now: f64) {
        use msgs::{dock_error, goal_status};
        if self.io.action.take_cancels().is_some() {
            log::info!("~/dock: goal cancelled: zero velocity");
            self.end_goal(
                goal_status::CANCELED,
                dock_error::CANCELLED,
                "cancel_requested",
                None,
            );
            let c = self.pipeline.stop(now);
            self.publish_command(&c, true);
        }
        for g in self.io.action.take_goals() {
            self.on_goal(g, now);
        }
        self.io.action.poll();
    }

    fn on_goal(&mut self, g: NewGoal, now: f64) {
        use msgs::{dock_error, goal_status};
        let stamp = msgs::Time::from_secs(self.node_now());
        if !self.motion_enabled() {
            let why = format!("the node is {} (lifecycle)", self.lifecycle_label());
            return self.io.action.reject(g, stamp, &why);
        }
        let params = match goal_params(&self.state.params, &g.goal) {
            Ok(p) => p,
            Err(e) => return self.io.action.reject(g, stamp, &e),
        };
        if self.io.action.active().is_some() {
            log::info!("~/dock: a new goal preempts the running one: zero velocity");
            self.end_goal(
                goal_status::CANCELED,
                dock_error::CANCELLED,
                "preempted",
                None,
            );
            let c = self.pipeline.stop(now);
            self.publish_command(&c, true);
        }
        if let Err(e) = self.pipeline.set_params(params) {
            return self.io.action.reject(g, stamp, &e.to_string());
        }
        let (id, goal) = (g.goal_id, g.goal);
        self.io.action.accept(g, stamp, self.node_now());
        log::info!(
            "~/dock goal {} accepted (standoff {}, D_ref {}, max_speed {}; 0 = parameter)",
            super::dock_action::short_id(&id),
            goal.standoff_distance,
            goal.divergence_ref,
            goal.max_speed
        );
        self.autostart_pending = false;
        let c = self.start_approach(now, "~/dock goal");
        self.publish_command(&c, false);
    }

    /// Starts an approach for `what` (`~/start`, a goal); with `use_odometry` and no fresh
    /// odometry the start is refused: aborted, `stale_odometry`.
    fn start_approach(&mut self, now: f64, what: &str) -> Command {
        let c = self.pipeline.start(now);
        if self.odometry_fresh() {
            return c;
        }
        self.odom_stale = true;
        match self.pipeline.odometry_lost(now) {
            Some(a) => {
                log::warn!(
                    "{what} refused: no odometry on {} within {} s",
                    self.args.resolve(topics::ODOM),
                    self.state.params.watchdog_timeout
                );
                a
            }
            None => c,
        }
    }

    /// Lifecycle requests (a managed node).
    fn poll_lifecycle(&mut self, now: f64) {
        let Some(mut lc) = self.io.lifecycle.take() else {
            return;
        };
        let stamp_ns = (self.node_now().max(0.0) * 1e9) as u64;
        for change in lc.take_changes() {
            lc.run(change, stamp_ns, |cb| self.on_transition(cb, now));
        }
        lc.poll();
        self.io.lifecycle = Some(lc);
    }

    /// The node's part of a lifecycle transition.
    fn on_transition(&mut self, cb: Callback, now: f64) -> CallbackResult {
        match cb {
            Callback::Configure | Callback::Cleanup => {
                // A fresh pipeline: no frame pair, intrinsics or measured speed from before.
                match Pipeline::new(self.state.params.clone()) {
                    Ok(p) => {
                        self.pipeline = p;
                        self.intrinsics = None;
                        self.last_stamp = None;
                        self.last_output = None;
                        CallbackResult::Success
                    }
                    Err(e) => {
                        log::warn!("lifecycle: parameters unusable: {e}");
                        CallbackResult::Failure
                    }
                }
            }
            Callback::Activate => {
                self.autostart_pending = self.state.params.autostart;
                CallbackResult::Success
            }
            Callback::Deactivate | Callback::Shutdown => {
                self.autostart_pending = false;
                self.end_goal(
                    msgs::goal_status::ABORTED,
                    msgs::dock_error::CANCELLED,
                    if cb == Callback::Shutdown {
                        "shutdown"
                    } else {
                        "deactivated"
                    },
                    None,
                );
                if self.pipeline.state() == DockState::Approaching {
                    log::info!("lifecycle: stopping the approach: zero velocity");
                }
                let c = self.pipeline.stop(now);
                self.publish_command(&c, true);
                CallbackResult::Success
            }
        }
    }

    fn on_tick(&mut self) {
        self.poll_inputs();
        self.io.debug_gate.poll();
        // Services.
        let now = self.now_stamp();
        let mut start_stop: Vec<(bool, RequestId)> = Vec::new();
        while let Some((id, _)) = self.io.start_srv.try_receive() {
            start_stop.push((true, id));
        }
        while let Some((id, _)) = self.io.stop_srv.try_receive() {
            start_stop.push((false, id));
        }
        for (start, id) in start_stop {
            if start && !self.motion_enabled() {
                let state = self.lifecycle_label();
                log::warn!("~/start refused: the node is {state} (lifecycle); activate it first");
                self.io.start_srv.respond(
                    id,
                    msgs::TriggerResponse {
                        success: false,
                        message: format!("node is {state}: activate it first"),
                    },
                );
                continue;
            }
            let c = if start {
                self.start_approach(now, "~/start")
            } else {
                self.pipeline.stop(now)
            };
            log::info!(
                "~/{}: {} ({})",
                if start { "start" } else { "stop" },
                c.state.as_str(),
                c.reason.as_str()
            );
            self.publish_command(&c, !start);
            let ok = if start {
                c.state == DockState::Approaching
            } else {
                c.speed == 0.0
            };
            let resp = msgs::TriggerResponse {
                success: ok,
                message: format!("{} ({})", c.state.as_str(), c.reason.as_str()),
            };
            let srv = if start {
                &mut self.io.start_srv
            } else {
                &mut self.io.stop_srv
            };
            srv.respond(id, resp);
        }
        self.io.start_srv.poll();
        self.io.stop_srv.poll();
        self.poll_action(now);
        self.poll_lifecycle(now);
        let pipeline = &mut self.pipeline;
        let goal = self.io.action.goal;
        let mut apply = |p: &Params| {
            // A running goal's overrides stay in force over the new values.
            let eff = match &goal {
                Some(g) => goal_params(p, g)?,
                None => p.clone(),
            };
            pipeline.set_params(eff).map_err(|e| e.to_string())
        };
        let stamp = msgs::Time::from_secs(if self.args.use_sim_time {
            self.sim_now.unwrap_or(0.0)
        } else {
            wall_now()
        });
        let outcome = self.io.param_srv.poll(&mut self.state, &mut apply, stamp);
        if let Some(r) = &self.io.rosout {
            r.flush();
        }
        if !outcome.changed.is_empty() {
            log::info!(
                "parameters changed at run time: {}",
                outcome.changed.join(", ")
            );
        }
        // Watchdog.
        if let Some(c) = self.pipeline.on_tick(now) {
            let changed = c.state != self.last_state;
            if changed || c.speed == 0.0 {
                log::warn!("watchdog: {} ({})", c.state.as_str(), c.reason.as_str());
            }
            self.publish_command(&c, false);
            if changed {
                // No frame carries this change: report it on ~/status from here.
                self.publish_status_change(c, now);
            }
        }
        self.check_odometry(now);
        // Diagnostics and image rate.
        let el = self.health.rate_window.1.elapsed().as_secs_f64();
        if el >= 1.0 {
            self.health.image_rate = self.health.rate_window.0 as f64 / el;
            self.health.rate_window = (0, Instant::now());
        }
        if self.processing_enabled()
            && self.health.last_diag.elapsed().as_secs_f64() >= self.state.params.diagnostics_period
        {
            self.health.last_diag = Instant::now();
            let d = self.diagnostics();
            self.health.diag_window = (0, 0);
            if let Err(e) = self.io.diag.publish(d) {
                log::debug!("diagnostics publish: {e:?}");
            }
        }
    }

    fn diagnostics(&self) -> msgs::DiagnosticArray {
        let p = &self.state.params;
        let stale = self
            .last_frame_instant
            .is_none_or(|t| t.elapsed().as_secs_f64() > p.watchdog_timeout);
        let recent_warning = self
            .health
            .last_warning
            .as_ref()
            .filter(|(_, t)| t.elapsed().as_secs_f64() < 2.0 * p.diagnostics_period);
        let intrinsics_src = match &self.intrinsics {
            Some(Ok(_)) => "camera_info".to_string(),
            Some(Err(e)) => format!("parameters (bad camera_info: {e})"),
            None => "parameters (no camera_info)".to_string(),
        };
        // Frames that arrive and are rejected: say so, with the count and the last reason
        // (not "no image").
        let (seen, rejected) = self.health.diag_window;
        let rejecting = rejected > 0;
        let rejection = self.health.last_rejection.as_ref().map(|(r, _)| r.as_str());
        let rejection_msg = format!(
            "{rejected} of {seen} frames on {} rejected since the last report: {}",
            self.image_topic,
            rejection.unwrap_or("")
        );
        let (level, message) = if self.last_state == DockState::Aborted {
            let why = self
                .last_output
                .as_ref()
                .map_or("", |o| o.command.reason.as_str());
            if rejecting {
                (2u8, format!("aborted ({why}); {rejection_msg}"))
            } else {
                (2u8, format!("aborted ({why})"))
            }
        } else if rejecting && !stale {
            (if rejected == seen { 2u8 } else { 1u8 }, rejection_msg)
        } else if self.io.odom_sub.is_some() && !stale && !self.odometry_fresh() {
            (
                1u8,
                format!(
                    "no odometry on {} for more than {} s (use_odometry: an approach cannot start or continue)",
                    self.args.resolve(topics::ODOM),
                    p.watchdog_timeout
                ),
            )
        } else if stale {
            (
                3u8,
                format!(
                    "no image on {} for more than {} s",
                    self.image_topic, p.watchdog_timeout
                ),
            )
        } else if let Some((w, _)) = recent_warning {
            (1u8, w.clone())
        } else if !matches!(self.intrinsics, Some(Ok(_))) {
            (1u8, format!("intrinsics from {intrinsics_src}"))
        } else {
            (0u8, self.last_state.as_str().to_string())
        };
        let (med, p99) = median_p99(tail(&self.summary.latencies_ms, 300));
        let est = self.last_output.as_ref().and_then(|o| o.estimate.as_ref());
        let cmd = self.last_output.as_ref().map(|o| &o.command);
        let kv = |k: &str, v: String| msgs::KeyValue {
            key: k.into(),
            value: v,
        };
        let s = &self.summary;
        let reason = self
            .last_output
            .as_ref()
            .map_or("none", |o| o.command.reason.as_str());
        msgs::DiagnosticArray {
            header: msgs::Header {
                stamp: msgs::Time::from_secs(self.node_now()),
                frame_id: String::new(),
            },
            status: vec![msgs::DiagnosticStatus {
                level,
                name: format!("{}: docking", self.args.node_name),
                message,
                hardware_id: self.image_topic.clone(),
                values: vec![
                    kv("state", self.last_state.as_str().into()),
                    kv("reason", reason.into()),
                    kv("image_topic", self.image_topic.clone()),
                    kv("image_rate_hz", format!("{:.1}", self.health.image_rate)),
                    kv("frames_received", s.frames_received.to_string()),
                    kv("frames_processed", s.frames_processed.to_string()),
                    kv("frames_dropped", s.frames_dropped.to_string()),
                    kv("frames_rejected", s.frames_rejected.to_string()),
                    kv("last_rejection", rejection.unwrap_or("").to_string()),
                    kv("intrinsics", intrinsics_src),
                    kv("debug_image", self.io.debug_gate.describe()),
                    kv(
                        "odometry",
                        if self.io.odom_sub.is_none() {
                            "unused"
                        } else if self.odometry_fresh() {
                            "fresh"
                        } else {
                            "stale"
                        }
                        .into(),
                    ),
                    kv(
                        "tau_s",
                        cmd.map_or("nan".into(), |c| format!("{:.3}", c.tau)),
                    ),
                    kv(
                        "tau_source",
                        cmd.map_or("", |c| c.tau_source.as_str()).into(),
                    ),
                    kv(
                        "divergence",
                        est.map_or("nan".into(), |e| format!("{:.4}", e.divergence())),
                    ),
                    kv(
                        "tau_field_s",
                        est.map_or("nan".into(), |e| format!("{:.3}", e.field.tau)),
                    ),
                    kv(
                        "field",
                        est.map_or("none".into(), |e| {
                            let f = &e.field;
                            format!(
                                "{:?}: {} of {} vectors on the target, residual {:.3} px{}",
                                f.validity,
                                f.inliers,
                                f.vectors,
                                f.residual,
                                if f.local { ", local depth ahead" } else { "" }
                            )
                        }),
                    ),
                    kv(
                        "tau_foe_s",
                        est.map_or("nan".into(), |e| format!("{:.3}", e.tau_foe)),
                    ),
                    kv("divergence_ref", format!("{}", p.divergence_ref)),
                    kv(
                        "processing_ms",
                        format!("{:.2}", self.health.last_processing_ms),
                    ),
                    kv(
                        "lk_kernel",
                        crate::vision::lk::grid::kernel_report(crate::pipeline::config::kernel(p))
                            .to_string(),
                    ),
                    kv("processing_size", {
                        let e = self.pipeline.estimator();
                        let (w, h) = e.processing_size();
                        format!(
                            "{w}x{h} (frame reduced by {}, lk.max_image_pixels)",
                            e.scale().factor
                        )
                    }),
                    kv("lk_grid", {
                        let g = self.pipeline.estimator().grid_flow();
                        format!("step {} px, {} x {} points", g.step, g.cols, g.rows)
                    }),
                    kv("latency_median_ms", format!("{med:.2}")),
                    kv("latency_p99_ms", format!("{p99:.2}")),
                ],
            }],
        }
    }

    fn shutdown(&mut self) {
        let now = self.now_stamp();
        let state = self.pipeline.state();
        let c = Command::stop(
            now,
            if state == DockState::Approaching {
                DockState::Idle
            } else {
                state
            },
            Reason::Shutdown,
        );
        let _ = self.pipeline.stop(now);
        // Zero velocity, repeated so a lost sample cannot leave the base moving, then give the
        // reliable writer time to deliver before the participant goes away.
        for _ in 0..ZERO_REPEATS {
            self.publish_command(&c, true);
            std::thread::sleep(Duration::from_millis(30));
        }
        let header = msgs::Header {
            stamp: msgs::Time::from_secs(now),
            frame_id: String::new(),
        };
        let out = Output {
            estimate: None,
            command: c,
            warning: None,
            process_ms: f64::NAN,
        };
        let _ = self.io.status.publish(self.status_msg(&header, &out, None));
        std::thread::sleep(Duration::from_millis(150));
        self.summary.final_state = Some(self.last_state);
        let (med, p99) = median_p99(&self.summary.latencies_ms);
        log::info!(
            "shutdown: zero velocity sent; {} frames received, {} processed, {} dropped; image→cmd_vel latency median {med:.2} ms, p99 {p99:.2} ms",
            self.summary.frames_received,
            self.summary.frames_processed,
            self.summary.frames_dropped
        );
    }
}

fn tail(v: &[f64], n: usize) -> &[f64] {
    &v[v.len().saturating_sub(n)..]
}

/// The estimate's values in a status; the patches are those of the estimate that supplied τ
/// (`source`), else of the selected estimator.
fn fill_estimate(s: &mut msgs::DockingStatus, e: &Estimate, source: TauSource) {
    s.divergence = e.divergence();
    s.tau = e.tau();
    s.tau_foe = e.tau_foe;
    s.tau_centre = e.tau_centre;
    s.divergence_foe = e.divergence_foe;
    s.divergence_centre = e.divergence_centre;
    s.foe_x = e.foe.x;
    s.foe_y = e.foe.y;
    s.foe_valid = e.foe.valid;
    s.tau_field = e.field.tau;
    s.divergence_field = e.field.divergence;
    s.heading_x = e.field.heading_x;
    s.heading_y = e.field.heading_y;
    let centre = match source {
        TauSource::Centre => true,
        TauSource::Foe => false,
        _ => e.selected == crate::estimator::types::EstimatorKind::Centre,
    };
    let patches = if centre {
        &e.patches_centre
    } else {
        &e.patches_foe
    };
    s.patch_divergence = patches
        .iter()
        .map(|p| if p.valid { p.divergence } else { f64::NAN })
        .collect();
    s.valid_vectors = e.valid_vectors as u32;
    s.total_vectors = e.total_vectors as u32;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let (m, p) = median_p99(&v);
        assert!((m - 50.0).abs() <= 1.0 && (p - 99.0).abs() <= 1.0);
        assert!(median_p99(&[]).0.is_nan());
    }
}
