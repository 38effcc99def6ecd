//! The simulated world: procedural textures, a ray-cast renderer, scenarios from the paper,
//! ground truth. Pure library code: no ROS, no DDS, no bag I/O (`app::render` writes the
//! PNG/CSV files and the bag).

pub mod faults;
pub mod render;
pub mod scenario;
pub mod scene;
pub mod sweep;
pub mod synthetic;
pub mod texture;
pub mod trials;
pub mod vehicle;
pub mod wall;

pub use render::{Effects, FrameInfo, RenderError, Renderer};
pub use scene::{CameraMotion, CameraPose, Hit, Scene, Surface};
pub use texture::{ProceduralKind, ProceduralSpec, Texture, TextureError};
