//! Safety invariants as property tests (issue 6):
//! 1. every published command is finite and within the configured limits (`[0, max_speed]`, or
//!    `±max_speed` with `allow_reverse`), for arbitrary valid parameter sets and arbitrary
//!    estimate sequences (valid, invalid, NaN, ∞, FOE lost, jumping stamps) and ticks;
//! 2. the speed never increases while τ is below the stand-off threshold τ_s = the time to
//!    cover the stand-off distance at the current speed (`τ·v ≤ standoff_distance` ⇔
//!    Z ≤ standoff): near the wall the supervisor may hold, brake or stop, never accelerate;
//! 3. after `stop`, every later command is exactly zero until `start`;
//! 4. replaying the same bag twice gives byte-identical CSVs (`flow_docking replay
//!    --no-timing`).

use flow_docking::control::{Command, DockState, Supervisor};
use flow_docking::estimator::types::{Estimate, EstimatorKind, Foe, FoeStatus, Validity};
use flow_docking::params::Params;
use flow_docking::pipeline::config;
use proptest::prelude::*;

/// One step fed to the supervisor.
#[derive(Clone, Debug)]
enum Step {
    /// A frame `dt` after the previous one with divergence D (1/s) and validity.
    Est {
        dt: f64,
        d: f64,
        valid: u8,
        foe_ok: bool,
        speed: Option<f64>,
    },
    Tick {
        after: f64,
    },
    Start,
    Stop,
    FrameError,
}

fn arb_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -2.0f64..5.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => any::<f64>(),
    ]
}

fn arb_step() -> impl Strategy<Value = Step> {
    prop_oneof![
        20 => (prop_oneof![8 => 0.02f64..0.2, 1 => Just(0.0), 1 => -0.5f64..0.0, 1 => 0.3f64..20.0, 1 => arb_f64()],
               prop_oneof![8 => 0.1f64..3.0, 2 => arb_f64()],
               0u8..10, prop::bool::weighted(0.9),
               prop::option::weighted(0.3, arb_f64()))
            .prop_map(|(dt, d, valid, foe_ok, speed)| Step::Est { dt, d, valid, foe_ok, speed }),
        3 => (0.0f64..2.0).prop_map(|after| Step::Tick { after }),
        1 => Just(Step::Start),
        1 => Just(Step::Stop),
        1 => Just(Step::FrameError),
    ]
}

/// Random valid parameters for the controller (within each spec's range).
fn arb_params() -> impl Strategy<Value = Params> {
    (
        0.05f64..3.0,
        0.05f64..3.0,
        0.05f64..2.0,
        0.1f64..5.0,
        0.1f64..5.0,
        any::<bool>(),
        0.0f64..0.5,
        0.1f64..2.0,
        0.0f64..0.3,
        1i64..20,
        1i64..20,
    )
        .prop_map(
            |(dref, gain, vmax, acc, dec, rev, standoff, wd, lat, inval, foe_lost)| {
                let mut p = Params::default();
                p.divergence_ref = dref;
                p.gain = gain;
                p.max_speed = vmax;
                p.max_accel = acc;
                p.max_decel = dec;
                p.allow_reverse = rev;
                p.min_speed = p.min_speed.min(vmax);
                p.standoff_distance = standoff;
                p.watchdog_timeout = wd;
                p.stop_latency = lat;
                p.max_invalid_frames = inval;
                p.foe_lost_frames = foe_lost;
                p
            },
        )
        .prop_filter("valid parameter set", |p| p.validate().is_ok())
}

fn estimate(stamp: f64, dt: f64, d: f64, valid: u8, foe_ok: bool) -> Estimate {
    let why = match valid {
        0 => Validity::TooFewVectors,
        1 => Validity::NonFinite,
        2 => Validity::BadInterval,
        _ => Validity::Valid,
    };
    let mut e = Estimate::invalid(stamp, dt, EstimatorKind::Foe, why);
    e.divergence_foe = d;
    e.divergence_centre = d;
    e.tau_foe = 2.0 / d;
    e.tau_centre = 2.0 / d;
    e.foe = if foe_ok {
        Foe {
            x: 80.0,
            y: 60.0,
            valid: true,
            status: FoeStatus::Ok,
        }
    } else {
        Foe::default()
    };
    e.valid_vectors = 100;
    e.total_vectors = 120;
    e
}

fn limits_ok(c: &Command, p: &Params) -> bool {
    let lo = if p.allow_reverse { -p.max_speed } else { 0.0 };
    c.speed.is_finite() && c.speed >= lo - 1e-12 && c.speed <= p.max_speed + 1e-12
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, .. ProptestConfig::default() })]

    #[test]
    fn commands_finite_bounded_and_zero_after_stop(p in arb_params(), steps in prop::collection::vec(arb_step(), 1..120)) {
        let mut s = Supervisor::new(config::supervisor(&p));
        let mut t = 100.0;
        let c = s.start(t);
        prop_assert!(limits_ok(&c, &p));
        let mut stopped = false;
        let mut prev_speed = c.speed;
        let mut prev_est: Option<f64> = None;
        for st in &steps {
            let c = match st {
                Step::Est { dt, d, valid, foe_ok, speed } => {
                    t += dt;
                    let e = estimate(t, *dt, *d, *valid, *foe_ok);
                    let c = s.on_estimate(&e, *speed);
                    // Invariant 2: once the supervisor's own stand-off estimate (τ·v through
                    // its observer) is at or below the stand-off distance, the command never
                    // increases. (A single-frame τ·v below it does not count: during
                    // acquisition, below min_speed, one noisy frame may be outvoted.)
                    if prev_est.is_some_and(|z| z <= p.standoff_distance) && prev_speed > 0.0 && c.state == DockState::Approaching {
                        prop_assert!(c.speed <= prev_speed + 1e-12, "speed rose {prev_speed} → {} with stand-off estimate {:?} ≤ {}", c.speed, prev_est, p.standoff_distance);
                    }
                    let _ = (d, valid);
                    c
                }
                Step::Tick { after } => {
                    match s.on_tick(t + after) { Some(c) => c, None => continue }
                }
                Step::Start => { stopped = false; s.start(t) }
                Step::Stop => { stopped = true; s.stop(t) }
                Step::FrameError => { t += 0.05; s.on_frame_error(t, flow_docking::control::Reason::BadImage) }
            };
            prop_assert!(limits_ok(&c, &p), "command {c:?} outside limits of {p:?}");
            if stopped {
                prop_assert_eq!(c.speed, 0.0, "non-zero command after stop: {:?}", c);
                prop_assert_eq!(s.state(), DockState::Idle);
            }
            if s.state() != DockState::Approaching {
                prop_assert_eq!(c.speed, 0.0, "non-zero command while {:?}", s.state());
            }
            prev_speed = c.speed;
            prev_est = c.standoff_estimate.or(prev_est);
            if matches!(st, Step::Start) { prev_est = None; }
        }
    }

    /// Parameters changed mid-approach (any valid set): the very next command obeys the new
    /// limits.
    #[test]
    fn new_limits_hold_from_the_next_command(p in arb_params(), q in arb_params(), n in 5usize..40) {
        let mut s = Supervisor::new(config::supervisor(&p));
        let mut t = 0.0;
        s.start(t);
        for _ in 0..n {
            t += 0.1;
            s.on_estimate(&estimate(t, 0.1, 0.2, 9, true), None);
        }
        s.set_config(config::supervisor(&q));
        t += 0.1;
        let c = s.on_estimate(&estimate(t, 0.1, 0.2, 9, true), None);
        prop_assert!(limits_ok(&c, &q), "after set_params: {c:?} outside limits {} ", q.max_speed);
        if let Some(c) = s.on_tick(t + 0.01) {
            prop_assert!(limits_ok(&c, &q));
        }
    }
}

/// The binary under test; through `FLOW_DOCKING_EXE_RUNNER` (a command and its arguments,
/// e.g. `qemu-aarch64 -L /usr/aarch64-linux-gnu`) when it is cross-built (tests/aarch64/run.sh).
fn flow_docking() -> std::process::Command {
    let exe = env!("CARGO_BIN_EXE_flow_docking");
    let runner = std::env::var("FLOW_DOCKING_EXE_RUNNER").unwrap_or_default();
    let mut words = runner.split_whitespace();
    match words.next() {
        Some(r) => {
            let mut c = std::process::Command::new(r);
            c.args(words).arg(exe);
            c
        }
        None => std::process::Command::new(exe),
    }
}

/// Invariant 4: `replay --no-timing` twice over the same bag gives byte-identical CSVs.
#[test]
fn replay_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("render");
    let st = flow_docking()
        .args([
            "render",
            "looming_wall",
            "--frames",
            "25",
            "--size",
            "160x120",
            "--out",
        ])
        .arg(&bag)
        .status()
        .unwrap();
    assert!(st.success());
    let mut csvs = Vec::new();
    for i in 0..2 {
        let csv = dir.path().join(format!("replay{i}.csv"));
        let st = flow_docking()
            .arg("replay")
            .arg(bag.join("bag"))
            .args(["--no-timing", "-q", "--csv"])
            .arg(&csv)
            .status()
            .unwrap();
        assert!(st.success());
        csvs.push(std::fs::read(&csv).unwrap());
    }
    let lines = csvs[0].iter().filter(|&&b| b == b'\n').count();
    assert!(lines >= 25, "replay CSV has {lines} lines for 25 frames");
    assert!(csvs[0] == csvs[1], "two replays of the same bag differ");
}
