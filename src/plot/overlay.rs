//! The debug overlay: what the pipeline made of a frame, drawn onto the frame so that a person
//! can read it (the node's `~/debug_image`, `ros::debug_image`).
//!
//! | what | how |
//! |---|---|
//! | flow | one arrow per ~`min(W, H)/16` px cell (24…64 px), taken from the grid; cyan on a dark outline when tracked, a small orange × where the grid point was not tracked or was rejected. Lengths are ×`scale` (stated in the text box; a 1-2-5 step chosen so that the median arrow is about half a cell), capped at one cell |
//! | FOE | the sign-count FOE (`Estimate::foe`): red cross when valid, yellow when not |
//! | heading | the whole-field estimator's translational FOE (`FieldEstimate::heading_x/y`): a magenta circle |
//! | off-image | a FOE or heading outside the image: an arrow of its colour at the border, pointing toward it |
//! | patches | the divergence patches: green when used, grey when rejected |
//! | text | top left, on a dark box: τ the law acted on and its source (and the stand-off estimate Z), state · reason, FOE and heading status, valid vectors and the arrow scale, the frame's warning |
//!
//! Everything scales with the image size and is clipped to it: non-finite or enormous
//! coordinates, missing fields and images of any size (1×1 included) draw what they can and
//! never panic. Text is rasterised from the bundled DejaVu Sans with `ab_glyph` (anti-aliased,
//! with τ and ·), the font parsed once.

use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};

use crate::control::command::{Command, TauSource};
use crate::estimator::types::{Estimate, FoeStatus, Validity};
use crate::pipeline::FrameImage;
use crate::vision::flow::FlowField;

pub type Rgb = [u8; 3];

/// The overlay's colours (the README's legend).
pub mod colour {
    use super::Rgb;
    /// A tracked (valid) flow vector.
    pub const FLOW: Rgb = [0, 230, 255];
    /// A grid point not tracked or rejected by LK.
    pub const REJECTED: Rgb = [255, 120, 0];
    /// A valid FOE.
    pub const FOE: Rgb = [255, 30, 30];
    /// An FOE that is not valid (status in the text box).
    pub const FOE_INVALID: Rgb = [255, 220, 0];
    /// The whole-field estimator's translational FOE (heading).
    pub const HEADING: Rgb = [255, 0, 255];
    pub const PATCH_USED: Rgb = [40, 255, 40];
    pub const PATCH_REJECTED: Rgb = [160, 160, 160];
    /// Outline under every line, for contrast on bright texture.
    pub const OUTLINE: Rgb = [0, 0, 0];
    pub const TEXT: Rgb = [255, 255, 255];
    pub const WARNING: Rgb = [255, 220, 0];
}

/// What to draw: any part may be missing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Overlay<'a> {
    pub estimate: Option<&'a Estimate>,
    /// The grid flow of the frame (drawn only when it lies inside the image).
    pub flow: Option<&'a FlowField>,
    /// The command the frame produced (τ, its source, state, reason).
    pub command: Option<&'a Command>,
    /// The frame's warning, if any (the last text line).
    pub warning: Option<&'a str>,
}

/// A point the overlay marks: inside the image, or off it with an arrow at the border.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Marker {
    Inside {
        x: f64,
        y: f64,
    },
    /// Off the image: the arrow's tip (on the border, pointing outward toward the point).
    Border {
        tip_x: f64,
        tip_y: f64,
    },
}

/// What [`draw`] drew (for tests and the text box).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Drawn {
    /// Arrows of tracked vectors, and × marks of untracked/rejected grid points.
    pub arrows: usize,
    pub rejected: usize,
    /// Arrow length per pixel of flow (NaN when no arrow was drawn).
    pub arrow_scale: f64,
    pub foe: Option<Marker>,
    pub heading: Option<Marker>,
    pub patches: usize,
    /// The text box (x0, y0, x1, y1), inclusive pixel bounds, and the lines drawn in it.
    pub text_box: Option<(i64, i64, i64, i64)>,
    pub text_lines: Vec<String>,
}

/// An rgb8 canvas.
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Canvas {
    /// A canvas of one colour (`None` for an empty size).
    pub fn filled(width: u32, height: u32, c: Rgb) -> Option<Self> {
        let n = (width as usize)
            .checked_mul(height as usize)?
            .checked_mul(3)?;
        if n == 0 {
            return None;
        }
        let mut data = vec![0u8; n];
        for p in data.chunks_exact_mut(3) {
            p.copy_from_slice(&c);
        }
        Some(Self {
            width,
            height,
            data,
        })
    }

    /// The frame as rgb8: colour encodings keep their colour, every other encoding the library
    /// decodes ([`crate::vision::decode`]) shows as grey; undecodable frames give mid-grey
    /// (`None` when the header claims more pixels than the data has bytes, beyond 1 MP: a
    /// bogus size must not allocate gigabytes).
    pub fn from_frame(img: &FrameImage) -> Option<Self> {
        match img {
            FrameImage::Raw {
                width,
                height,
                encoding,
                is_bigendian,
                step,
                data,
            } => {
                let (w, h, step) = (*width as usize, *height as usize, *step as usize);
                if w.saturating_mul(h) > data.len().max(1 << 20) {
                    return None;
                }
                let mut out = Self::filled(*width, *height, [128; 3])?;
                let bpp = match *encoding {
                    "rgb8" | "bgr8" => 3,
                    "rgba8" | "bgra8" => 4,
                    _ => 0,
                };
                if bpp > 0 {
                    let need = step.checked_mul(h - 1).and_then(|n| n.checked_add(w * bpp));
                    if step >= w * bpp && need.is_some_and(|n| data.len() >= n) {
                        let bgr = encoding.starts_with("bgr");
                        for y in 0..h {
                            let row = &data[y * step..y * step + w * bpp];
                            for (x, p) in row.chunks_exact(bpp).enumerate() {
                                let rgb = if bgr {
                                    [p[2], p[1], p[0]]
                                } else {
                                    [p[0], p[1], p[2]]
                                };
                                out.data[(y * w + x) * 3..(y * w + x) * 3 + 3]
                                    .copy_from_slice(&rgb);
                            }
                        }
                    }
                } else if let Ok(g) = crate::vision::decode::decode(
                    *width,
                    *height,
                    encoding,
                    *is_bigendian,
                    step as u32,
                    data,
                ) {
                    for (o, v) in out.data.chunks_exact_mut(3).zip(&g.data) {
                        o.fill(v.clamp(0.0, 255.0) as u8);
                    }
                }
                Some(out)
            }
            FrameImage::Compressed { format, data } => {
                let d = crate::vision::decode::decompress(format, data).ok()?;
                Self::from_frame(&FrameImage::Raw {
                    width: d.width,
                    height: d.height,
                    encoding: d.encoding,
                    is_bigendian: false,
                    step: d.step,
                    data: &d.data,
                })
            }
            FrameImage::Grey(g) => {
                let mut out = Self::filled(g.width as u32, g.height as u32, [128; 3])?;
                for (o, v) in out.data.chunks_exact_mut(3).zip(&g.data) {
                    o.fill(v.clamp(0.0, 255.0) as u8);
                }
                Some(out)
            }
        }
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        (x >= 0 && y >= 0 && x < self.width as i64 && y < self.height as i64)
            .then(|| (y as usize * self.width as usize + x as usize) * 3)
    }

    pub fn get(&self, x: i64, y: i64) -> Option<Rgb> {
        self.index(x, y)
            .map(|i| [self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if let Some(i) = self.index(x, y) {
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Mixes `c` into pixel (x, y) with weight `a` (0…1).
    pub fn blend(&mut self, x: i64, y: i64, c: Rgb, a: f32) {
        let a = a.clamp(0.0, 1.0);
        if let Some(i) = self.index(x, y) {
            for (d, &t) in self.data[i..i + 3].iter_mut().zip(&c) {
                let v = *d as f32;
                *d = (v + (t as f32 - v) * a).round() as u8;
            }
        }
    }

    /// A line, `t` pixels thick (square brush), clipped to the image: any coordinates are
    /// safe (non-finite ones draw nothing).
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb, t: i64) {
        let m = t as f64 + 1.0;
        let Some((x0, y0, x1, y1)) = clip(
            (x0, y0, x1, y1),
            (
                -m,
                -m,
                self.width as f64 - 1.0 + m,
                self.height as f64 - 1.0 + m,
            ),
        ) else {
            return;
        };
        let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize + 1;
        let r = (t.max(1) - 1) / 2;
        let r2 = t.max(1) - 1 - r;
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let (x, y) = (
                (x0 + s * (x1 - x0)).round() as i64,
                (y0 + s * (y1 - y0)).round() as i64,
            );
            for dy in -r..=r2 {
                for dx in -r..=r2 {
                    self.put(x + dx, y + dy, c);
                }
            }
        }
    }

    /// A 1-px line over a dark outline (`t` + 2 px): readable on any texture.
    pub fn outlined_line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb, t: i64) {
        self.line(x0, y0, x1, y1, colour::OUTLINE, t + 2);
        self.line(x0, y0, x1, y1, c, t);
    }

    /// The outline of the axis-aligned rectangle with the given corners.
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        self.line(x0, y0, x1, y0, c, 1);
        self.line(x1, y0, x1, y1, c, 1);
        self.line(x1, y1, x0, y1, c, 1);
        self.line(x0, y1, x0, y0, c, 1);
    }

    /// Darkens the rectangle (inclusive bounds, clipped) toward black by `a`.
    pub fn shade(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, a: f32) {
        let (x0, y0) = (x0.max(0), y0.max(0));
        let (x1, y1) = (
            x1.min(self.width as i64 - 1),
            y1.min(self.height as i64 - 1),
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.blend(x, y, [0, 0, 0], a);
            }
        }
    }

    /// A circle outline of radius `r` (pixels at distance r ± 0.5).
    pub fn circle(&mut self, cx: f64, cy: f64, r: f64, c: Rgb, t: f64) {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return;
        }
        let e = r + t;
        let (xa, xb) = ((cx - e).floor() as i64, (cx + e).ceil() as i64);
        let (ya, yb) = ((cy - e).floor() as i64, (cy + e).ceil() as i64);
        let (xa, ya) = (xa.max(0), ya.max(0));
        let (xb, yb) = (
            xb.min(self.width as i64 - 1),
            yb.min(self.height as i64 - 1),
        );
        for y in ya..=yb {
            for x in xa..=xb {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                if (d - r).abs() <= t / 2.0 {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// Pixels that differ from `other` (of the same size; else `None`).
    pub fn changed_pixels(&self, other: &Canvas) -> Option<usize> {
        (self.width == other.width && self.height == other.height).then(|| {
            self.data
                .chunks_exact(3)
                .zip(other.data.chunks_exact(3))
                .filter(|(a, b)| a != b)
                .count()
        })
    }
}

/// Cohen–Sutherland: the part of segment `s` inside box `b` (x0, y0, x1, y1), or `None`.
/// Each clipped endpoint is put exactly on the boundary and its other coordinate interpolated,
/// so endpoints as far out as ±1e300 clip as accurately as near ones.
fn clip(s: (f64, f64, f64, f64), b: (f64, f64, f64, f64)) -> Option<(f64, f64, f64, f64)> {
    let (mut x0, mut y0, mut x1, mut y1) = s;
    if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) || b.2 < b.0 || b.3 < b.1 {
        return None;
    }
    let code = |x: f64, y: f64| {
        (x < b.0) as u8 | ((x > b.2) as u8) << 1 | ((y < b.1) as u8) << 2 | ((y > b.3) as u8) << 3
    };
    let (mut c0, mut c1) = (code(x0, y0), code(x1, y1));
    // Each pass puts one endpoint on one boundary: at most four passes per endpoint.
    for _ in 0..8 {
        if c0 | c1 == 0 {
            return Some((x0, y0, x1, y1));
        }
        if c0 & c1 != 0 {
            return None;
        }
        let out = if c0 != 0 { c0 } else { c1 };
        // Fraction of the way from (x0, y0) to (x1, y1), computed without subtracting the
        // two (possibly enormous) endpoints' product terms.
        let at = |v0: f64, v1: f64, edge: f64| (edge - v0) / (v1 - v0);
        let (x, y) = if out & 1 != 0 {
            (b.0, y0 + (y1 - y0) * at(x0, x1, b.0))
        } else if out & 2 != 0 {
            (b.2, y0 + (y1 - y0) * at(x0, x1, b.2))
        } else if out & 4 != 0 {
            (x0 + (x1 - x0) * at(y0, y1, b.1), b.1)
        } else {
            (x0 + (x1 - x0) * at(y0, y1, b.3), b.3)
        };
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        if out == c0 {
            (x0, y0) = (x, y);
            c0 = code(x0, y0);
        } else {
            (x1, y1) = (x, y);
            c1 = code(x1, y1);
        }
    }
    (c0 | c1 == 0).then_some((x0, y0, x1, y1))
}

/// The bundled font, parsed once (`None` if it could not be: then no text is drawn).
fn font() -> Option<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(super::DEJAVU_SANS).ok())
        .as_ref()
}

/// Width of `s` in pixels at `px`.
fn text_width(f: &FontRef<'static>, px: f32, s: &str) -> f32 {
    let sf = f.as_scaled(PxScale::from(px));
    let mut w = 0.0;
    let mut prev = None;
    for c in s.chars() {
        let id = sf.glyph_id(c);
        if let Some(p) = prev {
            w += sf.kern(p, id);
        }
        w += sf.h_advance(id);
        prev = Some(id);
    }
    w
}

/// Draws `s` with its baseline at `y`, starting at `x`.
fn text(canvas: &mut Canvas, f: &FontRef<'static>, px: f32, x: f32, y: f32, s: &str, c: Rgb) {
    let sf = f.as_scaled(PxScale::from(px));
    let mut caret = x;
    let mut prev = None;
    for ch in s.chars() {
        let id = sf.glyph_id(ch);
        if let Some(p) = prev {
            caret += sf.kern(p, id);
        }
        let g = id.with_scale_and_position(PxScale::from(px), point(caret, y));
        if let Some(o) = f.outline_glyph(g) {
            let b = o.px_bounds();
            let (bx, by) = (b.min.x as i64, b.min.y as i64);
            o.draw(|gx, gy, a| canvas.blend(bx + gx as i64, by + gy as i64, c, a));
        }
        caret += sf.h_advance(id);
        prev = Some(id);
    }
}

/// Cell side of the arrow field for an image of `w`×`h` (px).
pub fn arrow_cell(w: u32, h: u32) -> f64 {
    (w.min(h) as f64 / 16.0).clamp(24.0, 64.0)
}

/// The largest 1-2-5 step not above `s` (≥ 1).
fn nice_floor(s: f64) -> f64 {
    if !(s.is_finite() && s > 1.0) {
        return 1.0;
    }
    let e = 10f64.powf(s.log10().floor());
    let m = s / e;
    e * if m >= 5.0 {
        5.0
    } else if m >= 2.0 {
        2.0
    } else {
        1.0
    }
}

fn validity_str(v: Validity) -> &'static str {
    match v {
        Validity::Valid => "valid",
        Validity::NoPreviousFrame => "no_previous_frame",
        Validity::BadInterval => "bad_interval",
        Validity::TooFewVectors => "too_few_vectors",
        Validity::FoeInvalid => "foe_invalid",
        Validity::NoDivergence => "no_divergence",
        Validity::NonFinite => "non_finite",
    }
}

fn foe_status_str(s: FoeStatus) -> &'static str {
    match s {
        FoeStatus::Ok => "ok",
        FoeStatus::OutsideImage => "outside_image",
        FoeStatus::TooFewVectors => "too_few_vectors",
        FoeStatus::NoClearZero => "no_clear_zero",
        FoeStatus::Gated => "gated",
        FoeStatus::NotComputed => "not_computed",
    }
}

/// Whether the grid lies inside a `w`×`h` image (the estimator's image is the frame's).
fn flow_fits(f: &FlowField, w: u32, h: u32) -> bool {
    let n = f.cols * f.rows;
    if f.cols == 0 || f.rows == 0 || f.u.len() < n || f.v.len() < n || f.valid.len() < n {
        return false;
    }
    let (xa, ya) = f.position(0, 0);
    let (xb, yb) = f.position(f.cols - 1, f.rows - 1);
    [xa, ya, xb, yb, f.step].iter().all(|v| v.is_finite())
        && f.step > 0.0
        && xa >= 0.0
        && ya >= 0.0
        && xb <= w as f32 - 1.0
        && yb <= h as f32 - 1.0
}

/// An arrow from (x0, y0) to (x1, y1) with a head of side `head` px, `t` px thick, over a dark
/// outline all round (`halo`) or a 1-px dark shadow below right (less ink, for the arrow field).
#[allow(clippy::too_many_arguments)]
fn arrow(
    canvas: &mut Canvas,
    (x0, y0): (f64, f64),
    (x1, y1): (f64, f64),
    head: f64,
    c: Rgb,
    t: i64,
    halo: bool,
) {
    let (dx, dy) = (x1 - x0, y1 - y0);
    let len = dx.hypot(dy);
    if !(len.is_finite() && len > 0.0) {
        return;
    }
    let (ux, uy) = (dx / len, dy / len);
    let h = head.min(0.5 * len);
    // Head sides at ±25° from the shaft.
    let (ca, sa) = (0.906f64, 0.423f64);
    let l = (x1 - h * (ux * ca - uy * sa), y1 - h * (uy * ca + ux * sa));
    let r = (x1 - h * (ux * ca + uy * sa), y1 - h * (uy * ca - ux * sa));
    let segs = [(x0, y0, x1, y1), (x1, y1, l.0, l.1), (x1, y1, r.0, r.1)];
    for (a, b, e, f) in segs {
        if halo {
            canvas.line(a, b, e, f, colour::OUTLINE, t + 2);
        } else {
            canvas.line(a + 1.0, b + 1.0, e + 1.0, f + 1.0, colour::OUTLINE, t);
        }
    }
    for (a, b, e, f) in segs {
        canvas.line(a, b, e, f, c, t);
    }
}

/// Marks point `p` (image pixels): inside, `inside` draws it; off the image (finite), an arrow
/// at the border points toward it. Non-finite points are not marked.
fn mark(
    canvas: &mut Canvas,
    p: (f64, f64),
    c: Rgb,
    inside: impl FnOnce(&mut Canvas),
) -> Option<Marker> {
    let (w, h) = (canvas.width as f64, canvas.height as f64);
    let (x, y) = p;
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }
    if (0.0..=w - 1.0).contains(&x) && (0.0..=h - 1.0).contains(&y) {
        inside(canvas);
        return Some(Marker::Inside { x, y });
    }
    let (cx, cy) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    let (dx, dy) = (x - cx, y - cy);
    let len = dx.hypot(dy);
    if !(len.is_finite() && len > 0.0) {
        return None;
    }
    let (ux, uy) = (dx / len, dy / len);
    let s = w.min(h);
    let margin = (s / 80.0).clamp(2.0, 6.0).min(cx.min(cy).max(0.0));
    // Ray from the centre to the border (inset by the margin).
    let tx = if ux != 0.0 {
        ((cx - margin) / ux.abs()).max(0.0)
    } else {
        f64::INFINITY
    };
    let ty = if uy != 0.0 {
        ((cy - margin) / uy.abs()).max(0.0)
    } else {
        f64::INFINITY
    };
    let t = tx.min(ty);
    if !t.is_finite() {
        return None;
    }
    let (tip_x, tip_y) = (cx + t * ux, cy + t * uy);
    let l = (s / 7.0).clamp(6.0, 100.0);
    let head = (s / 30.0).clamp(3.0, 24.0);
    arrow(
        canvas,
        (tip_x - l * ux, tip_y - l * uy),
        (tip_x, tip_y),
        head,
        c,
        2,
        true,
    );
    Some(Marker::Border { tip_x, tip_y })
}

/// Draws the overlay onto the canvas; returns what it drew.
pub fn draw(canvas: &mut Canvas, o: &Overlay) -> Drawn {
    let mut d = Drawn {
        arrow_scale: f64::NAN,
        ..Drawn::default()
    };
    let (w, h) = (canvas.width, canvas.height);
    if w == 0 || h == 0 {
        return d;
    }
    let s = w.min(h) as f64;
    let cell = arrow_cell(w, h);
    if let Some(f) = o.flow.filter(|f| flow_fits(f, w, h)) {
        draw_flow(canvas, f, cell, &mut d);
    }
    if let Some(e) = o.estimate {
        for p in e.patches_foe.iter().chain(e.patches_centre.iter()) {
            if ![p.x, p.y, p.half_size].iter().all(|v| v.is_finite()) {
                continue;
            }
            let c = if p.valid {
                colour::PATCH_USED
            } else {
                colour::PATCH_REJECTED
            };
            let r = p.half_size.clamp(0.0, 4.0 * s);
            canvas.rect(p.x - r, p.y - r, p.x + r, p.y + r, c);
            d.patches += 1;
        }
        let arm = (s / 24.0).clamp(3.0, 40.0);
        // The heading under the FOE cross (they often coincide).
        let (hx, hy) = (e.field.heading_x, e.field.heading_y);
        let r = 0.7 * arm;
        d.heading = mark(canvas, (hx, hy), colour::HEADING, |c| {
            c.circle(hx, hy, r, colour::OUTLINE, 4.0);
            c.circle(hx, hy, r, colour::HEADING, 2.0);
        });
        let fc = if e.foe.valid {
            colour::FOE
        } else {
            colour::FOE_INVALID
        };
        let (fx, fy) = (e.foe.x, e.foe.y);
        d.foe = mark(canvas, (fx, fy), fc, |c| {
            c.outlined_line(fx - arm, fy, fx + arm, fy, fc, 2);
            c.outlined_line(fx, fy - arm, fx, fy + arm, fc, 2);
        });
    }
    draw_text_box(canvas, o, &mut d);
    d
}

fn draw_flow(canvas: &mut Canvas, f: &FlowField, cell: f64, d: &mut Drawn) {
    let k = ((cell / f.step as f64).round() as usize).max(1);
    let cells = |n: usize| (k / 2).min(n.saturating_sub(1))..n;
    let picks = || {
        cells(f.rows)
            .step_by(k)
            .flat_map(move |j| cells(f.cols).step_by(k).map(move |i| (i, j, f.index(i, j))))
    };
    let ok = |i: usize| f.valid[i] && f.u[i].is_finite() && f.v[i].is_finite();
    // Scale: the median picked vector becomes about half a cell (1-2-5 steps, ×1 … ×50).
    let mut mags: Vec<f64> = picks()
        .filter(|&(_, _, i)| ok(i))
        .map(|(_, _, i)| (f.u[i] as f64).hypot(f.v[i] as f64))
        .collect();
    let scale = if mags.is_empty() {
        1.0
    } else {
        let m = mags.len() / 2;
        let med = *mags.select_nth_unstable_by(m, f64::total_cmp).1;
        nice_floor((0.5 * cell / med.max(1e-3)).min(50.0))
    };
    let head = (cell / 6.0).clamp(2.0, 8.0);
    let x_arm = (cell / 12.0).clamp(1.0, 3.0);
    for (i, j, n) in picks() {
        let (x, y) = f.position(i, j);
        let (x, y) = (x as f64, y as f64);
        if ok(n) {
            let (mut u, mut v) = (f.u[n] as f64 * scale, f.v[n] as f64 * scale);
            let len = u.hypot(v);
            if len > cell {
                (u, v) = (u * cell / len, v * cell / len);
            }
            if len >= 1.5 {
                arrow(canvas, (x, y), (x + u, y + v), head, colour::FLOW, 1, true);
            } else {
                canvas.put(x.round() as i64, y.round() as i64, colour::FLOW);
            }
            d.arrows += 1;
        } else {
            canvas.line(
                x - x_arm,
                y - x_arm,
                x + x_arm,
                y + x_arm,
                colour::REJECTED,
                1,
            );
            canvas.line(
                x - x_arm,
                y + x_arm,
                x + x_arm,
                y - x_arm,
                colour::REJECTED,
                1,
            );
            d.rejected += 1;
        }
    }
    if d.arrows > 0 {
        d.arrow_scale = scale;
    }
}

fn fmt_num(v: f64, unit: &str) -> String {
    if v.is_finite() {
        format!("{v:.2} {unit}")
    } else {
        "–".into()
    }
}

fn text_lines(o: &Overlay, d: &Drawn) -> Vec<(String, Rgb)> {
    let mut lines = Vec::new();
    let t = match o.command {
        Some(c) if c.tau.is_finite() => {
            let src = match c.tau_source {
                TauSource::None => "none",
                s => s.as_str(),
            };
            let z = c
                .standoff_estimate
                .filter(|z| z.is_finite())
                .map_or(String::new(), |z| format!("   Z {z:.2} m"));
            format!("τ {}  ({src}){z}", fmt_num(c.tau, "s"))
        }
        _ => match o.estimate {
            Some(e) => format!(
                "τ –  ({}: {})",
                e.selected.as_str(),
                validity_str(e.validity())
            ),
            None => "τ –  (no estimate)".into(),
        },
    };
    lines.push((t, colour::TEXT));
    lines.push((
        match o.command {
            Some(c) => format!("{} · {}", c.state.as_str(), c.reason.as_str()),
            None => "state –".into(),
        },
        colour::TEXT,
    ));
    if let Some(e) = o.estimate {
        let heading = match d.heading {
            Some(Marker::Inside { .. }) => "in image",
            Some(Marker::Border { .. }) => "off image (arrow)",
            None => "none",
        };
        let foe = match d.foe {
            Some(Marker::Border { .. }) => format!("{} (arrow)", foe_status_str(e.foe.status)),
            _ => foe_status_str(e.foe.status).to_string(),
        };
        lines.push((format!("FOE {foe} · heading {heading}"), colour::TEXT));
        let arrows = if d.arrow_scale.is_finite() {
            format!(" · arrows ×{}", d.arrow_scale)
        } else {
            String::new()
        };
        lines.push((
            format!("flow {}/{} valid{arrows}", e.valid_vectors, e.total_vectors),
            colour::TEXT,
        ));
    }
    if let Some(wn) = o.warning.filter(|s| !s.is_empty()) {
        let mut s: String = wn.chars().take(56).collect();
        if wn.chars().count() > 56 {
            s.push('…');
        }
        lines.push((s, colour::WARNING));
    }
    lines
}

fn draw_text_box(canvas: &mut Canvas, o: &Overlay, d: &mut Drawn) {
    let lines = text_lines(o, d);
    let Some(f) = font() else { return };
    let (w, h) = (canvas.width as f32, canvas.height as f32);
    let px = (h / 34.0).clamp(9.0, 32.0);
    let sf = f.as_scaled(PxScale::from(px));
    let line_h = (sf.ascent() - sf.descent() + sf.line_gap()).ceil().max(1.0);
    let pad = (px / 3.0).round().max(2.0);
    // On small images the box keeps to the upper half (trailing lines dropped).
    let fit = ((0.5 * h - 1.0 - 3.0 * pad) / line_h).floor().max(0.0) as usize;
    let lines = &lines[..lines.len().min(fit)];
    if lines.is_empty() {
        return;
    }
    let widest = lines
        .iter()
        .map(|(s, _)| text_width(f, px, s))
        .fold(0.0f32, f32::max);
    let (x0, y0) = (pad, pad);
    let x1 = (x0 + widest + 2.0 * pad).min(w - 1.0);
    let y1 = (y0 + line_h * lines.len() as f32 + 2.0 * pad).min(h - 1.0);
    if x1 < x0 || y1 < y0 {
        return;
    }
    let b = (x0 as i64, y0 as i64, x1.ceil() as i64, y1.ceil() as i64);
    canvas.shade(b.0, b.1, b.2, b.3, 0.72);
    d.text_box = Some(b);
    d.text_lines = lines.iter().map(|(s, _)| s.clone()).collect();
    for (k, (s, c)) in lines.iter().enumerate() {
        let base = y0 + pad + sf.ascent() + line_h * k as f32;
        text(canvas, f, px, x0 + pad, base, s, *c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::types::{EstimatorKind, Foe};

    fn grey(w: u32, h: u32, v: u8) -> Canvas {
        Canvas::filled(w, h, [v; 3]).unwrap()
    }

    fn estimate(foe: (f64, f64), heading: (f64, f64)) -> Estimate {
        let mut e = Estimate::invalid(1.0, 0.1, EstimatorKind::Field, Validity::Valid);
        e.foe = Foe {
            x: foe.0,
            y: foe.1,
            valid: true,
            status: FoeStatus::Ok,
        };
        e.field.heading_x = heading.0;
        e.field.heading_y = heading.1;
        e
    }

    #[test]
    fn clip_keeps_the_inside_part() {
        let b = (0.0, 0.0, 9.0, 9.0);
        let (x0, y0, x1, y1) = clip((-5.0, 5.0, 20.0, 5.0), b).unwrap();
        assert!(x0.abs() < 1e-9 && (x1 - 9.0).abs() < 1e-9 && y0 == 5.0 && y1 == 5.0);
        assert_eq!(clip((-5.0, -5.0, -1.0, 20.0), b), None);
        assert_eq!(clip((0.0, f64::NAN, 1.0, 1.0), b), None);
        let (x0, _, x1, _) = clip((-1e300, 4.0, 1e300, 4.0), b).unwrap();
        assert!(x0.abs() < 1e-6 && (x1 - 9.0).abs() < 1e-6, "{x0} {x1}");
    }

    #[test]
    fn nice_steps() {
        assert_eq!(nice_floor(0.3), 1.0);
        assert_eq!(nice_floor(3.7), 2.0);
        assert_eq!(nice_floor(7.0), 5.0);
        assert_eq!(nice_floor(19.0), 10.0);
        assert_eq!(nice_floor(f64::NAN), 1.0);
    }

    #[test]
    fn odd_points_and_sizes_never_panic() {
        let bad = [
            (f64::NAN, f64::NAN),
            (f64::INFINITY, 0.0),
            (f64::NEG_INFINITY, f64::NAN),
            (1e300, -1e300),
            (f64::MAX, f64::MIN),
            (-0.5, 0.0),
            (0.0, 0.0),
        ];
        for (w, h) in [(1, 1), (3, 2), (2, 3), (16, 1), (1, 16), (64, 48)] {
            for &p in &bad {
                for &q in &bad {
                    let mut c = grey(w, h, 90);
                    let mut e = estimate(p, q);
                    e.patches_foe.push(crate::estimator::types::PatchEstimate {
                        x: p.0,
                        y: q.1,
                        half_size: f64::INFINITY,
                        divergence: f64::NAN,
                        gain: f64::NAN,
                        vectors: 0,
                        residual: f64::NAN,
                        divergence_se: f64::NAN,
                        valid: false,
                    });
                    let mut f = FlowField::default();
                    f.reset(3, 3, 0.0, 0.0, 1.0);
                    f.u.fill(f32::NAN);
                    f.valid.fill(true);
                    let cmd = Command::stop(
                        0.0,
                        crate::control::DockState::Idle,
                        crate::control::Reason::NotStarted,
                    );
                    draw(
                        &mut c,
                        &Overlay {
                            estimate: Some(&e),
                            flow: Some(&f),
                            command: Some(&cmd),
                            warning: Some("w"),
                        },
                    );
                    assert_eq!(c.data.len(), (w * h * 3) as usize);
                }
            }
        }
        assert!(Canvas::filled(0, 10, [0; 3]).is_none());
    }

    #[test]
    fn far_points_get_a_border_arrow_on_their_side() {
        let (w, h) = (320u32, 240u32);
        for (p, side) in [
            ((-5000.0, 120.0), "left"),
            ((5000.0, 100.0), "right"),
            ((160.0, -1e9), "top"),
            ((100.0, 1e12), "bottom"),
        ] {
            let mut c = grey(w, h, 90);
            let e = estimate((f64::NAN, f64::NAN), p);
            let d = draw(
                &mut c,
                &Overlay {
                    estimate: Some(&e),
                    ..Overlay::default()
                },
            );
            let Some(Marker::Border { tip_x, tip_y }) = d.heading else {
                panic!("{side}: no border arrow: {:?}", d.heading)
            };
            let near = |v: f64, edge: f64| (v - edge).abs() <= 8.0;
            let ok = match side {
                "left" => near(tip_x, 0.0),
                "right" => near(tip_x, w as f64 - 1.0),
                "top" => near(tip_y, 0.0),
                _ => near(tip_y, h as f64 - 1.0),
            };
            assert!(ok, "{side}: tip at ({tip_x}, {tip_y})");
            // The arrow is there in the heading's colour, near its tip.
            let hits = (-4..=4)
                .flat_map(|dy| (-4..=4).map(move |dx| (dx, dy)))
                .filter(|(dx, dy)| {
                    c.get(tip_x.round() as i64 + dx, tip_y.round() as i64 + dy)
                        == Some(colour::HEADING)
                })
                .count();
            assert!(hits >= 3, "{side}: {hits} heading pixels at the tip");
        }
    }
}
