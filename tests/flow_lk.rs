//! Pyramidal Lucas–Kanade on rendered image pairs with known motion: translations, a textured
//! wall under the exact homography of a camera looming toward it with small yaw/pitch, a slanted
//! plane, noise; validity on textureless regions; agreement of the fast shared-window solver with
//! the per-point reference; no heap allocation per frame in steady state.

use flow_docking::sim::synthetic::{FlowErrors, Homography, Texture, flow_errors, render_pair};
use flow_docking::vision::{FlowField, FlowStatus, GreyImage, LkParams, LucasKanade};

// ───── allocation counting (per thread, so parallel tests do not disturb each other) ─────
mod alloc_count;
#[global_allocator]
static GLOBAL: alloc_count::Counting = alloc_count::Counting;
fn allocations() -> u64 {
    alloc_count::count()
}

// ───── helpers ─────
const W: usize = 320;
const H: usize = 240;

fn fx() -> f64 {
    (W as f64 / 2.0) / 30f64.to_radians().tan()
}

fn flow_of(lk: &mut LucasKanade, a: &GreyImage, b: &GreyImage, reference: bool) -> FlowField {
    let mut f = FlowField::default();
    lk.push(a);
    lk.push(b);
    assert!(lk.has_pair());
    if reference {
        lk.reference_grid_flow(&mut f);
    } else {
        lk.grid_flow(&mut f);
    }
    f
}

fn evaluate(truth: Homography, seed: u64, noise: f64, reference: bool) -> FlowErrors {
    let pair = render_pair(&Texture::standard(seed), W, H, truth, noise, seed * 3 + 1);
    let mut lk = LucasKanade::new(LkParams::default());
    let f = flow_of(&mut lk, &pair.a, &pair.b, reference);
    let e = flow_errors(&f, W, H, 15.0, |x, y| truth.flow(x, y));
    eprintln!("{truth:?} seed {seed} noise {noise} reference {reference}: {e:?}");
    e
}

fn assert_good(e: &FlowErrors, median: f64, failures: f64) {
    assert!(e.points > 1000, "{e:?}");
    assert!(
        e.median_epe <= median,
        "median EPE {} > {median}: {e:?}",
        e.median_epe
    );
    assert!(
        e.failure_fraction() <= failures,
        "failures {} > {failures}: {e:?}",
        e.failure_fraction()
    );
}

// ───── accuracy ─────
#[test]
fn subpixel_translation() {
    for (seed, t) in [(1, (0.37, -0.21)), (2, (-0.8, 0.55))] {
        for reference in [false, true] {
            let e = evaluate(Homography::translation(t.0, t.1), seed, 0.0, reference);
            assert_good(&e, 0.03, 0.01);
        }
    }
}

#[test]
fn multi_pixel_translation() {
    for (seed, t) in [(3, (4.6, -3.2)), (4, (-9.3, 6.1)), (5, (14.0, 0.0))] {
        for reference in [false, true] {
            let e = evaluate(Homography::translation(t.0, t.1), seed, 0.0, reference);
            assert_good(&e, 0.05, 0.02);
        }
    }
}

#[test]
fn looming_toward_a_wall_with_rotation() {
    let cx = (W as f64 - 1.0) / 2.0;
    let cy = (H as f64 - 1.0) / 2.0;
    // 5 cm toward a wall at 1.5 m (3.4 % expansion, ~5 px at the corners), yaw 0.4°, pitch −0.3°.
    let h = Homography::looming(
        fx(),
        cx,
        cy,
        1.5,
        0.05,
        0.4f64.to_radians(),
        -0.3f64.to_radians(),
    );
    for reference in [false, true] {
        let e = evaluate(h, 6, 0.0, reference);
        assert_good(&e, 0.05, 0.02);
    }
    // With sensor noise (σ = 2 grey levels) the median stays well below 0.15 px.
    let e = evaluate(h, 7, 2.0, false);
    assert_good(&e, 0.12, 0.03);
}

#[test]
fn slanted_plane_with_sideways_motion() {
    let cx = (W as f64 - 1.0) / 2.0;
    let cy = (H as f64 - 1.0) / 2.0;
    let n = [0.3f64.sin(), 0.0, 0.3f64.cos()]; // wall turned 17° about the vertical
    let h = Homography::plane_motion(
        fx(),
        fx(),
        cx,
        cy,
        n,
        1.2,
        [0.01, 0.0, 0.04],
        0.0,
        0.2f64.to_radians(),
    );
    let e = evaluate(h, 8, 1.0, false);
    assert_good(&e, 0.08, 0.03);
}

#[test]
fn fast_solver_agrees_with_reference() {
    let cx = (W as f64 - 1.0) / 2.0;
    let cy = (H as f64 - 1.0) / 2.0;
    let h = Homography::looming(
        fx(),
        cx,
        cy,
        2.0,
        0.06,
        -0.3f64.to_radians(),
        0.2f64.to_radians(),
    );
    let pair = render_pair(&Texture::standard(9), W, H, h, 1.0, 99);
    let mut lk = LucasKanade::new(LkParams::default());
    let fast = flow_of(&mut lk, &pair.a, &pair.b, false);
    let slow = flow_of(&mut lk, &pair.a, &pair.b, true);
    assert_eq!(
        (fast.cols, fast.rows, fast.x0, fast.y0),
        (slow.cols, slow.rows, slow.x0, slow.y0)
    );
    // Interior points (window inside both frames): there both must track, and agree.
    let interior: Vec<usize> = (0..fast.len())
        .filter(|&k| {
            let (x, y) = fast.position(k % fast.cols, k / fast.cols);
            let (u, v) = h.flow(x, y);
            let m = 15.0;
            [x, x + u]
                .iter()
                .all(|&a| a >= m && a <= W as f32 - 1.0 - m)
                && [y, y + v]
                    .iter()
                    .all(|&b| b >= m && b <= H as f32 - 1.0 - m)
        })
        .collect();
    let mut d: Vec<f32> = interior
        .iter()
        .filter(|&&k| fast.valid[k] && slow.valid[k])
        .map(|&k| ((fast.u[k] - slow.u[k]).powi(2) + (fast.v[k] - slow.v[k]).powi(2)).sqrt())
        .collect();
    let both = d.len();
    d.sort_by(f32::total_cmp);
    let (med, p95) = (d[d.len() / 2], d[d.len() * 95 / 100]);
    eprintln!(
        "fast vs reference: {both} of {} interior both valid; median {med}, p95 {p95}",
        interior.len()
    );
    assert!(both as f64 >= 0.99 * interior.len() as f64);
    assert!(med < 0.02, "median difference {med}");
    assert!(p95 < 0.05, "p95 difference {p95}");
}

// ───── borders and validity ─────
#[test]
fn points_at_the_border_still_track() {
    let t = (0.6, -0.4);
    let pair = render_pair(
        &Texture::standard(10),
        W,
        H,
        Homography::translation(t.0, t.1),
        0.0,
        5,
    );
    let mut lk = LucasKanade::new(LkParams::default());
    let f = flow_of(&mut lk, &pair.a, &pair.b, false);
    // Grid points within 10 px of an edge whose true end point stays inside the image.
    let (mut n, mut ok) = (0, 0);
    for j in 0..f.rows {
        for i in 0..f.cols {
            let (x, y) = f.position(i, j);
            let near = x < 10.0 || y < 10.0 || x > W as f32 - 11.0 || y > H as f32 - 11.0;
            let inside = x + t.0 as f32 >= 0.0
                && y + t.1 as f32 >= 0.0
                && x + (t.0 as f32) <= (W - 1) as f32
                && y + (t.1 as f32) <= (H - 1) as f32;
            if near && inside {
                n += 1;
                let k = f.index(i, j);
                if f.valid[k]
                    && ((f.u[k] - t.0 as f32).powi(2) + (f.v[k] - t.1 as f32).powi(2)).sqrt() < 0.25
                {
                    ok += 1;
                }
            }
        }
    }
    eprintln!("border points: {ok} of {n} within 0.25 px");
    assert!(n > 200);
    assert!(ok as f64 >= 0.8 * n as f64, "{ok} of {n}");
}

#[test]
fn textureless_image_gives_invalid_vectors() {
    let flat = GreyImage::from_vec(W, H, vec![100.0; W * H]).unwrap();
    for reference in [false, true] {
        let mut lk = LucasKanade::new(LkParams::default());
        let f = flow_of(&mut lk, &flat, &flat, reference);
        assert!(!f.is_empty());
        assert_eq!(f.valid_count(), 0);
        assert!(
            lk.grid_status()
                .iter()
                .all(|&s| s == FlowStatus::LowEigenvalue)
        );
    }
    // Left half textured, right half flat: only the right half (beyond the window) is invalid.
    let t = (0.5, 0.25);
    let mut pair = render_pair(
        &Texture::standard(11),
        W,
        H,
        Homography::translation(t.0, t.1),
        0.0,
        3,
    );
    for img in [&mut pair.a, &mut pair.b] {
        for y in 0..H {
            for x in W / 2..W {
                img.data[y * W + x] = 90.0;
            }
        }
    }
    let mut lk = LucasKanade::new(LkParams::default());
    let f = flow_of(&mut lk, &pair.a, &pair.b, false);
    for j in 0..f.rows {
        for i in 0..f.cols {
            let (x, _) = f.position(i, j);
            let k = f.index(i, j);
            if x > (W / 2 + 8) as f32 {
                assert!(
                    !f.valid[k],
                    "flat point ({i},{j}) valid: {} {}",
                    f.u[k], f.v[k]
                );
            }
            // Windows wholly in the textured half (the flat half's edge does not move).
            if f.valid[k] && x < (W / 2 - 9) as f32 {
                assert!(
                    (f.u[k] - t.0 as f32).abs() < 0.3 && (f.v[k] - t.1 as f32).abs() < 0.3,
                    "{} {}",
                    f.u[k],
                    f.v[k]
                );
            }
        }
    }
    let left_valid = (0..f.len())
        .filter(|&k| f.valid[k] && (k % f.cols) < f.cols / 2 - 3)
        .count();
    assert!(left_valid > f.len() / 3, "{left_valid}");
}

#[test]
fn unrelated_frames_are_mostly_rejected() {
    let a = render_pair(&Texture::standard(12), W, H, Homography::identity(), 0.0, 1).a;
    let b = render_pair(&Texture::standard(13), W, H, Homography::identity(), 0.0, 1).a;
    let mut lk = LucasKanade::new(LkParams::default());
    let f = flow_of(&mut lk, &a, &b, false);
    let valid = f.valid_count() as f64 / f.len() as f64;
    eprintln!("unrelated frames: {valid:.3} valid");
    assert!(valid < 0.5, "{valid}");
    assert!(
        f.u.iter()
            .zip(&f.valid)
            .all(|(u, &ok)| !ok || u.is_finite())
    );
}

#[test]
fn pair_handling() {
    let a = GreyImage::new(64, 48);
    let b = GreyImage::new(32, 24);
    let mut lk = LucasKanade::new(LkParams::default());
    let mut f = FlowField::default();
    assert!(!lk.has_pair());
    lk.grid_flow(&mut f);
    assert!(f.is_empty());
    lk.push(&a);
    assert!(!lk.has_pair());
    lk.push(&a);
    assert!(lk.has_pair());
    lk.push(&b); // size change: starts a new pair
    assert!(!lk.has_pair());
    lk.push(&b);
    assert!(lk.has_pair());
    lk.reset();
    assert!(!lk.has_pair());
    lk.push(&GreyImage::default());
    lk.push(&GreyImage::default());
    assert!(!lk.has_pair());
    // Tiny images work (fewer pyramid levels) and never panic.
    for (w, h) in [(1, 1), (2, 3), (7, 5), (16, 9)] {
        let img =
            GreyImage::from_vec(w, h, (0..w * h).map(|k| (k * 37 % 255) as f32).collect()).unwrap();
        lk.push(&img);
        lk.push(&img);
        lk.grid_flow(&mut f);
        assert_eq!(f.len(), lk.grid_status().len());
        lk.region_flow(0.0, 0.0, w as f32, h as f32, 1.0, &mut f);
        lk.reference_grid_flow(&mut f);
    }
}

#[test]
fn region_flow_dense_patch() {
    let cx = (W as f64 - 1.0) / 2.0;
    let cy = (H as f64 - 1.0) / 2.0;
    let h = Homography::looming(fx(), cx, cy, 1.5, 0.05, 0.2f64.to_radians(), 0.0);
    let pair = render_pair(&Texture::standard(14), W, H, h, 1.0, 21);
    let mut lk = LucasKanade::new(LkParams::default());
    lk.push(&pair.a);
    lk.push(&pair.b);
    let mut f = FlowField::default();
    // Without a prior grid_flow the region computes one itself.
    lk.region_flow(100.3, 60.0, 140.0, 99.5, 1.0, &mut f);
    assert_eq!(
        (f.x0, f.y0, f.step, f.cols, f.rows),
        (101.0, 60.0, 1.0, 40, 40)
    );
    assert_eq!(lk.region_status().len(), f.len());
    let e = flow_errors(&f, W, H, 15.0, |x, y| h.flow(x, y));
    eprintln!("region: {e:?}");
    assert_eq!(e.points, 1600);
    assert_good_small(&e);
    lk.region_flow(200.0, 150.0, 240.0, 190.0, 2.0, &mut f);
    assert_eq!((f.cols, f.rows), (21, 21));
    let e = flow_errors(&f, W, H, 15.0, |x, y| h.flow(x, y));
    assert_good_small(&e);
    // Empty and non-finite rectangles give empty fields.
    lk.region_flow(50.0, 50.0, 40.0, 60.0, 1.0, &mut f);
    assert!(f.is_empty());
    lk.region_flow(f32::NAN, 50.0, 40.0, 60.0, 1.0, &mut f);
    assert!(f.is_empty());
}

fn assert_good_small(e: &FlowErrors) {
    assert!(e.median_epe < 0.08 && e.failure_fraction() < 0.02, "{e:?}");
}

// ───── no allocation per frame ─────
#[test]
fn steady_state_does_not_allocate() {
    let cx = (W as f64 - 1.0) / 2.0;
    let cy = (H as f64 - 1.0) / 2.0;
    let h = Homography::looming(fx(), cx, cy, 1.5, 0.05, 0.2f64.to_radians(), 0.0);
    let frames: Vec<GreyImage> = (0..3)
        .map(|k| render_pair(&Texture::standard(15), W, H, h, 1.0, k).b)
        .chain([render_pair(&Texture::standard(15), W, H, h, 1.0, 9).a])
        .collect();
    let mut lk = LucasKanade::new(LkParams::default());
    let mut f = FlowField::default();
    let mut r = FlowField::default();
    let mut cycle = |lk: &mut LucasKanade, k: usize| {
        lk.push(&frames[k % frames.len()]);
        lk.grid_flow(&mut f);
        lk.region_flow(100.0, 60.0, 140.0, 100.0, 1.0, &mut r);
        lk.region_flow(180.0, 60.0, 220.0, 100.0, 2.0, &mut r);
    };
    for k in 0..4 {
        cycle(&mut lk, k);
    }
    let before = allocations();
    for k in 4..12 {
        cycle(&mut lk, k);
    }
    let after = allocations();
    assert_eq!(
        after - before,
        0,
        "{} allocations in 8 steady-state frames",
        after - before
    );
    assert!(f.valid_count() > f.len() / 2);
}

// ───── the simulator's renderer (sim::render): a textured wall, camera poses, exact flow ─────
#[test]
fn looming_rendered_by_the_simulator() {
    use flow_docking::camera::Intrinsics;
    use flow_docking::sim::{CameraPose, ProceduralSpec, Renderer, Scene, Texture as SimTexture};
    use std::sync::Arc;

    let k = Intrinsics::from_hfov(W as u32, H as u32, 60f64.to_radians());
    for (seed, spec) in [
        (1u64, ProceduralSpec::mottled(1)),
        (2, ProceduralSpec::bricks(2)),
    ] {
        let mut scene = Scene::new(200.0);
        scene.add_wall(
            2.0,
            0.0,
            8.0,
            [0.0, 3.0],
            Arc::new(SimTexture::procedural(&spec)),
        );
        let mut r = Renderer::new(scene.clone(), k).unwrap();
        // 4 cm toward a wall 2 m ahead, turning 0.3° left and pitching 0.2°.
        let p0 = CameraPose::new(0.0, 0.0, 1.2, 0.0, 0.0, 0.0);
        let p1 = CameraPose::new(
            0.04,
            0.0,
            1.2,
            0.3f64.to_radians(),
            0.2f64.to_radians(),
            0.0,
        );
        let (mut a, mut b) = (GreyImage::default(), GreyImage::default());
        r.render_clean(&p0, &mut a);
        r.render_clean(&p1, &mut b);
        let truth = |x: f32, y: f32| -> (f32, f32) {
            let d = p0.pixel_ray(&k, x as f64, y as f64);
            let Some(hit) = scene.cast(&p0.position, &d) else {
                return (f32::NAN, f32::NAN);
            };
            let q = p0.position + d * hit.lambda;
            match p1.project(&k, &q) {
                Some((u, v)) => ((u - x as f64) as f32, (v - y as f64) as f32),
                None => (f32::NAN, f32::NAN),
            }
        };
        let mut lk = LucasKanade::new(LkParams::default());
        let f = flow_of(&mut lk, &a, &b, false);
        let e = flow_errors(&f, W, H, 15.0, truth);
        eprintln!("sim::render seed {seed}: {e:?}");
        assert!(e.points > 1000, "{e:?}");
        assert!(e.median_epe < 0.12, "{e:?}");
        assert!(e.failure_fraction() < 0.05, "{e:?}");
    }
}
