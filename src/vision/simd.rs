//! The one SIMD dispatch of the vision code: which instruction-set tier the image decoder
//! ([`super::decode`]), the pyramid ([`super::pyramid`]) and the LK grid solver
//! ([`super::lk::grid`]) run.
//!
//! A tier is requested as a [`Kernel`]: `Portable`, `Avx2`, `Avx512` (x86-64), `Neon`
//! (AArch64) or `Auto`. An explicit request the CPU lacks falls back to the next narrower tier
//! of its architecture (`Avx512` → `Avx2` → `Portable`, `Neon` → `Portable`; a kernel of the
//! other architecture is never available), so no choice can fault. `Auto` means, in this order:
//!
//! 1. the process-wide choice of [`set_forced`] (`flow_docking bench --kernel`), if any;
//! 2. else the tier **measured** fastest on this CPU: once per process, lazily (on first use,
//!    thread-safe), every available kernel runs the real grid solver on a small synthetic
//!    textured pair with a known sub-pixel shift (see [`super::lk::calibrate`]), a few
//!    interleaved repetitions, and the lowest median thread CPU time wins (a kernel within
//!    [`TIE_MARGIN`] (25 %) of it counts as tied; ties go to the narrower kernel). The widest kernel is
//!    not assumed to be the fastest: on a 2-vCPU AMD EPYC (Zen 4) VM the AVX-512 kernel took
//!    twice the AVX2 one's time in builds where LLVM left a closure of its lane sums out of
//!    line (since fixed), and with 512-bit operations split in two it is no faster there
//!    anyway.
//!
//! The decoder and the pyramid have AVX2 paths but no AVX-512 ones: they run AVX2 for the
//! `Avx2` and `Avx512` tiers ([`use_avx2`]), their NEON paths for `Neon` ([`use_neon`]) and the
//! portable code for `Portable`. Every path of each of the three gives the same bits as its
//! portable one (the kernels of the grid solver differ only in rounding, their fused
//! multiply-adds; see the kernel-equality tests).

#![allow(unsafe_code)] // SIMD kernels (see `vision::simd`)

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU8, Ordering};

/// An instruction-set tier (the point kernel of the grid solver, and the paths of the decoder
/// and the pyramid); see the module docs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// The process-wide choice: forced by [`set_forced`], else measured (module docs).
    #[default]
    Auto,
    /// Portable Rust, 8 lanes (no target features).
    Portable,
    /// AVX2 + FMA, 8 lanes, hand-written.
    Avx2,
    /// AVX-512F, 16 lanes, hand-written (the decoder and the pyramid run AVX2).
    Avx512,
    /// AArch64 NEON (Advanced SIMD) with fused multiply-add, 8 lanes as two 128-bit
    /// registers, hand-written.
    Neon,
}

/// The concrete kernels: portable, the x86-64 ones narrowest first, the AArch64 one. The
/// order (`as u8`) breaks calibration ties: portable first.
pub const KERNELS: [Kernel; 4] = [Kernel::Portable, Kernel::Avx2, Kernel::Avx512, Kernel::Neon];

impl Kernel {
    pub fn parse(s: &str) -> Option<Kernel> {
        Some(match s {
            "auto" => Kernel::Auto,
            "portable" => Kernel::Portable,
            "avx2" => Kernel::Avx2,
            "avx512" => Kernel::Avx512,
            "neon" => Kernel::Neon,
            _ => return None,
        })
    }

    /// The value of the `lk.kernel` parameter (an unknown name, which validation rejects,
    /// means `Auto`).
    pub fn from_param(s: &str) -> Kernel {
        Kernel::parse(s).unwrap_or_default()
    }

    pub fn name(self) -> &'static str {
        match self {
            Kernel::Auto => "auto",
            Kernel::Portable => "portable",
            Kernel::Avx2 => "avx2",
            Kernel::Avx512 => "avx512",
            Kernel::Neon => "neon",
        }
    }

    /// Whether this CPU can run the kernel (`Auto` and `Portable` always).
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma");
            match self {
                Kernel::Auto | Kernel::Portable => true,
                Kernel::Avx2 => avx2,
                Kernel::Avx512 => avx2 && std::arch::is_x86_feature_detected!("avx512f"),
                Kernel::Neon => false,
            }
        }
        #[cfg(target_arch = "aarch64")]
        {
            match self {
                Kernel::Auto | Kernel::Portable => true,
                Kernel::Avx2 | Kernel::Avx512 => false,
                // Part of the AArch64 baseline (every aarch64 Linux CPU has it), detected all
                // the same.
                Kernel::Neon => std::arch::is_aarch64_feature_detected!("neon"),
            }
        }
        #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
        matches!(self, Kernel::Auto | Kernel::Portable)
    }

    /// The kernel that will actually run on this CPU (never `Auto`): an explicit request, or
    /// the next narrower available one; `Auto` as in the module docs (the first call of `Auto`
    /// without a forced choice runs the calibration).
    pub fn resolve(self) -> Kernel {
        match self {
            Kernel::Auto => match forced() {
                Kernel::Auto => calibration().chosen,
                k => k.fallback(),
            },
            k => k.fallback(),
        }
    }

    /// The widest available kernel of `self`'s architecture not wider than `self` (`Auto`:
    /// the widest available), else `Portable`.
    fn fallback(self) -> Kernel {
        use Kernel::*;
        let narrowing: &[Kernel] = match self {
            Auto => &[Avx512, Avx2, Neon],
            Avx512 => &[Avx512, Avx2],
            Avx2 => &[Avx2],
            Neon => &[Neon],
            Portable => &[],
        };
        narrowing
            .iter()
            .copied()
            .find(|k| k.available())
            .unwrap_or(Portable)
    }
}

/// Whether the decoder and the pyramid take their AVX2 paths for the request `k` (they have
/// no AVX-512 paths: the `Avx512` tier runs AVX2 there).
pub fn use_avx2(k: Kernel) -> bool {
    matches!(k.resolve(), Kernel::Avx2 | Kernel::Avx512)
}

/// Whether the decoder and the pyramid take their NEON paths for the request `k`.
pub fn use_neon(k: Kernel) -> bool {
    k.resolve() == Kernel::Neon
}

/// The process-wide tier (`Kernel::Auto` resolved).
pub fn tier() -> Kernel {
    Kernel::Auto.resolve()
}

/// Process-wide meaning of `Kernel::Auto` forced by [`set_forced`] (0: none).
static FORCED: AtomicU8 = AtomicU8::new(0);

/// Makes `Kernel::Auto` mean `k` in this process, for the decoder, the pyramid and the grid
/// solver alike (`flow_docking bench --kernel`); `Kernel::Auto` restores the measured choice.
pub fn set_forced(k: Kernel) {
    FORCED.store(k as u8, Ordering::Relaxed);
}

/// The kernel forced by [`set_forced`] (`Auto`: none).
pub fn forced() -> Kernel {
    match FORCED.load(Ordering::Relaxed) {
        1 => Kernel::Portable,
        2 => Kernel::Avx2,
        3 => Kernel::Avx512,
        4 => Kernel::Neon,
        _ => Kernel::Auto,
    }
}

/// One kernel's calibration times.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KernelTiming {
    pub kernel: Kernel,
    /// Median over the repetitions, ms.
    pub median_ms: f64,
    /// Every repetition, ms, in order.
    pub samples_ms: Vec<f64>,
}

/// The result of the start-up measurement behind `Kernel::Auto`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Calibration {
    /// The kernel with the lowest median (the only available one when there is one).
    pub chosen: Kernel,
    /// Every available kernel, narrowest first (empty when only one is available).
    pub timings: Vec<KernelTiming>,
    /// What was timed: image size, repetitions, clock.
    pub workload: String,
    /// Wall time of the whole calibration, ms.
    pub total_ms: f64,
    /// Thread CPU time of the whole calibration (pair rendering and warm-ups included), ms.
    pub total_cpu_ms: f64,
}

/// A kernel within this fraction of the fastest median counts as tied with it, and of tied
/// kernels the narrowest is chosen: two kernels equally fast within the noise (AVX2 and
/// AVX-512 on Zen 4, which splits 512-bit operations in two) then give the same choice in
/// every process, and the narrower one risks no AVX-512 clock reduction (older Intel CPUs).
/// The kernels' flows agree to the last bits on the test pairs but not always in a closed
/// loop (the sub-pixel iterations' exits can differ), so a choice that flips between processes
/// makes `simulate --seed` irreproducible: with 5 % it flipped in 6 of 20 processes on that
/// VM (calibration medians 0.14 vs 0.15 ms, noise larger than the margin), hence 25 %, well
/// inside what a genuinely wider kernel gains where it pays (1.3-2x).
pub const TIE_MARGIN: f64 = 0.25;

impl Calibration {
    /// Picks the narrowest kernel whose median is within [`TIE_MARGIN`] of the lowest.
    pub fn from_timings(
        timings: Vec<KernelTiming>,
        workload: String,
        total_ms: f64,
        total_cpu_ms: f64,
    ) -> Self {
        let best = timings
            .iter()
            .map(|t| t.median_ms)
            .filter(|m| m.is_finite())
            .fold(f64::INFINITY, f64::min);
        let chosen = timings
            .iter()
            .filter(|t| t.median_ms <= best * (1.0 + TIE_MARGIN))
            .min_by_key(|t| t.kernel as u8)
            .map_or(Kernel::Portable, |t| t.kernel);
        Self {
            chosen,
            timings,
            workload,
            total_ms,
            total_cpu_ms,
        }
    }

    /// `avx2 0.412 ms, avx512 0.981 ms, portable 1.020 ms`-style summary, narrowest first.
    pub fn summary(&self) -> String {
        self.timings
            .iter()
            .map(|t| format!("{} {:.3} ms", t.kernel.name(), t.median_ms))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

static CALIBRATION: OnceLock<Calibration> = OnceLock::new();

/// The measured choice of `Kernel::Auto` (measured on the first call, then cached; logged at
/// info level once).
pub fn calibration() -> &'static Calibration {
    CALIBRATION.get_or_init(|| {
        let c = super::lk::grid::calibrate();
        log::info!(
            "LK kernel: {} (measured; medians {}, ties within {:.0} % to the narrower; {}; calibration took {:.1} ms, {:.1} ms CPU)",
            c.chosen.name(),
            c.summary(),
            100.0 * TIE_MARGIN,
            c.workload,
            c.total_ms,
            c.total_cpu_ms
        );
        c
    })
}

/// The calibration if it has run (no measurement is started).
pub fn calibration_if_done() -> Option<&'static Calibration> {
    CALIBRATION.get()
}

/// Which kernel runs for a request, and why (for /diagnostics and the bench report).
#[derive(Clone, Debug, serde::Serialize)]
pub struct KernelReport {
    /// The request (`lk.kernel`, or `Auto`).
    pub requested: Kernel,
    /// What runs (`None`: `Auto`, not yet calibrated).
    pub kernel: Option<Kernel>,
    /// `requested` (an explicit request), `forced` (`Auto` forced process-wide), `calibrated`,
    /// or `pending` (`Auto`, calibration not run yet).
    pub source: &'static str,
    /// The calibration, if it has run.
    pub calibration: Option<Calibration>,
}

/// The kernel report for `requested` without starting the calibration (a pending `Auto`
/// says so; the first frame runs it).
pub fn kernel_report(requested: Kernel) -> KernelReport {
    let cal = calibration_if_done();
    let (kernel, source) = match (requested, forced()) {
        (Kernel::Auto, Kernel::Auto) => (cal.map(|c| c.chosen), "calibrated"),
        (Kernel::Auto, f) => (Some(f.fallback()), "forced"),
        (k, _) => (Some(k.fallback()), "requested"),
    };
    KernelReport {
        requested,
        kernel,
        source: if kernel.is_none() { "pending" } else { source },
        calibration: cal.cloned(),
    }
}

impl std::fmt::Display for KernelReport {
    /// `avx2 (calibrated: avx2 0.41 ms, avx512 0.98 ms, portable 1.02 ms)`,
    /// `portable (requested portable)`, …
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kernel {
            None => write!(f, "auto (not yet calibrated)")?,
            Some(k) if self.source == "calibrated" => write!(f, "{} (calibrated", k.name())?,
            Some(k) => write!(f, "{} ({} {}", k.name(), self.source, self.requested.name())?,
        }
        if self.kernel.is_some() {
            match &self.calibration {
                Some(c) if !c.timings.is_empty() => write!(f, ": {})", c.summary())?,
                _ => write!(f, ")")?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_resolves_to_an_available_kernel_and_is_stable() {
        let a = calibration();
        assert!(a.chosen != Kernel::Auto && a.chosen.available(), "{a:?}");
        let b = calibration();
        assert!(std::ptr::eq(a, b));
        assert_eq!(a.chosen, b.chosen);
        // Every available kernel was timed (when there is a choice at all).
        let avail: Vec<Kernel> = KERNELS.into_iter().filter(|k| k.available()).collect();
        if avail.len() > 1 {
            let timed: Vec<Kernel> = a.timings.iter().map(|t| t.kernel).collect();
            assert_eq!(timed, avail);
            assert!(
                a.timings
                    .iter()
                    .all(|t| t.median_ms > 0.0 && t.median_ms.is_finite())
            );
            let best = a
                .timings
                .iter()
                .map(|t| t.median_ms)
                .fold(f64::INFINITY, f64::min);
            let chosen = a.timings.iter().find(|t| t.kernel == a.chosen).unwrap();
            assert!(chosen.median_ms <= best * (1.0 + TIE_MARGIN));
        }
        // Explicit requests never need it and never fault.
        for k in KERNELS {
            assert!(k.resolve().available());
            assert!(k.resolve() as u8 <= k as u8);
        }
        eprintln!("calibration: {} ({})", a.chosen.name(), a.summary());
    }

    #[test]
    fn portable_means_no_avx2_in_decoder_and_pyramid() {
        assert_eq!(Kernel::Portable.resolve(), Kernel::Portable);
        assert!(!use_avx2(Kernel::Portable));
        assert!(!use_neon(Kernel::Portable));
        for k in [Kernel::Avx2, Kernel::Avx512, Kernel::Neon] {
            if k.available() {
                assert_eq!(use_avx2(k), k != Kernel::Neon);
                assert_eq!(use_neon(k), k == Kernel::Neon);
                assert_eq!(k.resolve(), k);
            } else {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
                // A kernel the CPU lacks falls back within its architecture, never across.
                assert!(!use_neon(k) || k == Kernel::Neon);
                if k == Kernel::Neon {
                    assert_eq!(k.resolve(), Kernel::Portable);
                }
            }
        }
    }

    #[test]
    fn names_round_trip_and_other_architectures_fall_back() {
        for k in [Kernel::Auto].into_iter().chain(KERNELS) {
            assert_eq!(Kernel::parse(k.name()), Some(k));
        }
        assert_eq!(Kernel::from_param("sse9"), Kernel::Auto);
        let x86 = Kernel::Avx2.available();
        let arm = Kernel::Neon.available();
        // No CPU has both kernel families.
        assert!(!(x86 && arm));
        if arm {
            assert_eq!(Kernel::Avx512.resolve(), Kernel::Portable);
            assert_eq!(Kernel::Avx2.resolve(), Kernel::Portable);
            assert!(!use_avx2(Kernel::Avx512));
        }
        if x86 {
            assert_eq!(Kernel::Neon.resolve(), Kernel::Portable);
        }
    }

    #[test]
    fn the_fastest_wins_and_ties_go_to_the_narrower() {
        let t = |kernel, median_ms| KernelTiming {
            kernel,
            median_ms,
            samples_ms: vec![median_ms],
        };
        let pick =
            |v: Vec<KernelTiming>| Calibration::from_timings(v, String::new(), 0.0, 0.0).chosen;
        use Kernel::*;
        // This VM before the hsum8 fix: AVX-512 twice the AVX2 time.
        assert_eq!(
            pick(vec![t(Portable, 0.40), t(Avx2, 0.16), t(Avx512, 0.33)]),
            Avx2
        );
        assert_eq!(
            pick(vec![t(Portable, 0.40), t(Avx2, 0.16), t(Avx512, 0.12)]),
            Avx512
        );
        // Within 25 %: the narrower.
        assert_eq!(
            pick(vec![t(Portable, 0.40), t(Avx2, 0.168), t(Avx512, 0.162)]),
            Avx2
        );
        assert_eq!(
            pick(vec![t(Portable, 0.10), t(Avx2, 0.16), t(Avx512, 0.33)]),
            Portable
        );
        assert_eq!(
            pick(vec![t(Portable, 0.45), t(Avx2, f64::NAN), t(Avx512, 0.33)]),
            Avx512
        );
        assert_eq!(pick(vec![]), Portable);
        // AArch64: NEON against portable, the same rule.
        assert_eq!(pick(vec![t(Portable, 0.90), t(Neon, 0.50)]), Neon);
        assert_eq!(pick(vec![t(Portable, 0.60), t(Neon, 0.50)]), Portable);
    }

    #[test]
    fn report_text() {
        let r = kernel_report(Kernel::Portable);
        assert_eq!(r.kernel, Some(Kernel::Portable));
        assert!(
            r.to_string().starts_with("portable (requested portable"),
            "{r}"
        );
    }
}
