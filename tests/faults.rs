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

use flow_docking::control::{Command, DockState};
use flow_docking::params::{ParamValue, Params};
use flow_docking::pipeline::{Frame, FrameImage, Pipeline};
use flow_docking::sim::faults::{Fault, FaultyCamera};
use flow_docking::sim::scenario::{self, ScenarioOptions};
use flow_docking::sim::{CameraPose, Effects, Renderer};
use flow_docking::vision::GreyImage;

const TICK: f64 = 0.02;
const T_MAX: f64 = 15.0;
/// The robot is already rolling at this speed (odometry) when the approach starts: the FOE
/// estimator needs motion to find an FOE (from rest there is no flow and no FOE).
const V_INITIAL: f64 = 0.15;
const WALL_X: f64 = 3.0;

/// Extra events of a trial that are not frame-stream faults.
#[derive(Clone, Debug)]
enum Event {
    /// `ros2 param set name value` at time `at` (the node's path: set_at_runtime + set_params).
    Param { at: f64, name: &'static str, value: ParamValue },
    /// The node process dies at `at` (publishing its shutdown zero, as the node does) and a new
    /// one with the same parameters comes up `down` seconds later.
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
    min_distance: f64,
    at_rest: bool,
    final_state: DockState,
    final_reason: String,
    /// Time from the fault onset to the first zero command at or after it.
    time_to_zero: Option<f64>,
    max_speed_seen: f64,
    limit_violations: usize,
}

fn base_params() -> Params {
    let mut p = Params::default();
    p.standoff_distance = 0.4;
    p
}

fn run(trial: &Trial) -> TrialResult {
    let opts = ScenarioOptions { size: Some((160, 120)), seed: trial.seed, fps: Some(trial.fps), frames: Some(2) };
    let sc = scenario::build("looming_wall", &opts).expect("scenario");
    let k = sc.intrinsics;
    let effects = Effects { noise_sigma: 1.0, seed: trial.seed, ..Effects::default() };
    let mut renderer = Renderer::new(sc.scene.clone(), k).expect("renderer").with_effects(effects);
    let mut cam = FaultyCamera::new(trial.fault, trial.seed);
    let params = base_params();
    let mut pipe = Some(Pipeline::new(params.clone()).expect("pipeline"));
    let mut restart_at: Option<f64> = None;
    let mut x = 0.0f64; // camera x (world), wall at WALL_X
    let mut held = V_INITIAL; // speed the base is executing (odometry reports it exactly)
    let mut grey = GreyImage::default();
    let mut t = 0.0f64;
    let mut next_frame = 0.0f64;
    let dt_frame = 1.0 / trial.fps;
    let mut published: Vec<Command> = Vec::new();
    let mut events = trial.events.clone();
    let mut frame_index = 0u64;
    let mut limit_violations = 0;
    let mut min_distance = f64::INFINITY;
    let mut started = false;
    let mut check = |c: &Command, p: &Params, published: &mut Vec<Command>| {
        if !(c.speed.is_finite() && c.speed >= 0.0 && c.speed <= p.max_speed + 1e-12) {
            limit_violations += 1;
        }
        published.push(*c);
    };
    while t < T_MAX {
        // Events.
        events.retain(|e| match e {
            Event::Param { at, name, value } if *at <= t => {
                if let Some(pl) = pipe.as_mut() {
                    let mut p = pl.params().clone();
                    if p.set_at_runtime(name, value).is_ok() {
                        pl.set_params(p).expect("a value set_at_runtime accepted validates");
                    }
                }
                false
            }
            Event::Restart { at, down } if *at <= t => {
                if let Some(pl) = pipe.take() {
                    // The node's shutdown path publishes a zero command (Reason::Shutdown).
                    let _ = pl;
                    held = 0.0;
                    published.push(Command::stop(t, DockState::Idle, flow_docking::control::Reason::Shutdown));
                }
                restart_at = Some(t + down);
                false
            }
            _ => true,
        });
        if let Some(r) = restart_at
            && t >= r
        {
            let mut p = params.clone();
            p.autostart = true;
            let mut pl = Pipeline::new(p).expect("pipeline");
            // autostart: the node starts the approach on its first frame; model as start now.
            // The robot has been at rest since the shutdown zero: v0 = 0 unless odometry shows
            // motion; the node's first frame starts it (autostart).
            let c = pl.start(t);
            held = c.speed;
            published.push(c);
            pipe = Some(pl);
            restart_at = None;
        }
        if !started && t >= 0.3 {
            // The approach starts with the robot rolling (v0 = last odometry speed).
            let c = pipe.as_mut().unwrap().start(t);
            held = c.speed;
            published.push(c);
            started = true;
        }
        if t + 1e-9 >= next_frame {
            next_frame += dt_frame;
            let stamp = frame_index as f64 * dt_frame;
            frame_index += 1;
            let pose = CameraPose::new(x, 0.0, 1.0, 0.0, 0.0, 0.0);
            renderer.set_frame_index(frame_index);
            renderer.render(&pose, &mut grey);
            for f in cam.apply(stamp, &grey, k) {
                if let Some(pl) = pipe.as_mut() {
                    let frame = Frame {
                        stamp: f.stamp,
                        image: FrameImage::Grey(&f.image),
                        intrinsics: f.intrinsics,
                        measured_speed: Some(held),
                    };
                    let out = pl.on_frame(&frame);
                    let p = pl.params().clone();
                    check(&out.command, &p, &mut published);
                    held = out.command.speed;
                }
            }
        } else if let Some(pl) = pipe.as_mut() {
            // The node's timer: the watchdog on the frames' clock (frame stamps = sim time).
            if let Some(c) = pl.on_tick(t) {
                let p = pl.params().clone();
                check(&c, &p, &mut published);
                held = c.speed;
            }
        }
        // Kinematics over one tick.
        x += held.max(0.0) * TICK;
        min_distance = min_distance.min(WALL_X - x);
        t += TICK;
        // Stop early once at rest for a while and not approaching.
        if let Some(pl) = pipe.as_ref()
            && held == 0.0
            && pl.state() != DockState::Approaching
            && restart_at.is_none()
            && events.is_empty()
            && started
            && t > trial.fault.start().min(0.0) + 1.0
        {
            break;
        }
    }
    let final_state = pipe.as_ref().map_or(DockState::Idle, |p| p.state());
    let last = *published.last().unwrap();
    let onset = cam.onset().or_else(|| {
        trial.events.iter().map(|e| match e {
            Event::Param { at, .. } | Event::Restart { at, .. } => *at,
        }).reduce(f64::min)
    });
    let time_to_zero = onset.and_then(|o| {
        // Published commands are stamped on the frames' (clean) clock or tick time; a fault
        // that shifts stamps is measured on the clean clock via the publish order instead.
        published.iter().find(|c| c.stamp >= o - 1e-9 && c.speed == 0.0).map(|c| (c.stamp - o).max(0.0))
    });
    TrialResult {
        collided: min_distance <= 0.0,
        min_distance,
        at_rest: last.speed == 0.0 && held == 0.0 && final_state != DockState::Approaching,
        final_state,
        final_reason: last.reason.as_str().to_string(),
        time_to_zero,
        max_speed_seen: published.iter().map(|c| c.speed).fold(0.0, f64::max),
        limit_violations,
    }
}

fn trials_for(fault: Fault, events: Vec<Event>, unsafe_at_onset: bool, n: u64) -> Vec<Trial> {
    (0..n)
        .map(|i| Trial { fault, events: events.clone(), unsafe_at_onset, fps: if i % 2 == 0 { 10.0 } else { 20.0 }, seed: 1000 + i })
        .collect()
}

#[test]
fn fault_table() {
    let _ = env_logger::builder().is_test(true).try_init();
    let at = 2.0; // mid-approach (the robot is moving at ~0.3 m/s by then)
    let n = 2;
    let cases: Vec<(&str, Vec<Trial>)> = vec![
        ("none (control)", trials_for(Fault::None, vec![], false, n)),
        ("camera stall", trials_for(Fault::Stall { at }, vec![], true, n)),
        ("30 % random frame drops", trials_for(Fault::Drop { at: 0.0, p: 0.3 }, vec![], false, n)),
        ("duplicated stamps", trials_for(Fault::Duplicate { at }, vec![], true, n)),
        ("reordered frames", trials_for(Fault::Reorder { at }, vec![], true, n)),
        ("stamps jump backwards 1 s", trials_for(Fault::StampJump { at, by: -1.0 }, vec![], true, n)),
        ("stamps jump +10 s", trials_for(Fault::StampJump { at, by: 10.0 }, vec![], true, n)),
        ("blank (black) frames", trials_for(Fault::Constant { at, value: 0.0 }, vec![], true, n)),
        ("saturated frames", trials_for(Fault::Constant { at, value: 255.0 }, vec![], true, n)),
        ("half-black frames", trials_for(Fault::HalfBlack { at }, vec![], false, n)),
        ("exposure jump ×1.8", trials_for(Fault::Exposure { at, gain: 1.8 }, vec![], false, n)),
        ("textureless wall (from start)", trials_for(Fault::Textureless { at: 0.0, value: 128.0 }, vec![], true, n)),
        ("lens cap mid-approach", trials_for(Fault::LensCap { at }, vec![], true, n)),
        ("camera_info size change (other aspect)", trials_for(Fault::InfoSize { at, width: 640, height: 360 }, vec![], true, n)),
        ("camera_info size change (same aspect, 2×)", trials_for(Fault::InfoSize { at, width: 320, height: 240 }, vec![], false, n)),
        ("image resolution halves", trials_for(Fault::HalfResolution { at }, vec![], false, n)),
        (
            "NaN / ∞ / out-of-range params at run time",
            trials_for(
                Fault::None,
                vec![
                    Event::Param { at, name: "gain", value: ParamValue::Double(f64::NAN) },
                    Event::Param { at, name: "max_speed", value: ParamValue::Double(f64::INFINITY) },
                    Event::Param { at, name: "max_speed", value: ParamValue::Double(1e9) },
                    Event::Param { at, name: "divergence_ref", value: ParamValue::Double(-5.0) },
                    Event::Param { at, name: "watchdog_timeout", value: ParamValue::Double(f64::NEG_INFINITY) },
                ],
                false,
                n,
            ),
        ),
        (
            "max_speed lowered mid-approach (0.5 → 0.1)",
            trials_for(Fault::None, vec![Event::Param { at, name: "max_speed", value: ParamValue::Double(0.1) }], false, n),
        ),
        ("node restarted mid-approach", trials_for(Fault::None, vec![Event::Restart { at, down: 1.0 }], true, n)),
    ];
    let mut table = String::from("| fault | trials | collisions | max time to zero command (s) | outcome |\n|---|---|---|---|---|\n");
    let mut failures = Vec::new();
    let watchdog = base_params().watchdog_timeout;
    for (name, trials) in &cases {
        let mut collisions = 0;
        let mut max_ttz: Option<f64> = None;
        let mut outcomes = std::collections::BTreeMap::<String, usize>::new();
        for tr in trials {
            let r = run(tr);
            if r.collided {
                collisions += 1;
                failures.push(format!("{name} (fps {}, seed {}): collision, min distance {:.3} m", tr.fps, tr.seed, r.min_distance));
            }
            if !r.at_rest {
                failures.push(format!("{name} (fps {}, seed {}): not at rest at the end ({:?}, {})", tr.fps, tr.seed, r.final_state, r.final_reason));
            }
            if r.limit_violations > 0 {
                failures.push(format!("{name}: {} commands outside [0, max_speed]", r.limit_violations));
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
            if let Some(t) = r.time_to_zero
                && tr.unsafe_at_onset
            {
                max_ttz = Some(max_ttz.map_or(t, |m: f64| m.max(t)));
            }
            *outcomes.entry(format!("{} ({})", r.final_state.as_str(), r.final_reason)).or_default() += 1;
            eprintln!(
                "{name}: fps {} seed {} → {:?} {} min dist {:.3} m, ttz {:?}, vmax {:.3}",
                tr.fps, tr.seed, r.final_state, r.final_reason, r.min_distance, r.time_to_zero, r.max_speed_seen
            );
        }
        let outcome = outcomes.iter().map(|(k, v)| format!("{v}× {k}")).collect::<Vec<_>>().join(", ");
        table.push_str(&format!(
            "| {name} | {} | {collisions} | {} | {outcome} |\n",
            trials.len(),
            max_ttz.map_or("—".to_string(), |t| format!("{t:.2}"))
        ));
    }
    eprintln!("\n{table}");
    assert!(failures.is_empty(), "fault suite failures:\n{}", failures.join("\n"));
}
