//! The `flow_docking` command: parses the command line and dispatches to `flow_docking::app`,
//! where each command lives.

use clap::{Parser, Subcommand};
use flow_docking::app;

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
    Params(app::params::Args),
    /// Run the ROS 2 node (takes the usual `--ros-args -p name:=value -r from:=to --params-file F`).
    Run(app::run::Args),
    /// Dock a simulated robot: the node plus a simulated camera and base over loopback DDS.
    Demo(app::demo::Args),
    /// Time decoding and Lucas–Kanade flow on two frames (or a synthetic pair with ground truth).
    Bench(app::bench::Args),
    /// Render a scenario (looming_wall, looming_bush, looming_bricks, fig5, floor_wall, pallet,
    /// jitter_strong, floor_close, slanted_wall, hedge) to DIR/frame_%05d.png + DIR/gt.csv.
    Render(app::render::Args),
    /// Run the docking pipeline open loop over a rosbag2 (MCAP or sqlite3): CSV, figure, τ errors.
    Replay(app::replay::Args),
    /// Publish a bag's camera topics (Image/CompressedImage + CameraInfo) on DDS with their recorded timing.
    Play(app::play::Args),
    /// Randomized closed-loop docking trials in the simulator (rendered camera, full pipeline).
    Simulate(app::simulate::SimulateArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // `run --ros-args --log-level L` sets the default level (RUST_LOG still wins), so the
    // node's arguments are parsed before the logger starts.
    let run_args = match &cli.command {
        Cmd::Run(a) => Some(a.parse()),
        _ => None,
    };
    let level = match &run_args {
        Some(Ok(a)) => a.log_level.unwrap_or(log::LevelFilter::Info),
        _ => log::LevelFilter::Info,
    };
    app::init_logging(level);
    match cli.command {
        Cmd::Params(a) => app::params::main(a),
        Cmd::Run(_) => app::run::main(run_args.expect("parsed above")?),
        Cmd::Demo(a) => app::demo::main(a),
        Cmd::Bench(a) => app::bench::main(a),
        Cmd::Render(a) => app::render::main(a),
        Cmd::Replay(a) => app::replay::main(a),
        Cmd::Play(a) => app::play::main(a),
        Cmd::Simulate(a) => app::simulate::main(a),
    }
}
