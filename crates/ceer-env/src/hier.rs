//! `HierEnv`: the Stage-2 hierarchy (paper III-D, Fig. 2; spec §0, §1.3–1.6). A [`G1Env`] built
//! from the backbone's Stage-1 config runs the **frozen low-level (LL) policy** inside; a
//! high-level (HL) EE expert acts on top of it with a bounded offset on the hand-position command.
//!
//! # One HL step
//! 1. The HL action `a ∈ R⁶ = [L xyz, R xyz]` (clamped to ±10, non-finite → 0) is decoded per
//!    hand into `Δx_h = tanh(a_h) ⊙ s` ([`decode_offset`], `s` = the expert's residual limit).
//! 2. `Δx` becomes a [`CommandResidual`] on the hand positions
//!    ([`G1Env::set_command_residuals`]); orientation, root velocity and height pass through.
//! 3. The LL acts on the env's own observation (which now shows `nominal + Δx`): its
//!    deterministic mean action ([`EnvPolicy`]).
//! 4. The EE force of the step ([`EeForceSchedule`], heading frame; or the evaluation's forces,
//!    [`HierEnv::set_force_override`]) is rotated into the world and set on the hand's EE point.
//! 5. [`G1Env::try_step`] with automatic resets off; rewards are computed on the terminal state,
//!    then ended environments are reset ([`G1Env::reset_ended`]), as `G1Env` itself would.
//!
//! # Rewards (spec §1.5, per step)
//! `r = dt · (w_track · exp(−e/σ) + w_force · P_force + P_smooth) + termination·[fell]`, with
//! `e = ½ Σ_h ‖x_h − x*_h‖`, `x*_h = x_nom,h + clamp(F_h/K, ±max_offset)` (the hand that is not
//! pushed has `F = 0`, so it tracks its nominal target), `P_force` = [`force_limit_penalty`] and
//! `P_smooth` = [`residual_smoothness`] on the raw (clamped) actions. Like `G1Env`, the dense
//! terms are multiplied by the policy dt (`hier.scale_by_dt`, default on) and the termination
//! penalty (−10) is not; a non-finite reward becomes the termination penalty.
//!
//! # Observations
//! - `obs` (deployable HL observation, [`HlObsConfig`], oldest first per term): nominal command
//!   (22 for 3-kp), base angular velocity (3), projected gravity (3), joint positions − default
//!   (29 × 5), LL previous actions (29 × 3), previous sent hand positions (6 × 3), previous HL
//!   actions (6 × 3) = 296. A fresh episode fills every history with its first frame.
//! - `privileged`: the `G1Env` critic observation, configured by [`hier_env_config`] to
//!   [`HierConfig::privileged`] (base linear velocity, foot contacts, friction, payload, hand
//!   positions, joint velocities by default).
//! - `force`: the true EE forces of the last step `[F_L, F_R] / 30 N`, heading frame.
//!
//! # Root policies
//! When `hier.expert` names a root policy ([`crate::root::ROOT_POLICY_NAMES`]), a
//! [`RootTask`] replaces the EE parts: the action is 2-D (3-D with yaw) and decoded into a root
//! velocity (and yaw-rate) residual, the forces push one of the 7 root bodies, the rewards are
//! the root terms plus the wrapped `G1Env`'s locomotion reward ([`ROOT_REWARD_NAMES`]), the
//! force input is the 10-D force-head target and `prev_hl_actions` is 2-D (3-D) per frame. The
//! hands keep their nominal command. See [`crate::root`].

use ceer_sim::rng::SplitMix64;
use serde::{Deserialize, Serialize};

use crate::commands::{Command, Range3};
use crate::compliance::{
    ComplianceError, ExpertSpec, compliance_target, decode_offset, ee_tracking_error,
    force_limit_penalty, residual_smoothness, tracking_reward,
};
use crate::ee_force::{
    EeForceConfig, EeForceError, EeForceSchedule, MarginMode, MarginSampling, mirrored_hand_boxes,
};
use crate::env::{EnvConfig, EnvError, Episode, EpisodeEnd, G1Env};
use crate::geometry::mat_vec;
use crate::mixture::encode_for_expert;
use crate::perturbation::LinkTarget;
use crate::policy::{EnvPolicy, PolicyError};
use crate::residual::CommandResidual;
use crate::root::{
    ROOT_FORCE_OBS_DIM, ROOT_REWARD_NAMES, RootConfig, RootError, RootSpec, RootTask,
};
use crate::terms::ObsTerm;

/// HL action width: a position offset per hand.
pub const HL_ACTION_DIM: usize = 6;
/// Width of the force input `[F_L, F_R] / FORCE_OBS_SCALE_N`.
pub const FORCE_OBS_DIM: usize = 6;
/// Scale of the force input (N).
pub const FORCE_OBS_SCALE_N: f64 = 30.0;
/// Raw HL actions are clamped to ± this before decoding.
pub const HL_ACTION_CLAMP: f32 = 10.0;
/// Names of the per-episode reward sums of [`Episode::reward_terms`], in order.
pub const HIER_REWARD_NAMES: [&str; 4] = [
    "ee_tracking",
    "force_limit",
    "residual_smoothness",
    "termination",
];

/// Errors of the hierarchy.
#[derive(Debug, thiserror::Error)]
pub enum HierError {
    /// The wrapped environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The frozen low-level policy failed.
    #[error("the frozen low-level policy: {0}")]
    Policy(#[from] PolicyError),
    /// A bad expert name.
    #[error(transparent)]
    Expert(#[from] ComplianceError),
    /// Bad force-schedule settings.
    #[error(transparent)]
    Forces(#[from] EeForceError),
    /// Bad root-policy settings.
    #[error(transparent)]
    Root(#[from] RootError),
    /// Anything else out of range (shapes, settings).
    #[error("{0}")]
    Invalid(String),
}

/// Histories and noise of the deployable HL observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HlObsConfig {
    /// Frames of joint positions.
    pub joint_pos_history: usize,
    /// Frames of LL previous actions, previous sent hand positions and previous HL actions.
    pub prev_history: usize,
    /// Uniform noise half-width of the base angular velocity (rad/s).
    pub ang_vel_noise: f64,
    /// Uniform noise half-width of the projected gravity.
    pub gravity_noise: f64,
    /// Uniform noise half-width of the joint positions (rad).
    pub joint_pos_noise: f64,
}

impl Default for HlObsConfig {
    fn default() -> Self {
        Self {
            joint_pos_history: 5,
            prev_history: 3,
            ang_vel_noise: 0.05,
            gravity_noise: 0.01,
            joint_pos_noise: 0.005,
        }
    }
}

impl HlObsConfig {
    /// The same without noise (evaluation).
    pub fn noise_free(&self) -> Self {
        Self {
            ang_vel_noise: 0.0,
            gravity_noise: 0.0,
            joint_pos_noise: 0.0,
            ..self.clone()
        }
    }
}

/// Settings of the hierarchy (spec §1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HierConfig {
    /// EE expert ([`crate::compliance::EE_EXPERT_NAMES`]) or root policy
    /// ([`crate::root::ROOT_POLICY_NAMES`]) name.
    pub expert: String,
    /// Weight of the EE tracking reward.
    pub tracking_weight: f64,
    /// Width σ of the tracking kernel `exp(−e/σ)` (m).
    pub tracking_sigma_m: f64,
    /// Weight of the force-limit penalty.
    pub force_penalty_weight: f64,
    /// Residual smoothness weights on `‖a‖², ‖Δa‖², ‖Δ²a‖²`.
    pub smoothness_weights: [f64; 3],
    /// Reward on a fall (not scaled by dt).
    pub termination: f64,
    /// Multiply the dense terms by the policy dt (as `G1Env` does).
    pub scale_by_dt: bool,
    /// The EE force schedule.
    pub forces: EeForceConfig,
    /// The deployable observation.
    pub obs: HlObsConfig,
    /// Terms of the privileged observation (the `G1Env` critic observation).
    pub privileged: Vec<ObsTerm>,
    /// Root-policy settings (used when `expert` is a root policy).
    pub root: RootConfig,
}

impl Default for HierConfig {
    fn default() -> Self {
        use ObsTerm::*;
        Self {
            expert: "z100".into(),
            tracking_weight: 5.0,
            tracking_sigma_m: 0.10,
            force_penalty_weight: 2.0,
            smoothness_weights: [0.02, 0.20, 0.10],
            termination: -10.0,
            scale_by_dt: true,
            forces: EeForceConfig::default(),
            obs: HlObsConfig::default(),
            privileged: vec![
                BaseLinVel,
                FootContacts,
                Friction,
                Payload,
                HandPos,
                JointVel,
            ],
            root: RootConfig::default(),
        }
    }
}

impl HierConfig {
    /// Checks the expert name and every range.
    pub fn validate(&self) -> Result<(), HierError> {
        if self.root_spec().is_none() {
            ExpertSpec::named(&self.expert)?;
        }
        self.forces.validate()?;
        self.root.validate()?;
        let ok = self.tracking_sigma_m > 0.0
            && self.tracking_sigma_m.is_finite()
            && self.obs.joint_pos_history >= 1
            && self.obs.prev_history >= 1;
        if !ok {
            return Err(HierError::Invalid(format!(
                "hier: need tracking_sigma_m > 0 (got {}) and histories ≥ 1 (got {} and {})",
                self.tracking_sigma_m, self.obs.joint_pos_history, self.obs.prev_history
            )));
        }
        Ok(())
    }

    /// Width of the raw HL action of `expert`: 6, or 2 (3 with yaw) for a root policy.
    pub fn action_dim(&self) -> usize {
        self.root_spec().map_or(HL_ACTION_DIM, |r| r.action_dim())
    }

    /// Width of the force input of `expert`: 6, or 10 for a root policy.
    pub fn force_dim(&self) -> usize {
        if self.root_spec().is_some() {
            ROOT_FORCE_OBS_DIM
        } else {
            FORCE_OBS_DIM
        }
    }

    /// The root policy `expert` names, if it names one.
    pub fn root_spec(&self) -> Option<RootSpec> {
        RootSpec::named(&self.expert).ok()
    }

    /// Whether margin-aware force sampling is on for `expert`.
    pub fn margin_on(&self, expert: &ExpertSpec) -> bool {
        match self.forces.margin {
            MarginMode::On => true,
            MarginMode::Off => false,
            MarginMode::Auto => expert.stiffness_n_per_m.iter().any(|&k| k <= 100.0),
        }
    }
}

/// The `G1Env` settings of a hierarchy from the backbone's training env (`train`, with the
/// student's history): the training pushes off (the hierarchy applies its own EE forces), the
/// critic observation = the privileged terms. Everything the LL observes stays as trained.
/// For a root policy the `G1Env` reward becomes the locomotion terms
/// ([`crate::root::LocomotionWeights`]) and resist draws standing commands only (spec §2).
pub fn hier_env_config(train: &EnvConfig, hier: &HierConfig) -> EnvConfig {
    let mut env = train.clone();
    env.perturb = false;
    // The backbone's training-only tracking termination: a compliant expert moves the hands
    // away under a push by design.
    env.terminations.hand_error_m = 0.0;
    env.terminations.root_error_m = 0.0;
    env.obs.critic = hier.privileged.clone();
    if let Some(spec) = hier.root_spec() {
        env.rewards = hier.root.rewards.locomotion.reward_config(&train.rewards);
        if spec.damping_ns_per_m().is_none() {
            env.commands.walk_probability = 0.0;
        }
    }
    env
}

/// Outputs of one HL step, row-major `[num_envs, dim]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HierStep {
    /// Deployable HL observations.
    pub obs: Vec<f32>,
    /// Privileged observations.
    pub privileged: Vec<f32>,
    /// True EE forces of the last step / 30 N, heading frame (`[F_L, F_R]`); for a root policy
    /// the 10-D force-head target ([`crate::root::force_head_target`]).
    pub force: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Falls / non-finite states.
    pub terminated: Vec<bool>,
    /// Time-outs.
    pub truncated: Vec<bool>,
    /// Episodes that ended in this step (terms ordered as [`HierEnv::reward_names`]).
    pub episodes: Vec<Episode>,
}

/// Counters over the run (not reset by episodes).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HierStats {
    /// Hand targets sent (2 per env step).
    pub hand_targets: u64,
    /// Of those, outside the Stage-1 hand box (backbone out of distribution; not clipped).
    pub hand_targets_outside_box: u64,
}

/// Per-env HL bookkeeping.
#[derive(Clone, Debug)]
struct HlSlot {
    ret: f64,
    steps: usize,
    term_sums: Vec<f64>,
    /// Raw (clamped) HL actions a_{t−1}, a_{t−2}.
    prev: [[f32; HL_ACTION_DIM]; 2],
    /// Decoded offsets of the last step (m, heading frame).
    offset_m: [[f64; 3]; 2],
    /// Forces of the last step (N, heading frame).
    force_heading_n: [[f64; 3]; 2],
    /// Hand positions sent to the LL in the last step (heading frame).
    sent_hand_pos: [[f64; 3]; 2],
}

impl HlSlot {
    fn fresh(nominal: &Command, n_terms: usize) -> Self {
        Self {
            ret: 0.0,
            steps: 0,
            term_sums: vec![0.0; n_terms],
            prev: [[0.0; HL_ACTION_DIM]; 2],
            offset_m: [[0.0; 3]; 2],
            force_heading_n: [[0.0; 3]; 2],
            sent_hand_pos: nominal.hand_pos,
        }
    }
}

/// Flat per-term histories of the HL observation, `[env][frame][value]`, oldest first.
#[derive(Clone, Debug)]
struct HlHistory {
    joint_pos: Vec<f32>,
    ll_prev: Vec<f32>,
    ee_cmd: Vec<f32>,
    hl_prev: Vec<f32>,
}

/// Shifts an env's history one frame back and writes `frame` as the newest; with `fill`, every
/// frame becomes `frame` (a fresh episode).
fn push_frame(hist: &mut [f32], frame: &[f32], fill: bool) {
    let d = frame.len();
    if fill {
        hist.chunks_mut(d).for_each(|c| c.copy_from_slice(frame));
    } else {
        hist.copy_within(d.., 0);
        let n = hist.len();
        hist[n - d..].copy_from_slice(frame);
    }
}

/// The Stage-2 hierarchy over a batch of G1 environments.
pub struct HierEnv {
    /// The wrapped environments (the LL's observation builder and action map).
    pub g1: G1Env,
    /// Settings.
    pub cfg: HierConfig,
    /// The EE expert being trained or evaluated (for a root policy, whose hands keep their
    /// nominal command, iso600's spec; unused).
    pub expert: ExpertSpec,
    /// The root policy's state, when `cfg.expert` is one.
    root: Option<RootTask>,
    ll: Box<dyn EnvPolicy + Send>,
    forces: EeForceSchedule,
    force_override: Option<Vec<[[f64; 3]; 2]>>,
    hand_links: [LinkTarget; 2],
    hand_box: [Range3; 2],
    slots: Vec<HlSlot>,
    hist: HlHistory,
    auto_reset: bool,
    cmd_dim: usize,
    stats: HierStats,
    out: HierStep,
}

impl HierEnv {
    /// The hierarchy over `g1` (built from [`hier_env_config`]) with the frozen `ll` reading its
    /// actor observation. Turns `g1`'s automatic resets and training pushes off.
    pub fn new(
        cfg: HierConfig,
        mut g1: G1Env,
        ll: Box<dyn EnvPolicy + Send>,
    ) -> Result<Self, HierError> {
        cfg.validate()?;
        let root_spec = cfg.root_spec();
        let expert = match &root_spec {
            Some(_) => ExpertSpec::named("iso600")?,
            None => ExpertSpec::named(&cfg.expert)?,
        };
        g1.set_auto_reset(false);
        g1.cfg.perturb = false;
        let root = match root_spec {
            Some(spec) => {
                g1.cfg.rewards = cfg.root.rewards.locomotion.reward_config(&g1.cfg.rewards);
                Some(RootTask::new(spec, cfg.root.clone(), &g1)?)
            }
            None => None,
        };
        let hl_dim = root.as_ref().map_or(HL_ACTION_DIM, |r| r.spec.action_dim());
        let n_terms = if root.is_some() {
            ROOT_REWARD_NAMES.len()
        } else {
            HIER_REWARD_NAMES.len()
        };
        let n = g1.num_envs();
        let hand_box = mirrored_hand_boxes(g1.cfg.commands.left_hand_box);
        let margin = cfg.margin_on(&expert).then_some(MarginSampling {
            stiffness_n_per_m: expert.stiffness_n_per_m,
            hand_box,
        });
        let forces =
            EeForceSchedule::new_at(&cfg.forces, margin, n, g1.cfg.seed, g1.cfg.first_env)?;
        let hand_links = [0, 1].map(|h| {
            LinkTarget::resolve(&g1.model, ceer_sim::g1::HAND_FRAMES[h])
                .map_err(|e| HierError::Invalid(e.to_string()))
        });
        let [l, r] = hand_links;
        let hand_links = [l?, r?];
        let nj = g1.action_dim();
        let o = &cfg.obs;
        let hist = HlHistory {
            joint_pos: vec![0.0; n * o.joint_pos_history * nj],
            ll_prev: vec![0.0; n * o.prev_history * nj],
            ee_cmd: vec![0.0; n * o.prev_history * 6],
            hl_prev: vec![0.0; n * o.prev_history * hl_dim],
        };
        let slots = (0..n)
            .map(|e| HlSlot::fresh(g1.nominal_command(e), n_terms))
            .collect();
        let cmd_dim = Command::obs_len(g1.cfg.commands.interface);
        let mut s = Self {
            cfg,
            expert,
            root,
            ll,
            forces,
            force_override: None,
            hand_links,
            hand_box,
            slots,
            hist,
            auto_reset: true,
            cmd_dim,
            stats: HierStats::default(),
            out: HierStep::default(),
            g1,
        };
        s.out = HierStep {
            obs: vec![0.0; n * s.obs_dim()],
            privileged: vec![0.0; n * s.privileged_dim()],
            force: vec![0.0; n * s.force_dim()],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            episodes: Vec::new(),
        };
        Ok(s)
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.g1.num_envs()
    }

    /// Width of the deployable HL observation.
    pub fn obs_dim(&self) -> usize {
        let nj = self.g1.action_dim();
        let o = &self.cfg.obs;
        self.cmd_dim + 6 + o.joint_pos_history * nj + o.prev_history * (nj + 6 + self.action_dim())
    }

    /// Width of the raw HL action: 6 for an EE expert, 2 (3 with yaw) for a root policy.
    pub fn action_dim(&self) -> usize {
        self.root
            .as_ref()
            .map_or(HL_ACTION_DIM, |r| r.spec.action_dim())
    }

    /// Width of the force input: 6 (`[F_L, F_R]/30 N`) or 10 (root force-head target).
    pub fn force_dim(&self) -> usize {
        if self.root.is_some() {
            ROOT_FORCE_OBS_DIM
        } else {
            FORCE_OBS_DIM
        }
    }

    /// Names of the per-episode reward sums ([`HIER_REWARD_NAMES`] or [`ROOT_REWARD_NAMES`]).
    pub fn reward_names(&self) -> &'static [&'static str] {
        if self.root.is_some() {
            &ROOT_REWARD_NAMES
        } else {
            &HIER_REWARD_NAMES
        }
    }

    /// The root policy's state (`None` for an EE expert).
    pub fn root(&self) -> Option<&RootTask> {
        self.root.as_ref()
    }

    /// The root policy's state, mutable (force overrides for evaluation).
    pub fn root_mut(&mut self) -> Option<&mut RootTask> {
        self.root.as_mut()
    }

    /// Width of the privileged observation.
    pub fn privileged_dim(&self) -> usize {
        self.g1.critic_obs_dim()
    }

    /// Policy step (s).
    pub fn policy_dt(&self) -> f64 {
        self.g1.policy_dt()
    }

    /// The force schedule.
    pub fn forces(&self) -> &EeForceSchedule {
        &self.forces
    }

    /// Run counters (hand targets outside the Stage-1 box).
    pub fn stats(&self) -> HierStats {
        self.stats
    }

    /// The outputs of the last step (or reset).
    pub fn last(&self) -> &HierStep {
        &self.out
    }

    /// Whether ended environments reset inside `step` (default on; evaluation turns it off,
    /// latching falls itself).
    pub fn set_auto_reset(&mut self, on: bool) {
        self.auto_reset = on;
    }

    /// Replaces the force schedule by the given per-env forces (N, heading frame, `[hand]`)
    /// for every following step (`None`: back to the schedule). For evaluation.
    pub fn set_force_override(
        &mut self,
        forces: Option<Vec<[[f64; 3]; 2]>>,
    ) -> Result<(), HierError> {
        if let Some(f) = &forces
            && f.len() != self.num_envs()
        {
            return Err(HierError::Invalid(format!(
                "{} force overrides for {} environments",
                f.len(),
                self.num_envs()
            )));
        }
        self.force_override = forces;
        Ok(())
    }

    /// Hand EE positions of env `e` (m, heading frame, relative to the pelvis).
    pub fn hand_pos_heading(&self, e: usize) -> [[f64; 3]; 2] {
        let v = self.g1.view(e);
        self.g1.hand_frames().map(|f| v.frame_pos_heading(f))
    }

    /// The decoded hand offsets of env `e`'s last step (m, heading frame).
    pub fn last_offsets(&self, e: usize) -> [[f64; 3]; 2] {
        self.slots[e].offset_m
    }

    /// The EE forces of env `e`'s last step (N, heading frame).
    pub fn last_force_heading(&self, e: usize) -> [[f64; 3]; 2] {
        self.slots[e].force_heading_n
    }

    /// Resets every environment and returns the first observations.
    pub fn reset(&mut self) -> &HierStep {
        self.g1.reset();
        for e in 0..self.num_envs() {
            self.reset_slot(e);
        }
        self.out.rewards.fill(0.0);
        self.out.terminated.fill(false);
        self.out.truncated.fill(false);
        self.out.episodes.clear();
        let all = vec![true; self.num_envs()];
        self.observe(&all);
        &self.out
    }

    /// Env `e`'s HL bookkeeping, forces and root origin after its reset.
    fn reset_slot(&mut self, e: usize) {
        self.forces.reset_env(e);
        if let Some(r) = self.root.as_mut() {
            r.reset_env(e, &self.g1);
        }
        let n_terms = self.reward_names().len();
        self.slots[e] = HlSlot::fresh(self.g1.nominal_command(e), n_terms);
    }

    /// Index range of the previous-HL-action history (`prev_hl_actions`, oldest first) inside
    /// one row of the HL observation: the last `prev_history × 6` values. A mixture replaces it
    /// per expert with the expert's own units.
    pub fn hl_prev_range(&self) -> std::ops::Range<usize> {
        let od = self.obs_dim();
        od - self.cfg.obs.prev_history * HL_ACTION_DIM..od
    }

    /// One HL step: `actions` `[num_envs, action_dim]` raw HL actions (see the module docs).
    pub fn step(&mut self, actions: &[f32]) -> Result<&HierStep, HierError> {
        let n = self.num_envs();
        let k = self.action_dim();
        if actions.len() != n * k {
            return Err(HierError::Invalid(format!(
                "{} HL action values for {n} environments × {k}",
                actions.len()
            )));
        }
        let raw = sanitize_actions(actions);
        if self.root.is_some() {
            // A root policy's actions are velocity residuals, not hand offsets.
            return self.step_decoded(&raw, &[]);
        }
        let limit = self.expert.residual_limit_m;
        let offsets_m: Vec<[[f64; 3]; 2]> = raw
            .chunks(HL_ACTION_DIM)
            .map(|a| {
                std::array::from_fn(|h| {
                    decode_offset(std::array::from_fn(|d| a[3 * h + d] as f64), limit)
                })
            })
            .collect();
        self.step_decoded(&raw, &offsets_m)
    }

    /// One HL step from hand offsets already in metres (`[env][hand][axis]`, heading frame;
    /// non-finite → 0), as a mixture or an oracle sends them. The offsets go to the LL as they
    /// are (no tanh, no clip here); the recorded raw action (`prev_hl_actions`, smoothness) is
    /// the offset in this env's expert units, `atanh(clip(Δx ⊘ s, ±0.999))`.
    pub fn step_offsets(&mut self, offsets_m: &[[[f64; 3]; 2]]) -> Result<&HierStep, HierError> {
        if self.root.is_some() {
            return Err(HierError::Invalid(
                "hand offsets sent to a root-policy hierarchy (hier.expert names a root policy)"
                    .into(),
            ));
        }
        let n = self.num_envs();
        if offsets_m.len() != n {
            return Err(HierError::Invalid(format!(
                "{} hand offsets for {n} environments",
                offsets_m.len()
            )));
        }
        let clean: Vec<[[f64; 3]; 2]> = offsets_m
            .iter()
            .map(|o| o.map(|hand| hand.map(|x| if x.is_finite() { x } else { 0.0 })))
            .collect();
        let limit = self.expert.residual_limit_m;
        let raw: Vec<f32> = clean
            .iter()
            .flat_map(|o| o.iter().flat_map(|h| encode_for_expert(*h, limit)))
            .map(|a| a as f32)
            .collect();
        self.step_decoded(&raw, &clean)
    }

    /// The step itself, from sanitised raw actions and their decoded offsets.
    fn step_decoded(
        &mut self,
        raw: &[f32],
        offsets_m: &[[[f64; 3]; 2]],
    ) -> Result<&HierStep, HierError> {
        let n = self.num_envs();
        let nominal: Vec<[[f64; 3]; 2]> = (0..n)
            .map(|e| self.g1.nominal_command(e).hand_pos)
            .collect();
        let residuals = match &self.root {
            Some(r) => {
                for (slot, nom) in self.slots.iter_mut().zip(&nominal) {
                    slot.sent_hand_pos = *nom;
                }
                r.residuals(raw)
            }
            None => self.residuals(offsets_m, &nominal),
        };
        let out = self.g1.set_command_residuals(&residuals)?;
        let ll_actions = self.ll.act(out, n)?;
        let want = n * self.g1.action_dim();
        if ll_actions.len() != want {
            return Err(HierError::Invalid(format!(
                "the low-level policy returned {} actions, the env takes {want}",
                ll_actions.len()
            )));
        }
        match self.root.as_mut() {
            Some(r) => r.apply_forces(&mut self.g1),
            None => self.apply_forces(&nominal),
        }
        self.g1.try_step(&ll_actions)?;
        self.rewards(raw, &nominal);
        let done: Vec<bool> = (0..n)
            .map(|e| self.out.terminated[e] || self.out.truncated[e])
            .collect();
        let fresh = if self.auto_reset && done.iter().any(|d| *d) {
            self.g1.reset_ended(&done)?;
            for e in (0..n).filter(|&e| done[e]) {
                self.reset_slot(e);
            }
            done
        } else {
            vec![false; n]
        };
        self.observe(&fresh);
        Ok(&self.out)
    }

    /// The hand residuals of the decoded offsets, recording offsets and sent targets.
    fn residuals(
        &mut self,
        offsets_m: &[[[f64; 3]; 2]],
        nominal: &[[[f64; 3]; 2]],
    ) -> Vec<CommandResidual> {
        let mut out = Vec::with_capacity(offsets_m.len());
        for (e, &offset_m) in offsets_m.iter().enumerate() {
            let slot = &mut self.slots[e];
            slot.offset_m = offset_m;
            for h in 0..2 {
                let sent: [f64; 3] = std::array::from_fn(|d| nominal[e][h][d] + offset_m[h][d]);
                slot.sent_hand_pos[h] = sent;
                self.stats.hand_targets += 1;
                let b = &self.hand_box[h];
                if (0..3).any(|d| sent[d] < b.lo[d] || sent[d] > b.hi[d]) {
                    self.stats.hand_targets_outside_box += 1;
                }
            }
            out.push(CommandResidual {
                hand_pos: offset_m,
                ..CommandResidual::default()
            });
        }
        out
    }

    /// Sets this step's EE forces on the hands (schedule or override, heading → world).
    fn apply_forces(&mut self, nominal: &[[[f64; 3]; 2]]) {
        for e in 0..self.num_envs() {
            let f_heading = match &self.force_override {
                Some(f) => f[e],
                None => self.forces.advance(e, nominal[e]),
            };
            self.slots[e].force_heading_n = f_heading;
            let rot = self.g1.view(e).heading_rot();
            for h in 0..2 {
                let f_world = mat_vec(&rot, f_heading[h]).map(|x| x as f32);
                let link = &self.hand_links[h];
                self.g1
                    .data
                    .set_external_force(e, link.body, f_world, link.point_body);
            }
        }
    }

    /// Rewards, flags and finished episodes on the post-step state (before any reset).
    fn rewards(&mut self, raw: &[f32], nominal: &[[[f64; 3]; 2]]) {
        let n = self.num_envs();
        let dt = self.policy_dt();
        let scale = if self.cfg.scale_by_dt { dt } else { 1.0 };
        let g1_out_terminated = self.g1_flags();
        let k = self.action_dim();
        self.out.episodes.clear();
        for e in 0..n {
            let (fell, timeout) = g1_out_terminated[e];
            let terms = self.dense_terms(e, &raw[e * k..(e + 1) * k], nominal[e], scale);
            let dense: f64 = terms.iter().sum::<f64>();
            let mut r = dense + if fell { self.cfg.termination } else { 0.0 };
            let finite = r.is_finite();
            if !finite {
                r = self.cfg.termination;
            }
            let slot = &mut self.slots[e];
            let last = slot.term_sums.len() - 1;
            for (sum, t) in slot.term_sums[..last].iter_mut().zip(&terms) {
                *sum += if finite { *t } else { 0.0 };
            }
            if fell || !finite {
                slot.term_sums[last] += self.cfg.termination;
            }
            slot.ret += r;
            slot.steps += 1;
            let a: [f32; HL_ACTION_DIM] =
                std::array::from_fn(|i| if i < k { raw[e * k + i] } else { 0.0 });
            slot.prev = [a, slot.prev[0]];
            self.out.rewards[e] = r as f32;
            self.out.terminated[e] = fell || !finite;
            self.out.truncated[e] = timeout && !fell && finite;
            if self.out.terminated[e] || self.out.truncated[e] {
                self.out.episodes.push(Episode {
                    foot_loaded_fraction: None,
                    env: e,
                    ret: slot.ret,
                    length: slot.steps,
                    fell: self.out.terminated[e],
                    end: match (finite, fell) {
                        (false, _) => EpisodeEnd::NonFinite,
                        (true, true) => EpisodeEnd::Fall,
                        (true, false) => EpisodeEnd::TimeOut,
                    },
                    reward_terms: slot.term_sums.clone(),
                });
            }
        }
    }

    /// `(terminated, truncated)` of the wrapped env's last step.
    fn g1_flags(&self) -> Vec<(bool, bool)> {
        let out = self.g1.last_step();
        out.terminated
            .iter()
            .zip(&out.truncated)
            .map(|(t, u)| (*t, *u))
            .collect()
    }

    /// The weighted dense terms of env `e`, times `scale` (the policy dt): EE `[tracking, force
    /// limit, smoothness]`, root `[main, height, smoothness, locomotion]` (the locomotion term is
    /// the `G1Env` reward, already scaled by dt).
    fn dense_terms(&self, e: usize, a: &[f32], x_nom: [[f64; 3]; 2], scale: f64) -> Vec<f64> {
        let Some(root) = &self.root else {
            return self.step_terms(e, a, x_nom).map(|t| t * scale).to_vec();
        };
        let k = a.len();
        let to64 = |v: &[f32]| v[..k].iter().map(|x| *x as f64).collect::<Vec<_>>();
        let slot = &self.slots[e];
        let t = root.step_terms(
            e,
            &self.g1,
            &to64(a),
            &to64(&slot.prev[0]),
            &to64(&slot.prev[1]),
        );
        let locomotion = self.g1.last_step().rewards[e] as f64;
        vec![t[0] * scale, t[1] * scale, t[2] * scale, locomotion]
    }

    /// The weighted dense terms `[tracking, force limit, smoothness]` of env `e` (before dt).
    fn step_terms(&self, e: usize, a: &[f32], x_nom: [[f64; 3]; 2]) -> [f64; 3] {
        let slot = &self.slots[e];
        let ex = &self.expert;
        let x = self.hand_pos_heading(e);
        let f = slot.force_heading_n;
        let x_star: [[f64; 3]; 2] = std::array::from_fn(|h| {
            compliance_target(x_nom[h], f[h], ex.stiffness_n_per_m, ex.max_offset_m)
        });
        let track = tracking_reward(ee_tracking_error(x, x_star), self.cfg.tracking_sigma_m);
        let force = force_limit_penalty(slot.offset_m, f, ex.stiffness_n_per_m, ex.force_limit_n);
        let to64 = |v: &[f32]| v.iter().map(|x| *x as f64).collect::<Vec<_>>();
        let smooth = residual_smoothness(
            &to64(a),
            &to64(&slot.prev[0]),
            &to64(&slot.prev[1]),
            self.cfg.smoothness_weights,
        );
        [
            self.cfg.tracking_weight * track,
            self.cfg.force_penalty_weight * force,
            smooth,
        ]
    }

    /// Pushes the current frame into every env's HL histories (`fresh`: fill them) and writes
    /// the observations, the privileged observations and the force input.
    fn observe(&mut self, fresh: &[bool]) {
        let n = self.num_envs();
        let nj = self.g1.action_dim();
        let (od, pd) = (self.obs_dim(), self.privileged_dim());
        let o = self.cfg.obs.clone();
        let g1_out = self.g1.last_step();
        self.out.privileged.copy_from_slice(&g1_out.critic_obs);
        let interface = self.g1.cfg.commands.interface;
        let default_q = self.g1.default_pose().to_vec();
        let mut jp = vec![0.0f32; nj];
        let (k_hl, fd) = (self.action_dim(), self.force_dim());
        for e in 0..n {
            let v = self.g1.view(e);
            let slot = &self.slots[e];
            let mut rng = SplitMix64::new(
                self.g1.cfg.seed
                    ^ 0xA5A5_0000_0000
                    ^ (((self.g1.cfg.first_env + e) as u64) << 20)
                    ^ (slot.steps as u64).wrapping_mul(0x2545_F491_4F6C_DD1D),
            );
            let mut noisy =
                |x: f64, s: f64| (x + if s > 0.0 { rng.range(-s, s) } else { 0.0 }) as f32;
            let row = &mut self.out.obs[e * od..(e + 1) * od];
            self.g1
                .nominal_command(e)
                .write_obs(interface, &mut row[..self.cmd_dim]);
            let mut k = self.cmd_dim;
            for x in v.base_ang_vel_body() {
                row[k] = noisy(x, o.ang_vel_noise);
                k += 1;
            }
            for x in v.projected_gravity() {
                row[k] = noisy(x, o.gravity_noise);
                k += 1;
            }
            for j in 0..nj {
                jp[j] = noisy(v.q(j) - default_q[j], o.joint_pos_noise);
            }
            let ll_prev = &self.g1.last_sent_actions()[e * nj..(e + 1) * nj];
            let ee: [f32; 6] = std::array::from_fn(|i| slot.sent_hand_pos[i / 3][i % 3] as f32);
            let hl = slot.prev[0];
            let hl = &hl[..k_hl];
            let fill = fresh[e];
            let h = &mut self.hist;
            let (jh, ph) = (o.joint_pos_history, o.prev_history);
            let parts: [(&mut [f32], &[f32]); 4] = [
                (&mut h.joint_pos[e * jh * nj..(e + 1) * jh * nj], &jp),
                (&mut h.ll_prev[e * ph * nj..(e + 1) * ph * nj], ll_prev),
                (&mut h.ee_cmd[e * ph * 6..(e + 1) * ph * 6], &ee),
                (&mut h.hl_prev[e * ph * k_hl..(e + 1) * ph * k_hl], hl),
            ];
            for (hist, frame) in parts {
                push_frame(hist, frame, fill);
                row[k..k + hist.len()].copy_from_slice(hist);
                k += hist.len();
            }
            debug_assert_eq!(k, od);
            let force = &mut self.out.force[e * fd..(e + 1) * fd];
            if fill {
                force.fill(0.0);
            } else if let Some(r) = &self.root {
                force.copy_from_slice(&r.force_obs(e, &self.g1));
            } else {
                let f = slot.force_heading_n;
                for (i, x) in force.iter_mut().enumerate() {
                    *x = (f[i / 3][i % 3] / FORCE_OBS_SCALE_N) as f32;
                }
            }
        }
        debug_assert_eq!(self.out.privileged.len(), n * pd);
    }
}

/// Raw HL actions as the hierarchy uses them: non-finite → 0, clamped to ±[`HL_ACTION_CLAMP`].
pub fn sanitize_actions(actions: &[f32]) -> Vec<f32> {
    actions
        .iter()
        .map(|a| {
            if a.is_finite() {
                a.clamp(-HL_ACTION_CLAMP, HL_ACTION_CLAMP)
            } else {
                0.0
            }
        })
        .collect()
}
