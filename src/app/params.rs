//! `flow_docking params`: the parameter table as a ROS 2 params file or as Markdown.

/// Options of `params`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Markdown (the README's table) instead of the params-file YAML.
    #[arg(long)]
    pub markdown: bool,
}

pub fn main(args: Args) -> anyhow::Result<()> {
    let p = crate::params::Params::default();
    if args.markdown {
        print!("{}", p.markdown_table());
    } else {
        print!("{}", p.to_yaml());
    }
    Ok(())
}
