//! Gaussian image pyramid with reflect-padded borders and Scharr gradients.
//!
//! Level 0 is the input image; level L+1 is level L blurred by the separable binomial kernel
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

use super::image::GreyImage;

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
    pub fn resize(&mut self, width: usize, height: usize, border: usize) {
        self.width = width;
        self.height = height;
        self.border = border;
        self.stride = width + 2 * border;
        self.data.resize(self.stride * (height + 2 * border), 0.0);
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

    /// Copies `img` into the interior and fills the border by reflection.
    pub fn copy_from(&mut self, img: &GreyImage, border: usize) {
        self.resize(img.width, img.height, border);
        for y in 0..img.height {
            let s = self.index(0, y as isize);
            self.data[s..s + img.width].copy_from_slice(img.row(y));
        }
        self.fill_border();
    }

    /// Fills the border from the interior by reflect-101.
    pub fn fill_border(&mut self) {
        let (w, h, b) = (self.width as isize, self.height as isize, self.border as isize);
        if w == 0 || h == 0 {
            self.data.fill(0.0);
            return;
        }
        for y in 0..h {
            let row = self.index(-b, y);
            for k in 1..=b {
                self.data[row + (b - k) as usize] = self.data[row + (b + reflect101(-k, w)) as usize];
                self.data[row + (b + w - 1 + k) as usize] = self.data[row + (b + reflect101(w - 1 + k, w)) as usize];
            }
        }
        let stride = self.stride;
        for k in 1..=b {
            for (dst, src) in [(-k, reflect101(-k, h)), (h - 1 + k, reflect101(h - 1 + k, h))] {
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

    /// The interior as a [`GreyImage`] (for tests and debugging; allocates).
    pub fn to_grey(&self) -> GreyImage {
        let mut g = GreyImage::new(self.width, self.height);
        for y in 0..self.height {
            let s = self.index(0, y as isize);
            g.data[y * self.width..(y + 1) * self.width].copy_from_slice(&self.data[s..s + self.width]);
        }
        g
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
    pub fn build(&mut self, img: &GreyImage, max_levels: usize, border: usize, min_size: usize) {
        let border = border.max(2);
        let n = Self::usable_levels(img.width, img.height, max_levels.max(1), min_size);
        while self.levels.len() < n {
            self.levels.push(PyramidLevel::default());
        }
        self.count = n;
        self.levels[0].img.copy_from(img, border);
        for l in 1..n {
            let (lo, hi) = self.levels.split_at_mut(l);
            downsample(&lo[l - 1].img, &mut hi[0].img, border, &mut self.tmp);
        }
        for lvl in &mut self.levels[..n] {
            scharr(&lvl.img, &mut lvl.gx, &mut lvl.gy);
        }
    }
}

/// `dst` = `src` blurred by [`K5`] ⊗ [`K5`] and decimated by 2, then reflect-padded.
fn downsample(src: &PaddedImage, dst: &mut PaddedImage, border: usize, tmp: &mut Vec<f32>) {
    let (w, h) = (src.width.div_ceil(2), src.height.div_ceil(2));
    dst.resize(w, h, border);
    // Horizontal pass over the source rows −2 ..= 2h (needs src.border ≥ 2): tmp row r holds
    // source row r−2 filtered and decimated.
    let rows = 2 * h + 3;
    tmp.resize(rows * w, 0.0);
    for r in 0..rows {
        let sy = r as isize - 2;
        let srow = src.padded_row(sy);
        let b = src.border;
        let out = &mut tmp[r * w..(r + 1) * w];
        for (i, o) in out.iter_mut().enumerate() {
            let c = b + 2 * i;
            *o = K5[0] * (srow[c - 2] + srow[c + 2]) + K5[1] * (srow[c - 1] + srow[c + 1]) + K5[2] * srow[c];
        }
    }
    for j in 0..h {
        let d = dst.index(0, j as isize);
        let t = |k: usize| &tmp[(2 * j + k) * w..(2 * j + k + 1) * w];
        let (t0, t1, t2, t3, t4) = (t(0), t(1), t(2), t(3), t(4));
        let out = &mut dst.data[d..d + w];
        for i in 0..w {
            out[i] = K5[0] * (t0[i] + t4[i]) + K5[1] * (t1[i] + t3[i]) + K5[2] * t2[i];
        }
    }
    dst.fill_border();
}

/// Normalised Scharr gradients of `img` inside the image (reading the reflected border), zero in
/// the border. Needs `img.border ≥ 1`.
fn scharr(img: &PaddedImage, gx: &mut PaddedImage, gy: &mut PaddedImage) {
    gx.resize(img.width, img.height, img.border);
    gy.resize(img.width, img.height, img.border);
    gx.data.fill(0.0);
    gy.data.fill(0.0);
    let s = img.stride;
    let (b, w) = (img.border, img.width);
    const A: f32 = 3.0 / 32.0;
    const B: f32 = 10.0 / 32.0;
    for r in b..b + img.height {
        let up = &img.data[(r - 1) * s..r * s];
        let mid = &img.data[r * s..(r + 1) * s];
        let dn = &img.data[(r + 1) * s..(r + 2) * s];
        let ox = &mut gx.data[r * s + b..r * s + b + w];
        for (k, o) in ox.iter_mut().enumerate() {
            let x = b + k;
            *o = A * (up[x + 1] - up[x - 1] + dn[x + 1] - dn[x - 1]) + B * (mid[x + 1] - mid[x - 1]);
        }
        let oy = &mut gy.data[r * s + b..r * s + b + w];
        for (k, o) in oy.iter_mut().enumerate() {
            let x = b + k;
            *o = A * (dn[x - 1] - up[x - 1] + dn[x + 1] - up[x + 1]) + B * (dn[x] - up[x]);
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
        p.copy_from(&img, 3);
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
        assert!((l1.get(3, 2) - (2.0 * 6.0 + 0.5 * 4.0)).abs() < 1e-3);
        let c = GreyImage::from_vec(9, 9, vec![7.0; 81]).unwrap();
        p.build(&c, 3, 5, 2);
        for l in p.levels() {
            assert!(l.img.data.iter().all(|&v| (v - 7.0).abs() < 1e-4));
            assert!(l.gx.data.iter().all(|&v| v.abs() < 1e-4));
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
