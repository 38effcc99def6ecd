//! Image intake and optical flow: grey images, decoding, Lucas–Kanade, FOE, divergence.

pub mod flow;
pub mod image;

pub use flow::FlowField;
pub use image::GreyImage;
