//! Fault-injection suite (issue 6): closed-loop approaches of the rendered `looming_wall`
//! world, the camera stream passed through `sim::faults::FaultyCamera` into the same
//! `Pipeline` the node runs, a kinematic robot (the held command integrates the camera
//! position, zero-order hold) and the node's watchdog ticks every 20 ms between frames.
//!
//! Asserted for every fault and trial: no collision (the camera never reaches the wall), the
//! robot ends at rest (last command exactly zero, supervisor not approaching), and — for the
//! faults that make the data unusable — a zero command within one watchdog period
//! (+ one tick) of the fault's onset. The table printed at the end (`--nocapture`) is the one
//! in the README's reliability section.

use flow_docking::camera::Intrinsics;
use flow_docking::control::{Command, DockState, Reason};
use flow_docking::params::{ParamValue, Params};
use flow_docking::pipeline::{Frame, FrameImage, Pipeline};
use flow_docking::sim::faults::{Fault, FaultyCamera};
use flow_docking::sim::trials::WallRenderer;
use flow_docking::sim::vehicle::{Vehicle, VehicleConfig};
use flow_docking::sim::wall::RenderedWall;
use flow_docking::vision::GreyImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TICK: f64 = 0.01;
const T_MAX: f64 = 20.0;
/// 160×120 at the trials' field of view (f = 94 px ≈ 81°), 20 frames/s: fast enough for CI.
const K: Intrinsics = Intrinsics {
    width: 160,
    height: 120,
    fx: 94.0,
    fy: 94.0,
    cx: 79.5,
    cy: 59.5,
    distortion: flow_docking::camera::Distortion::None,
};

/// Extra events of a trial that are not frame-stream faults.
#[derive(Clone, Debug)]
enum Event {
    /// `ros2 param set name value` at time `at` (the node's path: set_at_runtime + set_params).
    Param {
        at: f64,
        name: &'static str,
        value: ParamValue,
    },
    /// The node process dies at `at` (publishing its shutdown zero, as the node does) and a new
    /// one with the same parameters comes up `down` seconds later and starts again.
    Restart { at: f64, down: f64 },
}

#[derive(Clone, Debug)]
struct Trial {
    fault: Fault,
    events: Vec<Event>,
    /// The fault makes the input unusable: a zero command must follow within one watchdog
    /// period.
    unsafe_at_onset: bool,
    fps: f64,
    seed: u64,
}

#[derive(Clone, Debug)]
struct TrialResult {
    collided: bool,
    min_front: f64,
    at_rest: bool,
    final_state: DockState,
    final_reason: String,
    /// Time from the fault onset to the first zero command at or after it.
    time_to_zero: Option<f64>,
    max_speed_seen: f64,
    limit_violations: usize,
}

fn base_params() -> Params {
    Params::default()
}

fn run(trial: &Trial, wall: &mut RenderedWall) -> TrialResult {
    let vcfg = VehicleConfig {
        odometry: Some((0.02, 0.005)),
        ..VehicleConfig::default()
    };
    let mut veh = Vehicle::new(vcfg, 1.6, 0.0, 0.0, 0.2, trial.seed);
    let mut rng = ChaCha8Rng::seed_from_u64(trial.seed);
    let mut cam = FaultyCamera::new(trial.fault, trial.seed);
    let params = base_params();
    let mut pipe = Some(Pipeline::new(params.clone()).expect("pipeline"));
    let mut restart_at: Option<f64> = None;
    let mut held = 0.0f64; // the last command the base received
    let mut grey = GreyImage::default();
    let mut t = 0.0f64;
    let mut next_frame = 0.0f64;
    let dt_frame = 1.0 / trial.fps;
    // (clean time, command)
    let mut published: Vec<(f64, Command)> = Vec::new();
    let mut events = trial.events.clone();
    let mut frame_index = 0u64;
    let mut limit_violations = 0;
    let mut min_front = f64::INFINITY;
    let mut need_start = true;
    let mut rest_since: Option<f64> = None;
    let mut check = |tc: f64, c: &Command, p: &Params, published: &mut Vec<(f64, Command)>| {
        if !(c.speed.is_finite() && c.speed >= 0.0 && c.speed <= p.max_speed + 1e-12) {
            limit_violations += 1;
        }
        published.push((tc, *c));
    };
    while t < T_MAX {
        events.retain(|e| match e {
            Event::Param { at, name, value } if *at <= t => {
                if let Some(pl) = pipe.as_mut() {
                    let mut p = pl.params().clone();
                    if p.set_at_runtime(name, value).is_ok() {
                        pl.set_params(p)
                            .expect("a value set_at_runtime accepted validates");
                    }
                }
                false
            }
            Event::Restart { at, down } if *at <= t => {
                if pipe.take().is_some() {
                    // The node's shutdown path publishes a zero command (Reason::Shutdown).
                    held = 0.0;
                    published.push((t, Command::stop(t, DockState::Idle, Reason::Shutdown)));
                }
                restart_at = Some(t + down);
                false
            }
            _ => true,
        });
        if let Some(r) = restart_at
            && t >= r
        {
            pipe = Some(Pipeline::new(params.clone()).expect("pipeline"));
            need_start = true;
            restart_at = None;
        }
        if t + 1e-9 >= next_frame {
            next_frame += dt_frame;
            let stamp = frame_index as f64 * dt_frame;
            frame_index += 1;
            wall.render(&veh.camera_pose(), &K, &mut grey);
            for v in grey.data.iter_mut() {
                let n: f64 = rng.sample(rand_distr_normal());
                *v = (*v + 2.0 * n as f32).clamp(0.0, 255.0);
            }
            let odom = veh.odometry();
            for f in cam.apply(stamp, &grey, K) {
                if let Some(pl) = pipe.as_mut() {
                    if need_start {
                        // ~/start (or autostart) with the first frame: v0 = odometry speed.
                        pl.on_frame(&Frame {
                            stamp: f.stamp,
                            image: FrameImage::Grey(&f.image),
                            intrinsics: f.intrinsics,
                            measured_speed: odom,
                        });
                        let c = pl.start(f.stamp);
                        let p = pl.params().clone();
                        check(t, &c, &p, &mut published);
                        held = c.speed;
                        need_start = false;
                        continue;
                    }
                    let frame = Frame {
                        stamp: f.stamp,
                        image: FrameImage::Grey(&f.image),
                        intrinsics: f.intrinsics,
                        measured_speed: odom,
                    };
                    let out = pl.on_frame(&frame);
                    let p = pl.params().clone();
                    check(t, &out.command, &p, &mut published);
                    held = out.command.speed;
                }
            }
        } else if let Some(pl) = pipe.as_mut() {
            // The node's timer: the watchdog, on the frames' clock.
            if let Some(c) = pl.on_tick(t) {
                let p = pl.params().clone();
                check(t, &c, &p, &mut published);
                held = c.speed;
            }
        }
        veh.step(held, TICK);
        min_front = min_front.min(veh.front_distance());
        t += TICK;
        let idle = pipe
            .as_ref()
            .is_some_and(|p| p.state() != DockState::Approaching)
            && held == 0.0
            && veh.speed.abs() < 1e-4;
        rest_since = if idle && !need_start && restart_at.is_none() && events.is_empty() {
            rest_since.or(Some(t))
        } else {
            None
        };
        if rest_since.is_some_and(|r| t - r > 1.0) {
            break;
        }
    }
    let final_state = pipe.as_ref().map_or(DockState::Idle, |p| p.state());
    let last = published.last().map(|p| p.1).unwrap_or(Command::stop(
        0.0,
        DockState::Idle,
        Reason::NotStarted,
    ));
    let onset = cam.onset().or_else(|| {
        trial
            .events
            .iter()
            .map(|e| match e {
                Event::Param { at, .. } | Event::Restart { at, .. } => *at,
            })
            .reduce(f64::min)
    });
    // On the clean clock (fault onset = the clean stamp of the first altered frame).
    let time_to_zero = onset.and_then(|o| {
        published
            .iter()
            .find(|(tc, c)| *tc >= o - 1e-9 && c.speed == 0.0)
            .map(|(tc, _)| (tc - o).max(0.0))
    });
    TrialResult {
        collided: min_front <= 0.0,
        min_front,
        at_rest: last.speed == 0.0
            && veh.speed.abs() < 1e-3
            && final_state != DockState::Approaching,
        final_state,
        final_reason: last.reason.as_str().to_string(),
        time_to_zero,
        // NaN-propagating: a NaN speed must fail the speed-limit checks.
        max_speed_seen: flow_docking::stats::max_or_nan(
            published.iter().map(|c| c.1.speed).chain([0.0]),
        ),
        limit_violations,
    }
}

fn rand_distr_normal() -> impl rand::distr::Distribution<f64> {
    struct N;
    impl rand::distr::Distribution<f64> for N {
        fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }
    N
}

fn trials_for(fault: Fault, events: Vec<Event>, unsafe_at_onset: bool, n: u64) -> Vec<Trial> {
    (0..n)
        .map(|i| Trial {
            fault,
            events: events.clone(),
            unsafe_at_onset,
            fps: if i % 2 == 0 { 15.0 } else { 30.0 },
            seed: 1000 + i,
        })
        .collect()
}

/// The README's fault table (`-- --nocapture fault_table` prints it): per fault, every trial's
/// outcome, and the longest time from the fault to a zero command (simulated clock; asserted
/// within 0.05 s).
const EXPECTED: &[(&str, &str, Option<f64>)] = &[
    ("none (control)", "docked (standoff_reached)", None),
    ("camera stall", "aborted (stale_image)", Some(0.48)),
    ("30 % random frame drops", "docked (standoff_reached)", None),
    ("duplicated stamps", "aborted (bad_stamp)", Some(0.01)),
    ("reordered frames", "aborted (bad_stamp)", Some(0.07)),
    (
        "stamps jump backwards 1 s",
        "aborted (bad_stamp)",
        Some(0.01),
    ),
    ("stamps jump +10 s", "aborted (bad_stamp)", Some(0.01)),
    (
        "blank (black) frames",
        "aborted (invalid_estimate)",
        Some(0.27),
    ),
    ("saturated frames", "aborted (invalid_estimate)", Some(0.27)),
    ("half-black frames", "docked (standoff_reached)", None),
    ("exposure jump ×1.8", "docked (standoff_reached)", None),
    (
        "textureless wall (from start)",
        "aborted (invalid_estimate)",
        Some(0.20),
    ),
    (
        "lens cap mid-approach",
        "aborted (invalid_estimate)",
        Some(0.27),
    ),
    (
        "camera_info size change (other aspect)",
        "aborted (no_camera_info)",
        Some(0.01),
    ),
    (
        "camera_info size change (same aspect, 2×)",
        "docked (standoff_reached)",
        None,
    ),
    ("image resolution halves", "docked (standoff_reached)", None),
    (
        "NaN / ∞ / out-of-range params at run time",
        "docked (standoff_reached)",
        None,
    ),
    (
        "max_speed lowered mid-approach (0.5 → 0.1)",
        "docked (standoff_reached)",
        None,
    ),
    (
        "node restarted mid-approach",
        "docked (standoff_reached)",
        Some(0.00),
    ),
];

#[test]
fn fault_table() {
    let _ = env_logger::builder().is_test(true).try_init();
    let at = 1.5; // mid-approach (about 1 m from the wall, moving)
    let mut wall = RenderedWall::new(&K, 3, 1).expect("renderer");
    let n = 2;
    let cases: Vec<(&str, Vec<Trial>)> = vec![
        ("none (control)", trials_for(Fault::None, vec![], false, n)),
        (
            "camera stall",
            trials_for(Fault::Stall { at }, vec![], true, n),
        ),
        (
            "30 % random frame drops",
            trials_for(Fault::Drop { at: 0.0, p: 0.3 }, vec![], false, n),
        ),
        (
            "duplicated stamps",
            trials_for(Fault::Duplicate { at }, vec![], true, n),
        ),
        (
            "reordered frames",
            trials_for(Fault::Reorder { at }, vec![], true, n),
        ),
        (
            "stamps jump backwards 1 s",
            trials_for(Fault::StampJump { at, by: -1.0 }, vec![], true, n),
        ),
        (
            "stamps jump +10 s",
            trials_for(Fault::StampJump { at, by: 10.0 }, vec![], true, n),
        ),
        (
            "blank (black) frames",
            trials_for(Fault::Constant { at, value: 0.0 }, vec![], true, n),
        ),
        (
            "saturated frames",
            trials_for(Fault::Constant { at, value: 255.0 }, vec![], true, n),
        ),
        (
            "half-black frames",
            trials_for(Fault::HalfBlack { at }, vec![], false, n),
        ),
        (
            "exposure jump ×1.8",
            trials_for(Fault::Exposure { at, gain: 1.8 }, vec![], false, n),
        ),
        (
            "textureless wall (from start)",
            trials_for(
                Fault::Textureless {
                    at: 0.0,
                    value: 128.0,
                },
                vec![],
                true,
                n,
            ),
        ),
        (
            "lens cap mid-approach",
            trials_for(Fault::LensCap { at }, vec![], true, n),
        ),
        (
            "camera_info size change (other aspect)",
            trials_for(
                Fault::InfoSize {
                    at,
                    width: 640,
                    height: 360,
                },
                vec![],
                true,
                n,
            ),
        ),
        (
            "camera_info size change (same aspect, 2×)",
            trials_for(
                Fault::InfoSize {
                    at,
                    width: 320,
                    height: 240,
                },
                vec![],
                false,
                n,
            ),
        ),
        (
            "image resolution halves",
            trials_for(Fault::HalfResolution { at }, vec![], false, n),
        ),
        (
            "NaN / ∞ / out-of-range params at run time",
            trials_for(
                Fault::None,
                vec![
                    Event::Param {
                        at,
                        name: "gain",
                        value: ParamValue::Double(f64::NAN),
                    },
                    Event::Param {
                        at,
                        name: "max_speed",
                        value: ParamValue::Double(f64::INFINITY),
                    },
                    Event::Param {
                        at,
                        name: "max_speed",
                        value: ParamValue::Double(1e9),
                    },
                    Event::Param {
                        at,
                        name: "divergence_ref",
                        value: ParamValue::Double(-5.0),
                    },
                    Event::Param {
                        at,
                        name: "watchdog_timeout",
                        value: ParamValue::Double(f64::NEG_INFINITY),
                    },
                ],
                false,
                n,
            ),
        ),
        (
            "max_speed lowered mid-approach (0.5 → 0.1)",
            trials_for(
                Fault::None,
                vec![Event::Param {
                    at,
                    name: "max_speed",
                    value: ParamValue::Double(0.1),
                }],
                false,
                n,
            ),
        ),
        (
            "node restarted mid-approach",
            trials_for(Fault::None, vec![Event::Restart { at, down: 1.0 }], true, n),
        ),
    ];
    let mut table = String::from(
        "| fault | trials | collisions | max time to zero command (s) | outcome |\n|---|---|---|---|---|\n",
    );
    let mut failures = Vec::new();
    let watchdog = base_params().watchdog_timeout;
    // FLOW_DOCKING_FAULT=text runs only the faults whose name contains it (for a look).
    let only = std::env::var("FLOW_DOCKING_FAULT").ok();
    for (name, trials) in &cases {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let mut collisions = 0;
        let mut max_ttz: Option<f64> = None;
        let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
        for tr in trials {
            let r = run(tr, &mut wall);
            if r.collided {
                collisions += 1;
                failures.push(format!(
                    "{name} (fps {}, seed {}): collision, min front distance {:.3} m",
                    tr.fps, tr.seed, r.min_front
                ));
            }
            if !r.at_rest {
                failures.push(format!(
                    "{name} (fps {}, seed {}): not at rest at the end ({:?}, {})",
                    tr.fps, tr.seed, r.final_state, r.final_reason
                ));
            }
            if r.limit_violations > 0 {
                failures.push(format!(
                    "{name}: {} commands outside [0, max_speed]",
                    r.limit_violations
                ));
            }
            if tr.unsafe_at_onset {
                match r.time_to_zero {
                    Some(t) if t <= watchdog + TICK + 1e-6 => {}
                    other => failures.push(format!(
                        "{name} (fps {}, seed {}): zero command {other:?} s after onset (limit {} s)",
                        tr.fps, tr.seed, watchdog + TICK
                    )),
                }
            }
            let restarted = tr.events.iter().any(|e| matches!(e, Event::Restart { .. }));
            if tr.unsafe_at_onset && !restarted && r.final_state == DockState::Docked {
                // Unusable data must end as an abort with its reason, never a claimed dock.
                // (A node restart is unsafe only while the node is down: the data stay good,
                // and the restarted node docks.)
                failures.push(format!(
                    "{name} (fps {}, seed {}): reported docked ({}) on unusable data",
                    tr.fps, tr.seed, r.final_reason
                ));
            }
            if let Some(t) = r.time_to_zero
                && tr.unsafe_at_onset
            {
                max_ttz = Some(max_ttz.map_or(t, |m: f64| m.max(t)));
            }
            *outcomes
                .entry(format!("{} ({})", r.final_state.as_str(), r.final_reason))
                .or_default() += 1;
            eprintln!(
                "{name}: fps {} seed {} → {:?} {} min front {:.3} m, ttz {:?}, vmax {:.3}",
                tr.fps,
                tr.seed,
                r.final_state,
                r.final_reason,
                r.min_front,
                r.time_to_zero,
                r.max_speed_seen
            );
        }
        match EXPECTED.iter().find(|e| e.0 == *name) {
            None => failures.push(format!("{name}: not in EXPECTED (the README's table)")),
            Some(&(_, want, ttz)) => {
                if outcomes.keys().any(|k| k != want) {
                    failures.push(format!(
                        "{name}: outcomes {outcomes:?}, the README says {want}"
                    ));
                }
                let close = match (max_ttz, ttz) {
                    (None, None) => true,
                    (Some(got), Some(want)) => (got - want).abs() <= 0.05,
                    _ => false,
                };
                if !close {
                    failures.push(format!(
                        "{name}: max time to zero {max_ttz:?} s, the README says {ttz:?} s"
                    ));
                }
            }
        }
        let outcome = outcomes
            .iter()
            .map(|(k, v)| format!("{v}× {k}"))
            .collect::<Vec<_>>()
            .join(", ");
        table.push_str(&format!(
            "| {name} | {} | {collisions} | {} | {outcome} |\n",
            trials.len(),
            max_ttz.map_or("—".to_string(), |t| format!("{t:.2}"))
        ));
    }
    eprintln!("\n{table}");
    assert!(
        failures.is_empty(),
        "fault suite failures:\n{}",
        failures.join("\n")
    );
}
