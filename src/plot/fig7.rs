//! The paper's Fig. 7 for simulated docking: (a) velocity–distance profile of every trial beside
//! the theoretical profile (eq. 30/31, "integration of (27) in discrete time" from each
//! trial's start), (b) the paths of the robot in the ground plane (x toward the wall, y left).

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::control::law::discrete_profile;
use crate::params::Params;

/// How a trial ended, as the figure colours it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ending {
    Docked,
    Collided,
    /// Aborted or timed out (grey).
    Stopped,
}

/// One sample of a trial's track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackPoint {
    /// Robot's front to the wall (m).
    pub front_distance: f64,
    /// Forward speed (m/s).
    pub speed: f64,
    /// Lateral position (m, left).
    pub y: f64,
    /// Camera to the wall (m).
    pub camera_distance: f64,
}

/// One trial as the figure draws it.
#[derive(Clone, Debug, PartialEq)]
pub struct Trial {
    pub ending: Ending,
    /// Camera distance (m) and speed (m/s) at the start (the theory curve starts there).
    pub start_distance: f64,
    pub start_speed: f64,
    pub profile: Vec<TrackPoint>,
}

/// Writes the figure; PNG or SVG by the file extension.
pub fn write_fig7(
    path: &Path,
    params: &Params,
    results: &[Trial],
    fps: f64,
    title: &str,
) -> anyhow::Result<()> {
    super::init_fonts();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("png")
        .to_ascii_lowercase();
    let size = (1400u32, 560u32);
    if ext == "svg" {
        let root = SVGBackend::new(path, size).into_drawing_area();
        draw(&root, params, results, fps, title)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    } else {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        draw(&root, params, results, fps, title)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

fn colour(o: Ending, i: usize) -> RGBColor {
    match o {
        Ending::Collided => RGBColor(220, 30, 30),
        Ending::Stopped => RGBColor(150, 150, 150),
        Ending::Docked => {
            let pal = [
                RGBColor(31, 119, 180),
                RGBColor(44, 160, 44),
                RGBColor(148, 103, 189),
                RGBColor(23, 190, 207),
                RGBColor(140, 86, 75),
                RGBColor(188, 189, 34),
            ];
            pal[i % pal.len()]
        }
    }
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    params: &Params,
    results: &[Trial],
    fps: f64,
    title: &str,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{x:?}");
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(e)?;
    let (left, right) = root.split_horizontally(760);

    // (a) velocity vs distance.
    let dmax = results
        .iter()
        .flat_map(|r| r.profile.iter().map(|s| s.front_distance))
        .fold(0.5f64, f64::max)
        * 1.02;
    let vmax = results
        .iter()
        .flat_map(|r| r.profile.iter().map(|s| s.speed))
        .fold(0.05f64, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&left)
        .caption("(a) velocity–distance profiles", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..dmax, 0.0..vmax)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("distance of the robot's front to the wall (m)")
        .y_desc("forward speed (m/s)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(e)?;
    let law = crate::pipeline::config::law(params);
    let dt = 1.0 / fps;
    let mut theory_drawn = false;
    for r in results {
        // Theory: eq. 30/31 from this trial's start (camera distance, speed).
        let off = params.camera_front_offset;
        let th = discrete_profile(
            r.start_distance,
            r.start_speed,
            &law,
            |_| dt,
            100_000,
            params.standoff_distance + off,
        );
        let s = chart
            .draw_series(LineSeries::new(
                th.iter().map(|p| (p.z - off, p.v)),
                BLACK.mix(0.35).stroke_width(1),
            ))
            .map_err(e)?;
        if !theory_drawn {
            s.label("theory: eq. 30/31 from each start")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.mix(0.5)));
            theory_drawn = true;
        }
    }
    for (i, r) in results.iter().enumerate() {
        let c = colour(r.ending, i);
        chart
            .draw_series(LineSeries::new(
                r.profile.iter().map(|s| (s.front_distance, s.speed)),
                c.stroke_width(2),
            ))
            .map_err(e)?;
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            [
                (params.standoff_distance, 0.0),
                (params.standoff_distance, vmax),
            ],
            RGBColor(200, 120, 0).stroke_width(1),
        )))
        .map_err(e)?
        .label(format!(
            "stand-off {:.0} cm",
            params.standoff_distance * 100.0
        ))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RGBColor(200, 120, 0)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;

    // (b) paths: y (left) horizontally, distance to the wall vertically as in the paper.
    let ymax = results
        .iter()
        .flat_map(|r| r.profile.iter().map(|s| s.y.abs()))
        .fold(0.2f64, f64::max)
        * 1.2;
    let xmax = results
        .iter()
        .flat_map(|r| r.profile.iter().map(|s| s.camera_distance))
        .fold(0.5f64, f64::max)
        * 1.02;
    let mut chart = ChartBuilder::on(&right)
        .caption("(b) paths (wall at the bottom)", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-ymax..ymax, 0.0..xmax)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("lateral position y (m, robot's left to the right)")
        .y_desc("camera distance to the wall (m)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(e)?;
    for (i, r) in results.iter().enumerate() {
        let c = colour(r.ending, i);
        chart
            .draw_series(LineSeries::new(
                r.profile.iter().map(|s| (s.y, s.camera_distance)),
                c.stroke_width(2),
            ))
            .map_err(e)?;
    }
    Ok(())
}
