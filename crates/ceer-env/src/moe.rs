//! The deployment-time EE controllers over a [`HierEnv`] (paper III-E; spec §3): the analytical
//! mixture of the ten EE experts ([`MoeController`]) and the paper's oracle-force baseline
//! ([`OracleForce`]). Both send hand offsets in metres ([`HlAction::offsets_m`]); the frozen
//! backbone inside the `HierEnv` turns the modified command into joint targets.
//!
//! # One MoE step, per environment
//! 1. Every expert `e` gets the HL observation of the step with its `prev_hl_actions` history
//!    replaced by its own: the composed offsets of the previous steps in its own units,
//!    `atanh(clip(Δx^MoE ⊘ s^(e), ±0.999))` (spec §3 [A]; a fresh episode fills it with zeros, as
//!    `HierEnv` does). Everything else (`prev_ee_cmd_pos` = the command actually sent) is shared.
//!    Each expert applies its own normaliser inside its [`ExpertNet`]; nothing is normalised
//!    twice.
//! 2. Its raw action is decoded with its own limits, `Δx^(e) = tanh(a) ⊙ s^(e)`.
//! 3. Per hand and axis, [`compose_offsets`] weighs the anchors by the gate of the commanded
//!    `K[hand][axis]` (the d-component from the d-axis experts, iso600 as the 600 anchor on every
//!    axis) and clips to ±[`crate::mixture::OUTPUT_LIMIT_M`].
//!
//! The mixture's force estimate (`HlAction::force_estimate`, hence the protocol's
//! `force_head_rmse_n`) is the iso600 expert's force head.
//!
//! `K` is per env, hand and axis ([`HlController::command_stiffness`]) and may change at any
//! step; the gate is recomputed every step with no reset. Histories are reset by
//! [`HlController::reset`] (all environments) or [`MoeController::reset_envs`]; evaluation runs
//! with the env's automatic resets off.

use crate::compliance::{ExpertSpec, decode_offset};
use crate::hier::{
    FORCE_OBS_DIM, FORCE_OBS_SCALE_N, HL_ACTION_DIM, HierEnv, HierStep, sanitize_actions,
};
use crate::hier_eval::{HlAction, HlController};
use crate::mixture::{ExpertOffsets, compose_offsets, encode_for_expert, gate_weights};
use crate::policy::PolicyError;

/// The ten experts of the mixture, in the order [`MoeController::new`] takes them.
pub const MOE_EXPERT_NAMES: [&str; 10] = [
    "iso600", "x100", "x200", "x400", "y100", "y200", "y400", "z100", "z200", "z400",
];

/// Offset limit of the oracle-force baseline per axis (m, spec §4.3).
pub const ORACLE_LIMIT_M: f64 = 0.35;

/// The stiffness every controller starts with (N/m, all hands and axes).
pub const DEFAULT_STIFFNESS_N_PER_M: f64 = 600.0;

/// One expert's network as the mixture runs it: HL observations `[n, obs_dim]` in (raw, its own
/// normaliser inside), raw actions `[n, 6]` out and, if it has a force head, its estimate
/// `[n, 6]` (`[F_L, F_R] / 30 N`).
pub trait ExpertNet: Send {
    /// Raw actions and the optional force estimate.
    fn act(&mut self, obs: &[f32]) -> Result<(Vec<f32>, Option<Vec<f32>>), String>;
}

impl<F> ExpertNet for F
where
    F: FnMut(&[f32]) -> Result<(Vec<f32>, Option<Vec<f32>>), String> + Send,
{
    fn act(&mut self, obs: &[f32]) -> Result<(Vec<f32>, Option<Vec<f32>>), String> {
        self(obs)
    }
}

/// Where the per-expert history sits in the HL observation, and its length.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HlObsLayout {
    /// Width of one observation row.
    pub obs_dim: usize,
    /// Index range of `prev_hl_actions` (oldest first) in a row.
    pub hl_prev: std::ops::Range<usize>,
}

impl HlObsLayout {
    /// The layout of `env`'s observation.
    pub fn of(env: &HierEnv) -> Self {
        Self {
            obs_dim: env.obs_dim(),
            hl_prev: env.hl_prev_range(),
        }
    }
}

/// A named expert of the mixture.
pub struct MoeExpert {
    /// Its limits (`ExpertSpec::named`).
    pub spec: ExpertSpec,
    /// Its network.
    pub net: Box<dyn ExpertNet>,
}

/// The analytical mixture of the ten EE experts (see the module docs).
pub struct MoeController {
    experts: Vec<MoeExpert>,
    layout: HlObsLayout,
    stiffness: Vec<[[f64; 3]; 2]>,
    /// `hist[expert][env * len .. (env + 1) * len]`, oldest first.
    hist: Vec<Vec<f32>>,
    last_offsets: Vec<[[f64; 3]; 2]>,
    last_expert_offsets: Vec<ExpertOffsets>,
}

/// `PolicyError` of the mixture.
fn moe_error(message: impl Into<String>) -> PolicyError {
    PolicyError {
        policy: "moe".into(),
        message: message.into(),
    }
}

impl MoeController {
    /// The mixture of `experts` (exactly the [`MOE_EXPERT_NAMES`], any order, each once) for
    /// `num_envs` environments whose observations have `layout`. Every K starts at 600 N/m.
    pub fn new(
        experts: Vec<(String, Box<dyn ExpertNet>)>,
        layout: HlObsLayout,
        num_envs: usize,
    ) -> Result<Self, PolicyError> {
        let mut slots: Vec<Option<MoeExpert>> = (0..MOE_EXPERT_NAMES.len()).map(|_| None).collect();
        for (name, net) in experts {
            let i = MOE_EXPERT_NAMES
                .iter()
                .position(|n| *n == name)
                .ok_or_else(|| {
                    moe_error(format!(
                        "`{name}` is not a mixture expert (expected {})",
                        MOE_EXPERT_NAMES.join(", ")
                    ))
                })?;
            if slots[i].is_some() {
                return Err(moe_error(format!("expert `{name}` given twice")));
            }
            let spec = ExpertSpec::named(&name).map_err(|e| moe_error(e.to_string()))?;
            slots[i] = Some(MoeExpert { spec, net });
        }
        let missing: Vec<&str> = MOE_EXPERT_NAMES
            .iter()
            .zip(&slots)
            .filter(|(_, s)| s.is_none())
            .map(|(n, _)| *n)
            .collect();
        if !missing.is_empty() {
            return Err(moe_error(format!(
                "missing experts: {}",
                missing.join(", ")
            )));
        }
        let ok = layout.hl_prev.end <= layout.obs_dim
            && !layout.hl_prev.is_empty()
            && layout.hl_prev.len().is_multiple_of(HL_ACTION_DIM);
        if !ok {
            return Err(moe_error(format!(
                "bad observation layout {layout:?}: the HL action history must be whole frames \
                 of {HL_ACTION_DIM} inside the row"
            )));
        }
        let len = layout.hl_prev.len();
        Ok(Self {
            experts: slots.into_iter().flatten().collect(),
            hist: vec![vec![0.0; num_envs * len]; MOE_EXPERT_NAMES.len()],
            stiffness: vec![[[DEFAULT_STIFFNESS_N_PER_M; 3]; 2]; num_envs],
            last_offsets: vec![[[0.0; 3]; 2]; num_envs],
            last_expert_offsets: Vec::new(),
            layout,
        })
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.stiffness.len()
    }

    /// The commanded stiffness of env `e` (N/m, `[hand][axis]`).
    pub fn stiffness(&self, e: usize) -> [[f64; 3]; 2] {
        self.stiffness[e]
    }

    /// The composed offsets of the last step (m, `[env][hand][axis]`).
    pub fn last_offsets(&self) -> &[[[f64; 3]; 2]] {
        &self.last_offsets
    }

    /// Every expert's decoded offsets of the last step, per env.
    pub fn last_expert_offsets(&self) -> &[ExpertOffsets] {
        &self.last_expert_offsets
    }

    /// Clears the histories of the environments flagged in `which` (their episodes restarted).
    pub fn reset_envs(&mut self, which: &[bool]) {
        let len = self.layout.hl_prev.len();
        for hist in &mut self.hist {
            for (e, _) in which.iter().enumerate().filter(|(_, r)| **r) {
                if let Some(h) = hist.get_mut(e * len..(e + 1) * len) {
                    h.fill(0.0);
                }
            }
        }
    }

    /// Expert `i`'s observations: `obs` with its own action history spliced in.
    fn expert_obs(&self, i: usize, obs: &[f32], n: usize) -> Vec<f32> {
        let (od, r) = (self.layout.obs_dim, self.layout.hl_prev.clone());
        let len = r.len();
        let mut out = obs.to_vec();
        for e in 0..n {
            out[e * od + r.start..e * od + r.end]
                .copy_from_slice(&self.hist[i][e * len..(e + 1) * len]);
        }
        out
    }

    /// Pushes the composed offsets, in every expert's units, as the newest history frame.
    fn push_history(&mut self, composed: &[[[f64; 3]; 2]]) {
        let len = self.layout.hl_prev.len();
        for (i, ex) in self.experts.iter().enumerate() {
            let s = ex.spec.residual_limit_m;
            for (e, c) in composed.iter().enumerate() {
                let hist = &mut self.hist[i][e * len..(e + 1) * len];
                hist.copy_within(HL_ACTION_DIM.., 0);
                for h in 0..2 {
                    let a = encode_for_expert(c[h], s);
                    for d in 0..3 {
                        hist[len - HL_ACTION_DIM + 3 * h + d] = a[d] as f32;
                    }
                }
            }
        }
    }
}

impl HlController for MoeController {
    fn name(&self) -> String {
        "moe (analytical mixture of 10 EE experts)".into()
    }

    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        let n = self.num_envs();
        if step.obs.len() != n * self.layout.obs_dim {
            return Err(moe_error(format!(
                "{} observation values for {n} environments × {}",
                step.obs.len(),
                self.layout.obs_dim
            )));
        }
        let mut per_expert: Vec<Vec<[[f64; 3]; 2]>> = Vec::with_capacity(self.experts.len());
        let mut estimate = None;
        for i in 0..self.experts.len() {
            let obs = self.expert_obs(i, &step.obs, n);
            let ex = &mut self.experts[i];
            let (raw, est) = ex
                .net
                .act(&obs)
                .map_err(|m| moe_error(format!("expert {}: {m}", ex.spec.name)))?;
            if raw.len() != n * HL_ACTION_DIM {
                return Err(moe_error(format!(
                    "expert {} returned {} action values for {n} environments × {HL_ACTION_DIM}",
                    ex.spec.name,
                    raw.len()
                )));
            }
            if i == 0 {
                estimate = est.filter(|e| e.len() == n * FORCE_OBS_DIM);
            }
            let s = ex.spec.residual_limit_m;
            let decoded = sanitize_actions(&raw)
                .chunks(HL_ACTION_DIM)
                .map(|a| {
                    std::array::from_fn(|h| {
                        decode_offset(std::array::from_fn(|d| a[3 * h + d] as f64), s)
                    })
                })
                .collect();
            per_expert.push(decoded);
        }
        // MOE_EXPERT_NAMES order: iso600, then x100 x200 x400, y…, z….
        let offsets: Vec<ExpertOffsets> = (0..n)
            .map(|e| ExpertOffsets {
                iso600: per_expert[0][e],
                directional: std::array::from_fn(|d| {
                    std::array::from_fn(|k| per_expert[1 + 3 * d + k][e])
                }),
            })
            .collect();
        let composed = offsets
            .iter()
            .zip(&self.stiffness)
            .map(|(o, k)| compose_offsets(*k, o))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| moe_error(e.to_string()))?;
        self.push_history(&composed);
        self.last_offsets.clone_from(&composed);
        self.last_expert_offsets = offsets;
        Ok(HlAction {
            actions: Vec::new(),
            offsets_m: Some(composed),
            force_estimate: estimate,
        })
    }

    fn reset(&mut self, num_envs: usize) {
        let len = self.layout.hl_prev.len();
        for h in &mut self.hist {
            *h = vec![0.0; num_envs * len];
        }
        if num_envs != self.stiffness.len() {
            self.stiffness
                .resize(num_envs, [[DEFAULT_STIFFNESS_N_PER_M; 3]; 2]);
        }
        self.last_offsets = vec![[[0.0; 3]; 2]; num_envs];
    }

    fn command_stiffness(&mut self, env: usize, k: [[f64; 3]; 2]) -> Result<(), PolicyError> {
        check_stiffness(k).map_err(moe_error)?;
        let n = self.stiffness.len();
        let slot = self
            .stiffness
            .get_mut(env)
            .ok_or_else(|| moe_error(format!("environment {env} of {n}")))?;
        *slot = k;
        Ok(())
    }
}

/// Every K must be finite and > 0 (the gate clamps it to [100, 600] N/m).
fn check_stiffness(k: [[f64; 3]; 2]) -> Result<(), String> {
    for v in k.iter().flatten() {
        gate_weights(*v).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// The paper's oracle-force baseline (spec §4.3): no learned policy, the backbone with hand
/// command `x_nom + clip(F_true / K, ±0.35 m)` per axis. `F_true` is the true force of the
/// previous policy step (the `force` input of the observation, heading frame), one policy step
/// (20 ms) behind the applied force.
pub struct OracleForce {
    stiffness: Vec<[[f64; 3]; 2]>,
}

impl OracleForce {
    /// The oracle for `num_envs` environments, every K at 600 N/m.
    pub fn new(num_envs: usize) -> Self {
        Self {
            stiffness: vec![[[DEFAULT_STIFFNESS_N_PER_M; 3]; 2]; num_envs],
        }
    }

    /// `clip(F / K, ±0.35 m)` per hand and axis.
    pub fn offsets(force_n: [[f64; 3]; 2], k_n_per_m: [[f64; 3]; 2]) -> [[f64; 3]; 2] {
        std::array::from_fn(|h| {
            std::array::from_fn(|d| {
                (force_n[h][d] / k_n_per_m[h][d]).clamp(-ORACLE_LIMIT_M, ORACLE_LIMIT_M)
            })
        })
    }
}

impl HlController for OracleForce {
    fn name(&self) -> String {
        "oracle-force (backbone with x_nom + F_true/K)".into()
    }

    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        let n = self.stiffness.len();
        let err = |m: String| PolicyError {
            policy: "oracle-force".into(),
            message: m,
        };
        if step.force.len() != n * FORCE_OBS_DIM {
            return Err(err(format!(
                "{} force values for {n} environments × {FORCE_OBS_DIM}",
                step.force.len()
            )));
        }
        let offsets = (0..n)
            .map(|e| {
                let f = &step.force[e * FORCE_OBS_DIM..(e + 1) * FORCE_OBS_DIM];
                let force_n: [[f64; 3]; 2] = std::array::from_fn(|h| {
                    std::array::from_fn(|d| f[3 * h + d] as f64 * FORCE_OBS_SCALE_N)
                });
                Self::offsets(force_n, self.stiffness[e])
            })
            .collect();
        Ok(HlAction {
            actions: Vec::new(),
            offsets_m: Some(offsets),
            force_estimate: None,
        })
    }

    fn reset(&mut self, num_envs: usize) {
        if num_envs != self.stiffness.len() {
            self.stiffness
                .resize(num_envs, [[DEFAULT_STIFFNESS_N_PER_M; 3]; 2]);
        }
    }

    fn command_stiffness(&mut self, env: usize, k: [[f64; 3]; 2]) -> Result<(), PolicyError> {
        let err = |m: String| PolicyError {
            policy: "oracle-force".into(),
            message: m,
        };
        check_stiffness(k).map_err(err)?;
        let n = self.stiffness.len();
        *self
            .stiffness
            .get_mut(env)
            .ok_or_else(|| err(format!("environment {env} of {n}")))? = k;
        Ok(())
    }
}
