//! `~/debug_image`: the input frame (rgb8) with the estimate drawn on it, in the look of the
//! paper's Fig. 3 — FOE cross (red, yellow when not valid), divergence patches (green when used,
//! grey when rejected) and, when the pipeline exposes it, the flow field (cyan vectors ×4).

use crate::estimator::types::Estimate;
use crate::msgs;
use crate::pipeline::FrameImage;
use crate::vision::flow::FlowField;

/// An rgb8 canvas.
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Canvas {
    /// The frame as rgb8: colour encodings keep their colour, every other encoding the library
    /// decodes ([`crate::vision::decode`]) shows as grey; undecodable frames give mid-grey.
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
                if w == 0 || h == 0 {
                    return None;
                }
                let mut out = vec![128u8; w * h * 3];
                let bpp = match *encoding {
                    "rgb8" | "bgr8" => 3,
                    "rgba8" | "bgra8" => 4,
                    _ => 0,
                };
                if bpp > 0 {
                    if step >= w * bpp && data.len() >= step * (h - 1) + w * bpp {
                        let bgr = encoding.starts_with("bgr");
                        for y in 0..h {
                            let row = &data[y * step..y * step + w * bpp];
                            for (x, p) in row.chunks_exact(bpp).enumerate() {
                                let rgb = if bgr {
                                    [p[2], p[1], p[0]]
                                } else {
                                    [p[0], p[1], p[2]]
                                };
                                out[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb);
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
                    for (o, v) in out.chunks_exact_mut(3).zip(&g.data) {
                        o.fill(v.clamp(0.0, 255.0) as u8);
                    }
                }
                Some(Self {
                    width: *width,
                    height: *height,
                    data: out,
                })
            }
            FrameImage::Grey(g) => {
                if g.width == 0 || g.height == 0 {
                    return None;
                }
                let data = g
                    .data
                    .iter()
                    .flat_map(|v| [v.clamp(0.0, 255.0) as u8; 3])
                    .collect();
                Some(Self {
                    width: g.width as u32,
                    height: g.height as u32,
                    data,
                })
            }
        }
    }

    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A line (DDA), `t` pixels thick.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], t: i64) {
        if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) {
            return;
        }
        let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().min(10_000.0) as usize + 1;
        for i in 0..=n {
            let s = i as f64 / n as f64;
            let (x, y) = (
                (x0 + s * (x1 - x0)).round() as i64,
                (y0 + s * (y1 - y0)).round() as i64,
            );
            for dy in -(t / 2)..=(t / 2) {
                for dx in -(t / 2)..=(t / 2) {
                    self.put(x + dx, y + dy, c);
                }
            }
        }
    }

    pub fn rect(&mut self, cx: f64, cy: f64, half: f64, c: [u8; 3]) {
        let (a, b, d, e) = (cx - half, cy - half, cx + half, cy + half);
        self.line(a, b, d, b, c, 1);
        self.line(d, b, d, e, c, 1);
        self.line(d, e, a, e, c, 1);
        self.line(a, e, a, b, c, 1);
    }
}

/// Draws the estimate (and the flow field, when given) onto the canvas.
pub fn draw(canvas: &mut Canvas, est: Option<&Estimate>, flow: Option<&FlowField>) {
    if let Some(f) = flow {
        draw_flow(canvas, f);
    }
    let Some(e) = est else { return };
    for p in e.patches_foe.iter().chain(e.patches_centre.iter()) {
        let c = if p.valid {
            [0, 220, 0]
        } else {
            [150, 150, 150]
        };
        canvas.rect(p.x, p.y, p.half_size, c);
    }
    if e.foe.x.is_finite() && e.foe.y.is_finite() {
        let c = if e.foe.valid {
            [255, 0, 0]
        } else {
            [255, 220, 0]
        };
        let s = (canvas.width.min(canvas.height) as f64 / 30.0).max(4.0);
        canvas.line(e.foe.x - s, e.foe.y, e.foe.x + s, e.foe.y, c, 3);
        canvas.line(e.foe.x, e.foe.y - s, e.foe.x, e.foe.y + s, c, 3);
    }
}

fn draw_flow(canvas: &mut Canvas, f: &FlowField) {
    // FlowField: grid of displacements at known positions (see vision::flow).
    for j in 0..f.rows {
        for i in 0..f.cols {
            let k = f.index(i, j);
            if !f.valid.get(k).copied().unwrap_or(false) {
                continue;
            }
            let (x, y) = f.position(i, j);
            let (x, y) = (x as f64, y as f64);
            canvas.line(
                x,
                y,
                x + 4.0 * f.u[k] as f64,
                y + 4.0 * f.v[k] as f64,
                [0, 230, 230],
                1,
            );
            canvas.put(x.round() as i64, y.round() as i64, [0, 90, 255]);
        }
    }
}

/// The debug image message for a frame, or `None` when the frame has no pixels.
pub fn render(
    header: &msgs::Header,
    img: &FrameImage,
    est: Option<&Estimate>,
    flow: Option<&FlowField>,
) -> Option<msgs::Image> {
    let mut c = Canvas::from_frame(img)?;
    // The grid flow is in the estimator's image; draw it only when the sizes agree.
    let flow = flow
        .filter(|f| f.cols > 0 && f.x0 + (f.cols as f32 - 1.0) * f.step < c.width as f32 + f.step);
    draw(&mut c, est, flow);
    Some(msgs::Image {
        header: header.clone(),
        height: c.height,
        width: c.width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: c.width * 3,
        data: c.data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::types::{EstimatorKind, Foe, FoeStatus, Validity};

    #[test]
    fn draws_foe_and_patches_on_a_bgr_frame() {
        let data = vec![10u8; 64 * 48 * 3];
        let img = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "bgr8",
            is_bigendian: false,
            step: 192,
            data: &data,
        };
        let mut e = Estimate::invalid(0.0, 0.0, EstimatorKind::Foe, Validity::Valid);
        e.foe = Foe {
            x: 32.0,
            y: 24.0,
            valid: true,
            status: FoeStatus::Ok,
        };
        let m = render(&msgs::Header::default(), &img, Some(&e), None).unwrap();
        assert_eq!(
            (m.width, m.height, m.step, m.data.len()),
            (64, 48, 192, 64 * 48 * 3)
        );
        let px = |x: usize, y: usize| &m.data[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3];
        assert_eq!(px(32, 24), &[255, 0, 0]);
        assert_eq!(px(2, 2), &[10, 10, 10]);
        // mono16 goes through the library's decoder.
        let m16: Vec<u8> = (0..64 * 48).flat_map(|_| 1000u16.to_le_bytes()).collect();
        let img16 = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "mono16",
            is_bigendian: false,
            step: 128,
            data: &m16,
        };
        assert_eq!(
            render(&msgs::Header::default(), &img16, None, None)
                .unwrap()
                .data[0],
            (1000.0f32 / 257.0) as u8
        );
        // A short buffer is not read out of bounds: the canvas stays grey.
        let short = vec![0u8; 10];
        let bad = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "rgb8",
            is_bigendian: false,
            step: 192,
            data: &short,
        };
        assert_eq!(
            render(&msgs::Header::default(), &bad, None, None)
                .unwrap()
                .data[0],
            128
        );
    }
}
