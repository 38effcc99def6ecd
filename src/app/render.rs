//! Library side of `flow_docking render SCENARIO --out DIR`: renders a scenario to
//! `DIR/frame_%05d.png` (8-bit grey), `DIR/gt.csv` (ground truth, see `scenario`) and
//! `DIR/scenario.json` (name, description, intrinsics, fps, seed, frame count), and hands each
//! frame to an optional [`FrameSink`] — the binary's rosbag2 writer (`DIR/bag/`); `sim` itself
//! stays free of bag/ROS code.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::camera::Intrinsics;
use crate::sim::scenario::{self, GT_HEADER, ScenarioOptions};
use crate::vision::GreyImage;

/// Pixel encoding of the frames handed to the sink.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FrameEncoding {
    #[default]
    Mono8,
    /// Tinted colour render (luma ≈ the grey render), packed R,G,B.
    Rgb8,
    /// As Rgb8 with the channels in B,G,R order.
    Bgr8,
}

impl FrameEncoding {
    /// The sensor_msgs/Image encoding string.
    pub fn ros_name(&self) -> &'static str {
        match self {
            FrameEncoding::Mono8 => "mono8",
            FrameEncoding::Rgb8 => "rgb8",
            FrameEncoding::Bgr8 => "bgr8",
        }
    }

    /// Bytes per pixel.
    pub fn channels(&self) -> usize {
        if *self == FrameEncoding::Mono8 { 1 } else { 3 }
    }
}

impl std::str::FromStr for FrameEncoding {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "mono8" => Ok(FrameEncoding::Mono8),
            "rgb8" => Ok(FrameEncoding::Rgb8),
            "bgr8" => Ok(FrameEncoding::Bgr8),
            o => Err(format!("unknown encoding {o:?} (mono8, rgb8, bgr8)")),
        }
    }
}

/// Arguments of the `render` subcommand.
#[derive(Clone, Debug, Default)]
pub struct RenderArgs {
    pub scenario: String,
    pub out: PathBuf,
    pub frames: Option<usize>,
    pub size: Option<(u32, u32)>,
    pub seed: u64,
    pub fps: Option<f64>,
    /// Encoding of the frames given to the sink (PNGs are always 8-bit grey).
    pub encoding: FrameEncoding,
    /// Target texture and jitter overrides (`ScenarioOptions`).
    pub texture: Option<String>,
    pub jitter_deg: Option<f64>,
}

/// One rendered frame, as handed to a [`FrameSink`].
pub struct RenderedFrame<'a> {
    pub index: usize,
    /// Header stamp (s): `start_stamp + index / fps`.
    pub stamp_s: f64,
    pub width: u32,
    pub height: u32,
    pub encoding: FrameEncoding,
    /// Packed pixels, `width · channels` bytes per row, no padding.
    pub data: &'a [u8],
    pub intrinsics: &'a Intrinsics,
}

/// A consumer of rendered frames (e.g. a rosbag2 writer).
pub trait FrameSink {
    fn frame(&mut self, frame: &RenderedFrame<'_>) -> anyhow::Result<()>;
    /// Called once after the last frame.
    fn finish(&mut self) -> anyhow::Result<()> {
        Ok(())
    }
}

/// What was written.
#[derive(Clone, Debug)]
pub struct RenderSummary {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub out: PathBuf,
    /// Median render time per frame (ms), measured around `Renderer::render` only.
    pub median_render_ms: f64,
}

/// Parses `WxH` (e.g. `640x480`).
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("size {s:?} is not WxH"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|_| format!("bad width in {s:?}"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|_| format!("bad height in {s:?}"))?;
    Ok((w, h))
}

/// Renders the scenario and writes the files; returns a summary.
pub fn run(args: &RenderArgs) -> anyhow::Result<RenderSummary> {
    run_with_sink(args, None)
}

/// As [`run`], also handing every frame to `sink`.
pub fn run_with_sink(
    args: &RenderArgs,
    mut sink: Option<&mut dyn FrameSink>,
) -> anyhow::Result<RenderSummary> {
    let opts = ScenarioOptions {
        frames: args.frames,
        size: args.size,
        seed: args.seed,
        fps: args.fps,
        texture: args.texture.clone(),
        jitter_deg: args.jitter_deg,
    };
    let sc = scenario::build(&args.scenario, &opts)?;
    fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let k = sc.intrinsics;
    let mut r = sc.renderer()?;
    let mut img = GreyImage::default();
    let mut bytes: Vec<u8> = Vec::new();
    let mut times = Vec::with_capacity(sc.frames());
    let gt_path = args.out.join("gt.csv");
    let mut gt = std::io::BufWriter::new(
        fs::File::create(&gt_path).with_context(|| format!("creating {}", gt_path.display()))?,
    );
    writeln!(gt, "{GT_HEADER}")?;
    for (i, pose) in sc.poses.iter().enumerate() {
        r.set_frame_index(i as u64);
        let t0 = std::time::Instant::now();
        if args.encoding == FrameEncoding::Mono8 {
            r.render(pose, &mut img);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            bytes.clear();
            bytes.extend(img.data.iter().map(|&v| v.round().clamp(0.0, 255.0) as u8));
        } else {
            r.render_rgb8(pose, &mut bytes);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            // The PNG is the BT.601 luma of the colour frame (what a decoder sees as grey).
            img.resize(k.width as usize, k.height as usize);
            for (g, px) in img.data.iter_mut().zip(bytes.chunks_exact(3)) {
                *g = crate::sim::texture::LUMA[0] * px[0] as f32
                    + crate::sim::texture::LUMA[1] * px[1] as f32
                    + crate::sim::texture::LUMA[2] * px[2] as f32;
            }
            if args.encoding == FrameEncoding::Bgr8 {
                bytes.chunks_exact_mut(3).for_each(|px| px.swap(0, 2));
            }
        }
        write_png(&args.out.join(format!("frame_{i:05}.png")), &img)?;
        if let Some(sink) = sink.as_deref_mut() {
            sink.frame(&RenderedFrame {
                index: i,
                stamp_s: sc.stamp(i),
                width: k.width,
                height: k.height,
                encoding: args.encoding,
                data: &bytes,
                intrinsics: &k,
            })?;
        }
        writeln!(gt, "{}", sc.ground_truth_row(i).csv())?;
        log::debug!("frame {i} rendered in {:.2} ms", times.last().unwrap());
    }
    gt.flush()?;
    if let Some(sink) = sink.as_deref_mut() {
        sink.finish()?;
    }
    let meta = serde_json::json!({
        "scenario": sc.name,
        "description": sc.description,
        "intrinsics": k,
        "fps": sc.fps,
        "start_stamp_s": sc.start_stamp,
        "frames": sc.frames(),
        "seed": args.seed,
        "supersample": sc.supersample,
        "encoding": args.encoding.ros_name(),
        "noise_sigma": sc.effects.noise_sigma,
        "gain_sigma": sc.effects.gain_sigma,
        "offset_sigma": sc.effects.offset_sigma,
    });
    fs::write(
        args.out.join("scenario.json"),
        serde_json::to_string_pretty(&meta)?,
    )?;
    times.sort_by(f64::total_cmp);
    let median = times.get(times.len() / 2).copied().unwrap_or(0.0);
    Ok(RenderSummary {
        frames: sc.frames(),
        width: k.width,
        height: k.height,
        out: args.out.clone(),
        median_render_ms: median,
    })
}

/// Writes an 8-bit grey PNG.
pub fn write_png(path: &Path, img: &GreyImage) -> anyhow::Result<()> {
    let buf = image::GrayImage::from_raw(img.width as u32, img.height as u32, img.to_u8())
        .context("image buffer size mismatch")?;
    buf.save(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("640x480"), Ok((640, 480)));
        assert_eq!(parse_size("320X240"), Ok((320, 240)));
        assert!(parse_size("640").is_err());
        assert!(parse_size("ax3").is_err());
        assert_eq!("RGB8".parse::<FrameEncoding>(), Ok(FrameEncoding::Rgb8));
        assert!("yuv".parse::<FrameEncoding>().is_err());
        assert_eq!(FrameEncoding::Bgr8.channels(), 3);
    }
}

/// Options of `flow_docking render`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    pub scenario: String,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub frames: Option<usize>,
    /// Image size WxH (focal length scales with the width).
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub fps: Option<f64>,
    /// Encoding of the bag's image messages: mono8, rgb8 or bgr8 (tinted colour render).
    #[arg(long, default_value = "mono8")]
    pub encoding: FrameEncoding,
    /// Do not write the rosbag2 (MCAP) DIR/bag.
    #[arg(long)]
    pub no_bag: bool,
    /// Texture of the target surface: bricks, mottled, grass, bush, gravel, fine_noise, or
    /// an image file (2 m wide).
    #[arg(long)]
    pub texture: Option<String>,
    /// σ of the yaw/pitch jitter walk in degrees (roll: half), instead of the scenario's.
    #[arg(long)]
    pub jitter: Option<f64>,
}

/// `flow_docking render`: the frames, the ground truth and (unless `--no-bag`) the bag.
pub fn main(a: Args) -> anyhow::Result<()> {
    let args = RenderArgs {
        scenario: a.scenario,
        out: a.out,
        frames: a.frames,
        size: a.size,
        seed: a.seed,
        fps: a.fps,
        encoding: a.encoding,
        texture: a.texture,
        jitter_deg: a.jitter,
    };
    let s = if a.no_bag {
        run(&args)?
    } else {
        std::fs::create_dir_all(&args.out)?;
        let mut sink = super::render_bag::BagSink::create(&args.out.join("bag"))?;
        run_with_sink(&args, Some(&mut sink))?
    };
    println!(
        "rendered {} frames {}x{} to {} (median {:.2} ms/frame)",
        s.frames,
        s.width,
        s.height,
        s.out.display(),
        s.median_render_ms
    );
    Ok(())
}
