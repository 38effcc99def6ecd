//! The debug image (`~/debug_image`, `plot::overlay`) on real frames: the floor_wall scenario
//! rendered in colour (rgb8) at 320×240, 640×480 and 1280×720, fed frame by frame to the
//! `Pipeline` the node runs (started, so that the state is `approaching`; open loop, odometry
//! from the ground truth), and the last frame's real output drawn on it, as the node draws it.
//!
//! Asserts, at every size: the overlay changes more than 1 % and less than 15 % of the pixels
//! at 640×480 and 1280×720, 20 % at 320×240 (the full-grid drawing it replaced covered most of
//! the image); arrows come
//! from a subsample of the grid (about one per 30 px cell at 640×480, never more than a
//! twentieth of the grid) in the valid colour; the FOE cross sits at the estimate's FOE; the
//! heading circle at the translational FOE; a dark text box top left with white text saying τ,
//! state and reason. With the heading moved off the image (left, right, above, below) an arrow
//! of its colour sits at that border; NaN and infinite FOE/heading draw no marker and do not
//! panic. Prints the overlay fraction and the render time per frame (median of 20).
//!
//! `FLOW_DOCKING_DEBUG_IMAGE_DIR=DIR` also writes the images as PNG (`benches/debug_image.sh`
//! regenerates the README's `benches/debug_image/debug_640x480.png` this way).

use std::time::Instant;

use flow_docking::estimator::Estimate;
use flow_docking::msgs;
use flow_docking::params::Params;
use flow_docking::pipeline::{Frame, FrameImage, Output, Pipeline};
use flow_docking::plot::overlay::{self, Canvas, Marker, Overlay, colour};
use flow_docking::ros::debug_image;
use flow_docking::sim::scenario::{self, ScenarioOptions};
use flow_docking::vision::flow::FlowField;

/// Overlay fraction bounds (changed pixels / all pixels): below 15 % from 640×480 up, below
/// 20 % at 320×240, where the text, at its smallest legible size (9 px), takes ~9 % alone.
fn max_fraction(w: u32, h: u32) -> f64 {
    if w.min(h) >= 480 { 0.15 } else { 0.20 }
}
const MIN_FRACTION: f64 = 0.01;

struct Sample {
    w: u32,
    h: u32,
    rgb: Vec<u8>,
    out: Output,
    flow: FlowField,
}

/// Frame `frames - 1` of floor_wall at `w`×`h` with the pipeline's output for it.
fn sample(w: u32, h: u32, frames: usize) -> Sample {
    let sc = scenario::build(
        "floor_wall",
        &ScenarioOptions {
            size: Some((w, h)),
            frames: Some(frames.max(2)),
            ..Default::default()
        },
    )
    .unwrap();
    let k = sc.intrinsics;
    let mut r = sc.renderer().unwrap();
    let mut p = Pipeline::new(Params::default()).unwrap();
    let gt = sc.ground_truth();
    let mut rgb = Vec::new();
    let mut out = None;
    for (i, pose) in sc.poses.iter().enumerate().take(frames) {
        r.set_frame_index(i as u64);
        r.render_rgb8(pose, &mut rgb);
        if i == 0 {
            p.start(sc.stamp(0));
        }
        out = Some(p.on_frame(&Frame {
            stamp: sc.stamp(i),
            image: raw(w, h, &rgb),
            intrinsics: Some(k),
            // Odometry from the ground truth: open loop, the stand-off estimate is still right.
            measured_speed: Some(gt[i].speed_mps),
        }));
    }
    Sample {
        w,
        h,
        flow: p.estimator().grid_flow().clone(),
        out: out.unwrap(),
        rgb,
    }
}

fn raw(w: u32, h: u32, rgb: &[u8]) -> FrameImage<'_> {
    FrameImage::Raw {
        width: w,
        height: h,
        encoding: "rgb8",
        is_bigendian: false,
        step: w * 3,
        data: rgb,
    }
}

/// The plain frame, and the frame with the overlay of `est` (the sample's own by default).
fn draw(s: &Sample, est: Option<&Estimate>) -> (Canvas, Canvas, overlay::Drawn) {
    let plain = Canvas::from_frame(&raw(s.w, s.h, &s.rgb)).unwrap();
    let mut c = Canvas::from_frame(&raw(s.w, s.h, &s.rgb)).unwrap();
    let d = overlay::draw(
        &mut c,
        &Overlay {
            estimate: est.or(s.out.estimate.as_ref()),
            flow: Some(&s.flow),
            command: Some(&s.out.command),
            warning: s.out.warning.as_deref(),
        },
    );
    (plain, c, d)
}

/// Pixels of colour `c` within `r` px of (x, y).
fn count_near(img: &Canvas, x: f64, y: f64, r: i64, c: [u8; 3]) -> usize {
    let (x, y) = (x.round() as i64, y.round() as i64);
    (-r..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
        .filter(|(dx, dy)| img.get(x + dx, y + dy) == Some(c))
        .count()
}

fn count_colour(img: &Canvas, c: [u8; 3]) -> usize {
    img.data.chunks_exact(3).filter(|p| *p == c).count()
}

fn luma_mean(img: &Canvas, b: (i64, i64, i64, i64)) -> f64 {
    let mut s = 0.0;
    let mut n = 0.0;
    for y in b.1..=b.3 {
        for x in b.0..=b.2 {
            if let Some(p) = img.get(x, y) {
                s += (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0;
                n += 1.0;
            }
        }
    }
    s / n
}

fn save(name: &str, c: &Canvas) {
    if let Ok(dir) = std::env::var("FLOW_DOCKING_DEBUG_IMAGE_DIR") {
        std::fs::create_dir_all(&dir).unwrap();
        let path = std::path::Path::new(&dir).join(name);
        image::RgbImage::from_raw(c.width, c.height, c.data.clone())
            .unwrap()
            .save(&path)
            .unwrap();
        println!("wrote {}", path.display());
    }
}

fn check_size(w: u32, h: u32, frames: usize) {
    let s = sample(w, h, frames);
    let e = s
        .out
        .estimate
        .as_ref()
        .expect("the last frame gave an estimate");
    assert!(
        e.is_valid(),
        "{w}x{h}: estimate not valid: {:?}",
        e.validity()
    );
    let (plain, img, d) = draw(&s, None);
    let n = (w * h) as f64;
    save(&format!("debug_{w}x{h}.png"), &img);
    let frac = img.changed_pixels(&plain).unwrap() as f64 / n;
    let grid = s.flow.len();
    println!(
        "{w}x{h}: overlay covers {:.1} % of the image; {} arrows + {} rejected marks of {grid} grid vectors, ×{}; text {:?}",
        100.0 * frac,
        d.arrows,
        d.rejected,
        d.arrow_scale,
        d.text_lines
    );
    let max = max_fraction(w, h);
    assert!(
        frac > MIN_FRACTION && frac < max,
        "{w}x{h}: overlay fraction {frac:.3} outside ({MIN_FRACTION}, {max})"
    );
    // A subsample of the grid: about one arrow per cell, far fewer than the grid.
    let cell = overlay::arrow_cell(w, h);
    let cells = (w as f64 / cell) * (h as f64 / cell);
    let marks = (d.arrows + d.rejected) as f64;
    assert!(
        marks > 0.5 * cells && marks < 1.6 * cells && marks <= grid as f64 / 20.0,
        "{w}x{h}: {marks} marks for {cells:.0} cells and {grid} grid vectors"
    );
    assert!(d.arrows as f64 > 0.5 * marks, "{w}x{h}: {d:?}");
    assert!(
        count_colour(&img, colour::FLOW) > 2 * d.arrows,
        "{w}x{h}: too few arrow pixels"
    );
    assert!(d.arrow_scale >= 1.0 && d.arrow_scale <= 50.0);
    // The FOE cross at the estimate's FOE.
    assert!(e.foe.valid, "{w}x{h}: FOE {:?}", e.foe);
    assert_eq!(
        d.foe,
        Some(Marker::Inside {
            x: e.foe.x,
            y: e.foe.y
        })
    );
    let arm = (w.min(h) as f64 / 24.0).clamp(3.0, 40.0);
    let foe_px = count_near(&img, e.foe.x, e.foe.y, arm as i64, colour::FOE);
    assert!(
        foe_px as f64 >= 3.0 * arm,
        "{w}x{h}: {foe_px} FOE pixels around ({:.0}, {:.0})",
        e.foe.x,
        e.foe.y
    );
    assert_eq!(
        img.get(e.foe.x.round() as i64, e.foe.y.round() as i64),
        Some(colour::FOE)
    );
    // The heading circle at the translational FOE (in the image on this approach).
    assert!(
        e.field.heading_in_image(w as usize, h as usize),
        "{:?}",
        e.field
    );
    let hp = count_near(
        &img,
        e.field.heading_x,
        e.field.heading_y,
        arm as i64,
        colour::HEADING,
    );
    assert!(hp as f64 >= 2.0 * arm, "{w}x{h}: {hp} heading pixels");
    // The text box: dark, top left, with white text; τ, state and reason in it.
    let b = d.text_box.expect("text box");
    assert!(b.0 < w as i64 / 20 && b.1 < h as i64 / 20, "{b:?}");
    assert!(
        b.2 - b.0 > w as i64 / 6 && b.3 - b.1 > h as i64 / 10,
        "{b:?}"
    );
    assert!(
        luma_mean(&img, b) < 0.6 * luma_mean(&plain, b),
        "{w}x{h}: text box not dark"
    );
    let white = (b.1..=b.3)
        .flat_map(|y| (b.0..=b.2).map(move |x| (x, y)))
        .filter(|&(x, y)| img.get(x, y).is_some_and(|p| p.iter().all(|v| *v >= 200)))
        .count();
    let area = ((b.2 - b.0 + 1) * (b.3 - b.1 + 1)) as usize;
    assert!(white * 100 > area, "{w}x{h}: {white} text pixels in {area}");
    let text = d.text_lines.join("\n");
    let c = &s.out.command;
    assert!(
        text.contains("τ ")
            && text.contains(c.tau_source.as_str())
            && text.contains(&format!("{} · {}", c.state.as_str(), c.reason.as_str())),
        "{text}"
    );
    assert_eq!(c.state.as_str(), "approaching");

    // The heading off the image: an arrow of its colour at that border.
    for (hx, hy, side) in [
        (-40.0 * w as f64, 0.5 * h as f64, 0),
        (3.0 * w as f64, 0.4 * h as f64, 1),
        (0.5 * w as f64, -1e9, 2),
        (0.3 * w as f64, 2.0 * h as f64, 3),
    ] {
        let mut off = e.clone();
        off.field.heading_x = hx;
        off.field.heading_y = hy;
        let (_, img, d) = draw(&s, Some(&off));
        let Some(Marker::Border { tip_x, tip_y }) = d.heading else {
            panic!("{w}x{h}: no border arrow for ({hx}, {hy}): {:?}", d.heading)
        };
        let edge = [tip_x, w as f64 - 1.0 - tip_x, tip_y, h as f64 - 1.0 - tip_y][side];
        assert!(
            edge <= 8.0,
            "{w}x{h}: tip ({tip_x}, {tip_y}) not at side {side}"
        );
        assert!(
            count_near(&img, tip_x, tip_y, 6, colour::HEADING) >= 6,
            "{w}x{h}: no heading arrow at ({tip_x}, {tip_y})"
        );
        assert!(d.text_lines.iter().any(|l| l.contains("heading off image")));
        if side == 0 {
            save(&format!("debug_{w}x{h}_heading_left.png"), &img);
        }
    }
    // NaN and infinite markers: nothing drawn for them, no panic.
    for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut bad = e.clone();
        bad.foe.x = v;
        bad.field.heading_y = v;
        let (plain, img, d) = draw(&s, Some(&bad));
        assert_eq!((d.foe, d.heading), (None, None));
        assert!(img.changed_pixels(&plain).unwrap() as f64 / n < max);
    }
}

#[test]
fn debug_image_at_640x480() {
    check_size(640, 480, 150);
    // Render time per frame, as the node pays it (decode to rgb8 + overlay + message).
    let s = sample(640, 480, 6);
    let header = msgs::Header::default();
    let o = Overlay {
        estimate: s.out.estimate.as_ref(),
        flow: Some(&s.flow),
        command: Some(&s.out.command),
        warning: s.out.warning.as_deref(),
    };
    let mut t: Vec<f64> = (0..20)
        .map(|_| {
            let t0 = Instant::now();
            let m = debug_image::render(&header, &raw(640, 480, &s.rgb), &o).unwrap();
            assert_eq!(m.data.len(), 640 * 480 * 3);
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    println!("640x480: render {:.2} ms per frame (median of 20)", t[10]);
}

#[test]
fn debug_image_at_320x240_and_1280x720() {
    check_size(320, 240, 60);
    check_size(1280, 720, 30);
}

/// The overlay on a tiny frame with a real estimate from a bigger one: clipped, no panic.
#[test]
fn tiny_frames_do_not_panic() {
    let s = sample(320, 240, 4);
    for (w, h) in [(1u32, 1u32), (3, 2), (2, 3), (16, 9)] {
        let rgb = vec![77u8; (w * h * 3) as usize];
        let m = debug_image::render(
            &msgs::Header::default(),
            &raw(w, h, &rgb),
            &Overlay {
                estimate: s.out.estimate.as_ref(),
                flow: Some(&s.flow),
                command: Some(&s.out.command),
                warning: Some("a warning"),
            },
        )
        .unwrap();
        assert_eq!(
            (m.width, m.height, m.data.len()),
            (w, h, (w * h * 3) as usize)
        );
    }
}
