//! The simulated world: procedural textures, a ray-cast renderer, scenarios from the paper,
//! ground truth. Pure library code (no ROS, no DDS, no bag I/O except in `render_cmd`, which
//! writes PNG/CSV files).

pub mod faults;
pub mod render;
pub mod render_cmd;
pub mod scenario;
pub mod scene;
pub mod simulate_cmd;
pub mod sweep;
pub mod texture;
pub mod trials;
pub mod vehicle;

pub use render::{Effects, FrameInfo, RenderError, Renderer};
pub use scene::{CameraMotion, CameraPose, Hit, Scene, Surface};
pub use texture::{ProceduralKind, ProceduralSpec, Texture, TextureError};
