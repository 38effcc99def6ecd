//! The supervisor: states, every abort reason, stop/start, the stand-off stop on the ideal
//! model (an exact-divergence stand-in for the camera, used only here, for the control maths).

use flow_docking::control::{Command, DockState, Reason, Supervisor};
use flow_docking::estimator::types::{Estimate, EstimatorKind, Foe, FoeStatus, Validity};
use flow_docking::params::Params;
use flow_docking::pipeline::config;

const DT: f64 = 1.0 / 30.0;

/// A valid estimate of divergence `d` (1/s) from both estimators.
fn est(stamp: f64, d: f64) -> Estimate {
    let mut e = Estimate::invalid(stamp, DT, EstimatorKind::Foe, Validity::Valid);
    e.foe = Foe {
        x: 160.0,
        y: 120.0,
        valid: true,
        status: FoeStatus::Ok,
    };
    e.divergence_foe = d;
    e.divergence_centre = d;
    e.tau_foe = 2.0 / d;
    e.tau_centre = 2.0 / d;
    e
}

fn invalid(stamp: f64, why: Validity) -> Estimate {
    let mut e = Estimate::invalid(stamp, DT, EstimatorKind::Foe, why);
    e.foe = Foe {
        x: 160.0,
        y: 120.0,
        valid: true,
        status: FoeStatus::Ok,
    };
    e
}

fn assert_zero(c: &Command, state: DockState, reason: Reason) {
    assert_eq!(c.speed, 0.0, "{c:?}");
    assert!(c.speed.to_bits() == 0.0f64.to_bits(), "exactly +0.0: {c:?}");
    assert_eq!(c.state, state, "{c:?}");
    assert_eq!(c.reason, reason, "{c:?}");
}

/// A wall `z` metres ahead of the camera that the robot drives toward at its commanded speed;
/// `frame(f)` moves one interval and returns the supervisor's command for an estimate whose
/// divergence is `f` times the exact one (f = 1: consistent kinematics).
struct World {
    s: Supervisor,
    t: f64,
    z: f64,
}

impl World {
    fn frame(&mut self, factor: f64) -> Command {
        let v = self.s.last_command().speed;
        self.z -= v * DT;
        self.t += DT;
        let d = 2.0 * v / self.z * factor;
        self.s.on_estimate(&est(self.t, d), None)
    }
}

/// A supervisor that has started 5 m from a wall and driven `n` consistent frames.
fn moving_world(p: &Params, n: usize) -> World {
    let mut w = World {
        s: Supervisor::new(config::supervisor(p)),
        t: 10.0,
        z: 5.0,
    };
    w.s.start(w.t);
    for _ in 0..n {
        let c = w.frame(1.0);
        assert_eq!(c.state, DockState::Approaching, "{c:?}");
    }
    assert!(w.s.last_command().speed > p.min_speed);
    w
}

fn moving(p: &Params, n: usize) -> (Supervisor, f64) {
    let w = moving_world(p, n);
    (w.s, w.t)
}

#[test]
fn idle_until_started_then_accelerates_within_limits() {
    let p = Params::default();
    let mut s = Supervisor::new(config::supervisor(&p));
    assert_eq!(s.state(), DockState::Idle);
    let c = s.on_estimate(&est(1.0, 0.0), None);
    assert_zero(&c, DockState::Idle, Reason::NotStarted);
    let c = s.start(1.0);
    assert_eq!(
        (c.state, c.reason, c.speed),
        (DockState::Approaching, Reason::Started, 0.0)
    );
    let mut t = 1.0;
    let mut v_prev = 0.0;
    for _ in 0..200 {
        t += DT;
        let c = s.on_estimate(&est(t, 0.0), None);
        assert_eq!(c.reason, Reason::Tracking);
        assert!(c.speed >= v_prev - 1e-12, "no image expansion: speeds up");
        assert!(c.speed - v_prev <= p.max_accel * DT + 1e-12, "accel limit");
        assert!(c.speed <= p.max_speed);
        v_prev = c.speed;
    }
    assert_eq!(v_prev, p.max_speed);
}

#[test]
fn stop_and_start_from_any_state() {
    let p = Params::default();
    let (mut s, t) = moving(&p, 30);
    let c = s.stop(t);
    assert_zero(&c, DockState::Idle, Reason::StopRequested);
    let c = s.on_estimate(&est(t + DT, 0.1), None);
    assert_zero(&c, DockState::Idle, Reason::StopRequested);
    // Restart from idle.
    let c = s.start(t + 2.0 * DT);
    assert_eq!(c.state, DockState::Approaching);
    // Abort (stale), then restart from aborted, then stop.
    let c = s.on_tick(t + 10.0).expect("stale");
    assert_zero(&c, DockState::Aborted, Reason::StaleImage);
    assert!(s.on_tick(t + 11.0).is_none(), "only once");
    let c = s.start(t + 12.0);
    assert_eq!(c.state, DockState::Approaching);
    let c = s.on_estimate(&est(t + 12.0 + DT, 0.1), None);
    assert_eq!(c.state, DockState::Approaching);
    let c = s.stop(t + 13.0);
    assert_zero(&c, DockState::Idle, Reason::StopRequested);
}

#[test]
fn start_uses_measured_speed_when_odometry_was_seen() {
    let p = Params::default();
    let mut s = Supervisor::new(config::supervisor(&p));
    s.on_estimate(&est(1.0, 0.1), Some(0.3));
    let c = s.start(1.0);
    assert_eq!(c.speed, 0.3);
}

#[test]
fn watchdog_aborts_on_stale_images() {
    let p = Params::default();
    let (mut s, t) = moving(&p, 10);
    assert!(s.on_tick(t + 0.5 * p.watchdog_timeout).is_none());
    let c = s.on_tick(t + 1.01 * p.watchdog_timeout).unwrap();
    assert_zero(&c, DockState::Aborted, Reason::StaleImage);
    assert_eq!(s.last_command().speed, 0.0);
    // Also without any frame since start.
    let mut s = Supervisor::new(config::supervisor(&p));
    s.start(5.0);
    assert!(s.on_tick(5.0 + 0.9 * p.watchdog_timeout).is_none());
    assert_zero(
        &s.on_tick(5.0 + 1.1 * p.watchdog_timeout).unwrap(),
        DockState::Aborted,
        Reason::StaleImage,
    );
    // Not while idle.
    let mut s = Supervisor::new(config::supervisor(&p));
    assert!(s.on_tick(1e6).is_none());
}

fn foe_invalid(t: f64) -> Estimate {
    let mut e = invalid(t, Validity::FoeInvalid);
    e.foe.valid = false;
    e.foe.status = FoeStatus::OutsideImage;
    e
}

/// FOE lost, but the image-centre estimate measured divergence `d` precisely.
fn foe_lost_centre(t: f64, d: f64) -> Estimate {
    let mut e = foe_invalid(t);
    e.validity_centre = Validity::Valid;
    e.divergence_centre = d;
    e.tau_centre = 2.0 / d;
    e.divergence_se_centre = 0.01;
    e
}

#[test]
fn foe_lost_falls_back_to_the_centre_estimate_then_aborts_after_its_budget() {
    // A centre divergence of 2·D_ref 5 m from the wall is also a τ jump (τ·v far below the
    // observer's distance, aborted as implausible_tau after implausible_frames, see
    // tau_jumps_beyond_belief_abort); this test is about the fallback, so jumps may last.
    let p = Params {
        implausible_frames: 1000,
        ..Params::default()
    };
    let (mut s, mut t) = moving(&p, 30);
    let mut v = s.last_command().speed;
    for i in 1..p.foe_lost_frames {
        t += DT;
        // A divergence above D_ref: the law (eq. 30) must act on it and brake.
        let c = s.on_estimate(&foe_lost_centre(t, 2.0 * p.divergence_ref), None);
        assert_eq!(
            (c.state, c.reason),
            (DockState::Approaching, Reason::CentreFallback),
            "frame {i}"
        );
        assert!(c.speed < v, "the law acts on the centre divergence");
        v = c.speed;
        if v < p.min_speed {
            break;
        }
    }
    let (mut s, mut t) = moving(&p, 30);
    for _ in 1..p.foe_lost_frames {
        t += DT;
        let c = s.on_estimate(&foe_lost_centre(t, p.divergence_ref), None);
        assert_eq!(c.state, DockState::Approaching);
    }
    t += DT;
    assert_zero(
        &s.on_estimate(&foe_lost_centre(t, p.divergence_ref), None),
        DockState::Aborted,
        Reason::FoeLost,
    );
}

#[test]
fn nothing_measurable_brakes_at_once_and_aborts_after_max_invalid_frames() {
    // FOE lost and no centre estimate either (or one drowned in noise: lens cap).
    let p = Params::default();
    for noisy in [false, true] {
        let (mut s, mut t) = moving(&p, 30);
        let mut v = s.last_command().speed;
        for i in 0..p.max_invalid_frames {
            t += DT;
            let mut e = foe_lost_centre(t, p.divergence_ref);
            if noisy {
                e.divergence_se_centre = 2.0 * p.max_divergence_error * p.divergence_ref;
            } else {
                e.validity_centre = Validity::TooFewVectors;
            }
            let c = s.on_estimate(&e, None);
            assert_eq!(
                (c.state, c.reason),
                (DockState::Approaching, Reason::FoeLost),
                "frame {i}"
            );
            assert!(
                c.speed < v || c.speed == 0.0,
                "brakes: {} after {v}",
                c.speed
            );
            v = c.speed;
        }
        t += DT;
        assert_zero(
            &s.on_estimate(&foe_invalid(t), None),
            DockState::Aborted,
            Reason::FoeLost,
        );
    }
}

#[test]
fn acquisition_from_rest_tolerates_missing_flow_then_times_out() {
    let p = Params::default();
    let mut s = Supervisor::new(config::supervisor(&p));
    let mut t = 0.0;
    s.start(t);
    let mut v_prev = 0.0;
    // At rest there is no flow: FOE invalid for longer than foe_lost_frames, no abort, and the
    // law accelerates open loop (D = 0) within the acceleration limit.
    let n = (p.acquire_timeout / DT) as usize - 2;
    assert!(n as i64 > 2 * p.foe_lost_frames);
    for i in 0..n {
        t += DT;
        let c = s.on_estimate(&foe_lost_centre(t, 0.0), None);
        assert_eq!(
            (c.state, c.reason),
            (DockState::Approaching, Reason::Started),
            "frame {i}"
        );
        assert!(c.speed > v_prev || c.speed == p.max_speed);
        assert!(c.speed - v_prev <= p.max_accel * DT + 1e-12);
        v_prev = c.speed;
    }
    for _ in 0..3 {
        t += DT;
        let c = s.on_estimate(&foe_lost_centre(t, 0.0), None);
        if c.state != DockState::Approaching {
            assert_zero(&c, DockState::Aborted, Reason::FoeLost);
            return;
        }
    }
    panic!("no abort after acquire_timeout");
}

#[test]
fn foe_recovery_resets_the_budget() {
    let p = Params::default();
    let (mut s, mut t) = moving(&p, 30);
    for _ in 0..3 {
        for _ in 0..(p.foe_lost_frames - 1) {
            t += DT;
            assert_eq!(
                s.on_estimate(&foe_lost_centre(t, 0.1), None).state,
                DockState::Approaching
            );
        }
        t += DT;
        assert_eq!(
            s.on_estimate(&est(t, 0.1), None).state,
            DockState::Approaching
        );
    }
}

#[test]
fn invalid_estimates_are_tolerated_while_braking_then_abort() {
    let p = Params::default();
    let (mut s, mut t) = moving(&p, 30);
    let v0 = s.last_command().speed;
    for i in 1..=p.max_invalid_frames {
        t += DT;
        let c = s.on_estimate(&invalid(t, Validity::TooFewVectors), None);
        assert_eq!(
            (c.state, c.reason),
            (DockState::Approaching, Reason::InvalidEstimate)
        );
        let want = (v0 - p.max_decel * DT * i as f64).max(0.0);
        assert!((c.speed - want).abs() < 1e-9);
    }
    // A valid one resets the count.
    t += DT;
    assert_eq!(s.on_estimate(&est(t, 0.1), None).reason, Reason::Tracking);
    for _ in 0..p.max_invalid_frames {
        t += DT;
        assert_eq!(
            s.on_estimate(&invalid(t, Validity::NoDivergence), None)
                .state,
            DockState::Approaching
        );
    }
    t += DT;
    assert_zero(
        &s.on_estimate(&invalid(t, Validity::NoDivergence), None),
        DockState::Aborted,
        Reason::InvalidEstimate,
    );
}

#[test]
fn frame_errors_count_like_invalid_estimates() {
    let p = Params::default();
    for reason in [Reason::BadImage, Reason::NoCameraInfo] {
        let (mut s, mut t) = moving(&p, 30);
        for _ in 0..p.max_invalid_frames {
            t += DT;
            let c = s.on_frame_error(t, reason);
            assert_eq!((c.state, c.reason), (DockState::Approaching, reason));
            assert!(c.speed < p.max_speed);
        }
        t += DT;
        assert_zero(&s.on_frame_error(t, reason), DockState::Aborted, reason);
    }
}

#[test]
fn non_finite_values_abort_immediately() {
    let p = Params::default();
    // NaN odometry.
    let (mut s, t) = moving(&p, 30);
    assert_zero(
        &s.on_estimate(&est(t + DT, 0.1), Some(f64::NAN)),
        DockState::Aborted,
        Reason::NonFinite,
    );
    // The estimator's own verdict.
    let (mut s, t) = moving(&p, 30);
    assert_zero(
        &s.on_estimate(&invalid(t + DT, Validity::NonFinite), None),
        DockState::Aborted,
        Reason::NonFinite,
    );
    // A "valid" estimate with a non-finite interval.
    let (mut s, t) = moving(&p, 30);
    let mut e = est(t + DT, 0.1);
    e.dt = f64::INFINITY;
    assert_zero(
        &s.on_estimate(&e, None),
        DockState::Aborted,
        Reason::NonFinite,
    );
    // A non-finite stamp.
    let (mut s, _) = moving(&p, 30);
    assert_zero(
        &s.on_estimate(&est(f64::NAN, 0.1), None),
        DockState::Aborted,
        Reason::NonFinite,
    );
}

#[test]
fn bad_stamps_abort() {
    let p = Params::default();
    for (label, dt) in [
        ("backwards", -DT),
        ("duplicate", 0.0),
        ("jump", p.watchdog_timeout + 0.01),
    ] {
        let (mut s, t) = moving(&p, 30);
        let c = s.on_estimate(&est(t + dt, 0.1), None);
        assert_zero(&c, DockState::Aborted, Reason::BadStamp);
        let _ = label;
    }
    let (mut s, t) = moving(&p, 30);
    assert_zero(
        &s.on_frame_error(t - 1.0, Reason::BadImage),
        DockState::Aborted,
        Reason::BadStamp,
    );
}

#[test]
fn receding_image_aborts_as_implausible() {
    let p = Params::default();
    let (mut s, mut t) = moving(&p, 30);
    for _ in 1..p.receding_frames {
        t += DT;
        assert_eq!(
            s.on_estimate(&est(t, -0.2), None).state,
            DockState::Approaching
        );
    }
    t += DT;
    assert_zero(
        &s.on_estimate(&est(t, -0.2), None),
        DockState::Aborted,
        Reason::ImplausibleTau,
    );
    // Occasional negative noise does not.
    let mut w = moving_world(&p, 30);
    for i in 0..200 {
        let c = w.frame(if i % 3 == 0 { -0.5 } else { 1.0 });
        assert_eq!(c.state, DockState::Approaching, "frame {i}: {c:?}");
    }
}

#[test]
fn tau_jumps_beyond_belief_abort() {
    let p = Params::default();
    let mut w = moving_world(&p, 60);
    assert!(w.s.standoff_estimate().is_some());
    // A persistent jump (the wall "moves" 10× closer and stays): aborted after
    // implausible_frames frames.
    for i in 1..=p.implausible_frames {
        let c = w.frame(10.0);
        if i < p.implausible_frames {
            assert_eq!(c.state, DockState::Approaching, "frame {i}: {c:?}");
        } else {
            assert_zero(&c, DockState::Aborted, Reason::ImplausibleTau);
        }
    }
    // Wild alternation both ways: aborted too.
    let mut w = moving_world(&p, 60);
    let mut aborted = None;
    for i in 0..p.implausible_frames + 2 {
        let c = w.frame(if i % 2 == 0 { 10.0 } else { 0.1 });
        if c.state == DockState::Aborted {
            aborted = Some((i, c));
            break;
        }
    }
    let (i, c) = aborted.expect("aborted");
    assert_eq!(
        i + 1,
        p.implausible_frames,
        "after implausible_frames jumps"
    );
    assert_zero(&c, DockState::Aborted, Reason::ImplausibleTau);
    // Single outliers are tolerated.
    let mut w = moving_world(&p, 60);
    for i in 0..100 {
        let c = w.frame(if i % 4 == 0 { 5.0 } else { 1.0 });
        assert_eq!(c.state, DockState::Approaching, "frame {i}: {c:?}");
    }
}

#[test]
fn bad_parameters_abort_and_refuse_start() {
    let p = Params::default();
    let (mut s, t) = moving(&p, 30);
    let bad = Params {
        gain: 0.0,
        ..p.clone()
    };
    s.set_config(config::supervisor(&bad));
    assert_eq!(s.state(), DockState::Aborted);
    assert_zero(&s.last_command(), DockState::Aborted, Reason::BadParameters);
    assert_zero(
        &s.on_estimate(&est(t + DT, 0.1), None),
        DockState::Aborted,
        Reason::BadParameters,
    );
    assert_zero(&s.start(t + 1.0), DockState::Aborted, Reason::BadParameters);
    // Out-of-range values (bypassing Params::set) are caught too.
    let mut s = Supervisor::new(config::supervisor(&Params {
        max_speed: -1.0,
        ..p.clone()
    }));
    assert_zero(&s.start(0.0), DockState::Aborted, Reason::BadParameters);
    // Fixed parameters: start works again.
    s.set_config(config::supervisor(&p));
    assert_eq!(s.start(1.0).state, DockState::Approaching);
}

#[test]
fn never_reverses_unless_allowed() {
    let p = Params::default();
    let (mut s, mut t) = moving(&p, 30);
    for _ in 0..30 {
        t += DT;
        let c = s.on_estimate(&est(t, 5.0), None);
        assert!(c.speed >= 0.0);
        if c.state != DockState::Approaching {
            // Braked hard: the stand-off (τ·v small) or the stall fallback ends the approach,
            // with exactly zero.
            assert!(
                matches!(c.reason, Reason::Stalled | Reason::StandoffReached),
                "{c:?}"
            );
            assert_zero(&c, DockState::Docked, c.reason);
            break;
        }
    }
}

/// Ideal closed loop: the "camera" measures the exact divergence 2·v̄/Z of the last interval
/// (v̄ the base's mean speed), the base follows the command with a first-order lag and a
/// one-frame command latency, Δt is jittered. Returns (front distance at rest, reason).
fn ideal_dock(
    p: &Params,
    z0: f64,
    v0: f64,
    odometry: bool,
    tau_noise: f64,
    seed: u64,
) -> (f64, Reason, f64) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let lag = 0.08;
    let mut s = Supervisor::new(config::supervisor(p));
    let mut z = z0; // camera distance
    let mut v = v0; // true speed
    let mut t = 100.0;
    if odometry {
        s.on_estimate(&est(t, 2.0 * v / z), Some(v));
    }
    let mut cmd = s.start(t).speed;
    let mut prev_cmd = cmd;
    let mut min_z = z;
    let step = |z: &mut f64, v: &mut f64, c: f64, h: f64| {
        let n = 10;
        let mut travelled = 0.0;
        for _ in 0..n {
            let hh = h / n as f64;
            let v1 = *v + (c - *v) * hh / lag;
            travelled += 0.5 * (*v + v1) * hh;
            *v = v1;
        }
        *z -= travelled;
        travelled
    };
    for _ in 0..100_000 {
        let dt = DT * rng.random_range(0.85..1.15);
        // Latency: the previous command acts for the first 20 ms of the interval.
        let mut d = step(&mut z, &mut v, prev_cmd, 0.02);
        d += step(&mut z, &mut v, cmd, dt - 0.02);
        min_z = min_z.min(z);
        assert!(z > 0.0, "collision");
        t += dt;
        let vbar = d / dt;
        let noise = 1.0 + tau_noise * (rng.random::<f64>() * 2.0 - 1.0) * 3f64.sqrt();
        let div = 2.0 * vbar / z / noise;
        let c = s.on_estimate(&est(t, div), odometry.then_some(v));
        prev_cmd = cmd;
        cmd = c.speed;
        if c.state != DockState::Approaching {
            assert_eq!(c.speed, 0.0);
            // Latency, then the zero command until at rest.
            step(&mut z, &mut v, prev_cmd, 0.02);
            for _ in 0..100 {
                step(&mut z, &mut v, 0.0, DT);
            }
            return (z - p.camera_front_offset, c.reason, min_z);
        }
    }
    panic!("no stop");
}

#[test]
fn standoff_stop_accuracy_on_the_ideal_model() {
    let p = Params::default();
    let mut worst: f64 = 0.0;
    for (i, &(z0, v0)) in [(1.5, 0.0), (2.0, 0.3), (3.0, 0.0), (3.0, 0.4), (2.5, 0.1)]
        .iter()
        .enumerate()
    {
        for odo in [false, true] {
            let (zs, reason, _) = ideal_dock(&p, z0, v0, odo, 0.0, i as u64);
            assert_eq!(reason, Reason::StandoffReached);
            worst = flow_docking::stats::max_or_nan([worst, (zs - p.standoff_distance).abs()]);
        }
    }
    assert!(
        worst < 0.003,
        "exact divergence: stops within 3 mm of the stand-off (worst {worst})"
    );
    // ±20 % uniform-equivalent τ noise per frame, a camera 3 cm behind the bumper, 8 cm stand-off.
    let p2 = Params {
        camera_front_offset: 0.03,
        standoff_distance: 0.08,
        ..p.clone()
    };
    let mut worst: f64 = 0.0;
    for seed in 0..20 {
        let (zs, reason, _) =
            ideal_dock(&p2, 2.0 + 0.05 * seed as f64, 0.2, seed % 2 == 0, 0.2, seed);
        eprintln!(
            "seed {seed} odometry {} stop {zs:.4} ({reason:?})",
            seed % 2 == 0
        );
        assert_eq!(reason, Reason::StandoffReached);
        worst = flow_docking::stats::max_or_nan([worst, (zs - p2.standoff_distance).abs()]);
    }
    assert!(worst < 0.01, "noisy τ: within 1 cm (worst {worst})");
}

#[test]
fn stall_fallback_without_standoff_stops_before_the_wall() {
    let p = Params {
        standoff_distance: 0.0,
        ..Params::default()
    };
    let (zs, reason, min_z) = ideal_dock(&p, 2.0, 0.0, false, 0.0, 7);
    assert_eq!(reason, Reason::Stalled);
    assert!(zs > 0.0 && min_z > 0.0);
    // The law brakes below min_speed where v ≈ D_ref·Z/2, i.e. Z ≈ 2·min_speed/D_ref.
    let expect = 2.0 * p.min_speed / p.divergence_ref;
    assert!(
        (zs - expect).abs() < 0.5 * expect,
        "stalled at {zs} m, expected about {expect} m"
    );
}

#[test]
fn centre_estimator_is_used_when_selected() {
    let p = Params {
        estimator: "centre".into(),
        ..Params::default()
    };
    let mut s = Supervisor::new(config::supervisor(&p));
    s.start(0.0);
    let (mut t, mut z) = (0.0, 5.0);
    for _ in 0..p.foe_lost_frames + 5 {
        let v = s.last_command().speed;
        z -= v * DT;
        t += DT;
        let mut e = est(t, 2.0 * v / z);
        e.selected = EstimatorKind::Centre;
        e.foe.valid = false;
        e.validity_foe = Validity::FoeInvalid;
        e.divergence_foe = f64::NAN;
        let c = s.on_estimate(&e, None);
        assert_eq!(
            (c.state, c.reason),
            (DockState::Approaching, Reason::Tracking),
            "FOE irrelevant for centre"
        );
    }
}

/// Fuzz finding (`fuzz/regressions/pipeline_frames/nan_stamp_denormal_speed`): `start` at a
/// non-finite time, with the robot already moving, commanded the measured speed stamped NaN
/// (and left the watchdog without a reference). It is refused now: zero, aborted (bad_stamp).
#[test]
fn start_at_a_non_finite_time_is_refused() {
    let p = Params::default();
    for now in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut s = Supervisor::new(config::supervisor(&p));
        // Idle frames with odometry: the robot is moving at 0.2 m/s before the start.
        for i in 0..3 {
            s.on_estimate(&est(1.0 + i as f64 * DT, 0.1), Some(0.2));
        }
        let c = s.start(now);
        assert_eq!(c.speed, 0.0, "{c:?}");
        assert_eq!((c.state, c.reason), (DockState::Aborted, Reason::BadStamp));
        // A later start at a good time works (from the measured speed).
        let c = s.start(2.0);
        assert_eq!(
            (c.state, c.reason),
            (DockState::Approaching, Reason::Started)
        );
        assert!(c.stamp == 2.0 && c.speed > 0.0, "{c:?}");
    }
}

/// A field-selected estimate: the whole-field fit measured `field` (None: it found no plane),
/// the FOE estimate `foe`, the centre estimate `centre` (divergences in 1/s, None: invalid).
fn field_est(t: f64, field: Option<f64>, foe: Option<f64>, centre: Option<f64>) -> Estimate {
    let mut e = invalid(t, Validity::Valid);
    e.selected = EstimatorKind::Field;
    match field {
        Some(d) => {
            e.field.validity = Validity::Valid;
            e.field.divergence = d;
            e.field.tau = 2.0 / d;
            e.field.divergence_se = 0.01;
        }
        None => e.field.validity = Validity::NoDivergence,
    }
    match foe {
        Some(d) => {
            e.validity_foe = Validity::Valid;
            e.divergence_foe = d;
            e.tau_foe = 2.0 / d;
            e.divergence_se_foe = 0.01;
        }
        None => {
            e.validity_foe = Validity::FoeInvalid;
            e.foe.valid = false;
        }
    }
    match centre {
        Some(d) => {
            e.validity_centre = Validity::Valid;
            e.divergence_centre = d;
            e.tau_centre = 2.0 / d;
            e.divergence_se_centre = 0.01;
        }
        None => e.validity_centre = Validity::NoDivergence,
    }
    e
}

#[test]
fn field_estimator_falls_back_to_foe_then_centre_and_says_which_tau_it_acted_on() {
    use flow_docking::control::TauSource;
    let p = Params {
        implausible_frames: 1000,
        ..Params::default()
    };
    let (mut s, mut t) = moving(&p, 30);
    let d = p.divergence_ref;
    // Field valid: tracking on it, even when the others disagree.
    t += DT;
    let c = s.on_estimate(&field_est(t, Some(d), Some(2.0 * d), Some(3.0 * d)), None);
    assert_eq!(
        (c.reason, c.tau_source),
        (Reason::Tracking, TauSource::Field)
    );
    assert_eq!(c.tau, 2.0 / d, "the τ acted on is the field's");
    // No plane: the FOE estimate stands in.
    t += DT;
    let c = s.on_estimate(&field_est(t, None, Some(1.1 * d), Some(3.0 * d)), None);
    assert_eq!(
        (c.reason, c.tau_source),
        (Reason::FoeFallback, TauSource::Foe)
    );
    assert_eq!(c.tau, 2.0 / (1.1 * d));
    // Neither: the centre.
    t += DT;
    let c = s.on_estimate(&field_est(t, None, None, Some(1.2 * d)), None);
    assert_eq!(
        (c.reason, c.tau_source),
        (Reason::CentreFallback, TauSource::Centre)
    );
    assert_eq!(c.tau, 2.0 / (1.2 * d));
    // None of the three: braking, no τ, and after the budget an abort (estimation lost).
    let mut last = c;
    for _ in 0..=p.max_invalid_frames {
        t += DT;
        last = s.on_estimate(&field_est(t, None, None, None), None);
        if last.state != DockState::Approaching {
            break;
        }
        assert_eq!(last.tau_source, TauSource::None);
        assert!(last.tau.is_nan());
    }
    assert_zero(&last, DockState::Aborted, Reason::InvalidEstimate);
    // A lost field counts against the same budget as a lost FOE (foe_lost_frames).
    let (mut s, mut t) = moving(&p, 30);
    for i in 1..p.foe_lost_frames {
        t += DT;
        let c = s.on_estimate(&field_est(t, None, Some(d), None), None);
        assert_eq!(c.reason, Reason::FoeFallback, "frame {i}");
    }
    t += DT;
    assert_zero(
        &s.on_estimate(&field_est(t, None, Some(d), None), None),
        DockState::Aborted,
        Reason::InvalidEstimate,
    );
}
