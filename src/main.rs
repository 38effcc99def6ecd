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
