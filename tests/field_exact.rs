//! The whole-field estimator (`estimator::field`) on exact motion fields (eqs. 7–8), through the
//! full `Estimator`: rotations far beyond eq. 23's bound (the flow's zero leaves the image),
//! slant up to ±20°, heading up to ±10°; Gaussian flow noise; a wall above a visible floor; lens
//! distortion. Figures are printed (`cargo test --release --test field_exact -- --nocapture`) and
//! asserted near what they achieve; a NaN or a missing estimate fails.

use flow_docking::camera::{Distortion, Intrinsics};
use flow_docking::estimator::motion_field::{self, CameraMotion, Plane};
use flow_docking::estimator::{Estimator, RegionFlow, Validity};
use flow_docking::params::Params;
use flow_docking::pipeline::config;
use flow_docking::vision::FlowField;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 1.0 / 30.0;

fn camera() -> Intrinsics {
    Intrinsics::pinhole(640, 480, 525.0, 522.0, 318.6, 241.2)
}

/// No patch flow: the whole-field estimate needs the grid only.
struct NoRegion;
impl RegionFlow for NoRegion {
    fn region_flow(&mut self, x0: f32, y0: f32, _: f32, _: f32, step: f32, out: &mut FlowField) {
        out.reset(0, 0, x0, y0, step);
    }
}

fn grid(k: &Intrinsics) -> FlowField {
    let mut g = FlowField::default();
    g.reset(
        (k.width as usize - 1) / 5 + 1,
        (k.height as usize - 1) / 5 + 1,
        0.0,
        0.0,
        5.0,
    );
    g
}

/// A plane ρ = n·p (n = (−a, −b, 1)/Z0) under (t, ω): the exact per-frame displacement (px).
fn plane_flow(k: &Intrinsics, t: [f64; 3], w: [f64; 3], n: [f64; 3], x: f64, y: f64) -> (f64, f64) {
    let (px, py) = k.normalise(x, y);
    let rho = n[0] * px + n[1] * py + n[2];
    let u = rho * (px * t[2] - t[0]) + w[0] * px * py - w[1] * (1.0 + px * px) + w[2] * py;
    let v = rho * (py * t[2] - t[1]) + w[0] * (1.0 + py * py) - w[1] * px * py - w[2] * px;
    (u * k.fx * DT, v * k.fy * DT)
}

fn median(v: &mut [f64]) -> f64 {
    assert!(!v.is_empty());
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The largest value; NaN anywhere is a failure, not a small number.
fn max_of(v: &[f64]) -> f64 {
    assert!(v.iter().all(|x| x.is_finite()), "non-finite error in {v:?}");
    flow_docking::stats::max_or_nan(v.iter().cloned())
}

struct Case {
    t: [f64; 3],
    w: [f64; 3],
    plane: Plane,
    /// τ along the direction of travel, s (the plane is reached at s = 1/(n·t)).
    truth: f64,
}

/// Random approach: speed 0.2–0.8 m/s from 0.6–3 m, slant and tilt up to ±20°, heading up to
/// ±10°, and a rotation 1.5–5× the eq. 23 bound, so the flow's zero lies outside the image.
fn random_case(rng: &mut ChaCha8Rng, k: &Intrinsics) -> Case {
    let speed: f64 = rng.random_range(0.2..0.8);
    let z0: f64 = rng.random_range(0.6..3.0);
    let deg = |d: f64| d.to_radians().tan();
    let a = deg(rng.random_range(-20.0..20.0));
    let b = deg(rng.random_range(-20.0..20.0));
    let (hx, hy) = (
        deg(rng.random_range(-10.0..10.0)),
        deg(rng.random_range(-10.0..10.0)),
    );
    let l = (1.0 + hx * hx + hy * hy).sqrt();
    let t = [speed * hx / l, speed * hy / l, speed / l];
    // Eq. 23: |ω_y| ≤ T k / (Z (f + k²/f)) keeps the zero inside; go well beyond it.
    let kx = 0.5 * k.width as f64;
    let bound = t[2] * kx / (z0 * (k.fx + kx * kx / k.fx));
    let over = rng.random_range(1.5..5.0);
    let sign = |r: &mut ChaCha8Rng| if r.random::<bool>() { 1.0 } else { -1.0 };
    let w = [
        sign(rng) * over * bound * rng.random_range(0.3..1.0),
        sign(rng) * over * bound,
        rng.random_range(-0.05..0.05),
    ];
    let plane = Plane { z0, a, b };
    let n = [-a / z0, -b / z0, 1.0 / z0];
    let truth = 1.0 / (n[0] * t[0] + n[1] * t[1] + n[2] * t[2]);
    Case { t, w, plane, truth }
}

fn estimate(p: &Params, k: &Intrinsics, g: &FlowField) -> flow_docking::estimator::Estimate {
    let mut est = Estimator::new(config::estimator(p));
    est.estimate_from_flow(
        1.0,
        DT,
        k,
        k.width as usize,
        k.height as usize,
        g,
        &mut NoRegion,
    )
}

#[test]
fn exact_fields_with_the_flows_zero_outside_the_image() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(1301);
    let mut g = grid(&k);
    let p = Params::default();
    let (mut errs, mut outside, mut foe_valid) = (Vec::new(), 0, 0);
    for _ in 0..200 {
        let c = random_case(&mut rng, &k);
        let m = CameraMotion { t: c.t, omega: c.w };
        g.fill_with(|x, y| {
            let (u, v) = motion_field::flow(&k, &m, &c.plane, x as f64, y as f64);
            ((u * DT) as f32, (v * DT) as f32)
        });
        let inside = motion_field::focus_of_expansion(&k, &m, &c.plane).is_some_and(|(x, y)| {
            (0.0..k.width as f64).contains(&x) && (0.0..k.height as f64).contains(&y)
        });
        outside += (!inside) as usize;
        let e = estimate(&p, &k, &g);
        foe_valid += e.foe.valid as usize;
        assert_eq!(e.field.validity, Validity::Valid, "{:?}", e.field);
        errs.push((e.field.tau / c.truth - 1.0).abs());
    }
    let worst = max_of(&errs);
    let med = median(&mut errs);
    println!(
        "exact fields: 200 cases, the flow's zero outside the image in {outside}, FOE estimator valid on {foe_valid}; τ_field relative error median {med:.2e}, max {worst:.2e}"
    );
    // Achieved (seeded, README): the zero outside in all 200, median 5.5e-9, max 4.0e-8 (the
    // grid stores f32 displacements); asserted at 2×/1.5×.
    assert_eq!(
        outside, 200,
        "the cases must leave the FOE out of the image"
    );
    assert!(med < 1e-8 && worst < 6e-8, "median {med}, max {worst}");
}

#[test]
fn exact_fields_with_gaussian_flow_noise() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(1302);
    let mut g = grid(&k);
    let p = Params::default();
    let mut errs = Vec::new();
    let mut z = Vec::new();
    for _ in 0..100 {
        let c = random_case(&mut rng, &k);
        let m = CameraMotion { t: c.t, omega: c.w };
        let noise = rand_distr_normal(&mut rng, 2 * g.len());
        let mut i = 0;
        g.fill_with(|x, y| {
            let (u, v) = motion_field::flow(&k, &m, &c.plane, x as f64, y as f64);
            i += 2;
            (
                (u * DT + 0.1 * noise[i - 2]) as f32,
                (v * DT + 0.1 * noise[i - 1]) as f32,
            )
        });
        let e = estimate(&p, &k, &g);
        assert_eq!(e.field.validity, Validity::Valid, "{:?}", e.field);
        let rel = e.field.tau / c.truth - 1.0;
        errs.push(rel.abs());
        // The standard error of τ is se(D)/D; independent noise here (no LK window overlap),
        // so the reported error is conservative: |error|/se well below 1 on average.
        z.push(rel.abs() / (e.field.divergence_se / e.field.divergence));
    }
    let worst = max_of(&errs);
    let med = median(&mut errs);
    let zmed = median(&mut z);
    println!(
        "exact fields + N(0, 0.1 px) flow noise: 100 cases, τ_field relative error median {:.3} %, max {:.3} %; median |error|/se {zmed:.2}",
        100.0 * med,
        100.0 * worst
    );
    // Achieved: median 0.25 %, max 3.4 % (τ 0.8–15 s: per-frame flows of 0.05–3 px, so the
    // noise is up to twice the slowest flow). Independent noise is the worst case for the
    // lattice of every 3rd vector the fit uses at 640×480 (`field.max_vectors` 2000): with
    // all 12,288 it was median 0.09 %, max 0.6 %; LK's own errors are correlated over its
    // windows, where the lattice loses little (README).
    // Achieved (seeded, README): median 0.25 %, max 3.4 %; asserted at 1.4×/1.5×.
    assert!(med < 0.0035, "median {med}");
    assert!(worst < 0.05, "max {worst}");
    assert!(
        zmed < 1.0,
        "the standard error must cover the error: {zmed}"
    );
}

/// Box–Muller standard normals (rand's distributions crate is not a dependency).
fn rand_distr_normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n)
        .map(|_| {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        })
        .collect()
}

#[test]
fn wall_above_a_visible_floor() {
    let k = camera();
    let mut rng = ChaCha8Rng::seed_from_u64(1303);
    let mut g = grid(&k);
    let p = Params::default();
    let mut errs = Vec::new();
    let mut floor_share = Vec::new();
    for _ in 0..60 {
        // Camera 0.15–0.5 m above the floor, wall 1–5 m ahead, pitched down up to 4°, moving
        // parallel to the floor; the wall slanted (yaw) up to ±15°; rotation jitter.
        let h: f64 = rng.random_range(0.15..0.5);
        let z0: f64 = rng.random_range(1.0..5.0);
        let pitch: f64 = rng.random_range(0.0..4f64.to_radians());
        let yaw: f64 = rng.random_range(-15f64.to_radians()..15f64.to_radians());
        let speed: f64 = rng.random_range(0.2..0.6);
        let (sp, cp) = (pitch.sin(), pitch.cos());
        // Camera frame (x right, y down, z forward) pitched down by `pitch`: the world's up is
        // (0, −cp, −sp), so the floor (h below) has ρ = (cp·Y + sp)/h.
        let floor = [0.0, cp / h, sp / h];
        // The wall's normal (forward, yawed) and its inverse-depth vector at distance z0.
        let nw = [yaw.sin(), -sp * yaw.cos(), cp * yaw.cos()];
        let wall = nw.map(|c| c / z0);
        // Travel along the floor: forward is (0, −sin, cos) in the pitched camera frame.
        let t = [0.0, -speed * sp, speed * cp];
        let w = [
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.02..0.02),
        ];
        let truth = 1.0 / (wall[0] * t[0] + wall[1] * t[1] + wall[2] * t[2]);
        let mut on_floor = 0usize;
        g.fill_with(|x, y| {
            let (px, py) = k.normalise(x as f64, y as f64);
            let rw = wall[0] * px + wall[1] * py + wall[2];
            let rf = floor[1] * py + floor[2];
            let n = if rf > rw {
                on_floor += 1;
                floor
            } else {
                wall
            };
            let (u, v) = plane_flow(&k, t, w, n, x as f64, y as f64);
            (u as f32, v as f32)
        });
        floor_share.push(on_floor as f64 / g.len() as f64);
        let e = estimate(&p, &k, &g);

        assert_eq!(e.field.validity, Validity::Valid, "{:?}", e.field);
        errs.push((e.field.tau / truth - 1.0).abs());
    }
    let worst = max_of(&errs);
    let med = median(&mut errs);
    let (fmin, fmax) = (
        flow_docking::stats::min_or_nan(floor_share.iter().copied()),
        max_of(&floor_share),
    );
    println!(
        "wall + floor exact fields: 60 cases (floor {:.0}–{:.0} % of the image), wall τ relative error median {med:.1e}, max {worst:.1e}",
        100.0 * fmin,
        100.0 * fmax,
    );
    // Achieved (seeded, README): floor 24–52 % of the image, wall τ median 1.9e-9, max 1.1e-7
    // (the floor is a plane of its own); asserted at 2×.
    assert!(fmin > 0.2 && fmax > 0.5, "floor share {fmin}..{fmax}");
    assert!(med < 4e-9 && worst < 2.2e-7, "median {med}, max {worst}");
}

/// Exact flow seen through a wide-angle lens: τ with the distortion model, and without it.
#[test]
fn wide_angle_distortion_with_and_without_the_model() {
    let mut rng = ChaCha8Rng::seed_from_u64(1304);
    // A ~110° diagonal webcam-class lens, 640×480, f = 300 px.
    let mut k = Intrinsics::pinhole(640, 480, 300.0, 300.0, 321.0, 238.5);
    k.distortion =
        Distortion::from_camera_info("plumb_bob", &[-0.32, 0.11, 0.0004, -0.0003, -0.018]).unwrap();
    let mut k0 = k;
    k0.distortion = Distortion::None;
    let mut g = grid(&k);
    let p = Params::default();
    let (mut with, mut without) = (Vec::new(), Vec::new());
    for _ in 0..60 {
        let c = random_case(&mut rng, &k);
        let n = [
            -c.plane.a / c.plane.z0,
            -c.plane.b / c.plane.z0,
            1.0 / c.plane.z0,
        ];
        // Rotation of a few mrad per frame (as a robot's), not beyond eq. 23 here.
        let w = c.w.map(|v| 0.2 * v);
        let truth = 1.0 / (n[0] * c.t[0] + n[1] * c.t[1] + n[2] * c.t[2]);
        g.fill_with(|x, y| {
            let Some((px, py)) = k.undistort(x as f64, y as f64) else {
                return (f32::NAN, f32::NAN);
            };
            let rho = n[0] * px + n[1] * py + n[2];
            let u =
                rho * (px * c.t[2] - c.t[0]) + w[0] * px * py - w[1] * (1.0 + px * px) + w[2] * py;
            let v =
                rho * (py * c.t[2] - c.t[1]) + w[0] * (1.0 + py * py) - w[1] * px * py - w[2] * px;
            let (qx, qy) = k.project(px + u * DT, py + v * DT);
            ((qx - x as f64) as f32, (qy - y as f64) as f32)
        });
        let e = estimate(&p, &k, &g);
        let e0 = estimate(&p, &k0, &g);
        assert_eq!(e.field.validity, Validity::Valid);
        with.push((e.field.tau / truth - 1.0).abs());
        without.push(if e0.field.tau.is_finite() {
            (e0.field.tau / truth - 1.0).abs()
        } else {
            f64::INFINITY
        });
    }
    let (mw, xw) = (median(&mut with.clone()), max_of(&with));
    let mo = median(&mut without);
    println!(
        "wide-angle lens (k1 = −0.32): τ_field relative error with the distortion model median {mw:.1e}, max {xw:.1e}; ignoring it median {:.1} %",
        100.0 * mo
    );
    // Achieved (seeded, README): with the model max 6e-9 (the field is exact in undistorted
    // coordinates); ignoring the lens median 5.7 %. Asserted at 2× / within 20 %.
    assert!(xw < 1.2e-8, "with the model: median {mw}, max {xw}");
    assert!(
        (0.045..0.069).contains(&mo),
        "ignoring a wide-angle lens: median {mo}"
    );
}
