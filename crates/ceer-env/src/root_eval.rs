//! The root-compliance evaluation (paper IV-D, Tables V–VI; spec §4.2–4.3), run through
//! [`HierEnv`] in root mode: the same HL observation builder, action map, frozen LL and physics
//! as training.
//!
//! **Cases** ([`root_cases`]): 7 bodies ([`crate::root::ROOT_BODY_FRAMES`]) × ±x/±y of the
//! **world** × the magnitudes (112 for {5, 10, 20, 30} N), one environment each, at the static
//! standing command with both hands at the EE centre; beside them the **walking cases**
//! ([`walking_cases`]): a 0.3 m/s forward command and a lateral (±y world) push on the torso at
//! each magnitude.
//!
//! **Timing** ([C]; [`RootTiming`], policy steps): 2 s warm-up, 2 s baseline (its last 1 s
//! averaged), 2 s recovery, 1 s linear ramp, 5 s hold (its last 1 s averaged); no force before
//! the ramp.
//!
//! **Metrics** per case ([`case_metrics`]), with p̄ and v̄ the window means of the pelvis planar
//! position and velocity (world):
//! - drift `‖p̄_hold − p̄_base‖` (m);
//! - `Δv = v̄_hold − v̄_base`, target `Δv* = F_xy / B` (0 for resist and LL-only), velocity error
//!   `‖Δv − Δv*‖` (m/s);
//! - apparent damping `‖F‖ / |Δv·d̂|` (N·s/m), `None` when `|Δv·d̂| ≤ 1e-5` m/s.
//!
//! The summary ([`RootSummary`], stable JSON fields) averages drift and velocity error over the
//! cases, takes the median apparent damping and counts the environments that fell.

use serde::{Deserialize, Serialize};

use crate::commands::Command;
use crate::env::EnvConfig;
use crate::geometry::mat_vec;
use crate::hier::{HierEnv, HierError, HierStep};
use crate::hier_eval::{EE_CENTER_LEFT_M, HandOrientation, HlAction, HlController, centre_command};
use crate::policy::PolicyError;
use crate::protocol::percentile;
use crate::randomize::RandomizeConfig;
use crate::root::{N_ROOT_BODIES, ROOT_BODY_FRAMES, RootForce, RootSpec};

/// `|Δv·d̂|` at or below this (m/s) gives no apparent damping.
pub const MIN_ALONG_VELOCITY_MPS: f64 = 1e-5;

/// What `ceer eval root --mode` evaluates.
#[derive(Clone, Debug, PartialEq)]
pub enum RootEvalMode {
    /// The backbone alone (zero root residual).
    LlOnly,
    /// A trained root policy.
    Policy(RootSpec),
}

impl RootEvalMode {
    /// `ll-only` or a root policy name.
    pub fn named(name: &str) -> Result<Self, crate::root::RootError> {
        match name {
            "ll-only" => Ok(Self::LlOnly),
            _ => RootSpec::named(name).map(Self::Policy),
        }
    }

    /// The mode's name.
    pub fn name(&self) -> String {
        match self {
            Self::LlOnly => "ll-only".into(),
            Self::Policy(s) => s.name.clone(),
        }
    }

    /// The damping the velocity error is measured against (`None`: target Δv* = 0).
    pub fn damping_ns_per_m(&self) -> Option<f64> {
        match self {
            Self::LlOnly => None,
            Self::Policy(s) => s.damping_ns_per_m(),
        }
    }
}

/// A horizontal world axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldAxis {
    /// World x.
    X,
    /// World y.
    Y,
}

/// One case: a force on one body along a signed horizontal world axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootCase {
    /// Index into [`ROOT_BODY_FRAMES`].
    pub body: usize,
    /// Its frame name.
    pub body_name: String,
    /// World axis.
    pub axis: WorldAxis,
    /// +1 or −1.
    pub sign: f64,
    /// Magnitude (N).
    pub magnitude_n: f64,
    /// The walking case (0.3 m/s forward command) rather than standing.
    pub walking: bool,
}

impl RootCase {
    /// Unit force direction (world).
    pub fn dir_world(&self) -> [f64; 3] {
        match self.axis {
            WorldAxis::X => [self.sign, 0.0, 0.0],
            WorldAxis::Y => [0.0, self.sign, 0.0],
        }
    }

    /// Full force (N, world).
    pub fn force_world(&self) -> [f64; 3] {
        self.dir_world().map(|d| d * self.magnitude_n)
    }
}

fn case(body: usize, axis: WorldAxis, sign: f64, magnitude_n: f64, walking: bool) -> RootCase {
    RootCase {
        body,
        body_name: ROOT_BODY_FRAMES[body].into(),
        axis,
        sign,
        magnitude_n,
        walking,
    }
}

/// The standing cases in batch order: body, then axis (x, y), then sign (+ first), then
/// magnitude: `7 × 2 × 2 × |magnitudes|`.
pub fn root_cases(magnitudes_n: &[f64]) -> Vec<RootCase> {
    let mut out = Vec::with_capacity(4 * N_ROOT_BODIES * magnitudes_n.len());
    for body in 0..N_ROOT_BODIES {
        for axis in [WorldAxis::X, WorldAxis::Y] {
            for sign in [1.0, -1.0] {
                for &m in magnitudes_n {
                    out.push(case(body, axis, sign, m, false));
                }
            }
        }
    }
    out
}

/// The walking cases: the torso pushed along ±y (world) at each magnitude.
pub fn walking_cases(magnitudes_n: &[f64]) -> Vec<RootCase> {
    let mut out = Vec::with_capacity(2 * magnitudes_n.len());
    for sign in [1.0, -1.0] {
        for &m in magnitudes_n {
            out.push(case(0, WorldAxis::Y, sign, m, true));
        }
    }
    out
}

/// Settings of the root evaluation (seconds, newtons, metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RootProtocol {
    /// Force magnitudes (N).
    pub magnitudes_n: Vec<f64>,
    /// Warm-up without force (s).
    pub warmup_s: f64,
    /// Baseline period (s).
    pub baseline_s: f64,
    /// Averaged end of the baseline (s).
    pub baseline_window_s: f64,
    /// Recovery without force before the ramp (s).
    pub recovery_s: f64,
    /// Linear ramp (s).
    pub ramp_s: f64,
    /// Hold at the full force (s).
    pub hold_s: f64,
    /// Averaged end of the hold (s).
    pub hold_window_s: f64,
    /// Left-hand EE centre of the command (m, heading frame).
    pub ee_center_m: [f64; 3],
    /// Forward command of the walking cases (m/s, heading frame).
    pub walking_speed_mps: f64,
    /// Run the walking cases.
    pub walking: bool,
}

impl Default for RootProtocol {
    fn default() -> Self {
        Self {
            magnitudes_n: vec![5.0, 10.0, 20.0, 30.0],
            warmup_s: 2.0,
            baseline_s: 2.0,
            baseline_window_s: 1.0,
            recovery_s: 2.0,
            ramp_s: 1.0,
            hold_s: 5.0,
            hold_window_s: 1.0,
            ee_center_m: EE_CENTER_LEFT_M,
            walking_speed_mps: 0.3,
            walking: true,
        }
    }
}

impl RootProtocol {
    /// Every case of a run: the standing ones, then the walking ones.
    pub fn all_cases(&self) -> Vec<RootCase> {
        let mut c = root_cases(&self.magnitudes_n);
        if self.walking {
            c.extend(walking_cases(&self.magnitudes_n));
        }
        c
    }

    /// Environments of a run (one per case).
    pub fn num_envs(&self) -> usize {
        self.all_cases().len()
    }
}

/// The protocol's timeline in policy steps (0-based, from the start of the run).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RootTiming {
    /// Warm-up steps.
    pub warmup: usize,
    /// Baseline steps.
    pub baseline: usize,
    /// Averaged baseline steps (its end).
    pub baseline_window: usize,
    /// Recovery steps.
    pub recovery: usize,
    /// Ramp steps.
    pub ramp: usize,
    /// Hold steps.
    pub hold: usize,
    /// Averaged hold steps (its end).
    pub hold_window: usize,
}

impl RootTiming {
    /// The timeline of `p` at policy step `dt_s`: every duration a whole number of steps (to
    /// 1e-6), the ramp and both windows at least one step, each window inside its period.
    pub fn new(p: &RootProtocol, dt_s: f64) -> Result<Self, HierError> {
        let steps = |name: &str, t: f64| {
            let n = t / dt_s;
            if !(n.is_finite() && n >= 0.0 && (n - n.round()).abs() < 1e-6) {
                return Err(HierError::Invalid(format!(
                    "root protocol: {name} = {t} s is not a whole number of {dt_s} s steps"
                )));
            }
            Ok(n.round() as usize)
        };
        let t = Self {
            warmup: steps("warmup_s", p.warmup_s)?,
            baseline: steps("baseline_s", p.baseline_s)?,
            baseline_window: steps("baseline_window_s", p.baseline_window_s)?,
            recovery: steps("recovery_s", p.recovery_s)?,
            ramp: steps("ramp_s", p.ramp_s)?,
            hold: steps("hold_s", p.hold_s)?,
            hold_window: steps("hold_window_s", p.hold_window_s)?,
        };
        let ok = t.ramp >= 1
            && t.baseline_window >= 1
            && t.hold_window >= 1
            && t.baseline_window <= t.baseline
            && t.hold_window <= t.hold;
        if !ok {
            return Err(HierError::Invalid(format!(
                "root protocol: need ramp ≥ 1 step and 1 ≤ window ≤ period (got {t:?})"
            )));
        }
        Ok(t)
    }

    /// First step of the ramp.
    pub fn ramp_start(&self) -> usize {
        self.warmup + self.baseline + self.recovery
    }

    /// Steps of a run.
    pub fn total(&self) -> usize {
        self.ramp_start() + self.ramp + self.hold
    }

    /// Fraction of the full force during step `k`: 0 before the ramp, `(k − start + 1) / ramp` on
    /// it (full on its last step), 1 in the hold, 0 after the run.
    pub fn force_scale(&self, k: usize) -> f64 {
        let s = self.ramp_start();
        if k < s || k >= self.total() {
            0.0
        } else if k < s + self.ramp {
            (k + 1 - s) as f64 / self.ramp as f64
        } else {
            1.0
        }
    }

    /// Whether the state after step `k` is in the baseline window.
    pub fn in_baseline_window(&self, k: usize) -> bool {
        let end = self.warmup + self.baseline;
        k < end && k + self.baseline_window >= end
    }

    /// Whether the state after step `k` is in the hold window.
    pub fn in_hold_window(&self, k: usize) -> bool {
        k < self.total() && k + self.hold_window >= self.total()
    }
}

/// Window means of the pelvis planar state (world).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowMeans {
    /// Mean position (m).
    pub pos_xy_m: [f64; 2],
    /// Mean velocity (m/s).
    pub vel_xy_mps: [f64; 2],
}

impl WindowMeans {
    /// The means of position and velocity samples (zero without samples).
    pub fn of(pos_xy_m: &[[f64; 2]], vel_xy_mps: &[[f64; 2]]) -> Self {
        let mean = |s: &[[f64; 2]]| {
            let n = s.len().max(1) as f64;
            std::array::from_fn(|k| s.iter().map(|p| p[k]).sum::<f64>() / n)
        };
        Self {
            pos_xy_m: mean(pos_xy_m),
            vel_xy_mps: mean(vel_xy_mps),
        }
    }
}

/// One case's metrics.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseMetrics {
    /// `‖p̄_hold − p̄_base‖` (m).
    pub root_drift_m: f64,
    /// `Δv = v̄_hold − v̄_base` (m/s, world).
    pub delta_v_mps: [f64; 2],
    /// `Δv* = F_xy / B` (0 without a damping).
    pub delta_v_target_mps: [f64; 2],
    /// `‖Δv − Δv*‖` (m/s).
    pub velocity_error_mps: f64,
    /// `Δv·d̂` (m/s).
    pub velocity_along_force_mps: f64,
    /// `‖F‖ / |Δv·d̂|` (N·s/m), `None` at or below [`MIN_ALONG_VELOCITY_MPS`].
    pub apparent_b_ns_per_m: Option<f64>,
}

/// `‖F‖ / |Δv·d̂|` with `d̂ = F/‖F‖` (horizontal components), `None` when `|Δv·d̂| ≤ 1e-5` or no
/// force.
pub fn apparent_damping(force_world: [f64; 3], delta_v_mps: [f64; 2]) -> Option<f64> {
    let f = force_world[0].hypot(force_world[1]);
    if f <= 0.0 {
        return None;
    }
    let along = (delta_v_mps[0] * force_world[0] + delta_v_mps[1] * force_world[1]) / f;
    (along.abs() > MIN_ALONG_VELOCITY_MPS).then(|| f / along.abs())
}

/// The metrics of one case from its window means, the applied force (N, world) and the damping
/// it is measured against (`None`: Δv* = 0).
pub fn case_metrics(
    base: WindowMeans,
    hold: WindowMeans,
    force_world: [f64; 3],
    damping_ns_per_m: Option<f64>,
) -> CaseMetrics {
    let dp: [f64; 2] = std::array::from_fn(|k| hold.pos_xy_m[k] - base.pos_xy_m[k]);
    let dv: [f64; 2] = std::array::from_fn(|k| hold.vel_xy_mps[k] - base.vel_xy_mps[k]);
    let target: [f64; 2] = match damping_ns_per_m {
        Some(b) => [force_world[0] / b, force_world[1] / b],
        None => [0.0; 2],
    };
    let f = force_world[0].hypot(force_world[1]);
    let along = if f > 0.0 {
        (dv[0] * force_world[0] + dv[1] * force_world[1]) / f
    } else {
        0.0
    };
    CaseMetrics {
        root_drift_m: dp[0].hypot(dp[1]),
        delta_v_mps: dv,
        delta_v_target_mps: target,
        velocity_error_mps: (dv[0] - target[0]).hypot(dv[1] - target[1]),
        velocity_along_force_mps: along,
        apparent_b_ns_per_m: apparent_damping(force_world, dv),
    }
}

/// One case's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootCaseResult {
    /// The case.
    pub case: RootCase,
    /// Its environment.
    pub env: usize,
    /// Baseline window means.
    pub baseline: WindowMeans,
    /// Hold window means.
    pub hold: WindowMeans,
    /// Metrics.
    pub metrics: CaseMetrics,
    /// The env fell.
    pub fell: bool,
}

/// The summary of a mode (field names are the stable JSON keys).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootSummary {
    /// The mode (`ll-only`, `resist`, `b60`, …).
    pub mode: String,
    /// Cases.
    pub cases: usize,
    /// Mean drift (m).
    pub root_drift_m: f64,
    /// Mean velocity error (m/s).
    pub velocity_error_mps: f64,
    /// Median apparent damping over the cases that have one (N·s/m).
    pub apparent_b_median: Option<f64>,
    /// Cases whose environment fell.
    pub falls: usize,
}

/// The summary of `results` under `mode`.
pub fn summarise(mode: &str, results: &[RootCaseResult]) -> RootSummary {
    let n = results.len().max(1) as f64;
    let mut b: Vec<f64> = results
        .iter()
        .filter_map(|r| r.metrics.apparent_b_ns_per_m)
        .collect();
    b.sort_by(f64::total_cmp);
    RootSummary {
        mode: mode.into(),
        cases: results.len(),
        root_drift_m: results.iter().map(|r| r.metrics.root_drift_m).sum::<f64>() / n,
        velocity_error_mps: results
            .iter()
            .map(|r| r.metrics.velocity_error_mps)
            .sum::<f64>()
            / n,
        apparent_b_median: (!b.is_empty()).then(|| percentile(&b, 50.0)),
        falls: results.iter().filter(|r| r.fell).count(),
    }
}

/// The full report of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootReport {
    /// The standing cases' summary (Table V).
    pub summary: RootSummary,
    /// The walking cases' summary (`None` when not run).
    pub walking: Option<RootSummary>,
    /// The damping compared against (N·s/m).
    pub damping_ns_per_m: Option<f64>,
    /// Controller name.
    pub controller: String,
    /// Timing (policy steps).
    pub timing: RootTiming,
    /// Per standing case.
    pub case_results: Vec<RootCaseResult>,
    /// Per walking case.
    pub walking_results: Vec<RootCaseResult>,
}

/// The zero root action: the backbone alone at the nominal command (`ll-only`).
pub struct ZeroRootHl {
    /// The HL action width of the hierarchy.
    pub action_dim: usize,
}

impl HlController for ZeroRootHl {
    fn name(&self) -> String {
        "backbone (zero root residual)".into()
    }
    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        Ok(HlAction {
            actions: vec![0.0; step.rewards.len() * self.action_dim],
            offsets_m: None,
            force_estimate: None,
        })
    }
}

/// The `G1Env` settings of a run from the backbone's training env: one env per case, no
/// randomisation, no observation noise, no training pushes.
pub fn root_env_config(train: &EnvConfig, proto: &RootProtocol) -> EnvConfig {
    let mut env = train.clone();
    env.num_envs = proto.num_envs();
    env.randomize = RandomizeConfig::none();
    env.obs.noise.clear();
    env.perturb = false;
    env
}

/// Pelvis planar position (m) and velocity (m/s), world frame, of env `e`.
pub fn pelvis_xy_world(env: &HierEnv, e: usize) -> ([f64; 2], [f64; 2]) {
    let v = env.g1.view(e);
    let p = v.base_pos_world();
    let vel = mat_vec(&v.base_rot(), v.base_lin_vel_body());
    ([p[0], p[1]], [vel[0], vel[1]])
}

/// Runs the protocol on `env` (a root-mode [`HierEnv`] built from [`root_env_config`]) driven by
/// `ctrl`; `mode` names the report and sets the damping target. Turns `env`'s automatic resets
/// off, freezes its commands and overrides its forces.
pub fn run_root_protocol(
    env: &mut HierEnv,
    ctrl: &mut dyn HlController,
    proto: &RootProtocol,
    mode: &RootEvalMode,
) -> Result<RootReport, HierError> {
    let cases = proto.all_cases();
    let n = cases.len();
    if env.num_envs() != n {
        return Err(HierError::Invalid(format!(
            "the hierarchy has {} environments, the root protocol needs {n}",
            env.num_envs()
        )));
    }
    if env.root().is_none() {
        return Err(HierError::Invalid(
            "the root protocol needs a hierarchy in root mode (hier.expert = a root policy)".into(),
        ));
    }
    let timing = RootTiming::new(proto, env.policy_dt())?;
    env.set_auto_reset(false);
    let nominal = env.g1.commands.nominal.command();
    let standing = centre_command(&nominal, proto.ee_center_m, HandOrientation::Identity);
    let walking = Command {
        lin_vel: [proto.walking_speed_mps, 0.0],
        ..standing
    };
    let commands = cases
        .iter()
        .map(|c| if c.walking { walking } else { standing })
        .collect();
    env.g1.freeze_commands(Some(commands))?;
    env.reset();
    let mut fell = vec![false; n];
    let mut samples = vec![[Vec::new(), Vec::new(), Vec::new(), Vec::new()]; n];
    for k in 0..timing.total() {
        let scale = timing.force_scale(k);
        let forces = cases
            .iter()
            .map(|c| {
                (scale > 0.0).then(|| RootForce {
                    body: c.body,
                    force_world: c.force_world().map(|f| f * scale),
                })
            })
            .collect();
        if let Some(r) = env.root_mut() {
            r.set_force_override(Some(forces))?;
        }
        let action = ctrl.act(env.last())?;
        let out = env.step(&action.actions)?;
        for (f, t) in fell.iter_mut().zip(&out.terminated) {
            *f |= *t;
        }
        let (base, hold) = (timing.in_baseline_window(k), timing.in_hold_window(k));
        if base || hold {
            for (e, s) in samples.iter_mut().enumerate() {
                let (p, v) = pelvis_xy_world(env, e);
                let i = if base { 0 } else { 2 };
                s[i].push(p);
                s[i + 1].push(v);
            }
        }
    }
    if let Some(r) = env.root_mut() {
        r.set_force_override(None)?;
    }
    let b = mode.damping_ns_per_m();
    let results: Vec<RootCaseResult> = cases
        .into_iter()
        .enumerate()
        .map(|(e, case)| {
            let s = &samples[e];
            let baseline = WindowMeans::of(&s[0], &s[1]);
            let hold = WindowMeans::of(&s[2], &s[3]);
            let metrics = case_metrics(baseline, hold, case.force_world(), b);
            RootCaseResult {
                case,
                env: e,
                baseline,
                hold,
                metrics,
                fell: fell[e],
            }
        })
        .collect();
    let (walk, stand): (Vec<_>, Vec<_>) = results.into_iter().partition(|r| r.case.walking);
    let name = mode.name();
    Ok(RootReport {
        summary: summarise(&name, &stand),
        walking: (!walk.is_empty()).then(|| summarise(&format!("{name} (walking)"), &walk)),
        damping_ns_per_m: b,
        controller: ctrl.name(),
        timing,
        case_results: stand,
        walking_results: walk,
    })
}
