//! Gaussian image pyramid with reflect-padded borders and Scharr gradients.
//!
//! Level 0 is the input image (stored minus [`LEVEL_OFFSET`]); level L+1 is level L blurred by the separable binomial kernel
//! `[1 4 6 4 1]/16` (a Gaussian with σ ≈ 1, which suppresses the frequencies that 2× decimation
//! would alias — a 2×2 mean does not) and sampled at every second pixel:
//! `I_{L+1}(i, j) = Σ_{a,b} k_a k_b I_L(2i + a, 2j + b)`, `a, b ∈ −2..=2`, size `⌈w/2⌉ × ⌈h/2⌉`.
//! Hence a point `x_L` of level L lies at `x_{L+1} = x_L / 2` (pixel centres at integers).
//!
//! Every level is stored with a border of `border` pixels on each side, filled by reflection
//! about the edge pixel (`reflect-101`: `I(−k) = I(k)`, `I(w−1+k) = I(w−1−k)`), so windows of
//! points near the image edge can be read without bounds checks at every level.
//!
//! Gradients are the normalised Scharr operator,
//! `∂I/∂x ≈ [3·(I(x+1,y−1) − I(x−1,y−1)) + 10·(I(x+1,y) − I(x−1,y)) + 3·(I(x+1,y+1) − I(x−1,y+1))]/32`
//! (central difference smoothed across by `[3 10 3]/16`), in grey levels per pixel; likewise for y.
//! They are computed inside the image only and are **zero in the border**: a window that
//! reaches beyond the image edge is thereby clipped to the image in the LK sums (reflected
//! pixels would move the wrong way — mirrored — and bias the flow of points near the edge),
//! while the reflected image itself still serves the blur and the bilinear reads of the
//! current frame.
//!
//! All buffers are reused: rebuilding a pyramid of the same size does not allocate.

#![allow(unsafe_code)] // SIMD kernels (see `vision::simd`)

use super::image::GreyImage;
use super::simd::Kernel;

/// Reflect-101 index into `0..n` (`n ≥ 1`), valid for any `i`.
#[inline]
pub fn reflect101(i: isize, n: isize) -> isize {
    if n <= 1 {
        return 0;
    }
    let period = 2 * (n - 1);
    let m = i.rem_euclid(period);
    if m >= n { period - m } else { m }
}

/// A row-major image stored with a border of `border` pixels on each side. Coordinates are those
/// of the unpadded image: `(0, 0)` is its top-left pixel, `(-border, -border)` the buffer's.
#[derive(Clone, Debug, Default)]
pub struct PaddedImage {
    pub width: usize,
    pub height: usize,
    pub border: usize,
    /// Row length of the buffer: `width + 2·border`.
    pub stride: usize,
    pub data: Vec<f32>,
}

impl PaddedImage {
    /// Sets the geometry, reusing the allocation when large enough. Contents are unspecified.
    /// Returns true when the geometry changed.
    pub fn resize(&mut self, width: usize, height: usize, border: usize) -> bool {
        let changed = (self.width, self.height, self.border) != (width, height, border)
            || self.data.len() != (width + 2 * border) * (height + 2 * border);
        self.width = width;
        self.height = height;
        self.border = border;
        self.stride = width + 2 * border;
        self.data.resize(self.stride * (height + 2 * border), 0.0);
        changed
    }

    /// Buffer index of image pixel `(x, y)`; valid for `−border ≤ x < width + border`.
    #[inline]
    pub fn index(&self, x: isize, y: isize) -> usize {
        ((y + self.border as isize) as usize) * self.stride + (x + self.border as isize) as usize
    }

    #[inline]
    pub fn get(&self, x: isize, y: isize) -> f32 {
        self.data[self.index(x, y)]
    }

    /// The padded row `y` (`−border ≤ y < height + border`), starting at `x = −border`.
    #[inline]
    pub fn padded_row(&self, y: isize) -> &[f32] {
        let s = self.index(-(self.border as isize), y);
        &self.data[s..s + self.stride]
    }

    /// Copies `img − offset` into the interior and fills the border by reflection. (Inlined,
    /// like [`Self::fill_border`], into the pyramid's AVX2 build, where its loops vectorise
    /// 8 wide.)
    #[inline(always)]
    pub fn copy_from(&mut self, img: &GreyImage, border: usize, offset: f32) {
        self.resize(img.width, img.height, border);
        for y in 0..img.height {
            let s = self.index(0, y as isize);
            for (d, &v) in self.data[s..s + img.width].iter_mut().zip(img.row(y)) {
                *d = v - offset;
            }
        }
        self.fill_border();
    }

    /// Fills the border from the interior by reflect-101.
    #[inline(always)]
    pub fn fill_border(&mut self) {
        let (w, h, b) = (
            self.width as isize,
            self.height as isize,
            self.border as isize,
        );
        if w == 0 || h == 0 {
            self.data.fill(0.0);
            return;
        }
        for y in 0..h {
            let row = self.index(-b, y);
            if b < w {
                // Reflect-101 without index arithmetic: I(−k) = I(k), I(w−1+k) = I(w−1−k).
                // As two reversed copies (which vectorise): the left border is
                // d[bu + 1 ..= 2bu] reversed, the right one d[wu − 1 .. bu + wu − 1] reversed.
                let (bu, wu) = (b as usize, w as usize);
                let d = &mut self.data[row..row + 2 * bu + wu];
                let (left, rest) = d.split_at_mut(bu);
                for (l, &v) in left.iter_mut().zip(rest[1..=bu].iter().rev()) {
                    *l = v;
                }
                let (inner, right) = d.split_at_mut(bu + wu);
                for (r, &v) in right
                    .iter_mut()
                    .zip(inner[wu - 1..bu + wu - 1].iter().rev())
                {
                    *r = v;
                }
                continue;
            }
            for k in 1..=b {
                self.data[row + (b - k) as usize] =
                    self.data[row + (b + reflect101(-k, w)) as usize];
                self.data[row + (b + w - 1 + k) as usize] =
                    self.data[row + (b + reflect101(w - 1 + k, w)) as usize];
            }
        }
        let stride = self.stride;
        for k in 1..=b {
            for (dst, src) in [
                (-k, reflect101(-k, h)),
                (h - 1 + k, reflect101(h - 1 + k, h)),
            ] {
                let d = self.index(-b, dst);
                let s = self.index(-b, src);
                self.data.copy_within(s..s + stride, d);
            }
        }
    }

    /// Bilinear sample at `(x, y)`; coordinates are clamped so that the 2×2 neighbourhood lies
    /// inside the padded buffer.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let b = self.border as f32;
        let x = x.clamp(-b, self.width as f32 + b - 1.001);
        let y = y.clamp(-b, self.height as f32 + b - 1.001);
        let xf = x.floor();
        let yf = y.floor();
        let fx = x - xf;
        let fy = y - yf;
        let i = self.index(xf as isize, yf as isize);
        let d = &self.data;
        let a = d[i] + fx * (d[i + 1] - d[i]);
        let c = d[i + self.stride] + fx * (d[i + self.stride + 1] - d[i + self.stride]);
        a + fy * (c - a)
    }
}

/// One pyramid level: the image and its Scharr gradients, all with the same padding.
#[derive(Clone, Debug, Default)]
pub struct PyramidLevel {
    pub img: PaddedImage,
    pub gx: PaddedImage,
    pub gy: PaddedImage,
}

/// A Gaussian pyramid; `levels()[0]` is full resolution.
#[derive(Clone, Debug, Default)]
pub struct Pyramid {
    levels: Vec<PyramidLevel>,
    count: usize,
    tmp: Vec<f32>,
}

/// Pyramid levels store intensity − 128 (grey levels centred on zero), so that the LK sums of
/// products `Σ g·I` stay small and exact enough in f32. Differences and gradients are unchanged.
pub const LEVEL_OFFSET: f32 = 128.0;

/// Binomial (Gaussian σ≈1) decimation kernel.
const K5: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

impl Pyramid {
    pub fn new() -> Self {
        Self::default()
    }

    /// The levels built by the last [`Pyramid::build`].
    pub fn levels(&self) -> &[PyramidLevel] {
        &self.levels[..self.count]
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Number of levels actually used for an image of `w × h`: at most `max_levels`, stopping
    /// before a level would be smaller than `min_size` in either dimension (level 0 is always
    /// kept).
    pub fn usable_levels(w: usize, h: usize, max_levels: usize, min_size: usize) -> usize {
        let (mut w, mut h) = (w, h);
        let mut n = 1;
        while n < max_levels {
            let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
            if nw < min_size || nh < min_size {
                break;
            }
            w = nw;
            h = nh;
            n += 1;
        }
        n
    }

    /// Builds up to `max_levels` levels (see [`Pyramid::usable_levels`]) with `border` pixels of
    /// reflect padding (at least 2), and their gradients. Reuses all buffers.
    /// The code path is the process-wide tier's ([`super::simd::tier`]).
    pub fn build(&mut self, img: &GreyImage, max_levels: usize, border: usize, min_size: usize) {
        self.build_for(Kernel::Auto, img, max_levels, border, min_size);
    }

    /// [`Pyramid::build`] on the tier `k` (AVX2 for `Avx2` and `Avx512` where the CPU has it,
    /// NEON for `Neon`, else portable; the same bits either way).
    pub fn build_for(
        &mut self,
        k: Kernel,
        img: &GreyImage,
        max_levels: usize,
        border: usize,
        min_size: usize,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if super::simd::use_avx2(k) {
                // SAFETY: `use_avx2` holds only when the CPU supports AVX2 and FMA.
                unsafe { self.build_avx2(img, max_levels, border, min_size) };
                return;
            }
        }
        #[cfg(target_arch = "aarch64")]
        {
            if super::simd::use_neon(k) {
                // SAFETY: `use_neon` holds only when the CPU has NEON.
                unsafe { self.build_impl::<true>(img, max_levels, border, min_size) };
                return;
            }
        }
        // SAFETY: the portable instantiation uses no CPU features.
        unsafe { self.build_impl::<false>(img, max_levels, border, min_size) };
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn build_avx2(
        &mut self,
        img: &GreyImage,
        max_levels: usize,
        border: usize,
        min_size: usize,
    ) {
        // SAFETY: this function's own target features.
        unsafe { self.build_impl::<true>(img, max_levels, border, min_size) };
    }

    /// The build; `SIMD` selects the explicit vector code paths (see [`decimate`]): AVX2 on
    /// x86-64, NEON on AArch64.
    ///
    /// # Safety
    /// With `SIMD` the CPU must support AVX2 (x86-64) or NEON (AArch64).
    #[inline(always)]
    unsafe fn build_impl<const SIMD: bool>(
        &mut self,
        img: &GreyImage,
        max_levels: usize,
        border: usize,
        min_size: usize,
    ) {
        let border = border.max(2);
        let n = Self::usable_levels(img.width, img.height, max_levels.max(1), min_size);
        while self.levels.len() < n {
            self.levels.push(PyramidLevel::default());
        }
        self.count = n;
        self.levels[0].img.copy_from(img, border, LEVEL_OFFSET);
        for l in 1..n {
            let (lo, hi) = self.levels.split_at_mut(l);
            // SAFETY: CPU features as promised by the caller.
            unsafe { downsample::<SIMD>(&lo[l - 1].img, &mut hi[0].img, border, &mut self.tmp) };
        }
        for lvl in &mut self.levels[..n] {
            scharr(&lvl.img, &mut lvl.gx, &mut lvl.gy, &mut self.tmp);
        }
    }
}

/// `dst` = `src` blurred by [`K5`] ⊗ [`K5`] and decimated by 2, then reflect-padded. Vertical
/// pass first (contiguous rows, vectorised), then the horizontal pass, then every second
/// column is kept ([`decimate`]).
///
/// # Safety
/// With `SIMD` the CPU must support AVX2 (x86-64) or NEON (AArch64).
#[inline(always)]
unsafe fn downsample<const SIMD: bool>(
    src: &PaddedImage,
    dst: &mut PaddedImage,
    border: usize,
    tmp: &mut Vec<f32>,
) {
    let (w, h) = (src.width.div_ceil(2), src.height.div_ceil(2));
    dst.resize(w, h, border);
    // Source columns −2 ..= 2w (needs src.border ≥ 2).
    let span = 2 * w + 3;
    tmp.resize(2 * span, 0.0);
    let (v, hz) = tmp.split_at_mut(span);
    for j in 0..h {
        let row = |k: isize| {
            let s = src.index(-2, 2 * j as isize + k);
            &src.data[s..s + span]
        };
        let (r0, r1, r2, r3, r4) = (row(-2), row(-1), row(0), row(1), row(2));
        for x in 0..span {
            v[x] = K5[0] * (r0[x] + r4[x]) + K5[1] * (r1[x] + r3[x]) + K5[2] * r2[x];
        }
        // The horizontal pass at every column (contiguous, so it vectorises), then every
        // second one is kept: hz[c] is centred on source column c − 2 + 2 = c.
        let m = span - 4;
        for c in 0..m {
            hz[c] = K5[0] * (v[c] + v[c + 4]) + K5[1] * (v[c + 1] + v[c + 3]) + K5[2] * v[c + 2];
        }
        let d = dst.index(0, j as isize);
        // SAFETY: CPU features as promised by the caller.
        unsafe { decimate::<SIMD>(&hz[..m], &mut dst.data[d..d + w]) };
    }
    dst.fill_border();
}

/// `out[i] = hz[2i]` (source column 2i). With `SIMD` on x86-64 eight outputs at a time from two
/// loads by one in-lane shuffle and one cross-lane permute (the scalar loop was a third of the
/// pyramid's instructions); on AArch64 four at a time by one de-interleaving load (LD2); the
/// values are copied, so every path gives the same bits.
///
/// # Safety
/// With `SIMD` the CPU must support AVX2 (x86-64) or NEON (AArch64).
///
/// # Panics
/// If `hz` is shorter than `2·out.len() − 1` (a caller bug).
#[inline(always)]
unsafe fn decimate<const SIMD: bool>(hz: &[f32], out: &mut [f32]) {
    assert!(out.is_empty() || hz.len() > 2 * (out.len() - 1));
    let mut i = 0;
    #[cfg(target_arch = "x86_64")]
    if SIMD {
        use std::arch::x86_64::*;
        while i + 8 <= out.len() && 2 * i + 16 <= hz.len() {
            // SAFETY: the loads read hz[2i .. 2i + 16] and the store writes out[i .. i + 8],
            // both in bounds (loop condition); the caller promises the CPU feature.
            unsafe {
                let a = _mm256_loadu_ps(hz.as_ptr().add(2 * i));
                let b = _mm256_loadu_ps(hz.as_ptr().add(2 * i + 8));
                // [a0 a2 b0 b2 | a4 a6 b4 b6] → [a0 a2 a4 a6 b0 b2 b4 b6]
                let e = _mm256_shuffle_ps::<0x88>(a, b);
                let e = _mm256_castpd_ps(_mm256_permute4x64_pd::<0xD8>(_mm256_castps_pd(e)));
                _mm256_storeu_ps(out.as_mut_ptr().add(i), e);
            }
            i += 8;
        }
    }
    #[cfg(target_arch = "aarch64")]
    if SIMD {
        use std::arch::aarch64::*;
        while i + 4 <= out.len() && 2 * i + 8 <= hz.len() {
            // SAFETY: the load reads hz[2i .. 2i + 8] and the store writes out[i .. i + 4],
            // both in bounds (loop condition); the caller promises the CPU feature.
            unsafe {
                // LD2: [h0 h1 … h7] → ([h0 h2 h4 h6], [h1 h3 h5 h7]).
                let e = vld2q_f32(hz.as_ptr().add(2 * i));
                vst1q_f32(out.as_mut_ptr().add(i), e.0);
            }
            i += 4;
        }
    }
    for (k, o) in out.iter_mut().enumerate().skip(i) {
        *o = hz[2 * k];
    }
}

/// Normalised Scharr gradients of `img` inside the image (reading the reflected border), zero in
/// the border. Needs `img.border ≥ 1`. Separable per row: `sm = 3·(up + dn) + 10·mid` and
/// `df = dn − up`, then `gx = (sm[x+1] − sm[x−1])/32`, `gy = (3·(df[x−1] + df[x+1]) + 10·df[x])/32`.
#[inline(always)]
fn scharr(img: &PaddedImage, gx: &mut PaddedImage, gy: &mut PaddedImage, tmp: &mut Vec<f32>) {
    // Only the interior is written below: the zero border survives rebuilds of the same size.
    if gx.resize(img.width, img.height, img.border) {
        gx.data.fill(0.0);
    }
    if gy.resize(img.width, img.height, img.border) {
        gy.data.fill(0.0);
    }
    let s = img.stride;
    let (b, w) = (img.border, img.width);
    // Columns −1 ..= w of the image (buffer columns b−1 .. b+w+1).
    let span = w + 2;
    tmp.resize(2 * span, 0.0);
    let (sm, df) = tmp.split_at_mut(span);
    const A: f32 = 3.0 / 32.0;
    const B: f32 = 10.0 / 32.0;
    for r in b..b + img.height {
        let o = b - 1;
        let up = &img.data[(r - 1) * s + o..(r - 1) * s + o + span];
        let mid = &img.data[r * s + o..r * s + o + span];
        let dn = &img.data[(r + 1) * s + o..(r + 1) * s + o + span];
        for x in 0..span {
            sm[x] = A * (up[x] + dn[x]) + B * mid[x];
            df[x] = dn[x] - up[x];
        }
        let ox = &mut gx.data[r * s + b..r * s + b + w];
        for (k, g) in ox.iter_mut().enumerate() {
            *g = sm[k + 2] - sm[k];
        }
        let oy = &mut gy.data[r * s + b..r * s + b + w];
        for (k, g) in oy.iter_mut().enumerate() {
            *g = A * (df[k] + df[k + 2]) + B * df[k + 1];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_indices() {
        let r: Vec<isize> = (-4..8).map(|i| reflect101(i, 4)).collect();
        assert_eq!(r, vec![2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1]);
        assert_eq!(reflect101(-5, 1), 0);
    }

    #[test]
    fn padding_reflects_even_beyond_a_tiny_image() {
        let img = GreyImage::from_vec(2, 1, vec![1.0, 2.0]).unwrap();
        let mut p = PaddedImage::default();
        p.copy_from(&img, 3, 0.0);
        assert_eq!(p.padded_row(0), &[2.0, 1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 1.0]);
        assert_eq!(p.padded_row(-3), p.padded_row(0));
    }

    #[test]
    fn gradient_of_a_ramp_and_constant_levels() {
        let (w, h) = (20, 12);
        let img = GreyImage::from_vec(
            w,
            h,
            (0..w * h)
                .map(|k| 2.0 * (k % w) as f32 + 0.5 * (k / w) as f32)
                .collect(),
        )
        .unwrap();
        let mut p = Pyramid::new();
        p.build(&img, 3, 4, 4);
        assert_eq!(p.len(), 2); // 20×12 → 10×6 → (5×3 too small for min 4)
        let l0 = &p.levels()[0];
        for y in 1..h as isize - 1 {
            for x in 1..w as isize - 1 {
                assert!((l0.gx.get(x, y) - 2.0).abs() < 1e-4);
                assert!((l0.gy.get(x, y) - 0.5).abs() < 1e-4);
            }
        }
        // Decimated ramp: level-1 pixel i sits at level-0 pixel 2i, value preserved in the interior.
        let l1 = &p.levels()[1].img;
        assert_eq!((l1.width, l1.height), (10, 6));
        assert!((l1.get(3, 2) + LEVEL_OFFSET - (2.0 * 6.0 + 0.5 * 4.0)).abs() < 1e-3);
        let c = GreyImage::from_vec(9, 9, vec![7.0; 81]).unwrap();
        p.build(&c, 3, 5, 2);
        for l in p.levels() {
            assert!(
                l.img
                    .data
                    .iter()
                    .all(|&v| (v + LEVEL_OFFSET - 7.0).abs() < 1e-4)
            );
            assert!(l.gx.data.iter().all(|&v| v.abs() < 1e-4));
        }
    }

    #[test]
    fn vector_and_portable_builds_agree_bit_for_bit() {
        for k in [Kernel::Avx2, Kernel::Neon] {
            if k.available() {
                vector_build_agrees(k);
                eprintln!("{}: pyramid bit-identical to portable", k.name());
            } else {
                eprintln!("SKIPPED: {} not available on this CPU", k.name());
            }
        }
    }

    /// The build on the vector tier `k` against the portable one, bit for bit.
    fn vector_build_agrees(k: Kernel) {
        // Odd sizes leave tails in every row loop; the values are arbitrary but fixed.
        for (w, h) in [(77, 53), (64, 48), (33, 20)] {
            let data = (0..w * h)
                .map(|k| ((k * 7919) % 251) as f32 * 0.75)
                .collect();
            let img = GreyImage::from_vec(w, h, data).unwrap();
            let mut a = Pyramid::new();
            a.build_for(k, &img, 3, 9, 4);
            let mut b = Pyramid::new();
            // SAFETY: the portable instantiation uses no CPU features.
            unsafe { b.build_impl::<false>(&img, 3, 9, 4) };
            // The portable tier takes the portable path, with the same bits.
            let mut c = Pyramid::new();
            assert!(!super::super::simd::use_avx2(Kernel::Portable));
            assert!(!super::super::simd::use_neon(Kernel::Portable));
            c.build_for(Kernel::Portable, &img, 3, 9, 4);
            assert_eq!(a.len(), b.len());
            for (la, lb) in a.levels().iter().zip(b.levels()) {
                assert_eq!(la.img.data, lb.img.data);
                assert_eq!(la.gx.data, lb.gx.data);
                assert_eq!(la.gy.data, lb.gy.data);
            }
            for (la, lc) in b.levels().iter().zip(c.levels()) {
                assert_eq!(la.img.data, lc.img.data);
                assert_eq!(la.gx.data, lc.gx.data);
                assert_eq!(la.gy.data, lc.gy.data);
            }
        }
    }

    #[test]
    fn rebuild_does_not_reallocate() {
        let img = GreyImage::new(64, 48);
        let mut p = Pyramid::new();
        p.build(&img, 3, 9, 8);
        let ptrs: Vec<*const f32> = p.levels().iter().map(|l| l.img.data.as_ptr()).collect();
        p.build(&img, 3, 9, 8);
        let again: Vec<*const f32> = p.levels().iter().map(|l| l.img.data.as_ptr()).collect();
        assert_eq!(ptrs, again);
    }
}
