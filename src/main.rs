//! The `flow_docking` command: a thin clap layer over the library.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "flow_docking", version, about = "Flow-divergence docking for ROS 2 robots")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print the parameter table as a ROS 2 params file (--yaml) or Markdown (--markdown).
    Params {
        #[arg(long)]
        markdown: bool,
    },
    /// Run the ROS 2 node (takes the usual `--ros-args -p name:=value -r from:=to --params-file F`).
    Run {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        ros_args: Vec<String>,
    },
    /// Dock a simulated robot: the node plus a simulated camera and base over loopback DDS.
    Demo {
        /// DDS domain (default: a private one derived from the process id, 150..199).
        #[arg(long)]
        domain: Option<u16>,
        /// Discover over every network interface instead of loopback only.
        #[arg(long)]
        network: bool,
        /// Initial distance of the robot's front to the wall (m).
        #[arg(long, default_value_t = 2.0)]
        distance: f64,
        /// Command the base with TwistStamped (as Jazzy's diff_drive_controller wants).
        #[arg(long)]
        stamped: bool,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 60.0)]
        timeout: f64,
        /// Camera image size WxH (the estimator's cost grows with the pixel count).
        #[arg(long, default_value = "320x240")]
        size: String,
        /// Node parameters, e.g. `-- --ros-args -p divergence_ref:=0.5`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        ros_args: Vec<String>,
    },
    /// Time decoding and Lucas–Kanade flow on two frames (or a synthetic pair with ground truth).
    Bench {
        /// Two image files A B (previous, current).
        #[arg(long, num_args = 2, value_names = ["A", "B"], conflicts_with = "synthetic")]
        frames: Option<Vec<std::path::PathBuf>>,
        /// Render a synthetic textured-wall pair with known motion instead.
        #[arg(long)]
        synthetic: bool,
        /// Size of the synthetic pair, WxH.
        #[arg(long, default_value = "640x480")]
        size: String,
        #[arg(long, default_value_t = 5)]
        step: usize,
        #[arg(long, default_value_t = 15)]
        window: usize,
        #[arg(long, default_value_t = 3)]
        levels: usize,
        #[arg(long, default_value_t = 50)]
        runs: usize,
        /// Also time the per-point reference tracker.
        #[arg(long)]
        reference: bool,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Write the grid flow as CSV x,y,u,v,valid.
        #[arg(long)]
        flow_out: Option<std::path::PathBuf>,
        /// Save the synthetic pair (a.png, b.png, truth.json) into this directory.
        #[arg(long)]
        save_pair: Option<std::path::PathBuf>,
    },
    /// Render a scenario (looming_wall, looming_bush, looming_bricks, fig5, floor_wall, pallet)
    /// to DIR/frame_%05d.png + DIR/gt.csv.
    Render {
        scenario: String,
        #[arg(long)]
        out: std::path::PathBuf,
        #[arg(long)]
        frames: Option<usize>,
        /// Image size WxH (focal length scales with the width).
        #[arg(long, value_parser = flow_docking::sim::render_cmd::parse_size)]
        size: Option<(u32, u32)>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        fps: Option<f64>,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // `run --ros-args --log-level L` sets the default level (RUST_LOG still wins).
    let run_args = match &cli.command {
        Cmd::Run { ros_args } => Some(flow_docking::ros::args::RosArgs::from_env_and_args(ros_args)),
        _ => None,
    };
    let level = match &run_args {
        Some(Ok(a)) => a.log_level.unwrap_or(log::LevelFilter::Info),
        _ => log::LevelFilter::Info,
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(flow_docking::ros::log_filter(&level.as_str().to_ascii_lowercase()))).init();
    match cli.command {
        Cmd::Run { .. } => {
            let args = run_args.expect("parsed above")?;
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let s = stop.clone();
            ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::SeqCst))?;
            flow_docking::ros::node::run(args, stop)?;
        }
        Cmd::Demo { domain, network, distance, stamped, timeout, size, ros_args } => {
            let (w, h) = size
                .split_once('x')
                .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
                .filter(|(w, h)| (16..=4096).contains(w) && (16..=4096).contains(h))
                .ok_or_else(|| anyhow::anyhow!("--size {size}: expected WxH, e.g. 640x480"))?;
            let args = flow_docking::ros::args::RosArgs::from_env_and_args(&ros_args)?;
            let opts = flow_docking::ros::demo::DemoOptions {
                domain_id: domain.unwrap_or(150 + (std::process::id() % 50) as u16),
                localhost_only: !network,
                start_distance: distance,
                stamped,
                timeout,
            };
            let world = flow_docking::ros::demo::demo_world_sized(distance, w, h, &args.params)?;
            let r = flow_docking::ros::demo::run_demo(&opts, world, args.params)?;
            let (med, p99) = flow_docking::ros::node::median_p99(&r.node.latencies_ms);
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
        }
        Cmd::Params { markdown } => {
            let p = flow_docking::params::Params::default();
            if markdown {
                print!("{}", p.markdown_table());
            } else {
                print!("{}", p.to_yaml());
            }
        }
        Cmd::Bench { frames, synthetic, size, step, window, levels, runs, reference, json, flow_out, save_pair } => {
            let frames = match frames {
                Some(v) if v.len() == 2 => Some((v[0].clone(), v[1].clone())),
                Some(_) => anyhow::bail!("--frames takes two files"),
                None if synthetic => None,
                None => anyhow::bail!("give --frames A B or --synthetic"),
            };
            let (w, h) = size
                .split_once('x')
                .and_then(|(a, b)| Some((a.parse::<usize>().ok()?, b.parse::<usize>().ok()?)))
                .ok_or_else(|| anyhow::anyhow!("--size must be WxH, e.g. 640x480"))?;
            let lk = flow_docking::vision::LkParams { grid_step: step, window, levels, ..Default::default() }.sanitised();
            let opts = flow_docking::bench::BenchOptions { frames, size: (w, h), lk, runs, reference, save_pair, flow_out };
            let report = flow_docking::bench::run(&opts)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.text());
            }
        }
        Cmd::Render { scenario, out, frames, size, seed, fps } => {
            let args = flow_docking::sim::render_cmd::RenderArgs { scenario, out, frames, size, seed, fps };
            let s = flow_docking::sim::render_cmd::run(&args)?;
            println!(
                "rendered {} frames {}x{} to {} (median {:.2} ms/frame)",
                s.frames, s.width, s.height, s.out.display(), s.median_render_ms
            );
        }
    }
    Ok(())
}
