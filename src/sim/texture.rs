//! Prefiltered (mip-mapped) textures for the ray-cast renderer.
//!
//! Every texture — procedural or loaded from an image file — is *baked once* into a tile of
//! `W × H` texels (both powers of two) covering `W / texels_per_metre[0]` by
//! `H / texels_per_metre[1]` metres of surface, repeated periodically (every procedural
//! generator below is exactly periodic over its tile, so the repetition has no seams). The
//! tile is box-filtered into a full mip chain down to 1×1, and the renderer samples it
//! trilinearly with a level of detail `lod = log2(texels per screen sample)` taken from the
//! analytic pixel footprint on the surface. Evaluating noise per screen sample would be far too
//! slow for the closed-loop simulator and would alias at a distance; prefiltering gives a far
//! fine texture its mean grey instead of moiré.
//!
//! Intensities are on the crate's 0..255 scale. All generators are deterministic functions of
//! their seed (SplitMix64 hashing of lattice coordinates; no global RNG state).
//!
//! Each texture also carries a `tint` (an RGB multiplier normalised to BT.601 luma 1, so that
//! `luma(tint · g) = g`); the renderer uses it for its colour output only.

use std::path::Path;

/// Why a texture could not be built.
#[derive(Debug, thiserror::Error)]
pub enum TextureError {
    #[error("cannot read texture image {path}: {source}")]
    Image {
        path: String,
        source: image::ImageError,
    },
    #[error("texture physical size {0} x {1} m must be finite and > 0")]
    BadSize(f64, f64),
    #[error("texture resolution {0} x {1} must be powers of two between 1 and 8192")]
    BadResolution(usize, usize),
}

/// One mip level: `w × h` texels row-major, `w`, `h` powers of two.
#[derive(Clone)]
struct Level {
    w: usize,
    h: usize,
    data: Vec<f32>,
}

/// A baked, mip-mapped, periodically repeating grey texture.
#[derive(Clone)]
pub struct Texture {
    levels: Vec<Level>,
    /// Texels per metre along the surface's s and t axes (level 0).
    texels_per_metre: [f32; 2],
    mean: f32,
    tint: [f32; 3],
    name: String,
}

/// BT.601 luma weights (as used by the decoders of rgb8/bgr8 frames).
pub const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

/// Normalises an RGB multiplier to luma 1 (so tinting keeps the grey level).
pub fn normalise_tint(rgb: [f32; 3]) -> [f32; 3] {
    let l = LUMA[0] * rgb[0] + LUMA[1] * rgb[1] + LUMA[2] * rgb[2];
    if !(l.is_finite() && l > 1e-6) {
        return [1.0; 3];
    }
    [rgb[0] / l, rgb[1] / l, rgb[2] / l]
}

impl std::fmt::Debug for Texture {
    /// Summary only (the texels would be millions of numbers).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (w, h) = self.resolution();
        f.debug_struct("Texture")
            .field("name", &self.name)
            .field("resolution", &(w, h))
            .field("tile_size_m", &self.tile_size_m())
            .field("mean", &self.mean)
            .field("tint", &self.tint)
            .finish()
    }
}

impl Texture {
    /// Wraps level-0 texels (`w`, `h` powers of two) covering `size_m` metres and builds the
    /// mip chain by 2×2 box filtering.
    pub fn from_texels(
        name: &str,
        w: usize,
        h: usize,
        data: Vec<f32>,
        size_m: [f64; 2],
        tint: [f32; 3],
    ) -> Result<Texture, TextureError> {
        if !(w.is_power_of_two() && h.is_power_of_two() && w <= 8192 && h <= 8192)
            || data.len() != w * h
        {
            return Err(TextureError::BadResolution(w, h));
        }
        if !(size_m[0].is_finite() && size_m[1].is_finite() && size_m[0] > 0.0 && size_m[1] > 0.0) {
            return Err(TextureError::BadSize(size_m[0], size_m[1]));
        }
        let mean = (data.iter().map(|&v| v as f64).sum::<f64>() / data.len() as f64) as f32;
        let mut levels = vec![Level { w, h, data }];
        loop {
            let last = levels.last().unwrap();
            if last.w == 1 && last.h == 1 {
                break;
            }
            let nw = (last.w / 2).max(1);
            let nh = (last.h / 2).max(1);
            let mut d = Vec::with_capacity(nw * nh);
            for y in 0..nh {
                let y0 = (2 * y).min(last.h - 1);
                let y1 = (2 * y + 1).min(last.h - 1);
                for x in 0..nw {
                    let x0 = (2 * x).min(last.w - 1);
                    let x1 = (2 * x + 1).min(last.w - 1);
                    let s = last.data[y0 * last.w + x0]
                        + last.data[y0 * last.w + x1]
                        + last.data[y1 * last.w + x0]
                        + last.data[y1 * last.w + x1];
                    d.push(0.25 * s);
                }
            }
            levels.push(Level {
                w: nw,
                h: nh,
                data: d,
            });
        }
        Ok(Texture {
            levels,
            texels_per_metre: [(w as f64 / size_m[0]) as f32, (h as f64 / size_m[1]) as f32],
            mean,
            tint: normalise_tint(tint),
            name: name.to_string(),
        })
    }

    /// Loads a PNG/JPEG image as a texture whose full image covers `size_m` metres (width,
    /// height). It is converted to luma, resampled (triangle filter) to the nearest
    /// power-of-two size (at most 4096) and repeats periodically beyond its edges; the image's
    /// mean colour becomes the tint.
    pub fn from_image_file(path: &Path, size_m: [f64; 2]) -> Result<Texture, TextureError> {
        let img = image::open(path).map_err(|source| TextureError::Image {
            path: path.display().to_string(),
            source,
        })?;
        let rgb = img.to_rgb8();
        let (iw, ih) = rgb.dimensions();
        let p2 = |n: u32| -> u32 {
            let n = n.clamp(1, 4096);
            let lo = 1u32 << (31 - n.leading_zeros());
            if n - lo <= lo / 2 {
                lo
            } else {
                (lo * 2).min(4096)
            }
        };
        let (w, h) = (p2(iw), p2(ih));
        let resized = if (w, h) == (iw, ih) {
            rgb
        } else {
            image::imageops::resize(&rgb, w, h, image::imageops::FilterType::Triangle)
        };
        let mut sum = [0f64; 3];
        let data: Vec<f32> = resized
            .pixels()
            .map(|p| {
                for c in 0..3 {
                    sum[c] += p.0[c] as f64;
                }
                LUMA[0] * p.0[0] as f32 + LUMA[1] * p.0[1] as f32 + LUMA[2] * p.0[2] as f32
            })
            .collect();
        let tint = [sum[0] as f32, sum[1] as f32, sum[2] as f32];
        let name = path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Texture::from_texels(&name, w as usize, h as usize, data, size_m, tint)
    }

    /// The baked texture of `spec`, shared: while any `Arc` of an earlier bake of an equal
    /// spec is alive (e.g. a `Scene` kept by a simulator worker) it is returned instead of
    /// baking again (a process-wide cache of weak references; nothing is kept alive by it).
    pub fn shared(spec: &ProceduralSpec) -> std::sync::Arc<Texture> {
        use std::sync::{Arc, Mutex, OnceLock, Weak};
        static CACHE: OnceLock<Mutex<Vec<(ProceduralSpec, Weak<Texture>)>>> = OnceLock::new();
        let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
        if let Ok(mut c) = cache.lock() {
            c.retain(|(_, w)| w.strong_count() > 0);
            if let Some(t) = c
                .iter()
                .find(|(s, _)| s == spec)
                .and_then(|(_, w)| w.upgrade())
            {
                return t;
            }
        }
        // Bake outside the lock (other threads may bake other textures meanwhile).
        let t = Arc::new(Texture::procedural(spec));
        if let Ok(mut c) = cache.lock() {
            c.push((spec.clone(), Arc::downgrade(&t)));
        }
        t
    }

    /// Bakes a procedural texture.
    pub fn procedural(spec: &ProceduralSpec) -> Texture {
        let (w, h, size, data, tint) = spec.bake();
        Texture::from_texels(spec.kind.name(), w, h, data, size, tint)
            .expect("procedural specs produce valid power-of-two tiles")
    }

    /// Mean grey of the tile (the value a far, fully minified view converges to).
    pub fn mean(&self) -> f32 {
        self.mean
    }

    pub fn tint(&self) -> [f32; 3] {
        self.tint
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Texels per metre along s and t at level 0.
    pub fn texels_per_metre(&self) -> [f32; 2] {
        self.texels_per_metre
    }

    /// Tile size in metres (the period of the repetition).
    pub fn tile_size_m(&self) -> [f64; 2] {
        let l = &self.levels[0];
        [
            l.w as f64 / self.texels_per_metre[0] as f64,
            l.h as f64 / self.texels_per_metre[1] as f64,
        ]
    }

    /// Level-0 resolution.
    pub fn resolution(&self) -> (usize, usize) {
        (self.levels[0].w, self.levels[0].h)
    }

    /// Number of mip levels (level 0 .. 1×1).
    pub fn level_count(&self) -> usize {
        self.levels.len()
    }

    /// Trilinear sample at surface coordinates `(s, t)` metres with level of detail `lod`
    /// (log2 of level-0 texels per sample footprint; ≤ 0 means magnification, bilinear on
    /// level 0). Texel centres sit at half-integers of the level-0 texel grid.
    #[inline]
    pub fn sample_m(&self, s: f32, t: f32, lod: f32) -> f32 {
        self.sample_texels(
            s * self.texels_per_metre[0],
            t * self.texels_per_metre[1],
            lod,
        )
    }

    /// Trilinear sample at level-0 texel coordinates.
    ///
    /// Coordinates are converted once to 52.12 fixed point (1/4096 texel); each level's
    /// texel index and bilinear weights then come from shifts and masks, avoiding per-level
    /// float→int conversions (this function is the renderer's inner loop).
    #[inline(always)]
    pub fn sample_texels(&self, u: f32, v: f32, lod: f32) -> f32 {
        let max = (self.levels.len() - 1) as f32;
        let lod = if lod > 0.0 { lod.min(max) } else { 0.0 };
        // `as` saturates (never UB); huge coordinates only occur at the coarsest levels.
        let uf = (u * FIX_ONE) as i64;
        let vf = (v * FIX_ONE) as i64;
        let lq = (lod * 256.0) as u32;
        let l0 = (lq >> 8) as usize;
        let f = (lq & 255) as f32 * (1.0 / 256.0);
        let a = bilinear_fixed(&self.levels[l0], uf, vf, l0 as u32);
        if f < 1.0 / 256.0 || l0 + 1 >= self.levels.len() {
            return a;
        }
        let b = bilinear_fixed(&self.levels[l0 + 1], uf, vf, l0 as u32 + 1);
        a + (b - a) * f
    }
}

const FIX_BITS: u32 = 12;
const FIX_ONE: f32 = (1u32 << FIX_BITS) as f32;

/// Bilinear lookup on one level from 52.12 fixed-point level-0 coordinates (texel centres at
/// half-integers, periodic wrap by masks).
#[inline(always)]
fn bilinear_fixed(l: &Level, uf: i64, vf: i64, level: u32) -> f32 {
    // Level coordinates minus half a texel (centre convention), still 12 fractional bits.
    let half = 1i64 << (FIX_BITS - 1);
    let x = (uf >> level) - half;
    let y = (vf >> level) - half;
    let mask_f = (1i64 << FIX_BITS) - 1;
    let fx = (x & mask_f) as f32 * (1.0 / FIX_ONE);
    let fy = (y & mask_f) as f32 * (1.0 / FIX_ONE);
    let mx = (l.w - 1) as i64;
    let my = (l.h - 1) as i64;
    let x0 = ((x >> FIX_BITS) & mx) as usize;
    let y0 = ((y >> FIX_BITS) & my) as usize;
    let x1 = (x0 + 1) & mx as usize;
    let y1 = (y0 + 1) & my as usize;
    let d = &l.data;
    let (r0, r1) = (y0 * l.w, y1 * l.w);
    let (a0, a1) = (d[r0 + x0], d[r0 + x1]);
    let (b0, b1) = (d[r1 + x0], d[r1 + x1]);
    let a = a0 + (a1 - a0) * fx;
    let b = b0 + (b1 - b0) * fx;
    a + (b - a) * fy
}

// ---------------------------------------------------------------------------------------------
// Procedural generators
// ---------------------------------------------------------------------------------------------

/// The procedural texture families.
#[derive(Clone, Debug, PartialEq)]
pub enum ProceduralKind {
    /// Running-bond brickwork: `brick` = (length, height) in metres, `mortar` joint width;
    /// per-brick tone variation, in-brick grain, lighter mortar.
    Bricks { brick: [f64; 2], mortar: f64 },
    /// A "heavily textured" poster-like surface: multi-octave value noise (0.6 m … 4 mm) plus
    /// random dark/bright blobs — the paper's indoor looming wall.
    Mottled,
    /// Grass: multi-octave value noise base plus many thin, mostly vertical blades.
    Grass,
    /// Bush/hedge: noise base plus overlapping leaf blobs with shading and dark gaps.
    Bush,
    /// Gravel: periodic cellular (Voronoi) stones with per-stone tone, rounded shading and dark
    /// gaps between stones; `stone` = mean stone diameter in metres.
    Gravel { stone: f64 },
    /// Fine noise: per-texel hash noise lightly smoothed plus two coarse octaves.
    FineNoise,
    /// A checkerboard of `square` metres (tests: known texel positions, aliasing).
    Checker { square: f64 },
}

impl ProceduralKind {
    pub fn name(&self) -> &'static str {
        match self {
            ProceduralKind::Bricks { .. } => "bricks",
            ProceduralKind::Mottled => "mottled",
            ProceduralKind::Grass => "grass",
            ProceduralKind::Bush => "bush",
            ProceduralKind::Gravel { .. } => "gravel",
            ProceduralKind::FineNoise => "fine_noise",
            ProceduralKind::Checker { .. } => "checker",
        }
    }
}

/// A procedural texture: kind, approximate tile size (m), level-0 resolution (texels along the
/// longer side, a power of two) and seed. Bricks and checkers adjust the tile to a whole number
/// of periods so the repetition is seamless.
#[derive(Clone, Debug, PartialEq)]
pub struct ProceduralSpec {
    pub kind: ProceduralKind,
    pub tile_m: f64,
    pub resolution: usize,
    pub seed: u64,
}

impl ProceduralSpec {
    pub fn new(kind: ProceduralKind, tile_m: f64, resolution: usize, seed: u64) -> Self {
        Self {
            kind,
            tile_m,
            resolution,
            seed,
        }
    }

    /// Standard UK bricks (215 × 65 mm, 10 mm joints), 4.05 m tile at 2048² (≈ 2 mm texels).
    pub fn bricks(seed: u64) -> Self {
        Self::new(
            ProceduralKind::Bricks {
                brick: [0.215, 0.065],
                mortar: 0.010,
            },
            4.05,
            2048,
            seed,
        )
    }
    pub fn mottled(seed: u64) -> Self {
        Self::new(ProceduralKind::Mottled, 4.0, 2048, seed)
    }
    pub fn grass(seed: u64) -> Self {
        Self::new(ProceduralKind::Grass, 4.0, 2048, seed)
    }
    pub fn bush(seed: u64) -> Self {
        Self::new(ProceduralKind::Bush, 4.0, 2048, seed)
    }
    pub fn gravel(seed: u64) -> Self {
        Self::new(ProceduralKind::Gravel { stone: 0.03 }, 4.0, 2048, seed)
    }
    pub fn fine_noise(seed: u64) -> Self {
        Self::new(ProceduralKind::FineNoise, 2.0, 1024, seed)
    }

    /// Returns (w, h, size_m, texels, tint).
    fn bake(&self) -> (usize, usize, [f64; 2], Vec<f32>, [f32; 3]) {
        let n = self.resolution.clamp(16, 8192).next_power_of_two();
        let tile = if self.tile_m.is_finite() && self.tile_m > 0.0 {
            self.tile_m
        } else {
            4.0
        };
        let seed = self.seed;
        match &self.kind {
            ProceduralKind::Bricks { brick, mortar } => {
                let pw = (brick[0] + mortar).max(1e-3);
                let ph = (brick[1] + mortar).max(1e-3);
                let cols = (tile / pw).round().max(1.0);
                let rows = ((tile / ph / 2.0).round() * 2.0).max(2.0); // even: running bond
                let size = [cols * pw, rows * ph];
                let data = bake_bricks(n, n, size, *brick, *mortar, seed);
                (n, n, size, data, [1.3, 0.88, 0.72])
            }
            ProceduralKind::Checker { square } => {
                let sq = square.max(1e-4);
                let k = ((tile / sq / 2.0).round() * 2.0).max(2.0);
                let size = [k * sq, k * sq];
                let data = (0..n * n)
                    .map(|i| {
                        let (x, y) = (i % n, i / n);
                        let cx = (x as f64 + 0.5) / n as f64 * k;
                        let cy = (y as f64 + 0.5) / n as f64 * k;
                        if (cx.floor() as i64 + cy.floor() as i64) % 2 == 0 {
                            200.0
                        } else {
                            50.0
                        }
                    })
                    .collect();
                (n, n, size, data, [1.0, 1.0, 1.0])
            }
            ProceduralKind::Mottled => (
                n,
                n,
                [tile; 2],
                bake_mottled(n, tile, seed),
                [0.9, 1.0, 1.2],
            ),
            ProceduralKind::Grass => (
                n,
                n,
                [tile; 2],
                bake_foliage(n, tile, seed, false),
                [0.75, 1.15, 0.6],
            ),
            ProceduralKind::Bush => (
                n,
                n,
                [tile; 2],
                bake_foliage(n, tile, seed, true),
                [0.7, 1.2, 0.65],
            ),
            ProceduralKind::Gravel { stone } => (
                n,
                n,
                [tile; 2],
                bake_gravel(n, tile, *stone, seed),
                [1.05, 1.0, 0.9],
            ),
            ProceduralKind::FineNoise => (
                n,
                n,
                [tile; 2],
                bake_fine_noise(n, tile, seed),
                [1.0, 1.0, 1.0],
            ),
        }
    }
}

/// SplitMix64 finaliser.
#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[inline]
fn hash3(seed: u64, a: i64, b: i64) -> u64 {
    mix64(seed ^ mix64((a as u64) ^ mix64(b as u64).rotate_left(17)))
}

/// Uniform in [0, 1) from a hash.
#[inline]
fn unit(h: u64) -> f32 {
    (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Periodic value noise over an `n × n` tile with `cells` lattice cells across it, in [-1, 1]
/// (smoothstep interpolation of hashed lattice values; lattice wrapped modulo `cells`).
fn value_noise(n: usize, cells: usize, seed: u64) -> Vec<f32> {
    let cells = cells.clamp(1, n);
    let lattice: Vec<f32> = (0..cells * cells)
        .map(|i| unit(hash3(seed, (i % cells) as i64, (i / cells) as i64)) * 2.0 - 1.0)
        .collect();
    let scale = cells as f32 / n as f32;
    let mut out = vec![0f32; n * n];
    for y in 0..n {
        let fy = (y as f32 + 0.5) * scale;
        let iy = fy.floor();
        let ty = fy - iy;
        let ty = ty * ty * (3.0 - 2.0 * ty);
        let y0 = (iy as usize) % cells;
        let y1 = (y0 + 1) % cells;
        for x in 0..n {
            let fx = (x as f32 + 0.5) * scale;
            let ix = fx.floor();
            let tx = fx - ix;
            let tx = tx * tx * (3.0 - 2.0 * tx);
            let x0 = (ix as usize) % cells;
            let x1 = (x0 + 1) % cells;
            let a = lattice[y0 * cells + x0]
                + (lattice[y0 * cells + x1] - lattice[y0 * cells + x0]) * tx;
            let b = lattice[y1 * cells + x0]
                + (lattice[y1 * cells + x1] - lattice[y1 * cells + x0]) * tx;
            out[y * n + x] = a + (b - a) * ty;
        }
    }
    out
}

/// Sum of value-noise octaves with feature sizes from `coarse_m` down to `fine_m` (halving),
/// amplitude × `gain` per octave; result roughly in [-1, 1].
fn fbm(n: usize, tile: f64, coarse_m: f64, fine_m: f64, gain: f32, seed: u64) -> Vec<f32> {
    let mut out = vec![0f32; n * n];
    let mut feature = coarse_m;
    let mut amp = 1.0f32;
    let mut total = 0.0f32;
    let mut k = 0u64;
    while feature >= fine_m * 0.999 {
        let cells = ((tile / feature).round() as usize).clamp(1, n);
        let layer = value_noise(
            n,
            cells,
            mix64(seed ^ (k + 1).wrapping_mul(0xA24B_AED4_963E_E407)),
        );
        for (o, l) in out.iter_mut().zip(&layer) {
            *o += amp * l;
        }
        total += amp;
        amp *= gain;
        feature *= 0.5;
        k += 1;
        if cells >= n {
            break;
        }
    }
    let inv = if total > 0.0 { 1.0 / total } else { 1.0 };
    out.iter_mut().for_each(|v| *v *= inv);
    out
}

fn bake_bricks(
    w: usize,
    h: usize,
    size: [f64; 2],
    brick: [f64; 2],
    mortar: f64,
    seed: u64,
) -> Vec<f32> {
    let pw = brick[0] + mortar;
    let ph = brick[1] + mortar;
    let grain = fbm(w, size[0], 0.05, 0.004, 0.6, seed ^ 0x5151);
    let blotch = fbm(w, size[0], 0.5, 0.1, 0.5, seed ^ 0x7272);
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let t = (y as f64 + 0.5) / h as f64 * size[1];
        let row = (t / ph).floor();
        let ty = t - row * ph;
        let offset = if (row as i64) % 2 == 0 { 0.0 } else { 0.5 * pw };
        for x in 0..w {
            let s = (x as f64 + 0.5) / w as f64 * size[0] + offset;
            let col = (s / pw).floor();
            let sx = s - col * pw;
            // Brick index modulo the tile so the pattern wraps seamlessly.
            let ncols = (size[0] / pw).round() as i64;
            let bi = (col as i64).rem_euclid(ncols.max(1));
            let i = y * w + x;
            let g = grain[i];
            let in_mortar = sx < mortar || ty < mortar;
            let v = if in_mortar {
                178.0 + 14.0 * g + 10.0 * blotch[i]
            } else {
                let hb = hash3(seed, bi, row as i64);
                let tone = 70.0 + 75.0 * unit(hb);
                // Slight darkening towards the brick edges (rounded arrises).
                let ex = ((sx - mortar).min(pw - sx) / 0.006).min(1.0) as f32;
                let ey = ((ty - mortar).min(ph - ty) / 0.006).min(1.0) as f32;
                let edge = 0.85 + 0.15 * ex.min(ey);
                (tone + 22.0 * g + 8.0 * blotch[i]) * edge
            };
            out[i] = v.clamp(0.0, 255.0);
        }
    }
    out
}

fn bake_mottled(n: usize, tile: f64, seed: u64) -> Vec<f32> {
    let base = fbm(n, tile, 0.6, 0.004, 0.72, seed);
    let mut out: Vec<f32> = base
        .iter()
        .map(|&b| (128.0 + 150.0 * b).clamp(0.0, 255.0))
        .collect();
    // Random blobs (ink spots) of 5 mm … 6 cm: strong, sharp-edged texture at all scales.
    let px_per_m = n as f64 / tile;
    let count = (tile * tile * 900.0) as usize;
    for k in 0..count {
        let h = mix64(seed ^ 0xB10B ^ (k as u64).wrapping_mul(0x9E37_79B9));
        let cx = unit(h) as f64 * n as f64;
        let cy = unit(mix64(h ^ 1)) as f64 * n as f64;
        let r_m = 0.005 * (12.0f64).powf(unit(mix64(h ^ 2)) as f64); // log-uniform 5 mm–6 cm
        let r = r_m * px_per_m;
        let val = if unit(mix64(h ^ 3)) < 0.5 {
            25.0
        } else {
            230.0
        };
        splat_disc(&mut out, n, cx, cy, r, val, 0.85);
    }
    out
}

/// Blends a soft-edged disc (periodic wrap) of radius `r` texels into `img`.
fn splat_disc(img: &mut [f32], n: usize, cx: f64, cy: f64, r: f64, val: f32, alpha: f32) {
    let r = r.max(0.5);
    let x0 = (cx - r - 1.0).floor() as i64;
    let x1 = (cx + r + 1.0).ceil() as i64;
    let y0 = (cy - r - 1.0).floor() as i64;
    let y1 = (cy + r + 1.0).ceil() as i64;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dx = x as f64 + 0.5 - cx;
            let dy = y as f64 + 0.5 - cy;
            let d = (dx * dx + dy * dy).sqrt();
            let a = (r + 0.5 - d).clamp(0.0, 1.0) as f32 * alpha;
            if a > 0.0 {
                let i = (y.rem_euclid(n as i64) as usize) * n + x.rem_euclid(n as i64) as usize;
                img[i] += (val - img[i]) * a;
            }
        }
    }
}

/// Blends a soft line segment (periodic wrap) of half-width `hw` texels.
fn splat_stroke(
    img: &mut [f32],
    n: usize,
    p: [f64; 2],
    q: [f64; 2],
    hw: f64,
    val: f32,
    alpha: f32,
) {
    let x0 = (p[0].min(q[0]) - hw - 1.0).floor() as i64;
    let x1 = (p[0].max(q[0]) + hw + 1.0).ceil() as i64;
    let y0 = (p[1].min(q[1]) - hw - 1.0).floor() as i64;
    let y1 = (p[1].max(q[1]) + hw + 1.0).ceil() as i64;
    let d = [q[0] - p[0], q[1] - p[1]];
    let len2 = (d[0] * d[0] + d[1] * d[1]).max(1e-9);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let c = [x as f64 + 0.5 - p[0], y as f64 + 0.5 - p[1]];
            let t = ((c[0] * d[0] + c[1] * d[1]) / len2).clamp(0.0, 1.0);
            let e = [c[0] - t * d[0], c[1] - t * d[1]];
            let dist = (e[0] * e[0] + e[1] * e[1]).sqrt();
            // Blades taper toward the tip (t → 1).
            let a = ((hw * (1.0 - 0.7 * t) + 0.5 - dist).clamp(0.0, 1.0)) as f32 * alpha;
            if a > 0.0 {
                let i = (y.rem_euclid(n as i64) as usize) * n + x.rem_euclid(n as i64) as usize;
                img[i] += (val - img[i]) * a;
            }
        }
    }
}

fn bake_foliage(n: usize, tile: f64, seed: u64, bush: bool) -> Vec<f32> {
    let base = fbm(n, tile, 0.4, 0.004, 0.65, seed);
    let mut out: Vec<f32> = base
        .iter()
        .map(|&b| (if bush { 70.0 } else { 95.0 } + 80.0 * b).clamp(0.0, 255.0))
        .collect();
    let px_per_m = n as f64 / tile;
    let shade = fbm(n, tile, 0.8, 0.2, 0.5, seed ^ 0x5AD3);
    if bush {
        // Leaves: ellipse-ish blobs, lit from above (brighter upper half), on dark gaps.
        let count = (tile * tile * 5000.0) as usize;
        for k in 0..count {
            let h = mix64(seed ^ 0x1EAF ^ (k as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
            let cx = unit(h) as f64 * n as f64;
            let cy = unit(mix64(h ^ 1)) as f64 * n as f64;
            let r = (0.006 + 0.014 * unit(mix64(h ^ 2)) as f64) * px_per_m;
            let i = ((cy as usize) % n) * n + (cx as usize) % n;
            let tone = 60.0 + 120.0 * unit(mix64(h ^ 3)) + 40.0 * shade[i];
            splat_disc(&mut out, n, cx, cy, r, tone.clamp(10.0, 245.0), 0.9);
            // Highlight on the upper part of the leaf, dark rim underneath.
            splat_disc(
                &mut out,
                n,
                cx,
                cy - 0.35 * r,
                0.45 * r,
                (tone + 45.0).min(250.0),
                0.6,
            );
            splat_disc(&mut out, n, cx, cy + 0.8 * r, 0.25 * r, 20.0, 0.5);
        }
    } else {
        // Blades: thin tapered strokes, mostly vertical, dark and bright.
        let count = (tile * tile * 9000.0) as usize;
        for k in 0..count {
            let h = mix64(seed ^ 0xB1AD ^ (k as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
            let x = unit(h) as f64 * n as f64;
            let y = unit(mix64(h ^ 1)) as f64 * n as f64;
            let len = (0.01 + 0.04 * unit(mix64(h ^ 2)) as f64) * px_per_m;
            let ang = std::f64::consts::FRAC_PI_2 + 0.5 * (unit(mix64(h ^ 3)) as f64 - 0.5) * 2.0;
            let hw = (0.0008 + 0.0012 * unit(mix64(h ^ 4)) as f64) * px_per_m;
            let val = 40.0 + 190.0 * unit(mix64(h ^ 5));
            let q = [x + len * ang.cos(), y - len * ang.sin()];
            splat_stroke(&mut out, n, [x, y], q, hw, val, 0.8);
        }
    }
    out.iter_mut().for_each(|v| *v = v.clamp(0.0, 255.0));
    out
}

fn bake_gravel(n: usize, tile: f64, stone: f64, seed: u64) -> Vec<f32> {
    let cells = ((tile / stone.max(1e-3)).round() as usize).clamp(2, n);
    // One jittered feature point per cell (periodic lattice).
    let pts: Vec<[f32; 2]> = (0..cells * cells)
        .map(|i| {
            let h = hash3(seed, (i % cells) as i64, (i / cells) as i64);
            [unit(h), unit(mix64(h ^ 7))]
        })
        .collect();
    let grain = fbm(n, tile, 0.02, 0.002, 0.7, seed ^ 0x6A4E);
    let scale = cells as f32 / n as f32;
    let mut out = vec![0f32; n * n];
    for y in 0..n {
        let fy = (y as f32 + 0.5) * scale;
        let cy = fy.floor() as i64;
        for x in 0..n {
            let fx = (x as f32 + 0.5) * scale;
            let cx = fx.floor() as i64;
            let (mut d1, mut d2, mut id) = (f32::MAX, f32::MAX, 0usize);
            for oy in -1..=1 {
                for ox in -1..=1 {
                    let gx = cx + ox;
                    let gy = cy + oy;
                    let k = (gy.rem_euclid(cells as i64) as usize) * cells
                        + gx.rem_euclid(cells as i64) as usize;
                    let p = pts[k];
                    let dx = gx as f32 + p[0] - fx;
                    let dy = gy as f32 + p[1] - fy;
                    let d = dx * dx + dy * dy;
                    if d < d1 {
                        d2 = d1;
                        d1 = d;
                        id = k;
                    } else if d < d2 {
                        d2 = d;
                    }
                }
            }
            let (d1, d2) = (d1.sqrt(), d2.sqrt());
            let gap = d2 - d1; // 0 on the cell border
            let tone = 90.0 + 110.0 * unit(mix64(id as u64 ^ seed ^ 0x570E));
            let round = 1.0 - 0.45 * (d1 / 0.8).min(1.0); // darker toward the stone edge
            let v = if gap < 0.08 {
                30.0 + 200.0 * gap
            } else {
                tone * round
            };
            out[y * n + x] = (v + 18.0 * grain[y * n + x]).clamp(0.0, 255.0);
        }
    }
    out
}

fn bake_fine_noise(n: usize, tile: f64, seed: u64) -> Vec<f32> {
    let white: Vec<f32> = (0..n * n)
        .map(|i| unit(hash3(seed, i as i64, 77)))
        .collect();
    let coarse = fbm(n, tile, 0.2, 0.05, 0.6, seed ^ 0xF17E);
    let mut out = vec![0f32; n * n];
    for y in 0..n {
        for x in 0..n {
            // 3×3 binomial smoothing of white noise (wrapped) keeps energy below Nyquist.
            let mut acc = 0.0;
            for (dy, wy) in [(-1i64, 1.0f32), (0, 2.0), (1, 1.0)] {
                for (dx, wx) in [(-1i64, 1.0f32), (0, 2.0), (1, 1.0)] {
                    let yy = (y as i64 + dy).rem_euclid(n as i64) as usize;
                    let xx = (x as i64 + dx).rem_euclid(n as i64) as usize;
                    acc += wy * wx * white[yy * n + xx];
                }
            }
            let v = 128.0 + 220.0 * (acc / 16.0 - 0.5) + 40.0 * coarse[y * n + x];
            out[y * n + x] = v.clamp(0.0, 255.0);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mip_chain_preserves_mean_and_ends_at_one_texel() {
        let t = Texture::procedural(&ProceduralSpec::new(ProceduralKind::Mottled, 1.0, 64, 3));
        assert_eq!(t.level_count(), 7);
        let top = t.sample_texels(0.0, 0.0, 100.0);
        assert!((top - t.mean()).abs() < 1e-3, "{top} vs {}", t.mean());
    }

    #[test]
    fn textures_are_periodic_and_deterministic() {
        for kind in [
            ProceduralKind::Bricks {
                brick: [0.215, 0.065],
                mortar: 0.01,
            },
            ProceduralKind::Grass,
            ProceduralKind::Bush,
            ProceduralKind::Gravel { stone: 0.05 },
            ProceduralKind::FineNoise,
        ] {
            let spec = ProceduralSpec::new(kind.clone(), 1.0, 128, 9);
            let a = Texture::procedural(&spec);
            let b = Texture::procedural(&spec);
            let [w, h] = a.tile_size_m();
            for &(s, t) in &[(0.1f32, 0.2f32), (0.33, 0.71), (0.9, 0.05)] {
                let v = a.sample_m(s, t, 0.0);
                assert_eq!(v, b.sample_m(s, t, 0.0), "{kind:?} deterministic");
                let vp = a.sample_m(s + w as f32, t - h as f32, 0.0);
                assert!((v - vp).abs() < 0.5, "{kind:?} periodic: {v} vs {vp}");
            }
            // Textured: a real spread of grey levels.
            let l0 = &a.levels[0].data;
            let m = a.mean();
            let sd = (l0.iter().map(|v| (v - m) * (v - m)).sum::<f32>() / l0.len() as f32).sqrt();
            assert!(sd > 12.0, "{kind:?} sd {sd}");
            let other = Texture::procedural(&ProceduralSpec { seed: 10, ..spec });
            assert_ne!(
                a.levels[0].data, other.levels[0].data,
                "{kind:?} seed matters"
            );
        }
    }

    #[test]
    fn shared_textures_are_reused_while_alive() {
        let spec = ProceduralSpec::new(ProceduralKind::FineNoise, 1.0, 32, 77);
        let a = Texture::shared(&spec);
        let b = Texture::shared(&spec);
        assert!(std::sync::Arc::ptr_eq(&a, &b));
        let c = Texture::shared(&ProceduralSpec {
            seed: 78,
            ..spec.clone()
        });
        assert!(!std::sync::Arc::ptr_eq(&a, &c));
    }

    #[test]
    fn bilinear_interpolates_between_texel_centres() {
        let t = Texture::from_texels("t", 2, 1, vec![0.0, 100.0], [2.0, 1.0], [1.0; 3]).unwrap();
        assert_eq!(t.sample_texels(0.5, 0.5, 0.0), 0.0);
        assert_eq!(t.sample_texels(1.5, 0.5, 0.0), 100.0);
        assert_eq!(t.sample_texels(1.0, 0.5, 0.0), 50.0);
        assert_eq!(t.sample_texels(2.5, 0.5, 0.0), 0.0); // wraps
        assert!(Texture::from_texels("t", 3, 1, vec![0.0; 3], [1.0, 1.0], [1.0; 3]).is_err());
        assert!(Texture::from_texels("t", 2, 1, vec![0.0; 2], [0.0, 1.0], [1.0; 3]).is_err());
    }

    #[test]
    fn tint_is_luma_normalised() {
        let t = normalise_tint([1.3, 0.88, 0.72]);
        let l = LUMA[0] * t[0] + LUMA[1] * t[1] + LUMA[2] * t[2];
        assert!((l - 1.0).abs() < 1e-6);
        assert_eq!(normalise_tint([0.0; 3]), [1.0; 3]);
    }
}
