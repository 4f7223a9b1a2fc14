//! Root compliance for Stage 2 (paper III-B, III-D.3; `shared/design/stage2-spec.md` §2): the
//! root policies (resist, damping B = 60 and B = 200 N·s/m, each with an optional yaw-rate
//! residual), their residual map, targets, rewards, force schedule and force-head target. The
//! hierarchy ([`crate::hier::HierEnv`]) runs a root policy when `hier.expert` names one
//! ([`ROOT_POLICY_NAMES`]); [`RootTask`] is its per-batch state.
//!
//! # Action
//! `a ∈ R²` (or `R³` with yaw), clamped to ±10 by the hierarchy: the planar velocity residual
//! `Δv_heading = tanh(a₀,₁) · 0.5 m/s` in the heading frame and, for `-yaw`, the yaw-rate residual
//! `Δω = tanh(a₂) · 0.5 rad/s` ([`decode_root_residual`]). The EE command passes through.
//!
//! # Targets and rewards (per step, before the hierarchy's dt scaling)
//! - damping: `v* = v_nom,world + F_net,xy,world / B` ([`damping_target_world`]), main term
//!   `5 · exp(−‖v_xy,world − v*‖ / 0.25)`;
//! - resist: `p₀` = pelvis position at reset, main term `5 · exp(−‖p_xy − p₀‖ / 0.25)`;
//! - height `w_h · exp(−|h − h_cmd| / 0.08)` (w_h = 3 resist, 2 damping; `h_cmd` the command's);
//! - residual smoothness on the raw actions (0.02/0.20/0.10 resist, 0.005/0.10/0.05 damping);
//! - the locomotion terms of the spec through the wrapped `G1Env`'s own reward
//!   ([`LocomotionWeights::reward_config`]: survival +5, foot slip −2, joint velocity −5e-4, LL
//!   action rate −0.2, joint limits −1; every other `G1Env` term 0). [A] The project has no
//!   first-contact impact term, so the spec's impact penalty (−4) is not applied; its soft joint
//!   limit is 0.95 of the range (the spec's [C] 0.9).
//!
//! # Forces
//! One of 7 bodies ([`ROOT_BODY_FRAMES`]) per cycle, horizontal direction (uniform azimuth in the
//! world), `|F| ~ U(5, 30)` N, no zero-force cycles; phase lengths in policy steps ramp U[25, 75],
//! hold U[100, 250], ramp-down U[25, 75], rest U[50, 150]. The phase clock is the shared one
//! ([`crate::perturbation::advance_phase`], [`crate::perturbation::phase_scale`]).
//!
//! # Force-head target (10 values)
//! `[F_net,heading / 30 N (3), one-hot of the pushed body (7)]`, all zero while no force acts
//! ([`force_head_target`]). [A] The force is in the heading frame, like the EE experts' input.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::ee_force::draw;
use crate::env::G1Env;
use crate::geometry::mat_vec;
use crate::perturbation::{LinkTarget, Phase, StepRange, advance_phase, phase_scale};
use crate::residual::CommandResidual;
use crate::terms::RewardConfig;

/// The root policies `ceer train stage2 --expert` accepts.
pub const ROOT_POLICY_NAMES: [&str; 6] =
    ["resist", "b60", "b200", "resist-yaw", "b60-yaw", "b200-yaw"];
/// Scale of the planar velocity residual (m/s).
pub const ROOT_VEL_RESIDUAL_MPS: f64 = 0.5;
/// Scale of the yaw-rate residual (rad/s).
pub const ROOT_YAW_RESIDUAL_RPS: f64 = 0.5;
/// The pushed bodies, as frames of the G1 model: torso, both shoulder-yaw links, both wrist-roll
/// links, both hands.
pub const ROOT_BODY_FRAMES: [&str; 7] = [
    "torso_link",
    "left_shoulder_yaw_link",
    "right_shoulder_yaw_link",
    "left_wrist_roll_link",
    "right_wrist_roll_link",
    "left_hand_ee",
    "right_hand_ee",
];
/// Number of pushed bodies (the one-hot width).
pub const N_ROOT_BODIES: usize = ROOT_BODY_FRAMES.len();
/// Width of the root force input / force-head target.
pub const ROOT_FORCE_OBS_DIM: usize = 3 + N_ROOT_BODIES;
/// Scale of the force input (N).
pub const ROOT_FORCE_OBS_SCALE_N: f64 = 30.0;
/// Names of the per-episode reward sums of a root policy, in order.
pub const ROOT_REWARD_NAMES: [&str; 5] = [
    "root_tracking",
    "root_height",
    "residual_smoothness",
    "locomotion",
    "termination",
];

/// Errors of the root policies' settings.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RootError {
    /// A name that is not one of [`ROOT_POLICY_NAMES`].
    #[error("unknown root policy '{0}'; expected one of {names}", names = ROOT_POLICY_NAMES.join(", "))]
    UnknownPolicy(String),
    /// A setting out of range.
    #[error("invalid hier.root: {0}")]
    Invalid(String),
}

/// What a root policy tracks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RootKind {
    /// Hold the pelvis at its reset position.
    Resist,
    /// Follow the push with damping `B` (N·s/m): `v* = v_nom + F/B`.
    Damping {
        /// The damping (N·s/m).
        b_ns_per_m: f64,
    },
}

/// One root policy: its kind and whether it has the yaw-rate residual.
#[derive(Clone, Debug, PartialEq)]
pub struct RootSpec {
    /// Name ([`ROOT_POLICY_NAMES`]).
    pub name: String,
    /// Resist or damping.
    pub kind: RootKind,
    /// Whether the action has the third, yaw-rate component.
    pub yaw: bool,
}

impl RootSpec {
    /// The root policy called `name`.
    pub fn named(name: &str) -> Result<Self, RootError> {
        let (base, yaw) = match name.strip_suffix("-yaw") {
            Some(b) => (b, true),
            None => (name, false),
        };
        let kind = match base {
            "resist" => RootKind::Resist,
            "b60" => RootKind::Damping { b_ns_per_m: 60.0 },
            "b200" => RootKind::Damping { b_ns_per_m: 200.0 },
            _ => return Err(RootError::UnknownPolicy(name.into())),
        };
        Ok(Self {
            name: name.into(),
            kind,
            yaw,
        })
    }

    /// Width of the raw action (2, or 3 with yaw).
    pub fn action_dim(&self) -> usize {
        if self.yaw { 3 } else { 2 }
    }

    /// The damping (N·s/m), `None` for resist.
    pub fn damping_ns_per_m(&self) -> Option<f64> {
        match self.kind {
            RootKind::Resist => None,
            RootKind::Damping { b_ns_per_m } => Some(b_ns_per_m),
        }
    }
}

/// Whether `name` is a root policy (else it must be an EE expert).
pub fn is_root_policy(name: &str) -> bool {
    RootSpec::named(name).is_ok()
}

/// The command residual of raw (clamped) root actions `a` (2 or 3 values):
/// `Δv_heading = tanh(a₀,₁) · 0.5 m/s`, `Δω = tanh(a₂) · 0.5 rad/s` (0 without yaw).
pub fn decode_root_residual(a: &[f32], yaw: bool) -> CommandResidual {
    let t = |i: usize| a.get(i).map_or(0.0, |x| (*x as f64).tanh());
    CommandResidual {
        lin_vel: [t(0) * ROOT_VEL_RESIDUAL_MPS, t(1) * ROOT_VEL_RESIDUAL_MPS],
        yaw_rate: if yaw {
            t(2) * ROOT_YAW_RESIDUAL_RPS
        } else {
            0.0
        },
        ..CommandResidual::default()
    }
}

/// A planar heading-frame vector rotated into the world by the heading `heading_rad`.
pub fn heading_to_world_xy(heading_rad: f64, v_heading: [f64; 2]) -> [f64; 2] {
    let (s, c) = heading_rad.sin_cos();
    [
        c * v_heading[0] - s * v_heading[1],
        s * v_heading[0] + c * v_heading[1],
    ]
}

/// The damping target `v* = v_nom + F_net,xy / B` (world frame, m/s).
pub fn damping_target_world(
    v_nom_world: [f64; 2],
    force_net_world: [f64; 2],
    b_ns_per_m: f64,
) -> [f64; 2] {
    std::array::from_fn(|k| v_nom_world[k] + force_net_world[k] / b_ns_per_m)
}

/// The exponential kernel `exp(−err / σ)` of the main and height terms.
pub fn exp_kernel(err: f64, sigma: f64) -> f64 {
    (-err / sigma).exp()
}

fn norm2(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// The force-head target `[F_net,heading / 30 N, one-hot(body)]`, all zero when no force acts
/// (`body = None` or a zero force).
pub fn force_head_target(
    force_net_heading: [f64; 3],
    body: Option<usize>,
) -> [f32; ROOT_FORCE_OBS_DIM] {
    let mut out = [0.0f32; ROOT_FORCE_OBS_DIM];
    let acting = force_net_heading.iter().any(|f| *f != 0.0);
    if let (Some(b), true) = (body, acting)
        && b < N_ROOT_BODIES
    {
        for d in 0..3 {
            out[d] = (force_net_heading[d] / ROOT_FORCE_OBS_SCALE_N) as f32;
        }
        out[3 + b] = 1.0;
    }
    out
}

/// Weights of the locomotion terms every root policy keeps (spec §2), applied through the
/// wrapped `G1Env`'s reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocomotionWeights {
    /// Survival bonus per second.
    pub alive: f64,
    /// Foot slip (contact feet's horizontal speed², (m/s)²).
    pub foot_slip: f64,
    /// Joint velocity ‖q̇‖² ((rad/s)²).
    pub joint_vel: f64,
    /// LL action rate ‖a_t − a_{t−1}‖².
    pub action_rate: f64,
    /// Joint limits (rad beyond the soft limit).
    pub joint_limits: f64,
}

impl Default for LocomotionWeights {
    fn default() -> Self {
        Self {
            alive: 5.0,
            foot_slip: -2.0,
            joint_vel: -5e-4,
            action_rate: -0.2,
            joint_limits: -1.0,
        }
    }
}

impl LocomotionWeights {
    /// The `G1Env` reward config with these terms only (every other weight and the termination
    /// penalty 0: the hierarchy adds its own).
    pub fn reward_config(&self, base: &RewardConfig) -> RewardConfig {
        RewardConfig {
            hand_pos: 0.0,
            hand_pos_fine: 0.0,
            hand_ori: 0.0,
            root_lin_vel: 0.0,
            yaw_rate: 0.0,
            height: 0.0,
            foot_pos: 0.0,
            torques: 0.0,
            gait_contact: 0.0,
            swing_height: 0.0,
            lin_vel_z: 0.0,
            ang_vel_xy: 0.0,
            orientation: 0.0,
            arm_joint_pos: 0.0,
            waist_joint_pos: 0.0,
            leg_gait_ref: 0.0,
            termination: 0.0,
            alive: self.alive,
            foot_slip: self.foot_slip,
            joint_vel: self.joint_vel,
            action_rate: self.action_rate,
            joint_limits: self.joint_limits,
            ..base.clone()
        }
    }
}

/// Reward settings of the root policies (spec §2 table).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RootRewardConfig {
    /// Weight of the main (hold or velocity) term.
    pub main_weight: f64,
    /// σ of the resist kernel (m).
    pub hold_sigma_m: f64,
    /// σ of the damping kernel (m/s).
    pub velocity_sigma_mps: f64,
    /// Height weight for resist.
    pub height_weight_resist: f64,
    /// Height weight for damping.
    pub height_weight_damping: f64,
    /// σ of the height kernel (m).
    pub height_sigma_m: f64,
    /// Smoothness weights `‖a‖², ‖Δa‖², ‖Δ²a‖²` for resist.
    pub smoothness_resist: [f64; 3],
    /// The same for damping.
    pub smoothness_damping: [f64; 3],
    /// The locomotion terms.
    pub locomotion: LocomotionWeights,
}

impl Default for RootRewardConfig {
    fn default() -> Self {
        Self {
            main_weight: 5.0,
            hold_sigma_m: 0.25,
            velocity_sigma_mps: 0.25,
            height_weight_resist: 3.0,
            height_weight_damping: 2.0,
            height_sigma_m: 0.08,
            smoothness_resist: [0.02, 0.20, 0.10],
            smoothness_damping: [0.005, 0.10, 0.05],
            locomotion: LocomotionWeights::default(),
        }
    }
}

/// The root force schedule's settings (forces in N, durations in policy steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RootForceConfig {
    /// The frames that can be pushed.
    pub bodies: Vec<String>,
    /// Smallest magnitude (N).
    pub min_force_n: f64,
    /// Largest magnitude (N).
    pub max_force_n: f64,
    /// Ramp-up duration range.
    pub ramp_up_steps: StepRange,
    /// Hold duration range.
    pub hold_steps: StepRange,
    /// Ramp-down duration range.
    pub ramp_down_steps: StepRange,
    /// Rest duration range (also the first phase after a reset).
    pub rest_steps: StepRange,
}

impl Default for RootForceConfig {
    fn default() -> Self {
        Self {
            bodies: ROOT_BODY_FRAMES.map(String::from).to_vec(),
            min_force_n: 5.0,
            max_force_n: 30.0,
            ramp_up_steps: StepRange::new(25, 75),
            hold_steps: StepRange::new(100, 250),
            ramp_down_steps: StepRange::new(25, 75),
            rest_steps: StepRange::new(50, 150),
        }
    }
}

impl RootForceConfig {
    /// Checks the ranges (the body count must match the force head's one-hot).
    pub fn validate(&self) -> Result<(), RootError> {
        let bad = |m: String| Err(RootError::Invalid(m));
        if self.bodies.len() != N_ROOT_BODIES {
            return bad(format!(
                "forces.bodies has {} frames; the force head's label needs {N_ROOT_BODIES}",
                self.bodies.len()
            ));
        }
        if !(0.0 <= self.min_force_n
            && self.min_force_n <= self.max_force_n
            && self.max_force_n.is_finite())
        {
            return bad(format!(
                "need 0 ≤ forces.min_force_n ({}) ≤ max_force_n ({})",
                self.min_force_n, self.max_force_n
            ));
        }
        for (name, r, min) in [
            ("ramp_up_steps", self.ramp_up_steps, 1),
            ("hold_steps", self.hold_steps, 0),
            ("ramp_down_steps", self.ramp_down_steps, 1),
            ("rest_steps", self.rest_steps, 1),
        ] {
            if let Err(m) = r.check(&format!("forces.{name}"), min) {
                return bad(m);
            }
        }
        Ok(())
    }
}

/// Everything root-specific in `hier` (used when `hier.expert` is a root policy).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RootConfig {
    /// Rewards.
    pub rewards: RootRewardConfig,
    /// Forces.
    pub forces: RootForceConfig,
}

impl RootConfig {
    /// Checks every range.
    pub fn validate(&self) -> Result<(), RootError> {
        self.forces.validate()?;
        let r = &self.rewards;
        if !(r.hold_sigma_m > 0.0 && r.velocity_sigma_mps > 0.0 && r.height_sigma_m > 0.0) {
            return Err(RootError::Invalid(format!(
                "rewards: every σ must be > 0 (hold {}, velocity {}, height {})",
                r.hold_sigma_m, r.velocity_sigma_mps, r.height_sigma_m
            )));
        }
        Ok(())
    }
}

/// One environment's current force cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootForceCycle {
    /// Index of the pushed body in [`RootForceConfig::bodies`].
    pub body: usize,
    /// Unit horizontal direction (world frame).
    pub dir_world: [f64; 3],
    /// Magnitude (N).
    pub magnitude_n: f64,
    /// Current phase.
    pub phase: Phase,
    /// Steps spent in the phase.
    pub step_in_phase: u32,
    /// Phase lengths `[ramp_up, hold, ramp_down, rest]`.
    pub lengths: [u32; 4],
}

impl RootForceCycle {
    /// This step's force (N, world frame).
    pub fn force_world(&self) -> [f64; 3] {
        let len = self.lengths[self.phase as usize];
        let f = phase_scale(self.phase, self.step_in_phase, len) * self.magnitude_n;
        self.dir_world.map(|d| d * f)
    }
}

/// The root force schedule of `n_envs` environments; each has its own ChaCha8 stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootForceSchedule {
    cfg: RootForceConfig,
    cycles: Vec<RootForceCycle>,
    rngs: Vec<ChaCha8Rng>,
}

impl RootForceSchedule {
    /// A schedule whose environments start in a random rest.
    pub fn new(cfg: &RootForceConfig, n_envs: usize, seed: u64) -> Result<Self, RootError> {
        Self::new_at(cfg, n_envs, seed, 0)
    }

    /// [`Self::new`] for the environments `first_env .. first_env + n_envs` of a larger batch:
    /// environment `e` here draws the stream of global environment `first_env + e`.
    pub fn new_at(
        cfg: &RootForceConfig,
        n_envs: usize,
        seed: u64,
        first_env: usize,
    ) -> Result<Self, RootError> {
        cfg.validate()?;
        let rngs = (0..n_envs)
            .map(|e| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0200_7F0C);
                rng.set_stream((first_env + e) as u64);
                rng
            })
            .collect();
        let mut s = Self {
            cfg: cfg.clone(),
            cycles: Vec::with_capacity(n_envs),
            rngs,
        };
        for e in 0..n_envs {
            let c = s.rest_cycle(e);
            s.cycles.push(c);
        }
        Ok(s)
    }

    /// Environment `e`'s current cycle.
    pub fn cycle(&self, e: usize) -> &RootForceCycle {
        &self.cycles[e]
    }

    /// Restarts environment `e` in a random rest.
    pub fn reset_env(&mut self, e: usize) {
        self.cycles[e] = self.rest_cycle(e);
    }

    /// `(body, force N world)` of this step, then one step on.
    pub fn advance(&mut self, e: usize) -> (usize, [f64; 3]) {
        let c = &self.cycles[e];
        let out = (c.body, c.force_world());
        let c = &mut self.cycles[e];
        if advance_phase(&mut c.phase, &mut c.step_in_phase, &c.lengths) {
            self.cycles[e] = self.new_cycle(e);
        }
        out
    }

    fn rest_cycle(&mut self, e: usize) -> RootForceCycle {
        let rest = draw(&mut self.rngs[e], self.cfg.rest_steps).max(1);
        RootForceCycle {
            body: 0,
            dir_world: [0.0; 3],
            magnitude_n: 0.0,
            phase: Phase::Rest,
            step_in_phase: 0,
            lengths: [0, 0, 0, rest],
        }
    }

    /// A new cycle: body, horizontal direction, magnitude and phase lengths.
    pub fn new_cycle(&mut self, e: usize) -> RootForceCycle {
        let cfg = &self.cfg;
        let rng = &mut self.rngs[e];
        let body = rng.random_range(0..cfg.bodies.len());
        let phi = std::f64::consts::TAU * rng.random::<f64>();
        let magnitude_n =
            cfg.min_force_n + rng.random::<f64>() * (cfg.max_force_n - cfg.min_force_n);
        let lengths = [
            draw(rng, cfg.ramp_up_steps),
            draw(rng, cfg.hold_steps),
            draw(rng, cfg.ramp_down_steps),
            draw(rng, cfg.rest_steps),
        ];
        RootForceCycle {
            body,
            dir_world: [phi.cos(), phi.sin(), 0.0],
            magnitude_n,
            phase: Phase::RampUp,
            step_in_phase: 0,
            lengths,
        }
    }
}

/// A force on one of the root bodies (evaluation override).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootForce {
    /// Index into [`RootForceConfig::bodies`].
    pub body: usize,
    /// Force (N, world frame).
    pub force_world: [f64; 3],
}

/// The root policy's state over a batch inside the hierarchy.
pub struct RootTask {
    /// The policy.
    pub spec: RootSpec,
    /// Its settings.
    pub cfg: RootConfig,
    forces: RootForceSchedule,
    bodies: Vec<LinkTarget>,
    force_override: Option<Vec<Option<RootForce>>>,
    /// Pelvis xy at reset (m, world).
    origin_world: Vec<[f64; 2]>,
    /// Force of the last step per env (`None`: no force).
    last: Vec<Option<RootForce>>,
}

impl RootTask {
    /// The task of policy `spec` over `g1`'s environments.
    pub fn new(spec: RootSpec, cfg: RootConfig, g1: &G1Env) -> Result<Self, RootError> {
        cfg.validate()?;
        let n = g1.num_envs();
        let bodies = cfg
            .forces
            .bodies
            .iter()
            .map(|name| {
                LinkTarget::resolve(&g1.model, name).map_err(|e| RootError::Invalid(e.to_string()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            forces: RootForceSchedule::new_at(&cfg.forces, n, g1.cfg.seed, g1.cfg.first_env)?,
            spec,
            cfg,
            bodies,
            force_override: None,
            origin_world: vec![[0.0; 2]; n],
            last: vec![None; n],
        })
    }

    /// The force schedule.
    pub fn forces(&self) -> &RootForceSchedule {
        &self.forces
    }

    /// The resolved bodies, in [`RootForceConfig::bodies`] order.
    pub fn bodies(&self) -> &[LinkTarget] {
        &self.bodies
    }

    /// Replaces the schedule by the given per-env forces for every following step (`None`: back
    /// to the schedule). For evaluation.
    pub fn set_force_override(
        &mut self,
        forces: Option<Vec<Option<RootForce>>>,
    ) -> Result<(), RootError> {
        if let Some(f) = &forces {
            if f.len() != self.last.len() {
                return Err(RootError::Invalid(format!(
                    "{} root force overrides for {} environments",
                    f.len(),
                    self.last.len()
                )));
            }
            if let Some(bad) = f.iter().flatten().find(|r| r.body >= self.bodies.len()) {
                return Err(RootError::Invalid(format!(
                    "root force override on body {} (there are {})",
                    bad.body,
                    self.bodies.len()
                )));
            }
        }
        self.force_override = forces;
        Ok(())
    }

    /// The force of env `e`'s last step.
    pub fn last_force(&self, e: usize) -> Option<RootForce> {
        self.last[e]
    }

    /// Env `e`'s resist origin (pelvis xy at reset, m, world).
    pub fn origin_world(&self, e: usize) -> [f64; 2] {
        self.origin_world[e]
    }

    /// Restarts env `e` after its reset in `g1`: records the pelvis origin, restarts the forces.
    pub fn reset_env(&mut self, e: usize, g1: &G1Env) {
        let p = g1.view(e).base_pos_world();
        self.origin_world[e] = [p[0], p[1]];
        self.forces.reset_env(e);
        self.last[e] = None;
    }

    /// The command residuals of raw (clamped) actions `[n, action_dim]`.
    pub fn residuals(&self, raw: &[f32]) -> Vec<CommandResidual> {
        raw.chunks(self.spec.action_dim())
            .map(|a| decode_root_residual(a, self.spec.yaw))
            .collect()
    }

    /// Sets this step's force (schedule or override) on every env: the pushed body gets it, the
    /// other root bodies zero.
    pub fn apply_forces(&mut self, g1: &mut G1Env) {
        for e in 0..self.last.len() {
            let force = match &self.force_override {
                Some(f) => f[e],
                None => {
                    let (body, force_world) = self.forces.advance(e);
                    Some(RootForce { body, force_world })
                }
            };
            for b in &self.bodies {
                g1.data
                    .set_external_force(e, b.body, [0.0; 3], b.point_body);
            }
            if let Some(f) = force {
                let b = &self.bodies[f.body];
                let f32s = f.force_world.map(|x| x as f32);
                g1.data.set_external_force(e, b.body, f32s, b.point_body);
            }
            self.last[e] = force.filter(|f| f.force_world.iter().any(|x| *x != 0.0));
        }
    }

    /// The net external force of env `e`'s last step (N, world).
    pub fn net_force_world(&self, e: usize) -> [f64; 3] {
        self.last[e].map_or([0.0; 3], |f| f.force_world)
    }

    /// The weighted dense terms `[main, height, smoothness]` of env `e` after the step (before
    /// dt); `a`, `prev`, `prev2` are the raw actions a_t, a_{t−1}, a_{t−2}.
    pub fn step_terms(
        &self,
        e: usize,
        g1: &G1Env,
        a: &[f64],
        prev: &[f64],
        prev2: &[f64],
    ) -> [f64; 3] {
        let r = &self.cfg.rewards;
        let v = g1.view(e);
        let p = v.base_pos_world();
        let nominal = g1.nominal_command(e);
        let (main, w_h, smooth_w) = match self.spec.kind {
            RootKind::Resist => {
                let o = self.origin_world[e];
                let err = norm2([p[0] - o[0], p[1] - o[1]]);
                (
                    exp_kernel(err, r.hold_sigma_m),
                    r.height_weight_resist,
                    r.smoothness_resist,
                )
            }
            RootKind::Damping { b_ns_per_m } => {
                let vel = mat_vec(&v.base_rot(), v.base_lin_vel_body());
                let v_nom = heading_to_world_xy(v.heading(), nominal.lin_vel);
                let f = self.net_force_world(e);
                let target = damping_target_world(v_nom, [f[0], f[1]], b_ns_per_m);
                let err = norm2([vel[0] - target[0], vel[1] - target[1]]);
                (
                    exp_kernel(err, r.velocity_sigma_mps),
                    r.height_weight_damping,
                    r.smoothness_damping,
                )
            }
        };
        let height = exp_kernel((p[2] - nominal.height).abs(), r.height_sigma_m);
        let smooth = crate::compliance::residual_smoothness(a, prev, prev2, smooth_w);
        [r.main_weight * main, w_h * height, smooth]
    }

    /// The force input / force-head target of env `e` (heading frame of its current state).
    pub fn force_obs(&self, e: usize, g1: &G1Env) -> [f32; ROOT_FORCE_OBS_DIM] {
        match self.last[e] {
            None => [0.0; ROOT_FORCE_OBS_DIM],
            Some(f) => {
                let f_heading = g1.view(e).world_to_heading(f.force_world);
                force_head_target(f_heading, Some(f.body))
            }
        }
    }
}
