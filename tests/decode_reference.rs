//! The new image encodings (issue 15) against reference conversions generated once with
//! OpenCV by `tests/fixtures/make_decode_refs.py` into `tests/fixtures/decode_refs/` (see its
//! header for the inputs, the OpenCV codes and how to regenerate; OpenCV is not needed here).
//!
//! Every fixture (`bayer_{rggb,bggr,gbrg,grbg}{8,16}`, `rgb16`, `bgr16`, `rgba16`, `bgra16`,
//! `nv12`, `nv21`; 37×23 and 64×48, padded rows, 16-bit forms in both byte orders) is decoded
//! by `flow_docking::vision::decode::decode` and compared, after checking the size and that no
//! value is NaN or infinite, by max and mean absolute error (folded with
//! `stats::max_or_nan`, so a NaN fails every bound). All values on the decoder's 0..255 scale;
//! OpenCV's 16-bit results are divided by 257, as the decoder scales 16-bit samples.
//!
//! * `rgb16` … `bgra16` against `cv2.cvtColor(…, COLOR_RGB2GRAY / BGR2GRAY / RGBA2GRAY /
//!   BGRA2GRAY)` on the same 16-bit pixels, every pixel: max ≤ [`OPENCV16_MAX`], mean ≤
//!   [`OPENCV16_MEAN`]. OpenCV applies the same BT.601 weights as 14-bit fixed-point
//!   integers (4899, 9617, 1868 / 2¹⁴) and rounds to u16; see the constants for the bound.
//! * `nv12`, `nv21` against `COLOR_YUV2GRAY_NV12 / NV21`: both are the Y plane, so equal
//!   exactly (max 0).
//! * Bayer, two references, because OpenCV's Bayer→grey is not the decoder's definition:
//!   1. **exact** — the decoder's documented grey (`bayer_into`: the mean of the BT.601 luma
//!      of the four 2×2 windows containing the pixel, window index clamped at the borders)
//!      computed by the generator in float64 from that definition, every pixel, borders
//!      included: max ≤ [`EXACT_MAX`], mean ≤ [`EXACT_MEAN`] (f32 rounding only). This is
//!      the tight check: any weight, pattern, byte order or border error fails it.
//!   2. **OpenCV** `COLOR_Bayer…2GRAY` (code per ROS pattern in the generator's header: ROS
//!      `bayer_rggb8` is `COLOR_BayerRGGB2GRAY` = `COLOR_BayerBG2GRAY`) — bilinear
//!      demosaicing followed by OpenCV's rgb→grey, on the interior only (its first and last
//!      row and column repeat their inner neighbours; ours reflects the mosaic, so the frame
//!      is compared with the exact reference alone). Written out, the decoder's kernel at a
//!      red or blue site *is* bilinear demosaicing + BT.601, and at a green site differs
//!      only by also averaging the four diagonal greens into G:
//!      `ours − bilinear = 0.587/2 · (mean of the 4 diagonal greens − centre green)`.
//!      So (a) on the smooth rectangle (the scene is exactly affine there, where both
//!      kernels reproduce it) the raw difference must be OpenCV's rounding only, and (b) at
//!      every interior pixel the difference minus that green term must be OpenCV's rounding
//!      only: max ≤ [`OPENCV8_MAX`] / [`OPENCV16_MAX`], mean ≤ [`OPENCV8_MEAN`] /
//!      [`OPENCV16_MEAN`] for both. The raw interior difference on edges and texture (where
//!      the green term is large) is printed, not bounded.
//!
//!   Why both: the exact reference is written from our own documentation, so it cannot tell
//!   a documented kernel that is itself wrong (say, a pattern table mirrored in the doc and
//!   the code alike); OpenCV is an independent implementation that anchors each ROS pattern
//!   name and the weights, but defines a different kernel, so against it alone only the
//!   loose raw bound (or the green-term relation) would be available, and not at the borders.
//!
//! Run with `--nocapture` to see the table of errors. `every_kernel_gives_the_same_bits`
//! decodes each fixture on every decoder tier the CPU has (`vision::simd::KERNELS`; for these
//! encodings the `avx2`/`avx512` tiers run the row converter compiled with AVX2 enabled, Bayer
//! the portable code on every tier) and requires the portable result's bits, and prints the
//! tiers the CPU lacks as skipped; `the_bounds_catch_wrong_channels_patterns_and_byte_order`
//! checks that the fixtures can tell a swapped R/B, a wrong Bayer phase or the wrong byte
//! order apart from the right decoding.

use std::path::{Path, PathBuf};

use flow_docking::stats::max_or_nan;
use flow_docking::vision::GreyImage;
use flow_docking::vision::decode::{decode, decode_into_for};
use flow_docking::vision::simd::{KERNELS, Kernel};
use serde::Deserialize;

/// Exact-definition reference: f32 arithmetic of values ≤ 255 (ulp 1.5·10⁻⁵) over a few
/// dozen operations, and the reference stored as f32 — 10⁻³ is far below any real fault (a
/// weight off by 0.001 moves a grey by up to 0.25; a wrong colour under a tap by ~tens).
const EXACT_MAX: f64 = 1e-3;
const EXACT_MEAN: f64 = 1e-4;
/// OpenCV 8-bit: its result rounded to the nearest integer (≤ 0.5), and its fixed-point
/// weights 4899, 9617, 1868 / 2¹⁴ deviate from 0.299, 0.587, 0.114 by +1.1·10⁻⁵, −2.5·10⁻⁵,
/// +1.4·10⁻⁵, which moves a grey of channels ≤ 255 by at most 255 · 2.5·10⁻⁵ = 0.0064.
const OPENCV8_MAX: f64 = 0.5 + 0.0064 + 1e-3;
/// Rounding to the nearest integer of values spread over the fractions: mean |error| ≈ 0.25
/// (uniform), plus the weights' 0.0064; 0.3 leaves room for a few hundred pixels' spread.
const OPENCV8_MEAN: f64 = 0.3;
/// OpenCV 16-bit: rounding to u16 is 0.5/257 = 0.0019 on the 0..255 scale, plus the same
/// fixed-point weights' 0.0064.
const OPENCV16_MAX: f64 = 0.5 / 257.0 + 0.0064 + 1e-3;
const OPENCV16_MEAN: f64 = 0.25 / 257.0 + 0.0064 + 5e-4;

#[derive(Deserialize)]
struct Index {
    opencv: String,
    cases: Vec<Case>,
}

#[derive(Deserialize, Clone)]
struct Case {
    encoding: String,
    width: u32,
    height: u32,
    step: u32,
    is_bigendian: bool,
    input: String,
    opencv: Ref,
    exact: Option<Ref>,
    /// `[x0, y0, x1, y1)` where the scene is exactly affine over every 3×3 neighbourhood.
    smooth: Option<[usize; 4]>,
}

#[derive(Deserialize, Clone)]
struct Ref {
    file: String,
    #[serde(rename = "type")]
    ty: String,
    code: Option<String>,
}

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/decode_refs")
}

fn index() -> Index {
    let p = dir().join("index.json");
    let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&s).expect("index.json")
}

fn read(name: &str) -> Vec<u8> {
    let p = dir().join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// A reference image on the decoder's 0..255 scale (u16 ÷ 257).
fn reference(r: &Ref, n: usize) -> Vec<f64> {
    let b = read(&r.file);
    let v: Vec<f64> = match r.ty.as_str() {
        "u8" => b.iter().map(|&v| v as f64).collect(),
        "u16" => b
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]) as f64 / 257.0)
            .collect(),
        "f32" => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect(),
        t => panic!("{}: unknown type {t}", r.file),
    };
    assert_eq!(v.len(), n, "{}: {} values, want {n}", r.file, v.len());
    v
}

/// Max and mean absolute error over a set of pixels; NaN if any term is NaN.
#[derive(Clone, Copy, Debug)]
struct Stats {
    max: f64,
    mean: f64,
}

impl Stats {
    fn of(d: impl Iterator<Item = f64> + Clone) -> Stats {
        let n = d.clone().count();
        assert!(n > 0, "no pixels compared");
        Stats {
            max: max_or_nan(d.clone().map(f64::abs)),
            mean: d.map(f64::abs).sum::<f64>() / n as f64,
        }
    }

    /// `Ok` when both are within the bounds (false for NaN).
    fn within(self, max: f64, mean: f64, what: &str) -> Result<(), String> {
        if self.max <= max && self.mean <= mean {
            Ok(())
        } else {
            Err(format!(
                "{what}: max {:.5} (bound {max:.5}), mean {:.5} (bound {mean:.5})",
                self.max, self.mean
            ))
        }
    }
}

impl std::fmt::Display for Stats {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let v = |x: f64| {
            if x == 0.0 || x >= 1e-3 {
                format!("{x:.4}")
            } else {
                format!("{x:.0e}")
            }
        };
        write!(f, "{}/{}", v(self.max), v(self.mean))
    }
}

/// The errors of one decoded fixture.
struct Report {
    /// Against OpenCV: every pixel (colour, NV), or Bayer's smooth rectangle (raw).
    opencv: Stats,
    /// Bayer: against the exact definition, every pixel.
    exact: Option<Stats>,
    /// Bayer: against OpenCV at every interior pixel, the green term removed.
    interior: Option<Stats>,
    /// Bayer: against OpenCV at every interior pixel, raw (printed only).
    interior_raw: Option<Stats>,
}

fn is_16bit(c: &Case) -> bool {
    c.encoding.ends_with("16")
}

/// Bayer sample (x, y) of the fixture input on the 0..255 scale.
fn sample(c: &Case, data: &[u8], x: usize, y: usize) -> f64 {
    let o = y * c.step as usize;
    if is_16bit(c) {
        let b = [data[o + 2 * x], data[o + 2 * x + 1]];
        let v = if c.is_bigendian {
            u16::from_be_bytes(b)
        } else {
            u16::from_le_bytes(b)
        };
        v as f64 / 257.0
    } else {
        data[o + x] as f64
    }
}

/// Whether (x, y) is a green site of the fixture's Bayer pattern (from its name).
fn green(c: &Case, x: usize, y: usize) -> bool {
    let pat = &c.encoding["bayer_".len().."bayer_".len() + 4];
    match pat {
        "rggb" | "bggr" => !(x + y).is_multiple_of(2),
        "gbrg" | "grbg" => (x + y).is_multiple_of(2),
        p => panic!("unknown pattern {p}"),
    }
}

/// Checks a decoded image of the fixture `c` against its references and the bounds in the
/// module docs; the report either way it could be computed.
fn check(c: &Case, img: &GreyImage) -> Result<Report, String> {
    let (w, h) = (c.width as usize, c.height as usize);
    if (img.width, img.height) != (w, h) || img.data.len() != w * h {
        return Err(format!("size {}x{}, want {w}x{h}", img.width, img.height));
    }
    if let Some(k) = img.data.iter().position(|v| !v.is_finite()) {
        return Err(format!("pixel {k} is {}", img.data[k]));
    }
    let ours: Vec<f64> = img.data.iter().map(|&v| v as f64).collect();
    let cv = reference(&c.opencv, w * h);
    let (cv_max, cv_mean) = if is_16bit(c) {
        (OPENCV16_MAX, OPENCV16_MEAN)
    } else {
        (OPENCV8_MAX, OPENCV8_MEAN)
    };
    let diff = |k: usize| ours[k] - cv[k];
    if !c.encoding.starts_with("bayer_") {
        let e = Stats::of((0..w * h).map(diff));
        if c.encoding.starts_with("nv") {
            e.within(0.0, 0.0, "vs OpenCV (Y plane, exact)")?;
        } else {
            e.within(cv_max, cv_mean, "vs OpenCV")?;
        }
        return Ok(Report {
            opencv: e,
            exact: None,
            interior: None,
            interior_raw: None,
        });
    }
    let exact = reference(
        c.exact.as_ref().expect("Bayer fixture without exact"),
        w * h,
    );
    let e_exact = Stats::of((0..w * h).map(|k| ours[k] - exact[k]));
    let [x0, y0, x1, y1] = c.smooth.expect("Bayer fixture without smooth rectangle");
    assert!(x0 >= 1 && y0 >= 1 && x1 < w && y1 < h && x0 < x1 && y0 < y1);
    let smooth = Stats::of(
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| y * w + x))
            .map(diff),
    );
    let data = read(&c.input);
    let s = |x: usize, y: usize| sample(c, &data, x, y);
    let interior = || (1..h - 1).flat_map(move |y| (1..w - 1).map(move |x| (x, y)));
    let green_term = |x: usize, y: usize| {
        if green(c, x, y) {
            let diag =
                (s(x - 1, y - 1) + s(x + 1, y - 1) + s(x - 1, y + 1) + s(x + 1, y + 1)) / 4.0;
            0.587 / 2.0 * (diag - s(x, y))
        } else {
            0.0
        }
    };
    let e_int = Stats::of(interior().map(|(x, y)| diff(y * w + x) - green_term(x, y)));
    let e_raw = Stats::of(interior().map(|(x, y)| diff(y * w + x)));
    let report = Report {
        opencv: smooth,
        exact: Some(e_exact),
        interior: Some(e_int),
        interior_raw: Some(e_raw),
    };
    e_exact.within(EXACT_MAX, EXACT_MEAN, "vs the exact definition")?;
    smooth.within(cv_max, cv_mean, "vs OpenCV on the smooth rectangle")?;
    e_int.within(cv_max, cv_mean, "vs OpenCV inside, green term removed")?;
    Ok(report)
}

fn label(c: &Case) -> String {
    let order = if !is_16bit(c) {
        "  "
    } else if c.is_bigendian {
        "BE"
    } else {
        "LE"
    };
    format!(
        "{:<13} {:>2}x{:<2} {order} step {:>3}",
        c.encoding, c.width, c.height, c.step
    )
}

#[test]
fn every_fixture_matches_opencv_and_the_exact_definition() {
    let idx = index();
    let mut failures = Vec::new();
    let mut seen = std::collections::BTreeSet::new();
    // One table, printed at once (not interleaved with the other tests' output).
    let mut table = vec![format!(
        "reference: OpenCV {} (errors max/mean on the 0..255 scale)",
        idx.opencv
    )];
    table.push(format!(
        "{:<36} {:>15} {:>15} {:>15} {:>15}  OpenCV code",
        "fixture", "opencv*", "exact", "inside-green", "inside raw"
    ));
    for c in &idx.cases {
        seen.insert(c.encoding.clone());
        let img = decode(
            c.width,
            c.height,
            &c.encoding,
            c.is_bigendian,
            c.step,
            &read(&c.input),
        );
        let r = match img {
            Ok(img) => check(c, &img),
            Err(e) => Err(format!("decode: {e}")),
        };
        let opt = |e: Option<Stats>| e.map_or("-".to_string(), |e| e.to_string());
        match &r {
            Ok(r) => table.push(format!(
                "{:<36} {:>15} {:>15} {:>15} {:>15}  {}",
                label(c),
                r.opencv.to_string(),
                opt(r.exact),
                opt(r.interior),
                opt(r.interior_raw),
                c.opencv.code.as_deref().unwrap_or("")
            )),
            Err(e) => {
                table.push(format!("{:<36} FAILED: {e}", label(c)));
                failures.push(format!("{}: {e}", label(c)));
            }
        }
    }
    table.push("opencv*: every pixel, except Bayer: the smooth rectangle".into());
    println!("{}", table.join("\n"));
    // Every new encoding has fixtures, 16-bit ones in both byte orders.
    for enc in [
        "bayer_rggb8",
        "bayer_bggr8",
        "bayer_gbrg8",
        "bayer_grbg8",
        "bayer_rggb16",
        "bayer_bggr16",
        "bayer_gbrg16",
        "bayer_grbg16",
        "rgb16",
        "bgr16",
        "rgba16",
        "bgra16",
        "nv12",
        "nv21",
    ] {
        assert!(seen.contains(enc), "no fixture for {enc}");
        if enc.ends_with("16") {
            for big in [false, true] {
                assert!(
                    idx.cases
                        .iter()
                        .any(|c| c.encoding == enc && c.is_bigendian == big),
                    "no {enc} fixture with is_bigendian = {big}"
                );
            }
        }
    }
    assert!(
        idx.cases
            .iter()
            .all(|c| c.step as u64 > c.width as u64 * bytes_per_pixel(&c.encoding)),
        "every fixture has padded rows"
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

fn bytes_per_pixel(enc: &str) -> u64 {
    match enc {
        "rgb16" | "bgr16" => 6,
        "rgba16" | "bgra16" => 8,
        "nv12" | "nv21" => 1,
        e if e.ends_with("16") => 2,
        _ => 1,
    }
}

#[test]
fn every_kernel_gives_the_same_bits() {
    let idx = index();
    for k in KERNELS {
        if !k.available() {
            println!("SKIPPED: decoder kernel {} (this CPU lacks it)", k.name());
        }
    }
    let mut tested = Vec::new();
    for c in &idx.cases {
        let data = read(&c.input);
        let run = |k: Kernel| {
            let mut out = GreyImage::default();
            decode_into_for(
                k,
                c.width,
                c.height,
                &c.encoding,
                c.is_bigendian,
                c.step,
                &data,
                &mut out,
            )
            .unwrap_or_else(|e| panic!("{} on {k:?}: {e}", label(c)));
            out
        };
        let portable = run(Kernel::Portable);
        for k in KERNELS.into_iter().filter(|k| k.available()) {
            let got = run(k);
            let same = got.width == portable.width
                && got.height == portable.height
                && got
                    .data
                    .iter()
                    .zip(&portable.data)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(
                same,
                "{}: kernel {} differs from portable",
                label(c),
                k.name()
            );
            if !tested.contains(&k.name()) {
                tested.push(k.name());
            }
        }
        // The process-wide tier (what the node runs) too.
        assert_eq!(run(Kernel::Auto), portable, "{}: auto", label(c));
    }
    println!(
        "decoder kernels compared bit for bit on {} fixtures: {}",
        idx.cases.len(),
        tested.join(", ")
    );
}

/// The fixtures have enough colour contrast that each wrong decoding fails the bounds.
#[test]
fn the_bounds_catch_wrong_channels_patterns_and_byte_order() {
    let idx = index();
    let swap = |enc: &str| -> Option<&'static str> {
        Some(match enc {
            "rgb16" => "bgr16",
            "bgr16" => "rgb16",
            "rgba16" => "bgra16",
            "bgra16" => "rgba16",
            "bayer_rggb8" => "bayer_bggr8",
            "bayer_bggr8" => "bayer_rggb8",
            "bayer_gbrg8" => "bayer_grbg8",
            "bayer_grbg8" => "bayer_gbrg8",
            "bayer_rggb16" => "bayer_grbg16",
            "bayer_bggr16" => "bayer_gbrg16",
            "bayer_gbrg16" => "bayer_rggb16",
            "bayer_grbg16" => "bayer_bggr16",
            _ => return None,
        })
    };
    let mut n = 0;
    for c in &idx.cases {
        let data = read(&c.input);
        let mut wrong = Vec::new();
        if let Some(e) = swap(&c.encoding) {
            wrong.push((e.to_string(), c.is_bigendian));
        }
        if is_16bit(c) {
            wrong.push((c.encoding.clone(), !c.is_bigendian));
        }
        for (enc, big) in wrong {
            let img = decode(c.width, c.height, &enc, big, c.step, &data).unwrap();
            let r = check(c, &img);
            assert!(
                r.is_err(),
                "{} decoded as {enc} big={big} passes the bounds",
                label(c)
            );
            n += 1;
        }
    }
    assert!(n >= 40, "only {n} wrong decodings tried");
    println!("{n} wrong decodings (swapped channels / Bayer phase / byte order) all rejected");
}
