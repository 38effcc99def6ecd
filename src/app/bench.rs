//! The `flow_docking bench` subcommand's library part: timing of decode and Lucas–Kanade flow on
//! a pair of frames (files or a synthetic pair with exact ground truth), flow-error statistics,
//! and the small synthetic renderer the flow tests and `--synthetic` use (a textured plane
//! seen through the exact homography of a known camera motion).
//!
//! Timings are medians over `runs` repetitions of what one new frame costs in steady state:
//! `decode` (rgb8 → grey) and `push` (pyramid + gradients) + `grid_flow` (the previous frame's
//! pyramid is built outside the timed section, as it is reused from the frame before), and
//! `Pipeline::on_frame` from rgb8 bytes to the command. Wall-clock and thread-CPU medians are
//! both reported: on a shared machine the CPU time is the one that does not count waiting.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::sim::synthetic::{FlowErrors, Texture, flow_errors, render_pair, standard_motion};
use crate::stats::thread_cpu_ms;
use crate::vision::decode::decode_into;
use crate::vision::{FlowField, GreyImage, LkParams, LucasKanade};

/// One kernel's line of [`KernelComparison`].
#[derive(Clone, Debug, Serialize)]
pub struct KernelTimes {
    /// `lk.kernel` as set (`auto` or a forced tier) and the tier that ran.
    pub requested: String,
    pub ran: String,
    pub frame_cpu_ms_median: f64,
    pub frame_cpu_ms_p90: f64,
    pub grid_ms_median: f64,
    /// Median over the frames of this kernel's thread CPU time over the fastest kernel's on the
    /// same frame (1 for the fastest).
    pub paired_ratio_to_fastest: f64,
}

/// `bench --sequence BAG --compare-kernels`: every kernel the CPU has and `auto`, each its own
/// pipeline (`lk.kernel` set per pipeline: decoder, pyramid and solver), run on the same frame
/// one after the other in an order rotated frame by frame, so that the host's drift falls on
/// all of them alike within milliseconds; per kernel the medians, and per frame the ratio to
/// the fastest.
#[derive(Clone, Debug, Serialize)]
pub struct KernelComparison {
    pub bag: String,
    pub width: u32,
    pub height: u32,
    pub processing_width: usize,
    pub processing_height: usize,
    /// Frames timed per kernel (passes × (frames − 1)).
    pub frames: usize,
    pub passes: usize,
    pub kernels: Vec<KernelTimes>,
    /// The forced kernel with the lowest median.
    pub fastest: String,
    /// The tier `auto` ran, and its paired ratio to the fastest.
    pub auto_ran: String,
    pub auto_paired_ratio_to_fastest: f64,
    /// The kernels the CPU lacks (not timed).
    pub skipped: Vec<String>,
    pub cpu: String,
}

/// See [`KernelComparison`].
pub fn compare_kernels(
    bag_path: &Path,
    params: crate::params::Params,
    passes: usize,
    max_frames: usize,
) -> anyhow::Result<KernelComparison> {
    use crate::vision::simd::{KERNELS, Kernel};
    let _ = crate::vision::simd::calibration();
    let (frames, _) = load_sequence(bag_path, max_frames)?;
    let first = &frames[0].image;
    let forced: Vec<Kernel> = KERNELS.into_iter().filter(|k| k.available()).collect();
    let skipped = KERNELS
        .into_iter()
        .filter(|k| !k.available())
        .map(|k| k.name().to_string())
        .collect();
    let kernels: Vec<Kernel> = [Kernel::Auto].into_iter().chain(forced).collect();
    let n = kernels.len();
    let (mut cpu, mut grid) = (vec![Vec::new(); n], vec![Vec::new(); n]);
    let mut ran = vec![String::new(); n];
    let mut scale = crate::vision::scale::Scale::default();
    for _ in 0..passes.max(1) {
        let mut pipes = kernels
            .iter()
            .map(|k| {
                let mut p = params.clone();
                p.lk_kernel = if *k == Kernel::Auto {
                    "auto".into()
                } else {
                    k.name().into()
                };
                crate::pipeline::Pipeline::new(p)
            })
            .collect::<Result<Vec<_>, _>>()?;
        for (f, frame) in frames.iter().enumerate() {
            let fr = frame.as_frame();
            for r in 0..n {
                let q = (f + r) % n;
                if f == 0 {
                    pipes[q].start(frame.stamp);
                }
                let c = thread_cpu_ms();
                let _ = pipes[q].on_frame(&fr);
                let c = thread_cpu_ms() - c;
                if f > 0 {
                    cpu[q].push(c);
                    grid[q].push(pipes[q].estimator().stage_times().grid_ms);
                }
            }
        }
        for (q, p) in pipes.iter().enumerate() {
            ran[q] = p.estimator().tracker().kernel().name().to_string();
        }
        scale = pipes[0].estimator().scale();
    }
    let medians: Vec<f64> = cpu.iter().map(|v| percentile(v.clone(), 0.5)).collect();
    let best = (1..n)
        .min_by(|&a, &b| medians[a].total_cmp(&medians[b]))
        .unwrap_or(0);
    let paired = |q: usize| {
        let r: Vec<f64> = cpu[q]
            .iter()
            .zip(&cpu[best])
            .filter(|(_, b)| **b > 0.0)
            .map(|(a, b)| a / b)
            .collect();
        percentile(r, 0.5)
    };
    let times: Vec<KernelTimes> = (0..n)
        .map(|q| KernelTimes {
            requested: if q == 0 {
                "auto".into()
            } else {
                kernels[q].name().into()
            },
            ran: ran[q].clone(),
            frame_cpu_ms_median: medians[q],
            frame_cpu_ms_p90: percentile(cpu[q].clone(), 0.9),
            grid_ms_median: percentile(grid[q].clone(), 0.5),
            paired_ratio_to_fastest: paired(q),
        })
        .collect();
    let (pw, ph) = scale.reduced(first.width as usize, first.height as usize);
    Ok(KernelComparison {
        bag: bag_path.display().to_string(),
        width: first.width,
        height: first.height,
        processing_width: pw,
        processing_height: ph,
        frames: cpu[0].len(),
        passes: passes.max(1),
        fastest: times[best].requested.clone(),
        auto_ran: times[0].ran.clone(),
        auto_paired_ratio_to_fastest: times[0].paired_ratio_to_fastest,
        kernels: times,
        skipped,
        cpu: cpu_description(),
    })
}

/// Options of `flow_docking bench`.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Two image files (any format the `image` crate reads; converted to grey).
    pub frames: Option<(PathBuf, PathBuf)>,
    /// Render a synthetic pair of `size` with known ground truth instead.
    pub size: (usize, usize),
    pub lk: LkParams,
    pub runs: usize,
    /// Also time the per-point reference tracker (slow).
    pub reference: bool,
    /// Write the synthetic pair as PNGs (and its homography as JSON) into this directory.
    pub save_pair: Option<PathBuf>,
    /// Write the grid flow as CSV (x, y, u, v, valid).
    pub flow_out: Option<PathBuf>,
    /// The pipeline's parameters (`--params-file`, `--ros-args -p`); its `lk.grid_step`,
    /// `lk.window_size`, `lk.pyramid_levels` and `lk.max_iterations` are `lk`'s.
    pub params: crate::params::Params,
}

/// What `flow_docking bench` measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    pub width: usize,
    pub height: usize,
    pub runs: usize,
    pub grid_step: usize,
    pub window: usize,
    pub levels: usize,
    /// Median ms of rgb8 → grey decoding of one frame.
    pub decode_ms: f64,
    /// Median ms of one frame's pyramid + gradients + grid flow (steady state).
    pub flow_ms: f64,
    /// Median CPU ms (thread CPU time) of the same: what `flow_ms` is on an idle core.
    pub flow_cpu_ms: f64,
    /// Median CPU ms of the pyramid + gradients part of `flow_cpu_ms`.
    pub pyramid_cpu_ms: f64,
    /// Median ms of one `Pipeline::on_frame` (rgb8 decode → flow → FOE → divergence → τ →
    /// command), the two frames fed alternately.
    pub pipeline_ms: f64,
    /// Median CPU ms of the same.
    pub pipeline_cpu_ms: f64,
    /// Medians of the pipeline's stages (wall ms, from `Estimator::stage_times`, the same runs
    /// as `pipeline_ms`): what the pipeline spends where.
    pub stages: StageMedians,
    /// The LK point kernel that ran (`avx512`, `avx2`, `portable`); the decoder and the pyramid
    /// ran the same tier (AVX2 for `avx512`).
    pub kernel: String,
    /// Why: `calibrated` (measured fastest, `Kernel::Auto`) or `forced` (`--kernel`).
    pub kernel_source: String,
    /// The start-up measurement behind `Kernel::Auto` (run here even when `--kernel` forces
    /// a kernel, for comparison): per-kernel medians and samples, ms.
    pub kernel_calibration: crate::vision::simd::Calibration,
    /// Median ms of the reference per-point tracker on the same grid, if requested.
    pub reference_ms: Option<f64>,
    pub points: usize,
    pub valid: usize,
    /// How many vectors ended in each [`crate::vision::FlowStatus`].
    pub status_counts: std::collections::BTreeMap<String, usize>,
    /// Against the ground truth (synthetic pairs only).
    pub errors: Option<FlowErrors>,
    /// The size the pipeline computed its flow at (`lk.max_image_pixels`: the frame reduced by
    /// `processing_scale`); `errors` is the flow at full resolution.
    pub processing_width: usize,
    pub processing_height: usize,
    pub processing_scale: usize,
    /// The pipeline's own grid flow of the pair (in input pixels, the same interior and
    /// truth as `errors`; synthetic pairs only): the accuracy the default configuration has.
    pub pipeline_errors: Option<FlowErrors>,
    pub reference_errors: Option<FlowErrors>,
    /// Ground-truth homography (synthetic pairs only), row-major.
    pub truth: Option<[[f64; 3]; 3]>,
}

/// Per-stage medians of the pipeline (wall ms); see [`crate::estimator::StageTimes`].
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageMedians {
    /// rgb8 → grey inside `Pipeline::on_frame` (the pipeline total minus the estimator's time).
    pub decode_and_control_ms: f64,
    pub pyramid_ms: f64,
    pub grid_ms: f64,
    pub foe_ms: f64,
    pub patches_foe_ms: f64,
    pub patches_centre_ms: f64,
    /// The whole-field rigid-motion fit.
    pub field_ms: f64,
}

fn load_grey(path: &Path) -> anyhow::Result<GreyImage> {
    let img = image::open(path)
        .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?
        .to_luma8();
    let (w, h) = img.dimensions();
    GreyImage::from_u8(w as usize, h as usize, img.as_raw())
        .ok_or_else(|| anyhow::anyhow!("bad image {}", path.display()))
}

fn median(v: Vec<f64>) -> f64 {
    crate::stats::median(&v)
}

fn percentile(v: Vec<f64>, p: f64) -> f64 {
    crate::stats::percentile(&v, p)
}

/// Per-frame samples of the pipeline's stages (wall ms), whose medians are [`StageMedians`].
#[derive(Default)]
struct StageSamples([Vec<f64>; 7]);

impl StageSamples {
    /// One frame: its whole `on_frame` time and the estimator's stage times (a stage that did
    /// not run is NaN and not sampled; decode and control are the rest of the total).
    fn push(&mut self, total: f64, s: &crate::estimator::StageTimes) {
        let parts = [
            s.pyramid_ms,
            s.grid_ms,
            s.foe_ms,
            s.patches_foe_ms,
            s.patches_centre_ms,
            s.field_ms,
        ];
        let est: f64 = parts.iter().filter(|v| v.is_finite()).sum();
        self.0[0].push(total - est);
        for (v, x) in self.0[1..].iter_mut().zip(parts) {
            if x.is_finite() {
                v.push(x);
            }
        }
    }

    fn medians(self) -> StageMedians {
        let [s0, s1, s2, s3, s4, s5, s6] = self.0;
        StageMedians {
            decode_and_control_ms: median(s0),
            pyramid_ms: median(s1),
            grid_ms: median(s2),
            foe_ms: median(s3),
            patches_foe_ms: median(s4),
            patches_centre_ms: median(s5),
            field_ms: median(s6),
        }
    }
}

fn to_rgb8(img: &GreyImage) -> Vec<u8> {
    img.to_u8().iter().flat_map(|&g| [g, g, g]).collect()
}

/// Saves a grey image as an 8-bit PNG.
pub fn save_png(img: &GreyImage, path: &Path) -> anyhow::Result<()> {
    image::GrayImage::from_raw(img.width as u32, img.height as u32, img.to_u8())
        .ok_or_else(|| anyhow::anyhow!("image size mismatch"))?
        .save(path)?;
    Ok(())
}

/// Writes a flow field as CSV `x,y,u,v,valid`.
pub fn write_flow_csv(field: &FlowField, path: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(["x", "y", "u", "v", "valid"])?;
    for j in 0..field.rows {
        for i in 0..field.cols {
            let (x, y) = field.position(i, j);
            let k = field.index(i, j);
            w.write_record([
                x.to_string(),
                y.to_string(),
                field.u[k].to_string(),
                field.v[k].to_string(),
                (field.valid[k] as u8).to_string(),
            ])?;
        }
    }
    w.flush()?;
    Ok(())
}

/// Runs the benchmark.
pub fn run(opts: &BenchOptions) -> anyhow::Result<BenchReport> {
    // The kernel calibration first (reported even when `--kernel` forces one), so that no timed
    // run below includes it.
    let _ = crate::vision::simd::calibration();
    let (a, b, truth) = match &opts.frames {
        Some((pa, pb)) => {
            let (a, b) = (load_grey(pa)?, load_grey(pb)?);
            anyhow::ensure!(
                a.width == b.width && a.height == b.height,
                "the two frames differ in size"
            );
            (a, b, None)
        }
        None => {
            let (w, h) = opts.size;
            anyhow::ensure!(w >= 16 && h >= 16, "synthetic size too small");
            let pair = render_pair(&Texture::standard(7), w, h, standard_motion(w, h), 1.0, 11);
            if let Some(dir) = &opts.save_pair {
                std::fs::create_dir_all(dir)?;
                save_png(&pair.a, &dir.join("a.png"))?;
                save_png(&pair.b, &dir.join("b.png"))?;
                std::fs::write(
                    dir.join("truth.json"),
                    serde_json::to_string_pretty(&pair.truth.0)?,
                )?;
            }
            (pair.a, pair.b, Some(pair.truth))
        }
    };
    let (w, h) = (a.width, a.height);
    let runs = opts.runs.max(1);

    // Decode timing (rgb8 of frame B).
    let rgb = to_rgb8(&b);
    let mut grey = GreyImage::default();
    let mut dec = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = Instant::now();
        decode_into(
            w as u32,
            h as u32,
            "rgb8",
            false,
            3 * w as u32,
            &rgb,
            &mut grey,
        )?;
        dec.push(t.elapsed().as_secs_f64() * 1e3);
    }

    let mut lk = LucasKanade::new(opts.lk.clone());
    let mut field = FlowField::default();
    let mut times = Vec::with_capacity(runs);
    let mut pyr = Vec::with_capacity(runs);
    let mut cpu = Vec::with_capacity(runs);
    for _ in 0..runs + 1 {
        lk.push(&a);
        let c = thread_cpu_ms();
        let t = Instant::now();
        lk.push(&b);
        let c1 = thread_cpu_ms();
        lk.grid_flow(&mut field);
        times.push(t.elapsed().as_secs_f64() * 1e3);
        let c2 = thread_cpu_ms();
        cpu.push(c2 - c);
        pyr.push(c1 - c);
    }
    times.remove(0); // warm-up
    pyr.remove(0);
    cpu.remove(0);
    let errors =
        truth.map(|t| flow_errors(&field, w, h, opts.lk.window as f32, |x, y| t.flow(x, y)));
    let mut status_counts = std::collections::BTreeMap::new();
    for s in lk.grid_status() {
        *status_counts.entry(format!("{s:?}")).or_insert(0usize) += 1;
    }
    if let Some(p) = &opts.flow_out {
        write_flow_csv(&field, p)?;
    }

    // Whole pipeline (decode rgb8 → grey → flow → FOE → divergence → τ → command) on the two
    // frames alternately, 30 fps stamps, fallback intrinsics.
    let (pipeline_ms, pipeline_cpu_ms, stages, scale, pipeline_errors) = {
        let params = crate::params::Params {
            lk_grid_step: opts.lk.grid_step as i64,
            lk_window_size: opts.lk.window as i64,
            lk_pyramid_levels: opts.lk.levels as i64,
            lk_max_iterations: opts.lk.max_iterations as i64,
            ..opts.params.clone()
        };
        let rgb_a = to_rgb8(&a);
        let mut pipe = crate::pipeline::Pipeline::new(params)?;
        let (mut wall, mut cpu) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
        let mut st = StageSamples::default();
        for k in 0..2 * runs + 2 {
            let data = if k % 2 == 0 { &rgb_a } else { &rgb };
            let frame = crate::pipeline::Frame {
                stamp: k as f64 / 30.0,
                image: crate::pipeline::FrameImage::Raw {
                    width: w as u32,
                    height: h as u32,
                    encoding: "rgb8",
                    is_bigendian: false,
                    step: 3 * w as u32,
                    data,
                },
                intrinsics: None,
                measured_speed: None,
            };
            let c = thread_cpu_ms();
            let t = Instant::now();
            let _ = pipe.on_frame(&frame);
            if k >= 2 {
                let total = t.elapsed().as_secs_f64() * 1e3;
                wall.push(total);
                cpu.push(thread_cpu_ms() - c);
                st.push(total, &pipe.estimator().stage_times());
            }
        }
        // The last pair fed was a → b: the pipeline's grid flow, in input pixels.
        let pipeline_errors = truth.map(|t| {
            flow_errors(
                pipe.estimator().grid_flow(),
                w,
                h,
                opts.lk.window as f32,
                |x, y| t.flow(x, y),
            )
        });
        let scale = pipe.estimator().scale();
        (
            median(wall),
            median(cpu),
            st.medians(),
            scale,
            pipeline_errors,
        )
    };

    let (mut reference_ms, mut reference_errors) = (None, None);
    if opts.reference {
        let mut rf = FlowField::default();
        let mut rt = Vec::new();
        for _ in 0..runs.min(5) {
            lk.push(&a);
            lk.push(&b);
            let t = Instant::now();
            lk.reference_grid_flow(&mut rf);
            rt.push(t.elapsed().as_secs_f64() * 1e3);
        }
        reference_ms = Some(median(rt));
        reference_errors =
            truth.map(|t| flow_errors(&rf, w, h, opts.lk.window as f32, |x, y| t.flow(x, y)));
    }

    Ok(BenchReport {
        width: w,
        height: h,
        runs,
        grid_step: opts.lk.grid_step,
        window: opts.lk.window,
        levels: opts.lk.levels,
        decode_ms: median(dec),
        flow_ms: median(times),
        flow_cpu_ms: median(cpu),
        pyramid_cpu_ms: median(pyr),
        pipeline_ms,
        pipeline_cpu_ms,
        stages,
        kernel: lk.kernel().name().to_string(),
        kernel_source: crate::vision::simd::kernel_report(crate::vision::simd::Kernel::Auto)
            .source
            .to_string(),
        kernel_calibration: crate::vision::simd::calibration().clone(),
        reference_ms,
        points: field.len(),
        valid: field.valid_count(),
        status_counts,
        errors,
        processing_width: scale.reduced(w, h).0,
        processing_height: scale.reduced(w, h).1,
        processing_scale: scale.factor,
        pipeline_errors,
        reference_errors,
        truth: truth.map(|t| t.0),
    })
}

impl BenchReport {
    /// Human-readable summary (the subcommand's intended output).
    pub fn text(&self) -> String {
        let mut s = format!(
            "frames {}x{}  grid step {}  window {}  levels {}  runs {}\n\
             decode_ms {:.3}  flow_ms {:.3}  flow_cpu_ms {:.3} (pyramid {:.3})  pipeline_ms {:.3}  pipeline_cpu_ms {:.3}\n\
             points {}  valid {}  status {:?}\n",
            self.width,
            self.height,
            self.grid_step,
            self.window,
            self.levels,
            self.runs,
            self.decode_ms,
            self.flow_ms,
            self.flow_cpu_ms,
            self.pyramid_cpu_ms,
            self.pipeline_ms,
            self.pipeline_cpu_ms,
            self.points,
            self.valid,
            self.status_counts
        );
        let st = &self.stages;
        s += &format!(
            "pipeline stages (wall ms): decode+control {:.3}  pyramid {:.3}  grid {:.3}  foe {:.3}  patches_foe {:.3}  patches_centre {:.3}  field {:.3}  (kernel {})\n",
            st.decode_and_control_ms,
            st.pyramid_ms,
            st.grid_ms,
            st.foe_ms,
            st.patches_foe_ms,
            st.patches_centre_ms,
            st.field_ms,
            self.kernel
        );
        let c = &self.kernel_calibration;
        s += &format!(
            "kernel {} ({}); calibration picks {}: {} [{}; {:.1} ms, {:.1} ms CPU]\n",
            self.kernel,
            self.kernel_source,
            c.chosen.name(),
            c.summary(),
            c.workload,
            c.total_ms,
            c.total_cpu_ms
        );
        if let Some(e) = &self.errors {
            s += &format!(
                "EPE median {:.4} px (failures counted; {} of {} interior failed)  valid: median {:.4} mean {:.4} p95 {:.4}\n",
                e.median_epe,
                e.failures,
                e.points,
                e.median_epe_valid,
                e.mean_epe_valid,
                e.p95_epe_valid
            );
        }
        if let Some(e) = &self.pipeline_errors {
            s += &format!(
                "pipeline flow (computed at {}x{}, scale {}): EPE median {:.4} px ({} of {} interior failed)\n",
                self.processing_width,
                self.processing_height,
                self.processing_scale,
                e.median_epe,
                e.failures,
                e.points
            );
        }
        if let Some(r) = self.reference_ms {
            s += &format!("reference per-point tracker: {r:.3} ms");
            if let Some(e) = &self.reference_errors {
                s += &format!(
                    "  EPE median {:.4} px ({} failed)",
                    e.median_epe, e.failures
                );
            }
            s += "\n";
        }
        s
    }
}

/// What `flow_docking bench --sequence BAG` measured: the whole pipeline over consecutive
/// frames of a recording, every stage running as in life (the FOE valid or not, the patches,
/// the field fit, the supervisor approaching).
#[derive(Clone, Debug, Serialize)]
pub struct SequenceReport {
    pub bag: String,
    pub image_topic: String,
    pub width: u32,
    pub height: u32,
    pub encoding: String,
    /// The size the flow was computed at (`lk.max_image_pixels`; the frame reduced by
    /// `processing_scale`).
    pub processing_width: usize,
    pub processing_height: usize,
    pub processing_scale: usize,
    /// Frames timed (the first, which has no pair yet, is not counted).
    pub frames: usize,
    /// Passes over the sequence (`--runs`, each from a fresh pipeline).
    pub passes: usize,
    /// Per-frame `Pipeline::on_frame` (decode → command), wall and thread CPU ms.
    pub frame_ms_median: f64,
    pub frame_ms_p90: f64,
    pub frame_cpu_ms_median: f64,
    pub frame_cpu_ms_p90: f64,
    pub stages: StageMedians,
    /// Frames on which the FOE patches ran (the FOE was valid), of `frames`.
    pub frames_with_foe: usize,
    pub kernel: String,
    pub kernel_source: String,
    pub cpu: String,
}

/// The CPU model and the SIMD features that matter here (for the report beside each figure).
pub fn cpu_description() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name") || l.starts_with("Model"))
                .and_then(|l| l.split_once(':').map(|(_, v)| v.trim().to_string()))
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    #[allow(unused_mut)]
    let mut features: Vec<&str> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        for (f, on) in [
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        ] {
            if on {
                features.push(f);
            }
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        for (f, on) in [
            ("neon", std::arch::is_aarch64_feature_detected!("neon")),
            ("fp16", std::arch::is_aarch64_feature_detected!("fp16")),
            ("sve", std::arch::is_aarch64_feature_detected!("sve")),
        ] {
            if on {
                features.push(f);
            }
        }
    }
    format!(
        "{model} ({} threads; {})",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        features.join(", ")
    )
}

/// Times the pipeline frame after frame over `bag`'s images (read into memory first, so bag
/// I/O is not timed), `passes` times from a fresh pipeline each, at most `max_frames` frames.
/// A bag's first `max_frames` (at least two) image frames, in memory, and their topic.
fn load_sequence(
    bag_path: &Path,
    max_frames: usize,
) -> anyhow::Result<(Vec<crate::bag::frames::BagFrame>, String)> {
    use crate::bag::frames::{FrameReader, select_topics};
    let bag = crate::bag::Bag::open(bag_path)?;
    let sel = select_topics(&bag, None, None, None)?;
    let image_topic = sel.image.clone();
    let frames: Vec<_> = FrameReader::new(&bag, sel)?
        .take(max_frames.max(2))
        .collect();
    anyhow::ensure!(
        frames.len() >= 2,
        "{}: fewer than two frames",
        bag_path.display()
    );
    Ok((frames, image_topic))
}

pub fn run_sequence(
    bag_path: &Path,
    params: crate::params::Params,
    passes: usize,
    max_frames: usize,
) -> anyhow::Result<SequenceReport> {
    let _ = crate::vision::simd::calibration();
    let (frames, image_topic) = load_sequence(bag_path, max_frames)?;
    let first = &frames[0].image;
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let mut st = StageSamples::default();
    let mut with_foe = 0;
    let mut timed = 0;
    let mut kernel = String::new();
    let mut scale = crate::vision::scale::Scale::default();
    for _ in 0..passes.max(1) {
        let mut pipe = crate::pipeline::Pipeline::new(params.clone())?;
        for (k, f) in frames.iter().enumerate() {
            if k == 0 {
                pipe.start(f.stamp);
            }
            let frame = f.as_frame();
            let c = thread_cpu_ms();
            let t = Instant::now();
            let out = pipe.on_frame(&frame);
            let total = t.elapsed().as_secs_f64() * 1e3;
            let c = thread_cpu_ms() - c;
            if k == 0 {
                continue;
            }
            timed += 1;
            wall.push(total);
            cpu.push(c);
            let s = pipe.estimator().stage_times();
            if s.patches_foe_ms.is_finite() && out.estimate.as_ref().is_some_and(|e| e.foe.valid) {
                with_foe += 1;
            }
            st.push(total, &s);
        }
        kernel = pipe.estimator().tracker().kernel().name().to_string();
        scale = pipe.estimator().scale();
    }
    let (pw, ph) = scale.reduced(first.width as usize, first.height as usize);
    Ok(SequenceReport {
        bag: bag_path.display().to_string(),
        image_topic,
        width: first.width,
        height: first.height,
        encoding: first.encoding.clone(),
        processing_width: pw,
        processing_height: ph,
        processing_scale: scale.factor,
        frames: timed,
        passes: passes.max(1),
        frame_ms_median: percentile(wall.clone(), 0.5),
        frame_ms_p90: percentile(wall, 0.9),
        frame_cpu_ms_median: percentile(cpu.clone(), 0.5),
        frame_cpu_ms_p90: percentile(cpu, 0.9),
        stages: st.medians(),
        frames_with_foe: with_foe,
        kernel,
        kernel_source: crate::vision::simd::kernel_report(crate::vision::simd::Kernel::Auto)
            .source
            .to_string(),
        cpu: cpu_description(),
    })
}

/// Options of `flow_docking bench`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Two image files A B (previous, current).
    #[arg(long, num_args = 2, value_names = ["A", "B"], conflicts_with = "synthetic")]
    pub frames: Option<Vec<std::path::PathBuf>>,
    /// Render a synthetic textured-wall pair with known motion instead.
    #[arg(long)]
    pub synthetic: bool,
    /// Time the whole pipeline frame after frame over a recording (a rosbag2 directory or
    /// file, or an MCAP): per-frame median and p90, per-stage medians (--runs passes over
    /// at most --max-frames frames; the default parameters, `lk.kernel` as measured).
    #[arg(long, conflicts_with_all = ["frames", "synthetic"])]
    pub sequence: Option<std::path::PathBuf>,
    /// With --sequence: time every kernel the CPU has and `auto`, interleaved frame by frame
    /// (each its own pipeline), and report the fastest and auto's ratio to it.
    #[arg(long, requires = "sequence")]
    pub compare_kernels: bool,
    /// Most frames of --sequence.
    #[arg(long, default_value_t = 600)]
    pub max_frames: usize,
    /// Size of the synthetic pair, WxH.
    #[arg(long, default_value = "640x480")]
    pub size: String,
    #[arg(long, default_value_t = 5)]
    pub step: usize,
    #[arg(long, default_value_t = 15)]
    pub window: usize,
    #[arg(long, default_value_t = 3)]
    pub levels: usize,
    /// LK iteration limit per level.
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    #[arg(long, default_value_t = 50)]
    pub runs: usize,
    /// Also time the per-point reference tracker.
    #[arg(long)]
    pub reference: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the grid flow as CSV x,y,u,v,valid.
    #[arg(long)]
    pub flow_out: Option<std::path::PathBuf>,
    /// Save the synthetic pair (a.png, b.png, truth.json) into this directory.
    #[arg(long)]
    pub save_pair: Option<std::path::PathBuf>,
    /// SIMD tier of the LK kernel, pyramid and decoder: auto (measured fastest on this CPU),
    /// avx512, avx2 (x86-64), neon (AArch64) or portable.
    #[arg(long, default_value = "auto")]
    pub kernel: String,
    /// ROS 2 parameters file for the pipeline (section `flow_docking` or `/**`; default: the
    /// default parameters; with a pair, `--step`, `--window`, `--levels` and `--iterations`
    /// still set the `lk.*` they name).
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// `--ros-args -p name:=value --params-file F ...` for the pipeline (after --params-file).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub ros_args: Vec<String>,
}

/// `bench --kernel`: what `Kernel::Auto` means in this process.
fn set_kernel(name: &str) -> anyhow::Result<()> {
    let kernel = crate::vision::lk::Kernel::parse(name)
        .ok_or_else(|| anyhow::anyhow!("--kernel must be auto, avx512, avx2, neon or portable"))?;
    crate::vision::lk::grid::set_auto_kernel(kernel);
    Ok(())
}

/// `flow_docking bench`: a pair (files or synthetic) or a sequence; text or JSON on stdout.
pub fn main(a: Args) -> anyhow::Result<()> {
    set_kernel(&a.kernel)?;
    if let Some(bag) = &a.sequence {
        // --runs counts passes over the sequence here (default 50 is for pairs).
        let passes = if a.runs == 50 { 3 } else { a.runs };
        let params = crate::ros::args::params_from_cli(a.params_file.as_deref(), &a.ros_args)?;
        if a.compare_kernels {
            let r = compare_kernels(bag, params, passes, a.max_frames)?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} ({}x{}, flow at {}x{}): {} frames per kernel, interleaved; {}",
                    r.bag,
                    r.width,
                    r.height,
                    r.processing_width,
                    r.processing_height,
                    r.frames,
                    r.cpu
                );
                for k in &r.kernels {
                    println!(
                        "  {:>8} (ran {:>8}): median {:.3} ms, p90 {:.3} ms, grid {:.3} ms, paired ratio to the fastest {:.3}",
                        k.requested,
                        k.ran,
                        k.frame_cpu_ms_median,
                        k.frame_cpu_ms_p90,
                        k.grid_ms_median,
                        k.paired_ratio_to_fastest
                    );
                }
                for k in &r.skipped {
                    println!("  {k:>8}: SKIPPED (not available on this CPU)");
                }
                println!(
                    "fastest: {}; auto ran {} at {:.3}x the fastest",
                    r.fastest, r.auto_ran, r.auto_paired_ratio_to_fastest
                );
            }
            return Ok(());
        }
        let r = run_sequence(bag, params, passes, a.max_frames)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            println!(
                "{} ({}, {}x{} {}): {} frames x {} passes; per frame median {:.2} ms, p90 {:.2} ms (CPU {:.2} / {:.2} ms); FOE patches on {} frames; stages {:?}; kernel {} ({}); {}",
                r.bag,
                r.image_topic,
                r.width,
                r.height,
                r.encoding,
                r.frames / r.passes,
                r.passes,
                r.frame_ms_median,
                r.frame_ms_p90,
                r.frame_cpu_ms_median,
                r.frame_cpu_ms_p90,
                r.frames_with_foe,
                r.stages,
                r.kernel,
                r.kernel_source,
                r.cpu
            );
        }
        return Ok(());
    }
    let frames = match a.frames {
        Some(v) if v.len() == 2 => Some((v[0].clone(), v[1].clone())),
        Some(_) => anyhow::bail!("--frames takes two files"),
        None if a.synthetic => None,
        None => anyhow::bail!("give --frames A B or --synthetic"),
    };
    let (w, h) = a
        .size
        .split_once('x')
        .and_then(|(x, y)| Some((x.parse::<usize>().ok()?, y.parse::<usize>().ok()?)))
        .ok_or_else(|| anyhow::anyhow!("--size must be WxH, e.g. 640x480"))?;
    let lk = LkParams {
        grid_step: a.step,
        window: a.window,
        levels: a.levels,
        max_iterations: a.iterations,
        ..Default::default()
    }
    .sanitised();
    let opts = BenchOptions {
        frames,
        size: (w, h),
        lk,
        runs: a.runs,
        reference: a.reference,
        save_pair: a.save_pair,
        flow_out: a.flow_out,
        params: crate::ros::args::params_from_cli(a.params_file.as_deref(), &a.ros_args)?,
    };
    let report = run(&opts)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.text());
    }
    Ok(())
}
