//! A heat map of one figure over a two-parameter grid (`simulate --sweep`): one cell per
//! setting, its value printed in it, settings with failures (collisions, aborts, timeouts)
//! hatched in red with their count, the recommended one outlined.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// One cell: the figure and the setting's failures.
#[derive(Clone, Copy, Debug)]
pub struct Cell {
    pub value: f64,
    pub failures: usize,
}

/// Writes the heat map (PNG or SVG by extension). `cells[i][j]` is x value `i`, y value `j`
/// (`None`: not run). `best`: the (i, j) to outline.
pub fn write_heatmap(
    path: &Path,
    title: &str,
    x: (&str, &[String]),
    y: (&str, &[String]),
    cells: &[Vec<Option<Cell>>],
    best: Option<(usize, usize)>,
) -> anyhow::Result<()> {
    super::init_fonts();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("png")
        .to_ascii_lowercase();
    let size = (
        (260 + 90 * x.1.len() as u32).clamp(520, 1800),
        (200 + 60 * y.1.len() as u32).clamp(400, 1400),
    );
    if ext == "svg" {
        let root = SVGBackend::new(path, size).into_drawing_area();
        draw(&root, title, x, y, cells, best)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    } else {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        draw(&root, title, x, y, cells, best)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

/// A perceptually ordered ramp (viridis' end points and middle), t in [0, 1].
fn ramp(t: f64) -> RGBColor {
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let f = t * (stops.len() - 1) as f64;
    let i = (f.floor() as usize).min(stops.len() - 2);
    let w = f - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * w).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x: (&str, &[String]),
    y: (&str, &[String]),
    cells: &[Vec<Option<Cell>>],
    best: Option<(usize, usize)>,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{x:?}");
    root.fill(&WHITE).map_err(e)?;
    let (nx, ny) = (x.1.len(), y.1.len());
    let values: Vec<f64> = cells
        .iter()
        .flatten()
        .flatten()
        .map(|c| c.value)
        .filter(|v| v.is_finite())
        .collect();
    let lo = values.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = values.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
        .map_err(e)?;
    let xs = x.1.to_vec();
    let ys = y.1.to_vec();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(x.0)
        .y_desc(y.0)
        .x_labels(nx * 2 + 1)
        .y_labels(ny * 2 + 1)
        .x_label_formatter(&|v| {
            let i = (v - 0.5).round();
            if (v - 0.5 - i).abs() < 1e-6 && i >= 0.0 {
                xs.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_label_formatter(&|v| {
            let j = (v - 0.5).round();
            if (v - 0.5 - j).abs() < 1e-6 && j >= 0.0 {
                ys.get(j as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(e)?;
    for (i, col) in cells.iter().enumerate() {
        for (j, c) in col.iter().enumerate() {
            let (x0, y0) = (i as f64, j as f64);
            let Some(c) = c else { continue };
            let fill = if c.failures > 0 {
                RGBColor(200, 60, 60)
            } else if c.value.is_finite() {
                ramp((c.value - lo) / span)
            } else {
                RGBColor(190, 190, 190)
            };
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                    fill.filled(),
                )))
                .map_err(e)?;
            let text = if c.failures > 0 {
                format!("{} failed", c.failures)
            } else if c.value.is_finite() {
                format!("{:.1}", c.value)
            } else {
                "-".into()
            };
            let dark = c.failures == 0 && c.value.is_finite() && (c.value - lo) / span < 0.6;
            let colour = if dark || c.failures > 0 { WHITE } else { BLACK };
            chart
                .draw_series(std::iter::once(Text::new(
                    text,
                    (x0 + 0.5, y0 + 0.5),
                    ("sans-serif", 15).into_font().color(&colour).pos(
                        plotters::style::text_anchor::Pos::new(
                            plotters::style::text_anchor::HPos::Center,
                            plotters::style::text_anchor::VPos::Center,
                        ),
                    ),
                )))
                .map_err(e)?;
        }
    }
    if let Some((i, j)) = best {
        let (x0, y0) = (i as f64, j as f64);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x0 + 0.04, y0 + 0.04), (x0 + 0.96, y0 + 0.96)],
                ShapeStyle::from(&RGBColor(255, 120, 0)).stroke_width(4),
            )))
            .map_err(e)?;
    }
    Ok(())
}
