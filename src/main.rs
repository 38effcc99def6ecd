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
        /// Encoding of the bag's image messages: mono8, rgb8 or bgr8 (tinted colour render).
        #[arg(long, default_value = "mono8")]
        encoding: flow_docking::sim::render_cmd::FrameEncoding,
        /// Do not write the rosbag2 (MCAP) DIR/bag.
        #[arg(long)]
        no_bag: bool,
    },
}

/// Writes rendered frames as a rosbag2 (MCAP): sensor_msgs/Image on /camera/image_raw and
/// sensor_msgs/CameraInfo on /camera/camera_info, header stamps = log times = the frame stamps.
struct BagSink {
    writer: Option<flow_docking::bag::RosbagWriter>,
}

impl BagSink {
    const IMAGE: &'static str = "/camera/image_raw";
    const INFO: &'static str = "/camera/camera_info";

    fn create(dir: &std::path::Path) -> anyhow::Result<Self> {
        // Replace a bag of a previous run (only if it holds nothing but our two files).
        if dir.exists() {
            let ours = std::fs::read_dir(dir)?.filter_map(|e| e.ok()).all(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n == "metadata.yaml" || n == "bag_0.mcap"
            });
            anyhow::ensure!(ours, "{} exists and is not a bag written by `render`", dir.display());
            std::fs::remove_dir_all(dir)?;
        }
        let mut w = flow_docking::bag::RosbagWriter::create(dir, Default::default())?;
        w.add_topic(Self::IMAGE, "sensor_msgs/msg/Image", &[])?;
        w.add_topic(Self::INFO, "sensor_msgs/msg/CameraInfo", &[])?;
        Ok(Self { writer: Some(w) })
    }
}

impl flow_docking::sim::render_cmd::FrameSink for BagSink {
    fn frame(&mut self, f: &flow_docking::sim::render_cmd::RenderedFrame<'_>) -> anyhow::Result<()> {
        use flow_docking::msgs;
        let w = self.writer.as_mut().ok_or_else(|| anyhow::anyhow!("bag already finished"))?;
        let header = msgs::Header { stamp: msgs::Time::from_secs(f.stamp_s), frame_id: "camera_optical_frame".into() };
        let image = msgs::Image {
            header: header.clone(),
            height: f.height,
            width: f.width,
            encoding: f.encoding.ros_name().into(),
            is_bigendian: 0,
            step: f.width * f.encoding.channels() as u32,
            data: f.data.to_vec(),
        };
        let ns = (f.stamp_s * 1e9).round() as i64;
        w.write_msg(Self::IMAGE, ns, &image)?;
        w.write_msg(Self::INFO, ns, &msgs::CameraInfo::from_intrinsics(header, f.intrinsics))?;
        Ok(())
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(w) = self.writer.take() {
            w.finish()?;
        }
        Ok(())
    }
}

fn main() -> anyhow::Result<()> {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info")).init();
    let cli = Cli::parse();
    match cli.command {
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
        Cmd::Render { scenario, out, frames, size, seed, fps, encoding, no_bag } => {
            let args = flow_docking::sim::render_cmd::RenderArgs { scenario, out, frames, size, seed, fps, encoding };
            let s = if no_bag {
                flow_docking::sim::render_cmd::run(&args)?
            } else {
                std::fs::create_dir_all(&args.out)?;
                let mut sink = BagSink::create(&args.out.join("bag"))?;
                flow_docking::sim::render_cmd::run_with_sink(&args, Some(&mut sink))?
            };
            println!(
                "rendered {} frames {}x{} to {} (median {:.2} ms/frame)",
                s.frames, s.width, s.height, s.out.display(), s.median_render_ms
            );
        }
    }
    Ok(())
}
