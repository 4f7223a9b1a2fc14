//! The EE evaluation metrics of the paper's Tables III–IV and workspace study (spec §4.2), as pure
//! functions of measured numbers, so that they can be checked on synthetic springs:
//!
//! - [`fit_compliance_matrix`]: the least-squares fit `Δx = b + Ĉ F` of one configuration and
//!   hand (all its trials, those that push the other hand with `F = 0`), and
//!   [`compliance_matrix_error`] `‖Ĉ − C*‖_F / ‖C*‖_F` with `C* = diag(1/K)`;
//! - [`stiffness_mape`]: `mean |K̂ − K_cmd| / K_cmd`;
//! - [`trend_fit`]: the global ordinary least-squares line `K̂ = α K_cmd + β` and its
//!   `R² = 1 − SS_res / SS_tot`;
//! - [`workspace_errors`]: per pose, hand and component the mean `|Δp_c − Δx*_c|`, then the mean
//!   over poses and hands per component and the worst hand-averaged pose-component (mm).
//!
//! Units: forces N, displacements m, stiffness N/m; vectors per axis in the heading frame.

use serde::{Deserialize, Serialize};

/// Errors of the metrics: too few or degenerate samples, bad stiffness.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    /// Fewer samples than parameters.
    #[error("{what}: {got} samples, need at least {need}")]
    TooFewSamples {
        /// The metric.
        what: &'static str,
        /// Samples given.
        got: usize,
        /// Samples needed.
        need: usize,
    },
    /// The forces do not span the three axes (the normal equations are singular).
    #[error("compliance fit: the forces do not span x, y and z (singular normal equations)")]
    Singular,
    /// A commanded stiffness that is not finite and > 0.
    #[error("commanded stiffness {0} N/m must be finite and > 0")]
    BadStiffness(f64),
}

/// One sample of the compliance fit: the force on a hand and that hand's displacement from the
/// unperturbed baseline.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForceDisplacement {
    /// Applied force (N, heading frame; zero when the other hand is pushed).
    pub force_n: [f64; 3],
    /// Hand displacement (m).
    pub displacement_m: [f64; 3],
}

/// The fitted affine compliance `Δx = b + Ĉ F` of one configuration and hand.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComplianceFit {
    /// `b` (m).
    pub offset_m: [f64; 3],
    /// `Ĉ[row][col] = ∂Δx_row / ∂F_col` (m/N).
    pub matrix_m_per_n: [[f64; 3]; 3],
}

/// Least-squares fit of `Δx = b + Ĉ F` over `samples` (each output axis separately, on the
/// regressors `[1, F_x, F_y, F_z]`).
pub fn fit_compliance_matrix(samples: &[ForceDisplacement]) -> Result<ComplianceFit, MetricError> {
    if samples.len() < 4 {
        return Err(MetricError::TooFewSamples {
            what: "compliance fit",
            got: samples.len(),
            need: 4,
        });
    }
    let mut xtx = [[0.0; 4]; 4];
    let mut xty = [[0.0; 3]; 4];
    for s in samples {
        let row = [1.0, s.force_n[0], s.force_n[1], s.force_n[2]];
        for i in 0..4 {
            for j in 0..4 {
                xtx[i][j] += row[i] * row[j];
            }
            for d in 0..3 {
                xty[i][d] += row[i] * s.displacement_m[d];
            }
        }
    }
    let beta = solve4(xtx, xty)?;
    Ok(ComplianceFit {
        offset_m: beta[0],
        matrix_m_per_n: std::array::from_fn(|row| std::array::from_fn(|col| beta[col + 1][row])),
    })
}

/// Solves `A X = B` (4 × 4, three right-hand sides) by Gaussian elimination with partial
/// pivoting; a pivot below `1e-12 · max|A|` is singular.
fn solve4(mut a: [[f64; 4]; 4], mut b: [[f64; 3]; 4]) -> Result<[[f64; 3]; 4], MetricError> {
    let scale = a.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    if !(scale.is_finite() && scale > 0.0) {
        return Err(MetricError::Singular);
    }
    for col in 0..4 {
        let pivot = (col..4)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        if a[pivot][col].abs() <= 1e-12 * scale {
            return Err(MetricError::Singular);
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for r in col + 1..4 {
            let f = a[r][col] / a[col][col];
            for c in col..4 {
                a[r][c] -= f * a[col][c];
            }
            for d in 0..3 {
                b[r][d] -= f * b[col][d];
            }
        }
    }
    let mut x = [[0.0; 3]; 4];
    for r in (0..4).rev() {
        for d in 0..3 {
            let tail: f64 = (r + 1..4).map(|c| a[r][c] * x[c][d]).sum();
            x[r][d] = (b[r][d] - tail) / a[r][r];
        }
    }
    Ok(x)
}

/// `‖Ĉ − C*‖_F / ‖C*‖_F` with `C* = diag(1/K)`.
pub fn compliance_matrix_error(
    matrix_m_per_n: &[[f64; 3]; 3],
    k_cmd_n_per_m: [f64; 3],
) -> Result<f64, MetricError> {
    if let Some(&k) = k_cmd_n_per_m.iter().find(|k| !(k.is_finite() && **k > 0.0)) {
        return Err(MetricError::BadStiffness(k));
    }
    let (mut diff, mut target) = (0.0, 0.0);
    for r in 0..3 {
        for c in 0..3 {
            let star = if r == c { 1.0 / k_cmd_n_per_m[r] } else { 0.0 };
            diff += (matrix_m_per_n[r][c] - star).powi(2);
            target += star * star;
        }
    }
    Ok((diff / target).sqrt())
}

/// One trial's measured and commanded stiffness along its force (N/m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StiffnessPair {
    /// Commanded stiffness along the force direction.
    pub k_cmd_n_per_m: f64,
    /// Apparent stiffness `‖F‖ / |dᵀΔp|`.
    pub k_hat_n_per_m: f64,
}

/// `mean |K̂ − K_cmd| / K_cmd`; `None` without pairs.
pub fn stiffness_mape(pairs: &[StiffnessPair]) -> Option<f64> {
    if pairs.is_empty() {
        return None;
    }
    let sum: f64 = pairs
        .iter()
        .map(|p| (p.k_hat_n_per_m - p.k_cmd_n_per_m).abs() / p.k_cmd_n_per_m)
        .sum();
    Some(sum / pairs.len() as f64)
}

/// The line `K̂ = slope · K_cmd + intercept` by ordinary least squares.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Trend {
    /// α; `None` when every commanded stiffness is the same.
    pub slope: Option<f64>,
    /// β (N/m).
    pub intercept: Option<f64>,
    /// `1 − SS_res / SS_tot`; 1 for an exact fit of constant K̂.
    pub r2: Option<f64>,
    /// Pairs fitted.
    pub n: usize,
}

/// The global trend fit over `pairs`.
pub fn trend_fit(pairs: &[StiffnessPair]) -> Trend {
    let n = pairs.len();
    if n < 2 {
        return Trend {
            n,
            ..Trend::default()
        };
    }
    let mx = pairs.iter().map(|p| p.k_cmd_n_per_m).sum::<f64>() / n as f64;
    let my = pairs.iter().map(|p| p.k_hat_n_per_m).sum::<f64>() / n as f64;
    let sxx: f64 = pairs.iter().map(|p| (p.k_cmd_n_per_m - mx).powi(2)).sum();
    let sxy: f64 = pairs
        .iter()
        .map(|p| (p.k_cmd_n_per_m - mx) * (p.k_hat_n_per_m - my))
        .sum();
    if sxx <= 1e-12 * mx.abs().max(1.0).powi(2) {
        return Trend {
            n,
            ..Trend::default()
        };
    }
    let slope = sxy / sxx;
    let intercept = my - slope * mx;
    let ss_res: f64 = pairs
        .iter()
        .map(|p| (p.k_hat_n_per_m - slope * p.k_cmd_n_per_m - intercept).powi(2))
        .sum();
    let ss_tot: f64 = pairs.iter().map(|p| (p.k_hat_n_per_m - my).powi(2)).sum();
    let r2 = if ss_tot > 0.0 {
        Some(1.0 - ss_res / ss_tot)
    } else {
        (ss_res == 0.0).then_some(1.0)
    };
    Trend {
        slope: Some(slope),
        intercept: Some(intercept),
        r2,
        n,
    }
}

/// One workspace trial: the pushed hand at a pose and its per-component error
/// `|Δp_c − Δx*_c|` (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceSample {
    /// Pose index.
    pub pose: usize,
    /// Pushed hand (0 left, 1 right).
    pub hand: usize,
    /// `|Δp_c − Δx*_c|` per component (m).
    pub abs_err_m: [f64; 3],
}

/// The worst hand-averaged pose-component error.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorstPoseComponent {
    /// Its value (mm).
    pub value: f64,
    /// Pose index.
    pub pose: usize,
    /// Component (0 x, 1 y, 2 z).
    pub component: usize,
}

/// Per-component workspace errors (mm).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceErrors {
    /// Mean over poses and hands of `E_{h,p,c}`, per component (mm).
    pub component_err_mm: [f64; 3],
    /// `E_{p,c}` averaged over hands, `[pose][component]` (mm).
    pub pose_component_err_mm: Vec<[f64; 3]>,
    /// The maximum of `pose_component_err_mm`.
    pub max_pose_component_err_mm: WorstPoseComponent,
}

/// `E_{h,p,c}` = mean over the samples of hand `h` at pose `p` of the component error; the mean
/// over the (pose, hand) cells per component and the worst hand-averaged pose-component, in mm.
/// Every pose in `0..n_poses` needs samples of both hands.
pub fn workspace_errors(
    samples: &[WorkspaceSample],
    n_poses: usize,
) -> Result<WorkspaceErrors, MetricError> {
    let mut sum = vec![[[0.0; 3]; 2]; n_poses];
    let mut count = vec![[0usize; 2]; n_poses];
    for s in samples.iter().filter(|s| s.pose < n_poses && s.hand < 2) {
        for c in 0..3 {
            sum[s.pose][s.hand][c] += s.abs_err_m[c];
        }
        count[s.pose][s.hand] += 1;
    }
    let got = count.iter().flatten().filter(|c| **c > 0).count();
    if n_poses == 0 || got < 2 * n_poses {
        return Err(MetricError::TooFewSamples {
            what: "workspace errors (pose, hand) cells",
            got,
            need: 2 * n_poses.max(1),
        });
    }
    let cell = |p: usize, h: usize, c: usize| 1e3 * sum[p][h][c] / count[p][h] as f64;
    let pose_component: Vec<[f64; 3]> = (0..n_poses)
        .map(|p| std::array::from_fn(|c| 0.5 * (cell(p, 0, c) + cell(p, 1, c))))
        .collect();
    let component_err_mm =
        std::array::from_fn(|c| pose_component.iter().map(|e| e[c]).sum::<f64>() / n_poses as f64);
    let mut worst = WorstPoseComponent::default();
    for (p, e) in pose_component.iter().enumerate() {
        for (c, &v) in e.iter().enumerate() {
            if v > worst.value {
                worst = WorstPoseComponent {
                    value: v,
                    pose: p,
                    component: c,
                };
            }
        }
    }
    Ok(WorkspaceErrors {
        component_err_mm,
        pose_component_err_mm: pose_component,
        max_pose_component_err_mm: worst,
    })
}
