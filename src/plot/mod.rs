//! Figures (plotters): the paper's Fig. 6 look for replays, Fig. 7 for simulated docking,
//! heat maps of parameter sweeps.
//!
//! Text uses the bundled DejaVu Sans (src/plot/DejaVuSans.ttf, Bitstream Vera/DejaVu licence),
//! so plotting needs no system font libraries. Call [`init_fonts`] before drawing.

pub mod fig7;
pub mod heatmap;
pub mod overlay;

/// The bundled DejaVu Sans (plots through plotters, the debug overlay through ab_glyph).
pub const DEJAVU_SANS: &[u8] = include_bytes!("DejaVuSans.ttf");

use std::sync::Once;

static FONTS: Once = Once::new();

/// Registers the bundled font as "sans-serif" (idempotent).
pub fn init_fonts() {
    FONTS.call_once(|| {
        let bytes: &'static [u8] = DEJAVU_SANS;
        for style in [
            plotters::style::FontStyle::Normal,
            plotters::style::FontStyle::Bold,
        ] {
            if plotters::style::register_font("sans-serif", style, bytes).is_err() {
                log::warn!("could not register the bundled font; plot text may be missing");
            }
        }
    });
}
pub mod replay;
