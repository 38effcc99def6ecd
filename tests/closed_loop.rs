//! Closed-loop docking with the full rendered pipeline (renderer → Pipeline::on_frame →
//! vehicle), a few randomized trials: no collision, stop within tolerance of the stand-off.

use flow_docking::params::Params;
use flow_docking::sim::simulate_cmd::{RenderedWall, run_batch};
use flow_docking::sim::trials::{Summary, TrialConfig, WallRenderer};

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

#[test]
fn rendered_trials_dock_without_collision_at_the_standoff() {
    let params = Params::default();
    let cfg = TrialConfig {
        start_distance: (1.5, 2.0),
        max_time: 40.0,
        ..TrialConfig::default()
    };
    let s = batch(&params, &cfg, 3, 11);
    assert_eq!(s.collisions, 0, "{:?}", s.per_trial);
    assert_eq!(s.docked, s.trials, "{:?}", s.per_trial);
    // Achieved (seed 11): stops 4.13, 6.64 and 4.82 cm for a 5 cm stand-off (100 trials of
    // `simulate`: σ ≈ 0.7 cm, see the README). Asserted: every stop within ±2 cm of the
    // stand-off (about 3σ), and their mean within ±1 cm.
    let tol = 0.02;
    for t in &s.per_trial {
        assert!(
            (t.stop_distance_m - params.standoff_distance).abs() <= tol,
            "trial {} stopped at {:.4} m, requested {:.3} m ± {tol}",
            t.index,
            t.stop_distance_m,
            params.standoff_distance
        );
    }
    let mean =
        s.per_trial.iter().map(|t| t.stop_distance_m).sum::<f64>() / s.per_trial.len() as f64;
    assert!(
        (mean - params.standoff_distance).abs() <= 0.01,
        "mean stop {mean:.4} m, requested {:.3} m",
        params.standoff_distance
    );
}
