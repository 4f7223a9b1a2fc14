//! The bundled font.

use std::sync::OnceLock;

use plotters::style::FontStyle;

use crate::{PlotError, Result};

/// The family name every chart asks for (`plotters`' sans-serif family, served by DejaVu Sans).
pub const FONT_FAMILY: &str = "sans-serif";

/// DejaVu Sans (Bitstream Vera licence, `fonts/LICENSE-DejaVu.txt`).
static DEJAVU_SANS: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

static REGISTERED: OnceLock<bool> = OnceLock::new();

/// Registers the bundled DejaVu Sans as the normal style of [`FONT_FAMILY`] (other styles fall
/// back to it). Idempotent and thread-safe; every drawing function calls it first.
pub fn register_font() -> Result<()> {
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}
