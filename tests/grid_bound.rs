//! `lk.max_grid_points`: the LK grid stops growing with the image (README, "Speed"). Below
//! the bound (320×240, 640×480 at step 5) nothing changes; at 1280×720 the step becomes 9
//! (11,440 points instead of 36,864) and the τ errors stay those of the full grid: the README's
//! table (`python3 benches/grid_bound.py`, five rendered 1280×720 scenes through bags) and here
//! its floor_wall row, rendered frame by frame into the node's `Pipeline` with and without the
//! bound.
//!
//! `cargo test --release --test grid_bound -- --nocapture` prints the figures.

use flow_docking::params::{ParamValue, Params};
use flow_docking::pipeline::{Frame, FrameImage, Pipeline};
use flow_docking::sim::scenario::{self, ScenarioOptions};
use flow_docking::vision::GreyImage;
use flow_docking::vision::lk::LkParams;
use flow_docking::vision::lk::grid::Grid;

#[test]
fn the_bound_leaves_small_images_alone_and_coarsens_large_ones() {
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

/// Field τ over the last two thirds: (coverage, median, p90) of the relative error, and the
/// largest grid seen.
fn field_errors(params: Params) -> ((f64, f64, f64), usize) {
    let sc = scenario::build(
        "floor_wall",
        &ScenarioOptions {
            seed: 11,
            size: Some((1280, 720)),
            ..Default::default()
        },
    )
    .unwrap();
    let k = sc.intrinsics;
    let mut r = sc.renderer().unwrap();
    let mut p = Pipeline::new(params).unwrap();
    let gt = sc.ground_truth();
    let mut img = GreyImage::default();
    let mut points = 0;
    let (mut est, mut truth) = (vec![], vec![]);
    for i in 0..sc.frames() {
        sc.render_grey8(&mut r, i, &mut img);
        let out = p.on_frame(&Frame {
            stamp: sc.stamp(i),
            image: FrameImage::Grey(&img),
            intrinsics: Some(k),
            measured_speed: None,
        });
        points = points.max(p.estimator().grid_flow().len());
        est.push(out.estimate.as_ref().map_or(f64::NAN, |e| e.field.tau));
        truth.push(gt[i].tau_s);
    }
    let start = est.len() / 3;
    let (mut e, mut of) = (Vec::new(), 0);
    for (x, t) in est[start..].iter().zip(&truth[start..]) {
        if *t > 0.0 && t.is_finite() {
            of += 1;
            if x.is_finite() {
                e.push((x - t).abs() / t);
            }
        }
    }
    e.sort_by(f64::total_cmp);
    assert!(!e.is_empty(), "no field estimate at all");
    let q = |p: f64| e[((e.len() - 1) as f64 * p).round() as usize];
    ((e.len() as f64 / of as f64, q(0.5), q(0.9)), points)
}

#[test]
fn the_bounded_grid_keeps_the_full_grids_tau_errors_at_1280x720() {
    let mut unbounded = Params::default();
    unbounded
        .set("lk.max_grid_points", &ParamValue::Int(0))
        .unwrap();
    let ((cb, mb, pb), nb) = field_errors(Params::default());
    let ((cu, mu, pu), nu) = field_errors(unbounded);
    println!(
        "floor_wall 1280x720 seed 11, field τ: bounded {nb} points: {:.0} % / {:.2} % / {:.2} %; \
         unbounded {nu} points: {:.0} % / {:.2} % / {:.2} %",
        100.0 * cb,
        100.0 * mb,
        100.0 * pb,
        100.0 * cu,
        100.0 * mu,
        100.0 * pu
    );
    assert_eq!((nb, nu), (11_440, 36_864));
    // Measured (README table): 100 % / 0.2 % / 0.3 % both ways.
    for (what, c, m, p) in [("bounded", cb, mb, pb), ("unbounded", cu, mu, pu)] {
        assert!(c >= 0.98, "{what}: coverage {c}");
        assert!(m <= 0.005 && p <= 0.01, "{what}: median {m}, p90 {p}");
    }
    assert!(cb >= cu - 0.02, "coverage {cb} vs {cu}");
    assert!(mb <= mu * 1.3 + 0.001, "median {mb} vs {mu}");
    assert!(pb <= pu * 1.3 + 0.002, "p90 {pb} vs {pu}");
}
