//! How much of the frame the flow is computed on: `lk.max_image_pixels` (a larger frame is
//! reduced by area by a power of two, `vision::scale`) and `lk.max_grid_points` (the LK grid
//! stops growing with the image) — README, "Flow and pipeline speed". The README's table comes
//! from `python3 benches/resolution.py` (rendered scenes through bags); here two of its rows,
//! rendered frame by frame into the node's `Pipeline`, each held near the value measured:
//! - 1280×720 floor_wall seed 11: halved (the default, 640×360, 9,216 points), full
//!   resolution (bounded grid, 11,440 points) and the full grid (36,864 points);
//! - 640×480 floor_close seed 4, the row halving costs most: full resolution (the default up to
//!   800×600) against halved (`lk.max_image_pixels: 262144`, the faster setting).
//!
//! Both also check that what is reported in pixels (the FOE, the grid flow) is in the input
//! image's pixels whatever the reduction.
//!
//! `cargo test --release --test resolution -- --nocapture` prints the figures.

use flow_docking::params::{ParamValue, Params};
use flow_docking::pipeline::Pipeline;
use flow_docking::sim::scenario::{self, ScenarioOptions};
use flow_docking::vision::GreyImage;
use flow_docking::vision::lk::LkParams;
use flow_docking::vision::lk::grid::Grid;

#[test]
fn the_grid_bound_leaves_small_images_alone_and_coarsens_large_ones() {
    let p = LkParams::default();
    assert_eq!(p.max_grid_points, 12_800);
    for (w, h, step, points) in [
        (320, 240, 5, 3_072),
        (640, 480, 5, 12_288),
        (1280, 720, 9, 11_440),
        (1920, 1080, 13, 12_432),
        (800, 600, 7, 9_890),
    ] {
        let s = p.grid_step_for(w, h);
        let g = Grid::covering(w, h, s);
        println!("{w}x{h}: step {s}, {} points", g.len());
        assert_eq!((s, g.len()), (step, points), "{w}x{h}");
        // The smallest such step: one less is over the bound.
        if s > p.grid_step {
            assert!(Grid::covering(w, h, s - 1).len() > p.max_grid_points);
        }
    }
    let unbounded = LkParams {
        max_grid_points: 0,
        ..LkParams::default()
    };
    assert_eq!(unbounded.grid_step_for(1920, 1080), 5);
    // A bound below one point per image still ends on a grid.
    let one = LkParams {
        max_grid_points: 1,
        ..LkParams::default()
    };
    assert!(Grid::covering(64, 48, one.grid_step_for(64, 48)).len() >= 1);
}

/// What one configuration made of a rendered approach.
struct Run {
    /// Field τ over the last two thirds: coverage, median and p90 relative error.
    field: (f64, f64, f64),
    /// Largest grid seen (points) and the processing size.
    points: usize,
    processing: (usize, usize),
    /// Median distance of the valid sign-count FOE from the true one, input pixels, and on how
    /// many frames.
    foe_px: (f64, usize),
    /// The grid flow's first and last positions, input pixels.
    grid_span: ((f32, f32), (f32, f32)),
}

fn quantile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn run(scen: &str, size: (u32, u32), seed: u64, sets: &[(&str, i64)]) -> Run {
    let mut params = Params::default();
    for (k, v) in sets {
        params.set(k, &ParamValue::Int(*v)).unwrap();
    }
    let sc = scenario::build(
        scen,
        &ScenarioOptions {
            seed,
            size: Some(size),
            ..Default::default()
        },
    )
    .unwrap();
    let mut r = sc.renderer().unwrap();
    let mut p = Pipeline::new(params).unwrap();
    let gt = sc.ground_truth();
    let mut img = GreyImage::default();
    let (mut points, mut processing, mut grid_span) = (0, (0, 0), ((0.0, 0.0), (0.0, 0.0)));
    let (mut est, mut truth, mut foe) = (vec![], vec![], vec![]);
    let start = sc.frames() / 3;
    for i in 0..sc.frames() {
        sc.render_grey8(&mut r, i, &mut img);
        let out = p.on_frame(&sc.frame(i, &img));
        let g = p.estimator().grid_flow();
        if g.len() > points {
            points = g.len();
            grid_span = (g.position(0, 0), g.position(g.cols - 1, g.rows - 1));
        }
        processing = p.estimator().processing_size();
        let e = out.estimate.as_ref();
        est.push(e.map_or(f64::NAN, |e| e.field.tau));
        truth.push(gt[i].tau_s);
        if i >= start
            && let (Some(e), Some(fx), Some(fy)) = (e, gt[i].foe_x, gt[i].foe_y)
            && e.foe.valid
        {
            foe.push(((e.foe.x - fx).powi(2) + (e.foe.y - fy).powi(2)).sqrt());
        }
    }
    let (mut e, mut of) = (Vec::new(), 0);
    for (x, t) in est[start..].iter().zip(&truth[start..]) {
        if *t > 0.0 && t.is_finite() {
            of += 1;
            if x.is_finite() {
                e.push((x - t).abs() / t);
            }
        }
    }
    assert!(!e.is_empty(), "{scen}: no field estimate at all");
    assert!(!foe.is_empty(), "{scen}: no valid FOE at all");
    let cov = e.len() as f64 / of as f64;
    Run {
        field: (cov, quantile(&mut e, 0.5), quantile(&mut e, 0.9)),
        points,
        processing,
        foe_px: (quantile(&mut foe, 0.5), foe.len()),
        grid_span,
    }
}

fn show(what: &str, r: &Run) {
    println!(
        "{what}: flow at {}x{}, {} points, grid ({:.1}, {:.1})..({:.1}, {:.1}) px; field τ {:.0} % / {:.2} % / {:.2} %; \
         FOE {:.1} px median from the truth on {} frames",
        r.processing.0,
        r.processing.1,
        r.points,
        r.grid_span.0.0,
        r.grid_span.0.1,
        r.grid_span.1.0,
        r.grid_span.1.1,
        100.0 * r.field.0,
        100.0 * r.field.1,
        100.0 * r.field.2,
        r.foe_px.0,
        r.foe_px.1
    );
}

/// `x` within ±(30 % + `abs`) of the measured `m` (the tolerance of `tests/field_rendered.rs`).
fn near(x: f64, m: f64, abs: f64) -> bool {
    (x - m).abs() <= 0.3 * m + abs
}

#[test]
fn halving_1280x720_keeps_the_full_resolution_tau_errors() {
    let half = run("floor_wall", (1280, 720), 11, &[]);
    let full = run("floor_wall", (1280, 720), 11, &[("lk.max_image_pixels", 0)]);
    let grid = run(
        "floor_wall",
        (1280, 720),
        11,
        &[("lk.max_image_pixels", 0), ("lk.max_grid_points", 0)],
    );
    show("halved (default)", &half);
    show("full resolution", &full);
    show("full resolution, full grid", &grid);
    assert_eq!(half.processing, (640, 360));
    assert_eq!(
        (full.processing, grid.processing),
        ((1280, 720), (1280, 720))
    );
    assert_eq!(
        (half.points, full.points, grid.points),
        (9_216, 11_440, 36_864)
    );
    // The halved grid is reported in input pixels: step 10 from (2.5 + 2·x0', …), spanning the
    // frame as the full one does.
    assert!(half.grid_span.0.0 < 10.0 && half.grid_span.1.0 > 1260.0 && half.grid_span.1.1 > 700.0);
    // Measured (README table): 100 % / 0.2 % / 0.3 % all three ways; the FOE 97 % of frames.
    for (what, r) in [("halved", &half), ("full", &full), ("full grid", &grid)] {
        let (c, m, p) = r.field;
        assert!(c >= 0.98, "{what}: coverage {c}");
        assert!(m <= 0.005 && p <= 0.01, "{what}: median {m}, p90 {p}");
    }
    assert!(half.field.1 <= full.field.1 * 1.3 + 0.001);
    assert!(half.field.2 <= full.field.2 * 1.3 + 0.002);
    // The same FOE in input pixels (a mapping error would put it s·x' + (s − 1)/2 apart).
    assert!(
        half.foe_px.0 <= full.foe_px.0 * 1.5 + 2.0,
        "FOE {} vs {} px",
        half.foe_px.0,
        full.foe_px.0
    );
}

#[test]
fn halving_640x480_costs_what_the_readme_says() {
    let half = run(
        "floor_close",
        (640, 480),
        4,
        &[("lk.max_image_pixels", 262_144)],
    );
    let full = run("floor_close", (640, 480), 4, &[]);
    show("halved (lk.max_image_pixels: 262144)", &half);
    show("full resolution (default)", &full);
    assert_eq!((half.processing, full.processing), ((320, 240), (640, 480)));
    assert_eq!((half.points, full.points), (3_072, 12_288));
    // Measured (README table): halved 100 % / 1.0 % / 2.4 %, full 100 % / 0.4 % / 1.0 %.
    assert!(half.field.0 >= 0.98 && full.field.0 >= 0.98);
    assert!(near(half.field.1, 0.010, 0.003) && near(half.field.2, 0.024, 0.005));
    assert!(near(full.field.1, 0.004, 0.003) && near(full.field.2, 0.010, 0.005));
    assert!(half.foe_px.0 <= full.foe_px.0 * 2.0 + 2.0);
}
