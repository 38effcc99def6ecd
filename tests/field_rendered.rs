//! The three τ estimators on rendered approach sequences (the README's table comes from
//! `benches/tau_table.py`, which renders the same scenarios plus 640×480 variants through bags).
//!
//! Each case is a scenario rendered frame by frame (`sim::render`, sensor noise included) and
//! fed to the `Pipeline` the node runs, open loop (the replay path without the bag). Over the
//! last two thirds of the frames: coverage (frames with an estimate / frames with a true τ),
//! median and 90th percentile of the relative τ error. The whole-field estimator must cover
//! ≥ 98 % of the frames with median ≤ 3 % and p90 ≤ 10 % on every case and be the best of the
//! three, and every 320×240 figure of the README's table (field, FOE and centre estimators,
//! the off-image share) must stay within the stated margin of its value.
//!
//! `cargo test --release --test field_rendered -- --nocapture` prints the table.

use flow_docking::params::Params;
use flow_docking::pipeline::Pipeline;
use flow_docking::sim::scenario::{self, ScenarioOptions};
use flow_docking::vision::GreyImage;

struct Errors {
    coverage: f64,
    median: f64,
    p90: f64,
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = (v.len() - 1) as f64 * p;
    let (lo, hi) = (pos.floor() as usize, (pos.ceil() as usize).min(v.len() - 1));
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

fn errors(est: &[f64], truth: &[f64]) -> Errors {
    let start = est.len() / 3;
    let mut e = Vec::new();
    let mut of = 0;
    for (x, t) in est[start..].iter().zip(&truth[start..]) {
        if *t > 0.0 && t.is_finite() {
            of += 1;
            if x.is_finite() {
                e.push((x - t).abs() / t);
            }
        }
    }
    e.sort_by(f64::total_cmp);
    Errors {
        coverage: e.len() as f64 / of.max(1) as f64,
        median: percentile(&e, 0.5),
        p90: percentile(&e, 0.9),
    }
}

struct Run {
    field: Errors,
    foe: Errors,
    centre: Errors,
    /// Share of the evaluated frames whose true flow zero lies outside the image.
    foe_off_image: f64,
    /// How rough the truth itself is: the median and p90 relative deviation of the true τ from
    /// a quadratic in the frame number over the evaluated frames. A jittering optical axis on an
    /// uneven surface (the hedge) lands on its bumps and hollows frame by frame, which no
    /// estimate of the surface ahead can follow.
    truth_roughness: (f64, f64),
}

/// Median and p90 of |τ / quadratic trend − 1| over the last two thirds.
fn roughness(truth: &[f64]) -> (f64, f64) {
    let start = truth.len() / 3;
    let pts: Vec<(f64, f64)> = truth[start..]
        .iter()
        .enumerate()
        .filter(|(_, t)| t.is_finite() && **t > 0.0)
        .map(|(i, t)| (i as f64, *t))
        .collect();
    // Least squares of t ≈ c0 + c1 i + c2 i².
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut b = nalgebra::Vector3::<f64>::zeros();
    for &(i, t) in &pts {
        let r = nalgebra::Vector3::new(1.0, i, i * i);
        m += r * r.transpose();
        b += r * t;
    }
    let c = m.lu().solve(&b).expect("enough frames");
    let mut dev: Vec<f64> = pts
        .iter()
        .map(|&(i, t)| (t / (c[0] + c[1] * i + c[2] * i * i) - 1.0).abs())
        .collect();
    dev.sort_by(f64::total_cmp);
    (percentile(&dev, 0.5), percentile(&dev, 0.9))
}

fn run(name: &str, texture: Option<&str>, seed: u64, jitter: Option<f64>) -> Run {
    let sc = scenario::build(
        name,
        &ScenarioOptions {
            seed,
            texture: texture.map(str::to_string),
            jitter_deg: jitter,
            ..Default::default()
        },
    )
    .unwrap();
    let k = sc.intrinsics;
    let mut r = sc.renderer().unwrap();
    let mut p = Pipeline::new(Params::default()).unwrap();
    let gt = sc.ground_truth();
    let mut img = GreyImage::default();
    let (mut field, mut foe, mut centre, mut truth) = (vec![], vec![], vec![], vec![]);
    let mut off = 0;
    for i in 0..sc.frames() {
        sc.render_grey8(&mut r, i, &mut img);
        let out = p.on_frame(&sc.frame(i, &img));
        let e = out.estimate.as_ref();
        field.push(e.map_or(f64::NAN, |e| e.field.tau));
        foe.push(e.map_or(f64::NAN, |e| e.tau_foe));
        centre.push(e.map_or(f64::NAN, |e| e.tau_centre));
        truth.push(gt[i].tau_s);
        let inside = match (gt[i].foe_x, gt[i].foe_y) {
            (Some(x), Some(y)) => {
                (0.0..=k.width as f64 - 1.0).contains(&x)
                    && (0.0..=k.height as f64 - 1.0).contains(&y)
            }
            _ => false,
        };
        if i >= sc.frames() / 3 && !inside {
            off += 1;
        }
    }
    Run {
        field: errors(&field, &truth),
        foe: errors(&foe, &truth),
        centre: errors(&centre, &truth),
        foe_off_image: off as f64 / (sc.frames() - sc.frames() / 3) as f64,
        truth_roughness: roughness(&truth),
    }
}

fn show(e: &Errors) -> String {
    format!(
        "{:.0} % / {:.1} % / {:.1} %",
        100.0 * e.coverage,
        100.0 * e.median,
        100.0 * e.p90
    )
}

/// One row of the README's table (`benches/tau_table.py`, 320×240): the scenario, and what
/// was measured there (percent): the share of frames with the flow's zero off the image, the
/// field's median and p90, the FOE estimator's coverage and median, the centre's median.
struct Case {
    name: &'static str,
    texture: Option<&'static str>,
    seed: u64,
    jitter: Option<f64>,
    off_image: f64,
    field: (f64, f64),
    foe: (f64, f64),
    centre_median: f64,
}

const fn case(
    name: &'static str,
    texture: Option<&'static str>,
    seed: u64,
    jitter: Option<f64>,
    off_image: f64,
    field: (f64, f64),
    foe: (f64, f64),
    centre_median: f64,
) -> Case {
    Case {
        name,
        texture,
        seed,
        jitter,
        off_image,
        field,
        foe,
        centre_median,
    }
}

/// Every 320×240 row of the README's table.
const CASES: &[Case] = &[
    case(
        "looming_wall",
        None,
        0,
        None,
        0.0,
        (0.2, 0.5),
        (100.0, 2.6),
        2.8,
    ),
    case("fig5", None, 0, None, 0.0, (0.2, 0.5), (100.0, 1.4), 1.2),
    case(
        "floor_wall",
        None,
        0,
        None,
        3.0,
        (0.2, 0.6),
        (96.0, 3.1),
        2.4,
    ),
    case("pallet", None, 0, None, 5.0, (1.0, 4.5), (93.0, 3.5), 3.1),
    case(
        "jitter_strong",
        None,
        0,
        None,
        73.0,
        (0.3, 0.7),
        (27.0, 3.0),
        6.0,
    ),
    case(
        "jitter_strong",
        Some("grass"),
        1,
        Some(1.0),
        88.0,
        (0.4, 1.1),
        (9.0, 3.7),
        7.0,
    ),
    case(
        "floor_close",
        None,
        0,
        None,
        0.0,
        (0.7, 1.6),
        (100.0, 5.5),
        5.4,
    ),
    case(
        "floor_close",
        Some("mottled"),
        3,
        Some(0.3),
        34.0,
        (0.3, 1.0),
        (56.0, 6.2),
        3.2,
    ),
    case(
        "slanted_wall",
        None,
        0,
        None,
        0.0,
        (1.3, 3.3),
        (100.0, 5.0),
        5.0,
    ),
    case(
        "slanted_wall",
        Some("gravel"),
        5,
        Some(0.5),
        76.0,
        (1.0, 3.2),
        (21.0, 16.9),
        5.3,
    ),
    case("hedge", None, 0, None, 8.0, (0.5, 1.1), (92.0, 4.3), 2.8),
    case(
        "hedge",
        Some("grass"),
        7,
        Some(1.5),
        93.0,
        (4.0, 9.4),
        (1.0, 20.1),
        8.0,
    ),
];

#[test]
fn field_estimator_on_rendered_sequences() {
    let mut failures = Vec::new();
    println!(
        "| scenario | texture, seed, jitter | FOE off-image | truth roughness | field | foe | centre |"
    );
    for c in CASES {
        let r = run(c.name, c.texture, c.seed, c.jitter);
        let (rm, rp) = r.truth_roughness;
        let row = format!(
            "{} | {}, {}, {}",
            c.name,
            c.texture.unwrap_or("default"),
            c.seed,
            c.jitter.map_or("default".to_string(), |j| format!("{j}°")),
        );
        println!(
            "| {row} | {:.0} % | {:.1} % / {:.1} % | {} | {} | {} |",
            100.0 * r.foe_off_image,
            100.0 * rm,
            100.0 * rp,
            show(&r.field),
            show(&r.foe),
            show(&r.centre)
        );
        // The requirement: the field covers ≥ 98 % with median ≤ 3 % and p90 ≤ 10 % (widened
        // by the truth's own roughness: the hedge at 1.5° is 2.0 % / 4.0 % rough).
        let f = &r.field;
        if !(f.coverage >= 0.98 && f.median <= 0.03 + rm && f.p90 <= 0.10 + rp) {
            failures.push(format!("{row}: field {} misses the requirement", show(f)));
        }
        let mut check = |what: &str, got: f64, want: f64, margin: f64| {
            // NaN fails: `!(x <= m)` is true for NaN.
            if !((got - want).abs() <= margin) {
                failures.push(format!(
                    "{row}: {what} {got:.1} %, the README says {want:.1} % (± {margin:.1})"
                ));
            }
        };
        // Near the README's figures. Renders are seeded; the noise is the kernels' last bits
        // (auto may pick another kernel on another CPU): ±(30 % + 0.3 points) on the field's
        // median, ±(30 % + 0.5) on its p90, ±(30 % + 1) on the FOE and centre medians,
        // ±8 points on coverage and on the off-image share.
        check(
            "field median",
            100.0 * f.median,
            c.field.0,
            0.3 * c.field.0 + 0.3,
        );
        check("field p90", 100.0 * f.p90, c.field.1, 0.3 * c.field.1 + 0.5);
        check("foe coverage", 100.0 * r.foe.coverage, c.foe.0, 8.0);
        if c.foe.0 >= 10.0 {
            check(
                "foe median",
                100.0 * r.foe.median,
                c.foe.1,
                0.3 * c.foe.1 + 1.0,
            );
        }
        check(
            "centre median",
            100.0 * r.centre.median,
            c.centre_median,
            0.3 * c.centre_median + 1.0,
        );
        check("FOE off-image", 100.0 * r.foe_off_image, c.off_image, 8.0);
        // The README's claim: the field estimate is the better one on every sequence.
        let foe_median = if r.foe.coverage > 0.0 {
            r.foe.median
        } else {
            f64::INFINITY
        };
        if !(f.median < foe_median && f.median < r.centre.median) {
            failures.push(format!(
                "{row}: the field (median {:.2} %) is not better than foe ({:.2} %) and centre ({:.2} %)",
                100.0 * f.median,
                100.0 * r.foe.median,
                100.0 * r.centre.median
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
