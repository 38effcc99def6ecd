//! The simulator (closed-loop docking trials).

pub mod simulate_cmd;
pub mod trials;
pub mod vehicle;
