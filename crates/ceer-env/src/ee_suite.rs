//! The paper's EE evaluation suite over any Stage-2 controller (paper IV-C; spec §4.2–4.3), run
//! through [`run_compliance_protocol`] on one [`HierEnv`] batch (one env per trial + the
//! baseline), the controller commanded each configuration's stiffness:
//!
//! - [`run_compliance_range`] (Table IV, Fig. 4): the 60-trial protocol per stiffness
//!   configuration ([`PAPER_CONFIGS`]: 16 × 60 = 960 trials); per configuration and hand the
//!   compliance-matrix fit, and over all trials the pooled EE compliance error, MAPE and the
//!   global trend `K̂ = αK + β` ([`crate::ee_metrics`]);
//! - [`run_workspace`] (§IV-C.3): the same at 7 poses (the centre and ±5 cm per axis, both hands
//!   moved by the same offset), per-component errors `|Δp_c − Δx*_c|` in mm;
//! - [`run_stiffness_schedule`]: a constant push on one hand while K changes on a schedule, with
//!   no reset; per segment the displacement along the push against `F/K`.
//!
//! Frames as in [`crate::hier_eval`]: forces, targets and displacements in the heading frame.

use serde::{Deserialize, Serialize};

use crate::commands::Command;
use crate::ee_metrics::{
    ComplianceFit, ForceDisplacement, StiffnessPair, Trend, WorkspaceSample,
    compliance_matrix_error, fit_compliance_matrix, stiffness_mape, trend_fit, workspace_errors,
};
use crate::hier::{HierEnv, HierError};
use crate::hier_eval::{
    ApparentStiffness, ComplianceProtocol, ComplianceReport, HandOrientation, HlController,
    PooledError, apply_action, centre_command, run_compliance_protocol,
};
use crate::protocol::{MeanStd, percentile};

/// The paper's 16 stiffness configurations (N/m, x y z; spec §4.3): one soft axis ×3, one stiff
/// axis ×3, isotropic 100/200/400/600, the six permutations of (150, 300, 500).
pub const PAPER_CONFIGS: [[f64; 3]; 16] = [
    [100.0, 600.0, 600.0],
    [600.0, 100.0, 600.0],
    [600.0, 600.0, 100.0],
    [600.0, 100.0, 100.0],
    [100.0, 600.0, 100.0],
    [100.0, 100.0, 600.0],
    [100.0, 100.0, 100.0],
    [200.0, 200.0, 200.0],
    [400.0, 400.0, 400.0],
    [600.0, 600.0, 600.0],
    [150.0, 300.0, 500.0],
    [150.0, 500.0, 300.0],
    [300.0, 150.0, 500.0],
    [300.0, 500.0, 150.0],
    [500.0, 150.0, 300.0],
    [500.0, 300.0, 150.0],
];

/// Workspace pose step (m): the centre and ± this along each axis.
pub const WORKSPACE_STEP_M: f64 = 0.05;

/// Bad settings of the suite.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    /// The hierarchy or the controller failed.
    #[error(transparent)]
    Hier(#[from] HierError),
    /// A list or schedule that cannot be parsed or is out of range.
    #[error("{0}")]
    Invalid(String),
}

/// Parses `"kx,ky,kz;kx,ky,kz;…"` (N/m, each > 0).
pub fn parse_configs(s: &str) -> Result<Vec<[f64; 3]>, SuiteError> {
    let configs = s
        .split(';')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .map(|c| parse_vec3(c, "stiffness configuration"))
        .collect::<Result<Vec<_>, _>>()?;
    if configs.is_empty() {
        return Err(SuiteError::Invalid(format!("`{s}`: no configuration")));
    }
    for k in &configs {
        check_positive(*k, "stiffness")?;
    }
    Ok(configs)
}

/// Parses `"x,y,z"`.
pub fn parse_vec3(s: &str, what: &str) -> Result<[f64; 3], SuiteError> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| SuiteError::Invalid(format!("{what} `{s}`: {e}")))?;
    match v[..] {
        [x, y, z] if v.iter().all(|x| x.is_finite()) => Ok([x, y, z]),
        _ => Err(SuiteError::Invalid(format!(
            "{what} `{s}`: need three finite numbers x,y,z"
        ))),
    }
}

fn check_positive(k: [f64; 3], what: &str) -> Result<(), SuiteError> {
    if k.iter().all(|v| v.is_finite() && *v > 0.0) {
        Ok(())
    } else {
        Err(SuiteError::Invalid(format!(
            "{what} {k:?}: every value must be > 0 N/m"
        )))
    }
}

/// Parses a stiffness schedule `"t:kx,ky,kz;t:kx,ky,kz;…"` (s from the push onset, N/m), sorted by
/// time, starting at t = 0, strictly increasing.
pub fn parse_schedule(s: &str) -> Result<Vec<ScheduleEntry>, SuiteError> {
    let mut out = Vec::new();
    for item in s.split(';').map(str::trim).filter(|i| !i.is_empty()) {
        let (t, k) = item.split_once(':').ok_or_else(|| {
            SuiteError::Invalid(format!("schedule entry `{item}`: expected t:kx,ky,kz"))
        })?;
        let t_s: f64 = t
            .trim()
            .parse()
            .map_err(|e| SuiteError::Invalid(format!("schedule time `{t}`: {e}")))?;
        let k = parse_vec3(k, "schedule stiffness")?;
        check_positive(k, "schedule stiffness")?;
        out.push(ScheduleEntry { t_s, k_n_per_m: k });
    }
    let starts_at_zero = out.first().is_some_and(|e| e.t_s == 0.0);
    let increasing = out.windows(2).all(|w| w[1].t_s > w[0].t_s);
    if !starts_at_zero || !increasing || out.iter().any(|e| !e.t_s.is_finite()) {
        return Err(SuiteError::Invalid(format!(
            "schedule `{s}`: times must start at 0 and increase strictly"
        )));
    }
    Ok(out)
}

/// x, y, z components.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl From<[f64; 3]> for Xyz {
    fn from(v: [f64; 3]) -> Self {
        Self {
            x: v[0],
            y: v[1],
            z: v[2],
        }
    }
}

/// One configuration of `compliance-range`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfigResult {
    /// Commanded stiffness (N/m).
    pub stiffness_cmd_n_per_m: [f64; 3],
    /// Trials.
    pub n_trials: usize,
    /// Environments that fell.
    pub falls: usize,
    /// Trials whose hand moved against the force.
    pub reversed_trials: usize,
    /// Mean over both hands of `‖Ĉ − C*‖_F / ‖C*‖_F` (`None` if a fit failed).
    pub compliance_matrix_error: Option<f64>,
    /// Per hand (left, right).
    pub compliance_matrix_error_per_hand: [Option<f64>; 2],
    /// The fits per hand.
    pub compliance_fit: [Option<ComplianceFit>; 2],
    /// EE compliance error.
    pub ee_comp_err_m: PooledError,
    /// Nominal EE error.
    pub nominal_ee_err_m: PooledError,
    /// MAPE of the apparent stiffness.
    pub stiffness_mape: Option<f64>,
    /// Trend within the configuration (no slope for isotropic K).
    pub trend: Trend,
    /// Apparent stiffness.
    pub apparent_stiffness_n_per_m: ApparentStiffness,
}

/// One point of Fig. 4: the measured stiffness of the trials along one axis at one commanded K.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fig4Point {
    /// Commanded K along the axis (N/m).
    pub k_cmd_n_per_m: f64,
    /// Median K̂ (N/m).
    pub median: f64,
    /// 25th percentile (N/m).
    pub p25: f64,
    /// 75th percentile (N/m).
    pub p75: f64,
    /// Trials.
    pub n: usize,
}

/// Fig. 4's points per force axis.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Fig4 {
    /// Forces along ±x.
    pub x: Vec<Fig4Point>,
    /// Forces along ±y.
    pub y: Vec<Fig4Point>,
    /// Forces along ±z.
    pub z: Vec<Fig4Point>,
}

/// The `compliance-range` report (field names are the stable JSON paths).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeReport {
    /// Controller name.
    pub controller: String,
    /// Trials over all configurations.
    pub n_trials: usize,
    /// Configurations.
    pub n_configs: usize,
    /// Environments that fell (trials and baselines).
    pub falls: usize,
    /// Trials whose hand moved against the force.
    pub reversed_trials: usize,
    /// Mean over configurations and hands of the compliance-matrix error.
    pub compliance_matrix_error: Option<f64>,
    /// EE compliance error pooled over every trial and both hands.
    pub ee_comp_err_m: PooledError,
    /// Nominal EE error, pooled the same way.
    pub nominal_ee_err_m: PooledError,
    /// MAPE over every trial with an apparent stiffness.
    pub stiffness_mape: Option<f64>,
    /// Global trend `K̂ = αK + β`.
    pub trend: Trend,
    /// Apparent stiffness over every trial.
    pub apparent_stiffness_n_per_m: MeanStd,
    /// Fig. 4's points.
    pub fig4: Fig4,
    /// Per configuration.
    pub configs: Vec<ConfigResult>,
}

/// The fit samples of hand `h`: every trial's force on that hand (0 when the other is pushed)
/// and the hand's displacement from the baseline.
fn fit_samples(r: &ComplianceReport, h: usize) -> Vec<ForceDisplacement> {
    r.trials
        .iter()
        .map(|t| ForceDisplacement {
            force_n: if t.trial.hand as usize == h {
                t.force_heading_n
            } else {
                [0.0; 3]
            },
            displacement_m: std::array::from_fn(|d| t.x_mean_m[h][d] - r.baseline_x_mean_m[h][d]),
        })
        .collect()
}

fn stiffness_pairs<'a>(
    reports: impl IntoIterator<Item = &'a ComplianceReport>,
) -> Vec<StiffnessPair> {
    reports
        .into_iter()
        .flat_map(|r| r.trials.iter())
        .filter_map(|t| {
            t.apparent_stiffness_n_per_m.map(|k| StiffnessPair {
                k_cmd_n_per_m: t.k_cmd_n_per_m,
                k_hat_n_per_m: k,
            })
        })
        .collect()
}

fn pool<'a>(
    reports: impl IntoIterator<Item = &'a ComplianceReport> + Clone,
    f: impl Fn(&crate::hier_eval::ComplianceTrial) -> [f64; 2],
) -> PooledError {
    let trials = || reports.clone().into_iter().flat_map(|r| r.trials.iter());
    let both: Vec<f64> = trials().flat_map(&f).collect();
    let pushed: Vec<f64> = trials().map(|t| f(t)[t.trial.hand as usize]).collect();
    let all = MeanStd::of(&both);
    PooledError {
        mean: all.mean,
        std: all.std,
        n: all.n,
        pushed: MeanStd::of(&pushed),
    }
}

fn mean_some(v: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<Option<f64>> = v.into_iter().collect();
    if v.is_empty() || v.iter().any(Option::is_none) {
        return None;
    }
    Some(v.iter().flatten().sum::<f64>() / v.len() as f64)
}

/// The summary of one configuration's protocol report.
pub fn config_result(r: &ComplianceReport) -> ConfigResult {
    let fits: [Option<ComplianceFit>; 2] =
        std::array::from_fn(|h| fit_compliance_matrix(&fit_samples(r, h)).ok());
    let errs: [Option<f64>; 2] = std::array::from_fn(|h| {
        fits[h]
            .as_ref()
            .and_then(|f| compliance_matrix_error(&f.matrix_m_per_n, r.stiffness_cmd_n_per_m).ok())
    });
    let pairs = stiffness_pairs([r]);
    ConfigResult {
        stiffness_cmd_n_per_m: r.stiffness_cmd_n_per_m,
        n_trials: r.n_trials,
        falls: r.falls,
        reversed_trials: r.reversed_trials,
        compliance_matrix_error: mean_some(errs),
        compliance_matrix_error_per_hand: errs,
        compliance_fit: fits,
        ee_comp_err_m: r.ee_comp_err_m,
        nominal_ee_err_m: r.nominal_ee_err_m,
        stiffness_mape: stiffness_mape(&pairs),
        trend: trend_fit(&pairs),
        apparent_stiffness_n_per_m: r.apparent_stiffness_n_per_m,
    }
}

/// Fig. 4's points of one axis: trials forced along `axis`, grouped by their commanded K.
fn fig4_axis(reports: &[ComplianceReport], axis: usize) -> Vec<Fig4Point> {
    let mut groups: Vec<(f64, Vec<f64>)> = Vec::new();
    for t in reports.iter().flat_map(|r| r.trials.iter()) {
        let Some(k) = t.apparent_stiffness_n_per_m else {
            continue;
        };
        if t.trial.axis as usize != axis {
            continue;
        }
        match groups.iter_mut().find(|(kc, _)| *kc == t.k_cmd_n_per_m) {
            Some((_, v)) => v.push(k),
            None => groups.push((t.k_cmd_n_per_m, vec![k])),
        }
    }
    groups.sort_by(|a, b| a.0.total_cmp(&b.0));
    groups
        .into_iter()
        .map(|(k_cmd, mut v)| {
            v.sort_by(f64::total_cmp);
            Fig4Point {
                k_cmd_n_per_m: k_cmd,
                median: percentile(&v, 50.0),
                p25: percentile(&v, 25.0),
                p75: percentile(&v, 75.0),
                n: v.len(),
            }
        })
        .collect()
}

/// The `compliance-range` summary of per-configuration protocol reports.
pub fn range_report(controller: String, reports: &[ComplianceReport]) -> RangeReport {
    let configs: Vec<ConfigResult> = reports.iter().map(config_result).collect();
    let pairs = stiffness_pairs(reports);
    let ks: Vec<f64> = pairs.iter().map(|p| p.k_hat_n_per_m).collect();
    RangeReport {
        controller,
        n_trials: reports.iter().map(|r| r.n_trials).sum(),
        n_configs: reports.len(),
        falls: reports.iter().map(|r| r.falls).sum(),
        reversed_trials: reports.iter().map(|r| r.reversed_trials).sum(),
        compliance_matrix_error: mean_some(
            configs
                .iter()
                .flat_map(|c| c.compliance_matrix_error_per_hand),
        ),
        ee_comp_err_m: pool(reports, |t| t.ee_comp_err_m),
        nominal_ee_err_m: pool(reports, |t| t.nominal_ee_err_m),
        stiffness_mape: stiffness_mape(&pairs),
        trend: trend_fit(&pairs),
        apparent_stiffness_n_per_m: MeanStd::of(&ks),
        fig4: Fig4 {
            x: fig4_axis(reports, 0),
            y: fig4_axis(reports, 1),
            z: fig4_axis(reports, 2),
        },
        configs,
    }
}

/// Runs the protocol once per configuration of `configs` on `env` (see
/// [`run_compliance_protocol`]), calling `on_config` after each; returns the per-configuration
/// reports in order.
pub fn run_configs(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    base: &ComplianceProtocol,
    configs: &[[f64; 3]],
    on_config: &mut dyn FnMut(usize, &ComplianceReport),
) -> Result<Vec<ComplianceReport>, SuiteError> {
    let mut out = Vec::with_capacity(configs.len());
    for (i, k) in configs.iter().enumerate() {
        check_positive(*k, "stiffness")?;
        let proto = ComplianceProtocol {
            stiffness_cmd_n_per_m: *k,
            ..base.clone()
        };
        let r = run_compliance_protocol(env, ctrl, &proto)?;
        on_config(i, &r);
        out.push(r);
    }
    Ok(out)
}

/// `compliance-range`: [`run_configs`] then [`range_report`].
pub fn run_compliance_range(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    base: &ComplianceProtocol,
    configs: &[[f64; 3]],
    on_config: &mut dyn FnMut(usize, &ComplianceReport),
) -> Result<RangeReport, SuiteError> {
    let reports = run_configs(env, ctrl, base, configs, on_config)?;
    Ok(range_report(ctrl.name(), &reports))
}

/// The workspace poses: the centre, then ±`step_m` along x, y, z (m, both hands).
pub fn workspace_poses(step_m: f64) -> Vec<[f64; 3]> {
    let mut poses = vec![[0.0; 3]];
    for d in 0..3 {
        for sign in [1.0, -1.0] {
            let mut p = [0.0; 3];
            p[d] = sign * step_m;
            poses.push(p);
        }
    }
    poses
}

/// One pose's hand-averaged per-component errors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseErrors {
    /// Offset of both hands from the centre (m).
    pub pose_offset_m: [f64; 3],
    /// `E_{p,c}` (mm).
    pub err_mm: Xyz,
}

/// The worst pose-component.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorstPose {
    /// Its error (mm).
    pub value: f64,
    /// The pose's offset (m).
    pub pose_offset_m: [f64; 3],
    /// `x`, `y` or `z`.
    pub component: String,
}

/// The `workspace` report (stable JSON paths: `component_err_mm.{x,y,z}`,
/// `max_pose_component_err_mm.value`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceReport {
    /// Controller name.
    pub controller: String,
    /// Trials (poses × configurations × trials per protocol).
    pub n_trials: usize,
    /// Poses.
    pub n_poses: usize,
    /// Configurations per pose.
    pub n_configs: usize,
    /// Environments that fell.
    pub falls: usize,
    /// Mean over poses and hands of `E_{h,p,c}` per component (mm).
    pub component_err_mm: Xyz,
    /// The worst hand-averaged pose-component.
    pub max_pose_component_err_mm: WorstPose,
    /// Per pose.
    pub poses: Vec<PoseErrors>,
    /// EE compliance error pooled over every trial and both hands.
    pub ee_comp_err_m: PooledError,
}

/// `workspace`: the configurations at every pose; `on_run(pose, config, report)` after each.
pub fn run_workspace(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    base: &ComplianceProtocol,
    configs: &[[f64; 3]],
    poses_m: &[[f64; 3]],
    on_run: &mut dyn FnMut(usize, usize, &ComplianceReport),
) -> Result<WorkspaceReport, SuiteError> {
    let mut reports = Vec::new();
    let mut samples = Vec::new();
    for (p, pose) in poses_m.iter().enumerate() {
        let proto = ComplianceProtocol {
            pose_offset_m: *pose,
            ..base.clone()
        };
        let rs = run_configs(env, ctrl, &proto, configs, &mut |c, r| on_run(p, c, r))?;
        for r in &rs {
            samples.extend(workspace_samples(r, p));
        }
        reports.extend(rs);
    }
    let w = workspace_errors(&samples, poses_m.len())
        .map_err(|e| SuiteError::Invalid(format!("workspace: {e}")))?;
    let worst = w.max_pose_component_err_mm;
    Ok(WorkspaceReport {
        controller: ctrl.name(),
        n_trials: reports.iter().map(|r| r.n_trials).sum(),
        n_poses: poses_m.len(),
        n_configs: configs.len(),
        falls: reports.iter().map(|r| r.falls).sum(),
        component_err_mm: w.component_err_mm.into(),
        max_pose_component_err_mm: WorstPose {
            value: worst.value,
            pose_offset_m: poses_m[worst.pose],
            component: ["x", "y", "z"][worst.component].into(),
        },
        poses: w
            .pose_component_err_mm
            .iter()
            .zip(poses_m)
            .map(|(e, p)| PoseErrors {
                pose_offset_m: *p,
                err_mm: (*e).into(),
            })
            .collect(),
        ee_comp_err_m: pool(&reports, |t| t.ee_comp_err_m),
    })
}

/// Per trial of `r` at pose `pose`: the pushed hand's `|Δp_c − Δx*_c|`, `Δx* = F / K`.
pub fn workspace_samples(r: &ComplianceReport, pose: usize) -> Vec<WorkspaceSample> {
    r.trials
        .iter()
        .map(|t| WorkspaceSample {
            pose,
            hand: t.trial.hand as usize,
            abs_err_m: std::array::from_fn(|c| {
                (t.displacement_m[c] - t.force_heading_n[c] / r.stiffness_cmd_n_per_m[c]).abs()
            }),
        })
        .collect()
}

/// One entry of a stiffness schedule: from `t_s` (s after the push onset) on, K = `k_n_per_m`
/// on both hands.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleEntry {
    /// Start (s from the push onset).
    pub t_s: f64,
    /// Stiffness (N/m, x y z).
    pub k_n_per_m: [f64; 3],
}

/// Settings of [`run_stiffness_schedule`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    /// The constant push (N, heading frame).
    pub push_n: [f64; 3],
    /// Pushed hand (0 left, 1 right).
    pub hand: usize,
    /// The schedule ([`parse_schedule`]).
    pub schedule: Vec<ScheduleEntry>,
    /// End of the last segment (s from the push onset).
    pub end_s: f64,
    /// Time before the push, at the first K (s).
    pub settle_s: f64,
    /// Linear force ramp at the onset (s).
    pub ramp_s: f64,
    /// Each segment is measured over its last `measure_s` (s).
    pub measure_s: f64,
    /// Left-hand EE centre (m, heading frame).
    pub ee_center_m: [f64; 3],
    /// The commanded hand orientation.
    pub hand_orientation: HandOrientation,
}

impl ScheduleConfig {
    /// The schedule's K at `t_s` (the first entry before the onset).
    pub fn k_at(&self, t_s: f64) -> [f64; 3] {
        self.schedule
            .iter()
            .rev()
            .find(|e| e.t_s <= t_s.max(0.0))
            .or(self.schedule.first())
            .map_or([600.0; 3], |e| e.k_n_per_m)
    }

    /// `d̂ᵀ (F ⊘ K)`: the target displacement along the push (m).
    pub fn target_along_push_m(&self, k: [f64; 3]) -> f64 {
        let norm = self.push_n.iter().map(|f| f * f).sum::<f64>().sqrt();
        (0..3)
            .map(|d| self.push_n[d] / norm * self.push_n[d] / k[d])
            .sum()
    }

    fn validate(&self, dt_s: f64) -> Result<(), SuiteError> {
        let norm = self.push_n.iter().map(|f| f * f).sum::<f64>().sqrt();
        let last = self.schedule.last().map_or(0.0, |e| e.t_s);
        let ok = norm > 0.0
            && norm.is_finite()
            && self.hand < 2
            && !self.schedule.is_empty()
            && self.end_s > last
            && self.settle_s >= 0.0
            && self.ramp_s >= 0.0
            && self.measure_s >= dt_s
            && self.end_s.is_finite();
        if !ok {
            return Err(SuiteError::Invalid(format!(
                "stiffness schedule: need a non-zero push, hand 0 or 1, an end ({} s) after the \
                 last entry ({last} s), settle and ramp ≥ 0 and a window ≥ one step ({dt_s} s)",
                self.end_s
            )));
        }
        for w in self.schedule.windows(2) {
            if w[1].t_s - w[0].t_s < self.measure_s {
                return Err(SuiteError::Invalid(format!(
                    "stiffness schedule: segment {} s – {} s is shorter than the {} s window",
                    w[0].t_s, w[1].t_s, self.measure_s
                )));
            }
        }
        Ok(())
    }
}

/// One segment of the schedule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleSegment {
    /// Start (s from the push onset).
    pub t0_s: f64,
    /// End (s).
    pub t1_s: f64,
    /// Commanded stiffness (N/m).
    pub k_cmd_n_per_m: [f64; 3],
    /// Mean displacement along the push over the segment's last window (m; the pushed hand
    /// against the unpushed baseline env).
    pub displacement_m: f64,
    /// `d̂ᵀ(F ⊘ K)` (m).
    pub target_m: f64,
    /// `displacement / target − 1`.
    pub relative_error: f64,
    /// The mean displacement vector (m).
    pub displacement_vec_m: [f64; 3],
}

/// One policy step of the schedule run (for the time plot).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleSample {
    /// Time from the push onset (s; negative while settling).
    pub t_s: f64,
    /// Commanded stiffness (N/m).
    pub k_n_per_m: [f64; 3],
    /// Applied force along the push (N).
    pub force_along_push_n: f64,
    /// Displacement along the push (m).
    pub displacement_m: f64,
    /// Target along the push for the applied force, `d̂ᵀ(F(t) ⊘ K(t))` (m).
    pub target_m: f64,
}

/// The `stiffness-schedule` report (`segments[].{t0_s,t1_s,k_cmd_n_per_m,displacement_m,target_m}`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleReport {
    /// Controller name.
    pub controller: String,
    /// The push (N).
    pub push_n: [f64; 3],
    /// Pushed hand (`left` / `right`).
    pub hand: String,
    /// Environments that fell (pushed and baseline).
    pub falls: usize,
    /// Largest `|relative_error|` over the segments.
    pub max_abs_relative_error: f64,
    /// Per segment.
    pub segments: Vec<ScheduleSegment>,
}

/// Runs the schedule on a 2-env `env` (0 pushed, 1 the unpushed baseline, both under the same K):
/// `settle_s` at the first K, then the push ramps in over `ramp_s` and stays; K follows the
/// schedule with no reset. `observe(t_since_start_s, env)` runs after every step (recording).
/// Returns the report and the per-step trace.
pub fn run_stiffness_schedule(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    cfg: &ScheduleConfig,
    observe: &mut dyn FnMut(f64, &HierEnv) -> Result<(), String>,
) -> Result<(ScheduleReport, Vec<ScheduleSample>), SuiteError> {
    if env.num_envs() != 2 {
        return Err(SuiteError::Invalid(format!(
            "the stiffness schedule runs on 2 environments (pushed + baseline), got {}",
            env.num_envs()
        )));
    }
    let dt = env.policy_dt();
    cfg.validate(dt)?;
    env.set_auto_reset(false);
    let nominal = env.g1.commands.nominal.command();
    let command: Command = centre_command(&nominal, cfg.ee_center_m, cfg.hand_orientation);
    env.g1
        .freeze_commands(Some(vec![command; 2]))
        .map_err(HierError::from)?;
    env.reset();
    ctrl.reset(2);
    let steps = ((cfg.settle_s + cfg.end_s) / dt).round() as usize;
    let h = cfg.hand;
    let push_norm = cfg.push_n.iter().map(|f| f * f).sum::<f64>().sqrt();
    let dir = cfg.push_n.map(|f| f / push_norm);
    let mut fell = [false; 2];
    let mut trace = Vec::with_capacity(steps);
    let mut disp_log: Vec<(f64, [f64; 3])> = Vec::with_capacity(steps);
    for k in 0..steps {
        // The state after this step is at t = (k + 1)·dt − settle.
        let t = (k + 1) as f64 * dt - cfg.settle_s;
        let k_now = cfg.k_at(t);
        for e in 0..2 {
            ctrl.command_stiffness(e, [k_now; 2])
                .map_err(HierError::from)?;
        }
        let scale = if t <= 0.0 {
            0.0
        } else if cfg.ramp_s > 0.0 {
            (t / cfg.ramp_s).min(1.0)
        } else {
            1.0
        };
        let mut f = [[0.0; 3]; 2];
        f[h] = cfg.push_n.map(|x| x * scale);
        env.set_force_override(Some(vec![f, [[0.0; 3]; 2]]))?;
        let action = ctrl.act(env.last()).map_err(HierError::from)?;
        apply_action(env, &action)?;
        for (fl, t) in fell.iter_mut().zip(&env.last().terminated) {
            *fl |= *t;
        }
        let x: [[f64; 3]; 2] = [env.hand_pos_heading(0)[h], env.hand_pos_heading(1)[h]];
        let dp: [f64; 3] = std::array::from_fn(|d| x[0][d] - x[1][d]);
        let along: f64 = (0..3).map(|d| dir[d] * dp[d]).sum();
        trace.push(ScheduleSample {
            t_s: t,
            k_n_per_m: k_now,
            force_along_push_n: scale * push_norm,
            displacement_m: along,
            target_m: scale * cfg.target_along_push_m(k_now),
        });
        disp_log.push((t, dp));
        observe((k + 1) as f64 * dt, env)
            .map_err(|e| SuiteError::Invalid(format!("observer: {e}")))?;
    }
    env.set_force_override(None)?;
    let segments: Vec<ScheduleSegment> = (0..cfg.schedule.len())
        .map(|i| {
            let t0 = cfg.schedule[i].t_s;
            let t1 = cfg.schedule.get(i + 1).map_or(cfg.end_s, |e| e.t_s);
            let k = cfg.schedule[i].k_n_per_m;
            let window: Vec<[f64; 3]> = disp_log
                .iter()
                .filter(|(t, _)| *t > t1 - cfg.measure_s - 1e-9 && *t <= t1 + 1e-9)
                .map(|(_, dp)| *dp)
                .collect();
            let mean: [f64; 3] = std::array::from_fn(|d| {
                window.iter().map(|v| v[d]).sum::<f64>() / window.len().max(1) as f64
            });
            let along: f64 = (0..3).map(|d| dir[d] * mean[d]).sum();
            let target = cfg.target_along_push_m(k);
            ScheduleSegment {
                t0_s: t0,
                t1_s: t1,
                k_cmd_n_per_m: k,
                displacement_m: along,
                target_m: target,
                relative_error: along / target - 1.0,
                displacement_vec_m: mean,
            }
        })
        .collect();
    let report = ScheduleReport {
        controller: ctrl.name(),
        push_n: cfg.push_n,
        hand: ["left", "right"][h].into(),
        falls: fell.iter().filter(|f| **f).count(),
        max_abs_relative_error: segments
            .iter()
            .map(|s| s.relative_error.abs())
            .fold(0.0, f64::max),
        segments,
    };
    Ok((report, trace))
}
