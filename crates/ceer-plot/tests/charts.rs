//! The charts render to PNGs that decode, carry drawn text (title, ticks, legend) and stay small.

use ceer_plot::{
    Distribution, DistributionChart, DistributionGroup, DistributionPanel, LineChart, PALETTE,
    ReferenceLine, Series,
};

const WHITE: [u8; 3] = [255, 255, 255];

/// Non-white pixels of an RGB buffer `width` wide inside rows `rows` and columns `cols`.
fn ink(buf: &[u8], width: u32, rows: std::ops::Range<u32>, cols: std::ops::Range<u32>) -> usize {
    let mut n = 0;
    for y in rows {
        for x in cols.clone() {
            let i = 3 * (y * width + x) as usize;
            if buf[i..i + 3] != WHITE {
                n += 1;
            }
        }
    }
    n
}

fn line_chart(title: &str) -> LineChart {
    let mut c = LineChart::new(
        title,
        "environment steps (count)",
        "mean return (reward units)",
    );
    c.series = vec![
        Series {
            label: "seed 1".into(),
            points: (0..50)
                .map(|i| (i as f64 * 4096.0, -1000.0 + 15.0 * i as f64))
                .collect(),
        },
        Series {
            label: "seed 2".into(),
            points: (0..50)
                .map(|i| (i as f64 * 4096.0, -900.0 + 12.0 * i as f64))
                .collect(),
        },
    ];
    c.references = vec![ReferenceLine {
        label: "target −200".into(),
        value: -200.0,
    }];
    c
}

fn stiffness_chart(title: &str) -> DistributionChart {
    let group = |label: &str, k: f64, color| DistributionGroup {
        label: label.into(),
        color,
        count: 10,
        distribution: Distribution {
            p5: 0.7 * k,
            p25: 0.9 * k,
            median: k,
            p75: 1.2 * k,
            p95: 2.0 * k,
            marker: Some(1.1 * k),
        },
    };
    let panel = |name: &str| DistributionPanel {
        title: name.into(),
        groups: vec![
            group("x", 550.0, PALETTE[3]),
            group("y", 430.0, PALETTE[2]),
            group("z", 2800.0, PALETTE[0]),
        ],
    };
    DistributionChart {
        title: title.into(),
        x_label: "force axis".into(),
        y_label: "apparent stiffness (N/m, log scale)".into(),
        panels: vec![panel("left hand"), panel("right hand")],
        references: vec![ReferenceLine {
            label: "200 N/m".into(),
            value: 200.0,
        }],
        marker_label: "analytic PD".into(),
        size: (1000, 560),
    }
}

#[test]
fn line_chart_png_decodes_with_its_size_and_stays_small() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("curve.png");
    line_chart("Pendulum: mean return")
        .save_png(&path)
        .expect("saved");
    let bytes = std::fs::read(&path).expect("read back");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() < 200_000, "{} bytes", bytes.len());
    let img = image::load_from_memory(&bytes).expect("decodes").to_rgb8();
    assert_eq!(img.dimensions(), (900, 560));
    // Identical to the in-memory rendering (the PNG is lossless).
    let rgb = line_chart("Pendulum: mean return")
        .render_rgb()
        .expect("rendered");
    assert_eq!(img.into_raw(), rgb);
}

#[test]
fn a_title_puts_ink_in_the_title_band() {
    let with = line_chart("Pendulum: mean return")
        .render_rgb()
        .expect("rendered");
    let without = line_chart("").render_rgb().expect("rendered");
    let band = |b: &[u8]| ink(b, 900, 0..40, 0..900);
    assert_eq!(band(&without), 0, "nothing else is drawn in the title band");
    assert!(band(&with) > 500, "title ink {}", band(&with));
    // Everything below the band is the same chart.
    assert_eq!(with[3 * 900 * 42..], without[3 * 900 * 42..]);
}

#[test]
fn tick_labels_axis_descriptions_and_legend_are_drawn() {
    let mut bare = line_chart("t");
    bare.x_label.clear();
    bare.y_label.clear();
    let full = line_chart("t").render_rgb().expect("rendered");
    let bare = bare.render_rgb().expect("rendered");
    // The y description sits in the leftmost columns of the plot.
    let left = |b: &[u8]| ink(b, 900, 60..440, 0..30);
    assert!(
        left(&full) > 200 && left(&bare) == 0,
        "{} vs {}",
        left(&full),
        left(&bare)
    );
    // Tick labels: ink left of the y axis even without descriptions.
    assert!(ink(&bare, 900, 60..440, 30..95) > 300);
    // Legend band at the bottom: three entries of text and glyphs.
    assert!(ink(&full, 900, 525..556, 0..900) > 400);
}

#[test]
fn series_are_drawn_in_their_palette_colours() {
    let rgb = line_chart("t").render_rgb().expect("rendered");
    for c in &PALETTE[..2] {
        let want = [c.0, c.1, c.2];
        let hits = rgb.chunks(3).filter(|p| *p == want).count();
        assert!(hits > 300, "colour {want:?}: {hits} px");
    }
}

#[test]
fn distribution_chart_png_decodes_and_draws_text() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("stiffness.png");
    stiffness_chart("Apparent stiffness")
        .save_png(&path)
        .expect("saved");
    let bytes = std::fs::read(&path).expect("read back");
    assert!(bytes.len() < 200_000, "{} bytes", bytes.len());
    let img = image::load_from_memory(&bytes).expect("decodes").to_rgb8();
    assert_eq!(img.dimensions(), (1000, 560));
    let with = img.into_raw();
    let without = stiffness_chart("").render_rgb().expect("rendered");
    assert!(ink(&with, 1000, 0..40, 0..1000) > 500);
    assert_eq!(ink(&without, 1000, 0..40, 0..1000), 0);
}

#[test]
fn value_range_covers_every_statistic_and_reference() {
    let (lo, hi) = stiffness_chart("t").value_range();
    assert!(lo < 200.0 && lo > 100.0, "{lo}");
    assert!(hi > 2.0 * 2800.0, "{hi}");
}

#[test]
fn empty_groups_and_charts_still_render() {
    let mut c = stiffness_chart("t");
    c.panels[0].groups[0].count = 0;
    c.panels[0].groups[0].distribution.p95 = f64::INFINITY;
    c.render_rgb().expect("rendered");
    let mut l = line_chart("no data");
    l.series.clear();
    l.references.clear();
    l.render_rgb().expect("rendered");
}

#[test]
fn a_tiny_image_is_an_error() {
    let mut c = line_chart("t");
    c.size = (10, 10);
    let err = c.render_rgb().unwrap_err().to_string();
    assert!(err.contains("10×10"), "{err}");
}

/// A dense series that jumps between 0 and 1 from one point to the next (a fall share over
/// thousands of iterations) stays inside the plot: no pixel of its colour in the title band
/// above the plot. (Wide polylines with miter joins used to throw spikes across the image.)
#[test]
fn a_dense_jumping_series_draws_nothing_outside_the_plot() {
    let mut c = LineChart::new("", "iteration (count)", "falls / ended episodes");
    let mut state = 12345u64;
    c.series = vec![Series {
        label: "fall share".into(),
        points: (0..3000)
            .map(|i| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let y = match state >> 62 {
                    0 => 0.0,
                    1 => 1.0,
                    _ => (state >> 11) as f64 / (1u64 << 53) as f64,
                };
                (i as f64, y)
            })
            .collect(),
    }];
    let rgb = c.render_rgb().expect("rendered");
    let want = [PALETTE[0].0, PALETTE[0].1, PALETTE[0].2];
    let width = c.size.0 as usize;
    let band = &rgb[..3 * width * 40];
    let stray = band.chunks(3).filter(|p| *p == want).count();
    assert_eq!(stray, 0, "{stray} series pixels in the top 40 rows");
    assert!(rgb.chunks(3).filter(|p| *p == want).count() > 1000);
}
