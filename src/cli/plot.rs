//! `ceer plot …`: re-renders the project's charts from the files a run leaves behind, so that a
//! committed PNG can be regenerated from its committed CSV or JSON.
//! - `ceer plot curves --csv METRICS.csv [--csv …] --out F.png [--column NAME …]`: columns of
//!   metrics CSVs over environment steps (or iterations);
//! - `ceer plot stiffness --json REPORT.json --out F.png [--key student]`: the per-axis stiffness
//!   chart of a stiffness report (or of one report inside a summary, chosen by `--key`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ceer_env::protocol::{Axes, AxisStats, Hands, stiffness_chart, stiffness_chart_title};
use ceer_learn::logging::{MetricsTable, REWARD_COLUMN_PREFIX, column_label};
use ceer_plot::{LineChart, ReferenceLine, Series};
use clap::{Args, Subcommand};

/// Arguments of `ceer plot`.
#[derive(Args, Debug)]
pub struct PlotArgs {
    #[command(subcommand)]
    command: PlotCommand,
}

#[derive(Subcommand, Debug)]
enum PlotCommand {
    /// Curves of metrics-CSV columns (one series per file and column).
    Curves(CurvesArgs),
    /// The per-axis apparent-stiffness chart of a stiffness report JSON.
    Stiffness(StiffnessArgs),
}

/// Arguments of `ceer plot curves`.
#[derive(Args, Debug)]
struct CurvesArgs {
    /// Metrics CSV written by a training run (repeat for one series per file).
    #[arg(long, required = true)]
    csv: Vec<PathBuf>,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Column to plot (repeatable; default `mean_return`).
    #[arg(long)]
    column: Vec<String>,
    /// Column of the horizontal axis (default `env_steps`, else `iteration`).
    #[arg(long)]
    x: Option<String>,
    /// Chart title (default: the columns and the files).
    #[arg(long)]
    title: Option<String>,
    /// Legend label of each CSV, in `--csv` order (default: its folder and file name).
    #[arg(long)]
    label: Vec<String>,
    /// Vertical axis description with its unit (default: from the column).
    #[arg(long)]
    y_label: Option<String>,
    /// Value of a dashed reference line (e.g. a target return).
    #[arg(long, allow_hyphen_values = true)]
    reference: Option<f64>,
    /// Legend text of the reference line.
    #[arg(long)]
    reference_label: Option<String>,
}

/// Arguments of `ceer plot stiffness`.
#[derive(Args, Debug)]
struct StiffnessArgs {
    /// A stiffness report (`report.json`, `student_report.json`) or a summary holding reports.
    #[arg(long)]
    json: PathBuf,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Dot-separated key of the report inside the JSON (e.g. `student` or `pd_only` of
    /// `backbone.json`); default: the top level.
    #[arg(long)]
    key: Option<String>,
    /// Chart title (default: from the report's controller and base).
    #[arg(long)]
    title: Option<String>,
}

/// Runs `ceer plot`.
pub fn run(args: PlotArgs) -> Result<()> {
    match args.command {
        PlotCommand::Curves(a) => curves(&a),
        PlotCommand::Stiffness(a) => stiffness(&a),
    }
}

/// `folder/file` of a path, for legends.
fn short_name(path: &Path) -> String {
    let file = path.file_name().map(|f| f.to_string_lossy().into_owned());
    let dir = path
        .parent()
        .and_then(|p| p.file_name())
        .map(|d| d.to_string_lossy().into_owned());
    match (dir, file) {
        (Some(d), Some(f)) => format!("{d}/{f}"),
        (None, Some(f)) => f,
        _ => path.display().to_string(),
    }
}

/// The vertical axis description of `columns`.
fn y_label(columns: &[String]) -> String {
    match columns {
        [one] => column_label(one),
        many if many.iter().all(|c| c.starts_with(REWARD_COLUMN_PREFIX)) => {
            "reward term: mean episode sum (reward units)".into()
        }
        _ => "value (unit of each column, see legend)".into(),
    }
}

fn curves(a: &CurvesArgs) -> Result<()> {
    if !a.label.is_empty() && a.label.len() != a.csv.len() {
        bail!(
            "{} --label values for {} --csv files: give one per file or none",
            a.label.len(),
            a.csv.len()
        );
    }
    let columns = if a.column.is_empty() {
        vec!["mean_return".to_string()]
    } else {
        a.column.clone()
    };
    let mut series = Vec::new();
    let mut x_col = a.x.clone();
    for (i, path) in a.csv.iter().enumerate() {
        let table = MetricsTable::read(path)?;
        let x = x_col.get_or_insert_with(|| {
            if table.column_index("env_steps").is_some() {
                "env_steps".into()
            } else {
                "iteration".into()
            }
        });
        let file_label = a.label.get(i).cloned().unwrap_or_else(|| short_name(path));
        for col in &columns {
            let points = table
                .points(x, col)
                .with_context(|| format!("reading {}", path.display()))?;
            if points.is_empty() {
                bail!("column `{col}` of {} has no numeric values", path.display());
            }
            let label = match (a.csv.len(), columns.len()) {
                (_, 1) => file_label.clone(),
                (1, _) => col.clone(),
                _ => format!("{file_label}: {col}"),
            };
            series.push(Series { label, points });
        }
    }
    let x = x_col.unwrap_or_else(|| "iteration".into());
    let title = a.title.clone().unwrap_or_else(|| {
        let files: Vec<String> = a.csv.iter().map(|p| short_name(p)).collect();
        format!("{} — {}", columns.join(", "), files.join(", "))
    });
    let y = a.y_label.clone().unwrap_or_else(|| y_label(&columns));
    let mut chart = LineChart::new(&title, &column_label(&x), &y);
    chart.series = series;
    if let Some(value) = a.reference {
        chart.references.push(ReferenceLine {
            label: a
                .reference_label
                .clone()
                .unwrap_or_else(|| format!("reference {value}")),
            value,
        });
    }
    chart.save_png(&a.out)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

/// Replaces every `null` below `v` except `analytic_pd` (the report's non-finite numbers) by
/// `f64::MAX`, so that the statistics deserialise; [`restore_non_finite`] undoes it.
fn null_to_max(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, x) in map.iter_mut() {
                if x.is_null() && k != "analytic_pd" {
                    *x = serde_json::json!(f64::MAX);
                } else {
                    null_to_max(x);
                }
            }
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(null_to_max),
        _ => {}
    }
}

/// Turns the `f64::MAX` stand-ins of [`null_to_max`] back into +∞ (drawn at the top).
fn restore_non_finite(s: &mut AxisStats) {
    for v in [
        &mut s.apparent_p5,
        &mut s.apparent_p25,
        &mut s.apparent_median,
        &mut s.apparent_p75,
        &mut s.apparent_p95,
    ] {
        if *v == f64::MAX {
            *v = f64::INFINITY;
        }
    }
}

/// The object at dot-separated `key` of `root` (the root itself for `None`).
fn select<'a>(
    root: &'a serde_json::Value,
    key: Option<&str>,
    path: &Path,
) -> Result<&'a serde_json::Value> {
    let Some(key) = key else {
        return Ok(root);
    };
    key.split('.').try_fold(root, |v, part| {
        v.get(part)
            .with_context(|| format!("{} has no key `{key}` (at `{part}`)", path.display()))
    })
}

/// Keys of `root` whose values hold a `per_axis` (the candidates for `--key`).
fn report_keys(root: &serde_json::Value) -> Vec<String> {
    root.as_object()
        .map(|m| {
            m.iter()
                .filter(|(_, v)| v.get("per_axis").is_some())
                .map(|(k, _)| k.clone())
                .collect()
        })
        .unwrap_or_default()
}

fn stiffness(a: &StiffnessArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.json)
        .with_context(|| format!("reading {}", a.json.display()))?;
    let root: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", a.json.display()))?;
    let report = select(&root, a.key.as_deref(), &a.json)?;
    let Some(per_axis) = report.get("per_axis") else {
        let keys = report_keys(report);
        if keys.is_empty() {
            bail!("{} has no `per_axis` statistics", a.json.display());
        }
        bail!(
            "{} holds several reports: choose one with --key ({})",
            a.json.display(),
            keys.join(", ")
        );
    };
    let mut per_axis = per_axis.clone();
    null_to_max(&mut per_axis);
    let mut stats: Hands<Axes<AxisStats>> = serde_json::from_value(per_axis)
        .with_context(|| format!("reading `per_axis` of {}", a.json.display()))?;
    for axes in [&mut stats.left, &mut stats.right] {
        for s in [&mut axes.x, &mut axes.y, &mut axes.z] {
            restore_non_finite(s);
        }
    }
    let title = a.title.clone().unwrap_or_else(|| {
        let controller = report
            .get("controller")
            .and_then(|c| c.as_str())
            .unwrap_or("unnamed controller");
        let base = report.get("base").and_then(|b| b.as_str());
        stiffness_chart_title(controller, base)
    });
    stiffness_chart(&stats, &title).save_png(&a.out)?;
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
