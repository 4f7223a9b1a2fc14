//! The paper's apparent-stiffness evaluation of any controller behind [`Controller`].
//!
//! # Protocol
//! One batch of `60 + 1` environments: one per trial of [`eval_trials`] (2 hands × 3 root-frame
//! axes × 2 signs × 5 magnitudes) and one **unperturbed baseline environment** (the last). All start
//! in the controller's default pose with the nominal EE–root command (both hands at the default
//! pose's positions in the root frame). The run is a settle period without force (1.0 s), the
//! linear ramp (0.5 s) and the hold (2.0 s) of [`EvalTiming`]; the trial force is fixed in the root
//! (pelvis) frame, re-expressed in the world at every physics step, and acts at the hand's EE point.
//! The controller runs at the policy rate (every `policy_decimation` physics steps), forces and
//! physics at `dt`.
//!
//! Measurements are averaged over the last 0.5 s of the hold. The displacement of trial `i` is
//! `Δp_i = p̄_i − p̄_baseline`, both the pushed hand's EE position in the root frame averaged over
//! the same window, `p̄_baseline` from the baseline environment. The baseline is a separate
//! environment rather than the same environment before the ramp so that whatever the unperturbed
//! controller does during the window (drift, sway, a policy's limit cycle) cancels; in a
//! deterministic simulation it is exactly the trial environment's unforced trajectory. The apparent
//! stiffness is `K_i = |F_i| / |d_iᵀ Δp_i|` (N/m), summarised per hand and axis over both signs and
//! all magnitudes (median, P5, P25, P75, P95, linear-interpolated percentiles). Trials whose
//! environment fell (free base: pelvis below `fall_height_m` or tilted more than `fall_tilt_deg`)
//! or diverged are reported but left out of the statistics.
//!
//! The **nominal EE error** is `|p − p_nominal|` in the root frame: for the perturbed hand of every
//! trial in the measurement window (the paper's metric), for the baseline environment, and over all
//! environments and both hands in the last 0.5 s before the ramp (unperturbed).
//!
//! For a controller that is a plain joint PD ([`Controller::static_joint_stiffness`]) on a fixed
//! base, the report also carries the analytic stiffness `1 / (J K_p⁻¹ Jᵀ)_dd` at the baseline's
//! equilibrium configuration ([`pd_analytic_stiffness`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ceer_sim::batch::{self, Data, State};
use ceer_sim::dynamics::{self, BaseState, Workspace};
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, Model, g1, scenario};
use serde::{Deserialize, Serialize};

use crate::perturbation::{
    Axis, EvalPerturbationConfig, EvalTiming, EvalTrial, Hand, PerturbationError, eval_trials,
};

mod env_run;
pub use env_run::{
    prepare_for_protocol, protocol_env_config, run_env_stiffness_protocol,
    run_env_stiffness_protocol_observed,
};

/// A controller failed.
#[derive(Debug, thiserror::Error)]
#[error("controller `{controller}`: {message}")]
pub struct ControllerError {
    /// Controller name.
    pub controller: String,
    /// What went wrong.
    pub message: String,
}

/// Errors of the evaluation protocol.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The robot model could not be loaded.
    #[error("loading the model: {0}")]
    Model(#[from] ceer_sim::ModelError),
    /// An end-effector frame is missing.
    #[error("end-effector frame `{0}` is not in the model")]
    UnknownFrame(String),
    /// Bad timing or magnitudes.
    #[error(transparent)]
    Perturbation(#[from] PerturbationError),
    /// Another configuration value is out of range.
    #[error("invalid protocol config: {0}")]
    InvalidConfig(String),
    /// The controller failed.
    #[error(transparent)]
    Controller(#[from] ControllerError),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] crate::policy::PolicyError),
    /// The environment failed (e.g. its physics backend).
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    /// A [`StepObserver`] failed.
    #[error("step observer: {0}")]
    Observer(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// JSON encoding failed.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The plot could not be drawn.
    #[error("plot {path}: {message}")]
    Plot {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
}

/// A value per hand.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Hands<T> {
    /// Left hand.
    pub left: T,
    /// Right hand.
    pub right: T,
}

impl<T> Hands<T> {
    /// Builds both from a function of the hand.
    pub fn from_fn(mut f: impl FnMut(Hand) -> T) -> Self {
        Self {
            left: f(Hand::Left),
            right: f(Hand::Right),
        }
    }

    /// The value of `hand`.
    pub fn get(&self, hand: Hand) -> &T {
        match hand {
            Hand::Left => &self.left,
            Hand::Right => &self.right,
        }
    }
}

/// A value per root-frame axis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Axes<T> {
    /// x (forward).
    pub x: T,
    /// y (left).
    pub y: T,
    /// z (up).
    pub z: T,
}

impl<T> Axes<T> {
    /// Builds all three from a function of the axis.
    pub fn from_fn(mut f: impl FnMut(Axis) -> T) -> Self {
        Self {
            x: f(Axis::X),
            y: f(Axis::Y),
            z: f(Axis::Z),
        }
    }

    /// The value of `axis`.
    pub fn get(&self, axis: Axis) -> &T {
        match axis {
            Axis::X => &self.x,
            Axis::Y => &self.y,
            Axis::Z => &self.z,
        }
    }
}

/// A commanded hand pose in the root frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandCommand {
    /// EE position in the root frame (m).
    pub pos_root: [f64; 3],
    /// EE orientation in the root frame (row-major rotation matrix).
    pub rot_root: [[f64; 3]; 3],
}

/// The nominal EE–root command of one environment (the paper's 3-kp interface, standing).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EeRootCommand {
    /// Hand poses in the root frame.
    pub hands: Hands<HandCommand>,
    /// Root (pelvis) height above the ground (m).
    pub root_height_m: f64,
    /// Root planar velocity in the heading frame (m/s).
    pub root_lin_vel_xy: [f64; 2],
    /// Root yaw rate (rad/s).
    pub root_yaw_rate: f64,
}

/// What a controller sees at a policy step.
pub struct ControlInput<'a> {
    /// The robot model.
    pub model: &'a Model,
    /// Current state of all environments.
    pub state: &'a State,
    /// Nominal command per environment (`n_envs` entries).
    pub commands: &'a [EeRootCommand],
    /// Number of environments in use (`state.stride` may be larger).
    pub n_envs: usize,
    /// Policy step index since the start of the run.
    pub policy_step: usize,
    /// Policy period (s).
    pub dt_policy_s: f64,
}

/// A whole-body controller evaluated by the protocol, called once per policy step (50 Hz).
///
/// It writes PD targets (`data.q_target`) and optionally gains (`data.kp`, `data.kd`) and
/// feed-forward torques (`data.tau`) for every environment `0..n_envs`; the simulator's PD runs
/// inside the physics loop. Learned policies implement it by building observations from
/// `input.state` and `input.commands`.
pub trait Controller {
    /// Short name for reports (`"pd"`, a checkpoint name, …).
    fn name(&self) -> String;

    /// Default joint positions in model order (rad): the initial pose and the action offset.
    fn default_pose(&self, model: &Model) -> Vec<f64>;

    /// Called once before the run: set gains and initial targets of environments `0..n_envs`.
    fn reset(
        &mut self,
        model: &Model,
        data: &mut Data,
        n_envs: usize,
    ) -> Result<(), ControllerError>;

    /// One policy step: write targets (and optionally gains / feed-forward) into `data`.
    fn act(&mut self, input: &ControlInput<'_>, data: &mut Data) -> Result<(), ControllerError>;

    /// The joint stiffness `K_p` (model order, N·m/rad) when the controller is a plain joint PD
    /// with fixed targets, for the analytic stiffness reference; `None` otherwise.
    fn static_joint_stiffness(&self, _model: &Model) -> Option<Vec<f64>> {
        None
    }
}

/// What a [`StepObserver`] sees after every physics step.
pub struct StepView<'a> {
    /// Physics step just taken (0-based).
    pub step: usize,
    /// Simulation time after the step (s).
    pub t_s: f64,
    /// The robot model.
    pub model: &'a Model,
    /// State after the step.
    pub state: &'a State,
    /// Data of the step (targets, gains, the external forces that acted).
    pub data: &'a Data,
    /// Nominal command per environment.
    pub commands: &'a [EeRootCommand],
    /// The trials, environment `i` running trial `i`; the baseline environment is `trials.len()`.
    pub trials: &'a [EvalTrial],
}

/// A hook called after every physics step of a protocol run (e.g. a recorder).
pub trait StepObserver {
    /// Called after physics step `view.step`.
    fn after_step(
        &mut self,
        view: &StepView<'_>,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>>;
}

/// No observation.
impl StepObserver for () {
    fn after_step(
        &mut self,
        _view: &StepView<'_>,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        Ok(())
    }
}

/// The PD-only "zero action" controller: constant targets at a pose, constant gains.
#[derive(Clone, Debug, PartialEq)]
pub struct PdController {
    /// Targets (rad), model order.
    pub pose: Vec<f64>,
    /// Proportional gains (N·m/rad), model order.
    pub kp: Vec<f64>,
    /// Derivative gains (N·m·s/rad), model order.
    pub kd: Vec<f64>,
}

impl PdController {
    /// The G1 stand pose with the stand gains ([`g1::stand_pose`], [`g1::stand_gains`]).
    pub fn g1_stand(model: &Model) -> Self {
        let (kp, kd) = g1::stand_gains(model).into_iter().unzip();
        Self {
            pose: g1::stand_pose(model),
            kp,
            kd,
        }
    }

    fn write_targets(&self, data: &mut Data, n_envs: usize) {
        let s = data.stride;
        for (j, &q) in self.pose.iter().enumerate() {
            data.q_target[j * s..j * s + n_envs].fill(q as f32);
        }
    }
}

impl Controller for PdController {
    fn name(&self) -> String {
        "pd".into()
    }

    fn default_pose(&self, _model: &Model) -> Vec<f64> {
        self.pose.clone()
    }

    fn reset(
        &mut self,
        model: &Model,
        data: &mut Data,
        n_envs: usize,
    ) -> Result<(), ControllerError> {
        let nj = model.n_joints();
        if [self.pose.len(), self.kp.len(), self.kd.len()] != [nj; 3] {
            return Err(ControllerError {
                controller: self.name(),
                message: format!("pose/kp/kd must have {nj} entries (one per joint)"),
            });
        }
        let s = data.stride;
        for j in 0..nj {
            data.kp[j * s..j * s + n_envs].fill(self.kp[j] as f32);
            data.kd[j * s..j * s + n_envs].fill(self.kd[j] as f32);
            data.tau[j * s..j * s + n_envs].fill(0.0);
        }
        self.write_targets(data, n_envs);
        Ok(())
    }

    fn act(&mut self, input: &ControlInput<'_>, data: &mut Data) -> Result<(), ControllerError> {
        self.write_targets(data, input.n_envs);
        Ok(())
    }

    fn static_joint_stiffness(&self, _model: &Model) -> Option<Vec<f64>> {
        Some(self.kp.clone())
    }
}

/// Settings of a protocol run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// Trial magnitudes and timing.
    pub perturbation: EvalPerturbationConfig,
    /// Physics steps per policy step (4 → 50 Hz at dt = 5 ms).
    pub policy_decimation: usize,
    /// Physics settings.
    pub step: StepConfig,
    /// Ground plane offset used with a fixed base (m), far below so that no contact acts.
    pub fixed_base_ground_offset_m: f64,
    /// Free base: a pelvis lower than this counts as a fall (m).
    pub fall_height_m: f64,
    /// Free base: a pelvis tilt above this counts as a fall (degrees).
    pub fall_tilt_deg: f64,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            perturbation: EvalPerturbationConfig::default(),
            policy_decimation: 4,
            step: StepConfig::default(),
            fixed_base_ground_offset_m: -10.0,
            fall_height_m: 0.5,
            fall_tilt_deg: 60.0,
        }
    }
}

/// The EE point of a hand: a frame, the body (link) it is attached to and its offset there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EePoint {
    /// Frame name (`left_hand_ee`).
    pub frame: String,
    /// Link (simulated body) carrying the frame.
    pub link: String,
    /// The EE point in the link frame (m).
    pub offset: [f64; 3],
    #[serde(skip)]
    body: usize,
}

impl EePoint {
    /// Resolves the EE frame of `hand` in `model`.
    pub fn resolve(model: &Model, hand: Hand) -> Result<Self, ProtocolError> {
        let name = hand.frame_name();
        let f = model
            .frame_index(name)
            .map(|i| &model.frames[i])
            .ok_or_else(|| ProtocolError::UnknownFrame(name.into()))?;
        Ok(Self {
            frame: name.into(),
            link: model.bodies[f.body].name.clone(),
            offset: f.pose.pos,
            body: f.body,
        })
    }

    /// The simulated body carrying the point.
    pub fn body(&self) -> usize {
        self.body
    }
}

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

/// Window sums collected during the run.
struct Samples {
    /// `[env * 2 + hand]`, root frame, measurement window.
    ee_measure: Vec<[f64; 3]>,
    /// `[env * 2 + hand]`, heading frame, measurement window.
    ee_measure_heading: Vec<[f64; 3]>,
    /// `[env * 2 + hand]`, root frame, pre-ramp window.
    ee_pre: Vec<[f64; 3]>,
    /// Per environment: pelvis position in the world, measurement window.
    base_measure: Vec<[f64; 3]>,
    /// Per environment: pelvis tilt (deg), measurement window.
    tilt_measure: Vec<f64>,
    /// Baseline environment's joint positions, measurement window.
    q_baseline: Vec<f64>,
    n_measure: usize,
    n_pre: usize,
    fell: Vec<bool>,
}

impl Samples {
    fn new(n_envs: usize, n_joints: usize) -> Self {
        Self {
            ee_measure: vec![[0.0; 3]; 2 * n_envs],
            ee_measure_heading: vec![[0.0; 3]; 2 * n_envs],
            ee_pre: vec![[0.0; 3]; 2 * n_envs],
            base_measure: vec![[0.0; 3]; n_envs],
            tilt_measure: vec![0.0; n_envs],
            q_baseline: vec![0.0; n_joints],
            n_measure: 0,
            n_pre: 0,
            fell: vec![false; n_envs],
        }
    }

    /// Adds the state in `data` (kinematics current) to the measurement or pre-ramp window.
    fn add(&mut self, measured: bool, state: &State, data: &Data, ee: &Hands<EePoint>, b: usize) {
        let add3 = |sum: &mut [f64; 3], p: [f64; 3]| *sum = std::array::from_fn(|c| sum[c] + p[c]);
        let n = self.fell.len();
        if measured {
            self.n_measure += 1;
            for env in 0..n {
                let pelvis = PelvisPose::of(data, env);
                for hand in Hand::ALL {
                    let (root, heading) = pelvis.ee_root_and_heading(data, env, ee.get(hand));
                    add3(&mut self.ee_measure[env * 2 + hand as usize], root);
                    add3(
                        &mut self.ee_measure_heading[env * 2 + hand as usize],
                        heading,
                    );
                }
                add3(&mut self.base_measure[env], pelvis.pos_world);
                self.tilt_measure[env] += pelvis.tilt_deg();
            }
            for (j, q) in self.q_baseline.iter_mut().enumerate() {
                *q += f64::from(state.q[state.at(j, b)]);
            }
        } else {
            self.n_pre += 1;
            for env in 0..n {
                for hand in Hand::ALL {
                    let p = ee_pos_root(data, env, ee.get(hand));
                    add3(&mut self.ee_pre[env * 2 + hand as usize], p);
                }
            }
        }
    }
}

/// The pelvis (root body) pose of one environment from the batched kinematics.
struct PelvisPose {
    /// Position in the world (m).
    pos_world: [f64; 3],
    /// Rotation, root → world, row-major.
    rot_world: [[f64; 3]; 3],
}

impl PelvisPose {
    fn of(data: &Data, env: usize) -> Self {
        let s = data.stride;
        Self {
            pos_world: std::array::from_fn(|c| f64::from(data.body_pos_world[c * s + env])),
            rot_world: std::array::from_fn(|r| {
                std::array::from_fn(|c| f64::from(data.body_rot_world[(r * 3 + c) * s + env]))
            }),
        }
    }

    /// Angle between the pelvis z axis and the world vertical (deg).
    fn tilt_deg(&self) -> f64 {
        self.rot_world[2][2].clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// An EE point's position relative to the pelvis in the root frame and in the heading frame
    /// (the pelvis yaw only).
    fn ee_root_and_heading(&self, data: &Data, env: usize, ee: &EePoint) -> ([f64; 3], [f64; 3]) {
        let root = ee_pos_root(data, env, ee);
        let rel_world = crate::terms::mat_vec(&self.rot_world, root);
        let yaw = self.rot_world[1][0].atan2(self.rot_world[0][0]);
        let (sin, cos) = yaw.sin_cos();
        let heading = [
            cos * rel_world[0] + sin * rel_world[1],
            -sin * rel_world[0] + cos * rel_world[1],
            rel_world[2],
        ];
        (root, heading)
    }
}

/// Runs the protocol on the built-in G1 with a `base`.
pub fn run_g1_stiffness_protocol(
    controller: &mut dyn Controller,
    base: BaseKind,
    cfg: &ProtocolConfig,
) -> Result<StiffnessReport, ProtocolError> {
    let model = g1::load(base)?;
    run_stiffness_protocol(controller, &model, cfg)
}

/// Runs the protocol on `model` (fixed or floating base, as loaded) and measures `controller`.
pub fn run_stiffness_protocol(
    controller: &mut dyn Controller,
    model: &Model,
    cfg: &ProtocolConfig,
) -> Result<StiffnessReport, ProtocolError> {
    run_stiffness_protocol_observed(controller, model, cfg, &mut ())
}

/// [`run_stiffness_protocol`] with `observer` called after every physics step.
pub fn run_stiffness_protocol_observed(
    controller: &mut dyn Controller,
    model: &Model,
    cfg: &ProtocolConfig,
    observer: &mut dyn StepObserver,
) -> Result<StiffnessReport, ProtocolError> {
    if cfg.policy_decimation == 0 {
        return Err(ProtocolError::InvalidConfig(
            "policy_decimation must be ≥ 1".into(),
        ));
    }
    let timing = EvalTiming::new(&cfg.perturbation, cfg.step.dt)?;
    let trials = eval_trials(&cfg.perturbation.magnitudes_n);
    let ee = Hands {
        left: EePoint::resolve(model, Hand::Left)?,
        right: EePoint::resolve(model, Hand::Right)?,
    };
    let n_envs = trials.len() + 1;
    let pose = controller.default_pose(model);
    if pose.len() != model.n_joints() {
        return Err(ProtocolError::InvalidConfig(format!(
            "controller pose has {} joints, the model {}",
            pose.len(),
            model.n_joints()
        )));
    }
    let command = nominal_command(model, &pose, &ee);
    let mut state = State::new(model, n_envs);
    let mut data = Data::new(model, &state);
    init_state(model, &pose, &mut state, &mut data);
    controller.reset(model, &mut data, n_envs)?;
    let commands = vec![command; n_envs];
    let run = Run {
        model,
        cfg,
        timing,
        trials: &trials,
        ee: &ee,
        commands: &commands,
    };
    let samples = run.simulate(controller, observer, &mut state, &mut data)?;
    let kp_static = controller.static_joint_stiffness(model);
    Ok(run.report(
        controller.name(),
        kp_static,
        &data,
        &command,
        &pose,
        &samples,
    ))
}

/// All environments at `pose`, upright, the base at the standing height, targets at `pose`.
fn init_state(model: &Model, pose: &[f64], state: &mut State, data: &mut Data) {
    scenario::setup_stand(model, state, data);
    let z0 = scenario::standing_base_height(model, pose) as f32;
    let s = state.stride;
    state.base_pos[2 * s..3 * s].fill(z0);
    for (j, &q) in pose.iter().enumerate() {
        state.q[j * s..(j + 1) * s].fill(q as f32);
        data.q_target[j * s..(j + 1) * s].fill(q as f32);
    }
}

/// The nominal command: both hands at `pose`'s EE poses in the root frame, standing still.
fn nominal_command(model: &Model, pose: &[f64], ee: &Hands<EePoint>) -> EeRootCommand {
    let mut ws = Workspace::<f64>::new(model);
    dynamics::kinematics(model, &mut ws, &identity_base(), pose);
    let hand = |p: &EePoint| {
        let x = &ws.x_world[p.body];
        let pos = x.apply_point(v3(p.offset));
        HandCommand {
            pos_root: [pos.x, pos.y, pos.z],
            rot_root: x.rot.r.map(|r| [r.x, r.y, r.z]),
        }
    };
    EeRootCommand {
        hands: Hands {
            left: hand(&ee.left),
            right: hand(&ee.right),
        },
        root_height_m: scenario::standing_base_height(model, pose),
        root_lin_vel_xy: [0.0; 2],
        root_yaw_rate: 0.0,
    }
}

/// The fixed inputs of one protocol run.
struct Run<'a> {
    model: &'a Model,
    cfg: &'a ProtocolConfig,
    timing: EvalTiming,
    trials: &'a [EvalTrial],
    ee: &'a Hands<EePoint>,
    commands: &'a [EeRootCommand],
}

impl Run<'_> {
    fn n_envs(&self) -> usize {
        self.trials.len() + 1
    }

    fn baseline_env(&self) -> usize {
        self.trials.len()
    }

    fn step_config(&self) -> StepConfig {
        let mut step = self.cfg.step.clone();
        if self.model.base == BaseKind::Fixed {
            step.ground_offset = self.cfg.fixed_base_ground_offset_m;
        }
        step
    }

    /// The whole timeline: controller at the policy rate, forces and physics every step.
    fn simulate(
        &self,
        controller: &mut dyn Controller,
        observer: &mut dyn StepObserver,
        state: &mut State,
        data: &mut Data,
    ) -> Result<Samples, ProtocolError> {
        let n = self.n_envs();
        let step_cfg = self.step_config();
        let mut samples = Samples::new(n, self.model.n_joints());
        for k in 0..self.timing.total_steps() {
            if k % self.cfg.policy_decimation == 0 {
                let input = ControlInput {
                    model: self.model,
                    state,
                    commands: self.commands,
                    n_envs: n,
                    policy_step: k / self.cfg.policy_decimation,
                    dt_policy_s: self.cfg.step.dt * self.cfg.policy_decimation as f64,
                };
                controller.act(&input, data)?;
            }
            self.apply_forces(k, state, data);
            batch::step(self.model, &step_cfg, state, data);
            self.check_falls(state, data, &mut samples.fell);
            self.sample(k, state, data, &mut samples);
            let view = StepView {
                step: k,
                t_s: (k + 1) as f64 * self.cfg.step.dt,
                model: self.model,
                state,
                data,
                commands: self.commands,
                trials: self.trials,
            };
            observer
                .after_step(&view)
                .map_err(ProtocolError::Observer)?;
        }
        Ok(samples)
    }

    /// Writes every trial's force for physics step `k` (root-frame force rotated to the world).
    fn apply_forces(&self, k: usize, state: &State, data: &mut Data) {
        let scale = self.timing.force_scale(k);
        for (env, trial) in self.trials.iter().enumerate() {
            let rot_root_world = base_rot(state, env);
            let force_root = trial.force_root().map(|f| f * scale);
            let force_world: [f32; 3] = std::array::from_fn(|r| {
                (0..3)
                    .map(|c| rot_root_world[r][c] * force_root[c])
                    .sum::<f64>() as f32
            });
            let p = self.ee.get(trial.hand);
            data.set_external_force(env, p.body, force_world, p.offset.map(|x| x as f32));
        }
    }

    /// Latches falls (free base) and divergence per environment.
    fn check_falls(&self, state: &State, data: &Data, fell: &mut [bool]) {
        let cos_max_tilt = self.cfg.fall_tilt_deg.to_radians().cos();
        for (env, f) in fell.iter_mut().enumerate() {
            if data.nonfinite[env] {
                *f = true;
            }
            if self.model.base == BaseKind::Floating {
                let height = f64::from(state.base_pos[state.at(2, env)]);
                let cos_tilt = base_rot(state, env)[2][2];
                if height < self.cfg.fall_height_m || cos_tilt < cos_max_tilt {
                    *f = true;
                }
            }
        }
    }

    /// Accumulates EE positions (and the baseline's joints) in the two windows.
    fn sample(&self, k: usize, state: &State, data: &mut Data, samples: &mut Samples) {
        let measured = self.timing.is_measured(k);
        if !measured && !self.timing.is_pre_ramp(k) {
            return;
        }
        batch::kinematics(self.model, state, data);
        samples.add(measured, state, data, self.ee, self.baseline_env());
    }

    /// Turns the window sums into the report; `controller` names the controller, `kp_static` is
    /// its joint stiffness when it is a plain joint PD, `data` holds the gains it ran with.
    fn report(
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
                dist(&p, nominal.get(h))
            })
            .collect();
        NominalError {
            perturbed: MeanStd::of(&errs(None)),
            perturbed_by_hand: Hands::from_fn(|h| MeanStd::of(&errs(Some(h)))),
            pre_ramp: MeanStd::of(&pre),
            baseline_env: Hands::from_fn(|h| dist(baseline_ee.get(h), nominal.get(h))),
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
    let diff = |a: &[f64; 3], b: &[f64; 3]| -> [f64; 3] { std::array::from_fn(|c| a[c] - b[c]) };
    let displacement_root_m = diff(&m.ee_pos_root, &m.baseline_pos_root);
    let displacement_heading_m = diff(&m.ee_pos_heading, &m.baseline_pos_heading);
    let d = trial.dir_root();
    let along = |v: &[f64; 3]| -> f64 { (0..3).map(|c| d[c] * v[c]).sum() };
    let along_root = along(&displacement_root_m);
    TrialResult {
        trial: *trial,
        env,
        force_root_n: trial.force_root(),
        displacement_root_m,
        displacement_along_force_m: along_root,
        reversed: along_root < 0.0,
        displacement_heading_m,
        displacement_along_force_heading_m: along(&displacement_heading_m),
        apparent_stiffness_n_per_m: trial.magnitude_n / along_root.abs(),
        nominal_error_m: dist(&m.ee_pos_root, &m.nominal_pos_root),
        pelvis_tilt_deg: m.pelvis_tilt_deg,
        base_drift_m: m.base_drift_m,
        fell: m.fell,
    }
}

/// Statistics of the non-fallen trials among `trials`.
fn axis_stats(trials: &[&TrialResult]) -> AxisStats {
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

/// The analytic static Cartesian stiffness of a joint-PD arm at configuration `q`: per root-frame
/// axis `d`, `1 / (J K_p⁻¹ Jᵀ)_dd` (N/m), `J` the EE point's 3 × n positional Jacobian in the root
/// frame (central finite differences of f64 kinematics with the base at the identity).
pub fn pd_analytic_stiffness(model: &Model, q: &[f64], kp: &[f64], ee: &EePoint) -> [f64; 3] {
    let jac = ee_jacobian_root(model, q, ee);
    std::array::from_fn(|d| {
        let compliance: f64 = jac.iter().zip(kp).map(|(col, k)| col[d] * col[d] / k).sum();
        1.0 / compliance
    })
}

/// The EE point's positional Jacobian in the root frame, one `[x, y, z]` column per joint.
pub fn ee_jacobian_root(model: &Model, q: &[f64], ee: &EePoint) -> Vec<[f64; 3]> {
    const EPS: f64 = 1e-6;
    let mut ws = Workspace::<f64>::new(model);
    let mut pos = |q: &[f64]| {
        dynamics::kinematics(model, &mut ws, &identity_base(), q);
        let p = ws.x_world[ee.body].apply_point(v3(ee.offset));
        [p.x, p.y, p.z]
    };
    let mut qq = q.to_vec();
    (0..q.len())
        .map(|j| {
            qq[j] = q[j] + EPS;
            let plus = pos(&qq);
            qq[j] = q[j] - EPS;
            let minus = pos(&qq);
            qq[j] = q[j];
            std::array::from_fn(|c| (plus[c] - minus[c]) / (2.0 * EPS))
        })
        .collect()
}

fn identity_base() -> BaseState<f64> {
    BaseState {
        pos: V3::zero(),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    }
}

fn v3(a: [f64; 3]) -> V3<f64> {
    V3::new(a[0], a[1], a[2])
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>().sqrt()
}

/// Root (base) rotation of `env`, root → world, row-major, from the state's quaternion.
fn base_rot(state: &State, env: usize) -> [[f64; 3]; 3] {
    let q: [f64; 4] = std::array::from_fn(|c| f64::from(state.base_quat[state.at(c, env)]));
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    crate::commands::quat_to_mat(q.map(|v| v / n))
}

/// EE position of `env` in its root frame from the batched kinematics in `data`.
fn ee_pos_root(data: &Data, env: usize, ee: &EePoint) -> [f64; 3] {
    let s = data.stride;
    let pos = |b: usize, c: usize| f64::from(data.body_pos_world[(b * 3 + c) * s + env]);
    let rot = |b: usize, r: usize, c: usize| {
        f64::from(data.body_rot_world[(b * 9 + r * 3 + c) * s + env])
    };
    let b = ee.body;
    let ee_world: [f64; 3] = std::array::from_fn(|r| {
        pos(b, r) + (0..3).map(|c| rot(b, r, c) * ee.offset[c]).sum::<f64>()
    });
    let rel_world: [f64; 3] = std::array::from_fn(|r| ee_world[r] - pos(0, r));
    std::array::from_fn(|c| (0..3).map(|r| rot(0, r, c) * rel_world[r]).sum())
}

// ---------------------------------------------------------------------------------------------
// Outputs
// ---------------------------------------------------------------------------------------------

/// Paths written by [`StiffnessReport::write_outputs`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OutputFiles {
    /// `report.json`.
    pub json: PathBuf,
    /// `trials.csv`.
    pub trials_csv: PathBuf,
    /// `per_axis.csv`.
    pub per_axis_csv: PathBuf,
    /// `stiffness.png`.
    pub plot: PathBuf,
}

impl StiffnessReport {
    /// The report as pretty JSON (non-finite numbers become `null`).
    pub fn to_json(&self) -> Result<String, ProtocolError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// One CSV row per trial.
    pub fn trials_csv(&self) -> String {
        let mut out = String::from(
            "env,hand,axis,sign,magnitude_n,force_x_root_n,force_y_root_n,force_z_root_n,\
             disp_x_root_m,disp_y_root_m,disp_z_root_m,disp_along_force_m,reversed,\
             disp_along_force_heading_m,apparent_stiffness_n_per_m,nominal_error_m,\
             pelvis_tilt_deg,base_drift_m,fell\n",
        );
        for r in &self.trials {
            let [fx, fy, fz] = r.force_root_n;
            let [dx, dy, dz] = r.displacement_root_m;
            let _ = writeln!(
                out,
                "{},{},{},{},{},{fx},{fy},{fz},{dx},{dy},{dz},{},{},{},{},{},{},{},{}",
                r.env,
                r.trial.hand.name(),
                r.trial.axis.name(),
                r.trial.sign,
                r.trial.magnitude_n,
                r.displacement_along_force_m,
                r.reversed,
                r.displacement_along_force_heading_m,
                r.apparent_stiffness_n_per_m,
                r.nominal_error_m,
                r.pelvis_tilt_deg,
                r.base_drift_m,
                r.fell
            );
        }
        out
    }

    /// One CSV row per hand and axis.
    pub fn per_axis_csv(&self) -> String {
        let mut out = String::from(
            "hand,axis,n_trials,apparent_p5,apparent_p25,apparent_median,apparent_p75,\
             apparent_p95,max_displacement_m,analytic_pd\n",
        );
        for hand in Hand::ALL {
            for axis in Axis::ALL {
                let s = self.per_axis.get(hand).get(axis);
                let analytic = s.analytic_pd.map_or(String::new(), |a| a.to_string());
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{analytic}",
                    hand.name(),
                    axis.name(),
                    s.n_trials,
                    s.apparent_p5,
                    s.apparent_p25,
                    s.apparent_median,
                    s.apparent_p75,
                    s.apparent_p95,
                    s.max_displacement_m
                );
            }
        }
        out
    }

    /// Writes `report.json`, `trials.csv`, `per_axis.csv` and `stiffness.png` into `dir`.
    pub fn write_outputs(&self, dir: &Path) -> Result<OutputFiles, ProtocolError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ProtocolError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let files = OutputFiles {
            json: dir.join("report.json"),
            trials_csv: dir.join("trials.csv"),
            per_axis_csv: dir.join("per_axis.csv"),
            plot: dir.join("stiffness.png"),
        };
        std::fs::write(&files.json, self.to_json()?).map_err(io(&files.json))?;
        std::fs::write(&files.trials_csv, self.trials_csv()).map_err(io(&files.trials_csv))?;
        std::fs::write(&files.per_axis_csv, self.per_axis_csv())
            .map_err(io(&files.per_axis_csv))?;
        plot_stiffness(self, &files.plot)?;
        Ok(files)
    }
}

/// Plot colours of the x, y, z axes.
const AXIS_COLORS: [plotters::style::RGBColor; 3] = [
    plotters::style::RGBColor(214, 39, 40),
    plotters::style::RGBColor(44, 160, 44),
    plotters::style::RGBColor(31, 119, 180),
];

/// Grid spacing of the plot's value axis for a top value `y_max` (N/m).
pub fn plot_grid_step(y_max: f64) -> f64 {
    [100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0]
        .into_iter()
        .find(|s| y_max / s <= 20.0)
        .unwrap_or(10_000.0)
}

/// Top of the plot's value axis (N/m): 15 % above the largest finite P95 or analytic value,
/// rounded up to the grid.
pub fn plot_y_max(report: &StiffnessReport) -> f64 {
    let top = Hand::ALL
        .iter()
        .flat_map(|&h| Axis::ALL.map(|a| *report.per_axis.get(h).get(a)))
        .flat_map(|s| [s.apparent_p95, s.analytic_pd.unwrap_or(0.0)])
        .filter(|v| v.is_finite())
        .fold(700.0, f64::max)
        * 1.15;
    let step = plot_grid_step(top);
    (top / step).ceil() * step
}

/// Draws the per-axis distributions to a PNG (900 × 500). No text (no font is bundled, as in
/// `ceer-learn`): the left panel is the left hand, the right panel the right hand; in each, x, y, z
/// from left to right in red, green, blue. Thin bar = P5–P95, thick bar = P25–P75, dot = median,
/// black tick = analytic PD stiffness (when present). The value axis starts at 0 N/m and goes to
/// [`plot_y_max`]; light grey lines every [`plot_grid_step`] N/m, dark dotted lines at 200 and
/// 600 N/m (the paper's reference lines).
pub fn plot_stiffness(report: &StiffnessReport, path: &Path) -> Result<(), ProtocolError> {
    use plotters::prelude::*;
    let err = |e: &dyn std::fmt::Display| ProtocolError::Plot {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let y_max = plot_y_max(report);
    let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((1, 2));
    for (hand, area) in Hand::ALL.into_iter().zip(panels.iter()) {
        let mut chart = ChartBuilder::on(area)
            .margin(20)
            .build_cartesian_2d(0.0..3.0, 0.0..y_max)
            .map_err(|e| err(&e))?;
        draw_grid(&mut chart, y_max).map_err(|e| err(&e))?;
        for axis in Axis::ALL {
            let s = report.per_axis.get(hand).get(axis);
            draw_distribution(
                &mut chart,
                axis as usize as f64 + 0.5,
                s,
                y_max,
                AXIS_COLORS[axis as usize],
            )
            .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

type Chart<'a, 'b> = plotters::chart::ChartContext<
    'a,
    plotters::prelude::BitMapBackend<'b>,
    plotters::prelude::Cartesian2d<
        plotters::coord::types::RangedCoordf64,
        plotters::coord::types::RangedCoordf64,
    >,
>;
type DrawResult = Result<
    (),
    plotters::drawing::DrawingAreaErrorKind<
        <plotters::prelude::BitMapBackend<'static> as plotters::prelude::DrawingBackend>::ErrorType,
    >,
>;

fn draw_grid(chart: &mut Chart<'_, '_>, y_max: f64) -> DrawResult {
    use plotters::prelude::*;
    let step = plot_grid_step(y_max);
    let grey = RGBColor(225, 225, 225);
    let mut y = 0.0;
    while y <= y_max {
        chart.draw_series(LineSeries::new([(0.0, y), (3.0, y)], grey))?;
        y += step;
    }
    let dark = RGBColor(90, 90, 90);
    for reference in [200.0, 600.0] {
        let dots = (0..60).map(|i| {
            let x0 = f64::from(i) * 0.05;
            PathElement::new(
                [(x0, reference), (x0 + 0.025, reference)],
                dark.stroke_width(2),
            )
        });
        chart.draw_series(dots)?;
    }
    chart.draw_series(LineSeries::new([(0.0, 0.0), (0.0, y_max)], BLACK))?;
    chart.draw_series(LineSeries::new([(0.0, 0.0), (3.0, 0.0)], BLACK))?;
    Ok(())
}

fn draw_distribution(
    chart: &mut Chart<'_, '_>,
    x: f64,
    s: &AxisStats,
    y_max: f64,
    color: plotters::style::RGBColor,
) -> DrawResult {
    use plotters::prelude::*;
    let clip = |v: f64| {
        if v.is_finite() {
            v.clamp(0.0, y_max)
        } else {
            y_max
        }
    };
    if s.n_trials == 0 {
        return Ok(());
    }
    let (p5, p25, p50, p75, p95) = (
        clip(s.apparent_p5),
        clip(s.apparent_p25),
        clip(s.apparent_median),
        clip(s.apparent_p75),
        clip(s.apparent_p95),
    );
    chart.draw_series(std::iter::once(PathElement::new(
        [(x, p5), (x, p95)],
        color.stroke_width(2),
    )))?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x - 0.06, p25), (x + 0.06, p75)],
        color.filled(),
    )))?;
    chart.draw_series(std::iter::once(Circle::new((x, p50), 7, color.filled())))?;
    chart.draw_series(std::iter::once(Circle::new((x, p50), 7, BLACK)))?;
    if let Some(a) = s.analytic_pd {
        let a = clip(a);
        chart.draw_series(std::iter::once(PathElement::new(
            [(x - 0.2, a), (x + 0.2, a)],
            BLACK.stroke_width(3),
        )))?;
    }
    Ok(())
}
