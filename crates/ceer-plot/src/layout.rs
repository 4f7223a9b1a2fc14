//! Shared layout: text sizes, tick positions and labels, the legend band.

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::font::FONT_FAMILY;

/// Pixel size of chart titles.
pub const TITLE_PX: u32 = 24;
/// Pixel size of axis descriptions and panel captions.
pub const LABEL_PX: u32 = 18;
/// Pixel size of tick labels and legend text.
pub const TICK_PX: u32 = 15;

/// Drawing result of a backend `DB`.
pub type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

/// The text style of `px` pixels in the bundled font.
pub fn text(px: u32) -> TextStyle<'static> {
    (FONT_FAMILY, px).into_font().color(&BLACK)
}

/// Tick positions of a logarithmic axis over `[lo, hi]` (`0 < lo < hi`): 1, 2, 5 × 10^k when the
/// range touches at most four decades, else the powers of ten alone.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let mantissas: &[f64] = if k1 - k0 <= 4 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    (k0..=k1)
        .flat_map(|k| mantissas.iter().map(move |m| m * 10f64.powi(k)))
        .filter(|v| *v >= lo * (1.0 - 1e-9) && *v <= hi * (1.0 + 1e-9))
        .collect()
}

/// Decimal places that show multiples of `step` exactly (0–6).
fn decimals(step: f64) -> usize {
    (0..6)
        .find(|&d| {
            let scaled = step.abs() * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
        })
        .unwrap_or(6)
}

/// The label of tick `v` on an axis with tick spacing `step`: plain decimals, or with a `k` / `M`
/// suffix for large round values (`2.5M`, `200k`).
pub fn tick_label(v: f64, step: f64) -> String {
    let with_suffix =
        |scale: f64, suffix: &str| format!("{:.*}{suffix}", decimals(step / scale), v / scale);
    if v.abs() >= 1e6 && step >= 1e5 {
        with_suffix(1e6, "M")
    } else if v.abs() >= 1e4 && step >= 1e3 {
        with_suffix(1e3, "k")
    } else {
        let s = format!("{:.*}", decimals(step), v);
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            "0".into()
        } else {
            s
        }
    }
}

/// The label of a value on a logarithmic axis (`200`, `5000`, `20k`, `1M`).
pub fn log_tick_label(v: f64) -> String {
    let step = 10f64.powf(v.abs().log10().floor());
    tick_label(v, step)
}

/// How a legend entry is drawn.
#[derive(Clone, Copy, Debug)]
pub enum Glyph {
    /// A solid line of the given width (px).
    Line(RGBColor, u32),
    /// A dashed line.
    Dashed(RGBColor),
    /// A vertical whisker.
    Whisker(RGBColor),
    /// A filled box.
    Box(RGBColor),
    /// A dot filled with the colour, in a black ring.
    Dot(RGBColor),
    /// A thick horizontal tick.
    Tick(RGBColor),
}

/// One legend entry.
#[derive(Clone, Debug)]
pub struct LegendEntry {
    /// The glyph.
    pub glyph: Glyph,
    /// The text beside it.
    pub label: String,
}

const GLYPH_W: i32 = 30;
const GAP: i32 = 8;
const ENTRY_GAP: i32 = 26;
const ROW_H: i32 = 24;
const BAND_PAD: i32 = 8;

/// Top-left positions of the entries laid out in rows across `width` px (wrapping), and the band
/// height they need.
fn legend_positions<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
    width: i32,
) -> (Vec<(i32, i32)>, u32) {
    let style = text(TICK_PX);
    let widths: Vec<i32> = entries
        .iter()
        .map(|e| {
            let w = area
                .estimate_text_size(&e.label, &style)
                .map_or(8 * e.label.len() as u32, |(w, _)| w);
            GLYPH_W + GAP + w as i32
        })
        .collect();
    let total: i32 = widths.iter().sum::<i32>() + ENTRY_GAP * (entries.len() as i32 - 1).max(0);
    // One centred row when it fits, else left-aligned rows.
    let mut x = if total <= width - 2 * BAND_PAD {
        (width - total) / 2
    } else {
        BAND_PAD
    };
    let x0 = x;
    let mut y = BAND_PAD;
    let mut out = Vec::with_capacity(entries.len());
    for w in widths {
        if x > x0 && x + w > width - BAND_PAD {
            x = x0;
            y += ROW_H;
        }
        out.push((x, y));
        x += w + ENTRY_GAP;
    }
    let height = if entries.is_empty() {
        0
    } else {
        (y + ROW_H + BAND_PAD) as u32
    };
    (out, height)
}

/// Height (px) of the legend band that [`draw_legend`] fills for `entries` on `area`'s width.
pub fn legend_height<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> u32 {
    let width = area.dim_in_pixel().0 as i32;
    legend_positions(area, entries, width).1
}

/// Draws a framed legend band filling `area`.
pub fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> DrawResult<DB> {
    if entries.is_empty() {
        return Ok(());
    }
    let (w, h) = area.dim_in_pixel();
    let (positions, _) = legend_positions(area, entries, w as i32);
    area.draw(&Rectangle::new(
        [(2, 2), (w as i32 - 3, h as i32 - 3)],
        RGBColor(160, 160, 160),
    ))?;
    for (e, (x, y)) in entries.iter().zip(positions) {
        let cy = y + ROW_H / 2 - 2;
        draw_glyph(area, e.glyph, x, cy)?;
        area.draw(&Text::new(
            e.label.clone(),
            (x + GLYPH_W + GAP, cy - TICK_PX as i32 / 2 - 1),
            text(TICK_PX),
        ))?;
    }
    Ok(())
}

fn draw_glyph<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    glyph: Glyph,
    x: i32,
    cy: i32,
) -> DrawResult<DB> {
    let mid = x + GLYPH_W / 2;
    match glyph {
        Glyph::Line(c, w) => area.draw(&PathElement::new(
            [(x, cy), (x + GLYPH_W, cy)],
            c.stroke_width(w),
        )),
        Glyph::Dashed(c) => {
            for k in 0..3 {
                let x0 = x + 11 * k;
                area.draw(&PathElement::new(
                    [(x0, cy), (x0 + 7, cy)],
                    c.stroke_width(2),
                ))?;
            }
            Ok(())
        }
        Glyph::Whisker(c) => area.draw(&PathElement::new(
            [(mid, cy - 9), (mid, cy + 9)],
            c.stroke_width(2),
        )),
        Glyph::Box(c) => area.draw(&Rectangle::new(
            [(mid - 5, cy - 8), (mid + 5, cy + 8)],
            c.filled(),
        )),
        Glyph::Dot(c) => {
            area.draw(&Circle::new((mid, cy), 6, c.filled()))?;
            area.draw(&Circle::new((mid, cy), 6, BLACK.stroke_width(2)))
        }
        Glyph::Tick(c) => area.draw(&PathElement::new(
            [(x + 3, cy), (x + GLYPH_W - 3, cy)],
            c.stroke_width(3),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_use_the_step_decimals_and_suffixes() {
        assert_eq!(tick_label(0.5, 0.5), "0.5");
        assert_eq!(tick_label(0.25, 0.25), "0.25");
        assert_eq!(tick_label(-200.0, 100.0), "-200");
        assert_eq!(tick_label(2_500_000.0, 500_000.0), "2.5M");
        assert_eq!(tick_label(200_000.0, 100_000.0), "200k");
        assert_eq!(tick_label(1e-17, 0.1), "0");
        assert_eq!(log_tick_label(20_000.0), "20k");
        assert_eq!(log_tick_label(500.0), "500");
    }

    #[test]
    fn log_ticks_are_1_2_5_per_decade_inside_the_range() {
        assert_eq!(log_ticks(150.0, 2100.0), [200.0, 500.0, 1000.0, 2000.0]);
        assert_eq!(log_ticks(1.0, 1e6), [1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6]);
    }
}
