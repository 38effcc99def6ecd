//! Library side of `flow_docking render SCENARIO --out DIR`: renders a scenario to
//! `DIR/frame_%05d.png` (8-bit grey), `DIR/gt.csv` (ground truth, see `scenario`) and
//! `DIR/scenario.json` (name, description, intrinsics, fps, seed, frame count).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::render::Renderer;
use super::scenario::{self, GT_HEADER, ScenarioOptions};
use crate::vision::GreyImage;

/// Arguments of the `render` subcommand.
#[derive(Clone, Debug)]
pub struct RenderArgs {
    pub scenario: String,
    pub out: PathBuf,
    pub frames: Option<usize>,
    pub size: Option<(u32, u32)>,
    pub seed: u64,
    pub fps: Option<f64>,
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
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("size {s:?} is not WxH"))?;
    let w: u32 = w.trim().parse().map_err(|_| format!("bad width in {s:?}"))?;
    let h: u32 = h.trim().parse().map_err(|_| format!("bad height in {s:?}"))?;
    Ok((w, h))
}

/// Renders the scenario and writes the files; returns a summary.
pub fn run(args: &RenderArgs) -> anyhow::Result<RenderSummary> {
    let opts = ScenarioOptions { frames: args.frames, size: args.size, seed: args.seed, fps: args.fps };
    let sc = scenario::build(&args.scenario, &opts)?;
    fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let k = sc.intrinsics;
    let mut r = Renderer::new(sc.scene.clone(), k)?.with_supersample(sc.supersample)?.with_effects(sc.effects);
    let mut img = GreyImage::default();
    let mut times = Vec::with_capacity(sc.frames());
    let gt_path = args.out.join("gt.csv");
    let mut gt = std::io::BufWriter::new(
        fs::File::create(&gt_path).with_context(|| format!("creating {}", gt_path.display()))?,
    );
    writeln!(gt, "{GT_HEADER}")?;
    for (i, pose) in sc.poses.iter().enumerate() {
        r.set_frame_index(i as u64);
        let t0 = std::time::Instant::now();
        r.render(pose, &mut img);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        write_png(&args.out.join(format!("frame_{i:05}.png")), &img)?;
        writeln!(gt, "{}", sc.ground_truth_row(i).csv())?;
        log::debug!("frame {i} rendered in {:.2} ms", times.last().unwrap());
    }
    gt.flush()?;
    let meta = serde_json::json!({
        "scenario": sc.name,
        "description": sc.description,
        "intrinsics": k,
        "fps": sc.fps,
        "start_stamp_s": sc.start_stamp,
        "frames": sc.frames(),
        "seed": args.seed,
        "supersample": sc.supersample,
        "noise_sigma": sc.effects.noise_sigma,
        "gain_sigma": sc.effects.gain_sigma,
        "offset_sigma": sc.effects.offset_sigma,
    });
    fs::write(args.out.join("scenario.json"), serde_json::to_string_pretty(&meta)?)?;
    times.sort_by(f64::total_cmp);
    let median = times.get(times.len() / 2).copied().unwrap_or(0.0);
    Ok(RenderSummary { frames: sc.frames(), width: k.width, height: k.height, out: args.out.clone(), median_render_ms: median })
}

/// Writes an 8-bit grey PNG.
pub fn write_png(path: &Path, img: &GreyImage) -> anyhow::Result<()> {
    let buf = image::GrayImage::from_raw(img.width as u32, img.height as u32, img.to_u8())
        .context("image buffer size mismatch")?;
    buf.save(path).with_context(|| format!("writing {}", path.display()))?;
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
    }
}
