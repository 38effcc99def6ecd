//! `flow_docking simulate`: randomized closed-loop docking trials with the full rendered
//! pipeline, a JSON report and the Fig. 7 plot.

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use crate::params::{ParamValue, Params};
use crate::sim::trials::{Summary, TrialConfig, TrialResult, WallRenderer, run_trial, trial_seed};
use crate::sim::wall::{RenderedWall, texture_kind};

/// Command-line options of `simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Number of randomized trials.
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// Seed of the batch (trial i uses a seed derived from it).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the summary and per-trial results as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Draw the Fig. 7 plot (PNG or SVG by extension).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Estimator the controller acts on (overrides the parameter).
    #[arg(long, value_parser = ["field", "foe", "centre", "center"])]
    pub estimator: Option<String>,
    /// ROS 2 parameters file applied before the run.
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Single parameters, `name:=value` (repeatable), applied after the file.
    #[arg(short = 'p', long = "param")]
    pub param: Vec<String>,
    /// Give the simulated robot odometry (measured speed, 2 % noise) for the stand-off.
    #[arg(long)]
    pub odometry: bool,
    /// Image noise (grey levels, 1σ; default 2, with --harsh 3).
    #[arg(long)]
    pub image_noise: Option<f64>,
    /// Frame rate of the simulated camera (1/s).
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Worker threads (trials run independently; 1 = the one-core figure).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Include every trial's full per-frame record (estimates, commands, poses) in the JSON.
    #[arg(long)]
    pub profiles: bool,
    /// Slant of the wall (degrees, yaw of its normal; 0 = fronto-parallel). The stand-off is
    /// then measured along the heading from the bumper's centre (`stop_range_m`); the bumper's
    /// nearer corner is closer by half its width × tan(slant).
    /// Default 0, with --harsh 10.
    #[arg(long, allow_hyphen_values = true)]
    pub wall_slant: Option<f64>,
    /// Texture of the wall: mottled (default), bricks, grass (--harsh), bush, gravel, fine_noise.
    #[arg(long)]
    pub texture: Option<String>,
    /// Largest heading offset from the wall's normal at the start (degrees; default 3, with
    /// --harsh 5).
    #[arg(long)]
    pub heading: Option<f64>,
    /// Scale of the vehicle's rotation disturbances: yaw wobble and random walk, bumps in
    /// pitch and roll (default 1, with --harsh 5).
    #[arg(long)]
    pub jitter: Option<f64>,
    /// A harsher world: wall slanted 10°, heading up to 5°, rotation disturbances ×5, a grass
    /// wall (less texture), image noise σ 3, stand-off 0.15 m (explicit options still win).
    #[arg(long)]
    pub harsh: bool,
    /// Motor deadband of the simulated base (m/s): smaller commands do not move it (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub deadband: f64,
    /// Static friction of the simulated base as its breakaway command from rest (m/s, 0: none).
    #[arg(long, default_value_t = 0.0)]
    pub static_friction: f64,
    /// Speed lag time constant of the simulated base (s; default 0.08).
    #[arg(long)]
    pub base_lag: Option<f64>,
    /// Start distance range of the camera from the wall, `MIN:MAX` (m; default 1.5:3).
    #[arg(long)]
    pub start_distance: Option<String>,
    /// Sweep a parameter or world option: `NAME=a,b,c` or `NAME=start:stop:step` (repeatable:
    /// the grid of all combinations). Every setting runs the same trials (same seeds).
    #[arg(long = "sweep")]
    pub sweep: Vec<String>,
    /// Directory for the sweep's table (CSV, JSON), heat maps, traces and recommended YAML.
    #[arg(long)]
    pub sweep_out: Option<PathBuf>,
}

impl SimulateArgs {
    /// `simulate --harsh --trials n --jobs j` with every other option at its default (tests).
    pub fn harsh_for_tests(trials: usize, jobs: usize) -> Self {
        Self {
            trials,
            seed: 2,
            json: None,
            plot: None,
            estimator: None,
            params_file: None,
            param: Vec::new(),
            odometry: false,
            image_noise: None,
            fps: 30.0,
            jobs,
            profiles: false,
            wall_slant: None,
            texture: None,
            heading: None,
            jitter: None,
            harsh: true,
            deadband: 0.0,
            static_friction: 0.0,
            base_lag: None,
            start_distance: None,
            sweep: Vec::new(),
            sweep_out: None,
        }
    }

    fn or_harsh<T: Copy>(&self, v: Option<T>, default: T, harsh: T) -> T {
        v.unwrap_or(if self.harsh { harsh } else { default })
    }
}

/// Parameters for a run: defaults (with --harsh: stand-off 0.15 m), then the file, then `-p`,
/// then `--estimator`.
pub fn build_params(args: &SimulateArgs) -> anyhow::Result<Params> {
    let mut p = Params::default();
    if args.harsh {
        p.standoff_distance = 0.15;
    }
    // The node's parser and rules (crate::ros::args): the file, then each -p in order;
    // unknown keys warned (a near miss named) and ignored; bad values refused.
    let mut ros = vec!["--ros-args".to_string()];
    if let Some(f) = &args.params_file {
        ros.extend(["--params-file".to_string(), f.display().to_string()]);
    }
    for kv in &args.param {
        ros.extend(["-p".to_string(), kv.clone()]);
    }
    let parsed = crate::ros::args::RosArgs::parse(&ros, &|_| None, p)?;
    for n in &parsed.notes {
        log::warn!("{n}");
    }
    let mut p = parsed.params;
    if let Some(e) = &args.estimator {
        let e = if e == "center" { "centre" } else { e.as_str() };
        p.set("estimator", &ParamValue::Str(e.to_string()))?;
    }
    Ok(p)
}

/// Runs the batch; `make_renderer` builds one renderer per worker.
pub fn run_batch(
    params: &Params,
    cfg: &TrialConfig,
    trials: usize,
    seed: u64,
    jobs: usize,
    make_renderer: &(dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync),
    progress: &ProgressBar,
) -> anyhow::Result<Vec<TrialResult>> {
    let jobs = jobs.clamp(1, trials.max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::with_capacity(trials));
    std::thread::scope(|s| -> anyhow::Result<()> {
        let mut handles = Vec::new();
        for _ in 0..jobs {
            handles.push(s.spawn(|| -> anyhow::Result<()> {
                let mut renderer = make_renderer()?;
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= trials {
                        return Ok(());
                    }
                    let r = run_trial(params, cfg, i, trial_seed(seed, i), renderer.as_mut())?;
                    progress.set_message(format!(
                        "trial {i}: {:?} ({}) stop {:.3} m",
                        r.outcome,
                        r.reason.as_str(),
                        r.stop_distance
                    ));
                    progress.inc(1);
                    results
                        .lock()
                        .map_err(|_| anyhow::anyhow!("poisoned"))?
                        .push(r);
                }
            }));
        }
        for h in handles {
            h.join()
                .map_err(|_| anyhow::anyhow!("a trial thread panicked"))??;
        }
        Ok(())
    })?;
    let mut v = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("poisoned"))?;
    v.sort_by_key(|r| r.index);
    Ok(v)
}

/// A ready batch: the parameters, the world and the renderer factory of one `simulate` run.
pub struct Prepared<'a> {
    pub params: Params,
    pub cfg: TrialConfig,
    pub make_renderer: Box<dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync + 'a>,
}

/// The parameters and world `args` describe (`default_renderer` when the wall is the default
/// one); every option is checked here, before any trial runs.
pub fn prepare<'a>(
    args: &SimulateArgs,
    default_renderer: &'a (dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync),
) -> anyhow::Result<Prepared<'a>> {
    let params = build_params(args)?;
    let mut cfg = TrialConfig {
        image_noise: args.or_harsh(args.image_noise, 2.0, 3.0),
        fps: args.fps,
        ..TrialConfig::default()
    };
    if !(cfg.image_noise.is_finite() && (0.0..=100.0).contains(&cfg.image_noise)) {
        anyhow::bail!("--image-noise must be in [0, 100], got {}", cfg.image_noise);
    }
    if !(cfg.fps.is_finite() && (1.0..=1000.0).contains(&cfg.fps)) {
        anyhow::bail!("--fps must be in [1, 1000], got {}", cfg.fps);
    }
    if args.odometry {
        cfg.vehicle.odometry = Some((0.02, 0.002));
    }
    let slant = args.or_harsh(args.wall_slant, 0.0, 10.0);
    if !(slant.is_finite() && slant.abs() < 60.0) {
        anyhow::bail!("--wall-slant must be within ±60°, got {slant}");
    }
    cfg.vehicle.wall_slant = slant.to_radians();
    let heading = args.or_harsh(args.heading, 3.0, 5.0);
    if !(heading.is_finite() && (0.0..45.0).contains(&heading)) {
        anyhow::bail!("--heading must be in [0, 45)°, got {heading}");
    }
    cfg.heading = heading.to_radians();
    let jitter = args.or_harsh(args.jitter, 1.0, 5.0);
    if !(jitter.is_finite() && (0.0..=20.0).contains(&jitter)) {
        anyhow::bail!("--jitter must be in [0, 20], got {jitter}");
    }
    for (name, v) in [
        ("--deadband", args.deadband),
        ("--static-friction", args.static_friction),
    ] {
        if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
            anyhow::bail!("{name} must be in [0, 1] m/s, got {v}");
        }
    }
    if let Some(lag) = args.base_lag {
        if !(lag.is_finite() && (0.0..=5.0).contains(&lag)) {
            anyhow::bail!("--base-lag must be in [0, 5] s, got {lag}");
        }
        cfg.vehicle.lag = lag;
    }
    if let Some(range) = &args.start_distance {
        let bad = || {
            anyhow::anyhow!("--start-distance expects MIN:MAX in metres (0.2..50), got {range:?}")
        };
        let (a, b) = range.split_once(':').ok_or_else(bad)?;
        let (a, b): (f64, f64) = (
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        );
        if !(a.is_finite() && b.is_finite() && 0.2 <= a && a <= b && b <= 50.0) {
            return Err(bad());
        }
        cfg.start_distance = (a, b);
    }
    let v = &mut cfg.vehicle;
    v.deadband = args.deadband;
    v.static_friction = args.static_friction;
    v.yaw_amplitude *= jitter;
    v.yaw_noise *= jitter;
    v.bump_pitch *= jitter;
    v.bump_roll *= jitter;
    let texture = match (&args.texture, args.harsh) {
        (Some(t), _) => Some(t.clone()),
        (None, true) => Some("grass".to_string()),
        (None, false) => None,
    };
    let make_renderer: Box<dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync + 'a> =
        if slant != 0.0 || texture.is_some() {
            let slant = cfg.vehicle.wall_slant;
            let k = cfg.camera;
            let kind = match texture.as_deref() {
                None | Some("mottled") => crate::sim::texture::ProceduralKind::Mottled,
                Some(name) => texture_kind(name)?,
            };
            Box::new(move || -> anyhow::Result<Box<dyn WallRenderer>> {
                Ok(Box::new(RenderedWall::with(&k, 7, 1, slant, kind.clone())?))
            })
        } else {
            Box::new(default_renderer)
        };
    Ok(Prepared {
        params,
        cfg,
        make_renderer,
    })
}

fn progress_bar(n: usize) -> ProgressBar {
    let pb = ProgressBar::new(n as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} (ETA {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// The `simulate` subcommand (a sweep when `--sweep` is given).
pub fn run(
    args: &SimulateArgs,
    make_renderer: &(dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync),
) -> anyhow::Result<Summary> {
    if !args.sweep.is_empty() {
        let report = run_sweep(args, make_renderer)?;
        return Ok(report.defaults);
    }
    let prep = prepare(args, make_renderer)?;
    let (params, cfg) = (&prep.params, &prep.cfg);
    let pb = progress_bar(args.trials);
    let t0 = Instant::now();
    let results = run_batch(
        params,
        cfg,
        args.trials,
        args.seed,
        args.jobs,
        &*prep.make_renderer,
        &pb,
    )?;
    let wall = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let summary = Summary::of(params, &results, wall);
    print_summary(&summary, &results);
    if let Some(path) = &args.json {
        let mut v = serde_json::to_value(&summary)?;
        if args.profiles {
            v["profiles"] =
                serde_json::to_value(results.iter().map(|r| &r.profile).collect::<Vec<_>>())?;
        }
        v["config"] = serde_json::to_value(cfg)?;
        std::fs::write(path, serde_json::to_string_pretty(&v)?)?;
        log::info!("wrote {}", path.display());
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "Simulated docking, {} estimator: {} trials, {} docked, {} collisions, {} aborted",
            params.estimator, summary.trials, summary.docked, summary.collisions, summary.aborted
        );
        crate::plot::fig7::write_fig7(path, params, &fig7_trials(&results), cfg.fps, &title)?;
        log::info!("wrote {}", path.display());
    }
    Ok(summary)
}

/// `args` with one sweep setting applied: world options set, parameters appended as `-p`
/// (after the file and any `-p` of the command line, so the setting wins).
pub fn with_setting(
    args: &SimulateArgs,
    setting: &[(String, String)],
) -> anyhow::Result<SimulateArgs> {
    let mut a = args.clone();
    a.sweep.clear();
    a.sweep_out = None;
    a.json = None;
    a.plot = None;
    for (name, value) in setting {
        let num = || -> anyhow::Result<f64> {
            value
                .parse::<f64>()
                .map_err(|_| anyhow::anyhow!("--sweep {name}: {value:?} is not a number"))
        };
        match name.as_str() {
            "deadband" => a.deadband = num()?,
            "static_friction" => a.static_friction = num()?,
            "image_noise" => a.image_noise = Some(num()?),
            "wall_slant" => a.wall_slant = Some(num()?),
            "heading" => a.heading = Some(num()?),
            "jitter" => a.jitter = Some(num()?),
            "fps" => a.fps = num()?,
            "base_lag" => a.base_lag = Some(num()?),
            _ if Params::spec(name).is_some() => a.param.push(format!("{name}:={value}")),
            _ => anyhow::bail!(
                "--sweep {name}: neither a parameter of the node nor a world option ({})",
                crate::sim::sweep::WORLD_KEYS.join(", ")
            ),
        }
    }
    Ok(a)
}

/// What a sweep measured: every setting in grid order, and the defaults (the command line
/// without the sweep) over the same trials.
pub struct SweepReport {
    pub axes: Vec<crate::sim::sweep::Axis>,
    pub settings: Vec<crate::sim::sweep::SettingResult>,
    pub defaults: Summary,
    pub defaults_result: crate::sim::sweep::SettingResult,
    pub recommended: Option<usize>,
    pub worst: Option<usize>,
    pub wall_time_s: f64,
}

/// Runs the sweep `args.sweep` (module `sim::sweep`): all settings checked first, then each
/// one's batch over the same seeds, with one progress bar and ETA over all trials.
pub fn run_sweep(
    args: &SimulateArgs,
    make_renderer: &(dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync),
) -> anyhow::Result<SweepReport> {
    use crate::sim::sweep::{self, SettingResult};
    let axes = args
        .sweep
        .iter()
        .map(|s| sweep::parse_axis(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    for (i, a) in axes.iter().enumerate() {
        if axes[..i].iter().any(|b| b.name == a.name) {
            anyhow::bail!("--sweep {} given twice", a.name);
        }
    }
    let grid = sweep::grid(&axes);
    if grid.len() > 10_000 {
        anyhow::bail!("the sweep has {} settings (at most 10000)", grid.len());
    }
    // Check every setting before running any.
    let mut runs = Vec::with_capacity(grid.len() + 1);
    let defaults_args = with_setting(args, &[])?;
    runs.push((Vec::new(), defaults_args.clone()));
    for setting in &grid {
        let a = with_setting(args, setting)?;
        prepare(&a, make_renderer).map_err(|e| anyhow::anyhow!("setting {setting:?}: {e}"))?;
        runs.push((setting.clone(), a));
    }
    let want_traces = args.sweep_out.is_some();
    let pb = progress_bar(runs.len() * args.trials);
    let t0 = Instant::now();
    let mut outcomes = Vec::with_capacity(runs.len());
    for (setting, a) in &runs {
        let mut prep = prepare(a, make_renderer)?;
        prep.cfg.record_profile = want_traces;
        let label = if setting.is_empty() {
            "defaults".to_string()
        } else {
            setting
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        pb.set_prefix(label);
        let t = Instant::now();
        let results = run_batch(
            &prep.params,
            &prep.cfg,
            a.trials,
            a.seed,
            a.jobs,
            &*prep.make_renderer,
            &pb,
        )?;
        let summary = Summary::of(&prep.params, &results, t.elapsed().as_secs_f64());
        outcomes.push((
            SettingResult::of(setting.clone(), &summary),
            summary,
            results,
            prep.params,
            prep.cfg.fps,
        ));
    }
    pb.finish_and_clear();
    let wall_time_s = t0.elapsed().as_secs_f64();
    let (defaults_result, defaults, default_trials, default_params, fps) = outcomes.remove(0);
    let settings: Vec<SettingResult> = outcomes.iter().map(|o| o.0.clone()).collect();
    let recommended = sweep::recommend(&settings);
    let worst = sweep::worst(&settings);
    let report = SweepReport {
        axes,
        settings,
        defaults,
        defaults_result,
        recommended,
        worst,
        wall_time_s,
    };
    print_sweep(&report, args);
    if let Some(dir) = &args.sweep_out {
        std::fs::create_dir_all(dir)?;
        write_sweep_files(dir, &report, args)?;
        // Fig. 7-style traces of the best, the default and the worst setting.
        let mut traces: Vec<(&str, &[TrialResult], &Params, String)> = vec![(
            "defaults",
            &default_trials,
            &default_params,
            report.defaults_result.label(),
        )];
        if let Some(i) = report.recommended {
            traces.push((
                "best",
                &outcomes[i].2,
                &outcomes[i].3,
                report.settings[i].label(),
            ));
        }
        if let Some(i) = report.worst {
            traces.push((
                "worst",
                &outcomes[i].2,
                &outcomes[i].3,
                report.settings[i].label(),
            ));
        }
        for (name, results, params, label) in traces {
            let path = dir.join(format!("traces_{name}.png"));
            let s = Summary::of(params, results, 0.0);
            let title = format!(
                "{name}: {label} — {} docked, {} collisions, {} aborted of {}",
                s.docked, s.collisions, s.aborted, s.trials
            );
            crate::plot::fig7::write_fig7(&path, params, &fig7_trials(results), fps, &title)?;
            println!("wrote {}", path.display());
        }
    }
    Ok(report)
}

fn print_sweep(r: &SweepReport, args: &SimulateArgs) {
    use crate::sim::sweep::SettingResult;
    let mm = |x: f64| {
        if x.is_finite() {
            format!("{:.1}", x * 1e3)
        } else {
            "-".into()
        }
    };
    println!(
        "{:<44} {:>6} {:>5} {:>7} {:>8} {:>8} {:>8} {:>7} {:>6} {:>6} {:>7}",
        "setting",
        "docked",
        "coll",
        "aborted",
        "err_mm",
        "sd_mm",
        "worst_mm",
        "time_s",
        "v_max",
        "decel",
        "limited"
    );
    let line = |s: &SettingResult, mark: &str| {
        println!(
            "{:<44} {:>6} {:>5} {:>7} {:>8} {:>8} {:>8} {:>7.2} {:>6.3} {:>6.2} {:>6.1}%{mark}",
            s.label(),
            s.docked,
            s.collisions,
            s.aborted + s.timeouts,
            mm(s.stop_error_mean_m),
            mm(s.stop_error_std_m),
            mm(s.stop_error_worst_m),
            s.time_to_dock_mean_s,
            s.peak_speed_mps,
            s.peak_decel_mps2,
            100.0 * s.limited_share
        );
    };
    line(&r.defaults_result, "");
    for (i, s) in r.settings.iter().enumerate() {
        let mark = if Some(i) == r.recommended {
            "  <- recommended"
        } else if Some(i) == r.worst {
            "  <- worst"
        } else {
            ""
        };
        line(s, mark);
    }
    println!(
        "{} settings x {} trials (seed {}, the same trials for every setting) in {:.1} s",
        r.settings.len(),
        args.trials,
        args.seed,
        r.wall_time_s
    );
    println!("criterion: {}", crate::sim::sweep::CRITERION);
    match r.recommended {
        Some(i) => println!("recommended: {}", r.settings[i].label()),
        None => println!("recommended: none (no setting docked every trial without a collision)"),
    }
}

/// sweep.csv, sweep.json, the heat maps over the first two axes and recommended.yaml.
fn write_sweep_files(
    dir: &std::path::Path,
    r: &SweepReport,
    args: &SimulateArgs,
) -> anyhow::Result<()> {
    use std::fmt::Write as _;
    let mut csv = String::new();
    let names: Vec<&str> = r.axes.iter().map(|a| a.name.as_str()).collect();
    let _ = writeln!(
        csv,
        "{}{}trials,docked,collisions,aborted,timeouts,stop_error_mean_m,stop_error_std_m,stop_error_worst_m,time_to_dock_mean_s,peak_speed_mps,peak_decel_mps2,limited_share",
        names.join(","),
        if names.is_empty() { "" } else { "," }
    );
    let row = |csv: &mut String, s: &crate::sim::sweep::SettingResult, values: Vec<String>| {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.3},{:.4},{:.4},{:.4}",
            values.join(","),
            s.trials,
            s.docked,
            s.collisions,
            s.aborted,
            s.timeouts,
            s.stop_error_mean_m,
            s.stop_error_std_m,
            s.stop_error_worst_m,
            s.time_to_dock_mean_s,
            s.peak_speed_mps,
            s.peak_decel_mps2,
            s.limited_share
        );
    };
    for s in &r.settings {
        row(
            &mut csv,
            s,
            s.setting.iter().map(|(_, v)| v.clone()).collect(),
        );
    }
    row(
        &mut csv,
        &r.defaults_result,
        vec!["defaults".into(); names.len()],
    );
    std::fs::write(dir.join("sweep.csv"), csv)?;
    let json = serde_json::json!({
        "axes": r.axes,
        "trials_per_setting": args.trials,
        "seed": args.seed,
        "criterion": crate::sim::sweep::CRITERION,
        "settings": r.settings,
        "defaults": r.defaults_result,
        "recommended": r.recommended.map(|i| &r.settings[i]),
        "worst": r.worst.map(|i| &r.settings[i]),
        "wall_time_s": r.wall_time_s,
    });
    std::fs::write(dir.join("sweep.json"), serde_json::to_string_pretty(&json)?)?;
    // Heat maps over the first two axes (the others at the recommended setting's values).
    if r.axes.len() >= 2 {
        let fixed: Vec<(String, String)> = match r.recommended.or(r.worst) {
            Some(i) => r.settings[i].setting[2..].to_vec(),
            None => Vec::new(),
        };
        let cell = |i: usize, j: usize| -> Option<&crate::sim::sweep::SettingResult> {
            let (x, y) = (&r.axes[0].values[i], &r.axes[1].values[j]);
            r.settings.iter().find(|s| {
                s.setting[0].1 == *x && s.setting[1].1 == *y && s.setting[2..] == fixed[..]
            })
        };
        for (file, what, unit, f) in [
            (
                "heatmap_stop_error.png",
                "worst |stop error|",
                "mm",
                (&|s: &crate::sim::sweep::SettingResult| s.stop_error_worst_m * 1e3)
                    as &dyn Fn(&crate::sim::sweep::SettingResult) -> f64,
            ),
            (
                "heatmap_time_to_dock.png",
                "mean time to dock",
                "s",
                &|s: &crate::sim::sweep::SettingResult| s.time_to_dock_mean_s,
            ),
        ] {
            let path = dir.join(file);
            let nx = r.axes[0].values.len();
            let ny = r.axes[1].values.len();
            let mut cells = vec![vec![None; ny]; nx];
            for (i, col) in cells.iter_mut().enumerate() {
                for (j, c) in col.iter_mut().enumerate() {
                    *c = cell(i, j).map(|s| crate::plot::heatmap::Cell {
                        value: f(s),
                        failures: s.failures(),
                    });
                }
            }
            let mut title = format!("{what} ({unit}), {} trials per setting", args.trials);
            if !fixed.is_empty() {
                let _ = write!(
                    title,
                    " at {}",
                    fixed
                        .iter()
                        .map(|(k, v)| format!("{k}={v}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            crate::plot::heatmap::write_heatmap(
                &path,
                &title,
                (&r.axes[0].name, &r.axes[0].values),
                (&r.axes[1].name, &r.axes[1].values),
                &cells,
                r.recommended.map(|i| {
                    let s = &r.settings[i].setting;
                    (
                        r.axes[0]
                            .values
                            .iter()
                            .position(|v| *v == s[0].1)
                            .unwrap_or(0),
                        r.axes[1]
                            .values
                            .iter()
                            .position(|v| *v == s[1].1)
                            .unwrap_or(0),
                    )
                }),
            )?;
            println!("wrote {}", path.display());
        }
    }
    // The recommended parameters as a params file (world options are not parameters).
    if let Some(i) = r.recommended {
        let s = &r.settings[i];
        let mut y = String::new();
        let _ = writeln!(y, "# flow_docking simulate --sweep: recommended setting");
        let _ = writeln!(y, "# criterion: {}", crate::sim::sweep::CRITERION);
        let _ = writeln!(
            y,
            "# {} trials, seed {}: worst |stop error| {:.1} mm, mean time to dock {:.2} s (defaults: {:.1} mm, {:.2} s, {} failures)",
            s.trials,
            args.seed,
            s.stop_error_worst_m * 1e3,
            s.time_to_dock_mean_s,
            r.defaults_result.stop_error_worst_m * 1e3,
            r.defaults_result.time_to_dock_mean_s,
            r.defaults_result.failures()
        );
        let world: Vec<String> = s
            .setting
            .iter()
            .filter(|(k, _)| crate::sim::sweep::WORLD_KEYS.contains(&k.as_str()))
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        if !world.is_empty() {
            let _ = writeln!(y, "# in the simulated world {}", world.join(", "));
        }
        let _ = writeln!(y, "flow_docking:\n  ros__parameters:");
        let mut any = false;
        for (k, v) in &s.setting {
            if !crate::sim::sweep::WORLD_KEYS.contains(&k.as_str()) {
                let _ = writeln!(y, "    {k}: {v}");
                any = true;
            }
        }
        if !any {
            let _ = writeln!(y, "    {{}}");
        }
        // Checked: the file must load as the node loads its params files.
        let mut p = Params::default();
        p.apply_yaml(&y, "flow_docking", "/")
            .map_err(|e| anyhow::anyhow!("recommended.yaml does not load: {e}"))?;
        let path = dir.join("recommended.yaml");
        std::fs::write(&path, y)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

fn print_summary(s: &Summary, results: &[TrialResult]) {
    println!(
        "trial  start_m  start_v   outcome     reason              stop_m  range_m   est_m   time_s"
    );
    for r in results {
        println!(
            "{:5}  {:7.3}  {:7.3}   {:10}  {:18}  {:6.3}  {:7.3}  {:6}  {:6.2}",
            r.index,
            r.start_distance,
            r.start_speed,
            format!("{:?}", r.outcome).to_lowercase(),
            r.reason.as_str(),
            r.stop_distance,
            r.stop_range,
            r.stop_estimate
                .map_or("-".to_string(), |z| format!("{z:.3}")),
            r.time_to_dock
        );
    }
    let st = &s.stop_distance_m;
    println!(
        "estimator {}: {} trials, {} docked, {} collisions, {} aborted {:?}, {} timeouts",
        s.estimator, s.trials, s.docked, s.collisions, s.aborted, s.abort_reasons, s.timeouts
    );
    println!(
        "stop distance (docked, requested {:.3} m): mean {:.4} std {:.4} min {:.4} max {:.4}; |error| ≤ 1 cm: {}/{}",
        s.standoff_requested_m, st.mean, st.std, st.min, st.max, s.within_1cm, s.docked
    );
    let sr = &s.stop_range_m;
    println!(
        "stop range (bumper centre along the heading): mean {:.4} std {:.4} min {:.4} max {:.4}; |error| ≤ 1 cm: {}/{}",
        sr.mean, sr.std, sr.min, sr.max, s.within_1cm_range, s.docked
    );
    println!(
        "time to dock: mean {:.2} s (min {:.2}, max {:.2}); wall time {:.1} s",
        s.time_to_dock_s.mean, s.time_to_dock_s.min, s.time_to_dock_s.max, s.wall_time_s
    );
    let total: usize = s.tau_sources.values().sum();
    let shares: Vec<String> = s
        .tau_sources
        .iter()
        .map(|(k, n)| format!("{k} {:.1} %", 100.0 * *n as f64 / total.max(1) as f64))
        .collect();
    println!(
        "approaching frames by the source of τ the law acted on: {}",
        shares.join(", ")
    );
}

/// The trials as the Fig. 7 plot draws them (`plot` takes plain rows).
fn fig7_trials(results: &[TrialResult]) -> Vec<crate::plot::fig7::Trial> {
    use crate::plot::fig7::{Ending, TrackPoint, Trial};
    use crate::sim::trials::Outcome;
    results
        .iter()
        .map(|r| Trial {
            ending: match r.outcome {
                Outcome::Docked => Ending::Docked,
                Outcome::Collided => Ending::Collided,
                Outcome::Aborted | Outcome::Timeout => Ending::Stopped,
            },
            start_distance: r.start_distance,
            start_speed: r.start_speed,
            profile: r
                .profile
                .iter()
                .map(|s| TrackPoint {
                    front_distance: s.front_distance,
                    speed: s.speed,
                    y: s.y,
                    camera_distance: s.camera_distance,
                })
                .collect(),
        })
        .collect()
}

/// `flow_docking simulate`: the batch (or the sweep) in the simulator's docking world.
pub fn main(args: SimulateArgs) -> anyhow::Result<()> {
    run(&args, &crate::sim::wall::default_renderer)?;
    Ok(())
}
