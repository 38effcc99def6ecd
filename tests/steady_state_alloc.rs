//! "No per-frame heap allocation in steady state" (issue #2), checked with a counting global
//! allocator: a rendered approach to a textured wall over a visible floor is fed through the
//! same [`Pipeline`] the node, the bag replay and the simulator use, once as grey images and
//! once as raw `rgb8` / `mono16` payloads (the decoder's path), and after a few warm-up frames
//! (buffers reach their size) not one allocation may happen on the frame path.

use std::sync::Arc;

use flow_docking::camera::Intrinsics;
use flow_docking::params::Params;
use flow_docking::pipeline::{Frame, FrameImage, Pipeline};
use flow_docking::sim::{CameraPose, ProceduralSpec, Renderer, Scene, Texture};
use flow_docking::vision::GreyImage;

mod alloc_count;
use alloc_count::count;

#[global_allocator]
static ALLOCATOR: alloc_count::Counting = alloc_count::Counting;

fn k(w: u32, h: u32) -> Intrinsics {
    Intrinsics {
        width: w,
        height: h,
        fx: 0.875 * w as f64,
        fy: 0.875 * w as f64,
        cx: 0.5 * (w as f64 - 1.0),
        cy: 0.5 * (h as f64 - 1.0),
        distortion: flow_docking::camera::Distortion::None,
    }
}

/// An approach at 0.3 m/s from 1.6 m with a little yaw wobble, camera 0.3 m above a gravel
/// floor (visible in the lower part of the image), 30 fps.
fn approach(w: u32, h: u32, frames: usize) -> Vec<GreyImage> {
    let mut s = Scene::new(40.0);
    s.add_wall(
        2.0,
        0.0,
        6.0,
        [0.0, 3.0],
        Arc::new(Texture::procedural(&ProceduralSpec::bricks(5))),
    );
    s.add_floor(
        Arc::new(Texture::procedural(&ProceduralSpec::gravel(6))),
        0.8,
    );
    let mut r = Renderer::new(s, k(w, h)).unwrap();
    (0..frames)
        .map(|i| {
            let t = i as f64 / 30.0;
            let pose = CameraPose::new(0.4 + 0.3 * t, 0.0, 0.3, 0.01 * (7.0 * t).sin(), 0.0, 0.0);
            let mut g = GreyImage::default();
            r.render_clean(&pose, &mut g);
            g
        })
        .collect()
}

/// Allocations counted on the frame path after `warm` frames, and the frames that produced a
/// valid estimate (so the test cannot pass on a pipeline that rejects everything early).
fn steady_state(frames: &[Frame], warm: usize) -> (u64, usize) {
    let mut p = Pipeline::new(Params::default()).unwrap();
    p.start(frames[0].stamp - 0.1);
    let mut valid = 0;
    let mut allocs = 0;
    for (i, f) in frames.iter().enumerate() {
        let before = count();
        let out = p.on_frame(f);
        let after = count();
        if i >= warm {
            allocs += after - before;
            assert!(
                after == before,
                "frame {i}: {} allocation(s); warning {:?}",
                after - before,
                out.warning
            );
        }
        if out.estimate.is_some_and(|e| e.tau_foe.is_finite()) {
            valid += 1;
        }
    }
    (allocs, valid)
}

fn grey_frames(imgs: &[GreyImage], kk: Intrinsics) -> Vec<Frame<'_>> {
    imgs.iter()
        .enumerate()
        .map(|(i, g)| Frame {
            stamp: 100.0 + i as f64 / 30.0,
            image: FrameImage::Grey(g),
            intrinsics: Some(kk),
            measured_speed: Some(0.3),
        })
        .collect()
}

#[test]
fn grey_frames_allocate_nothing_in_steady_state() {
    // 320×240 long enough to fill the stand-off observer's window (45 frames by default).
    for (w, h, n) in [(320u32, 240u32, 60), (640, 480, 12)] {
        let imgs = approach(w, h, n);
        let frames = grey_frames(&imgs, k(w, h));
        let (allocs, valid) = steady_state(&frames, 4);
        assert_eq!(allocs, 0);
        assert!(valid >= n - 4, "{w}x{h}: only {valid} valid estimates");
    }
}

#[test]
fn raw_payloads_allocate_nothing_in_steady_state() {
    let (w, h) = (320u32, 240u32);
    let imgs = approach(w, h, 12);
    let rgb: Vec<Vec<u8>> = imgs
        .iter()
        .map(|g| {
            g.data
                .iter()
                .flat_map(|&v| {
                    let b = v.round().clamp(0.0, 255.0) as u8;
                    [b, b, b]
                })
                .collect()
        })
        .collect();
    // Big-endian mono16 with 8 bytes of row padding.
    let step16 = 2 * w + 8;
    let mono16: Vec<Vec<u8>> = imgs
        .iter()
        .map(|g| {
            let mut d = vec![0u8; (step16 * h) as usize];
            for y in 0..h as usize {
                for x in 0..w as usize {
                    let v = (g.data[y * w as usize + x].clamp(0.0, 255.0) * 257.0) as u16;
                    let o = y * step16 as usize + 2 * x;
                    d[o..o + 2].copy_from_slice(&v.to_be_bytes());
                }
            }
            d
        })
        .collect();
    for (encoding, big, step, data) in [
        ("rgb8", false, 3 * w, &rgb),
        ("mono16", true, step16, &mono16),
    ] {
        let frames: Vec<Frame> = data
            .iter()
            .enumerate()
            .map(|(i, d)| Frame {
                stamp: 50.0 + i as f64 / 30.0,
                image: FrameImage::Raw {
                    width: w,
                    height: h,
                    encoding,
                    is_bigendian: big,
                    step,
                    data: d,
                },
                intrinsics: Some(k(w, h)),
                measured_speed: Some(0.3),
            })
            .collect();
        let (allocs, valid) = steady_state(&frames, 4);
        assert_eq!(allocs, 0, "{encoding}");
        assert!(valid >= 8, "{encoding}: only {valid} valid estimates");
    }
}

/// The counter itself works (a test that could not fail would prove nothing).
#[test]
fn the_counter_sees_an_allocation() {
    let before = count();
    let v: Vec<u64> = std::hint::black_box(vec![1, 2, 3]);
    assert!(count() > before);
    drop(v);
}
