//! The EE compliance protocol of a Stage-2 controller (paper IV-A; spec §4.1–4.2), run through
//! [`HierEnv`] itself: the same HL observation builder, action map, frozen LL and physics as
//! training. The trials are the backbone protocol's ([`eval_trials`]: 2 hands × ±x/±y/±z ×
//! magnitudes = 60 for the paper's {5, 10, 15, 20, 30} N), one environment each, plus one
//! unperturbed baseline environment (the last); timing is [`EvalTiming`] in policy steps
//! (settle 1 s, ramp 0.5 s, hold 2 s, the last 0.5 s measured).
//!
//! [A] Frames: forces, targets and displacements are in the **heading frame** (the frame the
//! experts are trained in; the pelvis tilts by a few degrees at most while standing). Every
//! command is held at the static standing command with both hands at the EE centre
//! `[0.17, ±0.25, 0.08]` m, identity orientation.
//!
//! Metrics per trial (time means over the measurement window, `x̄_h`):
//! - `Δp = x̄_pushed − x̄_pushed(baseline)`; apparent stiffness `K̂ = ‖F‖ / |dᵀΔp|` (dropped when
//!   `|dᵀΔp| ≤ 1e-5` m); reversed when `dᵀΔp < 0`;
//! - the target `x*_h = x_nom,h + F_h / K_cmd` (unclamped; `F = 0` on the other hand);
//!   EE compliance error `‖x̄_h − x*_h‖` and nominal error `‖x̄_h − x_nom,h‖`, pooled over both
//!   hands and, separately, the pushed hand only;
//! - MAPE `mean |K̂ − K_cmd,d| / K_cmd,d` with `K_cmd,d` the commanded stiffness along the force;
//! - `force_head_rmse_n`: the RMS error (N) of the controller's force estimate against the true
//!   force input of the same observation, over every step and environment (if it estimates one).

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::commands::Command;
use crate::env::EnvConfig;
use crate::geometry::dist;
use crate::hier::{FORCE_OBS_SCALE_N, HierEnv, HierError, HierStep};
use crate::policy::PolicyError;
use crate::protocol::{
    EvalPerturbationConfig, EvalTiming, EvalTrial, MeanStd, eval_trials, percentile,
};
use crate::randomize::RandomizeConfig;

/// The [C] EE centre of the left hand (m, heading frame); the right hand's mirrors it in y.
pub const EE_CENTER_LEFT_M: [f64; 3] = [0.17, 0.25, 0.08];

/// Settings of the EE compliance protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComplianceProtocol {
    /// Timing and magnitudes.
    pub perturbation: EvalPerturbationConfig,
    /// Left-hand EE centre (m, heading frame).
    pub ee_center_m: [f64; 3],
    /// The stiffness the metrics compare against (N/m per axis).
    pub stiffness_cmd_n_per_m: [f64; 3],
    /// The commanded hand orientation.
    pub hand_orientation: HandOrientation,
    /// An offset added to both hands' centres (m, heading frame; the workspace poses move both
    /// hands by the same vector).
    pub pose_offset_m: [f64; 3],
}

/// The hand orientation the protocol commands.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandOrientation {
    /// The identity in the heading frame ([C]'s EE centre).
    #[default]
    Identity,
    /// The hands' orientation at the default pose (the backbone's nominal command).
    Nominal,
}

impl Default for ComplianceProtocol {
    fn default() -> Self {
        Self {
            perturbation: EvalPerturbationConfig::default(),
            ee_center_m: EE_CENTER_LEFT_M,
            stiffness_cmd_n_per_m: [600.0; 3],
            hand_orientation: HandOrientation::Identity,
            pose_offset_m: [0.0; 3],
        }
    }
}

impl ComplianceProtocol {
    /// Environments of a run: one per trial plus the baseline.
    pub fn num_envs(&self) -> usize {
        eval_trials(&self.perturbation.magnitudes_n).len() + 1
    }
}

/// The `G1Env` settings of a protocol run from the backbone's training env: one env per trial
/// plus the baseline, no randomisation, no observation noise, no training pushes.
pub fn compliance_env_config(train: &EnvConfig, proto: &ComplianceProtocol) -> EnvConfig {
    let mut env = train.clone();
    env.num_envs = proto.num_envs();
    env.randomize = RandomizeConfig::none();
    env.obs.noise.clear();
    env.perturb = false;
    env
}

/// One policy step of a Stage-2 controller: raw HL actions (or hand offsets in metres) and, if
/// it estimates one, the force input it believes it sees (`[n, 6]`, `[F_L, F_R] / 30 N`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HlAction {
    /// Raw HL actions `[n, 6]`, decoded by the env's expert limits (ignored with `offsets_m`).
    pub actions: Vec<f32>,
    /// Hand offsets in metres (`[env][hand][axis]`, heading frame), sent as they are
    /// ([`HierEnv::step_offsets`]): a mixture's or an oracle's output.
    pub offsets_m: Option<Vec<[[f64; 3]; 2]>>,
    /// The force estimate.
    pub force_estimate: Option<Vec<f32>>,
}

/// A deterministic Stage-2 controller of a [`HierEnv`] batch.
pub trait HlController {
    /// Name for reports.
    fn name(&self) -> String;
    /// The actions for the observations of the last step.
    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError>;
    /// Every environment was reset ([`HierEnv::reset`]): clear internal histories.
    fn reset(&mut self, _num_envs: usize) {}
    /// Commands the stiffness of env `env` (N/m, `[hand][axis]`, heading frame); it may change
    /// at any step, without a reset. Controllers with a fixed stiffness ignore it.
    fn command_stiffness(
        &mut self,
        _env: usize,
        _k_n_per_m: [[f64; 3]; 2],
    ) -> Result<(), PolicyError> {
        Ok(())
    }
}

/// Steps `env` with `action`: its offsets if it has them, else its raw actions.
pub fn apply_action(env: &mut HierEnv, action: &HlAction) -> Result<(), HierError> {
    match &action.offsets_m {
        Some(o) => env.step_offsets(o)?,
        None => env.step(&action.actions)?,
    };
    Ok(())
}

/// The zero HL action: the backbone alone at the nominal command.
pub struct ZeroHl;

impl HlController for ZeroHl {
    fn name(&self) -> String {
        "backbone (zero HL action)".into()
    }
    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        Ok(HlAction {
            actions: vec![0.0; step.rewards.len() * crate::hier::HL_ACTION_DIM],
            offsets_m: None,
            force_estimate: None,
        })
    }
}

/// One trial's measurements.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComplianceTrial {
    /// The trial.
    pub trial: EvalTrial,
    /// Its environment.
    pub env: usize,
    /// Full force (N, heading frame).
    pub force_heading_n: [f64; 3],
    /// Commanded stiffness along the force (N/m).
    pub k_cmd_n_per_m: f64,
    /// Target `x*` per hand (m).
    pub x_star_m: [[f64; 3]; 2],
    /// Mean hand positions over the window (m).
    pub x_mean_m: [[f64; 3]; 2],
    /// Pushed hand's displacement from the baseline env (m).
    pub displacement_m: [f64; 3],
    /// Its component along the force (m).
    pub displacement_along_force_m: f64,
    /// `‖F‖ / |dᵀΔp|` (N/m); `None` below 1e-5 m.
    pub apparent_stiffness_n_per_m: Option<f64>,
    /// The hand moved against the force.
    pub reversed: bool,
    /// `‖x̄_h − x*_h‖` per hand (m).
    pub ee_comp_err_m: [f64; 2],
    /// `‖x̄_h − x_nom,h‖` per hand (m).
    pub nominal_ee_err_m: [f64; 2],
    /// The env fell.
    pub fell: bool,
}

/// Errors pooled over both hands, and for the pushed hand only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PooledError {
    /// Both hands of every trial (m).
    pub mean: f64,
    /// Standard deviation (m).
    pub std: f64,
    /// Values pooled.
    pub n: usize,
    /// The pushed hand only.
    pub pushed: MeanStd,
}

/// Quantiles of one axis's apparent stiffness (N/m).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AxisQuantiles {
    /// Median.
    pub median: f64,
    /// 25th percentile.
    pub p25: f64,
    /// 75th percentile.
    pub p75: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Trials with a stiffness.
    pub n: usize,
}

/// Per-axis quantiles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PerAxis {
    /// Forces along ±x.
    pub x: AxisQuantiles,
    /// Forces along ±y.
    pub y: AxisQuantiles,
    /// Forces along ±z.
    pub z: AxisQuantiles,
}

/// Apparent stiffness over all trials.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ApparentStiffness {
    /// Mean (N/m).
    pub mean: f64,
    /// Standard deviation (N/m).
    pub std: f64,
    /// Trials with a stiffness.
    pub n: usize,
    /// Per force axis.
    pub per_axis: PerAxis,
}

/// The protocol's report (field names are the stable JSON paths).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ComplianceReport {
    /// Controller name.
    pub controller: String,
    /// Trials (without the baseline).
    pub n_trials: usize,
    /// Environments that fell (trials and baseline).
    pub falls: usize,
    /// Trials whose hand moved against the force.
    pub reversed_trials: usize,
    /// The stiffness compared against (N/m).
    pub stiffness_cmd_n_per_m: [f64; 3],
    /// Left-hand EE centre (m).
    pub ee_center_m: [f64; 3],
    /// Offset of both hands from their centres (m).
    pub pose_offset_m: [f64; 3],
    /// The commanded hand orientation.
    pub hand_orientation: HandOrientation,
    /// EE compliance error.
    pub ee_comp_err_m: PooledError,
    /// Nominal EE error.
    pub nominal_ee_err_m: PooledError,
    /// Apparent stiffness.
    pub apparent_stiffness_n_per_m: ApparentStiffness,
    /// Mean absolute percentage error of the apparent stiffness.
    pub stiffness_mape: f64,
    /// RMS error of the force estimate (N), if the controller has one.
    pub force_head_rmse_n: Option<f64>,
    /// The baseline env's hand positions (m).
    pub baseline_x_mean_m: [[f64; 3]; 2],
    /// Per trial.
    pub trials: Vec<ComplianceTrial>,
}

/// The protocol's command: [`centre_command`] with both hands moved by `proto.pose_offset_m`.
pub fn protocol_command(nominal: &Command, proto: &ComplianceProtocol) -> Command {
    let mut c = centre_command(nominal, proto.ee_center_m, proto.hand_orientation);
    for hand in &mut c.hand_pos {
        for d in 0..3 {
            hand[d] += proto.pose_offset_m[d];
        }
    }
    c
}

/// The standing command with both hands at the EE centre (`nominal`'s height; its hand
/// orientation or the identity).
pub fn centre_command(
    nominal: &Command,
    left_center_m: [f64; 3],
    orientation: HandOrientation,
) -> Command {
    let c = left_center_m;
    let hand_quat = match orientation {
        HandOrientation::Identity => [[1.0, 0.0, 0.0, 0.0]; 2],
        HandOrientation::Nominal => nominal.hand_quat,
    };
    Command {
        lin_vel: [0.0; 2],
        yaw_rate: 0.0,
        hand_pos: [c, [c[0], -c[1], c[2]]],
        hand_quat,
        ..*nominal
    }
}

/// Runs the protocol on `env` (built from [`compliance_env_config`]) driven by `ctrl`, which is
/// commanded `proto.stiffness_cmd_n_per_m` on both hands of every env. Turns `env`'s automatic
/// resets off, freezes its commands and overrides its forces.
pub fn run_compliance_protocol(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    proto: &ComplianceProtocol,
) -> Result<ComplianceReport, HierError> {
    let trials = eval_trials(&proto.perturbation.magnitudes_n);
    let n = trials.len() + 1;
    if env.num_envs() != n {
        return Err(HierError::Invalid(format!(
            "the hierarchy has {} environments, the protocol needs {n} ({} trials + 1 baseline)",
            env.num_envs(),
            trials.len()
        )));
    }
    let timing = EvalTiming::new(&proto.perturbation, env.policy_dt())
        .map_err(|e| HierError::Invalid(e.to_string()))?;
    env.set_auto_reset(false);
    let nominal = env.g1.commands.nominal.command();
    let command = protocol_command(&nominal, proto);
    env.g1.freeze_commands(Some(vec![command; n]))?;
    for e in 0..n {
        ctrl.command_stiffness(e, [proto.stiffness_cmd_n_per_m; 2])?;
    }
    env.reset();
    ctrl.reset(n);
    let mut fell = vec![false; n];
    let mut x_sum = vec![[[0.0; 3]; 2]; n];
    let mut window = 0usize;
    let (mut se, mut se_n) = (0.0, 0usize);
    let mut estimates = false;
    for k in 0..timing.total_steps() {
        let scale = timing.force_scale(k);
        let forces: Vec<[[f64; 3]; 2]> = (0..n)
            .map(|e| {
                let mut f = [[0.0; 3]; 2];
                if let Some(t) = trials.get(e) {
                    f[t.hand as usize] = t.force_root().map(|x| x * scale);
                }
                f
            })
            .collect();
        env.set_force_override(Some(forces))?;
        let action = ctrl.act(env.last())?;
        if let Some(est) = &action.force_estimate {
            estimates = true;
            for (p, t) in est.iter().zip(&env.last().force) {
                se += ((p - t) as f64 * FORCE_OBS_SCALE_N).powi(2);
                se_n += 1;
            }
        }
        apply_action(env, &action)?;
        for (f, t) in fell.iter_mut().zip(&env.last().terminated) {
            *f |= *t;
        }
        if timing.is_measured(k) {
            window += 1;
            for (e, sum) in x_sum.iter_mut().enumerate() {
                let x = env.hand_pos_heading(e);
                for h in 0..2 {
                    for d in 0..3 {
                        sum[h][d] += x[h][d];
                    }
                }
            }
        }
    }
    env.set_force_override(None)?;
    let x_mean: Vec<[[f64; 3]; 2]> = x_sum
        .iter()
        .map(|s| s.map(|h| h.map(|v| v / window.max(1) as f64)))
        .collect();
    let force_rmse = (estimates && se_n > 0).then(|| (se / se_n as f64).sqrt());
    report_from_means(ctrl.name(), proto, &command, &x_mean, &fell, force_rmse)
}

/// The report from the window-mean hand positions (m, heading frame) of every env (trials in
/// [`eval_trials`] order, then the baseline) and their fall flags: the metrics of the module
/// docs. `command` is the protocol's ([`protocol_command`]). Public so that the metrics can be
/// checked on synthetic springs.
pub fn report_from_means(
    controller: String,
    proto: &ComplianceProtocol,
    command: &Command,
    x_mean_m: &[[[f64; 3]; 2]],
    fell: &[bool],
    force_head_rmse_n: Option<f64>,
) -> Result<ComplianceReport, HierError> {
    let trials = eval_trials(&proto.perturbation.magnitudes_n);
    let n = trials.len() + 1;
    if x_mean_m.len() != n || fell.len() != n {
        return Err(HierError::Invalid(format!(
            "{} hand means and {} fall flags for {n} environments",
            x_mean_m.len(),
            fell.len()
        )));
    }
    let results: Vec<ComplianceTrial> = trials
        .iter()
        .enumerate()
        .map(|(e, t)| trial_result(e, t, command, x_mean_m, fell[e], proto))
        .collect();
    Ok(summarise(
        controller,
        results,
        fell.iter().filter(|f| **f).count(),
        x_mean_m[n - 1],
        proto,
        force_head_rmse_n,
    ))
}

fn trial_result(
    e: usize,
    t: &EvalTrial,
    command: &Command,
    x_mean: &[[[f64; 3]; 2]],
    fell: bool,
    proto: &ComplianceProtocol,
) -> ComplianceTrial {
    let base = x_mean[x_mean.len() - 1];
    let h = t.hand as usize;
    let force = t.force_root();
    let dir = t.dir_root();
    let k_cmd = proto.stiffness_cmd_n_per_m[t.axis as usize];
    let mut x_star = command.hand_pos;
    for d in 0..3 {
        x_star[h][d] += force[d] / proto.stiffness_cmd_n_per_m[d];
    }
    let x = x_mean[e];
    let dp = DVec3::from(x[h]) - DVec3::from(base[h]);
    let along = DVec3::from(dir).dot(dp);
    ComplianceTrial {
        trial: *t,
        env: e,
        force_heading_n: force,
        k_cmd_n_per_m: k_cmd,
        x_star_m: x_star,
        x_mean_m: x,
        displacement_m: dp.to_array(),
        displacement_along_force_m: along,
        apparent_stiffness_n_per_m: (along.abs() > 1e-5).then(|| t.magnitude_n / along.abs()),
        reversed: along < 0.0,
        ee_comp_err_m: std::array::from_fn(|k| dist(x[k], x_star[k])),
        nominal_ee_err_m: std::array::from_fn(|k| dist(x[k], command.hand_pos[k])),
        fell,
    }
}

fn pooled(trials: &[ComplianceTrial], f: impl Fn(&ComplianceTrial) -> [f64; 2]) -> PooledError {
    let both: Vec<f64> = trials.iter().flat_map(&f).collect();
    let pushed: Vec<f64> = trials.iter().map(|t| f(t)[t.trial.hand as usize]).collect();
    let all = MeanStd::of(&both);
    PooledError {
        mean: all.mean,
        std: all.std,
        n: all.n,
        pushed: MeanStd::of(&pushed),
    }
}

fn quantiles(mut k: Vec<f64>) -> AxisQuantiles {
    k.sort_by(f64::total_cmp);
    AxisQuantiles {
        median: percentile(&k, 50.0),
        p25: percentile(&k, 25.0),
        p75: percentile(&k, 75.0),
        p95: percentile(&k, 95.0),
        n: k.len(),
    }
}

fn summarise(
    controller: String,
    trials: Vec<ComplianceTrial>,
    falls: usize,
    baseline: [[f64; 3]; 2],
    proto: &ComplianceProtocol,
    force_head_rmse_n: Option<f64>,
) -> ComplianceReport {
    let with_k: Vec<(&ComplianceTrial, f64)> = trials
        .iter()
        .filter_map(|t| t.apparent_stiffness_n_per_m.map(|k| (t, k)))
        .collect();
    let ks: Vec<f64> = with_k.iter().map(|(_, k)| *k).collect();
    let axis = |a: usize| {
        quantiles(
            with_k
                .iter()
                .filter(|(t, _)| t.trial.axis as usize == a)
                .map(|(_, k)| *k)
                .collect(),
        )
    };
    let all = MeanStd::of(&ks);
    let mape = with_k
        .iter()
        .map(|(t, k)| (k - t.k_cmd_n_per_m).abs() / t.k_cmd_n_per_m)
        .sum::<f64>()
        / with_k.len() as f64;
    ComplianceReport {
        controller,
        n_trials: trials.len(),
        falls,
        reversed_trials: trials.iter().filter(|t| t.reversed).count(),
        stiffness_cmd_n_per_m: proto.stiffness_cmd_n_per_m,
        ee_center_m: proto.ee_center_m,
        pose_offset_m: proto.pose_offset_m,
        hand_orientation: proto.hand_orientation,
        ee_comp_err_m: pooled(&trials, |t| t.ee_comp_err_m),
        nominal_ee_err_m: pooled(&trials, |t| t.nominal_ee_err_m),
        apparent_stiffness_n_per_m: ApparentStiffness {
            mean: all.mean,
            std: all.std,
            n: all.n,
            per_axis: PerAxis {
                x: axis(0),
                y: axis(1),
                z: axis(2),
            },
        },
        stiffness_mape: mape,
        force_head_rmse_n,
        baseline_x_mean_m: baseline,
        trials,
    }
}
