//! End-to-end tests of the simulated camera: geometry, anti-aliasing, determinism, effects,
//! scenarios and their ground truth files.

use std::sync::Arc;

use flow_docking::app::render::{self, RenderArgs};
use flow_docking::camera::Intrinsics;
use flow_docking::sim::scenario::{self, GT_HEADER, NAMES, ScenarioOptions};
use flow_docking::sim::{
    CameraPose, Effects, ProceduralKind, ProceduralSpec, Renderer, Scene, Texture,
};
use flow_docking::vision::GreyImage;

fn k320() -> Intrinsics {
    Intrinsics {
        width: 320,
        height: 240,
        fx: 280.0,
        fy: 280.0,
        cx: 159.5,
        cy: 119.5,
        distortion: flow_docking::camera::Distortion::None,
    }
}

fn wall(spec: ProceduralSpec, x: f64) -> Scene {
    let mut s = Scene::new(30.0);
    s.add_wall(
        x,
        0.0,
        200.0,
        [-100.0, 100.0],
        Arc::new(Texture::procedural(&spec)),
    );
    s
}

fn mean_sd(v: &[f32]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// Mean |I1(x) − I0(c + (x − c)/s)| over the central region (a zoom by s about the principal
/// point c).
fn zoom_error(i0: &GreyImage, i1: &GreyImage, k: &Intrinsics, s: f64) -> f64 {
    let mut e = 0.0;
    let mut n = 0;
    for y in 40..200 {
        for x in 60..260 {
            let xs = k.cx + (x as f64 - k.cx) / s;
            let ys = k.cy + (y as f64 - k.cy) / s;
            e += (i1.get(x, y) - i0.sample(xs as f32, ys as f32)).abs() as f64;
            n += 1;
        }
    }
    e / n as f64
}

#[test]
fn fronto_parallel_wall_scales_by_distance_ratio_about_the_principal_point() {
    // Texels (16 mm) coarser than a pixel's footprint (≤ 11 mm) at both distances: both
    // renders are band-limited magnifications, so resampling is exact up to interpolation.
    let scene = wall(
        ProceduralSpec::new(ProceduralKind::Mottled, 4.0, 256, 11),
        3.0,
    );
    let k = k320();
    let mut r = Renderer::new(scene, k).unwrap();
    let (z0, dz) = (3.0, 0.3);
    let mut i0 = GreyImage::default();
    let mut i1 = GreyImage::default();
    r.render_clean(&CameraPose::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), &mut i0);
    r.render_clean(&CameraPose::new(dz, 0.0, 0.0, 0.0, 0.0, 0.0), &mut i1);
    let s = z0 / (z0 - dz);
    let e_true = zoom_error(&i0, &i1, &k, s);
    let e_none = zoom_error(&i0, &i1, &k, 1.0);
    let e_off = zoom_error(&i0, &i1, &k, 1.0 + (s - 1.0) * 0.8);
    let e_over = zoom_error(&i0, &i1, &k, 1.0 + (s - 1.0) * 1.2);
    let (_, sd) = mean_sd(&i1.data);
    assert!(sd > 15.0, "textured: sd {sd}");
    eprintln!("zoom errors: true {e_true:.3}, 0.8× {e_off:.3}, 1.2× {e_over:.3}, none {e_none:.3}");
    // The residual is interpolation (two bilinear grids), far below any scale error.
    assert!(
        e_true < 4.5,
        "zoom by Z/(Z−ΔZ) = {s:.4}: mean error {e_true:.3}"
    );
    assert!(
        e_true < 0.25 * e_off && e_true < 0.25 * e_over && e_true < 0.1 * e_none,
        "true {e_true:.3}, 0.8× {e_off:.3}, 1.2× {e_over:.3}, none {e_none:.3}"
    );
    // The zoom centre is the principal point: the same zoom about a point 8 px off is worse.
    let k_off = Intrinsics {
        cx: k.cx + 8.0,
        ..k
    };
    assert!(e_true < 0.5 * zoom_error(&i0, &i1, &k_off, s));
}

#[test]
fn floor_is_visible_below_the_horizon_when_pitched() {
    let k = k320();
    let mut s = Scene::new(17.0);
    s.add_floor(
        Arc::new(Texture::procedural(&ProceduralSpec::gravel(3))),
        1.0,
    );
    let mut r = Renderer::new(s.clone(), k).unwrap();
    let pitch = 0.15f64; // looking down
    let pose = CameraPose::new(0.0, 0.0, 0.4, 0.0, pitch, 0.0);
    let mut img = GreyImage::default();
    r.render_clean(&pose, &mut img);
    // The horizon (horizontal directions) projects to y = cy − fy·tan(pitch).
    let horizon = k.cy - k.fy * pitch.tan();
    assert!(horizon > 60.0 && horizon < 90.0);
    for y in 0..(horizon - 2.0) as usize {
        assert!(
            img.row(y).iter().all(|&v| v == 17.0),
            "row {y} above the horizon is sky"
        );
    }
    let below: Vec<f32> = (((horizon + 30.0) as usize)..240)
        .flat_map(|y| img.row(y).to_vec())
        .collect();
    let (m, sd) = mean_sd(&below);
    assert!(below.iter().all(|&v| v != 17.0));
    assert!(
        sd > 10.0 && (m - 17.0).abs() > 30.0,
        "floor textured: mean {m} sd {sd}"
    );
    // Ground truth agrees: the bottom-centre pixel's ray hits the floor at the expected range.
    let d = s.depth_at(&pose, &k, k.cx, 239.0).unwrap();
    let down = pitch + ((239.0 - k.cy) / k.fy).atan(); // angle below horizontal
    let range = 0.4 / down.sin();
    let depth = range * ((239.0 - k.cy) / k.fy).atan().cos();
    assert!((d - depth).abs() < 1e-6 * depth.max(1.0), "{d} vs {depth}");
}

#[test]
fn far_fine_texture_renders_close_to_its_mean_without_moire() {
    // 5 mm checker squares at 60 m: a pixel covers ~21 cm, i.e. ~40 squares.
    let spec = ProceduralSpec::new(ProceduralKind::Checker { square: 0.005 }, 0.64, 2048, 0);
    let tex = Texture::procedural(&spec);
    let mean = tex.mean() as f64;
    assert!((mean - 125.0).abs() < 1.0);
    let mut r = Renderer::new(wall(spec.clone(), 60.0), k320()).unwrap();
    let mut img = GreyImage::default();
    // Slightly rotated and slanted view: the classic moiré configuration.
    r.render_clean(&CameraPose::new(0.0, 0.0, 0.0, 0.2, 0.05, 0.3), &mut img);
    let (m, sd) = mean_sd(&img.data);
    assert!((m - mean).abs() < 2.0, "mean {m} vs texture mean {mean}");
    assert!(sd < 2.0, "moiré: sd {sd}");
    // Same at a moderate distance with the fine noise texture: smooth, not salt and pepper.
    let fine = Texture::procedural(&ProceduralSpec::fine_noise(4));
    let mut r = Renderer::new(wall(ProceduralSpec::fine_noise(4), 120.0), k320()).unwrap();
    r.render_clean(&CameraPose::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), &mut img);
    let (m, sd) = mean_sd(&img.data);
    assert!(sd < 6.0, "fine noise far away: sd {sd}");
    assert!(
        (m - fine.mean() as f64).abs() < 3.0,
        "{m} vs {}",
        fine.mean()
    );
}

#[test]
fn same_seed_same_pixels_and_effects_statistics() {
    let k = k320();
    // A constant grey texture: everything left after rendering is the effects.
    let flat = Arc::new(
        Texture::from_texels("flat", 4, 4, vec![100.0; 16], [1.0, 1.0], [1.0; 3]).unwrap(),
    );
    let mut s = Scene::new(100.0);
    s.add_wall(3.0, 0.0, 100.0, [-50.0, 50.0], flat);
    let fx = Effects {
        noise_sigma: 5.0,
        gain_sigma: 0.05,
        offset_sigma: 2.0,
        jitter_position_sigma: 0.01,
        jitter_angle_sigma: 0.002,
        seed: 42,
    };
    let pose = CameraPose::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut a = Renderer::new(s.clone(), k).unwrap().with_effects(fx);
    let mut b = Renderer::new(s.clone(), k).unwrap().with_effects(fx);
    let mut c = Renderer::new(s.clone(), k)
        .unwrap()
        .with_effects(Effects { seed: 43, ..fx });
    let (mut ia, mut ib, mut ic) = (
        GreyImage::default(),
        GreyImage::default(),
        GreyImage::default(),
    );
    let mut gains = Vec::new();
    let mut offsets = Vec::new();
    let mut yaws = Vec::new();
    for f in 0..200 {
        let info = a.render(&pose, &mut ia);
        b.render(&pose, &mut ib);
        c.render(&pose, &mut ic);
        assert_eq!(ia.data, ib.data, "frame {f}: same seed → identical pixels");
        assert_ne!(ia.data, ic.data, "frame {f}: other seed differs");
        assert_eq!(info.frame_index, f);
        // Per-frame statistics: mean = g·100 + b, residual sd = σ_noise.
        let (m, sd) = mean_sd(&ia.data);
        assert!(
            (m - (info.gain as f64 * 100.0 + info.offset as f64)).abs() < 0.1,
            "frame {f}"
        );
        assert!((sd - 5.0).abs() < 0.15, "frame {f}: noise sd {sd}");
        gains.push(info.gain);
        offsets.push(info.offset);
        yaws.push(info.pose.yaw as f32);
    }
    let (gm, gs) = mean_sd(&gains);
    let (om, os) = mean_sd(&offsets);
    let (ym, ys) = mean_sd(&yaws);
    assert!(
        (gm - 1.0).abs() < 0.015 && (gs - 0.05).abs() < 0.012,
        "gain {gm} ± {gs}"
    );
    assert!(
        om.abs() < 0.5 && (os - 2.0).abs() < 0.5,
        "offset {om} ± {os}"
    );
    assert!(
        ym.abs() < 0.0006 && (ys - 0.002).abs() < 0.0005,
        "yaw jitter {ym} ± {ys}"
    );
    // Frames depend only on (seed, index): rendering frame 7 alone reproduces it.
    let mut d = Renderer::new(s, k).unwrap().with_effects(fx);
    let mut seq = GreyImage::default();
    for _ in 0..8 {
        d.render(&pose, &mut seq);
    }
    d.set_frame_index(7);
    let mut alone = GreyImage::default();
    d.render(&pose, &mut alone);
    assert_eq!(seq.data, alone.data);
}

#[test]
fn rendered_motion_matches_ground_truth_displacement() {
    // Block matching between two rendered frames finds the analytic displacement of
    // `Scene::displacement` (wall and floor points, rotation jitter included).
    let sc = scenario::build("looming_bricks", &ScenarioOptions::default()).unwrap();
    let k = sc.intrinsics;
    let mut r = Renderer::new(sc.scene.clone(), k).unwrap();
    let (p0, p1) = (sc.poses[20], sc.poses[21]);
    let (mut i0, mut i1) = (GreyImage::default(), GreyImage::default());
    r.render_clean(&p0, &mut i0);
    r.render_clean(&p1, &mut i1);
    let ssd = |x: f64, y: f64, sx: f64, sy: f64| {
        let mut e = 0.0;
        for oy in -7..=7 {
            for ox in -7..=7 {
                let a = i0.get((x as i64 + ox) as usize, (y as i64 + oy) as usize);
                let b = i1.sample((x + ox as f64 + sx) as f32, (y + oy as f64 + sy) as f32);
                e += ((a - b) as f64).powi(2);
            }
        }
        e
    };
    let mut worst = 0.0f64;
    for &(x, y) in &[
        (40.0, 40.0),
        (280.0, 50.0),
        (160.0, 110.0),
        (60.0, 150.0),
        (250.0, 140.0),
        (100.0, 215.0),
        (230.0, 220.0),
    ] {
        let (dx, dy) = sc.scene.displacement(&p0, &p1, &k, x, y).unwrap();
        // Integer search ±12 px, then 0.05 px refinement around the best.
        let mut best = (f64::MAX, 0.0, 0.0);
        for sy in -12..=12 {
            for sx in -12..=12 {
                let e = ssd(x, y, sx as f64, sy as f64);
                if e < best.0 {
                    best = (e, sx as f64, sy as f64);
                }
            }
        }
        let (cx, cy) = (best.1, best.2);
        for j in -20..=20 {
            for i in -20..=20 {
                let (sx, sy) = (cx + i as f64 * 0.05, cy + j as f64 * 0.05);
                let e = ssd(x, y, sx, sy);
                if e < best.0 {
                    best = (e, sx, sy);
                }
            }
        }
        let err = (best.1 - dx).hypot(best.2 - dy);
        eprintln!(
            "({x},{y}): truth ({dx:.2},{dy:.2}) matched ({:.2},{:.2})",
            best.1, best.2
        );
        assert!(
            dx.hypot(dy) > 0.3 || (x - 160.0).abs() < 30.0,
            "points off the FOE move"
        );
        // Floor patches deform strongly (perspective), so a pure shift matches less exactly.
        let hit = sc
            .scene
            .cast(&p0.position, &p0.pixel_ray(&k, x, y))
            .unwrap();
        let tol = if sc.scene.surfaces[hit.surface].label == "floor" {
            0.5
        } else {
            0.2
        };
        assert!(
            err < tol,
            "({x},{y}): block-matching error {err:.3} px > {tol}"
        );
        worst = flow_docking::stats::max_or_nan([worst, err]);
    }
    eprintln!("worst block-matching error {worst:.3} px");
}

#[test]
fn scenarios_have_paper_motion_frames_and_stamps() {
    let small = |name: &str| {
        scenario::build(
            name,
            &ScenarioOptions {
                size: Some((64, 48)),
                ..Default::default()
            },
        )
        .unwrap()
    };
    for (name, step, start) in [
        ("looming_wall", 0.03, 3.0),
        ("looming_bush", 0.13, 9.0),
        ("looming_bricks", 0.205, 9.0),
    ] {
        let sc = small(name);
        assert!(sc.frames() >= 30, "{name}");
        let gt = sc.ground_truth();
        assert_eq!(gt.len(), sc.frames());
        for (i, row) in gt.iter().enumerate() {
            assert!((row.stamp_s - (sc.start_stamp + i as f64 / sc.fps)).abs() < 1e-9);
            // Distance along a slightly jittered optical axis to a fronto-parallel wall:
            // (start − i·step) / (cos yaw cos pitch).
            let want = (start - i as f64 * step) / (row.yaw_rad.cos() * row.pitch_rad.cos());
            assert!(
                (row.distance_m - want).abs() < 1e-6 * want,
                "{name} frame {i}: {} vs {want}",
                row.distance_m
            );
            assert!(
                (row.speed_mps - step * sc.fps).abs() < 0.01 * step * sc.fps,
                "{name} speed {}",
                row.speed_mps
            );
        }
        // The true FOE exists (the zero of the flow lies on a surface) for most frames; rotation
        // can push it off the surface (into the sky), as eq. 22–23 describe.
        let with_foe = gt
            .iter()
            .filter(|r| r.foe_x.is_some() && r.foe_y.is_some())
            .count();
        assert!(
            with_foe * 10 >= gt.len() * 8,
            "{name}: FOE in {with_foe}/{} frames",
            gt.len()
        );
        let last = gt.last().unwrap();
        assert!(
            last.distance_m > 0.2 && last.distance_m < 1.0,
            "{name} ends close: {}",
            last.distance_m
        );
        // Jitter is small but present (rotations of a few mrad per frame).
        let max_dyaw = sc.poses.windows(2).map(|w| (w[1].yaw - w[0].yaw).abs());
        let max_dyaw = flow_docking::stats::max_or_nan(max_dyaw);
        assert!(
            max_dyaw > 1e-4 && max_dyaw < 0.03,
            "{name} jitter {max_dyaw}"
        );
        let has_roll = sc.poses.iter().any(|p| p.roll != 0.0);
        assert_eq!(has_roll, name != "looming_wall", "{name} roll");
    }
    let f5 = small("fig5");
    assert!((f5.intrinsics.fx - 188.0 * 64.0 / 320.0).abs() < 1e-9);
    let at320 = scenario::build(
        "fig5",
        &ScenarioOptions {
            frames: Some(3),
            ..Default::default()
        },
    )
    .unwrap();
    assert!((at320.intrinsics.fx - 188.0).abs() < 1e-9);
    let dt = 1.0 / f5.fps;
    for w in f5.poses.windows(2) {
        let wy = (w[1].yaw - w[0].yaw) / dt;
        assert!(wy.abs() <= 0.1 + 1e-9, "|ω_y| ≤ 0.1 rad/s: {wy}");
        assert!(w[1].yaw.abs() <= 0.05 + 1e-9);
    }
    // With rotation the true FOE moves off the principal point as eq. 22 predicts (sign).
    let gt = f5.ground_truth();
    let mut checked = 0;
    for i in 1..gt.len() {
        let wy = (f5.poses[i].yaw - f5.poses[i - 1].yaw) / dt;
        // Image x grows to the right = −yaw direction; a left turn (ω_z world > 0, i.e. camera
        // ω_y < 0 in the optical frame) moves the FOE left.
        let fx = gt[i]
            .foe_x
            .expect("fig5 keeps T/Z ≥ 2|ω_y|: a FOE exists every frame")
            - f5.intrinsics.cx;
        assert!(fx.abs() < f5.intrinsics.cx, "FOE inside the image (eq. 23)");
        if wy.abs() > 0.03 {
            assert!(fx * wy < 0.0, "frame {i}: yaw rate {wy}, FOE offset {fx}");
            checked += 1;
        }
    }
    assert!(checked > 20);
    for name in ["floor_wall", "pallet"] {
        let sc = small(name);
        let gt = sc.ground_truth();
        assert!(
            gt.iter().all(|r| r.tau_s > 0.0 && r.distance_m.is_finite()),
            "{name}"
        );
    }
    assert_eq!(NAMES.len(), 10);
}

#[test]
fn render_command_writes_frames_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let args = RenderArgs {
        scenario: "looming_wall".into(),
        out: dir.path().to_path_buf(),
        frames: Some(6),
        size: Some((80, 60)),
        seed: 5,
        fps: Some(20.0),
        encoding: Default::default(),
        ..Default::default()
    };
    let s = render::run(&args).unwrap();
    assert_eq!((s.frames, s.width, s.height), (6, 80, 60));
    for i in 0..6 {
        let img = image::open(dir.path().join(format!("frame_{i:05}.png"))).unwrap();
        assert_eq!((img.width(), img.height()), (80, 60));
        assert_eq!(img.color(), image::ColorType::L8);
    }
    assert!(!dir.path().join("frame_00006.png").exists());
    let text = std::fs::read_to_string(dir.path().join("gt.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), GT_HEADER);
    let rows: Vec<Vec<f64>> = lines
        .map(|l| {
            l.split(',')
                .map(|f| f.parse::<f64>().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    assert_eq!(rows.len(), 6);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[0] as usize, i);
        assert!((r[1] - (1000.0 + i as f64 / 20.0)).abs() < 1e-6, "stamp");
        // Analytic τ of a 3 cm/frame approach at 20 fps from 3 m (0.6 m/s), jitter ≤ 1e-3.
        let tau = (3.0 - 0.03 * i as f64) / 0.6;
        assert!(
            (r[4] - tau).abs() < 2e-3 * tau,
            "frame {i}: τ {} vs {tau}",
            r[4]
        );
        assert!((r[4] - r[2] / r[3]).abs() < 1e-4 * r[4]);
        // The FOE lies in (or near) the image: jitter rotations shift it by ω·f·Z/T (eq. 22).
        assert!(
            (r[8] - 39.5).abs() < 80.0 && (r[9] - 29.5).abs() < 60.0,
            "FOE {} {}",
            r[8],
            r[9]
        );
    }
    // Same seed again → byte-identical frames.
    let dir2 = tempfile::tempdir().unwrap();
    render::run(&RenderArgs {
        out: dir2.path().to_path_buf(),
        ..args.clone()
    })
    .unwrap();
    for i in 0..6 {
        let f = format!("frame_{i:05}.png");
        assert_eq!(
            std::fs::read(dir.path().join(&f)).unwrap(),
            std::fs::read(dir2.path().join(&f)).unwrap()
        );
    }
    assert!(
        render::run(&RenderArgs {
            scenario: "nope".into(),
            ..args
        })
        .is_err()
    );
}

/// Timing (not a pass/fail target): `cargo test --release --test render -- --ignored --nocapture`.
#[test]
#[ignore]
fn render_timing() {
    for (w, h) in [(320u32, 240u32), (640, 480)] {
        for name in ["looming_wall", "looming_bricks", "floor_wall", "pallet"] {
            let sc = scenario::build(
                name,
                &ScenarioOptions {
                    size: Some((w, h)),
                    ..Default::default()
                },
            )
            .unwrap();
            for ss in [1u32, 2] {
                let mut r = Renderer::new(sc.scene.clone(), sc.intrinsics)
                    .unwrap()
                    .with_supersample(ss)
                    .unwrap()
                    .with_effects(sc.effects);
                let mut img = GreyImage::default();
                let mut t = Vec::new();
                for p in sc.poses.iter().step_by(3) {
                    let t0 = std::time::Instant::now();
                    r.render(p, &mut img);
                    t.push(t0.elapsed().as_secs_f64() * 1e3);
                }
                t.sort_by(f64::total_cmp);
                println!(
                    "{name:15} {w}x{h} ss={ss}: median {:.2} ms (min {:.2}, max {:.2})",
                    t[t.len() / 2],
                    t[0],
                    t[t.len() - 1]
                );
            }
        }
    }
}

#[test]
fn render_subcommand_writes_a_rosbag2_with_images_and_camera_info() {
    use flow_docking::bag::{Bag, frames};
    for (enc, channels) in [("mono8", 1usize), ("bgr8", 3)] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_flow_docking"))
            .args([
                "render",
                "floor_wall",
                "--frames",
                "4",
                "--size",
                "64x48",
                "--fps",
                "8",
                "--seed",
                "3",
                "--encoding",
                enc,
            ])
            .arg("--out")
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        let bag = Bag::open(out.join("bag")).unwrap();
        let sel = frames::select_topics(&bag, None, None, None).unwrap();
        assert_eq!(sel.image, "/camera/image_raw");
        assert_eq!(sel.camera_info.as_deref(), Some("/camera/camera_info"));
        let got: Vec<_> = frames::FrameReader::new(&bag, sel).unwrap().collect();
        assert_eq!(got.len(), 4, "{enc}");
        let sc = scenario::build(
            "floor_wall",
            &ScenarioOptions {
                frames: Some(4),
                size: Some((64, 48)),
                seed: 3,
                fps: Some(8.0),
                ..Default::default()
            },
        )
        .unwrap();
        for (i, f) in got.iter().enumerate() {
            assert!(
                (f.stamp - (1000.0 + i as f64 / 8.0)).abs() < 1e-6,
                "stamp {}",
                f.stamp
            );
            assert_eq!(f.image.encoding, enc);
            assert_eq!(
                (f.image.width, f.image.height, f.image.step as usize),
                (64, 48, 64 * channels)
            );
            assert_eq!(f.image.data.len(), 64 * 48 * channels);
            let k = f.intrinsics.unwrap();
            assert_eq!(k, sc.intrinsics);
            // The PNG is the grey (luma) of the bag frame.
            let png = image::open(out.join(format!("frame_{i:05}.png")))
                .unwrap()
                .to_luma8();
            let luma: Vec<f32> = if channels == 1 {
                f.image.data.iter().map(|&v| v as f32).collect()
            } else {
                f.image
                    .data
                    .chunks_exact(3)
                    .map(|p| 0.114 * p[0] as f32 + 0.587 * p[1] as f32 + 0.299 * p[2] as f32)
                    .collect()
            };
            let err = png
                .as_raw()
                .iter()
                .zip(&luma)
                .map(|(&a, &b)| (a as f32 - b).abs() as f64);
            let err = flow_docking::stats::max_or_nan(err);
            assert!(err <= 1.0, "{enc} frame {i}: PNG vs bag luma {err}");
        }
    }
}
