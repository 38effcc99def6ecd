//! The ray-cast renderer: every pixel's ray (n×n supersampled) is intersected with the
//! scene's textured rectangles, the nearest hit is shaded by a trilinear, mip-mapped texture
//! lookup, and optional per-frame sensor effects are applied.
//!
//! # Per-frame linearisation (why it is fast)
//! With `d(x, y) = R_wo · ((x − cx)/fx, (y − cy)/fy, 1)` the world ray of pixel (x, y) (its
//! optical-z component is 1, so the ray parameter λ *is* the depth), every plane quantity the
//! renderer needs is affine in (x, y): `N = n·d`, `A = ŝ·d`, `B = t̂·d`. With `h = n·(o − c)`
//! the hit depth is `λ = h/N`, so the inverse depth `N/h` is affine too and the nearest
//! surface is the one with the largest positive inverse depth; bounds are tested without a
//! division as `(s_min − s_c)·(N/h) ≤ A ≤ (s_max − s_c)·(N/h)` (s_c = ŝ·(c − o)). Only the
//! winner pays one division: `s = s_c + λA`, `t = t_c + λB`.
//!
//! # Anti-aliasing
//! (1) adaptive n×n regular supersampling: the visible surface is determined at every pixel
//! corner; a pixel whose four corners see the same surface is shaded once at its centre with
//! the whole-pixel footprint (the texture prefilter does the integration), a pixel on a
//! geometric edge (silhouette, wall/floor seam, horizon) averages n×n rays; (2) trilinear mip-mapping with
//! the level of detail from the analytic footprint: `∂s/∂x = λ (A_x − (s − s_c) N_x / h)` (and
//! likewise for t and y), `lod = log2(max(|∂(u,v)/∂x|, |∂(u,v)/∂y|) / n)` in level-0 texels
//! (isotropic, so grazing floors blur rather than alias).
//!
//! # Culling
//! Each finite rectangle is clipped to the near plane, projected, and binned into 16×16-pixel
//! tiles by its screen bounding box; a pixel only tests the surfaces of its tile. Corrugated
//! walls of hundreds of facets therefore cost little more than a flat wall.
//!
//! # Effects (seeded, per frame)
//! Pose jitter (Gaussian position/angle offsets), brightness flicker `I' = g·I + b` with
//! `g ~ N(1, σ_g)`, `b ~ N(0, σ_b)`, and i.i.d. Gaussian sensor noise `N(0, σ_n)` per pixel,
//! clamped to 0..255. The random stream of frame k depends only on (seed, k), so frames
//! render identically in any order.

use std::sync::{Arc, OnceLock};

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scene::{CameraPose, Scene};
use super::texture::{Texture, mix64};
use crate::camera::{Intrinsics, IntrinsicsError};
use crate::vision::GreyImage;

/// Why a renderer cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("bad intrinsics: {0}")]
    Intrinsics(#[from] IntrinsicsError),
    #[error("image {0}x{1} is too large for the renderer (max 8192 per side)")]
    TooLarge(u32, u32),
    #[error("supersampling factor {0} must be 1..=4")]
    Supersample(u32),
    #[error("scene has {0} surfaces; at most 65535 are supported")]
    TooManySurfaces(usize),
}

/// Per-frame sensor and motion effects (all zero = a clean render).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Effects {
    /// Gaussian sensor noise σ (grey levels, 0..255 scale).
    pub noise_sigma: f32,
    /// Flicker: gain ~ N(1, gain_sigma) per frame.
    pub gain_sigma: f32,
    /// Flicker: offset ~ N(0, offset_sigma) grey levels per frame.
    pub offset_sigma: f32,
    /// Pose jitter: position offset σ per axis (m).
    pub jitter_position_sigma: f64,
    /// Pose jitter: yaw/pitch/roll offset σ (rad).
    pub jitter_angle_sigma: f64,
    pub seed: u64,
}

impl Default for Effects {
    fn default() -> Self {
        Self {
            noise_sigma: 0.0,
            gain_sigma: 0.0,
            offset_sigma: 0.0,
            jitter_position_sigma: 0.0,
            jitter_angle_sigma: 0.0,
            seed: 0,
        }
    }
}

impl Effects {
    pub fn is_clean(&self) -> bool {
        self.noise_sigma == 0.0
            && self.gain_sigma == 0.0
            && self.offset_sigma == 0.0
            && self.jitter_position_sigma == 0.0
            && self.jitter_angle_sigma == 0.0
    }
}

/// What a frame was actually rendered with (after jitter and flicker draws).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameInfo {
    pub frame_index: u64,
    /// The pose the image shows (requested pose plus jitter).
    pub pose: CameraPose,
    pub gain: f32,
    pub offset: f32,
}

/// A surface linearised for the current pose (see the module docs), f32 for speed.
#[derive(Clone, Copy, Debug, Default)]
struct Prep {
    // Affine coefficients c0 + cx·x + cy·y for N·(1/h) (inverse depth), A and B.
    inv: [f32; 3],
    a: [f32; 3],
    b: [f32; 3],
    s_lo: f32,
    s_hi: f32,
    t_lo: f32,
    t_hi: f32,
    /// s_c + texture offset, t_c + texture offset.
    s_base: f32,
    t_base: f32,
    tpm: [f32; 2],
    shade: f32,
    tex: u16,
}

const TILE: usize = 16;
/// Near clipping distance (m).
const NEAR: f64 = 0.01;

/// The renderer. Owns its scene (textures are shared `Arc`s, so clones of a scene are cheap)
/// and all per-frame scratch; `render` does not allocate after the first frame.
pub struct Renderer {
    scene: Scene,
    k: Intrinsics,
    supersample: u32,
    effects: Effects,
    next_frame: u64,
    textures: Vec<Arc<Texture>>,
    surface_tex: Vec<u16>,
    prep: Vec<Prep>,
    tiles: Vec<Vec<u16>>,
    tiles_x: usize,
    tiles_y: usize,
    rgb_acc: Vec<f32>,
    tints: Vec<[f32; 3]>,
}

impl Renderer {
    /// A renderer with 2×2 supersampling and no effects.
    pub fn new(scene: Scene, k: Intrinsics) -> Result<Renderer, RenderError> {
        k.validate()?;
        if k.width > 8192 || k.height > 8192 {
            return Err(RenderError::TooLarge(k.width, k.height));
        }
        let mut r = Renderer {
            scene: Scene::new(0.0),
            k,
            supersample: 2,
            effects: Effects::default(),
            next_frame: 0,
            textures: Vec::new(),
            surface_tex: Vec::new(),
            prep: Vec::new(),
            tiles: Vec::new(),
            tiles_x: 0,
            tiles_y: 0,
            rgb_acc: Vec::new(),
            tints: Vec::new(),
        };
        r.set_scene(scene)?;
        Ok(r)
    }

    /// Replaces the scene (re-indexes textures).
    pub fn set_scene(&mut self, scene: Scene) -> Result<(), RenderError> {
        if scene.surfaces.len() > u16::MAX as usize {
            return Err(RenderError::TooManySurfaces(scene.surfaces.len()));
        }
        self.textures.clear();
        self.surface_tex.clear();
        for s in &scene.surfaces {
            let idx = match self
                .textures
                .iter()
                .position(|t| Arc::ptr_eq(t, &s.texture))
            {
                Some(i) => i,
                None => {
                    self.textures.push(s.texture.clone());
                    self.textures.len() - 1
                }
            };
            self.surface_tex.push(idx as u16);
        }
        self.tints = self.textures.iter().map(|t| t.tint()).collect();
        self.scene = scene;
        Ok(())
    }

    /// Sets the supersampling factor n (n×n rays per pixel, 1..=4).
    pub fn set_supersample(&mut self, n: u32) -> Result<(), RenderError> {
        if !(1..=4).contains(&n) {
            return Err(RenderError::Supersample(n));
        }
        self.supersample = n;
        Ok(())
    }

    pub fn with_supersample(mut self, n: u32) -> Result<Self, RenderError> {
        self.set_supersample(n)?;
        Ok(self)
    }

    pub fn with_effects(mut self, e: Effects) -> Self {
        self.effects = e;
        self
    }

    pub fn effects(&self) -> &Effects {
        &self.effects
    }

    /// The index the next `render` call will use for its effect draws.
    pub fn set_frame_index(&mut self, k: u64) {
        self.next_frame = k;
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.k
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn supersample(&self) -> u32 {
        self.supersample
    }

    /// Renders the next frame with the configured effects into `out` (resized to W×H, no
    /// allocation in steady state) and advances the frame index.
    pub fn render(&mut self, pose: &CameraPose, out: &mut GreyImage) -> FrameInfo {
        let info = self.draw_effects(pose);
        self.next_frame += 1;
        self.render_core::<false>(&info.pose, out);
        if !self.effects.is_clean() {
            let noise_seed = mix64(self.effects.seed ^ mix64(info.frame_index ^ 0xC0FFEE));
            apply_intensity(
                &mut out.data,
                info.gain,
                info.offset,
                self.effects.noise_sigma,
                noise_seed,
            );
        }
        info
    }

    /// Renders without any effects (exact pose, no noise); does not advance the frame index.
    pub fn render_clean(&mut self, pose: &CameraPose, out: &mut GreyImage) {
        self.render_core::<false>(pose, out);
    }

    /// Renders the next frame as packed RGB8 (`3·W·H` bytes, row-major, step = 3·W) with tinted
    /// textures (tints have luma 1, so BT.601 luma of the result ≈ the grey render). Effects
    /// as in [`Renderer::render`] (noise independent per channel); advances the frame index.
    pub fn render_rgb8(&mut self, pose: &CameraPose, out: &mut Vec<u8>) -> FrameInfo {
        let info = self.draw_effects(pose);
        self.next_frame += 1;
        let mut grey = GreyImage::default();
        std::mem::swap(&mut grey.data, &mut self.rgb_acc);
        self.render_core::<true>(&info.pose, &mut grey);
        std::mem::swap(&mut grey.data, &mut self.rgb_acc);
        if !self.effects.is_clean() {
            let noise_seed = mix64(self.effects.seed ^ mix64(info.frame_index ^ 0xC0FFEE));
            apply_intensity(
                &mut self.rgb_acc,
                info.gain,
                info.offset,
                self.effects.noise_sigma,
                noise_seed,
            );
        }
        out.clear();
        out.extend(
            self.rgb_acc
                .iter()
                .map(|&v| v.round().clamp(0.0, 255.0) as u8),
        );
        info
    }

    fn draw_effects(&self, pose: &CameraPose) -> FrameInfo {
        let frame_index = self.next_frame;
        let e = &self.effects;
        if e.is_clean() {
            return FrameInfo {
                frame_index,
                pose: *pose,
                gain: 1.0,
                offset: 0.0,
            };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(mix64(e.seed ^ mix64(frame_index)));
        let mut n = || gaussian(&mut rng);
        let dp = Vector3::new(n(), n(), n()) * e.jitter_position_sigma;
        let (a, b, c) = (n(), n(), n());
        let pose = pose.perturbed(
            dp,
            a * e.jitter_angle_sigma,
            b * e.jitter_angle_sigma,
            c * e.jitter_angle_sigma,
        );
        let gain = 1.0 + e.gain_sigma * n() as f32;
        let offset = e.offset_sigma * n() as f32;
        FrameInfo {
            frame_index,
            pose,
            gain,
            offset,
        }
    }

    /// Linearises every surface for `pose` and bins finite ones into tiles.
    fn prepare(&mut self, pose: &CameraPose) {
        let k = self.k;
        let (w, h) = (k.width as usize, k.height as usize);
        self.tiles_x = w.div_ceil(TILE);
        self.tiles_y = h.div_ceil(TILE);
        let nt = self.tiles_x * self.tiles_y;
        if self.tiles.len() < nt {
            self.tiles.resize_with(nt, Vec::new);
        }
        self.tiles.iter_mut().for_each(|t| t.clear());
        self.prep.clear();

        let r = pose.rotation_optical();
        let c = pose.position;
        // d(x, y) = d0 + x·dx + y·dy
        let dx = r.column(0) / k.fx;
        let dy = r.column(1) / k.fy;
        let d0 = r.column(2) - dx * k.cx - dy * k.cy;
        let rt = r.transpose();
        for (i, s) in self.scene.surfaces.iter().enumerate() {
            let n = s.normal();
            let hh = n.dot(&(s.origin - c));
            if hh.abs() < 1e-9 {
                continue; // camera in the plane: the surface is seen edge-on
            }
            let ih = 1.0 / hh;
            let aff = |v: &Vector3<f64>, scale: f64| -> [f32; 3] {
                [
                    (v.dot(&d0) * scale) as f32,
                    (v.dot(&dx) * scale) as f32,
                    (v.dot(&dy) * scale) as f32,
                ]
            };
            let rel = c - s.origin;
            let s_c = s.s_axis.dot(&rel);
            let t_c = s.t_axis.dot(&rel);
            let tex = self.surface_tex[i];
            let tpm = self.textures[tex as usize].texels_per_metre();
            let p = Prep {
                inv: aff(&n, ih),
                a: aff(&s.s_axis, 1.0),
                b: aff(&s.t_axis, 1.0),
                s_lo: clamp_f32(s.s_range[0] - s_c),
                s_hi: clamp_f32(s.s_range[1] - s_c),
                t_lo: clamp_f32(s.t_range[0] - t_c),
                t_hi: clamp_f32(s.t_range[1] - t_c),
                s_base: (s_c + s.tex_offset[0]) as f32,
                t_base: (t_c + s.tex_offset[1]) as f32,
                tpm,
                shade: s.shade,
                tex,
            };
            // Screen bounding box (pixels) of the near-clipped rectangle.
            let bbox = match s.corners() {
                None => Some((0.0, w as f64, 0.0, h as f64)),
                Some(corners) => {
                    let cam: Vec<Vector3<f64>> = corners.iter().map(|q| rt * (q - c)).collect();
                    clip_project_bbox(&cam, &k)
                }
            };
            let Some((x0, x1, y0, y1)) = bbox else {
                continue;
            };
            let tx0 = ((x0 - 1.5).max(0.0) as usize / TILE).min(self.tiles_x);
            let tx1 = (((x1 + 1.5).max(0.0) as usize) / TILE).min(self.tiles_x - 1);
            let ty0 = ((y0 - 1.5).max(0.0) as usize / TILE).min(self.tiles_y);
            let ty1 = (((y1 + 1.5).max(0.0) as usize) / TILE).min(self.tiles_y - 1);
            if x1 < -1.5 || y1 < -1.5 || x0 > w as f64 + 1.5 || y0 > h as f64 + 1.5 {
                continue;
            }
            let pi = self.prep.len() as u16;
            self.prep.push(p);
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    self.tiles[ty * self.tiles_x + tx].push(pi);
                }
            }
        }
    }

    fn render_core<const RGB: bool>(&mut self, pose: &CameraPose, out: &mut GreyImage) {
        self.prepare(pose);
        let (w, h) = (self.k.width as usize, self.k.height as usize);
        out.width = w;
        out.height = h;
        let ch = if RGB { 3 } else { 1 };
        out.data.resize(w * h * ch, 0.0);
        let n = self.supersample as usize;
        let inv_n = 1.0 / n as f32;
        let lod_bias = (n as f32).log2();
        let weight = inv_n * inv_n;
        let mut offsets = [0f32; 4];
        for (i, o) in offsets.iter_mut().enumerate().take(n) {
            *o = (i as f32 + 0.5) * inv_n - 0.5;
        }
        let offsets = &offsets[..n];
        let bg = if RGB {
            self.scene.background_rgb
        } else {
            [self.scene.background; 3]
        };
        let inv_near = (1.0 / NEAR) as f32;
        let textures = &self.textures;
        let tints = &self.tints;
        let mut cand: Vec<Prep> = Vec::with_capacity(16);
        // Visible surface (index into `cand`, NONE = background) at the tile's pixel corners.
        const NONE: u16 = u16::MAX;
        let mut ids = [NONE; (TILE + 1) * (TILE + 1)];
        for ty in 0..self.tiles_y {
            for tx in 0..self.tiles_x {
                cand.clear();
                cand.extend(
                    self.tiles[ty * self.tiles_x + tx]
                        .iter()
                        .map(|&i| self.prep[i as usize]),
                );
                let (x_lo, y_lo) = (tx * TILE, ty * TILE);
                let tw = TILE.min(w - x_lo);
                let th = TILE.min(h - y_lo);
                // Tile-level culling from the four tile corners (every quantity is affine in
                // the pixel position, and a near-clipped rectangle projects convexly):
                // a plane whose inverse depth is ≤ 0 at all four corners is not visible in the
                // tile; a surface covering all four corners and nearer than every other one at
                // all four corners is the only surface seen in the whole tile.
                let corners = [
                    (x_lo as i32 as f32 - 0.5, y_lo as i32 as f32 - 0.5),
                    ((x_lo + tw) as i32 as f32 - 0.5, y_lo as i32 as f32 - 0.5),
                    (x_lo as i32 as f32 - 0.5, (y_lo + th) as i32 as f32 - 0.5),
                    (
                        (x_lo + tw) as i32 as f32 - 0.5,
                        (y_lo + th) as i32 as f32 - 0.5,
                    ),
                ];
                let inv_at = |p: &Prep, (x, y): (f32, f32)| p.inv[0] + p.inv[1] * x + p.inv[2] * y;
                cand.retain(|p| corners.iter().any(|&c| inv_at(p, c) > 0.0));
                let sole = cand.iter().position(|p| {
                    corners.iter().all(|&(x, y)| {
                        let inv = inv_at(p, (x, y));
                        let a = p.a[0] + p.a[1] * x + p.a[2] * y;
                        let b = p.b[0] + p.b[1] * x + p.b[2] * y;
                        inv > 0.0
                            && inv <= inv_near
                            && a >= p.s_lo * inv
                            && a <= p.s_hi * inv
                            && b >= p.t_lo * inv
                            && b <= p.t_hi * inv
                    })
                });
                let sole = sole.filter(|&c| {
                    cand.iter().enumerate().all(|(o, q)| {
                        o == c
                            || corners
                                .iter()
                                .all(|&xy| inv_at(&cand[c], xy) > inv_at(q, xy))
                    })
                });
                if let Some(c) = sole {
                    ids.fill(c as u16);
                } else {
                    // Adaptive supersampling: a pixel whose four corners see the same surface
                    // is shaded once at its centre with the whole-pixel footprint (the mip
                    // filter integrates the texture); pixels on a geometric edge get n×n rays.
                    for cj in 0..=th {
                        let y = (y_lo + cj) as i32 as f32 - 0.5;
                        for ci in 0..=tw {
                            let x = (x_lo + ci) as i32 as f32 - 0.5;
                            ids[cj * (TILE + 1) + ci] = match visible(&cand, x, y, inv_near) {
                                Some((c, ..)) => c as u16,
                                None => NONE,
                            };
                        }
                    }
                }
                const MIXED: u16 = u16::MAX - 1;
                let mut row_id = [MIXED; TILE];
                for j in 0..th {
                    let py = y_lo + j;
                    let yc = py as i32 as f32;
                    for (i, r) in row_id.iter_mut().enumerate().take(tw) {
                        let c = ids[j * (TILE + 1) + i];
                        let same = c == ids[j * (TILE + 1) + i + 1]
                            && c == ids[(j + 1) * (TILE + 1) + i]
                            && c == ids[(j + 1) * (TILE + 1) + i + 1];
                        *r = if same { c } else { MIXED };
                    }
                    let row = &mut out.data[(py * w + x_lo) * ch..(py * w + x_lo + tw) * ch];
                    let mut i = 0;
                    while i < tw {
                        let c = row_id[i];
                        let mut e = i + 1;
                        while e < tw && row_id[e] == c {
                            e += 1;
                        }
                        match c {
                            NONE => {
                                for px in i..e {
                                    row[px * ch..px * ch + ch].copy_from_slice(&bg[..ch]);
                                }
                            }
                            MIXED => {
                                for px in i..e {
                                    let xc = (x_lo + px) as i32 as f32;
                                    let mut acc = [0f32; 3];
                                    for &oy in offsets {
                                        for &ox in offsets {
                                            match visible(&cand, xc + ox, yc + oy, inv_near) {
                                                None => {
                                                    for k in 0..3 {
                                                        acc[k] += bg[k] * weight;
                                                    }
                                                }
                                                Some((c, inv, a, b)) => {
                                                    let p = &cand[c];
                                                    let v = shade(
                                                        p,
                                                        &textures[p.tex as usize],
                                                        inv,
                                                        a,
                                                        b,
                                                        lod_bias,
                                                    );
                                                    add_value::<RGB>(
                                                        &mut acc,
                                                        v * weight,
                                                        &tints[p.tex as usize],
                                                    );
                                                }
                                            }
                                        }
                                    }
                                    row[px * ch..px * ch + ch].copy_from_slice(&acc[..ch]);
                                }
                            }
                            c => {
                                // A run of pixels fully inside one surface: one centre ray
                                // each, plane coefficients stepped incrementally, the level
                                // of detail interpolated linearly between the run's ends
                                // (exact at both; lod varies slowly along a row of a plane).
                                let p = &cand[c as usize];
                                let tex = &*textures[p.tex as usize];
                                let tint = tints[p.tex as usize];
                                let x0 = (x_lo + i) as i32 as f32;
                                let last = (e - i - 1) as i32 as f32;
                                let mut inv = p.inv[0] + p.inv[1] * x0 + p.inv[2] * yc;
                                let mut a = p.a[0] + p.a[1] * x0 + p.a[2] * yc;
                                let mut b = p.b[0] + p.b[1] * x0 + p.b[2] * yc;
                                let lod0 = lod_of(p, inv, a, b, 0.0);
                                let lod1 = lod_of(
                                    p,
                                    inv + p.inv[1] * last,
                                    a + p.a[1] * last,
                                    b + p.b[1] * last,
                                    0.0,
                                );
                                let dlod = if e - i > 1 { (lod1 - lod0) / last } else { 0.0 };
                                let mut lod = lod0;
                                for px in i..e {
                                    let v = if inv > 0.0 {
                                        shade_at(p, tex, inv, a, b, lod)
                                    } else {
                                        bg[0]
                                    };
                                    if RGB {
                                        for k in 0..3 {
                                            row[px * 3 + k] = v * tint[k];
                                        }
                                    } else {
                                        row[px] = v;
                                    }
                                    inv += p.inv[1];
                                    a += p.a[1];
                                    b += p.b[1];
                                    lod += dlod;
                                }
                            }
                        }
                        i = e;
                    }
                }
            }
        }
    }
}

#[inline(always)]
fn add_value<const RGB: bool>(acc: &mut [f32; 3], v: f32, tint: &[f32; 3]) {
    if RGB {
        acc[0] += v * tint[0];
        acc[1] += v * tint[1];
        acc[2] += v * tint[2];
    } else {
        acc[0] += v;
    }
}

/// The nearest candidate hit by the ray of image point (x, y): (index, inverse depth, A, B).
#[inline(always)]
fn visible(cand: &[Prep], x: f32, y: f32, inv_near: f32) -> Option<(usize, f32, f32, f32)> {
    let mut best_inv = 0f32;
    let mut best: Option<(usize, f32, f32, f32)> = None;
    for (ci, p) in cand.iter().enumerate() {
        let inv = p.inv[0] + p.inv[1] * x + p.inv[2] * y;
        if inv <= best_inv || inv > inv_near {
            continue;
        }
        let a = p.a[0] + p.a[1] * x + p.a[2] * y;
        if a < p.s_lo * inv || a > p.s_hi * inv {
            continue;
        }
        let b = p.b[0] + p.b[1] * x + p.b[2] * y;
        if b < p.t_lo * inv || b > p.t_hi * inv {
            continue;
        }
        best_inv = inv;
        best = Some((ci, inv, a, b));
    }
    best
}

/// The shaded texture value of a hit (inverse depth `inv`, plane terms A, B at the sample).
#[inline(always)]
fn shade(p: &Prep, tex: &Texture, inv: f32, a: f32, b: f32, lod_bias: f32) -> f32 {
    shade_at(p, tex, inv, a, b, lod_of(p, inv, a, b, lod_bias))
}

/// Level of detail of a hit: footprint per the module docs, ∂s/∂x = λ (A_x − σ N_x/h) with
/// σ = s − s_c, in level-0 texels; minus `lod_bias` (log2 of the supersampling factor).
#[inline(always)]
fn lod_of(p: &Prep, inv: f32, a: f32, b: f32, lod_bias: f32) -> f32 {
    let lambda = 1.0 / inv;
    let sig = a * lambda;
    let tau = b * lambda;
    let nx = p.inv[1] * lambda;
    let ny = p.inv[2] * lambda;
    let dsx = (lambda * p.a[1] - sig * nx) * p.tpm[0];
    let dtx = (lambda * p.b[1] - tau * nx) * p.tpm[1];
    let dsy = (lambda * p.a[2] - sig * ny) * p.tpm[0];
    let dty = (lambda * p.b[2] - tau * ny) * p.tpm[1];
    let rho2 = (dsx * dsx + dtx * dtx).max(dsy * dsy + dty * dty);
    0.5 * fast_log2(rho2) - lod_bias
}

/// The texture value at a hit for a given level of detail.
#[inline(always)]
fn shade_at(p: &Prep, tex: &Texture, inv: f32, a: f32, b: f32, lod: f32) -> f32 {
    let lambda = 1.0 / inv;
    tex.sample_texels(
        (p.s_base + a * lambda) * p.tpm[0],
        (p.t_base + b * lambda) * p.tpm[1],
        lod,
    ) * p.shade
}

fn clamp_f32(v: f64) -> f32 {
    v.clamp(-1e30, 1e30) as f32
}

/// Clips a camera-frame polygon to z ≥ NEAR (Sutherland–Hodgman), projects it and returns its
/// pixel bounding box; `None` when it lies entirely behind the near plane.
fn clip_project_bbox(poly: &[Vector3<f64>], k: &Intrinsics) -> Option<(f64, f64, f64, f64)> {
    let mut bb = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut any = false;
    let mut add = |p: &Vector3<f64>| {
        let x = k.cx + k.fx * p.x / p.z;
        let y = k.cy + k.fy * p.y / p.z;
        bb.0 = bb.0.min(x);
        bb.1 = bb.1.max(x);
        bb.2 = bb.2.min(y);
        bb.3 = bb.3.max(y);
        any = true;
    };
    let n = poly.len();
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        let ina = a.z >= NEAR;
        let inb = b.z >= NEAR;
        if ina {
            add(&a);
        }
        if ina != inb {
            let t = (NEAR - a.z) / (b.z - a.z);
            add(&(a + (b - a) * t));
        }
    }
    if !any {
        return None;
    }
    let lim = 1e7;
    Some((bb.0.max(-lim), bb.1.min(lim), bb.2.max(-lim), bb.3.min(lim)))
}

/// log2 with a quadratic mantissa fit (|error| < 0.01): plenty for a mip level of detail.
#[inline]
fn fast_log2(x: f32) -> f32 {
    if !(x > 1e-30) {
        return -100.0;
    }
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xFF) as i32 - 127;
    let m = f32::from_bits((bits & 0x007F_FFFF) | 0x3F80_0000) - 1.0; // [0, 1)
    e as f32 + m * (1.346_6 - 0.346_6 * m)
}

/// A standard normal draw (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// 65536 standard-normal values (Box–Muller from a fixed seed, renormalised to exactly zero
/// mean and unit variance) indexed by 16 random bits: per-pixel noise at ~1 ns a pixel.
fn normal_table() -> &'static [f32] {
    static T: OnceLock<Vec<f32>> = OnceLock::new();
    T.get_or_init(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(0x6E6F_6973_65);
        let mut v: Vec<f64> = (0..65536).map(|_| gaussian(&mut rng)).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt();
        v.iter_mut().for_each(|x| *x = (*x - m) / sd);
        v.into_iter().map(|x| x as f32).collect()
    })
}

/// `I ← clamp(g·I + b + σ·N(0,1), 0, 255)` with a xorshift64* stream seeded by `seed`.
fn apply_intensity(data: &mut [f32], gain: f32, offset: f32, sigma: f32, seed: u64) {
    let table = normal_table();
    let mut state = seed | 1;
    let mut bits = 0u64;
    let mut left = 0;
    for v in data.iter_mut() {
        let mut x = gain * *v + offset;
        if sigma > 0.0 {
            if left == 0 {
                state ^= state >> 12;
                state ^= state << 25;
                state ^= state >> 27;
                bits = state.wrapping_mul(0x2545_F491_4F6C_DD1D);
                left = 4;
            }
            x += sigma * table[(bits & 0xFFFF) as usize];
            bits >>= 16;
            left -= 1;
        }
        *v = x.clamp(0.0, 255.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::texture::{ProceduralKind, ProceduralSpec};

    fn k() -> Intrinsics {
        Intrinsics {
            width: 64,
            height: 48,
            fx: 60.0,
            fy: 60.0,
            cx: 31.5,
            cy: 23.5,
            distortion: crate::camera::Distortion::None,
        }
    }

    fn wall_scene(kind: ProceduralKind) -> Scene {
        let t = Arc::new(Texture::procedural(&ProceduralSpec::new(kind, 1.0, 256, 5)));
        let mut s = Scene::new(10.0);
        s.add_wall(3.0, 0.0, 50.0, [-20.0, 20.0], t);
        s
    }

    #[test]
    fn fast_log2_is_close() {
        for &x in &[1e-6f32, 0.3, 1.0, 1.5, 7.0, 1e5] {
            assert!((fast_log2(x) - x.log2()).abs() < 0.01, "{x}");
        }
    }

    #[test]
    fn pixel_matches_direct_ray_cast() {
        // The linearised per-frame path must agree with the f64 scene ray cast.
        let scene = wall_scene(ProceduralKind::Checker { square: 0.25 });
        let mut r = Renderer::new(scene.clone(), k())
            .unwrap()
            .with_supersample(1)
            .unwrap();
        let pose = CameraPose::new(0.0, 0.1, 1.0, 0.1, 0.05, 0.02);
        let mut img = GreyImage::default();
        r.render_clean(&pose, &mut img);
        let kk = k();
        let mut agree = 0;
        for y in 0..48 {
            for x in 0..64 {
                let d = pose.pixel_ray(&kk, x as f64, y as f64);
                let h = scene.cast(&pose.position, &d).unwrap();
                let s = &scene.surfaces[h.surface];
                let tex = &s.texture;
                let [ts, tt] = tex.tile_size_m();
                let u = (h.s + s.tex_offset[0]).rem_euclid(ts) / ts;
                let v = (h.t + s.tex_offset[1]).rem_euclid(tt) / tt;
                // Away from checker edges the value is the square's grey.
                let sq = 2.0 * (ts / 0.25) / 2.0; // squares per tile
                let (fu, fv) = ((u * sq).fract(), (v * sq).fract());
                if fu.min(1.0 - fu) > 0.3 && fv.min(1.0 - fv) > 0.3 {
                    let want = if ((u * sq).floor() as i64 + (v * sq).floor() as i64) % 2 == 0 {
                        200.0
                    } else {
                        50.0
                    };
                    assert!(
                        (img.get(x, y) - want).abs() < 2.0,
                        "({x},{y}) {} vs {want}",
                        img.get(x, y)
                    );
                    agree += 1;
                }
            }
        }
        assert!(agree > 200, "{agree}");
    }

    #[test]
    fn background_where_nothing_is_hit_and_no_allocation_growth() {
        let scene = wall_scene(ProceduralKind::FineNoise);
        let mut r = Renderer::new(scene, k()).unwrap();
        let mut img = GreyImage::default();
        // Looking away from the wall: all background.
        r.render_clean(
            &CameraPose::new(0.0, 0.0, 1.0, std::f64::consts::PI, 0.0, 0.0),
            &mut img,
        );
        assert!(img.data.iter().all(|&v| v == 10.0));
        let cap = img.data.capacity();
        let ptr = img.data.as_ptr();
        r.render_clean(&CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), &mut img);
        assert_eq!((cap, ptr), (img.data.capacity(), img.data.as_ptr()));
        assert!(Renderer::new(Scene::default(), Intrinsics { fx: -1.0, ..k() }).is_err());
        assert!(
            Renderer::new(Scene::default(), k())
                .unwrap()
                .with_supersample(9)
                .is_err()
        );
    }

    #[test]
    fn rgb_luma_matches_grey() {
        let scene = wall_scene(ProceduralKind::Mottled);
        let mut r = Renderer::new(scene, k()).unwrap();
        let pose = CameraPose::new(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
        let mut g = GreyImage::default();
        r.render_clean(&pose, &mut g);
        let mut rgb = Vec::new();
        r.render_rgb8(&pose, &mut rgb);
        assert_eq!(rgb.len(), 64 * 48 * 3);
        let mut err = 0.0f64;
        for i in 0..64 * 48 {
            let l = 0.299 * rgb[3 * i] as f32
                + 0.587 * rgb[3 * i + 1] as f32
                + 0.114 * rgb[3 * i + 2] as f32;
            err += (l - g.data[i]).abs() as f64;
        }
        assert!(
            err / (64.0 * 48.0) < 3.0,
            "mean |luma − grey| = {}",
            err / 3072.0
        );
    }
}
