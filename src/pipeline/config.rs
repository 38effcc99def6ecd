//! The one adapter from the flat parameter table ([`Params`], what ROS 2 sees) to the typed
//! configuration each layer reads: [`LkParams`] (vision), [`EstimatorConfig`] with its
//! [`FoeParams`](crate::vision::foe::FoeParams), patches, motion model and field fit
//! (estimator), [`Law`]/[`Limits`] and [`SupervisorConfig`] (control). Choice parameters
//! (`estimator`, `foe.method`, `patch.layout`, `lk.kernel`) become enums here and nowhere else;
//! no layer below the pipeline reads the table.
//!
//! Defaults have one home, the table: the typed configs' `Default` impls, kept for the layers'
//! own tests, are checked against it below.

use crate::control::{Law, Limits, SupervisorConfig};
use crate::estimator::tau::MotionModel;
use crate::estimator::{EstimatorConfig, EstimatorKind, FieldConfig};
use crate::params::Params;
use crate::vision::divergence::{Layout, PatchConfig};
use crate::vision::foe::{FoeMethod, FoeParams};
use crate::vision::lk::{Kernel, LkParams};

/// The `lk.*` group (sanitised: odd window ≥ 3, at least one level and iteration).
pub fn lk(p: &Params) -> LkParams {
    LkParams {
        grid_step: p.lk_grid_step.max(1) as usize,
        max_grid_points: p.lk_max_grid_points.max(0) as usize,
        window: p.lk_window_size.max(3) as usize,
        levels: p.lk_pyramid_levels.max(1) as usize,
        max_iterations: p.lk_max_iterations.max(1) as usize,
        epsilon: p.lk_epsilon as f32,
        min_eigenvalue: p.lk_min_eigenvalue as f32,
        patch_step: p.lk_patch_step.max(1) as usize,
        max_residual: p.lk_max_residual as f32,
        kernel: kernel(p),
        threads: p.lk_threads.max(1) as usize,
    }
    .sanitised()
}

/// The SIMD tier `lk.kernel` names (an unknown name, which validation rejects, means auto).
pub fn kernel(p: &Params) -> Kernel {
    Kernel::from_param(&p.lk_kernel)
}

/// Everything the estimator reads: flow, FOE, patches, motion model, field fit.
pub fn estimator(p: &Params) -> EstimatorConfig {
    let lk = lk(p);
    let field = FieldConfig {
        irls_passes: p.field_irls_passes.max(1) as usize,
        tukey_c: p.field_tukey_c,
        min_vectors: p.field_min_vectors.max(8) as usize,
        second_plane: p.field_second_plane,
        min_support: p.field_min_support,
        smoothing: p.field_smoothing,
        heading: (p.motion_alpha, p.motion_beta),
        // As for the patches: neighbouring grid vectors share most of their LK window.
        correlation: (lk.window as f64 / (2.0 * lk.grid_step as f64)).max(1.0),
        local_fraction: p.field_local_fraction,
        local_threshold: p.field_local_threshold,
        edge_radius_px: lk.window / 2,
        max_vectors: p.field_max_vectors.max(100) as usize,
    };
    EstimatorConfig {
        lk,
        field,
        foe: FoeParams {
            method: if p.foe_method == "mean" {
                FoeMethod::Mean
            } else {
                FoeMethod::Lines
            },
            min_vectors_per_line: 6,
            min_lines: p.foe_min_lines.max(1) as usize,
            min_consistency: p.foe_min_consistency,
            border_margin: p.foe_border_margin,
            deadband: 0.0,
        },
        foe_tracking: p.foe_tracking,
        foe_smoothing: p.foe_smoothing,
        foe_gate: p.foe_gate,
        foe_gate_frames: p.foe_gate_frames.max(0) as usize,
        patches: PatchConfig {
            layout: Layout::parse(&p.patch_layout).unwrap_or(Layout::Onboard),
            size: p.patch_size,
            distance: p.patch_distance,
            angles_deg: p.patch_angles.clone(),
            above_only: p.patch_above_only,
            reference_width: p.patch_reference_width,
        },
        patch_min_vectors: p.patch_min_vectors.max(3) as usize,
        motion: MotionModel {
            alpha: p.motion_alpha,
            beta: p.motion_beta,
            gamma: p.motion_gamma,
            slant_a: p.surface_slant_a,
            slant_b: p.surface_slant_b,
        },
        selected: EstimatorKind::parse(&p.estimator).unwrap_or(EstimatorKind::Foe),
        min_valid_fraction: p.min_valid_fraction,
        max_frame_interval: p.max_frame_interval,
        min_gain: p.min_geometric_gain,
        max_image_pixels: p.lk_max_image_pixels.max(0) as usize,
    }
}

/// The speed and acceleration limits of the law.
pub fn limits(p: &Params) -> Limits {
    Limits {
        max_speed: p.max_speed,
        max_accel: p.max_accel,
        max_decel: p.max_decel,
        allow_reverse: p.allow_reverse,
        min_drive: p.min_drive_speed.min(p.max_speed),
    }
}

/// The control law of eq. 30 with the table's gain, D_ref and limits.
pub fn law(p: &Params) -> Law {
    Law {
        gain: p.gain,
        divergence_ref: p.divergence_ref,
        limits: limits(p),
    }
}

/// What the supervisor reads, with the verdict on whether the parameters can drive an
/// approach: the table must validate, and the robot must be able to move (`gain > 0`,
/// `max_speed > 0`).
pub fn supervisor(p: &Params) -> SupervisorConfig {
    let unusable = match p.validate() {
        Err(e) => Some(e.to_string()),
        Ok(()) if p.gain <= 0.0 => Some("gain must be > 0 to approach".into()),
        Ok(()) if p.max_speed <= 0.0 => Some("max_speed must be > 0 to approach".into()),
        Ok(()) => None,
    };
    SupervisorConfig {
        law: law(p),
        unusable,
        min_speed: p.min_speed,
        standoff_distance: p.standoff_distance,
        watchdog_timeout: p.watchdog_timeout,
        max_speed: p.max_speed,
        max_invalid_frames: p.max_invalid_frames,
        acquire_timeout: p.acquire_timeout,
        standoff_window: p.standoff_window,
        tau_jump_ratio: p.tau_jump_ratio,
        stop_latency: p.stop_latency,
        standoff_max_rel_error: p.standoff_max_rel_error,
        stall_resume_margin: p.stall_resume_margin,
        stall_frames: p.stall_frames,
        receding_frames: p.receding_frames,
        max_divergence_error: p.max_divergence_error,
        implausible_frames: p.implausible_frames,
        foe_lost_frames: p.foe_lost_frames,
        divergence_ref: p.divergence_ref,
        dead_reckoning_distance: p.dead_reckoning_distance,
        camera_front_offset: p.camera_front_offset,
        blind_contrast_ratio: p.blind_contrast_ratio,
        base_lag: p.base_lag,
        allow_reverse: p.allow_reverse,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The typed defaults the layers' own tests use are the table's.
    #[test]
    fn typed_defaults_are_the_tables() {
        let p = Params::default();
        assert_eq!(lk(&p), LkParams::default());
        assert_eq!(estimator(&p).foe, FoeParams::default());
        assert_eq!(estimator(&p).field, FieldConfig::default());
        assert_eq!(estimator(&p).motion, MotionModel::default());
    }

    #[test]
    fn choices_become_enums() {
        let mut p = Params::default();
        p.estimator = "centre".into();
        p.foe_method = "mean".into();
        p.patch_layout = "four_45".into();
        p.lk_kernel = "portable".into();
        let e = estimator(&p);
        assert_eq!(e.selected, EstimatorKind::Centre);
        assert_eq!(e.foe.method, FoeMethod::Mean);
        assert_eq!(e.patches.layout, Layout::Four45);
        assert_eq!(kernel(&p), Kernel::Portable);
    }

    #[test]
    fn unusable_parameters_are_named() {
        let mut p = Params::default();
        assert_eq!(supervisor(&p).unusable, None);
        p.gain = 0.0;
        assert!(supervisor(&p).unusable.unwrap().contains("gain"));
        let mut p = Params::default();
        p.max_speed = 0.0;
        assert!(supervisor(&p).unusable.is_some());
    }
}
