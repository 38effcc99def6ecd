//! The estimator on exact motion fields (eq. 7–8): no image noise, so every error here is the
//! method's own (FOE localisation by sign counting, patch placement, the centre estimator's model
//! error). Figures are printed (`cargo test --release --test estimator_exact -- --nocapture`) and
//! asserted.

use flow_docking::camera::Intrinsics;
use flow_docking::estimator::motion_field::{self, CameraMotion, Plane};
use flow_docking::estimator::tau::{self, MotionModel};
use flow_docking::estimator::{Estimator, RegionFlow, Validity};
use flow_docking::params::{ParamValue, Params};
use flow_docking::pipeline::config;
use flow_docking::vision::FlowField;
use flow_docking::vision::divergence::{FitScratch, fit_local};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 1.0 / 30.0;

/// Displacement field = instantaneous flow × Δt, on any grid.
struct Exact {
    k: Intrinsics,
    m: CameraMotion,
    plane: Plane,
}

impl Exact {
    fn fill(&self, out: &mut FlowField) {
        out.fill_with(|x, y| {
            let (u, v) = motion_field::flow(&self.k, &self.m, &self.plane, x as f64, y as f64);
            ((u * DT) as f32, (v * DT) as f32)
        });
    }
}

impl RegionFlow for Exact {
    fn region_flow(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, step: f32, out: &mut FlowField) {
        let cols = ((x1 - x0) / step).floor() as usize + 1;
        let rows = ((y1 - y0) / step).floor() as usize + 1;
        out.reset(cols, rows, x0, y0, step);
        self.fill(out);
    }
}

fn camera() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx: 525.0,
        fy: 522.0,
        cx: 318.6,
        cy: 241.2,
        distortion: flow_docking::camera::Distortion::None,
    }
}

fn grid_of(k: &Intrinsics, step: usize) -> FlowField {
    let mut g = FlowField::default();
    let cols = (k.width as usize - 1) / step + 1;
    let rows = (k.height as usize - 1) / step + 1;
    g.reset(cols, rows, 0.0, 0.0, step as f32);
    g
}

/// A random motion within eq. 23's bound (FOE at most `frac` of the way to the image edge).
struct Case {
    ex: Exact,
    speed: f64,
    model: MotionModel,
}

fn random_case(rng: &mut ChaCha8Rng, k: Intrinsics, rot: bool, slant: bool, heading: bool) -> Case {
    let speed = rng.random_range(0.2..0.8);
    let z0 = rng.random_range(0.6..3.0);
    let (alpha, beta) = if heading {
        (rng.random_range(-0.08..0.08), rng.random_range(-0.05..0.05))
    } else {
        (0.0, 0.0)
    };
    let gamma = 1.0;
    let tz = gamma * speed;
    // Eq. 23: |ω_y| ≤ T k / (Z (f + k²/f)), k the FOE shift to the edge; use up to 60 % of it.
    let kx = 0.5 * k.width as f64;
    let ky = 0.5 * k.height as f64;
    let wy_max = 0.6 * tz * kx / (z0 * (k.fx + kx * kx / k.fx));
    let wx_max = 0.6 * tz * ky / (z0 * (k.fy + ky * ky / k.fy));
    let omega = if rot {
        [
            rng.random_range(-wx_max..wx_max),
            rng.random_range(-wy_max..wy_max),
            0.0,
        ]
    } else {
        [0.0; 3]
    };
    let (a, b) = if slant {
        (rng.random_range(-0.3..0.3), rng.random_range(-0.15..0.15))
    } else {
        (0.0, 0.0)
    };
    let m = CameraMotion {
        t: [alpha * tz, beta * tz, tz],
        omega,
    };
    let plane = Plane { z0, a, b };
    Case {
        ex: Exact { k, m, plane },
        speed,
        model: MotionModel {
            alpha,
            beta,
            gamma,
            slant_a: a,
            slant_b: b,
        },
    }
}

fn params_for(model: &MotionModel, layout: &str) -> Params {
    let mut p = Params::default();
    p.set("patch.layout", &ParamValue::Str(layout.into()))
        .unwrap();
    p.set("motion.alpha", &ParamValue::Double(model.alpha))
        .unwrap();
    p.set("motion.beta", &ParamValue::Double(model.beta))
        .unwrap();
    p.set("surface.slant_a", &ParamValue::Double(model.slant_a))
        .unwrap();
    p.set("surface.slant_b", &ParamValue::Double(model.slant_b))
        .unwrap();
    p
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The largest value, NaN if any is (so a NaN estimate fails its bound).
fn max(v: &[f64]) -> f64 {
    flow_docking::stats::max_or_nan(v.iter().cloned())
}

/// τ_foe evaluated at the TRUE FOE, with D measured by the patch fit on the exact field, matches
/// Z_foe/T_r within 1 % — for every layout, under rotation, slant and heading offset.
#[test]
fn tau_foe_at_true_foe_is_exact() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(20260);
    let mut worst: f64 = 0.0;
    let mut n = 0;
    for _ in 0..300 {
        let mut case = random_case(&mut rng, k, true, true, true);
        let Some(foe) = motion_field::focus_of_expansion(&k, &case.ex.m, &case.ex.plane) else {
            continue;
        };
        let truth = 1.0 / case.ex.plane.inverse_depth(&k, foe.0, foe.1) / case.speed;
        for layout in ["onboard", "four_45", "single_51"] {
            let p = params_for(&case.model, layout);
            let est = Estimator::new(config::estimator(&p));
            let specs = est.config().patches.patches(k.width as usize);
            let mut region = FlowField::default();
            let mut eq = Vec::new();
            for s in &specs {
                let (cx, cy) = (foe.0 + s.dx, foe.1 + s.dy);
                let h = 0.5 * s.size;
                case.ex.region_flow(
                    (cx - h) as f32,
                    (cy - h) as f32,
                    (cx + h) as f32,
                    (cy + h) as f32,
                    1.0,
                    &mut region,
                );
                let fit = fit_local(&region, cx, cy, h, 10, &mut FitScratch::default()).unwrap();
                let d = fit.divergence / DT;
                eq.push(tau::tau_foe(&k, &case.model, foe, (cx, cy), d));
            }
            let tau_est = eq.len() as f64 / eq.iter().map(|t| 1.0 / t).sum::<f64>();
            let rel = (tau_est / truth - 1.0).abs();
            worst = flow_docking::stats::max_or_nan([worst, rel]);
            n += 1;
        }
    }
    println!(
        "τ_foe at the true FOE: {n} cases, worst relative error {:.2e}",
        worst
    );
    // Achieved (seeded, README): 900 cases, worst 1.9e-9 (f32 grid); asserted at 2.5×.
    assert_eq!(n, 900);
    assert!(worst < 5e-9, "worst {worst}");
}

/// The full estimator with the FOE found by sign counting: state and assert the error.
#[test]
fn tau_foe_with_sign_count_foe() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut grid = grid_of(&k, 5);
    // (label, rotation, slant, heading, and the bounds: FOE error median, max (px), τ_foe
    // error median, max) — the README's figures (seeded run: 0.086 / 0.647 px, 0.004 / 0.066 %;
    // 0.183 / 2.881 px, 0.006 / 0.101 %) with a 1.5× margin.
    for (label, rot, slant, heading, bounds) in [
        ("rotation", true, false, false, (0.13, 1.0, 6e-5, 1e-3)),
        (
            "rotation+slant+heading",
            true,
            true,
            true,
            (0.28, 4.3, 9e-5, 1.5e-3),
        ),
    ] {
        let (mut errs, mut foe_errs) = (Vec::new(), Vec::new());
        for _ in 0..120 {
            let mut case = random_case(&mut rng, k, rot, slant, heading);
            let Some(foe) = motion_field::focus_of_expansion(&k, &case.ex.m, &case.ex.plane) else {
                continue;
            };
            // Keep the patches inside the image (the estimator would clip them).
            if foe.0 < 80.0 || foe.0 > 560.0 || foe.1 < 100.0 || foe.1 > 420.0 {
                continue;
            }
            let truth = 1.0 / case.ex.plane.inverse_depth(&k, foe.0, foe.1) / case.speed;
            case.ex.fill(&mut grid);
            let mut est = Estimator::new(config::estimator(&params_for(&case.model, "onboard")));
            let e = est.estimate_from_flow(1.0, DT, &k, 640, 480, &grid, &mut case.ex);
            assert_eq!(e.validity_foe, Validity::Valid, "{e:?}");
            foe_errs.push(((e.foe.x - foe.0).powi(2) + (e.foe.y - foe.1).powi(2)).sqrt());
            errs.push((e.tau_foe / truth - 1.0).abs());
        }
        let (mf, xf) = (median(&mut foe_errs.clone()), max(&foe_errs));
        let (me, xe) = (median(&mut errs.clone()), max(&errs));
        println!(
            "sign-count FOE, onboard patches, {label}: {} cases; FOE error median {mf:.3} px, max {xf:.3} px; τ_foe relative error median {:.3} %, max {:.3} %",
            errs.len(),
            100.0 * me,
            100.0 * xe
        );
        let (bmf, bxf, bme, bxe) = bounds;
        assert_eq!(errs.len(), 120, "every case must keep its FOE inside");
        assert!(
            mf < bmf && xf < bxf,
            "{label}: FOE error median {mf} max {xf} px"
        );
        assert!(
            me < bme && xe < bxe,
            "{label}: τ_foe error median {me} max {xe}"
        );
    }
}

/// Measures how τ_centre (eq. 2, same patches about the principal point) compares, by condition.
/// Truth: the time-to-contact along the direction of travel, Z_travel / T_r.
#[test]
fn tau_centre_bias_by_condition() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut grid = grid_of(&k, 5);
    let mut report = Vec::new();
    for (label, rot, slant, heading) in [
        ("rotation only (fronto-parallel)", true, false, false),
        ("slant only", false, true, false),
        ("heading offset only", false, false, true),
        ("slant + heading", false, true, true),
        ("rotation + slant + heading", true, true, true),
    ] {
        for layout in ["four_45", "onboard"] {
            let (mut ec, mut ef) = (Vec::new(), Vec::new());
            for _ in 0..60 {
                let mut case = random_case(&mut rng, k, rot, slant, heading);
                let Some(foe) = motion_field::focus_of_expansion(&k, &case.ex.m, &case.ex.plane)
                else {
                    continue;
                };
                if foe.0 < 80.0 || foe.0 > 560.0 || foe.1 < 100.0 || foe.1 > 420.0 {
                    continue;
                }
                let [tx, ty, tz] = case.ex.m.t;
                let pl = case.ex.plane;
                // Time to reach the plane along the travel direction: Z0 / (t_z − a t_x − b t_y).
                let t_contact = pl.z0 / (tz - pl.a * tx - pl.b * ty) * (tz / case.speed);
                let z_foe_tau = 1.0 / pl.inverse_depth(&k, foe.0, foe.1) / case.speed;
                case.ex.fill(&mut grid);
                let mut est = Estimator::new(config::estimator(&params_for(&case.model, layout)));
                let e = est.estimate_from_flow(1.0, DT, &k, 640, 480, &grid, &mut case.ex);
                ec.push(e.tau_centre / t_contact - 1.0);
                ef.push(e.tau_foe / z_foe_tau - 1.0);
            }
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let maxabs = |v: &[f64]| flow_docking::stats::max_or_nan(v.iter().map(|x| x.abs()));
            report.push((label, layout, mean(&ec), maxabs(&ec), maxabs(&ef)));
        }
    }
    println!(
        "{:<34} {:<10} {:>14} {:>14} {:>14}",
        "condition", "layout", "τ_centre bias", "τ_centre |max|", "τ_foe |max|"
    );
    for (l, lay, b, m, f) in &report {
        println!(
            "{l:<34} {lay:<10} {:>13.3}% {:>13.3}% {:>13.3}%",
            100.0 * b,
            100.0 * m,
            100.0 * f
        );
    }
    let get = |l: &str, lay: &str| report.iter().find(|r| r.0 == l && r.1 == lay).unwrap();
    // The README's table (seeded run): τ_centre |max| and τ_foe |max| per condition and layout,
    // each held within 20 % (0.01 % absolute where it is zero).
    let table = [
        ("rotation only (fronto-parallel)", "four_45", 0.0, 0.050),
        ("rotation only (fronto-parallel)", "onboard", 2.301, 0.033),
        ("slant only", "four_45", 0.0, 0.003),
        ("slant only", "onboard", 1.516, 0.003),
        ("heading offset only", "four_45", 0.0, 0.0),
        ("heading offset only", "onboard", 0.0, 0.0),
        ("slant + heading", "four_45", 3.477, 0.003),
        ("slant + heading", "onboard", 4.167, 0.003),
        ("rotation + slant + heading", "four_45", 2.943, 0.188),
        ("rotation + slant + heading", "onboard", 6.049, 0.079),
    ];
    for (l, lay, centre, foe) in table {
        let r = get(l, lay);
        for (what, got, want) in [
            ("τ_centre", 100.0 * r.3, centre),
            ("τ_foe", 100.0 * r.4, foe),
        ] {
            assert!(
                (got - want).abs() <= 0.2 * want + 0.01,
                "{l}, {lay}: {what} |max| {got:.3} %, the README says {want:.3} %"
            );
        }
    }
    // Symmetric patches about the principal point cancel the rotational divergence
    // 3(ω_x Y − ω_y X): τ_centre is exact under pure rotation of a fronto-parallel approach,
    // under slant alone and under a heading offset alone; slant × heading biases it (2nd order).
    assert!(get("rotation only (fronto-parallel)", "four_45").3 < 1e-4);
    assert!(get("heading offset only", "four_45").3 < 1e-4);
    assert!(get("slant + heading", "four_45").3 > 0.01);
    // Asymmetric (above-only) patches pick up 3 ω_x Y_p: biased under pitch.
    assert!(get("rotation only (fronto-parallel)", "onboard").3 > 0.01);
    // Slant alone (camera moving along its axis) leaves the mean D about the centre exact.
    assert!(get("slant only", "four_45").3 < 1e-4);
    // Above-only patches about the centre pick up tilt: 3 b Y_p.
    assert!(get("slant only", "onboard").3 > 0.005);
    // The FOE estimator stays within 1 % everywhere.
    assert!(report.iter().all(|r| r.4 < 0.01));
}
