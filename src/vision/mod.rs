//! Image intake and optical flow: grey images, decoding, Lucas–Kanade, FOE, divergence.

pub mod divergence;
pub mod flow;
pub mod foe;
pub mod image;
// Image intake and Lucas–Kanade flow (flow helper).
pub mod decode;
pub mod lk;
pub mod pyramid;
pub mod scale;
pub mod simd;

pub use flow::FlowField;
pub use image::GreyImage;
pub use lk::{FlowStatus, LkParams, LucasKanade};
