//! The commands of the `flow_docking` binary, each a thin layer over the library: it turns its
//! command-line options into the library's plain options, runs the library and prints what the
//! user asked for. `main.rs` only parses and dispatches here.
//!
//! Commands may use every layer and every shell (`ros`, `bag`, `sim`, `plot`); nothing in the
//! library imports from `app`.

pub mod bench;
pub mod demo;
pub mod params;
pub mod play;
pub mod render;
pub mod render_bag;
pub mod replay;
pub mod run;
pub mod simulate;

/// The console log at `level` (RUST_LOG wins); while a node runs, the same records also go to
/// /rosout.
pub fn init_logging(level: log::LevelFilter) {
    crate::ros::rosout::init(env_logger::Builder::from_env(
        env_logger::Env::default()
            .default_filter_or(crate::ros::log_filter(&level.as_str().to_ascii_lowercase())),
    ));
}
