//! `flow_docking demo`: the node and a simulated camera + base ([`crate::ros::sim_robot`]) as
//! separate DDS participants on loopback, docking in front of a textured wall drawn by the
//! simulator ([`RenderedWorld`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::{NodeName, NodeOptions, Subscription};

use crate::camera::Intrinsics;
use crate::msgs;
use crate::ros::node::{make_context, topic, topics};
use crate::ros::qos;
use crate::ros::sim_robot::{SimBase, SimConfig, SimShared, World};

/// Options of `flow_docking demo`.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    pub domain_id: u16,
    pub localhost_only: bool,
    pub start_distance: f64,
    pub stamped: bool,
    pub timeout: f64,
}

/// What the demo measured.
#[derive(Clone, Debug)]
pub struct DemoReport {
    pub final_front_distance: f64,
    pub final_camera_distance: f64,
    pub max_speed: f64,
    pub duration: f64,
    pub collided: bool,
    pub final_state: Option<String>,
    pub node: crate::ros::node::NodeSummary,
}

/// Runs the demo: the node (its own participant, autostart) and the simulated base (another
/// participant) in one process, printing progress; returns when the robot has stopped after
/// approaching, collided, or `timeout` passed.
pub fn run_demo(
    opts: &DemoOptions,
    mut world: Box<dyn World>,
    params: crate::params::Params,
) -> anyhow::Result<DemoReport> {
    let mut args = crate::ros::args::RosArgs::parse(&[], &|_| None, params)?;
    args.domain_id = opts.domain_id;
    args.localhost_only = opts.localhost_only;
    args.params.autostart = true;
    args.params.enable_stamped_cmd_vel = opts.stamped;
    // The node measures the stand-off from the robot's front: tell it where the simulated
    // robot's bumper is (it drove into the wall when this was left at 0).
    args.params.camera_front_offset = demo_front_offset(&args.params);
    let stop_node = Arc::new(AtomicBool::new(false));
    let node_thread = {
        let (args, stop) = (args.clone(), stop_node.clone());
        std::thread::Builder::new()
            .name("flow_docking node".into())
            .spawn(move || crate::ros::node::run(args, stop))?
    };

    let ctx = make_context(opts.domain_id, opts.localhost_only)?;
    let sim = SimBase::new(
        &ctx,
        SimConfig {
            stamped: opts.stamped,
            max_duration: opts.timeout,
            ..SimConfig::default()
        },
    )?;
    // Progress: the node's ~/status, heard by the sim participant.
    let mut probe = ctx
        .new_node(
            NodeName::new("/", "flow_docking_demo_probe").map_err(|e| anyhow::anyhow!("{e}"))?,
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let rq = qos::reliable_output();
    let status: Subscription<msgs::DockingStatus> = probe.create_subscription(
        &topic::<msgs::DockingStatus>(&probe, &args.resolve(topics::STATUS), &rq)?,
        Some(rq),
    )?;

    let shared = Arc::new(SimShared::default());
    let t0 = Instant::now();
    println!(
        "flow_docking demo: robot {:.2} m from a textured wall, camera {}x{} at 30 Hz, DDS domain {}{}",
        world.front_distance(),
        world.intrinsics().width,
        world.intrinsics().height,
        opts.domain_id,
        if opts.localhost_only {
            " (localhost only)"
        } else {
            ""
        }
    );
    let sim_thread = {
        let shared = shared.clone();
        std::thread::scope(
            |s| -> anyhow::Result<(f64, f64, f64, bool, Option<String>)> {
                let h = s.spawn(|| sim.run(world.as_mut(), &shared));
                let mut last_print = Instant::now();
                let mut max_speed = 0.0f64;
                let mut moved = false;
                let mut still_since: Option<Instant> = None;
                let mut last_status: Option<msgs::DockingStatus> = None;
                loop {
                    std::thread::sleep(Duration::from_millis(20));
                    while let Ok(Some((m, _))) = status.take() {
                        last_status = Some(m);
                    }
                    let (front, cam, speed, n) = {
                        let log = shared.log.lock().unwrap();
                        let f = log.frames.last().copied();
                        (
                            f.map_or(f64::NAN, |f| f.front_distance),
                            f.map_or(f64::NAN, |f| f.camera_distance),
                            f.map_or(0.0, |f| f.speed),
                            log.frames.len(),
                        )
                    };
                    max_speed = max_speed.max(speed);
                    moved |= speed > 0.02;
                    if last_print.elapsed() > Duration::from_millis(500) && n > 0 {
                        last_print = Instant::now();
                        let (tau, st, zhat) = last_status.as_ref().map_or(
                            (f64::NAN, "waiting".to_string(), f64::NAN),
                            |s| {
                                (
                                    s.tau,
                                    format!("{} ({})", s.state, s.reason),
                                    s.standoff_estimate,
                                )
                            },
                        );
                        let true_tau = if speed > 1e-6 {
                            cam / speed
                        } else {
                            f64::INFINITY
                        };
                        println!(
                            "t={:5.1}s  distance {:5.2} m (estimated {:5.2} m)  speed {:4.2} m/s  tau {:6.2} s (true {:6.2} s)  {}",
                            t0.elapsed().as_secs_f64(),
                            front,
                            zhat,
                            speed,
                            tau,
                            true_tau,
                            st
                        );
                    }
                    let stopped = moved && speed.abs() < 1e-3;
                    still_since = if stopped {
                        still_since.or(Some(Instant::now()))
                    } else {
                        None
                    };
                    let done_state = last_status
                        .as_ref()
                        .is_some_and(|s| s.state == "docked" || s.state == "aborted");
                    if still_since.is_some_and(|t| {
                        t.elapsed() > Duration::from_millis(if done_state { 300 } else { 2000 })
                    }) || h.is_finished()
                        || t0.elapsed().as_secs_f64() > opts.timeout
                    {
                        shared.stop.store(true, Ordering::SeqCst);
                        let r = h
                            .join()
                            .map_err(|_| anyhow::anyhow!("simulated base panicked"))?;
                        r?;
                        let collided = front <= 0.0;
                        return Ok((
                            front,
                            cam,
                            max_speed,
                            collided,
                            last_status.map(|s| format!("{} ({})", s.state, s.reason)),
                        ));
                    }
                }
            },
        )?
    };
    stop_node.store(true, Ordering::SeqCst);
    let node = node_thread
        .join()
        .map_err(|_| anyhow::anyhow!("node thread panicked"))??;
    let (final_front_distance, final_camera_distance, max_speed, collided, final_state) =
        sim_thread;
    Ok(DemoReport {
        final_front_distance,
        final_camera_distance,
        max_speed,
        duration: t0.elapsed().as_secs_f64(),
        collided,
        final_state,
        node,
    })
}

/// The demo's world: the closed-loop simulator's vehicle ([`crate::sim::vehicle::Vehicle`]:
/// speed lag, acceleration limit, yaw oscillation and random walk, pitch/roll bumps) carrying a
/// camera in front of a mottled wall above a gravel floor, drawn by the simulator's ray-cast
/// renderer ([`crate::sim::Renderer`]) with mild sensor noise (σ = 1 grey level).
pub fn demo_world(
    start_distance: f64,
    params: &crate::params::Params,
) -> anyhow::Result<Box<dyn World>> {
    demo_world_sized(start_distance, 640, 480, params)
}

/// [`demo_world`] with a `width`×`height` camera (field of view `camera.hfov`); the robot's
/// front starts `start_distance` from the wall.
pub fn demo_world_sized(
    start_distance: f64,
    width: u32,
    height: u32,
    params: &crate::params::Params,
) -> anyhow::Result<Box<dyn World>> {
    let k = Intrinsics::from_hfov(width, height, params.camera_hfov.to_radians());
    Ok(Box::new(RenderedWorld::new(
        k,
        start_distance,
        demo_front_offset(params),
        7,
    )?))
}

/// The simulated robot's bumper distance ahead of the camera: `camera_front_offset` when set,
/// else 0.1 m. The node run by the demo is given the same value.
pub fn demo_front_offset(params: &crate::params::Params) -> f64 {
    if params.camera_front_offset > 0.0 {
        params.camera_front_offset
    } else {
        RenderedWorld::FRONT_OFFSET
    }
}

/// The simulator's vehicle and renderer behind the [`World`] interface.
pub struct RenderedWorld {
    renderer: crate::sim::Renderer,
    vehicle: crate::sim::vehicle::Vehicle,
    k: Intrinsics,
}

impl RenderedWorld {
    /// Default distance of the robot's bumper ahead of the camera (m).
    pub const FRONT_OFFSET: f64 = 0.1;

    pub fn new(
        k: Intrinsics,
        front_distance: f64,
        front_offset: f64,
        seed: u64,
    ) -> anyhow::Result<Self> {
        use crate::sim::vehicle::{Vehicle, VehicleConfig};
        use crate::sim::{ProceduralSpec, Scene, Texture};
        let cfg = VehicleConfig {
            front_offset,
            ..VehicleConfig::default()
        };
        let vehicle = Vehicle::new(cfg, front_distance + front_offset, 0.0, 0.0, 0.0, seed);
        let mut scene = Scene::new(190.0);
        scene.add_wall(
            vehicle.wall_x,
            0.0,
            20.0,
            [0.0, 2.5],
            Arc::new(Texture::procedural(&ProceduralSpec::mottled(seed))),
        );
        scene.add_floor(
            Arc::new(Texture::procedural(&ProceduralSpec::gravel(seed ^ 0x5EED))),
            0.85,
        );
        let renderer = crate::sim::Renderer::new(scene, k)?
            .with_supersample(1)?
            .with_effects(crate::sim::Effects {
                noise_sigma: 1.0,
                seed,
                ..Default::default()
            });
        Ok(Self {
            renderer,
            vehicle,
            k,
        })
    }
}

impl World for RenderedWorld {
    fn intrinsics(&self) -> Intrinsics {
        self.k
    }

    fn step(&mut self, v_cmd: f64, dt: f64) {
        self.vehicle.step(v_cmd, dt.clamp(0.0, 0.2));
    }

    fn render_rgb8(&mut self, out: &mut Vec<u8>) {
        let pose = self.vehicle.camera_pose();
        self.renderer.render_rgb8(&pose, out);
    }

    fn front_distance(&self) -> f64 {
        self.vehicle.front_distance()
    }

    fn camera_distance(&self) -> f64 {
        self.vehicle.camera_distance()
    }

    fn speed(&self) -> f64 {
        self.vehicle.speed
    }

    fn collided(&self) -> bool {
        self.vehicle.collided || self.front_distance() <= 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_renders_vga_and_stops_on_zero() {
        let mut w = demo_world(2.0, &crate::params::Params::default()).unwrap();
        assert!(
            (w.front_distance() - 2.0).abs() < 0.02,
            "front {}",
            w.front_distance()
        );
        let mut rgb = Vec::new();
        w.render_rgb8(&mut rgb);
        assert_eq!(rgb.len(), 640 * 480 * 3);
        let mean = rgb.iter().map(|&b| b as f64).sum::<f64>() / rgb.len() as f64;
        assert!(mean > 20.0 && mean < 235.0, "image mean {mean}");
        for _ in 0..30 {
            w.step(0.3, 1.0 / 30.0);
        }
        assert!(w.speed() > 0.25 && w.front_distance() < 2.0);
        for _ in 0..60 {
            w.step(0.0, 1.0 / 30.0);
        }
        assert!(w.speed().abs() < 1e-3, "still moving at {}", w.speed());
        assert!(w.camera_distance() > w.front_distance());
    }
}

/// Options of `flow_docking demo`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// DDS domain (default: a private one derived from the process id, 150..199).
    #[arg(long)]
    pub domain: Option<u16>,
    /// Discover over every network interface instead of loopback only.
    #[arg(long)]
    pub network: bool,
    /// Initial distance of the robot's front to the wall (m).
    #[arg(long, default_value_t = 2.0)]
    pub distance: f64,
    /// Command the base with TwistStamped (as Jazzy's diff_drive_controller wants).
    #[arg(long)]
    pub stamped: bool,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    /// Camera image size WxH (the estimator's cost grows with the pixel count).
    #[arg(long, default_value = "320x240")]
    pub size: String,
    /// Node parameters, e.g. `-- --ros-args -p divergence_ref:=0.5`.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub ros_args: Vec<String>,
}

/// `flow_docking demo`: docks the simulated robot and prints where it stopped and the node's
/// latency; an error when the robot hit the wall.
pub fn main(a: Args) -> anyhow::Result<()> {
    let (w, h) = a
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .filter(|(w, h)| (16..=4096).contains(w) && (16..=4096).contains(h))
        .ok_or_else(|| anyhow::anyhow!("--size {}: expected WxH, e.g. 640x480", a.size))?;
    let args = crate::ros::args::RosArgs::from_env_and_args(&a.ros_args)?;
    let opts = DemoOptions {
        domain_id: a.domain.unwrap_or(150 + (std::process::id() % 50) as u16),
        localhost_only: !a.network,
        start_distance: a.distance,
        stamped: a.stamped,
        timeout: a.timeout,
    };
    let world = demo_world_sized(a.distance, w, h, &args.params)?;
    let r = run_demo(&opts, world, args.params)?;
    let (med, p99) = crate::stats::median_p99(&r.node.latencies_ms);
    println!(
        "{}: front of the robot {:.3} m from the wall (camera {:.3} m) after {:.1} s; max speed {:.2} m/s; final state {}",
        if r.collided { "COLLIDED" } else { "stopped" },
        r.final_front_distance,
        r.final_camera_distance,
        r.duration,
        r.max_speed,
        r.final_state.as_deref().unwrap_or("unknown"),
    );
    println!(
        "node: {} frames received, {} processed, {} dropped; image arrival -> cmd_vel published: median {med:.2} ms, p99 {p99:.2} ms",
        r.node.frames_received, r.node.frames_processed, r.node.frames_dropped
    );
    if r.collided {
        anyhow::bail!("the simulated robot hit the wall");
    }
    Ok(())
}
