//! The controller: the discrete virtual-dynamics law (eq. 30/31) and the safety supervisor.

pub mod command;

pub use command::{Command, DockState, Reason, TauSource};
pub mod law;
pub mod supervisor;

pub use law::{Law, Limits};
pub use supervisor::{Supervisor, SupervisorConfig};
