//! The replay figure, in the look of the paper's Fig. 6: time to contact per frame from both
//! estimators (FOE-based eq. 20/21 and image-centre eq. 2) with ground truth when known, the FOE
//! track, and the commanded (open-loop) and measured speeds. PNG or SVG by file extension.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

const SIZE: (u32, u32) = (1000, 960);

/// What the figure shows of one frame (NaN where there is no value).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayPlotRow {
    /// 0-based image index (the x axis).
    pub frame: usize,
    pub tau_foe_s: f64,
    pub tau_centre_s: f64,
    pub tau_field_s: f64,
    /// Ground-truth τ when known and finite.
    pub truth_tau_s: Option<f64>,
    pub foe_x: f64,
    pub foe_y: f64,
    /// The true FOE (NaN when unknown).
    pub truth_foe_x: f64,
    pub truth_foe_y: f64,
    pub cmd_speed: f64,
    pub measured_speed: f64,
}

/// The whole figure: its title's facts and one row per image.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayFigure {
    pub image_topic: String,
    /// Frames with a valid estimate.
    pub estimates: usize,
    pub rows: Vec<ReplayPlotRow>,
}

/// Draws `report` into `path` (`.png` or `.svg`).
pub fn plot_replay(report: &ReplayFigure, path: &Path) -> Result<(), String> {
    super::init_fonts();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "svg" => draw(SVGBackend::new(path, SIZE).into_drawing_area(), report),
        "png" => draw(BitMapBackend::new(path, SIZE).into_drawing_area(), report),
        other => Err(format!("unknown figure type {other:?} (use .png or .svg)")),
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Contiguous runs of finite (x, y) points, for lines with gaps where there is no value.
fn runs(points: impl Iterator<Item = (f64, Option<f64>)>) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (x, y) in points {
        match y {
            Some(y) => out.last_mut().unwrap().push((x, y)),
            None if !out.last().unwrap().is_empty() => out.push(Vec::new()),
            None => {}
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn range(values: impl Iterator<Item = f64>, floor_zero: bool) -> (f64, f64) {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return (0.0, 1.0);
    }
    // robust: ignore the extreme 2 % so a few wild estimates do not flatten the plot
    let lo = v[(v.len() as f64 * 0.02) as usize];
    let hi = v[((v.len() as f64 * 0.98) as usize).min(v.len() - 1)];
    let (mut lo, mut hi) = if floor_zero {
        (lo.min(0.0), hi.max(0.0))
    } else {
        (lo, hi)
    };
    if hi - lo < 1e-9 {
        lo -= 0.5;
        hi += 0.5;
    }
    let pad = 0.08 * (hi - lo);
    (
        lo - if floor_zero && lo == 0.0 { 0.0 } else { pad },
        hi + pad,
    )
}

type DErr<DB> = DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>;

fn draw<DB: DrawingBackend>(root: DrawingArea<DB, Shift>, r: &ReplayFigure) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    inner(&root, r).map_err(|e: DErr<DB>| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

fn inner<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &ReplayFigure,
) -> Result<(), DErr<DB>>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (title, rest) = root.split_vertically(36);
    title.titled(
        &format!(
            "Replay of {} — {} frames, {} estimates",
            r.image_topic,
            r.rows.len(),
            r.estimates
        ),
        ("sans-serif", 20),
    )?;
    let panels = rest.split_evenly((3, 1));
    let n = r.rows.len().max(2) as f64;
    let frames = 0f64..(n - 1.0);
    let foe_c = RGBColor(0, 90, 200);
    let centre_c = RGBColor(220, 90, 0);
    let field_c = RGBColor(0, 150, 60);
    let truth_c = RGBColor(0, 0, 0);

    // (a) τ per frame
    let truth: Vec<Option<f64>> = r.rows.iter().map(|row| row.truth_tau_s).collect();
    let (_, tmax) = range(
        r.rows
            .iter()
            .flat_map(|x| [x.tau_foe_s, x.tau_centre_s, x.tau_field_s])
            .chain(truth.iter().flatten().copied())
            .filter(|t| *t > 0.0),
        true,
    );
    let tmax = match truth.iter().flatten().copied().reduce(f64::max) {
        Some(m) => tmax.min(2.0 * m).max(1.2 * m),
        None => tmax,
    };
    let mut c = ChartBuilder::on(&panels[0])
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .caption("time to contact", ("sans-serif", 16))
        .build_cartesian_2d(frames.clone(), 0f64..tmax)?;
    c.configure_mesh()
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("frame")
        .y_desc("τ (s)")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let in_range = |v: f64| finite(v).filter(|v| *v >= 0.0 && *v <= tmax);
    let mut labelled = false;
    // centre first, then the FOE estimate (the paper's), the whole-field fit on top
    for (name, colour, pick) in [
        (
            "τ centre (eq. 2)",
            centre_c,
            (|x: &ReplayPlotRow| x.tau_centre_s) as fn(&_) -> f64,
        ),
        ("τ FOE (eq. 20/21)", foe_c, |x| x.tau_foe_s),
        ("τ whole field", field_c, |x| x.tau_field_s),
    ] {
        let segs = runs(r.rows.iter().map(|x| (x.frame as f64, in_range(pick(x)))));
        let mut first = true;
        for s in segs {
            let series = c.draw_series(LineSeries::new(s.clone(), colour.stroke_width(1)))?;
            if first {
                series.label(name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
                first = false;
                labelled = true;
            }
            c.draw_series(s.into_iter().map(|p| Circle::new(p, 2, colour.filled())))?;
        }
    }
    if truth.iter().any(|t| t.is_some()) {
        let segs = runs(
            r.rows
                .iter()
                .zip(&truth)
                .map(|(x, t)| (x.frame as f64, t.and_then(in_range))),
        );
        let mut first = true;
        for s in segs {
            let series = c.draw_series(LineSeries::new(s, truth_c.stroke_width(2)))?;
            if first {
                series.label("ground truth").legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], truth_c.stroke_width(2))
                });
                first = false;
                labelled = true;
            }
        }
    }
    if labelled {
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()?;
    }

    // (b) FOE track (with the true FOE when the ground truth has it)
    let true_foe: Vec<(f64, f64)> = r
        .rows
        .iter()
        .map(|row| (row.truth_foe_x, row.truth_foe_y))
        .collect();
    let (lo, hi) = range(
        r.rows
            .iter()
            .flat_map(|x| [x.foe_x, x.foe_y])
            .chain(true_foe.iter().flat_map(|&(a, b)| [a, b])),
        false,
    );
    let mut c = ChartBuilder::on(&panels[1])
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .caption("focus of expansion", ("sans-serif", 16))
        .build_cartesian_2d(frames.clone(), lo..hi)?;
    c.configure_mesh()
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("frame")
        .y_desc("FOE (px)")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let in_range = |v: f64| finite(v).filter(|v| *v >= lo && *v <= hi);
    for (name, colour, pick) in [
        (
            "FOE x",
            foe_c,
            (|x: &ReplayPlotRow| x.foe_x) as fn(&_) -> f64,
        ),
        ("FOE y", centre_c, |x| x.foe_y),
    ] {
        let pts: Vec<(f64, f64)> = r
            .rows
            .iter()
            .filter_map(|x| in_range(pick(x)).map(|v| (x.frame as f64, v)))
            .collect();
        c.draw_series(pts.into_iter().map(|p| Circle::new(p, 2, colour.filled())))?
            .label(name)
            .legend(move |(x, y)| Circle::new((x + 9, y), 3, colour.filled()));
    }
    for (name, colour, k) in [("true FOE x", foe_c, 0usize), ("true FOE y", centre_c, 1)] {
        let segs = runs(
            r.rows
                .iter()
                .zip(&true_foe)
                .map(|(x, t)| (x.frame as f64, in_range(if k == 0 { t.0 } else { t.1 }))),
        );
        let mut first = true;
        for s in segs {
            let series = c.draw_series(LineSeries::new(s, colour.mix(0.6).stroke_width(2)))?;
            if first {
                series.label(name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.mix(0.6).stroke_width(2))
                });
                first = false;
            }
        }
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;

    // (c) speeds
    let (lo, hi) = range(
        r.rows.iter().flat_map(|x| [x.cmd_speed, x.measured_speed]),
        true,
    );
    let mut c = ChartBuilder::on(&panels[2])
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .caption(
            "commanded speed (open loop) and measured speed",
            ("sans-serif", 16),
        )
        .build_cartesian_2d(frames, lo..hi)?;
    c.configure_mesh()
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_desc("frame")
        .y_desc("speed (m/s)")
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    let in_range = |v: f64| finite(v).map(|v| v.clamp(lo, hi));
    for (name, colour, pick) in [
        (
            "commanded",
            foe_c,
            (|x: &ReplayPlotRow| x.cmd_speed) as fn(&_) -> f64,
        ),
        ("measured (odometry)", truth_c, |x| x.measured_speed),
    ] {
        let segs = runs(r.rows.iter().map(|x| (x.frame as f64, in_range(pick(x)))));
        let mut first = true;
        for s in segs {
            let series = c.draw_series(LineSeries::new(s, colour.stroke_width(2)))?;
            if first {
                series.label(name).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
                first = false;
            }
        }
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_split_at_gaps() {
        let r = runs(
            [
                (0.0, Some(1.0)),
                (1.0, None),
                (2.0, Some(2.0)),
                (3.0, Some(3.0)),
            ]
            .into_iter(),
        );
        assert_eq!(r, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
        assert_eq!(range([f64::NAN].into_iter(), true), (0.0, 1.0));
    }
}
