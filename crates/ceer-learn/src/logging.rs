//! Progress bar, per-run metrics CSV (with one `reward/<term>` column per reward term), reading
//! a metrics CSV back, and the learning-curve PNG (drawn by `ceer-plot`).

use std::path::Path;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::error::{LearnError, Result};
use crate::runner::IterationMetrics;

/// The fixed CSV columns, in the order [`csv_row`] writes them; the reward-term columns
/// ([`csv_header`]) follow.
pub const CSV_HEADER: &str = "iteration,env_steps,mean_return,mean_episode_length,episodes_ended,\
episode_return_sum,surrogate_loss,value_loss,entropy,kl,symmetry_loss,learning_rate,action_std,skipped_updates,iteration_s,steps_per_s,\
env_s,inference_s,update_s,logging_s,collective_s";

/// Prefix of the per-term reward columns (`reward/hand_pos`, …), as rsl_rl's `Episode_Reward/`.
pub const REWARD_COLUMN_PREFIX: &str = "reward/";

/// Prefix of the per-cause episode-end columns (`end/fall`, …): the share of the episodes that
/// ended in the iteration that ended by the cause.
pub const END_COLUMN_PREFIX: &str = "end/";

/// The episode-end causes of a history, in first-seen order.
pub fn episode_end_names(history: &[IterationMetrics]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for m in history {
        for (name, _) in &m.episode_ends {
            if !names.contains(name) {
                names.push(name.clone());
            }
        }
    }
    names
}

/// The reward-term names of a history, in first-seen order (empty for tasks without terms).
pub fn reward_term_names(history: &[IterationMetrics]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for m in history {
        for (name, _) in &m.reward_term_sums {
            if !names.contains(name) {
                names.push(name.clone());
            }
        }
    }
    names
}

/// The CSV header line (no newline): [`CSV_HEADER`], then `reward/<term>` for each of `terms`,
/// then `end/<cause>` for each of `ends`.
pub fn csv_header(terms: &[String], ends: &[String]) -> String {
    let mut out = String::from(CSV_HEADER);
    for name in terms {
        out.push(',');
        out.push_str(&term_column(name));
    }
    for name in ends {
        out.push(',');
        out.push_str(END_COLUMN_PREFIX);
        out.push_str(name);
    }
    out
}

/// One CSV line (no newline) for `m`; missing means are empty fields. The `terms` columns hold
/// each term's mean per-episode sum over the episodes that ended in this iteration
/// ([`IterationMetrics::reward_term_mean`]); the `ends` columns the share of those episodes
/// that ended by each cause (empty when none ended).
pub fn csv_row(m: &IterationMetrics, terms: &[String], ends: &[String]) -> String {
    let opt = |x: Option<f64>| x.map(|v| v.to_string()).unwrap_or_default();
    let mut row = format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.4},{:.1},{:.4},{:.4},{:.4},{:.4},{:.4}",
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
        m.symmetry_loss,
        m.learning_rate,
        m.action_std,
        m.skipped_updates,
        m.iteration_s,
        m.steps_per_s,
        m.env_s,
        m.inference_s,
        m.update_s,
        m.logging_s,
        m.collective_s
    );
    for t in terms {
        row.push(',');
        row.push_str(&opt(m.reward_term_mean(t)));
    }
    for cause in ends {
        row.push(',');
        row.push_str(&opt(m.episode_end_share(cause)));
    }
    row
}

/// Writes the whole metrics history as CSV (atomically rewritten, so resumes stay consistent).
pub fn write_csv(path: &Path, history: &[IterationMetrics]) -> Result<()> {
    let terms = reward_term_names(history);
    let ends = episode_end_names(history);
    let mut text = csv_header(&terms, &ends);
    text.push('\n');
    for m in history {
        text.push_str(&csv_row(m, &terms, &ends));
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
            "{:.0} steps/s (env {:.1} s, infer {:.1} s, update {:.1} s) | return {ret} | ep len {len} | kl {:.4} | lr {:.1e}",
            m.steps_per_s, m.env_s, m.inference_s, m.update_s, m.kl, m.learning_rate
        ));
        self.bar.set_position(m.iteration as u64);
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// A metrics CSV read back: its column names and, per row, each field parsed as a number
/// (`None` where empty or not a number).
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsTable {
    /// Column names from the header line.
    pub columns: Vec<String>,
    /// One entry per data row, one field per column.
    pub rows: Vec<Vec<Option<f64>>>,
}

impl MetricsTable {
    /// Parses CSV `text` (a header line, then comma-separated rows; `source` names it in errors).
    /// Rows with a different field count than the header are an error naming the line.
    pub fn parse(text: &str, source: &Path) -> Result<Self> {
        let err = |msg: String| LearnError::Logging(format!("{}: {msg}", source.display()));
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines.next().ok_or_else(|| err("empty file".into()))?;
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let fields: Vec<Option<f64>> = line.split(',').map(|f| f.trim().parse().ok()).collect();
            if fields.len() != columns.len() {
                return Err(err(format!(
                    "line {} has {} fields, the header has {}",
                    i + 2,
                    fields.len(),
                    columns.len()
                )));
            }
            rows.push(fields);
        }
        Ok(Self { columns, rows })
    }

    /// Reads and parses the CSV file at `path`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Index of column `name`.
    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// The `(x, y)` points of columns `x` and `y`, skipping rows where either is missing; an
    /// error names a column that is not in the table.
    pub fn points(&self, x: &str, y: &str) -> Result<Vec<(f64, f64)>> {
        let index = |name: &str| {
            self.column_index(name).ok_or_else(|| {
                LearnError::Logging(format!(
                    "no column `{name}` (columns: {})",
                    self.columns.join(", ")
                ))
            })
        };
        let (xi, yi) = (index(x)?, index(y)?);
        Ok(self
            .rows
            .iter()
            .filter_map(|r| Some((r[xi]?, r[yi]?)))
            .collect())
    }
}

/// The column of a per-episode term: `reward/<term>` for a reward term; a name that already has
/// a group (`stat/left_foot_loaded`: a per-episode statistic, not a reward) as it is.
pub fn term_column(name: &str) -> String {
    if name.contains('/') {
        name.to_string()
    } else {
        format!("{REWARD_COLUMN_PREFIX}{name}")
    }
}

/// The axis description, with its unit, of a metrics column (the column name itself for an
/// unknown one).
pub fn column_label(name: &str) -> String {
    if let Some(term) = name.strip_prefix(REWARD_COLUMN_PREFIX) {
        return format!("{term}: mean episode sum (reward units)");
    }
    if let Some(cause) = name.strip_prefix(END_COLUMN_PREFIX) {
        return format!("episodes ended by {cause} (share of those ended)");
    }
    if let Some(foot) = name
        .strip_prefix("stat/")
        .and_then(|s| s.strip_suffix("_foot_loaded"))
    {
        return format!("{foot} foot loaded (share of the episode's steps)");
    }
    let label = match name {
        "iteration" => "iteration (count)",
        "env_steps" => "environment steps (count)",
        "mean_return" => "mean episode return (reward units)",
        "mean_episode_length" => "mean episode length (policy steps)",
        "episodes_ended" => "episodes ended per iteration (count)",
        "episode_return_sum" => "sum of ended episodes' returns (reward units)",
        "surrogate_loss" => "PPO surrogate loss (dimensionless)",
        "value_loss" => "value loss (reward units²)",
        "entropy" => "policy entropy (nats)",
        "kl" => "KL(old ‖ new) (nats)",
        "symmetry_loss" => "weighted mirror loss (action units²)",
        "learning_rate" => "learning rate (dimensionless)",
        "action_std" => "mean action std (action units)",
        "iteration_s" => "iteration time (s)",
        "steps_per_s" => "throughput (env steps/s)",
        "env_s" => "environment stepping per iteration (s)",
        "inference_s" => "rollout inference per iteration (s)",
        "update_s" => "PPO update per iteration (s)",
        "logging_s" => "logging and checkpoints per iteration (s)",
        "collective_s" => "data-parallel all-reduces per iteration (s)",
        "action_mse" => "student–teacher action MSE (action units²)",
        "aux_mse" => "auxiliary head MSE (target units²)",
        _ => return name.to_string(),
    };
    label.to_string()
}

/// A learning curve to plot: `(env_steps, mean_return)` points.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    /// Legend text.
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

/// Draws mean-return learning curves over environment steps to a PNG titled `title`, with an
/// optional dashed `(label, value)` reference line (e.g. a target return).
pub fn plot_curves(
    path: &Path,
    title: &str,
    curves: &[Curve],
    reference: Option<(&str, f64)>,
) -> Result<()> {
    let mut chart = ceer_plot::LineChart::new(
        title,
        &column_label("env_steps"),
        &column_label("mean_return"),
    );
    chart.series = curves
        .iter()
        .map(|c| ceer_plot::Series {
            label: c.name.clone(),
            points: c.points.clone(),
        })
        .collect();
    chart.references = reference
        .map(|(label, value)| ceer_plot::ReferenceLine {
            label: label.into(),
            value,
        })
        .into_iter()
        .collect();
    chart
        .save_png(path)
        .map_err(|e| LearnError::Logging(e.to_string()))
}

#[cfg(test)]
mod term_column_tests {
    use super::*;

    #[test]
    fn reward_terms_get_the_reward_prefix_and_grouped_statistics_keep_their_name() {
        assert_eq!(term_column("hand_pos"), "reward/hand_pos");
        assert_eq!(
            term_column("stat/left_foot_loaded"),
            "stat/left_foot_loaded"
        );
        let header = csv_header(
            &["alive".into(), "stat/right_foot_loaded".into()],
            &["fall".into()],
        );
        assert!(
            header.ends_with(",reward/alive,stat/right_foot_loaded,end/fall"),
            "{header}"
        );
    }
}
