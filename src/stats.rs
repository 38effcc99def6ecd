//! Small sample statistics used across the crate and its tests, in one place.
//!
//! Two quantile rules exist on purpose, each named: [`nearest_rank`] (benchmarks, latencies:
//! a value that was measured) and [`interpolated`] (the replay's error tables: linear between
//! neighbours, as numpy's default). Both take a sorted slice and give NaN for an empty one.
//! The folds [`max_or_nan`] / [`min_or_nan`] propagate NaN, unlike `f64::max` / `f64::min`,
//! which drop it: a test asserting `worst < bound` must fail when an estimate is NaN.

/// The sample at rank `round((n − 1)·q)` of `sorted` (NaN when empty).
pub fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Linear interpolation between the samples around `(n − 1)·q` of `sorted` (NaN when empty).
pub fn interpolated(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// [`nearest_rank`] of an unsorted sample (NaN sorts last, by `total_cmp`).
pub fn percentile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    nearest_rank(&s, q)
}

pub fn median(v: &[f64]) -> f64 {
    percentile(v, 0.5)
}

/// Median and 99th percentile (nearest rank; NaN when empty).
pub fn median_p99(v: &[f64]) -> (f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (nearest_rank(&s, 0.5), nearest_rank(&s, 0.99))
}

/// The largest value, NaN if any value is NaN; `-inf` for an empty sample.
pub fn max_or_nan(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(f64::NEG_INFINITY, |a, x| {
        if a.is_nan() || x.is_nan() {
            f64::NAN
        } else {
            a.max(x)
        }
    })
}

/// The smallest value, NaN if any value is NaN; `+inf` for an empty sample.
pub fn min_or_nan(v: impl IntoIterator<Item = f64>) -> f64 {
    v.into_iter().fold(f64::INFINITY, |a, x| {
        if a.is_nan() || x.is_nan() {
            f64::NAN
        } else {
            a.min(x)
        }
    })
}

/// CPU time of the calling thread in ms (`CLOCK_THREAD_CPUTIME_ID`): unlike wall time it does
/// not count the time the thread waits for a core on a busy machine.
#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
#[allow(unsafe_code)] // one libc call; the only unsafe outside the SIMD kernels
pub fn thread_cpu_ms() -> f64 {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut t = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec of the platform's layout (64-bit Linux).
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut t) };
    if rc == 0 {
        t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
    } else {
        f64::NAN
    }
}

/// CPU time of the calling thread in ms (not available here: NaN).
#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
pub fn thread_cpu_ms() -> f64 {
    f64::NAN
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_rules() {
        let s = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(nearest_rank(&s, 0.5), 3.0); // round(1.5) = 2
        assert_eq!(interpolated(&s, 0.5), 2.5);
        assert!(nearest_rank(&[], 0.5).is_nan() && interpolated(&[], 0.5).is_nan());
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        let (m, p) = median_p99(&(0..100).map(f64::from).collect::<Vec<_>>());
        assert_eq!((m, p), (50.0, 98.0));
        assert!(median_p99(&[]).0.is_nan());
    }

    #[test]
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // the point: `!(NaN < bound)`
    fn folds_propagate_nan() {
        assert_eq!(max_or_nan([1.0, 3.0, 2.0]), 3.0);
        assert!(max_or_nan([1.0, f64::NAN, 2.0]).is_nan());
        assert!(
            !(max_or_nan([0.001, f64::NAN]) < 0.1),
            "a NaN must fail a bound"
        );
        assert_eq!(min_or_nan([1.0, -3.0]), -3.0);
        assert!(min_or_nan([f64::NAN]).is_nan());
        assert_eq!(max_or_nan([]), f64::NEG_INFINITY);
        // std's fold drops the NaN: what this module exists to avoid.
        assert_eq!([1.0, f64::NAN].iter().cloned().fold(0.0, f64::max), 1.0);
    }
}
