//! `flow_docking run`: the ROS 2 node, until Ctrl-C or a shutdown transition.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::ros::args::RosArgs;

/// Options of `run`: the usual ROS 2 arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// `--ros-args -p name:=value -r from:=to --params-file F --log-level L ...`
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    pub ros_args: Vec<String>,
}

impl Args {
    /// The ROS 2 arguments with the environment (ROS_DOMAIN_ID, ...), parsed by the node's rules.
    pub fn parse(&self) -> anyhow::Result<RosArgs> {
        Ok(RosArgs::from_env_and_args(&self.ros_args)?)
    }
}

/// Runs the node with `args` (see [`Args::parse`]); Ctrl-C stops it.
pub fn main(args: RosArgs) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))?;
    crate::ros::node::run(args, stop)?;
    Ok(())
}
