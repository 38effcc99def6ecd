//! Scenarios reproducing the paper's image sequences (Sec. IV) plus harder variants, with their
//! ground truth.
//!
//! | name | surface | motion (paper) |
//! |---|---|---|
//! | `looming_wall` | heavily textured ("mottled") wall filling the view | 3 cm/frame from 3 m, yaw/pitch jitter (indoor) |
//! | `looming_bush` | bush/hedge wall, grass floor, sky | 13 cm/frame from 9 m, yaw/pitch/roll jitter (walked bicycle) |
//! | `looming_bricks` | brick wall, grass floor, sky | 20.5 cm/frame from 9 m, yaw/pitch/roll jitter |
//! | `fig5` | fronto-parallel textured wall, f = 188 px | constant speed along the heading, random yaw rate \|ω_y\| ≤ 0.1 rad/s per frame (Fig. 5) |
//! | `floor_wall` | wall plus a visible gravel floor (lower ~40 % of the image at 4 m), camera 0.3 m high tilted 2.3° down | 2 cm/frame from 4 m |
//! | `pallet` | a pallet load (box) standing proud of a corrugated wall, floor | 2 cm/frame toward the box front |
//! | `jitter_strong` | textured wall, floor far below, 15 fps | 2.5 cm/frame from 3 m, yaw/pitch jitter σ 0.6°: the flow's zero leaves the image on many frames |
//! | `floor_close` | wall above a gravel floor, camera 0.15 m high: the floor starts just below the FOE | 2 cm/frame from 3 m, mild jitter |
//! | `slanted_wall` | brick wall slanted 20° to the path, floor | 2 cm/frame from 3 m, mild jitter |
//! | `hedge` | non-planar hedge (bush texture on a corrugated relief, ±12 cm), grass floor | 3 cm/frame from 4 m, outdoor jitter |
//!
//! `--texture NAME|FILE` replaces the target surface's texture (bricks, mottled, grass, bush,
//! gravel, fine_noise, or an image file, 2 m wide) and `--jitter DEG` the σ of the yaw and pitch
//! jitter (roll: half), so any scenario can be varied beyond its defaults.
//!
//! Jitter is a mean-reverting random walk per angle, `a_k = 0.8 a_{k−1} + N(0, σ)`, so the
//! frame-to-frame rotation is a few mrad and the absolute angles stay bounded (≈ 1.7 σ).
//! Frame k is stamped `start_stamp + k / fps`. Textures are seeded from the scenario seed and
//! shared through [`Texture::shared`]: building the same scenario again while an earlier
//! `Scene` is alive costs no baking (bakes take ~1–3 s per scenario at 2048² texels).
//!
//! # Ground truth per frame k ([`GtRow`])
//! - `distance_m`: distance from the optical centre to the first surface along the optical
//!   axis at pose k.
//! - `speed_mps`: the camera velocity over the interval (k−1, k] (frame 0: [0, 1]),
//!   `v = (p_k − p_{k−1})·fps`, projected on the optical axis of pose k.
//! - `tau_s = distance_m / speed_mps` (eq. 2 with T_r the axial speed, τ > 0 on approach).
//! - `foe_x, foe_y`: the pixel (in frame k−1) whose exact displacement k−1 → k is zero
//!   ([`Scene::foe_between`]); frame 0 uses the motion 0 → 1. Empty when there is none:
//!   the rotation is too large for the translation (for pure yaw on a fronto-parallel wall the
//!   zero of eq. 7 exists only while T/Z ≥ 2|ω_y|), or the zero falls off every surface (sky).

use std::sync::Arc;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::render::Effects;
use super::scene::{CameraPose, Scene};
use super::texture::{ProceduralKind, ProceduralSpec, Texture, mix64};
use crate::camera::Intrinsics;

/// Names accepted by [`build`].
pub const NAMES: &[&str] = &[
    "looming_wall",
    "looming_bush",
    "looming_bricks",
    "fig5",
    "floor_wall",
    "pallet",
    "jitter_strong",
    "floor_close",
    "slanted_wall",
    "hedge",
];

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("unknown scenario {0:?} (known: {known})", known = NAMES.join(", "))]
    Unknown(String),
    #[error("image size {0}x{1} must be between 16x16 and 4096x4096")]
    BadSize(u32, u32),
    #[error("fps {0} must be finite and in (0, 1000]")]
    BadFps(f64),
    #[error("frame count {0} must be 2..=100000")]
    BadFrames(usize),
    #[error(
        "texture {0:?}: neither a procedural texture (bricks, mottled, grass, bush, gravel, fine_noise) nor a readable image: {1}"
    )]
    BadTexture(String, String),
    #[error("jitter {0}° must be finite and in [0, 10]")]
    BadJitter(f64),
}

/// Overrides for a scenario's defaults.
#[derive(Clone, Debug, Default)]
pub struct ScenarioOptions {
    pub frames: Option<usize>,
    /// Image size; focal lengths scale with the width (the field of view is kept).
    pub size: Option<(u32, u32)>,
    pub seed: u64,
    pub fps: Option<f64>,
    /// The target surface's texture instead of the scenario's: a procedural name or an image
    /// file (2 m wide).
    pub texture: Option<String>,
    /// σ of the yaw and pitch jitter walk in degrees (roll: half) instead of the scenario's.
    pub jitter_deg: Option<f64>,
}

/// A fully specified sequence: world, camera, the true pose of every frame, effects.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub scene: Scene,
    pub intrinsics: Intrinsics,
    pub fps: f64,
    pub start_stamp: f64,
    /// The true camera pose of each frame (jitter included: these are what is rendered).
    pub poses: Vec<CameraPose>,
    /// Sensor effects (noise, flicker); pose jitter is already in `poses`.
    pub effects: Effects,
    pub supersample: u32,
}

/// One row of `gt.csv` (see the module docs for definitions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtRow {
    pub frame: usize,
    pub stamp_s: f64,
    pub distance_m: f64,
    pub speed_mps: f64,
    pub tau_s: f64,
    pub yaw_rad: f64,
    pub pitch_rad: f64,
    pub roll_rad: f64,
    pub foe_x: Option<f64>,
    pub foe_y: Option<f64>,
}

/// The `gt.csv` header.
pub const GT_HEADER: &str =
    "frame,stamp_s,distance_m,speed_mps,tau_s,yaw_rad,pitch_rad,roll_rad,foe_x,foe_y";

impl GtRow {
    /// A CSV line (no newline); NaN for an undefined distance/τ, empty FOE fields when none.
    pub fn csv(&self) -> String {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.4}")).unwrap_or_default();
        format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{}",
            self.frame,
            self.stamp_s,
            self.distance_m,
            self.speed_mps,
            self.tau_s,
            self.yaw_rad,
            self.pitch_rad,
            self.roll_rad,
            f(self.foe_x),
            f(self.foe_y)
        )
    }
}

impl Scenario {
    /// The renderer of this scenario's frames: its scene through its camera, with its
    /// supersampling and sensor effects (render frame k after `set_frame_index(k)`).
    pub fn renderer(&self) -> Result<super::render::Renderer, super::render::RenderError> {
        Ok(
            super::render::Renderer::new(self.scene.clone(), self.intrinsics)?
                .with_supersample(self.supersample)?
                .with_effects(self.effects),
        )
    }

    /// Frame `k` in grey as a camera delivers it: rendered by `r` (this scenario's
    /// [`Scenario::renderer`]) with frame k's sensor effects, rounded to 8-bit grey levels.
    pub fn render_grey8(
        &self,
        r: &mut super::render::Renderer,
        k: usize,
        img: &mut crate::vision::GreyImage,
    ) {
        r.set_frame_index(k as u64);
        r.render(&self.poses[k], img);
        img.data
            .iter_mut()
            .for_each(|v| *v = v.round().clamp(0.0, 255.0));
    }

    /// Frame `k` as the pipeline takes it: `img` (rendered by [`Scenario::render_grey8`]) with
    /// frame k's stamp and this scenario's intrinsics, no odometry.
    pub fn frame<'a>(
        &self,
        k: usize,
        img: &'a crate::vision::GreyImage,
    ) -> crate::pipeline::Frame<'a> {
        crate::pipeline::Frame {
            stamp: self.stamp(k),
            image: crate::pipeline::FrameImage::Grey(img),
            intrinsics: Some(self.intrinsics),
            measured_speed: None,
        }
    }

    pub fn frames(&self) -> usize {
        self.poses.len()
    }

    pub fn stamp(&self, k: usize) -> f64 {
        self.start_stamp + k as f64 / self.fps
    }

    /// Ground truth of frame k (see the module docs).
    pub fn ground_truth_row(&self, k: usize) -> GtRow {
        let n = self.poses.len();
        let (a, b) = if k == 0 {
            (0, 1.min(n - 1))
        } else {
            (k - 1, k)
        };
        let pose = &self.poses[k];
        let v = (self.poses[b].position - self.poses[a].position) * self.fps;
        let speed = v.dot(&pose.optical_axis());
        let distance = self
            .scene
            .distance_along_optical_axis(pose)
            .unwrap_or(f64::NAN);
        let tau = if speed.abs() > 1e-12 {
            distance / speed
        } else {
            f64::NAN
        };
        let foe = if a != b {
            self.scene
                .foe_between(&self.poses[a], &self.poses[b], &self.intrinsics)
        } else {
            None
        };
        GtRow {
            frame: k,
            stamp_s: self.stamp(k),
            distance_m: distance,
            speed_mps: speed,
            tau_s: tau,
            yaw_rad: pose.yaw,
            pitch_rad: pose.pitch,
            roll_rad: pose.roll,
            foe_x: foe.map(|f| f.0),
            foe_y: foe.map(|f| f.1),
        }
    }

    pub fn ground_truth(&self) -> Vec<GtRow> {
        (0..self.poses.len())
            .map(|k| self.ground_truth_row(k))
            .collect()
    }
}

/// Rotation jitter σ per angle (rad) of the mean-reverting walk.
#[derive(Clone, Copy, Debug, Default)]
pub struct Jitter {
    pub yaw: f64,
    pub pitch: f64,
    pub roll: f64,
}

/// Poses of a straight approach: `frames` poses from `start`, moving `step` metres per frame
/// along the world direction `dir`, with base pitch `pitch0` and rotation jitter.
pub fn straight_approach(
    start: Vector3<f64>,
    dir: Vector3<f64>,
    step: f64,
    frames: usize,
    pitch0: f64,
    jitter: Jitter,
    seed: u64,
) -> Vec<CameraPose> {
    let dir = dir.normalize();
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(seed ^ 0x717E));
    let mut a = [0.0f64; 3];
    let sig = [jitter.yaw, jitter.pitch, jitter.roll];
    (0..frames)
        .map(|k| {
            if k > 0 {
                for i in 0..3 {
                    a[i] = 0.8 * a[i] + sig[i] * normal(&mut rng);
                }
            }
            let p = start + dir * (step * k as f64);
            CameraPose::new(
                p.x,
                p.y,
                p.z,
                dir.y.atan2(dir.x) + a[0],
                pitch0 + a[1],
                a[2],
            )
        })
        .collect()
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn tex(spec: ProceduralSpec) -> Arc<Texture> {
    Texture::shared(&spec)
}

/// The target texture: the override (`name` or image file), else the scenario's `default`.
fn target_texture(
    over: Option<&str>,
    seed: u64,
    default: ProceduralSpec,
) -> Result<Arc<Texture>, ScenarioError> {
    let Some(name) = over else {
        return Ok(tex(default));
    };
    let spec = match name {
        "bricks" => ProceduralSpec::bricks(seed),
        "mottled" => ProceduralSpec::mottled(seed),
        "grass" => ProceduralSpec::grass(seed),
        "bush" => ProceduralSpec::bush(seed),
        "gravel" => ProceduralSpec::gravel(seed),
        "fine_noise" => ProceduralSpec::fine_noise(seed),
        file => {
            return Texture::from_image_file(std::path::Path::new(file), [2.0, 2.0])
                .map(Arc::new)
                .map_err(|e| ScenarioError::BadTexture(file.to_string(), e.to_string()));
        }
    };
    Ok(tex(spec))
}

/// Builds a named scenario.
pub fn build(name: &str, opts: &ScenarioOptions) -> Result<Scenario, ScenarioError> {
    if !NAMES.contains(&name) {
        return Err(ScenarioError::Unknown(name.to_string()));
    }
    let (w, h) = opts.size.unwrap_or((320, 240));
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        return Err(ScenarioError::BadSize(w, h));
    }
    let fps = opts.fps.unwrap_or(match name {
        "fig5" => 25.0,
        "jitter_strong" | "floor_close" | "slanted_wall" | "hedge" => 15.0,
        _ => 10.0,
    });
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        return Err(ScenarioError::BadFps(fps));
    }
    if let Some(n) = opts.frames
        && !(2..=100_000).contains(&n)
    {
        return Err(ScenarioError::BadFrames(n));
    }
    if let Some(j) = opts.jitter_deg
        && !(j.is_finite() && (0.0..=10.0).contains(&j))
    {
        return Err(ScenarioError::BadJitter(j));
    }
    // ≈ 60° horizontal field of view unless the paper fixes f.
    let f_per_width = if name == "fig5" { 188.0 / 320.0 } else { 0.875 };
    let f = f_per_width * w as f64;
    let k = Intrinsics {
        width: w,
        height: h,
        fx: f,
        fy: f,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        distortion: crate::camera::Distortion::None,
    };
    let e = Env {
        opts,
        fps,
        seed: opts.seed,
    };
    let (description, scene, poses, effects) = match name {
        "looming_wall" => looming_wall(&e)?,
        "looming_bush" => looming_bush(&e)?,
        "looming_bricks" => looming_bricks(&e)?,
        "fig5" => fig5(&e)?,
        "floor_wall" => floor_wall(&e)?,
        "jitter_strong" => jitter_strong(&e)?,
        "floor_close" => floor_close(&e)?,
        "slanted_wall" => slanted_wall(&e)?,
        "hedge" => hedge(&e)?,
        _ => pallet(&e)?,
    };
    Ok(Scenario {
        name: name.to_string(),
        description: description.to_string(),
        scene,
        intrinsics: k,
        fps,
        start_stamp: 1000.0,
        poses,
        effects,
        supersample: 2,
    })
}

/// A scenario's parts: description, scene, camera poses, sensor effects.
type Parts = (&'static str, Scene, Vec<CameraPose>, Effects);

/// Indoor vehicle jitter (rad, σ of the walk per frame).
const INDOOR: Jitter = Jitter {
    yaw: 0.001,
    pitch: 0.001,
    roll: 0.0,
};
/// Outdoor vehicle jitter.
const OUTDOOR: Jitter = Jitter {
    yaw: 0.0025,
    pitch: 0.0025,
    roll: 0.002,
};

/// What every scenario's builder reads: the options, the frame rate and the seed.
struct Env<'a> {
    opts: &'a ScenarioOptions,
    fps: f64,
    seed: u64,
}

impl Env<'_> {
    /// The seed of part `k` of the scenario (textures, poses, noise), from the batch seed.
    fn ts(&self, k: u64) -> u64 {
        mix64(self.seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    /// Frames: the option, else the scenario's default.
    fn frames(&self, default: usize) -> usize {
        self.opts.frames.unwrap_or(default)
    }

    /// The vehicle jitter: `--jitter` degrees (roll half) when given, else `default`.
    fn jit(&self, default: Jitter) -> Jitter {
        match self.opts.jitter_deg {
            Some(d) => {
                let r = d.to_radians();
                Jitter {
                    yaw: r,
                    pitch: r,
                    roll: 0.5 * r,
                }
            }
            None => default,
        }
    }

    /// The target surface's texture: `--texture` when given, else `default`.
    fn target(&self, default: ProceduralSpec) -> Result<Arc<Texture>, ScenarioError> {
        target_texture(self.opts.texture.as_deref(), self.ts(1), default)
    }

    /// A straight approach along +x from (0, 0, `height`) at `step` m per frame, the camera
    /// pitched down by `tilt` (rad), with vehicle jitter [`jit`](Self::jit)`(jitter)`;
    /// `frames` unless `--frames` says otherwise.
    fn approach(
        &self,
        height: f64,
        step: f64,
        frames: usize,
        tilt: f64,
        jitter: Jitter,
    ) -> Vec<CameraPose> {
        straight_approach(
            Vector3::new(0.0, 0.0, height),
            Vector3::x(),
            step,
            self.frames(frames),
            tilt,
            self.jit(jitter),
            self.ts(2),
        )
    }

    /// Mild indoor sensor noise.
    fn mild(&self) -> Effects {
        Effects {
            noise_sigma: 1.0,
            seed: self.ts(99),
            ..Effects::default()
        }
    }

    /// Outdoor sensor noise with gain and offset flicker.
    fn outdoor_fx(&self) -> Effects {
        Effects {
            noise_sigma: 2.0,
            gain_sigma: 0.01,
            offset_sigma: 0.5,
            seed: self.ts(99),
            ..Effects::default()
        }
    }
}

fn looming_wall(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(200.0);
    s.add_wall(
        3.0,
        0.0,
        16.0,
        [-4.0, 6.0],
        e.target(ProceduralSpec::mottled(e.ts(1)))?,
    );
    let poses = e.approach(1.0, 0.03, 90, 0.0, INDOOR);
    Ok((
        "heavily textured wall, 3 cm/frame from 3 m, indoor yaw/pitch jitter",
        s,
        poses,
        e.mild(),
    ))
}

fn looming_bush(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(225.0);
    s.add_wall(
        9.0,
        0.0,
        40.0,
        [0.0, 5.0],
        e.target(ProceduralSpec::bush(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::grass(e.ts(3))), 0.9);
    let poses = e.approach(1.0, 0.13, 65, 0.0, OUTDOOR);
    Ok((
        "bush/hedge with grass floor, 13 cm/frame from 9 m, yaw/pitch/roll jitter",
        s,
        poses,
        e.outdoor_fx(),
    ))
}

fn looming_bricks(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(225.0);
    s.add_wall(
        9.0,
        0.0,
        40.0,
        [0.0, 6.0],
        e.target(ProceduralSpec::bricks(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::grass(e.ts(3))), 0.9);
    let poses = e.approach(1.0, 0.205, 41, 0.0, OUTDOOR);
    Ok((
        "brick wall with grass floor, 20.5 cm/frame from 9 m, yaw/pitch/roll jitter",
        s,
        poses,
        e.outdoor_fx(),
    ))
}

fn fig5(e: &Env) -> Result<Parts, ScenarioError> {
    let n = e.frames(105);
    let mut s = Scene::new(200.0);
    s.add_wall(
        2.4,
        0.0,
        40.0,
        [-10.0, 12.0],
        e.target(ProceduralSpec::mottled(e.ts(1)))?,
    );
    // 0.5 m/s along the heading from 2.4 m (τ ≤ 4.8 s: for |ω_y| ≤ 0.1 rad/s a zero of
    // the flow exists, T/Z ≥ 2|ω_y|, and lies inside a 188 px-focal image, eq. 23);
    // yaw rate uniform in [−0.1, 0.1] rad/s per frame, its sign flipped when the
    // heading would leave ±0.05 rad (stays ~fronto-parallel).
    let dt = 1.0 / e.fps;
    let step = 0.5 * dt;
    let mut rng = ChaCha8Rng::seed_from_u64(e.ts(2));
    let mut p = Vector3::new(0.0, 0.0, 1.0);
    let mut yaw = 0.0f64;
    let mut poses = Vec::with_capacity(n);
    for kk in 0..n {
        if kk > 0 {
            let mut w: f64 = rng.random_range(-0.1..=0.1);
            if (yaw + w * dt).abs() > 0.05 {
                w = -w;
            }
            // Move along the mean heading of the interval, then turn.
            let mid = yaw + 0.5 * w * dt;
            p += Vector3::new(mid.cos(), mid.sin(), 0.0) * step;
            yaw += w * dt;
        }
        poses.push(CameraPose::new(p.x, p.y, p.z, yaw, 0.0, 0.0));
    }
    Ok((
        "Fig. 5: fronto-parallel wall from 2.4 m, f = 188 px, 0.5 m/s, random |ω_y| ≤ 0.1 rad/s",
        s,
        poses,
        Effects::default(),
    ))
}

fn floor_wall(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(190.0);
    s.add_wall(
        4.0,
        0.0,
        20.0,
        [0.0, 2.5],
        e.target(ProceduralSpec::mottled(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::gravel(e.ts(3))), 0.85);
    let poses = e.approach(0.3, 0.02, 170, 0.04, INDOOR);
    Ok((
        "textured wall above a visible gravel floor, camera 0.3 m high tilted 2.3° down, 2 cm/frame from 4 m",
        s,
        poses,
        e.mild(),
    ))
}

fn jitter_strong(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(200.0);
    s.add_wall(
        3.0,
        0.0,
        16.0,
        [0.0, 5.0],
        e.target(ProceduralSpec::mottled(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::gravel(e.ts(3))), 0.85);
    let poses = e.approach(
        1.2,
        0.025,
        100,
        0.0,
        Jitter {
            yaw: 0.6f64.to_radians(),
            pitch: 0.6f64.to_radians(),
            roll: 0.3f64.to_radians(),
        },
    );
    Ok((
        "textured wall, 2.5 cm/frame from 3 m at 15 fps, strong yaw/pitch jitter (σ 0.6°): the flow's zero often off-image",
        s,
        poses,
        e.mild(),
    ))
}

fn floor_close(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(190.0);
    s.add_wall(
        3.0,
        0.0,
        20.0,
        [0.0, 3.0],
        e.target(ProceduralSpec::bricks(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::gravel(e.ts(3))), 0.85);
    let poses = e.approach(0.15, 0.02, 120, 0.0, INDOOR);
    Ok((
        "wall above a gravel floor, camera 0.15 m high: the floor starts just below the FOE, 2 cm/frame from 3 m",
        s,
        poses,
        e.mild(),
    ))
}

fn slanted_wall(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(190.0);
    s.add_wall(
        3.0,
        20f64.to_radians(),
        20.0,
        [0.0, 3.0],
        e.target(ProceduralSpec::bricks(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::gravel(e.ts(3))), 0.85);
    let poses = e.approach(0.4, 0.02, 120, 0.0, INDOOR);
    Ok((
        "brick wall slanted 20° to the path, gravel floor, 2 cm/frame from 3 m",
        s,
        poses,
        e.mild(),
    ))
}

fn hedge(e: &Env) -> Result<Parts, ScenarioError> {
    let mut s = Scene::new(225.0);
    s.add_corrugated_wall(
        4.0,
        0.12,
        0.9,
        6,
        20.0,
        [0.0, 2.5],
        e.target(ProceduralSpec::bush(e.ts(1)))?,
    );
    s.add_floor(tex(ProceduralSpec::grass(e.ts(3))), 0.9);
    let poses = e.approach(0.6, 0.03, 110, 0.0, OUTDOOR);
    Ok((
        "non-planar hedge (bush texture on a ±12 cm relief), grass floor, 3 cm/frame from 4 m, outdoor jitter",
        s,
        poses,
        e.outdoor_fx(),
    ))
}

fn pallet(e: &Env) -> Result<Parts, ScenarioError> {
    // "pallet"
    let mut s = Scene::new(190.0);
    s.add_corrugated_wall(
        5.0,
        0.05,
        0.5,
        6,
        12.0,
        [0.0, 3.0],
        tex(ProceduralSpec::bricks(e.ts(1))),
    );
    let load = target_texture(
        e.opts.texture.as_deref(),
        e.ts(4),
        ProceduralSpec::new(ProceduralKind::Mottled, 2.0, 1024, e.ts(4)),
    )?;
    s.add_box(
        Vector3::new(4.0, 0.0, 0.0),
        [0.8, 1.2, 1.0],
        0.0,
        load,
        "pallet",
    );
    s.add_floor(tex(ProceduralSpec::gravel(e.ts(3))), 0.85);
    let poses = e.approach(0.5, 0.02, 150, 0.0, INDOOR);
    Ok((
        "pallet load (box front at 3.6 m) proud of a corrugated brick wall, floor, 2 cm/frame",
        s,
        poses,
        e.mild(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn approach_jitter_is_small_and_bounded() {
        let p = straight_approach(
            Vector3::zeros(),
            Vector3::x(),
            0.1,
            200,
            0.0,
            Jitter {
                yaw: 0.003,
                pitch: 0.003,
                roll: 0.0,
            },
            1,
        );
        let max_step = p
            .windows(2)
            .map(|w| (w[1].yaw - w[0].yaw).abs())
            .fold(0.0, f64::max);
        let max_abs = p.iter().map(|q| q.yaw.abs()).fold(0.0, f64::max);
        assert!(max_step < 0.02 && max_step > 0.001, "{max_step}");
        assert!(max_abs < 0.03, "{max_abs}");
        assert!(p.iter().all(|q| q.roll == 0.0));
        assert!((p[10].position.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_options_are_typed_errors() {
        assert!(matches!(
            build("nope", &ScenarioOptions::default()),
            Err(ScenarioError::Unknown(_))
        ));
        let o = ScenarioOptions {
            size: Some((8, 8)),
            ..Default::default()
        };
        assert!(matches!(build("fig5", &o), Err(ScenarioError::BadSize(..))));
        let o = ScenarioOptions {
            fps: Some(f64::NAN),
            ..Default::default()
        };
        assert!(matches!(build("fig5", &o), Err(ScenarioError::BadFps(_))));
        let o = ScenarioOptions {
            frames: Some(1),
            ..Default::default()
        };
        assert!(matches!(
            build("fig5", &o),
            Err(ScenarioError::BadFrames(1))
        ));
    }
}
