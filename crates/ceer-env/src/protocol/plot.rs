//! The per-axis stiffness chart.

use std::path::Path;

use super::{Axes, Axis, AxisStats, Hand, Hands, ProtocolError, StiffnessReport};

/// Plot colours of the x, y, z axes.
const AXIS_COLORS: [ceer_plot::RGBColor; 3] = [
    ceer_plot::RGBColor(214, 39, 40),
    ceer_plot::RGBColor(44, 160, 44),
    ceer_plot::RGBColor(31, 119, 180),
];

/// The paper's reference stiffness lines of its per-axis figure (N/m).
pub const PAPER_REFERENCE_STIFFNESS_N_PER_M: [f64; 2] = [200.0, 600.0];

/// The per-axis stiffness chart of `per_axis` (one panel per hand, x/y/z columns with the P5–P95
/// whisker, P25–P75 box and median over the trials of that hand and axis, the analytic PD
/// stiffness as a black tick where known, and the paper's 200 and 600 N/m lines), titled
/// `title`.
pub fn stiffness_chart(
    per_axis: &Hands<Axes<AxisStats>>,
    title: &str,
) -> ceer_plot::DistributionChart {
    let panels = Hand::ALL
        .iter()
        .map(|&hand| ceer_plot::DistributionPanel {
            title: format!("{} hand", hand.name()),
            groups: Axis::ALL
                .iter()
                .map(|&axis| {
                    let s = per_axis.get(hand).get(axis);
                    ceer_plot::DistributionGroup {
                        label: axis.name().to_string(),
                        color: AXIS_COLORS[axis as usize],
                        count: s.n_trials,
                        distribution: ceer_plot::Distribution {
                            p5: s.apparent_p5,
                            p25: s.apparent_p25,
                            median: s.apparent_median,
                            p75: s.apparent_p75,
                            p95: s.apparent_p95,
                            marker: s.analytic_pd,
                        },
                    }
                })
                .collect(),
        })
        .collect();
    let references = PAPER_REFERENCE_STIFFNESS_N_PER_M
        .iter()
        .map(|&value| ceer_plot::ReferenceLine {
            label: format!("{value:.0} N/m (paper's reference)"),
            value,
        })
        .collect();
    ceer_plot::DistributionChart {
        title: title.to_string(),
        x_label: "force axis in the pelvis (root) frame".into(),
        y_label: "apparent stiffness |F| / |dᵀΔp| (N/m, log scale)".into(),
        panels,
        references,
        marker_label: "analytic PD 1/(J Kp⁻¹ Jᵀ)".into(),
        size: (1000, 560),
    }
}

/// The title of a stiffness chart: the controller and, when known, the base (`fixed` or
/// `floating`).
pub fn stiffness_chart_title(controller: &str, base: Option<&str>) -> String {
    match base {
        Some(base) => format!("Apparent EE stiffness per axis — {controller} ({base} base)"),
        None => format!("Apparent EE stiffness per axis — {controller}"),
    }
}

/// Draws the per-axis distributions of `report` ([`stiffness_chart`]) to a PNG at `path`.
pub fn plot_stiffness(report: &StiffnessReport, path: &Path) -> Result<(), ProtocolError> {
    let title = stiffness_chart_title(&report.controller, Some(&report.base));
    stiffness_chart(&report.per_axis, &title)
        .save_png(path)
        .map_err(|e| ProtocolError::Plot {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}
