//! The start-up measurement behind `lk.kernel: auto`: each kernel the CPU has timed on a
//! small synthetic pair with a known shift (thread CPU time, interleaved repetitions), the
//! fastest taken (ties within 25 % to the narrower). See [`crate::vision::simd`].

use super::Kernel;
use crate::vision::simd::{Calibration, KernelTiming};

/// Makes `Kernel::Auto` mean `k` in this process, for the decoder and the pyramid too (for
/// `flow_docking bench --kernel`, which times the pipeline's own solver); `Kernel::Auto`
/// restores the measured choice. See [`crate::vision::simd::set_forced`].
pub fn set_auto_kernel(k: Kernel) {
    crate::vision::simd::set_forced(k);
}

/// Side of the calibration pair (see [`calibrate`]).
const CALIBRATION_SIZE: (usize, usize) = (128, 96);
/// Timed repetitions per kernel in [`calibrate`] (after one untimed warm-up each).
const CALIBRATION_REPS: usize = 5;
/// The known motion of the calibration pair, px.
pub(super) const CALIBRATION_SHIFT: (f32, f32) = (1.37, -0.62);

/// The calibration pair: a smooth, textured, non-periodic grey pattern on 0..255 (a sum of
/// plane waves in six directions) and the same shifted, `b(x, y) = a(x − dx, y − dy)`: the
/// content moves by [`CALIBRATION_SHIFT`]. Each wave `sin(fx·x + fy·y + φ)` is
/// `sin(fx·x)·cos(fy·y + φ) + cos(fx·x)·sin(fy·y + φ)` from per-column and per-row tables.
pub(crate) fn calibration_pair() -> (crate::vision::GreyImage, crate::vision::GreyImage) {
    const WAVES: [(f32, f32, f32, f32); 6] = [
        (0.21, 0.07, 30.0, 0.0),
        (-0.11, 0.29, 25.0, 1.3),
        (0.47, 0.38, 18.0, 2.1),
        (-0.52, 0.23, 14.0, 0.4),
        (0.13, -0.71, 10.0, 3.0),
        (0.83, 0.19, 8.0, 1.7),
    ];
    let (w, h) = CALIBRATION_SIZE;
    let (dx, dy) = CALIBRATION_SHIFT;
    let img = |sx: f32, sy: f32| {
        let mut data = vec![128.0f32; w * h];
        for &(fx, fy, amp, ph) in &WAVES {
            let cols: Vec<(f32, f32)> = (0..w).map(|x| (fx * (x as f32 - sx)).sin_cos()).collect();
            for (y, row) in data.chunks_exact_mut(w).enumerate() {
                let (s, c) = (fy * (y as f32 - sy) + ph).sin_cos();
                for (v, &(cs, cc)) in row.iter_mut().zip(&cols) {
                    *v += amp * (cs * c + cc * s);
                }
            }
        }
        crate::vision::GreyImage::from_vec(w, h, data).expect("calibration image size")
    };
    (img(0.0, 0.0), img(dx, dy))
}

/// Times every available kernel on the real pipeline step (the new frame's pyramid and the grid
/// flow with the default `lk.*` parameters) on [`calibration_pair`]: one untimed warm-up per
/// kernel, then [`CALIBRATION_REPS`] rounds, each running every kernel once in an order rotated
/// by the round (so drifting noise affects all kernels alike); per kernel the median thread CPU
/// time (wall time where the platform has no thread clock). A few ms in all. Each kernel is
/// requested explicitly, so this never consults `Kernel::Auto` (it runs inside its
/// initialisation).
pub fn calibrate() -> Calibration {
    use super::{FlowField, LkParams, LucasKanade};
    let t0 = std::time::Instant::now();
    let c0 = crate::stats::thread_cpu_ms();
    let kernels: Vec<Kernel> = crate::vision::simd::KERNELS
        .into_iter()
        .filter(|k| k.available())
        .collect();
    let (w, h) = CALIBRATION_SIZE;
    if kernels.len() < 2 {
        return Calibration::from_timings(
            Vec::new(),
            format!(
                "{w}x{h}: only {} available, not timed",
                Kernel::Portable.name()
            ),
            0.0,
            0.0,
        );
    }
    let (a, b) = calibration_pair();
    let cpu_clock = crate::stats::thread_cpu_ms().is_finite();
    let now = || {
        if cpu_clock {
            crate::stats::thread_cpu_ms()
        } else {
            t0.elapsed().as_secs_f64() * 1e3
        }
    };
    let mut lks: Vec<(LucasKanade, FlowField)> = kernels
        .iter()
        .map(|&k| {
            let mut lk = LucasKanade::new(LkParams::default());
            lk.set_kernel(k);
            let mut f = FlowField::default();
            // Warm-up: buffers allocated, code and data in the caches.
            lk.push(&a);
            lk.push(&b);
            lk.grid_flow(&mut f);
            (lk, f)
        })
        .collect();
    let mut samples = vec![Vec::with_capacity(CALIBRATION_REPS); kernels.len()];
    for rep in 0..CALIBRATION_REPS {
        for i in 0..kernels.len() {
            let q = (i + rep) % kernels.len();
            let (lk, f) = &mut lks[q];
            lk.push(&a);
            let c = now();
            lk.push(&b);
            lk.grid_flow(f);
            samples[q].push(now() - c);
        }
    }
    let timings = kernels
        .iter()
        .zip(samples)
        .map(|(&kernel, s)| {
            let mut v = s.clone();
            v.sort_by(f64::total_cmp);
            KernelTiming {
                kernel,
                median_ms: v[v.len() / 2],
                samples_ms: s,
            }
        })
        .collect();
    let workload = format!(
        "{w}x{h} pyramid + grid flow, default lk.*, shift ({}, {}) px, {CALIBRATION_REPS} interleaved reps, {}",
        CALIBRATION_SHIFT.0,
        CALIBRATION_SHIFT.1,
        if cpu_clock {
            "thread CPU time"
        } else {
            "wall time"
        }
    );
    Calibration::from_timings(
        timings,
        workload,
        t0.elapsed().as_secs_f64() * 1e3,
        crate::stats::thread_cpu_ms() - c0,
    )
}
