//! A simulated robot on DDS: a camera and a base as separate participants, as a real robot looks
//! to the node. `flow_docking demo` (`app::demo`) and the end-to-end tests drive it with a
//! [`World`] (the simulator's vehicle and renderer there).
//!
//! The simulated base ([`SimBase`]) is what a real robot looks like to the node: it subscribes
//! `cmd_vel` (Twist or TwistStamped), integrates the vehicle model, renders the camera view at
//! the camera rate and publishes `sensor_msgs/Image` (rgb8) + `CameraInfo` with the render
//! time as stamp. Like a real base it stops when commands stop coming (`cmd_timeout`, as
//! diff_drive_controller's `cmd_vel_timeout`). Tests use the same [`SimBase`] as the "camera
//! process" of the end-to-end tests.
//!
//! For the DDS fault tests (tests/dds_faults.rs) the pieces can be separated: the camera is its
//! own node ([`SimCamera`], optionally on its own participant) that can leave and rejoin
//! ([`SimBase::replace_camera`]); the cmd_vel subscription can be left out
//! (`SimConfig::subscribe_cmd_vel = false`) so that a base-driver *process* forwards commands
//! ([`SimShared::inject_cmd`]); odometry (nav_msgs/Odometry, the true speed) can be published and
//! paused; and the base's cmd_vel timeout can be switched off to show what a base without one does.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::{Context, NodeName, NodeOptions, Publisher, Subscription};

use super::node::{make_context, topic, topics};
use super::qos;
use crate::camera::Intrinsics;
use crate::msgs;

/// The simulated robot and its camera, as the demo and the tests see it.
pub trait World: Send {
    fn intrinsics(&self) -> Intrinsics;
    /// Advances the vehicle by `dt` seconds under the speed command `v_cmd` (m/s).
    fn step(&mut self, v_cmd: f64, dt: f64);
    /// Renders the current camera view as rgb8 (row-major, no padding) into `out`.
    fn render_rgb8(&mut self, out: &mut Vec<u8>);
    /// Distance of the robot's front (bumper) to the wall (m).
    fn front_distance(&self) -> f64;
    /// Distance of the camera to the wall along its optical axis (m).
    fn camera_distance(&self) -> f64;
    /// Current forward speed (m/s).
    fn speed(&self) -> f64;
    fn collided(&self) -> bool {
        self.front_distance() <= 0.0
    }
}

/// One published camera frame and the truth at that instant.
#[derive(Clone, Copy, Debug)]
pub struct FrameTruth {
    pub stamp: f64,
    pub published: Instant,
    pub camera_distance: f64,
    pub front_distance: f64,
    pub speed: f64,
}

impl FrameTruth {
    /// True time to contact of the camera with the wall, Z / v (s; infinite when still).
    pub fn tau(&self) -> f64 {
        if self.speed > 1e-9 {
            self.camera_distance / self.speed
        } else {
            f64::INFINITY
        }
    }
}

/// What the simulated base saw and did (shared with the caller while it runs).
#[derive(Debug, Default)]
pub struct SimLog {
    pub frames: Vec<FrameTruth>,
    /// The truth at every simulation step (published frame or not; `published` = step time).
    pub states: Vec<FrameTruth>,
    /// cmd_vel received: (arrival, linear.x).
    pub cmds: Vec<(Instant, f64)>,
    /// TwistStamped header stamps (when stamped).
    pub cmd_stamps: Vec<f64>,
}

/// Controls and records of a running [`SimBase`].
#[derive(Debug, Default)]
pub struct SimShared {
    pub log: Mutex<SimLog>,
    /// Camera publishing (clear it to simulate a dead camera).
    pub camera_paused: AtomicBool,
    /// Odometry publishing paused (a stale odometry source).
    pub odom_paused: AtomicBool,
    /// A base *without* a cmd_vel timeout: it keeps executing the last command for ever
    /// (what a driver that lacks diff_drive_controller's `cmd_vel_timeout` does).
    pub cmd_timeout_disabled: AtomicBool,
    /// Commands handed over by an external base driver (arrival, linear.x, header stamp).
    pub injected: Mutex<Vec<(Instant, f64, Option<f64>)>>,
    pub stop: AtomicBool,
}

impl SimShared {
    /// A cmd_vel received by an external base-driver peer (see `SimConfig::subscribe_cmd_vel`),
    /// applied and logged by the running [`SimBase`] like one it received itself.
    pub fn inject_cmd(&self, arrival: Instant, linear_x: f64, stamp: Option<f64>) {
        self.injected
            .lock()
            .unwrap()
            .push((arrival, linear_x, stamp));
    }
}

/// Configuration of the simulated base.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub fps: f64,
    /// Subscribe cmd_vel as TwistStamped.
    pub stamped: bool,
    /// The base stops when no command arrived for this long (s), like a real base driver.
    pub cmd_timeout: f64,
    pub image_topic: String,
    pub info_topic: String,
    pub cmd_topic: String,
    pub frame_id: String,
    /// Give up after this long (s).
    pub max_duration: f64,
    /// Subscribe cmd_vel here; `false`: commands come only from [`SimShared::inject_cmd`].
    pub subscribe_cmd_vel: bool,
    /// Publish nav_msgs/Odometry (the true forward speed) on `odom_topic` with every frame.
    pub publish_odometry: bool,
    pub odom_topic: String,
    /// The camera on a participant of its own (else on the base's).
    pub camera_own_participant: Option<(u16, bool)>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            fps: 30.0,
            stamped: false,
            cmd_timeout: 0.5,
            image_topic: format!("/{}", topics::IMAGE),
            info_topic: format!("/{}", topics::CAMERA_INFO),
            cmd_topic: format!("/{}", topics::CMD_VEL),
            frame_id: "camera_optical_frame".into(),
            max_duration: 120.0,
            subscribe_cmd_vel: true,
            publish_odometry: false,
            odom_topic: format!("/{}", topics::ODOM),
            camera_own_participant: None,
        }
    }
}

fn wall_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

enum CmdSub {
    Plain(Subscription<msgs::Twist>),
    Stamped(Subscription<msgs::TwistStamped>),
}

/// The simulated camera: image + camera_info publishers on a node of their own, optionally on a
/// participant of their own (then dropping it is the camera process leaving the DDS graph).
pub struct SimCamera {
    image: Publisher<msgs::Image>,
    info: Publisher<msgs::CameraInfo>,
    _node: ros2_client::Node,
    _ctx: Option<Context>,
}

impl SimCamera {
    /// The camera as a node on `ctx`.
    pub fn new(ctx: &Context, cfg: &SimConfig) -> anyhow::Result<Self> {
        let mut node = ctx
            .new_node(
                NodeName::new("/", "flow_docking_sim_camera")
                    .map_err(|e| anyhow::anyhow!("{e}"))?,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow::anyhow!("sim camera node: {e}"))?;
        let cam = qos::camera_output(5);
        let image = node.create_publisher(
            &topic::<msgs::Image>(&node, &cfg.image_topic, &cam)?,
            Some(cam.clone()),
        )?;
        let info = node.create_publisher(
            &topic::<msgs::CameraInfo>(&node, &cfg.info_topic, &cam)?,
            Some(cam),
        )?;
        Ok(Self {
            image,
            info,
            _node: node,
            _ctx: None,
        })
    }

    /// The camera on a new participant of its own on `domain_id`.
    pub fn own_participant(
        domain_id: u16,
        localhost_only: bool,
        cfg: &SimConfig,
    ) -> anyhow::Result<Self> {
        let ctx = make_context(domain_id, localhost_only)?;
        let mut c = Self::new(&ctx, cfg)?;
        c._ctx = Some(ctx);
        Ok(c)
    }
}

/// The simulated camera + base participant.
pub struct SimBase {
    _node: ros2_client::Node,
    camera: Mutex<Option<SimCamera>>,
    odom: Option<Publisher<msgs::Odometry>>,
    cmd: Option<CmdSub>,
    cfg: SimConfig,
}

impl SimBase {
    pub fn new(ctx: &Context, cfg: SimConfig) -> anyhow::Result<Self> {
        let mut node = ctx
            .new_node(
                NodeName::new("/", "flow_docking_sim_base").map_err(|e| anyhow::anyhow!("{e}"))?,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| anyhow::anyhow!("sim node: {e}"))?;
        let camera = match cfg.camera_own_participant {
            Some((domain, localhost)) => SimCamera::own_participant(domain, localhost, &cfg)?,
            None => SimCamera::new(ctx, &cfg)?,
        };
        let rq = qos::reliable_output();
        let cmd = if !cfg.subscribe_cmd_vel {
            None
        } else if cfg.stamped {
            Some(CmdSub::Stamped(node.create_subscription(
                &topic::<msgs::TwistStamped>(&node, &cfg.cmd_topic, &rq)?,
                Some(rq.clone()),
            )?))
        } else {
            Some(CmdSub::Plain(node.create_subscription(
                &topic::<msgs::Twist>(&node, &cfg.cmd_topic, &rq)?,
                Some(rq.clone()),
            )?))
        };
        let odom = if cfg.publish_odometry {
            let oq = qos::camera_output(10);
            Some(node.create_publisher(
                &topic::<msgs::Odometry>(&node, &cfg.odom_topic, &oq)?,
                Some(oq),
            )?)
        } else {
            None
        };
        Ok(Self {
            _node: node,
            camera: Mutex::new(Some(camera)),
            odom,
            cmd,
            cfg,
        })
    }

    /// Swaps the camera: `None` makes it leave (no frames; with its own participant the
    /// participant goes away when the returned camera is dropped), `Some` brings one (back).
    /// Returns the previous camera, for the caller to drop outside the simulation loop.
    pub fn replace_camera(&self, camera: Option<SimCamera>) -> Option<SimCamera> {
        std::mem::replace(&mut *self.camera.lock().unwrap(), camera)
    }

    /// Runs until `shared.stop`, a collision or `max_duration`: every 1/fps s it applies the
    /// latest command, steps `world` by the real elapsed time and publishes the frame.
    pub fn run(&self, world: &mut dyn World, shared: &SimShared) -> anyhow::Result<()> {
        let k = world.intrinsics();
        let period = Duration::from_secs_f64(1.0 / self.cfg.fps.max(1.0));
        let t0 = Instant::now();
        let mut last = Instant::now();
        let mut v_cmd = 0.0;
        let mut last_cmd: Option<Instant> = None;
        let mut rgb = Vec::new();
        let mut next = Instant::now();
        while !shared.stop.load(Ordering::SeqCst)
            && t0.elapsed().as_secs_f64() < self.cfg.max_duration
        {
            // Commands: our own subscription, then those an external driver handed over.
            let mut got: Vec<(Instant, f64, Option<f64>)> = Vec::new();
            loop {
                let one = match &self.cmd {
                    Some(CmdSub::Plain(s)) => {
                        s.take().ok().flatten().map(|(m, _)| (m.linear.x, None))
                    }
                    Some(CmdSub::Stamped(s)) => s
                        .take()
                        .ok()
                        .flatten()
                        .map(|(m, _)| (m.twist.linear.x, Some(m.header.stamp.as_secs()))),
                    None => None,
                };
                let Some((v, st)) = one else { break };
                got.push((Instant::now(), v, st));
            }
            got.append(&mut shared.injected.lock().unwrap());
            for (arrival, v, st) in got {
                v_cmd = if v.is_finite() { v } else { 0.0 };
                last_cmd = Some(arrival);
                let mut log = shared.log.lock().unwrap();
                log.cmds.push((arrival, v));
                if let Some(s) = st {
                    log.cmd_stamps.push(s);
                }
            }
            if !shared.cmd_timeout_disabled.load(Ordering::SeqCst)
                && last_cmd.is_none_or(|t| t.elapsed().as_secs_f64() > self.cfg.cmd_timeout)
            {
                v_cmd = 0.0;
            }
            let dt = last.elapsed().as_secs_f64();
            last = Instant::now();
            world.step(v_cmd, dt);
            if world.collided() {
                log::warn!("simulated robot hit the wall");
                break;
            }
            let stamp = wall_now();
            shared.log.lock().unwrap().states.push(FrameTruth {
                stamp,
                published: Instant::now(),
                camera_distance: world.camera_distance(),
                front_distance: world.front_distance(),
                speed: world.speed(),
            });
            let header = msgs::Header {
                stamp: msgs::Time::from_secs(stamp),
                frame_id: self.cfg.frame_id.clone(),
            };
            if let Some(o) = &self.odom
                && !shared.odom_paused.load(Ordering::SeqCst)
            {
                let mut m = msgs::Odometry {
                    header: msgs::Header {
                        stamp: header.stamp,
                        frame_id: "odom".into(),
                    },
                    child_frame_id: "base_link".into(),
                    ..Default::default()
                };
                m.twist.twist = msgs::Twist::forward(world.speed());
                if let Err(e) = o.publish(m) {
                    log::debug!("sim odometry publish: {e:?}");
                }
            }
            let camera = self.camera.lock().unwrap();
            if let Some(cam) = camera.as_ref()
                && !shared.camera_paused.load(Ordering::SeqCst)
            {
                world.render_rgb8(&mut rgb);
                let img = msgs::Image {
                    header: header.clone(),
                    height: k.height,
                    width: k.width,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: 3 * k.width,
                    data: std::mem::take(&mut rgb),
                };
                let _ = cam
                    .info
                    .publish(msgs::CameraInfo::from_intrinsics(header, &k));
                let published = Instant::now();
                if let Err(e) = cam.image.publish(img) {
                    log::debug!("sim image publish: {e:?}");
                }
                shared.log.lock().unwrap().frames.push(FrameTruth {
                    stamp,
                    published,
                    camera_distance: world.camera_distance(),
                    front_distance: world.front_distance(),
                    speed: world.speed(),
                });
            }
            drop(camera);
            next += period;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                next = now;
            }
        }
        Ok(())
    }
}
