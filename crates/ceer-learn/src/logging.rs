//! Progress bar, per-run metrics CSV and the learning-curve PNG.

use std::io::Write;
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::error::{LearnError, Result};
use crate::runner::IterationMetrics;

/// CSV column names, in the order [`csv_row`] writes them.
pub const CSV_HEADER: &str = "iteration,env_steps,mean_return,mean_episode_length,episodes_ended,\
episode_return_sum,surrogate_loss,value_loss,entropy,kl,learning_rate,action_std,iteration_s,steps_per_s";

/// One CSV line (no newline) for `m`; missing means are empty fields.
pub fn csv_row(m: &IterationMetrics) -> String {
    let opt = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{:.4},{:.1}",
        m.iteration,
        m.env_steps,
        opt(m.mean_return),
        opt(m.mean_episode_length),
        m.episodes_ended,
        m.episode_return_sum,
        m.surrogate_loss,
        m.value_loss,
        m.entropy,
        m.kl,
        m.learning_rate,
        m.action_std,
        m.iteration_s,
        m.steps_per_s
    )
}

/// Writes the whole metrics history as CSV (atomically rewritten, so resumes stay consistent).
pub fn write_csv(path: &Path, history: &[IterationMetrics]) -> Result<()> {
    let mut text = String::from(CSV_HEADER);
    text.push('\n');
    for m in history {
        text.push_str(&csv_row(m));
        text.push('\n');
    }
    crate::checkpoint::write_atomic(path, text.as_bytes())
}

/// Writes the metrics history both as CSV (`csv`) and as a TensorBoard event file in
/// `tensorboard_dir` (see [`crate::tensorboard`]); both are rewritten whole, atomically.
pub fn write_metrics(
    csv: &Path,
    tensorboard_dir: &Path,
    history: &[IterationMetrics],
) -> Result<()> {
    write_csv(csv, history)?;
    crate::tensorboard::write_history(tensorboard_dir, history)
}

/// The stderr progress bar of a training run.
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar over `total` iterations, starting at `done`; hidden when `hidden`.
    pub fn new(total: u64, done: u64, hidden: bool) -> Self {
        let target = if hidden {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        };
        let bar = ProgressBar::with_draw_target(Some(total), target);
        bar.set_style(
            ProgressStyle::with_template("{bar:30} it {pos}/{len} [{elapsed}<{eta}] {msg}")
                .expect("valid template"),
        );
        bar.set_position(done);
        Self { bar }
    }

    /// Shows one iteration's metrics.
    pub fn update(&self, m: &IterationMetrics) {
        let ret = m
            .mean_return
            .map(|r| format!("{r:.1}"))
            .unwrap_or("-".into());
        let len = m
            .mean_episode_length
            .map(|r| format!("{r:.0}"))
            .unwrap_or("-".into());
        self.bar.set_message(format!(
            "{:.0} steps/s | return {ret} | ep len {len} | kl {:.4} | lr {:.1e}",
            m.steps_per_s, m.kl, m.learning_rate
        ));
        self.bar.set_position(m.iteration as u64);
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Writes a log line to stderr without breaking the bar.
pub fn log_line(path: Option<&PathBuf>, line: &str) -> Result<()> {
    eprintln!("{line}");
    if let Some(p) = path {
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(p)
            .map_err(|e| LearnError::io(p, e))?;
        writeln!(f, "{line}").map_err(|e| LearnError::io(p, e))?;
    }
    Ok(())
}

/// A learning curve to plot: `(env_steps, mean_return)` points.
pub struct Curve {
    /// Legend-less series label (kept for callers; text is not drawn, no fonts are bundled).
    pub name: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
}

impl Curve {
    /// The mean-return curve of a metrics history.
    pub fn from_history(name: &str, history: &[IterationMetrics]) -> Self {
        let points = history
            .iter()
            .filter_map(|m| m.mean_return.map(|r| (m.env_steps as f64, r)))
            .collect();
        Self {
            name: name.into(),
            points,
        }
    }
}

const COLORS: [plotters::style::RGBColor; 6] = [
    plotters::style::RGBColor(31, 119, 180),
    plotters::style::RGBColor(255, 127, 14),
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(214, 39, 40),
    plotters::style::RGBColor(148, 103, 189),
    plotters::style::RGBColor(140, 86, 75),
];

/// Draws curves to a PNG. No text (this build bundles no font): the grey lines are every 100
/// return units, the dashed-looking black line is `reference` (e.g. the −200 target), and the
/// vertical grey lines are every `x_tick` env steps.
pub fn plot_curves(
    path: &Path,
    curves: &[Curve],
    reference: Option<f64>,
    x_tick: f64,
) -> Result<()> {
    use plotters::prelude::*;
    let err = |e: &dyn std::fmt::Display| LearnError::Logging(format!("{}: {e}", path.display()));
    let pts = curves.iter().flat_map(|c| c.points.iter());
    let (mut x1, mut y0, mut y1) = (1.0f64, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if y0 > y1 {
        (y0, y1) = (-1.0, 0.0);
    }
    if let Some(r) = reference {
        y0 = y0.min(r);
        y1 = y1.max(r);
    }
    let (y0, y1) = (
        (y0 / 100.0).floor() * 100.0,
        (y1 / 100.0).ceil() * 100.0 + 1.0,
    );
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .margin(20)
        .build_cartesian_2d(0.0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    let grey = RGBColor(220, 220, 220);
    let mut y = y0;
    while y <= y1 {
        let line = LineSeries::new([(0.0, y), (x1, y)], grey);
        chart.draw_series(line).map_err(|e| err(&e))?;
        y += 100.0;
    }
    let mut x = 0.0;
    while x <= x1 && x_tick > 0.0 {
        let line = LineSeries::new([(x, y0), (x, y1)], grey);
        chart.draw_series(line).map_err(|e| err(&e))?;
        x += x_tick;
    }
    if let Some(r) = reference {
        let line = LineSeries::new([(0.0, r), (x1, r)], BLACK.stroke_width(2));
        chart.draw_series(line).map_err(|e| err(&e))?;
    }
    for (i, c) in curves.iter().enumerate() {
        let style = COLORS[i % COLORS.len()].stroke_width(2);
        let line = LineSeries::new(c.points.iter().copied(), style);
        chart.draw_series(line).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
