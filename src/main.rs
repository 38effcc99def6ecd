//! The `flow_docking` command: a thin clap layer over the library.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "flow_docking",
    version,
    about = "Flow-divergence docking for ROS 2 robots"
)]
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
        /// Time the whole pipeline frame after frame over a recording (a rosbag2 directory or
        /// file, or an MCAP): per-frame median and p90, per-stage medians (--runs passes over
        /// at most --max-frames frames; the default parameters, `lk.kernel` as measured).
        #[arg(long, conflicts_with_all = ["frames", "synthetic"])]
        sequence: Option<std::path::PathBuf>,
        /// Most frames of --sequence.
        #[arg(long, default_value_t = 600)]
        max_frames: usize,
        /// Size of the synthetic pair, WxH.
        #[arg(long, default_value = "640x480")]
        size: String,
        #[arg(long, default_value_t = 5)]
        step: usize,
        #[arg(long, default_value_t = 15)]
        window: usize,
        #[arg(long, default_value_t = 3)]
        levels: usize,
        /// LK iteration limit per level.
        #[arg(long, default_value_t = 10)]
        iterations: usize,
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
        /// SIMD tier of the LK kernel, pyramid and decoder: auto (measured fastest on this CPU),
        /// avx512, avx2 (x86-64), neon (AArch64) or portable.
        #[arg(long, default_value = "auto")]
        kernel: String,
    },
    /// Render a scenario (looming_wall, looming_bush, looming_bricks, fig5, floor_wall, pallet,
    /// jitter_strong, floor_close, slanted_wall, hedge) to DIR/frame_%05d.png + DIR/gt.csv.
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
        /// Encoding of the bag's image messages: mono8, rgb8 or bgr8 (tinted colour render).
        #[arg(long, default_value = "mono8")]
        encoding: flow_docking::sim::render_cmd::FrameEncoding,
        /// Do not write the rosbag2 (MCAP) DIR/bag.
        #[arg(long)]
        no_bag: bool,
        /// Texture of the target surface: bricks, mottled, grass, bush, gravel, fine_noise, or
        /// an image file (2 m wide).
        #[arg(long)]
        texture: Option<String>,
        /// σ of the yaw/pitch jitter walk in degrees (roll: half), instead of the scenario's.
        #[arg(long)]
        jitter: Option<f64>,
    },
    /// Run the docking pipeline open loop over a rosbag2 (MCAP or sqlite3): CSV, figure, τ errors.
    Replay(ReplayArgs),
    /// Publish a bag's camera topics (Image/CompressedImage + CameraInfo) on DDS with their recorded timing.
    Play(PlayArgs),
    /// Randomized closed-loop docking trials in the simulator (rendered camera, full pipeline).
    Simulate(flow_docking::sim::simulate_cmd::SimulateArgs),
}

#[derive(clap::Args)]
struct PlayArgs {
    /// rosbag2 directory, or a single .mcap / .db3 file.
    bag: std::path::PathBuf,
    /// Playback speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Play again from the start at the end, until Ctrl-C.
    #[arg(long = "loop")]
    looping: bool,
    /// Stamp headers with the publishing time instead of the recorded stamps.
    #[arg(long)]
    restamp: bool,
    /// Also publish nav_msgs/Odometry topics.
    #[arg(long)]
    include_odom: bool,
    /// Only these topics (repeatable).
    #[arg(long = "topic")]
    topics: Vec<String>,
    /// Seconds to wait for subscribers to be discovered before the first message.
    #[arg(long, default_value_t = 0.5)]
    delay: f64,
    /// Before playing, wait (up to 30 s) until every topic has a matched subscriber.
    #[arg(long)]
    wait_for_subscribers: bool,
    /// `--ros-args -r from:=to ...`; ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE are honoured.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    ros_args: Vec<String>,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// rosbag2 directory, or a single .mcap / .db3 file.
    bag: std::path::PathBuf,
    /// ROS 2 parameters file (section `flow_docking` or `/**`).
    #[arg(long)]
    params_file: Option<std::path::PathBuf>,
    /// Write one CSV row per image here.
    #[arg(long)]
    csv: Option<std::path::PathBuf>,
    /// Write the figure here (.png or .svg).
    #[arg(long)]
    plot: Option<std::path::PathBuf>,
    /// Ground-truth CSV (columns frame and/or stamp_s, tau_s), e.g. the renderer's gt.csv.
    #[arg(long)]
    gt: Option<std::path::PathBuf>,
    /// Image topic (sensor_msgs/Image or CompressedImage); default: the bag's only camera.
    #[arg(long)]
    image_topic: Option<String>,
    /// CameraInfo topic; default: the image's sibling camera_info or the only one.
    #[arg(long)]
    camera_info_topic: Option<String>,
    /// Odometry topic for the measured speed column; default: the only nav_msgs/Odometry.
    #[arg(long)]
    odom_topic: Option<String>,
    /// Leave process_ms empty so that runs give byte-identical CSVs.
    #[arg(long)]
    no_timing: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    /// Stop after this many frames.
    #[arg(long)]
    max_frames: Option<usize>,
    /// Only read and decode the frames (bag-reading throughput), no pipeline.
    #[arg(long)]
    read_only: bool,
    /// `--ros-args -p name:=value --params-file F ...` (applied after --params-file).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    ros_args: Vec<String>,
}

/// `bench --kernel`: what `Kernel::Auto` means in this process.
fn set_kernel(name: &str) -> anyhow::Result<()> {
    let kernel = flow_docking::vision::lk::Kernel::parse(name)
        .ok_or_else(|| anyhow::anyhow!("--kernel must be auto, avx512, avx2, neon or portable"))?;
    flow_docking::vision::lk_grid::set_auto_kernel(kernel);
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // `run --ros-args --log-level L` sets the default level (RUST_LOG still wins).
    let run_args = match &cli.command {
        Cmd::Run { ros_args } => Some(flow_docking::ros::args::RosArgs::from_env_and_args(
            ros_args,
        )),
        _ => None,
    };
    let level = match &run_args {
        Some(Ok(a)) => a.log_level.unwrap_or(log::LevelFilter::Info),
        _ => log::LevelFilter::Info,
    };
    // The console log; while a node runs, the same records also go to /rosout.
    flow_docking::ros::rosout::init(env_logger::Builder::from_env(
        env_logger::Env::default().default_filter_or(flow_docking::ros::log_filter(
            &level.as_str().to_ascii_lowercase(),
        )),
    ));
    match cli.command {
        Cmd::Run { .. } => {
            let args = run_args.expect("parsed above")?;
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let s = stop.clone();
            ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::SeqCst))?;
            flow_docking::ros::node::run(args, stop)?;
        }
        Cmd::Demo {
            domain,
            network,
            distance,
            stamped,
            timeout,
            size,
            ros_args,
        } => {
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
        Cmd::Bench {
            sequence: Some(bag),
            runs,
            max_frames,
            json,
            kernel,
            ..
        } => {
            set_kernel(&kernel)?;
            // --runs counts passes over the sequence here (default 50 is for pairs).
            let passes = if runs == 50 { 3 } else { runs };
            let r = flow_docking::bench::run_sequence(
                &bag,
                flow_docking::params::Params::default(),
                passes,
                max_frames,
            )?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} ({}, {}x{} {}): {} frames x {} passes; per frame median {:.2} ms, p90 {:.2} ms (CPU {:.2} / {:.2} ms); FOE patches on {} frames; stages {:?}; kernel {} ({}); {}",
                    r.bag,
                    r.image_topic,
                    r.width,
                    r.height,
                    r.encoding,
                    r.frames / r.passes,
                    r.passes,
                    r.frame_ms_median,
                    r.frame_ms_p90,
                    r.frame_cpu_ms_median,
                    r.frame_cpu_ms_p90,
                    r.frames_with_foe,
                    r.stages,
                    r.kernel,
                    r.kernel_source,
                    r.cpu
                );
            }
        }
        Cmd::Bench {
            frames,
            synthetic,
            size,
            step,
            window,
            levels,
            iterations,
            runs,
            reference,
            json,
            flow_out,
            save_pair,
            kernel,
            ..
        } => {
            set_kernel(&kernel)?;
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
            let lk = flow_docking::vision::LkParams {
                grid_step: step,
                window,
                levels,
                max_iterations: iterations,
                ..Default::default()
            }
            .sanitised();
            let opts = flow_docking::bench::BenchOptions {
                frames,
                size: (w, h),
                lk,
                runs,
                reference,
                save_pair,
                flow_out,
            };
            let report = flow_docking::bench::run(&opts)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.text());
            }
        }
        Cmd::Render {
            scenario,
            out,
            frames,
            size,
            seed,
            fps,
            encoding,
            no_bag,
            texture,
            jitter,
        } => {
            let args = flow_docking::sim::render_cmd::RenderArgs {
                scenario,
                out,
                frames,
                size,
                seed,
                fps,
                encoding,
                texture,
                jitter_deg: jitter,
            };
            let s = if no_bag {
                flow_docking::sim::render_cmd::run(&args)?
            } else {
                std::fs::create_dir_all(&args.out)?;
                let mut sink =
                    flow_docking::bag::render_sink::BagSink::create(&args.out.join("bag"))?;
                flow_docking::sim::render_cmd::run_with_sink(&args, Some(&mut sink))?
            };
            println!(
                "rendered {} frames {}x{} to {} (median {:.2} ms/frame)",
                s.frames,
                s.width,
                s.height,
                s.out.display(),
                s.median_render_ms
            );
        }
        Cmd::Replay(a) => {
            use flow_docking::bag::replay;
            if let Some(first) = a.ros_args.first().filter(|f| *f != "--ros-args") {
                anyhow::bail!(
                    "unexpected argument {first:?} (ROS 2 arguments go after --ros-args)"
                );
            }
            // The node's parser and rules (files and -p in order, unknown keys warned): what
            // `run` accepts, replay accepts. --params-file comes first. No environment: replay
            // uses no DDS.
            let mut ros = vec!["--ros-args".to_string()];
            if let Some(f) = &a.params_file {
                ros.extend(["--params-file".to_string(), f.display().to_string()]);
            }
            ros.extend(a.ros_args.iter().cloned());
            let parsed = flow_docking::ros::args::RosArgs::parse(
                &ros,
                &|_| None,
                flow_docking::params::Params::default(),
            )?;
            for n in &parsed.notes {
                log::warn!("{n}");
            }
            let params = parsed.params;
            let bag = flow_docking::bag::Bag::open(&a.bag)?;
            let opts = replay::ReplayOptions {
                image_topic: a.image_topic,
                camera_info_topic: a.camera_info_topic,
                odom_topic: a.odom_topic,
                csv: a.csv,
                plot: a.plot,
                gt: a.gt,
                no_timing: a.no_timing,
                progress: !a.quiet,
                max_frames: a.max_frames,
            };
            if a.read_only {
                let r = replay::read_only(&bag, &opts)?;
                println!(
                    "read {} frames ({:.1} MB of pixels) in {:.3} s: {:.1} frames/s",
                    r.frames,
                    r.bytes as f64 / 1e6,
                    r.seconds,
                    r.frames_per_s()
                );
                return Ok(());
            }
            let report = replay::replay(&bag, params, &opts)?;
            print!("{}", report.summary());
        }
        Cmd::Play(a) => {
            use flow_docking::bag::play;
            if let Some(first) = a.ros_args.first().filter(|f| *f != "--ros-args") {
                anyhow::bail!(
                    "unexpected argument {first:?} (ROS 2 arguments go after --ros-args)"
                );
            }
            anyhow::ensure!(
                a.delay.is_finite() && a.delay >= 0.0,
                "--delay must be >= 0"
            );
            let mut opts = play::PlayOptions {
                rate: a.rate,
                looping: a.looping,
                restamp: a.restamp,
                include_odom: a.include_odom,
                topics: a.topics,
                delay: std::time::Duration::from_secs_f64(a.delay),
                wait_for_subscribers: a.wait_for_subscribers,
                ..Default::default()
            };
            // The node's parser: ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE and `-r` remaps.
            let ros = flow_docking::ros::args::RosArgs::from_env_and_args(&a.ros_args)?;
            for n in &ros.notes {
                log::warn!("{n}");
            }
            opts.domain_id = ros.domain_id;
            opts.localhost_only = ros.localhost_only;
            opts.remaps = ros.remaps;
            let stop = opts.stop.clone();
            ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))?;
            let bag = flow_docking::bag::Bag::open(&a.bag)?;
            let s = play::play(&bag, &opts)?;
            let mut topics: Vec<_> = s.published.iter().collect();
            topics.sort();
            for (t, n) in topics {
                println!("{t}: {n} messages");
            }
            println!(
                "loops {}, decode errors {}, publish errors {}, max lag {:.1} ms",
                s.loops,
                s.decode_errors,
                s.publish_errors,
                s.max_lag_s * 1e3
            );
        }
        Cmd::Simulate(args) => {
            flow_docking::sim::simulate_cmd::run(
                &args,
                &flow_docking::sim::simulate_cmd::default_renderer,
            )?;
        }
    }
    Ok(())
}
