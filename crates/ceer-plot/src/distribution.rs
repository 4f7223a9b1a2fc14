//! Per-group distributions (percentile whisker, box and median) on a logarithmic value axis.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::layout::{
    DrawResult, Glyph, LABEL_PX, LegendEntry, TICK_PX, draw_legend, legend_height, log_tick_label,
    log_ticks, text,
};
use crate::line::{GRID_COLOR, ReferenceLine, check_size, draw_error, draw_title};
use crate::{Result, register_font};

/// Summary statistics of one group's samples, in the value axis' unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Distribution {
    /// 5th percentile.
    pub p5: f64,
    /// 25th percentile.
    pub p25: f64,
    /// Median.
    pub median: f64,
    /// 75th percentile.
    pub p75: f64,
    /// 95th percentile.
    pub p95: f64,
    /// An optional reference value drawn as a black tick (e.g. an analytic prediction).
    pub marker: Option<f64>,
}

/// One group (one column of a panel).
#[derive(Clone, Debug, PartialEq)]
pub struct DistributionGroup {
    /// Tick label under the column (the sample count is appended).
    pub label: String,
    /// Colour of its whisker, box and dot.
    pub color: RGBColor,
    /// Samples behind the statistics; 0 draws "no data" instead.
    pub count: usize,
    /// The statistics.
    pub distribution: Distribution,
}

/// One panel: a caption and its groups, left to right.
#[derive(Clone, Debug, PartialEq)]
pub struct DistributionPanel {
    /// Caption above the panel.
    pub title: String,
    /// The columns.
    pub groups: Vec<DistributionGroup>,
}

/// Side-by-side panels of distributions sharing one logarithmic value axis.
#[derive(Clone, Debug, PartialEq)]
pub struct DistributionChart {
    /// Title above the panels.
    pub title: String,
    /// Horizontal axis description (what the groups are).
    pub x_label: String,
    /// Value axis description with its unit.
    pub y_label: String,
    /// The panels, left to right.
    pub panels: Vec<DistributionPanel>,
    /// Dashed horizontal reference lines drawn in every panel.
    pub references: Vec<ReferenceLine>,
    /// Legend text of [`Distribution::marker`] (shown when any group has one).
    pub marker_label: String,
    /// Image size in pixels `(width, height)`.
    pub size: (u32, u32),
}

const LEGEND_COLOR: RGBColor = RGBColor(90, 90, 90);
const REFERENCE_COLOR: RGBColor = RGBColor(70, 70, 70);

impl DistributionChart {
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

    /// The value axis range: every finite positive statistic, marker and reference, widened by
    /// a factor 1.6 each way (`[100, 1000]` when there is none).
    pub fn value_range(&self) -> (f64, f64) {
        let groups = self.panels.iter().flat_map(|p| p.groups.iter());
        let stats = groups.filter(|g| g.count > 0).flat_map(|g| {
            let d = g.distribution;
            [
                d.p5,
                d.p25,
                d.median,
                d.p75,
                d.p95,
                d.marker.unwrap_or(f64::NAN),
            ]
        });
        let refs = self.references.iter().map(|r| r.value);
        let (lo, hi) = stats
            .chain(refs)
            .filter(|v| v.is_finite() && *v > 0.0)
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        if lo > hi {
            (100.0, 1000.0)
        } else {
            (lo / 1.6, hi * 1.6)
        }
    }

    fn legend(&self) -> Vec<LegendEntry> {
        let mut out = vec![
            LegendEntry {
                glyph: Glyph::Whisker(LEGEND_COLOR),
                label: "P5–P95".into(),
            },
            LegendEntry {
                glyph: Glyph::Box(LEGEND_COLOR),
                label: "P25–P75".into(),
            },
            LegendEntry {
                glyph: Glyph::Dot(WHITE),
                label: "median (value beside it)".into(),
            },
        ];
        let any_marker = self
            .panels
            .iter()
            .flat_map(|p| p.groups.iter())
            .any(|g| g.count > 0 && g.distribution.marker.is_some());
        if any_marker {
            out.push(LegendEntry {
                glyph: Glyph::Tick(BLACK),
                label: self.marker_label.clone(),
            });
        }
        out.extend(self.references.iter().map(|r| LegendEntry {
            glyph: Glyph::Dashed(REFERENCE_COLOR),
            label: r.label.clone(),
        }));
        out
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
        root.fill(&WHITE)?;
        let body = draw_title(root, &self.title)?;
        let legend = self.legend();
        let legend_h = legend_height(&body, &legend);
        let body_h = body.dim_in_pixel().1;
        let (plots, legend_area) = body.split_vertically(body_h.saturating_sub(legend_h));
        draw_legend(&legend_area, &legend)?;
        let range = self.value_range();
        let areas = plots.split_evenly((1, self.panels.len().max(1)));
        for (panel, area) in self.panels.iter().zip(areas.iter()) {
            self.draw_panel(area, panel, range)?;
        }
        Ok(())
    }

    fn draw_panel<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        panel: &DistributionPanel,
        (lo, hi): (f64, f64),
    ) -> DrawResult<DB> {
        let n = panel.groups.len().max(1);
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, text(LABEL_PX))
            .margin(10)
            .margin_right(18)
            .x_label_area_size(54)
            .y_label_area_size(80)
            .build_cartesian_2d(
                0.0..n as f64,
                (lo..hi).log_scale().with_key_points(log_ticks(lo, hi)),
            )?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .bold_line_style(GRID_COLOR)
            .axis_style(BLACK)
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .axis_desc_style(text(LABEL_PX))
            .label_style(text(TICK_PX))
            .y_label_formatter(&|v| log_tick_label(*v))
            .draw()?;
        // Group labels under their columns (the mesh has no categorical axis).
        let (bx, by) = area.get_base_pixel();
        let style = text(TICK_PX).pos(Pos::new(HPos::Center, VPos::Top));
        for (i, g) in panel.groups.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(i as f64 + 0.5, lo));
            let (px, py) = (px - bx, py - by);
            area.draw(&PathElement::new([(px, py), (px, py + 5)], BLACK))?;
            let label = format!("{} (n={})", g.label, g.count);
            area.draw(&Text::new(label, (px, py + 8), style.clone()))?;
        }
        for r in self.references.iter().filter(|r| r.value.is_finite()) {
            chart.draw_series(DashedLineSeries::new(
                [(0.0, r.value), (n as f64, r.value)],
                8,
                6,
                REFERENCE_COLOR.stroke_width(2),
            ))?;
        }
        let clip = |v: f64| {
            if v.is_nan() { hi } else { v.clamp(lo, hi) }
        };
        for (i, g) in panel.groups.iter().enumerate() {
            let x = i as f64 + 0.5;
            if g.count == 0 {
                chart.draw_series(std::iter::once(Text::new(
                    "no data",
                    (x - 0.2, (lo * hi).sqrt()),
                    text(TICK_PX),
                )))?;
                continue;
            }
            let d = g.distribution;
            let [p5, p25, p50, p75, p95] = [d.p5, d.p25, d.median, d.p75, d.p95].map(clip);
            chart.draw_series(std::iter::once(PathElement::new(
                [(x, p5), (x, p95)],
                g.color.stroke_width(2),
            )))?;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x - 0.07, p25), (x + 0.07, p75)],
                g.color.filled(),
            )))?;
            if let Some(m) = d.marker.filter(|m| m.is_finite()) {
                chart.draw_series(std::iter::once(PathElement::new(
                    [(x - 0.22, clip(m)), (x + 0.22, clip(m))],
                    BLACK.stroke_width(3),
                )))?;
            }
            // White with a black ring, so that it shows on its own box.
            chart.draw_series([
                Circle::new((x, p50), 7, WHITE.filled()),
                Circle::new((x, p50), 7, BLACK.stroke_width(2)),
            ])?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{:.0}", d.median),
                (x + 0.1, p50),
                text(TICK_PX).pos(Pos::new(HPos::Left, VPos::Bottom)),
            )))?;
        }
        Ok(())
    }
}
