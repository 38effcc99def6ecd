//! `simulate --sweep`: a sweep's per-setting results are those of separate `simulate` runs
//! with the same settings and seed, the recommendation follows the stated criterion, and the
//! files it writes load (the recommended YAML as a params file).

use clap::Parser;
use flow_docking::app::simulate::{SimulateArgs, run, run_sweep};
use flow_docking::params::Params;
use flow_docking::sim::sweep::{self, SettingResult};
use flow_docking::sim::wall::default_renderer;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: SimulateArgs,
}

fn args(line: &str) -> SimulateArgs {
    let words = std::iter::once("simulate").chain(line.split_whitespace());
    Cli::try_parse_from(words).expect("simulate options").args
}

/// Everything but the wall time, which differs from run to run.
fn same(a: &SettingResult, b: &SettingResult) -> bool {
    let eq = |x: f64, y: f64| x == y || (x.is_nan() && y.is_nan());
    a.trials == b.trials
        && a.docked == b.docked
        && a.collisions == b.collisions
        && a.aborted == b.aborted
        && a.abort_reasons == b.abort_reasons
        && a.timeouts == b.timeouts
        && eq(a.stop_error_mean_m, b.stop_error_mean_m)
        && eq(a.stop_error_std_m, b.stop_error_std_m)
        && eq(a.stop_error_worst_m, b.stop_error_worst_m)
        && eq(a.time_to_dock_mean_s, b.time_to_dock_mean_s)
        && eq(a.peak_speed_mps, b.peak_speed_mps)
        && eq(a.peak_decel_mps2, b.peak_decel_mps2)
        && eq(a.limited_share, b.limited_share)
}

#[test]
fn sweep_equals_separate_runs_and_recommends_by_the_criterion() {
    let out = std::env::temp_dir().join(format!("flow_docking_sweep_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // A base with a 0.08 m/s deadband, swept over the gain and the node's min_drive_speed.
    let common = "--trials 3 --seed 11 --jobs 2 --deadband 0.08";
    let mut sweep_args = args(&format!(
        "{common} --sweep gain=0.3,0.5 --sweep min_drive_speed=0:0.1:0.1 --sweep-out {}",
        out.display()
    ));
    sweep_args.sweep_out = Some(out.clone());
    let report = run_sweep(&sweep_args, &default_renderer).expect("sweep");
    assert_eq!(report.settings.len(), 4);
    let labels: Vec<String> = report.settings.iter().map(|s| s.label()).collect();
    assert_eq!(
        labels,
        [
            "gain=0.3, min_drive_speed=0",
            "gain=0.3, min_drive_speed=0.1",
            "gain=0.5, min_drive_speed=0",
            "gain=0.5, min_drive_speed=0.1"
        ]
    );
    // Two of the settings again as separate runs.
    for (i, extra) in [
        (1usize, "-p gain:=0.3 -p min_drive_speed:=0.1"),
        (2, "-p gain:=0.5"),
    ] {
        let summary = run(&args(&format!("{common} {extra}")), &default_renderer).expect("run");
        let alone = SettingResult::of(report.settings[i].setting.clone(), &summary);
        println!(
            "setting {}: sweep {:?}\n  alone {:?}",
            labels[i], report.settings[i], alone
        );
        assert!(same(&report.settings[i], &alone), "{} differs", labels[i]);
    }
    // And the defaults row is `simulate` without the sweep.
    let summary = run(&args(common), &default_renderer).expect("run");
    assert!(same(
        &report.defaults_result,
        &SettingResult::of(Vec::new(), &summary)
    ));
    for s in &report.settings {
        println!(
            "{:<32} docked {} failures {} worst {:.1} mm time {:.2} s",
            s.label(),
            s.docked,
            s.failures(),
            s.stop_error_worst_m * 1e3,
            s.time_to_dock_mean_s
        );
    }
    // The recommendation follows the criterion: it qualifies, its worst stop error is within
    // 1 mm of the smallest among the qualifying, and none of those within it is faster.
    if let Some(r) = report.recommended {
        let best = &report.settings[r];
        assert!(best.qualifies());
        let q: Vec<&SettingResult> = report.settings.iter().filter(|s| s.qualifies()).collect();
        let e_min = q
            .iter()
            .map(|s| s.stop_error_worst_m)
            .fold(f64::INFINITY, f64::min);
        assert!(best.stop_error_worst_m <= e_min + sweep::TIE_M);
        for s in q
            .iter()
            .filter(|s| s.stop_error_worst_m <= e_min + sweep::TIE_M)
        {
            assert!(
                s.time_to_dock_mean_s >= best.time_to_dock_mean_s,
                "{} is as precise and faster than the recommended {}",
                s.label(),
                best.label()
            );
        }
        // The YAML loads as a params file and carries the setting's parameters.
        let yaml = std::fs::read_to_string(out.join("recommended.yaml")).expect("yaml");
        let mut p = Params::default();
        p.apply_yaml(&yaml, "flow_docking", "/").expect("loads");
        let gain: f64 = best.setting[0].1.parse().unwrap();
        assert_eq!(p.gain, gain);
        let min_drive: f64 = best.setting[1].1.parse().unwrap();
        assert_eq!(p.min_drive_speed, min_drive);
    } else {
        assert!(report.settings.iter().all(|s| !s.qualifies()));
    }
    for f in [
        "sweep.csv",
        "sweep.json",
        "heatmap_stop_error.png",
        "heatmap_time_to_dock.png",
        "traces_defaults.png",
    ] {
        let len = std::fs::metadata(out.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 100, "{f}: {len} bytes");
    }
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 4 + 1,
        "header, 4 settings, defaults"
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_sweeps_are_refused_before_any_trial() {
    for (line, why) in [
        ("--sweep gian=0.1,0.2", "neither a parameter"),
        ("--sweep gain=0.1:0.05:0.01", "start ≤ stop"),
        ("--sweep gain=-1,0.2", "gain"),
        ("--sweep deadband=x", "not a number"),
        ("--sweep gain=0.1 --sweep gain=0.2", "twice"),
        ("--sweep deadband=2", "--deadband"),
    ] {
        let a = args(&format!("--trials 1 {line}"));
        let err = match run_sweep(&a, &default_renderer) {
            Ok(_) => panic!("{line}: accepted"),
            Err(e) => format!("{e:#}"),
        };
        println!("{line}: {err}");
        assert!(err.contains(why), "{line}: {err}");
    }
}
