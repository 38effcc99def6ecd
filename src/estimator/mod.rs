//! Time-to-contact estimation: flow → FOE → patch divergence → τ (eq. 2, eq. 20/21).
//!
//! [`Estimator`] is fed frame by frame. It keeps only what must persist between frames: the
//! previous frame's pyramid and gradients (inside the Lucas–Kanade tracker), its stamp, and the
//! optional FOE tracker. Per frame:
//! 1. grid flow over the whole image (pyramidal LK, `vision::lk`);
//! 2. FOE by sign counting (`vision::foe`), optionally tracked;
//! 3. for each patch of the layout about the FOE, and about the principal point: dense LK flow in
//!    the patch and a robust local quadratic fit → divergence D_i = (a1 + b2)/Δt in 1/s at the
//!    patch centre (`vision::divergence`);
//! 4. τ: FOE estimator τ_i = γ·G(p_i)/D_i (eq. 20, [`tau`]), combined as the equivalent
//!    fronto-parallel divergence D_foe = mean_i 2/τ_i and τ_foe = 2/D_foe; centre estimator
//!    D_centre = mean_i D_i, τ_centre = 2/D_centre (eq. 2);
//! 5. the whole-field estimator ([`field`]): the rigid motion of a plane fitted to the whole
//!    grid flow (2 and 3 are not needed for it), τ along the direction of travel whether or
//!    not the FOE is in the image, D_field = 2/τ_field.
//!
//! The controller acts on the *divergence* of the selected estimator (`estimator` parameter,
//! FOE by default as in the paper), not on τ, to avoid inverting a value that may be near zero.

pub mod field;
pub mod motion_field;
pub mod tau;
pub mod types;

use std::time::Instant;

pub use field::{FieldConfig, FieldEstimate, FieldEstimator};
pub use types::{
    Estimate, EstimatorKind, Foe, FoeStatus, MAX_PATCHES, PatchEstimate, Patches, Validity,
};

use crate::camera::Intrinsics;
use crate::vision::divergence::{self, FitScratch, PatchConfig, PatchSpec};
use crate::vision::foe::{self, FoeParams, FoeScratch, FoeTracker};
use crate::vision::lk::{LkParams, LucasKanade};
use crate::vision::scale::Scale;
use crate::vision::{FlowField, GreyImage};
use tau::MotionModel;

/// Estimator settings (built from the parameter table by `pipeline::config::estimator`).
#[derive(Clone, Debug, PartialEq)]
pub struct EstimatorConfig {
    pub lk: LkParams,
    pub foe: FoeParams,
    pub foe_tracking: bool,
    pub foe_smoothing: f64,
    pub foe_gate: f64,
    pub foe_gate_frames: usize,
    pub patches: PatchConfig,
    pub patch_min_vectors: usize,
    pub motion: MotionModel,
    pub selected: EstimatorKind,
    pub min_valid_fraction: f64,
    pub max_frame_interval: f64,
    pub min_gain: f64,
    pub field: FieldConfig,
    /// Largest image the flow is computed on (`lk.max_image_pixels`; 0: no bound): a larger
    /// frame is reduced by a power of two first ([`crate::vision::scale`]).
    pub max_image_pixels: usize,
}

/// Where patch flow comes from: dense LK in the live pipeline, an exact field in tests.
pub trait RegionFlow {
    /// Flow at `step`-spaced points of the rectangle [x0, x1] × [y0, y1] (previous-frame pixels).
    fn region_flow(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, step: f32, out: &mut FlowField);
}

impl RegionFlow for LucasKanade {
    fn region_flow(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, step: f32, out: &mut FlowField) {
        LucasKanade::region_flow(self, x0, y0, x1, y1, step, out)
    }
}

/// Wall-clock milliseconds of each stage of the last [`Estimator::process`] (for the benchmark's
/// per-stage breakdown; NaN for a stage that did not run).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageTimes {
    /// Pyramid and gradients of the new frame.
    pub pyramid_ms: f64,
    /// Grid flow over the whole image.
    pub grid_ms: f64,
    /// FOE by sign counting (and tracking).
    pub foe_ms: f64,
    /// Dense patch flow + divergence fits about the FOE.
    pub patches_foe_ms: f64,
    /// Dense patch flow + divergence fits about the principal point.
    pub patches_centre_ms: f64,
    /// The whole-field fit.
    pub field_ms: f64,
}

impl Default for StageTimes {
    fn default() -> Self {
        Self {
            pyramid_ms: f64::NAN,
            grid_ms: f64::NAN,
            foe_ms: f64::NAN,
            patches_foe_ms: f64::NAN,
            patches_centre_ms: f64::NAN,
            field_ms: f64::NAN,
        }
    }
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The per-frame τ estimator (see the module docs).
pub struct Estimator {
    lk: LucasKanade,
    /// The grid flow in reduced pixels (what the FOE and the field read).
    grid: FlowField,
    /// The same in input pixels, when the frame is reduced ([`Estimator::grid_flow`]).
    grid_input: FlowField,
    /// The configuration as given; `core.cfg` is it in reduced pixels ([`scaled_config`]).
    given: EstimatorConfig,
    /// The reduction of the current frame size (`max_image_pixels`).
    scale: Scale,
    reduced: GreyImage,
    reduce_tmp: GreyImage,
    core: Core,
}

/// `cfg` with its input-pixel lengths (`foe.border_margin`, `foe_gate`) in pixels of an image
/// reduced by `scale`; every other setting is unitless or already in the reduced image's
/// pixels (`lk.*`) or relative to its width (the patches).
fn scaled_config(cfg: &EstimatorConfig, scale: Scale) -> EstimatorConfig {
    let mut c = cfg.clone();
    let s = scale.factor as f64;
    c.foe.border_margin /= s;
    c.foe_gate /= s;
    c
}

/// Maps the pixel quantities of an estimate made on a reduced image (FOE, patch centres and
/// sizes, residuals, the field's heading) to input pixels ([`Scale`]); τ, divergences and
/// angles are unit-free and stay.
fn estimate_to_input(est: &mut Estimate, scale: Scale) {
    if scale.factor == 1 {
        return;
    }
    est.foe.x = scale.to_input(est.foe.x);
    est.foe.y = scale.to_input(est.foe.y);
    for p in est
        .patches_foe
        .iter_mut()
        .chain(est.patches_centre.iter_mut())
    {
        p.x = scale.to_input(p.x);
        p.y = scale.to_input(p.y);
        p.half_size = scale.length_to_input(p.half_size);
        p.residual = scale.length_to_input(p.residual);
    }
    let f = &mut est.field;
    f.heading_x = scale.to_input(f.heading_x);
    f.heading_y = scale.to_input(f.heading_y);
    f.residual = scale.length_to_input(f.residual);
    f.flow_rms = scale.length_to_input(f.flow_rms);
}

/// `dst` = the grid field `src` of a reduced image, in input pixels (allocations reused).
fn field_to_input(src: &FlowField, scale: Scale, dst: &mut FlowField) {
    let s = scale.factor as f32;
    dst.cols = src.cols;
    dst.rows = src.rows;
    dst.x0 = scale.to_input(src.x0 as f64) as f32;
    dst.y0 = scale.to_input(src.y0 as f64) as f32;
    dst.step = src.step * s;
    dst.u.clear();
    dst.u.extend(src.u.iter().map(|&u| u * s));
    dst.v.clear();
    dst.v.extend(src.v.iter().map(|&v| v * s));
    dst.valid.clone_from(&src.valid);
}

/// Everything but the tracker and its grid flow (so both can be borrowed at once).
struct Core {
    cfg: EstimatorConfig,
    region: FlowField,
    foe_scratch: FoeScratch,
    fit_scratch: FitScratch,
    tracker: FoeTracker,
    patch_specs: Vec<PatchSpec>,
    /// (divergence, standard error) of the valid patches being combined.
    combined: Vec<(f64, f64)>,
    field: FieldEstimator,
    prev_stamp: Option<f64>,
    prev_size: (usize, usize),
    times: StageTimes,
}

impl Estimator {
    pub fn new(cfg: EstimatorConfig) -> Self {
        let tracker = FoeTracker::new(
            cfg.foe_tracking,
            cfg.foe_smoothing,
            cfg.foe_gate,
            cfg.foe_gate_frames,
        );
        Self {
            lk: LucasKanade::new(cfg.lk.clone()),
            grid: FlowField::default(),
            grid_input: FlowField::default(),
            given: cfg.clone(),
            scale: Scale::default(),
            reduced: GreyImage::default(),
            reduce_tmp: GreyImage::default(),
            core: Core {
                field: FieldEstimator::new(cfg.field.clone()),
                cfg,
                region: FlowField::default(),
                foe_scratch: FoeScratch::default(),
                fit_scratch: FitScratch::default(),
                tracker,
                patch_specs: Vec::new(),
                combined: Vec::new(),
                prev_stamp: None,
                prev_size: (0, 0),
                times: StageTimes::default(),
            },
        }
    }

    /// Applies new parameters from the next frame on (the previous frame is kept when the flow
    /// settings allow it; a new `max_image_pixels` that changes the current frame size's
    /// reduction starts a new pair).
    pub fn set_config(&mut self, cfg: EstimatorConfig) {
        self.given = cfg;
        self.rescale();
    }

    /// The reduction of the current frame size under `given.max_image_pixels`; a change of it
    /// forgets the pair (its pyramids, FOE track and field state are in the old pixels). Then
    /// `given` becomes the working configuration in the reduced pixels.
    fn rescale(&mut self) {
        let (w, h) = self.core.prev_size;
        let scale = Scale::for_image(w, h, self.given.max_image_pixels);
        if scale != self.scale {
            self.scale = scale;
            self.reset();
        }
        self.apply_config(scaled_config(&self.given, self.scale));
    }

    /// Makes `cfg` (in reduced pixels) the working configuration.
    fn apply_config(&mut self, cfg: EstimatorConfig) {
        let old = &self.core.cfg;
        if cfg.lk != old.lk {
            self.lk.set_params(cfg.lk.clone());
        }
        if (
            cfg.foe_tracking,
            cfg.foe_smoothing,
            cfg.foe_gate,
            cfg.foe_gate_frames,
        ) != (
            old.foe_tracking,
            old.foe_smoothing,
            old.foe_gate,
            old.foe_gate_frames,
        ) {
            self.core.tracker = FoeTracker::new(
                cfg.foe_tracking,
                cfg.foe_smoothing,
                cfg.foe_gate,
                cfg.foe_gate_frames,
            );
        }
        if cfg.field != old.field {
            self.core.field.set_config(cfg.field.clone());
        }
        self.core.cfg = cfg;
    }

    /// The configuration as given (input-pixel lengths).
    pub fn config(&self) -> &EstimatorConfig {
        &self.given
    }

    /// The reduction applied to the current frame size (`max_image_pixels`).
    pub fn scale(&self) -> Scale {
        self.scale
    }

    /// Size the flow is computed at for the current frame size ((0, 0) before a frame).
    pub fn processing_size(&self) -> (usize, usize) {
        let (w, h) = self.core.prev_size;
        self.scale.reduced(w, h)
    }

    /// Forgets the previous frame (the next frame starts a new pair).
    pub fn reset(&mut self) {
        self.lk.reset();
        self.core.tracker.reset();
        self.core.field.reset();
        self.core.prev_stamp = None;
    }

    /// Per-stage timings of the last [`Estimator::process`].
    pub fn stage_times(&self) -> StageTimes {
        self.core.times
    }

    /// The Lucas–Kanade tracker (its per-vector status and residuals of the last grid flow).
    pub fn tracker(&self) -> &LucasKanade {
        &self.lk
    }

    /// The last grid flow, in input pixels (for debug images and benchmarks).
    pub fn grid_flow(&self) -> &FlowField {
        if self.scale.factor > 1 {
            &self.grid_input
        } else {
            &self.grid
        }
    }

    /// Processes one frame: `stamp` in seconds, the grey image and the camera intrinsics.
    pub fn process(&mut self, stamp: f64, img: &GreyImage, k: &Intrinsics) -> Estimate {
        let t0 = Instant::now();
        self.core.times = StageTimes::default();
        let sel = self.core.cfg.selected;
        if !stamp.is_finite() {
            return Estimate::invalid(stamp, f64::NAN, sel, Validity::BadInterval);
        }
        if (img.width, img.height) != self.core.prev_size {
            self.reset();
            self.core.prev_size = (img.width, img.height);
            self.rescale();
        }
        let dt = match self.core.prev_stamp {
            Some(prev) => stamp - prev,
            None => f64::NAN,
        };
        if dt <= 0.0 {
            // Duplicate or backwards stamp: keep the previous frame as the reference.
            return Estimate::invalid(stamp, dt, sel, Validity::BadInterval);
        }
        let scale = self.scale;
        let (src, k) = if scale.factor > 1 {
            scale.reduce_into(img, &mut self.reduce_tmp, &mut self.reduced);
            (&self.reduced, k.reduced(scale.factor))
        } else {
            (img, *k)
        };
        self.lk.push(src);
        self.core.times.pyramid_ms = ms_since(t0);
        self.core.prev_stamp = Some(stamp);
        if dt.is_nan() || !self.lk.has_pair() {
            return Estimate::invalid(stamp, dt, sel, Validity::NoPreviousFrame);
        }
        if dt > self.core.cfg.max_frame_interval {
            return Estimate::invalid(stamp, dt, sel, Validity::BadInterval);
        }
        let tg = Instant::now();
        self.lk.grid_flow(&mut self.grid);
        self.core.times.grid_ms = ms_since(tg);
        let flow_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut est = self.core.estimate_from_flow(
            stamp,
            dt,
            &k,
            src.width,
            src.height,
            &self.grid,
            &mut self.lk,
        );
        if scale.factor > 1 {
            estimate_to_input(&mut est, scale);
            field_to_input(&self.grid, scale, &mut self.grid_input);
        }
        est.flow_ms = flow_ms;
        est.contrast = image_contrast(img);
        est.process_ms = t0.elapsed().as_secs_f64() * 1e3;
        est
    }

    /// Steps 2–4 of the module docs from a given grid flow and a source of patch flow.
    /// Public so that exact flow fields (eq. 7–8) can be fed in tests and studies.
    #[allow(clippy::too_many_arguments)]
    pub fn estimate_from_flow(
        &mut self,
        stamp: f64,
        dt: f64,
        k: &Intrinsics,
        width: usize,
        height: usize,
        grid: &FlowField,
        patch_flow: &mut dyn RegionFlow,
    ) -> Estimate {
        self.core
            .estimate_from_flow(stamp, dt, k, width, height, grid, patch_flow)
    }
}

/// Standard deviation of the grey levels (0..255 scale) over every 4th pixel of every 4th row:
/// a cheap measure of how much the image shows, used by the supervisor to tell a camera gone
/// blind (lens cap, lights out: the contrast collapses) from a view that merely lost its fine
/// texture close to a surface.
pub fn image_contrast(img: &GreyImage) -> f64 {
    let (mut n, mut s, mut s2) = (0.0f64, 0.0f64, 0.0f64);
    for row in img.data.chunks(img.width.max(1)).step_by(4) {
        for &v in row.iter().step_by(4) {
            let v = v as f64;
            n += 1.0;
            s += v;
            s2 += v * v;
        }
    }
    if n < 2.0 {
        return f64::NAN;
    }
    let mean = s / n;
    ((s2 / n - mean * mean).max(0.0)).sqrt()
}

/// Mean of the patches' divergences and its standard error: the larger of the propagated fit
/// errors (√Σse²/N) and, with two or more patches, the standard error of the mean from their
/// scatter (a patch whose flow is wrong in a way its own fit cannot see, e.g. the aperture
/// problem on a straight edge, shows up as disagreement between patches).
fn combine(ds: &[(f64, f64)]) -> (f64, f64) {
    let n = ds.len() as f64;
    let mean = ds.iter().map(|d| d.0).sum::<f64>() / n;
    let propagated = ds.iter().map(|d| d.1 * d.1).sum::<f64>().sqrt() / n;
    let scatter = if ds.len() >= 2 {
        (ds.iter().map(|d| (d.0 - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
    } else {
        0.0
    };
    (mean, propagated.max(scatter))
}

/// [`combine`] over the valid patches, each mapped to (divergence, standard error) by `f`
/// (`buf` is reused): the mean, its error and the verdict — `NoDivergence` (NaN, NaN) when no
/// patch is valid, `NonFinite` when the mean is not finite.
fn combine_valid(
    buf: &mut Vec<(f64, f64)>,
    patches: &[PatchEstimate],
    f: impl Fn(&PatchEstimate) -> (f64, f64),
) -> (f64, f64, Validity) {
    buf.clear();
    buf.extend(patches.iter().filter(|p| p.valid).map(f));
    if buf.is_empty() {
        return (f64::NAN, f64::NAN, Validity::NoDivergence);
    }
    let (d, se) = combine(buf);
    let v = if d.is_finite() {
        Validity::Valid
    } else {
        Validity::NonFinite
    };
    (d, se, v)
}

impl Core {
    #[allow(clippy::too_many_arguments)]
    fn estimate_from_flow(
        &mut self,
        stamp: f64,
        dt: f64,
        k: &Intrinsics,
        width: usize,
        height: usize,
        grid: &FlowField,
        patch_flow: &mut dyn RegionFlow,
    ) -> Estimate {
        let sel = self.cfg.selected;
        let mut est = Estimate::invalid(stamp, dt, sel, Validity::Valid);
        est.total_vectors = grid.len();
        est.valid_vectors = grid.valid_count();
        if est.total_vectors == 0
            || (est.valid_vectors as f64) < self.cfg.min_valid_fraction * est.total_vectors as f64
        {
            est.validity_foe = Validity::TooFewVectors;
            est.validity_centre = Validity::TooFewVectors;
            est.field = FieldEstimate::invalid(Validity::TooFewVectors);
            est.field.vectors = est.valid_vectors;
            return est;
        }
        let tw = Instant::now();
        est.field = self.field.estimate(grid, k, dt);
        self.times.field_ms = ms_since(tw);
        let tf = Instant::now();
        let raw = foe::sign_count_foe(grid, width, height, &self.cfg.foe, &mut self.foe_scratch);
        let f = self.tracker.update(raw);
        est.foe = Foe {
            x: f.x,
            y: f.y,
            valid: f.valid(),
            status: f.status,
        };
        self.times.foe_ms = ms_since(tf);

        self.cfg.patches.patches_into(width, &mut self.patch_specs);
        let specs = std::mem::take(&mut self.patch_specs);
        let mut combined = std::mem::take(&mut self.combined);
        // FOE estimator.
        let tp = Instant::now();
        if est.foe.valid {
            let anchor = (est.foe.x, est.foe.y);
            self.measure_patches(
                &specs,
                anchor,
                dt,
                k,
                width,
                height,
                patch_flow,
                Some(anchor),
                &mut est.patches_foe,
            );
            let gamma = self.cfg.motion.gamma;
            // Each patch as the equivalent fronto-parallel divergence 2/τ_i.
            let (d, se, v) = combine_valid(&mut combined, &est.patches_foe, |p| {
                let c = 2.0 / (gamma * p.gain);
                (c * p.divergence, c * p.divergence_se)
            });
            (est.divergence_foe, est.divergence_se_foe, est.validity_foe) = (d, se, v);
            if v != Validity::NoDivergence {
                est.tau_foe = 2.0 / d;
            }
        } else {
            est.validity_foe = Validity::FoeInvalid;
        }
        self.times.patches_foe_ms = ms_since(tp);
        // Centre estimator (eq. 2) with the same patches about the principal point.
        let tc = Instant::now();
        let anchor = (k.cx, k.cy);
        self.measure_patches(
            &specs,
            anchor,
            dt,
            k,
            width,
            height,
            patch_flow,
            None,
            &mut est.patches_centre,
        );
        let (d, se, v) = combine_valid(&mut combined, &est.patches_centre, |p| {
            (p.divergence, p.divergence_se)
        });
        (
            est.divergence_centre,
            est.divergence_se_centre,
            est.validity_centre,
        ) = (d, se, v);
        if v != Validity::NoDivergence {
            est.tau_centre = tau::tau_centre(d);
        }
        self.patch_specs = specs;
        self.combined = combined;
        self.times.patches_centre_ms = ms_since(tc);
        est
    }

    #[allow(clippy::too_many_arguments)]
    fn measure_patches(
        &mut self,
        specs: &[PatchSpec],
        anchor: (f64, f64),
        dt: f64,
        k: &Intrinsics,
        width: usize,
        height: usize,
        patch_flow: &mut dyn RegionFlow,
        foe: Option<(f64, f64)>,
        out: &mut Patches,
    ) {
        let step = self.cfg.patches.sample_step(self.cfg.lk.patch_step, width) as f64;
        let (wmax, hmax) = (
            (width as f64 - 1.0).max(0.0),
            (height as f64 - 1.0).max(0.0),
        );
        out.clear();
        out.extend(specs.iter().map(|s| {
            let half = 0.5 * s.size;
            let (cx, cy) = (anchor.0 + s.dx, anchor.1 + s.dy);
            // Clip to the image; the fit is evaluated at the clipped box's centre.
            let (x0, x1) = ((cx - half).max(0.0), (cx + half).min(wmax));
            let (y0, y1) = ((cy - half).max(0.0), (cy + half).min(hmax));
            let mut pe = PatchEstimate {
                x: cx,
                y: cy,
                half_size: half,
                divergence: f64::NAN,
                gain: f64::NAN,
                vectors: 0,
                residual: f64::NAN,
                divergence_se: f64::NAN,
                valid: false,
            };
            let area = ((x1 - x0).max(0.0) * (y1 - y0).max(0.0)) / (s.size * s.size).max(1e-9);
            if area < 0.5 {
                return pe;
            }
            let (pcx, pcy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
            let (hx, hy) = (0.5 * (x1 - x0), 0.5 * (y1 - y0));
            // Centre the sampling grid on the clipped box so the fit stays symmetric.
            let nx = (2.0 * hx / step).floor();
            let ny = (2.0 * hy / step).floor();
            let (sx0, sy0) = (pcx - 0.5 * nx * step, pcy - 0.5 * ny * step);
            patch_flow.region_flow(
                sx0 as f32,
                sy0 as f32,
                (sx0 + nx * step) as f32,
                (sy0 + ny * step) as f32,
                step as f32,
                &mut self.region,
            );
            let Some(fit) = divergence::fit_local(
                &self.region,
                pcx,
                pcy,
                hx.max(hy),
                self.cfg.patch_min_vectors,
                &mut self.fit_scratch,
            ) else {
                return pe;
            };
            pe.x = pcx;
            pe.y = pcy;
            pe.divergence = fit.divergence / dt;
            pe.vectors = fit.vectors;
            pe.residual = fit.rms;
            // Dense vectors `step` apart share most of their `window`-wide tracking window,
            // so they are not independent: about (window/2step)² of them carry one
            // independent measurement (calibrated on rendered approaches: the τ scatter
            // then matches se/D within about ×1.5 from 0.3 m to 2 m).
            let correlation = (self.cfg.lk.window as f64 / (2.0 * step)).max(1.0);
            pe.divergence_se = fit.divergence_se * correlation / dt;
            pe.gain = match foe {
                Some(f) => tau::geometric_gain(k, &self.cfg.motion, f, (pcx, pcy)),
                None => 2.0,
            };
            pe.valid =
                pe.divergence.is_finite() && pe.gain.is_finite() && pe.gain >= self.cfg.min_gain;
            pe
        }));
    }
}
