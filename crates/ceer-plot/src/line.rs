//! Curves over iterations or environment steps.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::ranged1d::Ranged;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::layout::{
    DrawResult, Glyph, LABEL_PX, LegendEntry, TICK_PX, TITLE_PX, draw_legend, legend_height, text,
    tick_label,
};
use crate::{PALETTE, PlotError, Result, register_font};

/// One curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// `(x, y)` points in drawing order; non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
}

/// A horizontal dashed line at a fixed value (a target or a paper's figure).
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceLine {
    /// Legend text.
    pub label: String,
    /// Its value, in the value axis' unit.
    pub value: f64,
}

/// Several curves sharing one pair of axes.
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    /// Title, drawn above the plot.
    pub title: String,
    /// Horizontal axis description with its unit, e.g. `environment steps (count)`.
    pub x_label: String,
    /// Vertical axis description with its unit.
    pub y_label: String,
    /// The curves, coloured from [`PALETTE`] in order.
    pub series: Vec<Series>,
    /// Dashed horizontal reference lines (dark grey).
    pub references: Vec<ReferenceLine>,
    /// Dashed dark-grey curves (an ideal or target line such as y = x), drawn under the series.
    pub dashed: Vec<Series>,
    /// Image size in pixels `(width, height)`.
    pub size: (u32, u32),
}

/// Colour of reference lines.
const REFERENCE_COLOR: RGBColor = RGBColor(70, 70, 70);
/// Colour of the grid.
pub(crate) const GRID_COLOR: RGBColor = RGBColor(225, 225, 225);

impl LineChart {
    /// An empty 900 × 560 chart with the given title and axis descriptions.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            references: Vec::new(),
            dashed: Vec::new(),
            size: (900, 560),
        }
    }

    /// Writes the chart as a PNG at `path`.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        check_size(self.size)?;
        register_font()?;
        let err = draw_error(path);
        let root = BitMapBackend::new(path, self.size).into_drawing_area();
        self.draw(&root).map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))
    }

    /// Renders the chart into a row-major RGB buffer of `3 · width · height` bytes.
    pub fn render_rgb(&self) -> Result<Vec<u8>> {
        check_size(self.size)?;
        register_font()?;
        let mut buf = vec![0u8; 3 * self.size.0 as usize * self.size.1 as usize];
        {
            let err = draw_error(Path::new("<buffer>"));
            let root = BitMapBackend::with_buffer(&mut buf, self.size).into_drawing_area();
            self.draw(&root).map_err(|e| err(&e))?;
            root.present().map_err(|e| err(&e))?;
        }
        Ok(buf)
    }

    /// The finite points of every series and the reference values: `(x0, x1, y0, y1)`.
    fn data_bounds(&self) -> Option<(f64, f64, f64, f64)> {
        let mut b: Option<(f64, f64, f64, f64)> = None;
        let finite = self
            .series
            .iter()
            .chain(&self.dashed)
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        for &(x, y) in finite {
            b = Some(match b {
                None => (x, x, y, y),
                Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
            });
        }
        let (x0, x1, mut y0, mut y1) = b?;
        for r in self.references.iter().filter(|r| r.value.is_finite()) {
            y0 = y0.min(r.value);
            y1 = y1.max(r.value);
        }
        Some((x0, x1, y0, y1))
    }

    /// Axis ranges: x from 0 (when the data starts near it) to the last point, y padded by 5 %.
    fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let Some((x0, x1, y0, y1)) = self.data_bounds() else {
            return ((0.0, 1.0), (0.0, 1.0));
        };
        let x0 = if x0 >= 0.0 && x0 <= 0.25 * x1 {
            0.0
        } else {
            x0
        };
        let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
        let pad = if y1 > y0 {
            0.05 * (y1 - y0)
        } else {
            0.5 * y0.abs().max(1.0)
        };
        ((x0, x1), (y0 - pad, y1 + pad))
    }

    fn legend(&self) -> Vec<LegendEntry> {
        let series = self.series.iter().enumerate().map(|(i, s)| LegendEntry {
            glyph: Glyph::Line(PALETTE[i % PALETTE.len()], 3),
            label: s.label.clone(),
        });
        let refs = self
            .references
            .iter()
            .map(|r| &r.label)
            .chain(self.dashed.iter().map(|s| &s.label))
            .map(|label| LegendEntry {
                glyph: Glyph::Dashed(REFERENCE_COLOR),
                label: label.clone(),
            });
        series.chain(refs).collect()
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let body = draw_title(root, &self.title)?;
        let legend = self.legend();
        let legend_h = legend_height(&body, &legend);
        let body_h = body.dim_in_pixel().1;
        let (plot, legend_area) = body.split_vertically(body_h.saturating_sub(legend_h));
        draw_legend(&legend_area, &legend)?;
        let ((x0, x1), (y0, y1)) = self.ranges();
        let (x_step, y_step) = (tick_step(x0, x1), tick_step(y0, y1));
        let mut chart = ChartBuilder::on(&plot)
            .margin(12)
            .margin_right(42)
            .x_label_area_size(54)
            .y_label_area_size(84)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_labels(TICKS)
            .y_labels(TICKS)
            .bold_line_style(GRID_COLOR)
            .light_line_style(TRANSPARENT)
            .axis_style(BLACK)
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .axis_desc_style(text(LABEL_PX))
            .label_style(text(TICK_PX))
            .x_label_formatter(&|v| tick_label(*v, x_step))
            .y_label_formatter(&|v| tick_label(*v, y_step))
            .draw()?;
        for r in self.references.iter().filter(|r| r.value.is_finite()) {
            chart.draw_series(DashedLineSeries::new(
                [(x0, r.value), (x1, r.value)],
                8,
                6,
                REFERENCE_COLOR.stroke_width(2),
            ))?;
        }
        for s in &self.dashed {
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            chart.draw_series(DashedLineSeries::new(
                pts,
                8,
                6,
                REFERENCE_COLOR.stroke_width(2),
            ))?;
        }
        for (i, s) in self.series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            // One path per segment: plotters joins the segments of a wide polyline with
            // unlimited miter joins, and a dense noisy series (a value jumping 0 → 1 → 0 within
            // a pixel) then throws spikes far past the axes.
            let style = color.stroke_width(2);
            chart.draw_series(
                pts.windows(2)
                    .map(|w| PathElement::new(vec![w[0], w[1]], style)),
            )?;
            if let [only] = pts.as_slice() {
                chart.draw_series(std::iter::once(Circle::new(*only, 2, color.filled())))?;
            }
        }
        if self.data_bounds().is_none() {
            let (w, h) = plot.dim_in_pixel();
            plot.draw(&Text::new(
                "no data",
                (w as i32 / 2 - 30, h as i32 / 2),
                text(LABEL_PX),
            ))?;
        }
        Ok(())
    }
}

/// Tick labels requested per axis.
const TICKS: usize = 8;

/// The spacing of the ticks `plotters` puts on a linear axis over `[lo, hi]` (for their labels'
/// decimals).
fn tick_step(lo: f64, hi: f64) -> f64 {
    let ticks = RangedCoordf64::from(lo..hi).key_points(TICKS);
    ticks
        .windows(2)
        .map(|w| w[1] - w[0])
        .find(|d| *d > 0.0)
        .unwrap_or((hi - lo).abs().max(f64::MIN_POSITIVE))
}

/// Draws `title` centred in a band at the top of `root` and returns the area below it (the band
/// has the same height whether or not the title is empty).
pub(crate) fn draw_title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
) -> std::result::Result<DrawingArea<DB, Shift>, DrawingAreaErrorKind<DB::ErrorType>> {
    let band = TITLE_PX + 18;
    let (top, body) = root.split_vertically(band);
    if !title.is_empty() {
        let w = top.dim_in_pixel().0;
        // The largest size up to TITLE_PX at which the title fits the width with a margin.
        let fits = |px: u32| {
            top.estimate_text_size(title, &text(px))
                .is_ok_and(|(tw, _)| tw + 24 <= w)
        };
        let px = (12..=TITLE_PX).rev().find(|&px| fits(px)).unwrap_or(12);
        let style = text(px).pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Center,
        ));
        top.draw(&Text::new(
            title.to_string(),
            (w as i32 / 2, band as i32 / 2 + 2),
            style,
        ))?;
    }
    Ok(body)
}

/// Rejects image sizes the backend cannot draw into.
pub(crate) fn check_size((w, h): (u32, u32)) -> Result<()> {
    if w < 200 || h < 150 {
        return Err(PlotError::Invalid(format!(
            "image size {w}×{h} px is below the 200×150 px minimum"
        )));
    }
    Ok(())
}

/// Maps a drawing error to [`PlotError::Draw`] for `target`.
pub(crate) fn draw_error(target: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError {
    let target: PathBuf = target.to_path_buf();
    move |e| PlotError::Draw {
        target: target.clone(),
        message: e.to_string(),
    }
}
