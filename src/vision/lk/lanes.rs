//! The vector lanes the grid solver iterates points in: the [`Vf`] / [`Lane8`] interface and
//! its implementations, portable ([`P8`], plain arrays the compiler vectorises), AVX2 and
//! AVX-512 (`vx`, x86-64) and NEON (`vn`, AArch64). Every method is `unsafe`: the caller
//! must run on a CPU with the vector's features (they are only called inside
//! `#[target_feature]` functions chosen by the measured dispatch of [`crate::vision::simd`]).

#![allow(unsafe_code)]

/// A vector of `L` f32 lanes. All methods are `unsafe`: the caller must run on a CPU with the
/// vector's features (they are only used inside `#[target_feature]` functions, where they
/// inline), and `ld` must read inside one allocation.
pub(super) trait Vf: Copy {
    const L: usize;
    /// The 8-lane vector that iterates a batch of points, one point per lane (see [`Batch`]).
    type B: Lane8;
    unsafe fn zero() -> Self;
    unsafe fn splat(x: f32) -> Self;
    unsafe fn ld(p: *const f32) -> Self;
    /// Stores the `L` lanes at `p` (unaligned).
    unsafe fn stu(self, p: *mut f32);
    unsafe fn add(a: Self, b: Self) -> Self;
    unsafe fn sub(a: Self, b: Self) -> Self;
    unsafe fn mul(a: Self, b: Self) -> Self;
    /// `a·b + c`, fused.
    unsafe fn fma(a: Self, b: Self, c: Self) -> Self;
    unsafe fn abs(a: Self) -> Self;
    unsafe fn hsum(a: Self) -> f32;
    /// The lane sums of eight vectors.
    #[inline(always)]
    unsafe fn hsum8(v: [Self; 8]) -> [f32; 8] {
        unsafe { v.map(|x| Self::hsum(x)) }
    }
}

/// An 8-lane vector with the comparisons and selections of [`Batch::iterate`]. Masks are
/// bit sets, bit `q` for lane `q`; comparisons are ordered (false where a lane is NaN).
pub(super) trait Lane8: Vf {
    unsafe fn st(self, out: &mut [f32; 8]);
    unsafe fn floor(a: Self) -> Self;
    unsafe fn le_bits(a: Self, b: Self) -> u8;
    unsafe fn lt_bits(a: Self, b: Self) -> u8;
    unsafe fn eq_bits(a: Self, b: Self) -> u8;
    /// Lane q of `a` where bit q of `m` is set, else of `b`.
    unsafe fn select(m: u8, a: Self, b: Self) -> Self;
}

/// A portable vector of 8 lanes (plain Rust arrays; for CPUs without AVX2).
#[derive(Clone, Copy)]
pub(super) struct P8(pub(super) [f32; 8]);

impl P8 {
    #[inline(always)]
    fn map2(a: Self, b: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        P8(std::array::from_fn(|q| f(a.0[q], b.0[q])))
    }
}

impl Lane8 for P8 {
    #[inline(always)]
    unsafe fn st(self, out: &mut [f32; 8]) {
        *out = self.0;
    }
    #[inline(always)]
    unsafe fn floor(a: Self) -> Self {
        P8(a.0.map(f32::floor))
    }
    #[inline(always)]
    unsafe fn le_bits(a: Self, b: Self) -> u8 {
        (0..8).fold(0, |m, q| m | (((a.0[q] <= b.0[q]) as u8) << q))
    }
    #[inline(always)]
    unsafe fn lt_bits(a: Self, b: Self) -> u8 {
        (0..8).fold(0, |m, q| m | (((a.0[q] < b.0[q]) as u8) << q))
    }
    #[inline(always)]
    unsafe fn eq_bits(a: Self, b: Self) -> u8 {
        (0..8).fold(0, |m, q| m | (((a.0[q] == b.0[q]) as u8) << q))
    }
    #[inline(always)]
    unsafe fn select(m: u8, a: Self, b: Self) -> Self {
        P8(std::array::from_fn(|q| {
            if m >> q & 1 == 1 { a.0[q] } else { b.0[q] }
        }))
    }
}

impl Vf for P8 {
    const L: usize = 8;
    type B = P8;
    #[inline(always)]
    unsafe fn zero() -> Self {
        P8([0.0; 8])
    }
    #[inline(always)]
    unsafe fn splat(x: f32) -> Self {
        P8([x; 8])
    }
    #[inline(always)]
    unsafe fn ld(p: *const f32) -> Self {
        P8(unsafe { std::ptr::read_unaligned(p as *const [f32; 8]) })
    }
    #[inline(always)]
    unsafe fn stu(self, p: *mut f32) {
        unsafe { std::ptr::write_unaligned(p as *mut [f32; 8], self.0) }
    }
    #[inline(always)]
    unsafe fn add(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x + y)
    }
    #[inline(always)]
    unsafe fn sub(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x - y)
    }
    #[inline(always)]
    unsafe fn mul(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x * y)
    }
    #[inline(always)]
    unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
        // Unfused: a libm `fmaf` call would be far slower than the rounding is worth.
        P8(std::array::from_fn(|q| a.0[q] * b.0[q] + c.0[q]))
    }
    #[inline(always)]
    unsafe fn abs(a: Self) -> Self {
        P8(a.0.map(f32::abs))
    }
    #[inline(always)]
    unsafe fn hsum(a: Self) -> f32 {
        let mut v = a.0;
        for w in [4, 2, 1] {
            for q in 0..w {
                v[q] += v[q + w];
            }
        }
        v[0]
    }
}

/// Explicit x86-64 vectors for [`correlate`] and [`residual`]. Written out by hand with `std::arch`: the
/// compiler's auto-vectorisation of portable `[f32; 8]` loops gave 4-wide code with scalar
/// shuffles in the reductions (measured: ~3.5× the instructions of this kernel on AVX2).
#[cfg(target_arch = "x86_64")]
pub(super) mod vx {
    use super::{Lane8, Vf};
    use std::arch::x86_64::*;

    /// AVX2 + FMA, 8 lanes.
    #[derive(Clone, Copy)]
    pub(in crate::vision::lk) struct Y(__m256);

    impl Lane8 for Y {
        #[inline(always)]
        unsafe fn st(self, out: &mut [f32; 8]) {
            unsafe { _mm256_storeu_ps(out.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn floor(a: Self) -> Self {
            Y(unsafe { _mm256_floor_ps(a.0) })
        }
        #[inline(always)]
        unsafe fn le_bits(a: Self, b: Self) -> u8 {
            unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(a.0, b.0)) as u8 }
        }
        #[inline(always)]
        unsafe fn lt_bits(a: Self, b: Self) -> u8 {
            unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(a.0, b.0)) as u8 }
        }
        #[inline(always)]
        unsafe fn eq_bits(a: Self, b: Self) -> u8 {
            unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(a.0, b.0)) as u8 }
        }
        #[inline(always)]
        unsafe fn select(m: u8, a: Self, b: Self) -> Self {
            unsafe {
                let bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
                let sel = _mm256_and_si256(_mm256_set1_epi32(m as i32), bits);
                let mask = _mm256_castsi256_ps(_mm256_cmpeq_epi32(sel, bits));
                Y(_mm256_blendv_ps(b.0, a.0, mask))
            }
        }
    }

    impl Vf for Y {
        const L: usize = 8;
        type B = Y;
        #[inline(always)]
        unsafe fn zero() -> Self {
            Y(unsafe { _mm256_setzero_ps() })
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            Y(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn ld(p: *const f32) -> Self {
            Y(unsafe { _mm256_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn stu(self, p: *mut f32) {
            unsafe { _mm256_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Y(unsafe { _mm256_add_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn sub(a: Self, b: Self) -> Self {
            Y(unsafe { _mm256_sub_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn mul(a: Self, b: Self) -> Self {
            Y(unsafe { _mm256_mul_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            Y(unsafe { _mm256_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        unsafe fn abs(a: Self) -> Self {
            Y(unsafe { _mm256_andnot_ps(_mm256_set1_ps(-0.0), a.0) })
        }
        #[inline(always)]
        unsafe fn hsum(a: Self) -> f32 {
            unsafe {
                let s = _mm_add_ps(_mm256_castps256_ps128(a.0), _mm256_extractf128_ps(a.0, 1));
                let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)))
            }
        }
        #[inline(always)]
        unsafe fn hsum8(v: [Self; 8]) -> [f32; 8] {
            unsafe {
                sums8([
                    v[0].0, v[1].0, v[2].0, v[3].0, v[4].0, v[5].0, v[6].0, v[7].0,
                ])
            }
        }
    }

    /// The lane sums of eight 8-lane vectors by a horizontal-add tree: after two rounds of
    /// `hadd` each 128-bit half holds four partial sums; adding the halves gives all eight.
    #[inline(always)]
    unsafe fn sums8(v: [__m256; 8]) -> [f32; 8] {
        unsafe {
            let q0 = _mm256_hadd_ps(_mm256_hadd_ps(v[0], v[1]), _mm256_hadd_ps(v[2], v[3]));
            let q1 = _mm256_hadd_ps(_mm256_hadd_ps(v[4], v[5]), _mm256_hadd_ps(v[6], v[7]));
            let r = _mm256_add_ps(
                _mm256_permute2f128_ps(q0, q1, 0x20),
                _mm256_permute2f128_ps(q0, q1, 0x31),
            );
            let mut out = [0.0f32; 8];
            _mm256_storeu_ps(out.as_mut_ptr(), r);
            out
        }
    }

    /// AVX-512F, 16 lanes.
    #[derive(Clone, Copy)]
    pub(in crate::vision::lk) struct Z(__m512);

    impl Vf for Z {
        const L: usize = 16;
        // AVX-512F CPUs have AVX2 (and the solver enables it): batches run 8 lanes wide.
        type B = Y;
        #[inline(always)]
        unsafe fn zero() -> Self {
            Z(unsafe { _mm512_setzero_ps() })
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            Z(unsafe { _mm512_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn ld(p: *const f32) -> Self {
            Z(unsafe { _mm512_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn stu(self, p: *mut f32) {
            unsafe { _mm512_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Z(unsafe { _mm512_add_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn sub(a: Self, b: Self) -> Self {
            Z(unsafe { _mm512_sub_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn mul(a: Self, b: Self) -> Self {
            Z(unsafe { _mm512_mul_ps(a.0, b.0) })
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            Z(unsafe { _mm512_fmadd_ps(a.0, b.0, c.0) })
        }
        #[inline(always)]
        unsafe fn abs(a: Self) -> Self {
            Z(unsafe { _mm512_abs_ps(a.0) })
        }
        #[inline(always)]
        unsafe fn hsum(a: Self) -> f32 {
            unsafe {
                let h = _mm256_add_ps(
                    _mm512_castps512_ps256(a.0),
                    _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a.0), 1)),
                );
                let s = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
                let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
                _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)))
            }
        }
        #[inline(always)]
        unsafe fn hsum8(v: [Self; 8]) -> [f32; 8] {
            // No closure and no `array::map` here: a closure is compiled without the
            // caller's target features, and when LLVM chose not to inline it (as in some
            // builds) every intrinsic in it became an out-of-line call passing __m512 through
            // memory, which made this kernel ~2x slower than AVX2 (flow 8.9 vs 4.1 ms at
            // 640x480; the symbols `core_arch::x86::avx512f::_mm512_castps_pd` etc. in the
            // binary give it away).
            unsafe {
                sums8([
                    half(v[0].0),
                    half(v[1].0),
                    half(v[2].0),
                    half(v[3].0),
                    half(v[4].0),
                    half(v[5].0),
                    half(v[6].0),
                    half(v[7].0),
                ])
            }
        }
    }

    /// The sum of the two 256-bit halves of `a`.
    #[inline(always)]
    unsafe fn half(a: __m512) -> __m256 {
        unsafe {
            _mm256_add_ps(
                _mm512_castps512_ps256(a),
                _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a), 1)),
            )
        }
    }
}

/// Explicit AArch64 NEON vectors for [`correlate`], [`residual`] and the lanes of [`Batch`],
/// in the style of [`vx`]: 8 lanes as two 128-bit registers (lanes 0–3 and 4–7), so that the
/// window rows, the batches and the masks are laid out exactly as for AVX2. NEON is part of the
/// AArch64 baseline, so these need no `#[target_feature]` of their own.
///
/// `FUSED` chooses what `fma` is: the kernel ([`Kernel::Neon`]) uses the fused `vfmaq_f32`
/// (FMLA), as the AVX2 kernel does, and so differs from the portable kernel in rounding only;
/// with `FUSED = false` it is an unfused multiply and add, and then every operation (the lane
/// sums included, which follow the portable tree) gives the portable vector's bits, which the
/// tests use to check the NEON lanes, masks and sums bit for bit.
#[cfg(target_arch = "aarch64")]
pub(super) mod vn {
    use super::{Lane8, Vf};
    use std::arch::aarch64::*;

    /// NEON, 8 lanes in two registers.
    #[derive(Clone, Copy)]
    pub(in crate::vision::lk) struct N<const FUSED: bool>(float32x4_t, float32x4_t);

    /// The lanes' bits of two comparison masks (all ones / zero per lane): bit q for lane q.
    #[inline(always)]
    unsafe fn bits(lo: uint32x4_t, hi: uint32x4_t) -> u8 {
        unsafe {
            let w = vld1q_u32([1u32, 2, 4, 8].as_ptr());
            (vaddvq_u32(vandq_u32(lo, w)) | (vaddvq_u32(vandq_u32(hi, w)) << 4)) as u8
        }
    }

    /// `[a0 + a2, a1 + a3, b0 + b2, b1 + b3]`: the first two rounds of the portable lane-sum
    /// tree of two 4-lane vectors.
    #[inline(always)]
    unsafe fn pair(a: float32x4_t, b: float32x4_t) -> float32x4_t {
        unsafe {
            vaddq_f32(
                vcombine_f32(vget_low_f32(a), vget_low_f32(b)),
                vcombine_f32(vget_high_f32(a), vget_high_f32(b)),
            )
        }
    }

    /// The sum of the two halves of `a` (lanes q and q + 4).
    #[inline(always)]
    unsafe fn halves<const FUSED: bool>(a: N<FUSED>) -> float32x4_t {
        unsafe { vaddq_f32(a.0, a.1) }
    }

    impl<const FUSED: bool> Lane8 for N<FUSED> {
        #[inline(always)]
        unsafe fn st(self, out: &mut [f32; 8]) {
            unsafe { self.stu(out.as_mut_ptr()) }
        }
        #[inline(always)]
        unsafe fn floor(a: Self) -> Self {
            // FRINTM: round towards −∞ (`f32::floor`, signed zeros and NaN included).
            unsafe { N(vrndmq_f32(a.0), vrndmq_f32(a.1)) }
        }
        #[inline(always)]
        unsafe fn le_bits(a: Self, b: Self) -> u8 {
            // FCMGE and its kin are ordered: false where a lane is NaN.
            unsafe { bits(vcleq_f32(a.0, b.0), vcleq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn lt_bits(a: Self, b: Self) -> u8 {
            unsafe { bits(vcltq_f32(a.0, b.0), vcltq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn eq_bits(a: Self, b: Self) -> u8 {
            unsafe { bits(vceqq_f32(a.0, b.0), vceqq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn select(m: u8, a: Self, b: Self) -> Self {
            unsafe {
                let w = vld1q_u32([1u32, 2, 4, 8].as_ptr());
                let lo = vtstq_u32(vdupq_n_u32((m & 15) as u32), w);
                let hi = vtstq_u32(vdupq_n_u32((m >> 4) as u32), w);
                N(vbslq_f32(lo, a.0, b.0), vbslq_f32(hi, a.1, b.1))
            }
        }
    }

    impl<const FUSED: bool> Vf for N<FUSED> {
        const L: usize = 8;
        type B = Self;
        #[inline(always)]
        unsafe fn zero() -> Self {
            unsafe { N(vdupq_n_f32(0.0), vdupq_n_f32(0.0)) }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            unsafe { N(vdupq_n_f32(x), vdupq_n_f32(x)) }
        }
        #[inline(always)]
        unsafe fn ld(p: *const f32) -> Self {
            unsafe { N(vld1q_f32(p), vld1q_f32(p.add(4))) }
        }
        #[inline(always)]
        unsafe fn stu(self, p: *mut f32) {
            unsafe {
                vst1q_f32(p, self.0);
                vst1q_f32(p.add(4), self.1);
            }
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            unsafe { N(vaddq_f32(a.0, b.0), vaddq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn sub(a: Self, b: Self) -> Self {
            unsafe { N(vsubq_f32(a.0, b.0), vsubq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn mul(a: Self, b: Self) -> Self {
            unsafe { N(vmulq_f32(a.0, b.0), vmulq_f32(a.1, b.1)) }
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            unsafe {
                if FUSED {
                    // vfmaq_f32(c, a, b) = c + a·b, one rounding.
                    N(vfmaq_f32(c.0, a.0, b.0), vfmaq_f32(c.1, a.1, b.1))
                } else {
                    Self::add(Self::mul(a, b), c)
                }
            }
        }
        #[inline(always)]
        unsafe fn abs(a: Self) -> Self {
            unsafe { N(vabsq_f32(a.0), vabsq_f32(a.1)) }
        }
        #[inline(always)]
        unsafe fn hsum(a: Self) -> f32 {
            // The portable tree: lanes q + 4, then q + 2, then q + 1.
            unsafe {
                let s = vaddq_f32(a.0, a.1);
                let t = vadd_f32(vget_low_f32(s), vget_high_f32(s));
                vpadds_f32(t)
            }
        }
        #[inline(always)]
        unsafe fn hsum8(v: [Self; 8]) -> [f32; 8] {
            // The portable tree for all eight at once: the halves (q + 4), then `pair`
            // (q + 2), then a pairwise add (q + 1). Named functions, no closure (see
            // `vx::Z::hsum8`).
            unsafe {
                let h = [v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]];
                let [h0, h1, h2, h3, h4, h5, h6, h7] = [
                    halves(h[0]),
                    halves(h[1]),
                    halves(h[2]),
                    halves(h[3]),
                    halves(h[4]),
                    halves(h[5]),
                    halves(h[6]),
                    halves(h[7]),
                ];
                let lo = vpaddq_f32(pair(h0, h1), pair(h2, h3));
                let hi = vpaddq_f32(pair(h4, h5), pair(h6, h7));
                let mut out = [0.0f32; 8];
                vst1q_f32(out.as_mut_ptr(), lo);
                vst1q_f32(out.as_mut_ptr().add(4), hi);
                out
            }
        }
    }
}
