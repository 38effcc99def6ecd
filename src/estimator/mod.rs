//! Time-to-contact estimation: flow → FOE → patch divergence → τ (eq. 2, eq. 20/21).
//!
//! [`Estimator`] is fed frame by frame. It keeps only what must persist between frames: the
//! previous frame's pyramid and gradients (inside the Lucas–Kanade tracker), its stamp, and the
//! optional FOE tracker. Per frame:
//! 1. grid flow over the whole image (pyramidal LK, `vision::lk`);
//! 2. FOE by sign counting (`vision::foe`), optionally tracked;
//! 3. for each patch of the layout about the FOE, and about the principal point: dense LK flow in
//!    the patch and a robust affine fit → divergence D_i = (a1 + b2)/Δt in 1/s (`vision::divergence`);
//! 4. τ: FOE estimator τ_i = γ·G(p_i)/D_i (eq. 20, [`tau`]), combined as the equivalent
//!    fronto-parallel divergence D_foe = mean_i 2/τ_i and τ_foe = 2/D_foe; centre estimator
//!    D_centre = mean_i D_i, τ_centre = 2/D_centre (eq. 2).
//!
//! The controller acts on the *divergence* of the selected estimator (`estimator` parameter,
//! FOE by default as in the paper), not on τ, to avoid inverting a value that may be near zero.

pub mod motion_field;
pub mod tau;
pub mod types;

pub use types::{Estimate, EstimatorKind, Foe, FoeStatus, PatchEstimate, Validity};
