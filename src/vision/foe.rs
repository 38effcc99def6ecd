//! Focus of expansion by sign counting (paper §IV-D), with a sub-pixel refinement.
//!
//! On approach the horizontal flow u is negative left of the FOE and positive right of it (the
//! vertical flow v negative above, positive below: D > 0 convention). The paper counts, per grid
//! row, the positive and negative u, locates the zero from the counts and averages over rows to
//! get x'; columns and v give y'.
//!
//! Per row we find the split s (between the s-th and (s+1)-th valid vector) that minimises the
//! sign disagreements #(u > 0 left of s) + #(u < 0 right of s) — for a clean field this is exactly
//! the paper's count (s = number of negative vectors), and it stays robust when noise flips a few
//! signs. The row's zero is then refined to sub-pixel precision by a least-squares line through
//! u(x) of the vectors nearest the split (u is locally linear in x about the FOE). `consistency`
//! = 1 − disagreements / vectors measures how clearly the row shows a single zero.
//!
//! Combining rows:
//! * [`FoeMethod::Mean`] — the paper: the mean of the rows' zeros (and of the columns').
//! * [`FoeMethod::Lines`] (default) — under rotation the locus u = 0 is not a vertical line
//!   (eq. 7 has a term ω_x·x·y/fy), so the mean over rows is biased toward the rows' mean height.
//!   We fit x = p + q·y through the rows' zeros and y = s + t·x through the columns', by iteratively
//!   reweighted least squares (Huber on the residual, so floor rows or bad rows with a different
//!   zero are down-weighted), and intersect the two lines.
//!
//! Validity: enough rows and columns with a zero, mean consistency above a threshold ("a clear
//! zero"), and the FOE inside the image (less a margin). Rows whose vectors all have one sign vote
//! that the FOE lies outside the image.

use serde::{Deserialize, Serialize};

use crate::vision::FlowField;

/// Why the FOE of a frame is not usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FoeStatus {
    Ok,
    /// The sign-count zero lies outside the image (or too close to its border).
    OutsideImage,
    /// Too few valid flow vectors (rows/columns) to count signs.
    TooFewVectors,
    /// The signs show no clear transition (e.g. receding, rotation-dominated, no motion).
    NoClearZero,
    /// Tracking rejected a jump beyond the gate.
    Gated,
    /// Not computed (first frame).
    NotComputed,
}

/// How the per-row/per-column zeros are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FoeMethod {
    /// The paper's mean over rows (columns).
    Mean,
    /// Robust line fits through the zeros, intersected (default).
    Lines,
}

/// Knobs of the sign-count FOE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FoeParams {
    pub method: FoeMethod,
    /// Minimum valid vectors in a row/column for it to count.
    pub min_vectors_per_line: usize,
    /// Minimum rows and columns with a zero.
    pub min_lines: usize,
    /// Minimum mean sign consistency (0.5 = random signs, 1 = a perfect single zero).
    pub min_consistency: f64,
    /// The FOE must lie at least this far inside the image (px).
    pub border_margin: f64,
    /// |component| below this (px/frame) counts as neither sign (negative or NaN: 0).
    pub deadband: f32,
}

impl Default for FoeParams {
    fn default() -> Self {
        Self {
            method: FoeMethod::Lines,
            min_vectors_per_line: 6,
            min_lines: 3,
            min_consistency: 0.75,
            border_margin: 0.0,
            deadband: 0.0,
        }
    }
}

/// Result of one sign-count estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FoeEstimate {
    pub x: f64,
    pub y: f64,
    pub status: FoeStatus,
    pub rows_used: usize,
    pub cols_used: usize,
    /// Mean sign consistency over the rows and columns used.
    pub consistency: f64,
}

impl FoeEstimate {
    pub fn valid(&self) -> bool {
        self.status == FoeStatus::Ok
    }
}

/// Reusable buffers (no per-frame allocation in steady state).
#[derive(Default, Clone, Debug)]
pub struct FoeScratch {
    line_pos: Vec<f64>,
    line_val: Vec<f64>,
    /// (coordinate along the other axis, zero position, weight) per row / column.
    row_zeros: Vec<(f64, f64, f64)>,
    col_zeros: Vec<(f64, f64, f64)>,
    /// Absolute residuals of [`robust_line`] (its median is the robust scale).
    residuals: Vec<f64>,
}

/// Outcome of scanning one line.
enum LineZero {
    Zero {
        pos: f64,
        consistency: f64,
    },
    /// All signs say the zero lies before the first vector (−1) or after the last (+1).
    Outside(i8),
    TooFew,
}

/// Finds the sign-change zero of one line of (position, value) pairs, positions increasing.
fn line_zero(pos: &[f64], val: &[f64], deadband: f64, min_vectors: usize) -> LineZero {
    // Counts without branches (the signs of a line are not predictable).
    let (mut n_pos, mut neg_total) = (0usize, 0usize);
    for &v in val {
        n_pos += (v > deadband) as usize;
        neg_total += (v < -deadband) as usize;
    }
    let n = n_pos + neg_total;
    if n < min_vectors {
        return LineZero::TooFew;
    }
    // errors(s) = #positive among the first s + #negative among the rest, for s = 0..=len.
    // Track the first minimum and the contiguous run of splits that tie with it.
    let len = val.len();
    let (mut pos_left, mut neg_left) = (0usize, 0usize);
    let mut best_err = neg_total;
    let (mut best_s, mut last_s) = (0usize, 0usize);
    for (i, &v) in val.iter().enumerate() {
        pos_left += (v > deadband) as usize;
        neg_left += (v < -deadband) as usize;
        let s = i + 1;
        let err = pos_left + (neg_total - neg_left);
        if err < best_err {
            best_err = err;
            best_s = s;
            last_s = s;
        } else if err == best_err && last_s + 1 == s {
            last_s = s;
        }
    }
    let consistency = 1.0 - best_err as f64 / n as f64;
    if last_s == 0 {
        return LineZero::Outside(-1);
    }
    if best_s == len {
        return LineZero::Outside(1);
    }
    let (lo, hi) = (best_s.max(1) - 1, last_s.min(len - 1));
    // Sub-pixel: least-squares line through u(x) of up to 3 vectors each side of the split.
    let a = lo.saturating_sub(2);
    let b = (hi + 3).min(len);
    let (mut sx, mut sy, mut sxx, mut sxy, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let x_ref = 0.5 * (pos[lo] + pos[hi]);
    for i in a..b {
        let x = pos[i] - x_ref;
        sx += x;
        sy += val[i];
        sxx += x * x;
        sxy += x * val[i];
        cnt += 1.0;
    }
    let det = cnt * sxx - sx * sx;
    let mid = x_ref;
    let mut zero = mid;
    if det > 1e-12 {
        let slope = (cnt * sxy - sx * sy) / det;
        let icpt = (sy - slope * sx) / cnt;
        if slope > 0.0 {
            let z = x_ref - icpt / slope;
            let spacing = if len > 1 {
                (pos[len - 1] - pos[0]) / (len - 1) as f64
            } else {
                1.0
            };
            if z >= pos[lo] - spacing && z <= pos[hi] + spacing {
                zero = z;
            }
        }
    }
    LineZero::Zero {
        pos: zero,
        consistency,
    }
}

/// Robust fit of `zero = p + q·coord` through (coord, zero, weight) triples; returns (p, q).
/// `focus`: (centre, sigma) — weight the points by a Cauchy kernel of their distance from a
/// current estimate of the FOE's coordinate along the line direction (the zero locus is only
/// locally straight).
fn robust_line(
    points: &[(f64, f64, f64)],
    iterations: usize,
    focus: Option<(f64, f64)>,
    res: &mut Vec<f64>,
) -> Option<(f64, f64)> {
    if points.len() < 2 {
        return None;
    }
    let fit = |res_scale: Option<(f64, f64, f64)>| -> Option<(f64, f64)> {
        let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(c, z, w0) in points {
            let w0 = match focus {
                Some((c0, sigma)) => w0 / (1.0 + ((c - c0) / sigma).powi(2)),
                None => w0,
            };
            let w = match res_scale {
                Some((p, q, s)) => {
                    let r = (z - (p + q * c)).abs();
                    let k = 1.345 * s;
                    w0 * if r <= k { 1.0 } else { k / r }
                }
                None => w0,
            };
            sw += w;
            sx += w * c;
            sy += w * z;
            sxx += w * c * c;
            sxy += w * c * z;
        }
        let det = sw * sxx - sx * sx;
        if sw <= 0.0 {
            return None;
        }
        if det.abs() < 1e-9 * sw * sw {
            return Some((sy / sw, 0.0));
        }
        let q = (sw * sxy - sx * sy) / det;
        Some(((sy - q * sx) / sw, q))
    };
    let mut pq = fit(None)?;
    for _ in 0..iterations {
        // Robust scale: median absolute residual.
        res.clear();
        res.extend(
            points
                .iter()
                .map(|&(c, z, _)| (z - (pq.0 + pq.1 * c)).abs()),
        );
        // Selection, not a stable sort (which allocates a buffer): the same median.
        let mid = res.len() / 2;
        let (_, &mut median, _) = res.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        let s = (median / 0.6745).max(0.05);
        pq = fit(Some((pq.0, pq.1, s)))?;
    }
    Some(pq)
}

fn weighted_mean(points: &[(f64, f64, f64)]) -> Option<f64> {
    let sw: f64 = points.iter().map(|p| p.2).sum();
    (sw > 0.0).then(|| points.iter().map(|p| p.1 * p.2).sum::<f64>() / sw)
}

/// Estimates the FOE of a grid flow field in an image of `width` × `height` pixels.
pub fn sign_count_foe(
    field: &FlowField,
    width: usize,
    height: usize,
    p: &FoeParams,
    s: &mut FoeScratch,
) -> FoeEstimate {
    let mut out = FoeEstimate {
        x: f64::NAN,
        y: f64::NAN,
        status: FoeStatus::TooFewVectors,
        rows_used: 0,
        cols_used: 0,
        consistency: 0.0,
    };
    s.row_zeros.clear();
    s.col_zeros.clear();
    let db = (p.deadband as f64).max(0.0);
    let (mut outside_rows, mut outside_cols) = ([0usize; 2], [0usize; 2]);
    let mut cons_sum = 0.0;
    // Rows: horizontal components; columns: vertical components. The valid vectors of a line
    // are gathered without branching (each is written, the count advances only when valid).
    let longest = field.cols.max(field.rows);
    s.line_pos.resize(longest, 0.0);
    s.line_val.resize(longest, 0.0);
    for j in 0..field.rows {
        let k0 = field.index(0, j);
        let (valid, u) = (
            &field.valid[k0..k0 + field.cols],
            &field.u[k0..k0 + field.cols],
        );
        let (pos, val) = (&mut s.line_pos[..field.cols], &mut s.line_val[..field.cols]);
        let mut m = 0;
        for (i, (&ok, &ui)) in valid.iter().zip(u).enumerate() {
            pos[m] = field.position(i, j).0 as f64;
            val[m] = ui as f64;
            m += ok as usize;
        }
        let y = field.position(0, j).1 as f64;
        match line_zero(&pos[..m], &val[..m], db, p.min_vectors_per_line) {
            LineZero::Zero { pos, consistency } => {
                s.row_zeros.push((y, pos, consistency));
                cons_sum += consistency;
            }
            LineZero::Outside(side) => outside_rows[(side > 0) as usize] += 1,
            LineZero::TooFew => {}
        }
    }
    for i in 0..field.cols {
        let (pos, val) = (&mut s.line_pos[..field.rows], &mut s.line_val[..field.rows]);
        let mut m = 0;
        for j in 0..field.rows {
            let k = field.index(i, j);
            pos[m] = field.position(i, j).1 as f64;
            val[m] = field.v[k] as f64;
            m += field.valid[k] as usize;
        }
        let x = field.position(i, 0).0 as f64;
        match line_zero(&pos[..m], &val[..m], db, p.min_vectors_per_line) {
            LineZero::Zero { pos, consistency } => {
                s.col_zeros.push((x, pos, consistency));
                cons_sum += consistency;
            }
            LineZero::Outside(side) => outside_cols[(side > 0) as usize] += 1,
            LineZero::TooFew => {}
        }
    }
    out.rows_used = s.row_zeros.len();
    out.cols_used = s.col_zeros.len();
    let outside_r = outside_rows[0] + outside_rows[1];
    let outside_c = outside_cols[0] + outside_cols[1];
    // Majority of the lines say "all one sign": the FOE is outside the image.
    if outside_r > out.rows_used.max(p.min_lines.saturating_sub(1))
        || outside_c > out.cols_used.max(p.min_lines.saturating_sub(1))
    {
        out.status = FoeStatus::OutsideImage;
        return out;
    }
    if out.rows_used < p.min_lines || out.cols_used < p.min_lines {
        out.status = FoeStatus::TooFewVectors;
        return out;
    }
    out.consistency = cons_sum / (out.rows_used + out.cols_used) as f64;
    let (x, y) = match p.method {
        FoeMethod::Mean => (weighted_mean(&s.row_zeros), weighted_mean(&s.col_zeros)),
        FoeMethod::Lines => {
            // First over all lines, then twice more focused on the current intersection (the
            // zero loci curve under slant and rotation; only their course near the FOE matters).
            let mut xy: (Option<f64>, Option<f64>) = (None, None);
            for pass in 0..3 {
                let focus = match (pass, xy) {
                    (0, _) | (_, (None, _)) | (_, (_, None)) => (None, None),
                    (_, (Some(x), Some(y))) => (
                        Some((y, 0.25 * height as f64)),
                        Some((x, 0.25 * width as f64)),
                    ),
                };
                let r = robust_line(&s.row_zeros, 3, focus.0, &mut s.residuals);
                let c = robust_line(&s.col_zeros, 3, focus.1, &mut s.residuals);
                xy = match (r, c) {
                    (Some((pr, qr)), Some((pc, qc))) => {
                        // x = pr + qr·y, y = pc + qc·x.
                        let den = 1.0 - qr * qc;
                        if den.abs() < 1e-6 {
                            (None, None)
                        } else {
                            let x = (pr + qr * pc) / den;
                            (Some(x), Some(pc + qc * x))
                        }
                    }
                    _ => (None, None),
                };
                if xy.0.is_none() {
                    break;
                }
            }
            xy
        }
    };
    let (Some(x), Some(y)) = (x, y) else {
        out.status = FoeStatus::NoClearZero;
        return out;
    };
    out.x = x;
    out.y = y;
    if !(x.is_finite() && y.is_finite()) || out.consistency < p.min_consistency {
        out.status = FoeStatus::NoClearZero;
        return out;
    }
    let m = p.border_margin;
    if x < m || y < m || x > width as f64 - 1.0 - m || y > height as f64 - 1.0 - m {
        out.status = FoeStatus::OutsideImage;
        return out;
    }
    out.status = FoeStatus::Ok;
    out
}

/// Optional tracking of the FOE over time: exponential smoothing and a jump gate.
///
/// Off by default (the paper re-estimates the FOE from scratch every frame, unfiltered). When on:
/// a new valid FOE farther than `gate_px` from the tracked one is rejected (status `Gated`) for
/// up to `max_gated` consecutive frames, after which it is accepted (the scene really changed);
/// accepted FOEs are smoothed as f ← f + (1 − smoothing)·(new − f).
#[derive(Clone, Debug, PartialEq)]
pub struct FoeTracker {
    pub enabled: bool,
    pub smoothing: f64,
    pub gate_px: f64,
    pub max_gated: usize,
    state: Option<(f64, f64)>,
    gated: usize,
}

impl FoeTracker {
    pub fn new(enabled: bool, smoothing: f64, gate_px: f64, max_gated: usize) -> Self {
        Self {
            enabled,
            smoothing: smoothing.clamp(0.0, 0.99),
            gate_px,
            max_gated,
            state: None,
            gated: 0,
        }
    }

    pub fn reset(&mut self) {
        self.state = None;
        self.gated = 0;
    }

    /// Filters one raw estimate (returns it unchanged when tracking is off).
    pub fn update(&mut self, raw: FoeEstimate) -> FoeEstimate {
        if !self.enabled || !raw.valid() {
            return raw;
        }
        let Some((fx, fy)) = self.state else {
            self.state = Some((raw.x, raw.y));
            return raw;
        };
        let d = ((raw.x - fx).powi(2) + (raw.y - fy).powi(2)).sqrt();
        if d > self.gate_px && self.gated < self.max_gated {
            self.gated += 1;
            return FoeEstimate {
                x: fx,
                y: fy,
                status: FoeStatus::Gated,
                ..raw
            };
        }
        self.gated = 0;
        let g = 1.0 - self.smoothing;
        let next = (fx + g * (raw.x - fx), fy + g * (raw.y - fy));
        self.state = Some(next);
        FoeEstimate {
            x: next.0,
            y: next.1,
            ..raw
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(w: usize, h: usize, step: usize, f: impl FnMut(f32, f32) -> (f32, f32)) -> FlowField {
        let mut ff = FlowField::default();
        let cols = (w - 1) / step + 1;
        let rows = (h - 1) / step + 1;
        ff.reset(cols, rows, 0.0, 0.0, step as f32);
        ff.fill_with(f);
        ff
    }

    #[test]
    fn pure_expansion_is_located_sub_pixel() {
        let (fx, fy) = (203.3, 97.8);
        let f = field(320, 240, 5, |x, y| (0.02 * (x - fx), 0.02 * (y - fy)));
        for method in [FoeMethod::Mean, FoeMethod::Lines] {
            let p = FoeParams {
                method,
                ..FoeParams::default()
            };
            let e = sign_count_foe(&f, 320, 240, &p, &mut FoeScratch::default());
            assert!(e.valid(), "{e:?}");
            assert!(
                (e.x - fx as f64).abs() < 0.05 && (e.y - fy as f64).abs() < 0.05,
                "{method:?} {e:?}"
            );
            assert!(e.consistency > 0.99);
        }
    }

    #[test]
    fn outside_and_no_motion_are_flagged() {
        let p = FoeParams::default();
        let f = field(320, 240, 5, |x, y| (0.02 * (x + 400.0), 0.02 * (y - 100.0)));
        let e = sign_count_foe(&f, 320, 240, &p, &mut FoeScratch::default());
        assert_eq!(e.status, FoeStatus::OutsideImage);
        // Random signs: no clear zero.
        let mut s = 12345u32;
        let f = field(320, 240, 5, |_, _| {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            let a = ((s >> 8) & 0xffff) as f32 / 65535.0 - 0.5;
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            let b = ((s >> 8) & 0xffff) as f32 / 65535.0 - 0.5;
            (a, b)
        });
        let e = sign_count_foe(&f, 320, 240, &p, &mut FoeScratch::default());
        assert!(!e.valid(), "{e:?}");
        let mut empty = field(320, 240, 5, |_, _| (0.0, 0.0));
        empty.valid.iter_mut().for_each(|v| *v = false);
        assert_eq!(
            sign_count_foe(&empty, 320, 240, &p, &mut FoeScratch::default()).status,
            FoeStatus::TooFewVectors
        );
    }

    #[test]
    fn robust_to_flipped_signs_and_bad_rows() {
        let (fx, fy) = (150.0f32, 130.0f32);
        let mut n = 0u32;
        let f = field(320, 240, 5, |x, y| {
            n += 1;
            let (mut u, mut v) = (0.03 * (x - fx), 0.03 * (y - fy));
            if n % 13 == 0 {
                u = -u;
                v = -v;
            }
            (u, v)
        });
        let e = sign_count_foe(
            &f,
            320,
            240,
            &FoeParams::default(),
            &mut FoeScratch::default(),
        );
        assert!(e.valid());
        assert!(
            (e.x - 150.0).abs() < 1.5 && (e.y - 130.0).abs() < 1.5,
            "{e:?}"
        );
    }

    #[test]
    fn tracker_gates_jumps_then_accepts() {
        let mut t = FoeTracker::new(true, 0.5, 10.0, 2);
        let est = |x: f64| FoeEstimate {
            x,
            y: 0.0,
            status: FoeStatus::Ok,
            rows_used: 5,
            cols_used: 5,
            consistency: 1.0,
        };
        assert_eq!(t.update(est(100.0)).x, 100.0);
        assert_eq!(t.update(est(104.0)).x, 102.0);
        assert_eq!(t.update(est(150.0)).status, FoeStatus::Gated);
        assert_eq!(t.update(est(150.0)).status, FoeStatus::Gated);
        let e = t.update(est(150.0));
        assert_eq!(e.status, FoeStatus::Ok);
        assert_eq!(e.x, 126.0);
        let mut off = FoeTracker::new(false, 0.5, 10.0, 2);
        assert_eq!(off.update(est(7.0)).x, 7.0);
    }
}
