//! Closed-loop docking with the full rendered pipeline (renderer → Pipeline::on_frame →
//! vehicle), a few randomized trials: no collision, stop within tolerance of the stand-off.

use flow_docking::app::simulate::run_batch;
use flow_docking::params::Params;
use flow_docking::sim::trials::{Summary, TrialConfig, WallRenderer};
use flow_docking::sim::wall::RenderedWall;

fn batch(params: &Params, cfg: &TrialConfig, n: usize, seed: u64) -> Summary {
    let k = cfg.camera;
    let make = move || -> anyhow::Result<Box<dyn WallRenderer>> {
        Ok(Box::new(RenderedWall::new(&k, 3, 1)?))
    };
    let pb = indicatif::ProgressBar::hidden();
    let t0 = std::time::Instant::now();
    let results = run_batch(params, cfg, n, seed, 2, &make, &pb).unwrap();
    for r in &results {
        eprintln!(
            "trial {} start {:.2} m at {:.2} m/s: {:?} ({}) stop {:.4} m (estimate {:?}) after {:.1} s",
            r.index,
            r.start_distance,
            r.start_speed,
            r.outcome,
            r.reason.as_str(),
            r.stop_distance,
            r.stop_estimate,
            r.time_to_dock
        );
        // The recorded profile is the closed loop: the robot only ever approaches (no
        // reversing) and never touches the wall.
        assert!(
            r.profile
                .iter()
                .all(|s| s.command >= 0.0 && s.front_distance > 0.0)
        );
    }
    Summary::of(params, &results, t0.elapsed().as_secs_f64())
}

fn std_of(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() as f64 - 1.0)).sqrt()
}

/// The first 20 trials of `flow_docking simulate --seed 1` with the defaults (the README's
/// 100-trial batch: 100/100 docked, stop range 4.75 ± 0.17 cm along the heading, 99/100 within
/// ±1 cm, the nearer bumper corner 4.28 ± 0.37 cm, for the 5 cm stand-off; the whole-field
/// estimator).
#[test]
fn twenty_rendered_trials_dock_at_the_standoff() {
    let params = Params::default();
    let cfg = TrialConfig::default();
    let s = batch(&params, &cfg, 20, 1);
    assert_eq!(s.collisions, 0, "{:?}", s.per_trial);
    assert_eq!(s.docked, s.trials, "{:?}", s.per_trial);
    let ranges: Vec<f64> = s.per_trial.iter().map(|t| t.stop_range_m).collect();
    let corners: Vec<f64> = s.per_trial.iter().map(|t| t.stop_distance_m).collect();
    assert!(ranges.iter().chain(&corners).all(|z| z.is_finite()));
    let mean = ranges.iter().sum::<f64>() / ranges.len() as f64;
    let (sd, sdc) = (std_of(&ranges), std_of(&corners));
    eprintln!(
        "20 trials: stop range mean {:.4} m, σ {:.4} m; corner σ {sdc:.4} m",
        mean, sd
    );
    // Every stop along the heading within ±1 cm of the stand-off (achieved 20/20; 99/100 in
    // the batch), the mean within ±0.5 cm (achieved −0.25 cm), the spread at most ~2× the
    // achieved (0.17 cm); the nearer corner (closer by half the bumper × tan heading) within
    // ±2 cm and σ ≤ 0.7 cm (achieved 0.37 cm; the FOE estimator's 0.69 cm).
    for t in &s.per_trial {
        assert!(
            (t.stop_range_m - params.standoff_distance).abs() <= 0.01,
            "trial {} stopped {:.4} m along the heading",
            t.index,
            t.stop_range_m
        );
        assert!(
            (t.stop_distance_m - params.standoff_distance).abs() <= 0.02,
            "trial {} corner {:.4} m",
            t.index,
            t.stop_distance_m
        );
    }
    assert!(
        (mean - params.standoff_distance).abs() <= 0.005,
        "mean {mean}"
    );
    assert!(sd <= 0.0035 && sdc <= 0.007, "spread {sd} / {sdc}");
}

/// `simulate --harsh` (wall slanted 10°, heading up to 5°, rotation disturbances ×5, a grass
/// wall, image noise 3, stand-off 0.15 m), the first 12 trials (trial 10 once stopped 1.8 m
/// from the wall on a single early τ: the observer now needs 3): docked without collision
/// within ±1.5 cm along the heading. (README: 30 trials, field 30/30, 14.99 ± 0.34 cm, all
/// within ±1 cm; FOE 28/30 with 2 foe_lost aborts; centre 30/30.)
#[test]
fn harsh_world_trials_dock() {
    let args = flow_docking::app::simulate::SimulateArgs::harsh_for_tests(12, 2);
    let s =
        flow_docking::app::simulate::run(&args, &|| -> anyhow::Result<Box<dyn WallRenderer>> {
            unreachable!("the harsh world builds its own renderer")
        })
        .unwrap();
    assert_eq!(s.collisions, 0, "{:?}", s.per_trial);
    assert_eq!(s.docked, s.trials, "{:?}", s.per_trial);
    for t in &s.per_trial {
        assert!(
            (t.stop_range_m - 0.15).abs() <= 0.015,
            "trial {} stopped {:.4} m along the heading for 0.15 m",
            t.index,
            t.stop_range_m
        );
    }
}

/// A base with a 0.08 m/s motor deadband (README "Tuning"): without `min_drive_speed` the law's
/// slow final approach stalls the base, the odometer (no odometry) counts travel that never
/// happens and the approaches end far off the stand-off or at the wall; with
/// `min_drive_speed` 0.1 every trial docks within ±1 cm along the heading.
#[test]
fn deadband_base_docks_with_min_drive_speed() {
    let run = |extra: &str| {
        let mut args = flow_docking::app::simulate::SimulateArgs::harsh_for_tests(6, 2);
        args.harsh = false;
        args.seed = 11;
        args.deadband = 0.08;
        if !extra.is_empty() {
            args.param.push(extra.to_string());
        }
        flow_docking::app::simulate::run(&args, &flow_docking::sim::wall::default_renderer).unwrap()
    };
    let with = run("min_drive_speed:=0.1");
    eprintln!(
        "deadband 0.08, min_drive_speed 0.1: {:?}",
        with.stop_range_m
    );
    assert_eq!(with.collisions, 0, "{:?}", with.per_trial);
    assert_eq!(with.docked, with.trials, "{:?}", with.per_trial);
    for t in &with.per_trial {
        assert!(
            (t.stop_range_m - 0.05).abs() <= 0.01,
            "trial {} stopped {:.4} m along the heading",
            t.index,
            t.stop_range_m
        );
    }
    let without = run("");
    let good = without
        .per_trial
        .iter()
        .filter(|t| {
            t.outcome == flow_docking::sim::trials::Outcome::Docked
                && (t.stop_range_m - 0.05).abs() <= 0.01
        })
        .count();
    eprintln!(
        "deadband 0.08 without min_drive_speed: {} collisions, {good} of {} within 1 cm",
        without.collisions, without.trials
    );
    assert!(
        good < without.trials,
        "the deadband no longer hurts without min_drive_speed: the README's claim is stale"
    );
}
