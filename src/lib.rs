//! flow_docking — docking a mobile robot against an upright surface from optical-flow
//! divergence (McCarthy, Barnes & Mahony, *A Robust Docking Strategy for a Mobile Robot Using
//! Flow Field Divergence*, IEEE T-RO 2008).
//!
//! Layers (see DESIGN in the README): `vision` (decode, flow, FOE, divergence) → `estimator`
//! (τ) → `control` (law and supervisor), composed by `pipeline`; `sim`, `bag` and `ros` only
//! produce frames for the pipeline and consume its outputs. Nothing below `vision`,
//! `estimator`, `control` or `sim` knows of ROS or DDS.
//!
//! # Sign conventions (one derivation for the whole crate)
//! Camera optical frame: x right, y down, z forward. A camera moving toward the wall with speed
//! t_z > 0 sees an *expanding* image; D = ∂u/∂x + ∂v/∂y > 0 and τ = Z/t_z > 0 in seconds;
//! for a fronto-parallel wall without rotation τ = 2/D. The paper writes T_r = Ż < 0 and
//! D < 0 for the same situation (eq. 2: τ = −2/D); we flip both signs once, at eq. 2, and use
//! eq. 7–8 as printed with T_r read as the forward speed. See `estimator::tau` for the FOE
//! formula (eq. 20/21) in this convention.

// `unsafe` is denied everywhere except the SIMD kernels behind the measured CPU dispatch
// (`vision::simd` and the modules it dispatches to: `vision::decode`, `vision::pyramid`,
// `vision::lk::grid`, `vision::lk::lanes`) and one clock call (`stats::thread_cpu_ms`); each
// of those says so at its top with `#![allow(unsafe_code)]`.
#![deny(unsafe_code)]

pub mod app;
pub mod bag;
pub mod camera;
pub mod control;
pub mod estimator;
#[doc(hidden)]
pub mod fuzzing;
pub mod msgs;
pub mod params;
pub mod pipeline;
pub mod plot;
pub mod ros;
pub mod sim;
pub mod stats;
pub mod vision;
