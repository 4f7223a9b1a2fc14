//! The protocol's results: per trial ([`TrialResult`]), the nominal EE errors and the whole
//! [`StiffnessReport`], and how the window sums of a run become them.

use std::collections::BTreeMap;

use ceer_sim::BaseKind;
use ceer_sim::batch::Data;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::run::Run;
use super::samples::Samples;
use super::{
    Axes, AxisStats, EePoint, EeRootCommand, EvalTrial, Hand, Hands, MeanStd, ProtocolConfig,
    axis_stats, pd_analytic_stiffness,
};
use crate::geometry::dist;

/// Result of one trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialResult {
    /// The trial.
    #[serde(flatten)]
    pub trial: EvalTrial,
    /// Its environment.
    pub env: usize,
    /// Full force in the root frame (N).
    pub force_root_n: [f64; 3],
    /// EE displacement vs the baseline in the root frame (m), window-averaged.
    pub displacement_root_m: [f64; 3],
    /// `dᵀ Δp` (m), signed: positive when the hand yields along the force.
    pub displacement_along_force_m: f64,
    /// The hand moved against the force (`dᵀ Δp < 0`): the paper's `|dᵀ Δp|` counts it as an
    /// ordinary (often very stiff) trial; the right-signed statistics leave it out.
    pub reversed: bool,
    /// EE displacement vs the baseline in the heading frame (yaw of the pelvis only, the frame
    /// of the training commands), window-averaged (m).
    pub displacement_heading_m: [f64; 3],
    /// `dᵀ Δp` with `Δp` in the heading frame and `d` the trial's axis there (m).
    pub displacement_along_force_heading_m: f64,
    /// `|F| / |dᵀ Δp|` (N/m), pelvis (root) frame: the paper's formula and the headline.
    pub apparent_stiffness_n_per_m: f64,
    /// Pushed hand's `|p − p_nominal|` in the window (m).
    pub nominal_error_m: f64,
    /// Pelvis tilt (angle between the pelvis z axis and the world vertical), window mean (deg).
    pub pelvis_tilt_deg: f64,
    /// Horizontal distance of the pelvis from the baseline environment's, window mean (m).
    pub base_drift_m: f64,
    /// Fell or diverged (left out of the statistics).
    pub fell: bool,
}

/// Nominal EE tracking errors (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NominalError {
    /// Over the trials (pushed hand, measurement window): the paper's metric.
    pub perturbed: MeanStd,
    /// The same split by pushed hand.
    pub perturbed_by_hand: Hands<MeanStd>,
    /// Over all environments and both hands in the last `measure_s` before the ramp.
    pub pre_ramp: MeanStd,
    /// The baseline environment in the measurement window.
    pub baseline_env: Hands<f64>,
}

/// Everything the protocol measured (serialises to the report JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StiffnessReport {
    /// Controller name.
    pub controller: String,
    /// `"fixed"` or `"floating"`.
    pub base: String,
    /// Settings of the run.
    pub config: ProtocolConfig,
    /// Environments in the batch (trials + 1).
    pub n_envs: usize,
    /// Index of the unperturbed baseline environment.
    pub baseline_env: usize,
    /// Statistics per hand and axis (both signs and all magnitudes pooled).
    pub per_axis: Hands<Axes<AxisStats>>,
    /// Statistics over all trials (the paper's `|dᵀ Δp|`: the headline).
    pub overall: AxisStats,
    /// Statistics over the right-signed trials only (not fallen, `dᵀ Δp > 0`).
    pub overall_right_signed: AxisStats,
    /// Trials (not fallen) whose hand moved against the force.
    pub reversed_trials: usize,
    /// Trials (not fallen) whose hand moved less than 5 mm along the force (`|dᵀ Δp| < 5 mm`).
    pub trials_below_5mm: usize,
    /// Nominal EE errors.
    pub nominal_error: NominalError,
    /// Environments that fell or diverged (baseline included).
    pub falls: usize,
    /// Whether the baseline environment fell or diverged.
    pub baseline_fell: bool,
    /// Default pose: joint name → angle (rad).
    pub pose: BTreeMap<String, f64>,
    /// Proportional gains in the simulator after the controller's reset: joint → N·m/rad.
    pub kp: BTreeMap<String, f64>,
    /// Derivative gains: joint → N·m·s/rad.
    pub kd: BTreeMap<String, f64>,
    /// EE points.
    pub ee: Hands<EePoint>,
    /// Nominal EE positions in the root frame (m).
    pub nominal_ee_pos_root: Hands<[f64; 3]>,
    /// Baseline environment's EE positions in the root frame, window-averaged (m).
    pub baseline_ee_pos_root: Hands<[f64; 3]>,
    /// Baseline environment's joint positions, window-averaged: joint → rad.
    pub baseline_joint_pos: BTreeMap<String, f64>,
    /// Every trial.
    pub trials: Vec<TrialResult>,
}

impl Run<'_> {
    /// Turns the window sums into the report; `controller` names the controller, `kp_static` is
    /// its joint stiffness when it is a plain joint PD, `data` holds the gains it ran with.
    pub(super) fn report(
        &self,
        controller: String,
        kp_static: Option<Vec<f64>>,
        data: &Data,
        command: &EeRootCommand,
        pose: &[f64],
        samples: &Samples,
    ) -> StiffnessReport {
        let avg = |sum: [f64; 3], n: usize| sum.map(|s| s / n as f64);
        let ee_measure = |env: usize, hand: Hand| {
            avg(
                samples.ee_measure[env * 2 + hand as usize],
                samples.n_measure,
            )
        };
        let ee_heading = |env: usize, hand: Hand| {
            avg(
                samples.ee_measure_heading[env * 2 + hand as usize],
                samples.n_measure,
            )
        };
        let b = self.baseline_env();
        let nominal = Hands::from_fn(|h| command.hands.get(h).pos_root);
        let baseline_ee = Hands::from_fn(|h| ee_measure(b, h));
        let base_b = avg(samples.base_measure[b], samples.n_measure);
        let results: Vec<TrialResult> = self
            .trials
            .iter()
            .enumerate()
            .map(|(env, t)| {
                let base = avg(samples.base_measure[env], samples.n_measure);
                let measured = TrialMeasurement {
                    ee_pos_root: ee_measure(env, t.hand),
                    baseline_pos_root: *baseline_ee.get(t.hand),
                    ee_pos_heading: ee_heading(env, t.hand),
                    baseline_pos_heading: ee_heading(b, t.hand),
                    nominal_pos_root: *nominal.get(t.hand),
                    pelvis_tilt_deg: samples.tilt_measure[env] / samples.n_measure as f64,
                    base_drift_m: (base[0] - base_b[0]).hypot(base[1] - base_b[1]),
                    fell: samples.fell[env],
                };
                trial_result(env, t, &measured)
            })
            .collect();
        let q_baseline: Vec<f64> = samples
            .q_baseline
            .iter()
            .map(|q| q / samples.n_measure as f64)
            .collect();
        let analytic = match (&kp_static, self.model.base) {
            (Some(kp), BaseKind::Fixed) => Some(Hands::from_fn(|h| {
                pd_analytic_stiffness(self.model, &q_baseline, kp, self.ee.get(h))
            })),
            _ => None,
        };
        let per_axis = Hands::from_fn(|h| {
            Axes::from_fn(|a| {
                let sel: Vec<&TrialResult> = results
                    .iter()
                    .filter(|r| r.trial.hand == h && r.trial.axis == a)
                    .collect();
                let mut s = axis_stats(&sel);
                s.analytic_pd = analytic.as_ref().map(|an| an.get(h)[a as usize]);
                s
            })
        });
        let all: Vec<&TrialResult> = results.iter().collect();
        let right_signed: Vec<&TrialResult> = results.iter().filter(|r| !r.reversed).collect();
        let standing = || results.iter().filter(|r| !r.fell);
        let names = self.model.joint_names();
        let by_name = |v: &[f64]| names.iter().cloned().zip(v.iter().copied()).collect();
        let gains = |buf: &[f32]| {
            let g: Vec<f64> = (0..names.len())
                .map(|j| f64::from(buf[j * data.stride]))
                .collect();
            by_name(&g)
        };
        StiffnessReport {
            controller,
            base: match self.model.base {
                BaseKind::Fixed => "fixed".into(),
                BaseKind::Floating => "floating".into(),
            },
            config: self.cfg.clone(),
            n_envs: self.n_envs(),
            baseline_env: b,
            per_axis,
            overall: axis_stats(&all),
            overall_right_signed: axis_stats(&right_signed),
            reversed_trials: standing().filter(|r| r.reversed).count(),
            trials_below_5mm: standing()
                .filter(|r| r.displacement_along_force_m.abs() < 0.005)
                .count(),
            nominal_error: self.nominal_error(samples, &results, &nominal, &baseline_ee),
            falls: samples.fell.iter().filter(|f| **f).count(),
            baseline_fell: samples.fell[b],
            pose: by_name(pose),
            kp: gains(&data.kp),
            kd: gains(&data.kd),
            ee: self.ee.clone(),
            nominal_ee_pos_root: nominal,
            baseline_ee_pos_root: baseline_ee,
            baseline_joint_pos: by_name(&q_baseline),
            trials: results,
        }
    }

    fn nominal_error(
        &self,
        samples: &Samples,
        results: &[TrialResult],
        nominal: &Hands<[f64; 3]>,
        baseline_ee: &Hands<[f64; 3]>,
    ) -> NominalError {
        let errs = |hand: Option<Hand>| -> Vec<f64> {
            results
                .iter()
                .filter(|r| !r.fell && hand.is_none_or(|h| r.trial.hand == h))
                .map(|r| r.nominal_error_m)
                .collect()
        };
        let pre: Vec<f64> = (0..self.n_envs())
            .flat_map(|env| Hand::ALL.map(|h| (env, h)))
            .map(|(env, h)| {
                let p = samples.ee_pre[env * 2 + h as usize].map(|s| s / samples.n_pre as f64);
                dist(p, *nominal.get(h))
            })
            .collect();
        NominalError {
            perturbed: MeanStd::of(&errs(None)),
            perturbed_by_hand: Hands::from_fn(|h| MeanStd::of(&errs(Some(h)))),
            pre_ramp: MeanStd::of(&pre),
            baseline_env: Hands::from_fn(|h| dist(*baseline_ee.get(h), *nominal.get(h))),
        }
    }
}

/// What the windows gave for one trial's environment (window means).
struct TrialMeasurement {
    ee_pos_root: [f64; 3],
    baseline_pos_root: [f64; 3],
    ee_pos_heading: [f64; 3],
    baseline_pos_heading: [f64; 3],
    nominal_pos_root: [f64; 3],
    pelvis_tilt_deg: f64,
    base_drift_m: f64,
    fell: bool,
}

fn trial_result(env: usize, trial: &EvalTrial, m: &TrialMeasurement) -> TrialResult {
    let diff = |a: [f64; 3], b: [f64; 3]| DVec3::from(a) - DVec3::from(b);
    let displacement_root = diff(m.ee_pos_root, m.baseline_pos_root);
    let displacement_heading = diff(m.ee_pos_heading, m.baseline_pos_heading);
    let d = DVec3::from(trial.dir_root());
    let along_root = d.dot(displacement_root);
    TrialResult {
        trial: *trial,
        env,
        force_root_n: trial.force_root(),
        displacement_root_m: displacement_root.to_array(),
        displacement_along_force_m: along_root,
        reversed: along_root < 0.0,
        displacement_heading_m: displacement_heading.to_array(),
        displacement_along_force_heading_m: d.dot(displacement_heading),
        apparent_stiffness_n_per_m: trial.magnitude_n / along_root.abs(),
        nominal_error_m: dist(m.ee_pos_root, m.nominal_pos_root),
        pelvis_tilt_deg: m.pelvis_tilt_deg,
        base_drift_m: m.base_drift_m,
        fell: m.fell,
    }
}
