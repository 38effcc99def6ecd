//! `flow_docking replay`: the node's [`Pipeline`] run open loop over a bag's camera frames.
//!
//! Every image goes through exactly the code the live node runs (`Pipeline::on_frame`); the
//! command it computes is recorded, not applied (the robot in the bag moved as it moved).
//! The supervisor is started at the first frame (as if the `start` service had been called),
//! so the commands show what the controller would have done. Output: one CSV row per image,
//! a figure in the look of the paper's Fig. 6, and a summary with, given ground truth, the
//! relative τ errors of both estimators.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::params::{ParamError, Params};
use crate::pipeline::Pipeline;
use crate::stats::interpolated as percentile;

use crate::bag::frames::{FrameError, FrameReader, FrameStats, TopicSelection, select_topics};
use crate::bag::{Bag, BagError};

/// Errors that stop a replay (per-frame problems are counted, not errors).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Frames(#[from] FrameError),
    #[error("parameters: {0}")]
    Params(#[from] ParamError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("ground truth {path}: {msg}")]
    GroundTruth { path: PathBuf, msg: String },
    #[error("plot {path}: {msg}")]
    Plot { path: PathBuf, msg: String },
}

/// What to read and write.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    pub image_topic: Option<String>,
    pub camera_info_topic: Option<String>,
    pub odom_topic: Option<String>,
    pub csv: Option<PathBuf>,
    pub plot: Option<PathBuf>,
    pub gt: Option<PathBuf>,
    /// Leave the processing-time column empty (byte-identical CSVs across runs).
    pub no_timing: bool,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Stop after this many frames.
    pub max_frames: Option<usize>,
}

/// One CSV row: the output of the pipeline for one image.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayRow {
    /// 0-based index of the image (its pair with the previous image gave the estimate).
    pub frame: usize,
    pub stamp_s: f64,
    /// The header stamp in ns (written exactly as `stamp_s` in the CSV).
    pub stamp_ns: i64,
    /// The τ the controller acts on for this frame, whichever estimate supplied it (the
    /// command's); NaN = none.
    pub tau_s: f64,
    pub tau_foe_s: f64,
    pub tau_centre_s: f64,
    pub divergence_foe: f64,
    pub divergence_centre: f64,
    pub foe_x: f64,
    pub foe_y: f64,
    pub foe_valid: bool,
    pub valid_vectors: usize,
    pub total_vectors: usize,
    pub cmd_speed: f64,
    pub state: &'static str,
    pub reason: &'static str,
    pub measured_speed: f64,
    /// Wall time of `Pipeline::on_frame` in ms.
    pub process_ms: f64,
    pub warning: Option<String>,
    /// Which estimate supplied `tau_s` ("field", "foe", "centre", "prediction", "").
    pub tau_source: &'static str,
    /// The whole-field estimate (`estimator::field`), τ and D = 2/τ.
    pub tau_field_s: f64,
    pub divergence_field: f64,
    /// Its translational FOE (px; may lie outside the image).
    pub heading_x: f64,
    pub heading_y: f64,
}

pub const CSV_HEADER: &str = "frame,stamp_s,tau_s,tau_foe_s,tau_centre_s,divergence_foe,divergence_centre,foe_x,foe_y,foe_valid,valid_vectors,total_vectors,cmd_speed,state,reason,measured_speed,process_ms,warning,tau_source,tau_field_s,divergence_field,heading_x,heading_y";

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

fn quote(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl ReplayRow {
    /// The CSV line (no newline). Empty fields for "no value". `no_timing` empties process_ms.
    pub fn csv_line(&self, no_timing: bool) -> String {
        [
            self.frame.to_string(),
            format!(
                "{}{}.{:09}",
                if self.stamp_ns < 0 { "-" } else { "" },
                self.stamp_ns.unsigned_abs() / 1_000_000_000,
                self.stamp_ns.unsigned_abs() % 1_000_000_000
            ),
            num(self.tau_s),
            num(self.tau_foe_s),
            num(self.tau_centre_s),
            num(self.divergence_foe),
            num(self.divergence_centre),
            num(self.foe_x),
            num(self.foe_y),
            (self.foe_valid as u8).to_string(),
            self.valid_vectors.to_string(),
            self.total_vectors.to_string(),
            num(self.cmd_speed),
            self.state.to_string(),
            self.reason.to_string(),
            num(self.measured_speed),
            if no_timing {
                String::new()
            } else {
                format!("{:.3}", self.process_ms)
            },
            quote(self.warning.as_deref().unwrap_or("")),
            self.tau_source.to_string(),
            num(self.tau_field_s),
            num(self.divergence_field),
            num(self.heading_x),
            num(self.heading_y),
        ]
        .join(",")
    }
}

/// Ground truth per frame (e.g. the renderer's gt.csv: `frame,stamp_s,distance_m,speed_mps,tau_s,…`).
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    pub rows: Vec<GtRow>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtRow {
    pub frame: Option<usize>,
    pub stamp_s: Option<f64>,
    pub tau_s: f64,
    /// True FOE in pixels (optional `foe_x`, `foe_y` columns; NaN when absent).
    pub foe_x: f64,
    pub foe_y: f64,
}

impl GroundTruth {
    /// Reads a CSV with a header naming at least `tau_s` and one of `frame` / `stamp_s`.
    pub fn load(path: &Path) -> Result<GroundTruth, ReplayError> {
        let err = |msg: String| ReplayError::GroundTruth {
            path: path.to_path_buf(),
            msg,
        };
        let mut r = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_path(path)
            .map_err(|e| err(e.to_string()))?;
        let h = r.headers().map_err(|e| err(e.to_string()))?.clone();
        let col = |n: &str| h.iter().position(|x| x == n);
        let tau = col("tau_s").ok_or_else(|| err("no tau_s column".into()))?;
        let (frame, stamp) = (col("frame"), col("stamp_s"));
        let (fx, fy) = (col("foe_x"), col("foe_y"));
        if frame.is_none() && stamp.is_none() {
            return Err(err("needs a frame or stamp_s column".into()));
        }
        let mut rows = Vec::new();
        for (i, rec) in r.records().enumerate() {
            let rec = rec.map_err(|e| err(format!("row {}: {e}", i + 2)))?;
            let f = |c: Option<usize>| {
                c.and_then(|c| rec.get(c))
                    .and_then(|s| s.parse::<f64>().ok())
            };
            rows.push(GtRow {
                frame: f(frame).filter(|v| *v >= 0.0).map(|v| v as usize),
                stamp_s: f(stamp),
                tau_s: f(Some(tau)).unwrap_or(f64::NAN),
                foe_x: f(fx).unwrap_or(f64::NAN),
                foe_y: f(fy).unwrap_or(f64::NAN),
            });
        }
        Ok(GroundTruth { rows })
    }

    /// The truth row of a replay row: by stamp (nearest within 1 ms) when the truth has
    /// stamps, else by frame index.
    pub fn row_for(&self, row: &ReplayRow) -> Option<&GtRow> {
        if self.rows.iter().any(|r| r.stamp_s.is_some()) {
            let (d, r) = self
                .rows
                .iter()
                .filter_map(|r| r.stamp_s.map(|s| ((s - row.stamp_s).abs(), r)))
                .min_by(|a, b| a.0.total_cmp(&b.0))?;
            (d <= 1e-3).then_some(r)
        } else {
            self.rows.iter().find(|r| r.frame == Some(row.frame))
        }
    }

    /// True τ for a replay row (see [`row_for`](Self::row_for)), if finite.
    pub fn tau_for(&self, row: &ReplayRow) -> Option<f64> {
        self.row_for(row).map(|r| r.tau_s).filter(|t| t.is_finite())
    }
}

/// Relative τ errors |τ̂ − τ|/τ of one estimator over the evaluated frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TauErrors {
    /// Frames with both an estimate and a truth.
    pub n: usize,
    /// Frames evaluated (with a truth), estimate or not.
    pub of: usize,
    pub median: f64,
    pub p90: f64,
}

/// τ errors of each estimator over the last two thirds of the rows (the first third is the
/// start-up of the flow, as in the paper's evaluation of Fig. 6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorErrors {
    pub field: TauErrors,
    pub foe: TauErrors,
    pub centre: TauErrors,
    /// The τ the law acted on (`tau_s`, any source).
    pub acted: TauErrors,
}

impl EstimatorErrors {
    pub fn named(&self) -> [(&'static str, &TauErrors); 4] {
        [
            ("tau_field", &self.field),
            ("tau_foe", &self.foe),
            ("tau_centre", &self.centre),
            ("tau (acted on)", &self.acted),
        ]
    }
}

/// τ errors of every estimator (see [`EstimatorErrors`]).
pub fn tau_errors(rows: &[ReplayRow], gt: &GroundTruth) -> EstimatorErrors {
    let start = rows.len() / 3;
    let eval = |pick: fn(&ReplayRow) -> f64| {
        let mut of = 0;
        let mut e: Vec<f64> = Vec::new();
        for r in &rows[start..] {
            if let Some(t) = gt.tau_for(r).filter(|t| *t > 0.0) {
                of += 1;
                let est = pick(r);
                if est.is_finite() {
                    e.push((est - t).abs() / t);
                }
            }
        }
        e.sort_by(f64::total_cmp);
        TauErrors {
            n: e.len(),
            of,
            median: percentile(&e, 0.5),
            p90: percentile(&e, 0.9),
        }
    };
    EstimatorErrors {
        field: eval(|r| r.tau_field_s),
        foe: eval(|r| r.tau_foe_s),
        centre: eval(|r| r.tau_centre_s),
        acted: eval(|r| r.tau_s),
    }
}

/// Result of a replay.
#[derive(Clone, Debug)]
pub struct ReplayReport {
    pub topics: TopicSelection,
    pub rows: Vec<ReplayRow>,
    pub frames: FrameStats,
    /// Rows whose selected estimate is valid.
    pub estimates: usize,
    pub mean_process_ms: f64,
    pub wall_s: f64,
    pub tau_errors: Option<EstimatorErrors>,
    pub truth: Option<GroundTruth>,
}

impl ReplayReport {
    /// The figure's rows (`plot::replay` takes plain rows, not this report).
    pub fn figure(&self) -> crate::plot::replay::ReplayFigure {
        let rows = self
            .rows
            .iter()
            .map(|row| {
                let truth = self.truth.as_ref().and_then(|g| g.row_for(row));
                crate::plot::replay::ReplayPlotRow {
                    frame: row.frame,
                    tau_foe_s: row.tau_foe_s,
                    tau_centre_s: row.tau_centre_s,
                    tau_field_s: row.tau_field_s,
                    truth_tau_s: truth.map(|g| g.tau_s).filter(|t| t.is_finite()),
                    foe_x: row.foe_x,
                    foe_y: row.foe_y,
                    truth_foe_x: truth.map_or(f64::NAN, |g| g.foe_x),
                    truth_foe_y: truth.map_or(f64::NAN, |g| g.foe_y),
                    cmd_speed: row.cmd_speed,
                    measured_speed: row.measured_speed,
                }
            })
            .collect();
        crate::plot::replay::ReplayFigure {
            image_topic: self.topics.image.clone(),
            estimates: self.estimates,
            rows,
        }
    }

    /// The human summary printed at the end of `flow_docking replay`.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let f = &self.frames;
        s.push_str(&format!(
            "image topic {}{}; camera_info {}; odometry {}\n",
            self.topics.image,
            if self.topics.compressed {
                " (compressed)"
            } else {
                ""
            },
            self.topics.camera_info.as_deref().unwrap_or("none"),
            self.topics.odom.as_deref().unwrap_or("none")
        ));
        s.push_str(&format!(
            "frames {}  estimates {}  mean processing {:.2} ms  ({:.1} frames/s wall)\n",
            self.rows.len(),
            self.estimates,
            self.mean_process_ms,
            if self.wall_s > 0.0 {
                self.rows.len() as f64 / self.wall_s
            } else {
                0.0
            }
        ));
        let r = &f.read;
        if !r.clean() || f.decode_errors > 0 || f.dropped_out_of_order > 0 || f.bad_camera_info > 0
        {
            s.push_str(&format!(
                "warnings: {} undecodable images, {} bad camera_info, {} out-of-order/duplicate images dropped, {} unreadable chunks, {} unreadable records{}\n",
                f.decode_errors,
                f.bad_camera_info,
                f.dropped_out_of_order,
                r.bad_chunks,
                r.bad_records,
                if r.truncated { ", bag truncated (read up to the damage)" } else { "" }
            ));
        }
        if let Some(errors) = &self.tau_errors {
            for (name, e) in errors.named() {
                s.push_str(&format!(
                    "{name}: relative error over the last 2/3 of frames: median {:.3}, p90 {:.3} ({} of {} frames with an estimate)\n",
                    e.median, e.p90, e.n, e.of
                ));
            }
        }
        s
    }
}

/// Replays `bag` through a fresh [`Pipeline`] with `params`.
pub fn replay(
    bag: &Bag,
    params: Params,
    opts: &ReplayOptions,
) -> Result<ReplayReport, ReplayError> {
    let sel = select_topics(
        bag,
        opts.image_topic.as_deref(),
        opts.camera_info_topic.as_deref(),
        opts.odom_topic.as_deref(),
    )?;
    log::info!(
        "replaying {} (camera_info: {}, odometry: {})",
        sel.image,
        sel.camera_info.as_deref().unwrap_or("none"),
        sel.odom.as_deref().unwrap_or("none")
    );
    let truth = opts.gt.as_deref().map(GroundTruth::load).transpose()?;
    let mut pipeline = Pipeline::new(params)?;
    let total = bag.topic(&sel.image).and_then(|t| t.message_count);
    let bar = if opts.progress {
        let b = match total {
            Some(n) => indicatif::ProgressBar::new(n),
            None => indicatif::ProgressBar::new_spinner(),
        };
        b.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames {per_sec} eta {eta}",
        ) {
            b.set_style(style);
        }
        Some(b)
    } else {
        None
    };
    let mut csv = match &opts.csv {
        Some(p) => {
            let f = std::fs::File::create(p).map_err(|source| ReplayError::Io {
                path: p.clone(),
                source,
            })?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(w, "{CSV_HEADER}").map_err(|source| ReplayError::Io {
                path: p.clone(),
                source,
            })?;
            Some((p.clone(), w))
        }
        None => None,
    };
    let mut reader = if pipeline.params().camera_rectified {
        FrameReader::rectified(bag, sel.clone())?
    } else {
        FrameReader::new(bag, sel.clone())?
    };
    let mut rows = Vec::new();
    let t_start = Instant::now();
    let mut started = false;
    for f in reader.by_ref() {
        if opts.max_frames.is_some_and(|m| rows.len() >= m) {
            break;
        }
        if !started {
            pipeline.start(f.stamp);
            started = true;
        }
        let frame = f.as_frame();
        let t0 = Instant::now();
        let out = pipeline.on_frame(&frame);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let e = out.estimate.as_ref();
        let g = |v: fn(&crate::estimator::types::Estimate) -> f64| e.map_or(f64::NAN, v);
        let row = ReplayRow {
            frame: f.index,
            stamp_s: f.stamp,
            stamp_ns: f.stamp_ns,
            tau_s: out.command.tau,
            tau_foe_s: g(|e| e.tau_foe),
            tau_centre_s: g(|e| e.tau_centre),
            divergence_foe: g(|e| e.divergence_foe),
            divergence_centre: g(|e| e.divergence_centre),
            foe_x: e.filter(|e| e.foe.valid).map_or(f64::NAN, |e| e.foe.x),
            foe_y: e.filter(|e| e.foe.valid).map_or(f64::NAN, |e| e.foe.y),
            foe_valid: e.is_some_and(|e| e.foe.valid),
            valid_vectors: e.map_or(0, |e| e.valid_vectors),
            total_vectors: e.map_or(0, |e| e.total_vectors),
            cmd_speed: out.command.speed,
            state: out.command.state.as_str(),
            reason: out.command.reason.as_str(),
            measured_speed: f.measured_speed.unwrap_or(f64::NAN),
            process_ms: ms,
            warning: out.warning.clone(),
            tau_source: out.command.tau_source.as_str(),
            tau_field_s: g(|e| e.field.tau),
            divergence_field: g(|e| e.field.divergence),
            heading_x: g(|e| e.field.heading_x),
            heading_y: g(|e| e.field.heading_y),
        };
        if let Some((p, w)) = &mut csv {
            writeln!(w, "{}", row.csv_line(opts.no_timing)).map_err(|source| ReplayError::Io {
                path: p.clone(),
                source,
            })?;
        }
        rows.push(row);
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    let wall_s = t_start.elapsed().as_secs_f64();
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    if let Some((p, mut w)) = csv {
        w.flush().map_err(|source| ReplayError::Io {
            path: p.clone(),
            source,
        })?;
    }
    let mut frames = reader.stats.clone();
    frames.read = reader.read_stats();
    let estimates = rows.iter().filter(|r| r.tau_s.is_finite()).count();
    let mean_process_ms = if rows.is_empty() {
        0.0
    } else {
        rows.iter().map(|r| r.process_ms).sum::<f64>() / rows.len() as f64
    };
    let tau_errors = truth.as_ref().map(|gt| tau_errors(&rows, gt));
    let report = ReplayReport {
        topics: sel,
        rows,
        frames,
        estimates,
        mean_process_ms,
        wall_s,
        tau_errors,
        truth,
    };
    if let Some(p) = &opts.plot {
        crate::plot::replay::plot_replay(&report.figure(), p).map_err(|msg| ReplayError::Plot {
            path: p.clone(),
            msg,
        })?;
    }
    Ok(report)
}

/// Node name whose section of a params file applies (`/**` applies too).
pub const NODE_NAME: &str = "flow_docking";

/// Bag reading alone (read, decompress, CDR-decode, order the frames), for throughput.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReadThroughput {
    pub frames: usize,
    /// Image payload bytes delivered.
    pub bytes: u64,
    pub seconds: f64,
}

impl ReadThroughput {
    pub fn frames_per_s(&self) -> f64 {
        if self.seconds > 0.0 {
            self.frames as f64 / self.seconds
        } else {
            0.0
        }
    }
}

/// Reads the frames a replay would use without running the pipeline.
pub fn read_only(bag: &Bag, opts: &ReplayOptions) -> Result<ReadThroughput, ReplayError> {
    let sel = select_topics(
        bag,
        opts.image_topic.as_deref(),
        opts.camera_info_topic.as_deref(),
        opts.odom_topic.as_deref(),
    )?;
    let t = Instant::now();
    let (mut frames, mut bytes) = (0usize, 0u64);
    for f in FrameReader::new(bag, sel)? {
        if opts.max_frames.is_some_and(|m| frames >= m) {
            break;
        }
        frames += 1;
        bytes += f.image.data.len() as u64;
    }
    Ok(ReadThroughput {
        frames,
        bytes,
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// Options of `flow_docking replay`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// rosbag2 directory, or a single .mcap / .db3 file.
    pub bag: PathBuf,
    /// ROS 2 parameters file (section `flow_docking` or `/**`).
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Write one CSV row per image here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Write the figure here (.png or .svg).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Ground-truth CSV (columns frame and/or stamp_s, tau_s), e.g. the renderer's gt.csv.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Image topic (sensor_msgs/Image or CompressedImage); default: the bag's only camera.
    #[arg(long)]
    pub image_topic: Option<String>,
    /// CameraInfo topic; default: the image's sibling camera_info or the only one.
    #[arg(long)]
    pub camera_info_topic: Option<String>,
    /// Odometry topic for the measured speed column; default: the only nav_msgs/Odometry.
    #[arg(long)]
    pub odom_topic: Option<String>,
    /// Leave process_ms empty so that runs give byte-identical CSVs.
    #[arg(long)]
    pub no_timing: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// Only read and decode the frames (bag-reading throughput), no pipeline.
    #[arg(long)]
    pub read_only: bool,
    /// `--ros-args -p name:=value --params-file F ...` (applied after --params-file).
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub ros_args: Vec<String>,
}

/// `flow_docking replay`: the summary on stdout, CSV and figure where asked.
pub fn main(a: Args) -> anyhow::Result<()> {
    let params = crate::ros::args::params_from_cli(a.params_file.as_deref(), &a.ros_args)?;
    let bag = Bag::open(&a.bag)?;
    let opts = ReplayOptions {
        image_topic: a.image_topic,
        camera_info_topic: a.camera_info_topic,
        odom_topic: a.odom_topic,
        csv: a.csv,
        plot: a.plot,
        gt: a.gt,
        no_timing: a.no_timing,
        progress: !a.quiet,
        max_frames: a.max_frames,
    };
    if a.read_only {
        let r = read_only(&bag, &opts)?;
        println!(
            "read {} frames ({:.1} MB of pixels) in {:.3} s: {:.1} frames/s",
            r.frames,
            r.bytes as f64 / 1e6,
            r.seconds,
            r.frames_per_s()
        );
        return Ok(());
    }
    let report = replay(&bag, params, &opts)?;
    print!("{}", report.summary());
    Ok(())
}
