//! The docking world of the closed-loop trials (`flow_docking simulate`, tests/closed_loop.rs):
//! the simulator's ray-cast renderer behind [`WallRenderer`].

use super::trials::{TrialConfig, WallRenderer};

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
pub fn texture_kind(name: &str) -> anyhow::Result<crate::sim::texture::ProceduralKind> {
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
