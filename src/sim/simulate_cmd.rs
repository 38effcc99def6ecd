//! `flow_docking simulate`: randomized closed-loop docking trials with the full rendered
//! pipeline, a JSON report and the Fig. 7 plot.

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use super::trials::{Summary, TrialConfig, TrialResult, WallRenderer, run_trial, trial_seed};
use crate::params::{ParamValue, Params};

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
    if let Some(f) = &args.params_file {
        let text = std::fs::read_to_string(f)?;
        p.apply_yaml(&text, "flow_docking", "/")?;
    }
    for kv in &args.param {
        let (name, value) = kv
            .split_once(":=")
            .ok_or_else(|| anyhow::anyhow!("-p expects name:=value, got '{kv}'"))?;
        let v = Params::parse_value(name, value)?;
        p.set(name, &v)?;
    }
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

/// The `simulate` subcommand.
pub fn run(
    args: &SimulateArgs,
    make_renderer: &(dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync),
) -> anyhow::Result<Summary> {
    let params = build_params(args)?;
    let mut cfg = TrialConfig {
        image_noise: args.or_harsh(args.image_noise, 2.0, 3.0),
        fps: args.fps,
        ..TrialConfig::default()
    };
    if !(cfg.image_noise.is_finite() && (0.0..=100.0).contains(&cfg.image_noise)) {
        anyhow::bail!("--image-noise must be in [0, 100], got {}", cfg.image_noise);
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
    let v = &mut cfg.vehicle;
    v.yaw_amplitude *= jitter;
    v.yaw_noise *= jitter;
    v.bump_pitch *= jitter;
    v.bump_roll *= jitter;
    let texture = match (&args.texture, args.harsh) {
        (Some(t), _) => Some(t.clone()),
        (None, true) => Some("grass".to_string()),
        (None, false) => None,
    };
    let custom;
    let make_renderer: &(dyn Fn() -> anyhow::Result<Box<dyn WallRenderer>> + Sync) =
        if slant != 0.0 || texture.is_some() {
            let slant = cfg.vehicle.wall_slant;
            let k = cfg.camera;
            let kind = match texture.as_deref() {
                None | Some("mottled") => crate::sim::texture::ProceduralKind::Mottled,
                Some(name) => texture_kind(name)?,
            };
            custom = move || -> anyhow::Result<Box<dyn WallRenderer>> {
                Ok(Box::new(RenderedWall::with(&k, 7, 1, slant, kind.clone())?))
            };
            &custom
        } else {
            make_renderer
        };
    let pb = ProgressBar::new(args.trials as u64);
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t0 = Instant::now();
    let results = run_batch(
        &params,
        &cfg,
        args.trials,
        args.seed,
        args.jobs,
        make_renderer,
        &pb,
    )?;
    let wall = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let summary = Summary::of(&params, &results, wall);
    print_summary(&summary, &results);
    if let Some(path) = &args.json {
        let mut v = serde_json::to_value(&summary)?;
        if args.profiles {
            v["profiles"] =
                serde_json::to_value(results.iter().map(|r| &r.profile).collect::<Vec<_>>())?;
        }
        v["config"] = serde_json::to_value(&cfg)?;
        std::fs::write(path, serde_json::to_string_pretty(&v)?)?;
        log::info!("wrote {}", path.display());
    }
    if let Some(path) = &args.plot {
        let title = format!(
            "Simulated docking, {} estimator: {} trials, {} docked, {} collisions, {} aborted",
            params.estimator, summary.trials, summary.docked, summary.collisions, summary.aborted
        );
        crate::plot::fig7::write_fig7(path, &params, &results, cfg.fps, &title)?;
        log::info!("wrote {}", path.display());
    }
    Ok(summary)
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

/// The docking world of the trials: an upright, heavily textured ("mottled") wall at x = 0,
/// 8 m wide and 3 m tall, with a gravel floor, seen through the render helper's ray caster.
///
/// The wall texture's tile is 2 m at 4096 texels (≈ 0.5 mm texels) so that it still has detail
/// at the stand-off (at 5 cm a 320 px image with f = 188 px covers 8.5 cm of wall, 0.27 mm per
/// pixel); farther away the mip chain filters it.
pub struct RenderedWall {
    renderer: crate::sim::render::Renderer,
    scene: crate::sim::scene::Scene,
}

impl RenderedWall {
    pub fn new(
        k: &crate::camera::Intrinsics,
        texture_seed: u64,
        supersample: u32,
    ) -> anyhow::Result<Self> {
        Self::with_slant(k, texture_seed, supersample, 0.0)
    }

    /// The same world with the wall's normal yawed by `slant` (rad) about the vertical through
    /// (0, 0) (see `Scene::add_wall`).
    pub fn with_slant(
        k: &crate::camera::Intrinsics,
        texture_seed: u64,
        supersample: u32,
        slant: f64,
    ) -> anyhow::Result<Self> {
        Self::with(
            k,
            texture_seed,
            supersample,
            slant,
            crate::sim::texture::ProceduralKind::Mottled,
        )
    }

    /// The same world with a slanted wall of another procedural texture (2 m tile, 4096²).
    pub fn with(
        k: &crate::camera::Intrinsics,
        texture_seed: u64,
        supersample: u32,
        slant: f64,
        kind: crate::sim::texture::ProceduralKind,
    ) -> anyhow::Result<Self> {
        use crate::sim::texture::{ProceduralSpec, Texture};
        use std::sync::Arc;
        let wall = Arc::new(Texture::procedural(&ProceduralSpec::new(
            kind,
            2.0,
            4096,
            texture_seed,
        )));
        let floor = Arc::new(Texture::procedural(&ProceduralSpec::gravel(
            texture_seed.wrapping_add(1),
        )));
        let mut scene = crate::sim::scene::Scene::new(200.0);
        scene.add_wall(0.0, slant, 8.0, [0.0, 3.0], wall);
        scene.add_floor(floor, 0.8);
        let renderer =
            crate::sim::render::Renderer::new(scene.clone(), *k)?.with_supersample(supersample)?;
        Ok(Self { renderer, scene })
    }
}

impl WallRenderer for RenderedWall {
    fn render(
        &mut self,
        pose: &super::vehicle::CameraPose,
        k: &crate::camera::Intrinsics,
        out: &mut crate::vision::GreyImage,
    ) {
        if self.renderer.intrinsics() != k {
            match crate::sim::render::Renderer::new(self.scene.clone(), *k) {
                Ok(r) => self.renderer = r,
                Err(e) => {
                    log::error!("renderer: {e}");
                    return;
                }
            }
        }
        self.renderer.render_clean(pose, out);
    }
}

/// The procedural texture kind of a `--texture` name (the parameters of `ProceduralSpec`'s
/// presets).
fn texture_kind(name: &str) -> anyhow::Result<crate::sim::texture::ProceduralKind> {
    use crate::sim::texture::{ProceduralKind, ProceduralSpec};
    Ok(match name {
        "mottled" => ProceduralKind::Mottled,
        "bricks" => ProceduralSpec::bricks(0).kind,
        "grass" => ProceduralKind::Grass,
        "bush" => ProceduralKind::Bush,
        "gravel" => ProceduralSpec::gravel(0).kind,
        "fine_noise" => ProceduralKind::FineNoise,
        other => anyhow::bail!(
            "unknown --texture {other:?} (mottled, bricks, grass, bush, gravel, fine_noise)"
        ),
    })
}

/// The renderer `flow_docking simulate` uses (320×240, f = 188 px, no supersampling: the wall
/// is a flat textured plane, which the mip chain already filters; 2×2 would cost 4×).
pub fn default_renderer() -> anyhow::Result<Box<dyn WallRenderer>> {
    let k = TrialConfig::default().camera;
    Ok(Box::new(RenderedWall::new(&k, 7, 1)?))
}
