//! Summary statistics of the trials: mean and standard deviation, and the apparent-stiffness
//! percentiles of a group of trials.

use serde::{Deserialize, Serialize};

use super::TrialResult;

/// Mean and standard deviation (population) of `n` values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Number of values.
    pub n: usize,
}

impl MeanStd {
    /// Of `values` (NaN for none).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        Self {
            mean,
            std: var.sqrt(),
            n,
        }
    }
}

/// Apparent-stiffness statistics of one hand and axis (N/m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AxisStats {
    /// Trials used (not fallen).
    pub n_trials: usize,
    /// Median.
    pub apparent_median: f64,
    /// 5th percentile.
    pub apparent_p5: f64,
    /// 25th percentile.
    pub apparent_p25: f64,
    /// 75th percentile.
    pub apparent_p75: f64,
    /// 95th percentile.
    pub apparent_p95: f64,
    /// Largest |displacement along the force| (m).
    pub max_displacement_m: f64,
    /// Analytic `1 / (J K_p⁻¹ Jᵀ)_dd` for a joint-PD controller on a fixed base.
    pub analytic_pd: Option<f64>,
}

/// Statistics of the non-fallen trials among `trials`.
pub(super) fn axis_stats(trials: &[&TrialResult]) -> AxisStats {
    let mut k: Vec<f64> = trials
        .iter()
        .filter(|r| !r.fell)
        .map(|r| r.apparent_stiffness_n_per_m)
        .collect();
    k.sort_by(f64::total_cmp);
    let max_displacement_m = trials
        .iter()
        .filter(|r| !r.fell)
        .map(|r| r.displacement_along_force_m.abs())
        .fold(0.0, f64::max);
    AxisStats {
        n_trials: k.len(),
        apparent_median: percentile(&k, 50.0),
        apparent_p5: percentile(&k, 5.0),
        apparent_p25: percentile(&k, 25.0),
        apparent_p75: percentile(&k, 75.0),
        apparent_p95: percentile(&k, 95.0),
        max_displacement_m,
        analytic_pd: None,
    }
}

/// Percentile `p` (0–100) of sorted values with linear interpolation (NumPy's default); NaN for
/// none.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let x = p / 100.0 * (n - 1) as f64;
            let i = (x.floor() as usize).min(n - 2);
            let f = x - i as f64;
            if f == 0.0 {
                sorted[i]
            } else {
                sorted[i] + f * (sorted[i + 1] - sorted[i])
            }
        }
    }
}
