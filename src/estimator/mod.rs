//! Time-to-contact estimation: flow → FOE → patch divergence → τ (eq. 2, eq. 20/21).

pub mod types;

pub use types::{Estimate, EstimatorKind, Foe, FoeStatus, PatchEstimate, Validity};
