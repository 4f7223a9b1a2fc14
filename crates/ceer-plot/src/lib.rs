//! The project's PNG charts, drawn with `plotters` and a bundled font.
//!
//! Two chart kinds cover what the project draws:
//! - [`LineChart`]: curves over iterations or environment steps (several series, dashed
//!   reference lines), e.g. a training run's mean return;
//! - [`DistributionChart`]: per-group distributions (P5–P95 whisker, P25–P75 box, median dot with
//!   its value, optional reference marker) in one or more panels on a logarithmic value axis, e.g.
//!   the apparent stiffness per force axis for each hand.
//!
//! Every chart has a title, both axes labelled (with units, as the caller writes them), tick
//! labels, and a legend drawn in a band of its own so it never hides data. Text is set in DejaVu
//! Sans, compiled into the library ([`register_font`]), so no system font is needed at run time.
//!
//! Each chart can be saved as a PNG ([`LineChart::save_png`], [`DistributionChart::save_png`]) or
//! rendered into an RGB buffer (`render_rgb`, for tests).

mod distribution;
mod font;
mod layout;
mod line;

pub use distribution::{Distribution, DistributionChart, DistributionGroup, DistributionPanel};
pub use font::{FONT_FAMILY, register_font};
pub use line::{LineChart, ReferenceLine, Series};
pub use plotters::style::RGBColor;

use std::path::PathBuf;

/// Errors of drawing a chart.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The bundled font could not be parsed (a corrupted build).
    #[error("the bundled font could not be registered")]
    Font,
    /// Drawing or encoding failed.
    #[error("drawing {target}: {message}")]
    Draw {
        /// The file (or `<buffer>`) being drawn.
        target: PathBuf,
        /// The cause.
        message: String,
    },
    /// The chart description is unusable (e.g. a zero image size).
    #[error("invalid chart: {0}")]
    Invalid(String),
}

/// `Result` with [`PlotError`].
pub type Result<T> = std::result::Result<T, PlotError>;

/// The colour cycle of the series (matplotlib's `tab10`, first six).
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
