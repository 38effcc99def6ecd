//! Image intake and optical flow: grey images, decoding, Lucas–Kanade, FOE, divergence.

pub mod divergence;
pub mod flow;
pub mod foe;
pub mod image;

pub use flow::FlowField;
pub use image::GreyImage;
