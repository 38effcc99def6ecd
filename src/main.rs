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
    }
    Ok(())
}
