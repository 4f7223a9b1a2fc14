//! The Stage-2 part of a bundle (issue 16). A deployed EE expert or root policy is two networks
//! (`ceer_stages::controller::DeployedExpert`): its force head F̂ (`<name>/force_head`: the
//! deployable HL observation → force estimate) and its student (`<name>`: the HL observation
//! with F̂'s estimate appended → raw HL action). Both inputs are read off the hierarchy they were
//! trained in (`ceer_env::hier::HierEnv`), never written by hand; the manifest's `moe` section
//! comes from `ceer_env::moe` / `ceer_env::mixture` and `root_modes` from `ceer_env::root`.
//! Reference samples are drawn from a closed loop of the deployed pair in a one-environment
//! hierarchy.

use std::collections::BTreeMap;

use ceer_env::commands::Command;
use ceer_env::compliance::ExpertSpec;
use ceer_env::hier::{FORCE_OBS_SCALE_N, HL_ACTION_CLAMP, HierConfig, HierEnv};
use ceer_env::mixture::{ANCHORS_N_PER_M, DIRECTIONAL_NAMES, OUTPUT_LIMIT_M};
use ceer_env::moe::{DEFAULT_STIFFNESS_N_PER_M, MOE_EXPERT_NAMES};
use ceer_env::root::{
    ROOT_BODY_FRAMES, ROOT_FORCE_OBS_SCALE_N, ROOT_POLICY_NAMES, ROOT_VEL_RESIDUAL_MPS,
    ROOT_YAW_RESIDUAL_RPS, RootKind, RootSpec, is_root_policy,
};
use ceer_learn::DeterministicPolicy;
use serde::{Deserialize, Serialize};

use crate::error::{ExportError, Result};
use crate::manifest::{ObsTermSpec, Observation, TERM_MAJOR};
use crate::reference::Samples;
use crate::vocab::{HlTerm, hl_term_info};

/// The suffix of a force head's network name (`ee/z100/force_head`).
pub const FORCE_HEAD: &str = "force_head";

/// One deployed Stage-2 policy to export.
pub struct Stage2Spec {
    /// The policy (`z100`, `iso600`, …, `resist`, `b60-yaw`, …).
    pub policy: String,
    /// F̂: HL observation → force estimate.
    pub force_head: DeterministicPolicy,
    /// The student: HL observation + estimate → raw HL action.
    pub student: DeterministicPolicy,
    /// The hierarchy settings it was trained with (its observation noise and forces go to the
    /// manifest).
    pub hier: HierConfig,
    /// A one-environment hierarchy of those settings over the bundle's backbone, observation
    /// noise off: the reference samples are drawn from it.
    pub env: HierEnv,
    /// The folder it was exported from.
    pub source: String,
}

/// The student's network name: `ee/<expert>` or `root/<mode>`.
pub fn network_name(policy: &str) -> String {
    if is_root_policy(policy) {
        format!("root/{policy}")
    } else {
        format!("ee/{policy}")
    }
}

/// The force head's network name: `ee/<expert>/force_head` or `root/<mode>/force_head`.
pub fn force_head_name(policy: &str) -> String {
    format!("{}/{FORCE_HEAD}", network_name(policy))
}

/// The Stage-2 facts of one network (`networks.<name>.stage2`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stage2Network {
    /// `ee_expert` / `root_policy` (a student) or `force_head`.
    pub role: String,
    /// The policy (`z100`, `b60-yaw`).
    pub policy: String,
    /// The deployed pair: the student's network.
    pub student: String,
    /// The deployed pair: the force head's network.
    pub force_head: String,
    /// N per unit of the force head's force outputs (`estimate × force_scale_n` = N).
    pub force_scale_n: f64,
    /// [`STEP_RULE`] (students only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<String>,
    /// How the student's raw action becomes the backbone's command (students only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub apply: Option<String>,
    /// An EE expert's stiffness and limits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert: Option<ExpertLimits>,
    /// What it was trained on: the force schedule (and, for a root policy, the walking share).
    pub trained_ranges: serde_json::Value,
}

/// One deployment step of a Stage-2 policy.
pub const STEP_RULE: &str = "every policy step: (1) build the HL observation (the force head's input) from the current state, the nominal command and the histories; (2) estimate = force_head(HL observation); (3) action = student([HL observation, estimate]); (4) apply the action (stage2.apply) to the nominal command; (5) the backbone acts on its own observation built with that command (its `command` term) and its action goes through control.q_target_rule; (6) after the step push the new frames into the histories";

/// An EE expert's stiffness and limits (`ceer_env::compliance::ExpertSpec`), per heading axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpertLimits {
    /// Target stiffness (N/m).
    pub stiffness_n_per_m: [f64; 3],
    /// Residual limit `s` (m): `Δx = tanh(a) ⊙ s`.
    pub residual_limit_m: [f64; 3],
    /// Clamp of the trained target offset `F / K` (m).
    pub max_offset_m: [f64; 3],
    /// Force-limit penalty threshold (N).
    pub force_limit_n: [f64; 3],
    /// The soft axis of a directional expert (`x`, `y`, `z`; null for iso600 / fixed200).
    pub soft_axis: Option<String>,
}

const AXES: [&str; 3] = ["x", "y", "z"];

impl ExpertLimits {
    /// The limits of `spec`.
    pub fn of(spec: &ExpertSpec) -> Self {
        Self {
            stiffness_n_per_m: spec.stiffness_n_per_m,
            residual_limit_m: spec.residual_limit_m,
            max_offset_m: spec.max_offset_m,
            force_limit_n: spec.force_limit_n,
            soft_axis: spec.soft_axis.map(|a| AXES[a].to_string()),
        }
    }
}

/// The manifest's `moe`: the analytical compliance-space mixture of the ten EE experts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Moe {
    /// The mixture's experts.
    pub experts: Vec<String>,
    /// Expert → its student network, for the experts in this bundle.
    pub networks: BTreeMap<String, String>,
    /// Experts of the mixture this bundle lacks (the mixture needs all of them).
    pub missing: Vec<String>,
    /// Anchor stiffnesses (N/m), softest first.
    pub anchors_n_per_m: Vec<f64>,
    /// Axis (`x`, `y`, `z`) → the expert at each anchor, in `anchors_n_per_m` order.
    pub axis_experts: BTreeMap<String, Vec<String>>,
    /// Every expert's stiffness and limits.
    pub limits: BTreeMap<String, ExpertLimits>,
    /// Clip of the composed offset per axis (m).
    pub output_limit_m: f64,
    /// The commanded stiffness the gate interpolates over (N/m); K outside is clamped to it.
    pub k_range_n_per_m: [f64; 2],
    /// Every K at the start (N/m).
    pub default_stiffness_n_per_m: f64,
    /// [`GATE_RULE`].
    pub gate_rule: String,
    /// [`COMPOSITION_RULE`].
    pub composition_rule: String,
    /// [`HISTORY_RULE`].
    pub history_rule: String,
    /// Which force head gives the mixture's force estimate.
    pub force_estimate: String,
}

/// How the gate weighs the anchors.
pub const GATE_RULE: &str = "per hand h and axis d, with the commanded stiffness K = K[h][d] (finite and > 0, else an error) clamped to k_range_n_per_m: K at the softest anchor takes it alone; otherwise, for the anchors k_lo < K <= k_hi, w_lo = (1/K - 1/k_hi) / (1/k_lo - 1/k_hi), w_hi = 1 - w_lo, every other weight 0 (linear in the compliance C = 1/K, so sum_i w_i / k_i = 1/K); recomputed every step, K may change at any step";

/// How the experts' offsets are composed.
pub const COMPOSITION_RULE: &str = "every expert e runs its own force head and student on the HL observation (with its own prev_hl_actions, history_rule) and decodes its action with its own limits, dx_e = tanh(clamp(a_e, +-10)) * limits[e].residual_limit_m (per hand, heading frame); per hand h and axis d, dx[h][d] = sum over the anchors i of w_i * dx_{axis_experts[d][i]}[h][d] (the d-component from the d-axis experts, iso600 as the 600 anchor on every axis), clipped to +-output_limit_m; the backbone's command = the nominal command with hand_pos[h] += dx[h]";

/// How each expert's previous-action history is kept in the mixture.
pub const HISTORY_RULE: &str = "each expert's prev_hl_actions is replaced by its own history of the composed offsets in its units, atanh(clip(dx / limits[e].residual_limit_m, +-0.999)) per hand and axis, newest last; zeros after a reset; every other term (prev_ee_cmd_pos: the command actually sent) is shared";

/// The `moe` section, for the EE experts in `present`.
pub fn moe_section(present: &[String]) -> Result<Moe> {
    let spec = |n: &str| ExpertSpec::named(n).map_err(|e| ExportError::Spec(e.to_string()));
    let mut limits = BTreeMap::new();
    for name in MOE_EXPERT_NAMES {
        limits.insert(name.to_string(), ExpertLimits::of(&spec(name)?));
    }
    let axis_experts = AXES
        .iter()
        .zip(DIRECTIONAL_NAMES)
        .map(|(axis, names)| {
            let mut v: Vec<String> = names.iter().map(|n| n.to_string()).collect();
            v.push(MOE_EXPERT_NAMES[0].to_string());
            (axis.to_string(), v)
        })
        .collect();
    let has = |n: &str| present.iter().any(|p| p == n);
    Ok(Moe {
        experts: MOE_EXPERT_NAMES.iter().map(|n| n.to_string()).collect(),
        networks: MOE_EXPERT_NAMES
            .iter()
            .filter(|n| has(n))
            .map(|n| (n.to_string(), network_name(n)))
            .collect(),
        missing: MOE_EXPERT_NAMES
            .iter()
            .filter(|n| !has(n))
            .map(|n| n.to_string())
            .collect(),
        anchors_n_per_m: ANCHORS_N_PER_M.to_vec(),
        axis_experts,
        limits,
        output_limit_m: OUTPUT_LIMIT_M,
        k_range_n_per_m: [ANCHORS_N_PER_M[0], ANCHORS_N_PER_M[3]],
        default_stiffness_n_per_m: DEFAULT_STIFFNESS_N_PER_M,
        gate_rule: GATE_RULE.into(),
        composition_rule: COMPOSITION_RULE.into(),
        history_rule: HISTORY_RULE.into(),
        force_estimate: force_head_name(MOE_EXPERT_NAMES[0]),
    })
}

/// The manifest's `root_modes`: the root policies and what each tracks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootModes {
    /// Mode → its definition, for every root policy of the project.
    pub modes: BTreeMap<String, RootMode>,
    /// Modes this bundle lacks.
    pub missing: Vec<String>,
    /// The pushed bodies in the order of the force estimate's one-hot (URDF frames).
    pub bodies: Vec<String>,
    /// N per unit of the force estimate's force.
    pub force_scale_n: f64,
    /// The planar velocity residual's scale (m/s).
    pub vel_residual_mps: f64,
    /// The yaw-rate residual's scale (rad/s).
    pub yaw_residual_rps: f64,
    /// [`ROOT_APPLY_RULE`].
    pub apply_rule: String,
}

/// One root mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootMode {
    /// `resist` or `damping`.
    pub kind: String,
    /// The damping B (N·s/m; null for resist).
    pub damping_ns_per_m: Option<f64>,
    /// Whether the action has the yaw-rate residual.
    pub yaw: bool,
    /// Width of the raw action.
    pub action_dim: usize,
    /// What it was trained to track.
    pub target: String,
    /// Its student network, when it is in this bundle.
    pub network: Option<String>,
}

/// How a root policy's action is applied.
pub const ROOT_APPLY_RULE: &str = "a = clamp(action, +-10) (non-finite entries 0); the backbone's command = the nominal command with root_lin_vel_xy += tanh(a[0..2]) * vel_residual_mps (heading frame) and, with yaw, root_yaw_rate += tanh(a[2]) * yaw_residual_rps; hands, orientation and height unchanged; one root mode at a time, and its residual adds to an EE expert's hand residual without arbitration";

fn root_mode(spec: &RootSpec, network: Option<String>) -> RootMode {
    let (kind, target) = match spec.kind {
        RootKind::Resist => (
            "resist",
            "hold the pelvis at its position at the reset (xy, world), standing commands only"
                .to_string(),
        ),
        RootKind::Damping { b_ns_per_m } => (
            "damping",
            format!(
                "planar pelvis velocity v* = v_nom + F_net,xy / B with B = {b_ns_per_m} N·s/m \
                 (world frame)"
            ),
        ),
    };
    RootMode {
        kind: kind.into(),
        damping_ns_per_m: spec.damping_ns_per_m(),
        yaw: spec.yaw,
        action_dim: spec.action_dim(),
        target,
        network,
    }
}

/// The `root_modes` section, for the root policies in `present`.
pub fn root_modes_section(present: &[String]) -> Result<RootModes> {
    let has = |n: &str| present.iter().any(|p| p == n);
    let mut modes = BTreeMap::new();
    for name in ROOT_POLICY_NAMES {
        let spec = RootSpec::named(name).map_err(|e| ExportError::Spec(e.to_string()))?;
        let network = has(name).then(|| network_name(name));
        modes.insert(name.to_string(), root_mode(&spec, network));
    }
    Ok(RootModes {
        modes,
        missing: ROOT_POLICY_NAMES
            .iter()
            .filter(|n| !has(n))
            .map(|n| n.to_string())
            .collect(),
        bodies: ROOT_BODY_FRAMES.iter().map(|n| n.to_string()).collect(),
        force_scale_n: ROOT_FORCE_OBS_SCALE_N,
        vel_residual_mps: ROOT_VEL_RESIDUAL_MPS,
        yaw_residual_rps: ROOT_YAW_RESIDUAL_RPS,
        apply_rule: ROOT_APPLY_RULE.into(),
    })
}

/// How an EE expert's action is applied.
fn ee_apply_rule() -> String {
    format!(
        "a = clamp(action, +-{HL_ACTION_CLAMP}) (non-finite entries 0); per hand h (left a[0..3], \
         right a[3..6]) dx_h = tanh(a_h) * expert.residual_limit_m (m, heading frame); the \
         backbone's command = the nominal command with hand_pos[h] += dx_h (orientation, \
         velocity and height unchanged; the arm feed-forward, if any, is solved for that command)"
    )
}

/// The deployable HL observation of `env` (term-major, read off its widths and histories),
/// with the training noise of `noise`. Checked against the env's own width and its
/// `prev_hl_actions` range.
pub fn hl_observation(env: &HierEnv, noise: &ceer_env::hier::HlObsConfig) -> Result<Observation> {
    use HlTerm::*;
    let nj = env.g1.action_dim();
    let o = &env.cfg.obs;
    let (jh, ph) = (o.joint_pos_history, o.prev_history);
    let cmd = Command::obs_len(env.g1.config().commands.interface);
    let parts = [
        (NominalCommand, cmd, 1, 0.0),
        (BaseAngVel, 3, 1, noise.ang_vel_noise),
        (ProjectedGravity, 3, 1, noise.gravity_noise),
        (JointPosRel, nj, jh, noise.joint_pos_noise),
        (LlPrevActions, nj, ph, 0.0),
        (PrevEeCmdPos, 6, ph, 0.0),
        (PrevHlActions, env.action_dim(), ph, 0.0),
    ];
    let mut offset = 0;
    let mut terms = Vec::with_capacity(parts.len() + 1);
    for (term, dim, history, train_noise) in parts {
        terms.push(term_spec(term, dim, offset, history, train_noise, None));
        offset += dim * history;
    }
    if offset != env.obs_dim() {
        return Err(ExportError::Spec(format!(
            "the HL observation's terms add up to {offset} values, the hierarchy has {}",
            env.obs_dim()
        )));
    }
    let prev = terms.last().expect("seven terms");
    let prev_range = prev.offset..prev.offset + prev.dim * prev.history;
    if env.root().is_none() && prev_range != env.hl_prev_range() {
        return Err(ExportError::Spec(format!(
            "prev_hl_actions at {prev_range:?}, the hierarchy has it at {:?}",
            env.hl_prev_range()
        )));
    }
    Ok(term_major(terms, offset))
}

fn term_spec(
    term: HlTerm,
    dim: usize,
    offset: usize,
    history: usize,
    train_noise: f64,
    from_network: Option<String>,
) -> ObsTermSpec {
    ObsTermSpec::from_info(
        hl_term_info(term),
        dim,
        offset,
        history,
        train_noise,
        from_network,
    )
}

fn term_major(terms: Vec<ObsTermSpec>, width: usize) -> Observation {
    Observation {
        stacking: TERM_MAJOR.into(),
        history: 1,
        history_order: "oldest_first".into(),
        frame_dim: width,
        layout: "obs = the terms in order, term k at offset_k … offset_k + dim_k × history_k: its \
                 history_k frames of dim_k values, oldest first (the newest, built after the step \
                 that just ended, last); after a reset every frame of a history holds the \
                 episode's first frame (for prev_hl_actions: zeros)"
            .into(),
        terms,
    }
}

/// The student's input: `hl` with the force head `head`'s estimate appended.
pub fn student_observation(hl: &Observation, env: &HierEnv, head: &str) -> Observation {
    let term = if env.root().is_some() {
        HlTerm::RootForceEstimate
    } else {
        HlTerm::ForceEstimate
    };
    let dim = env.force_dim();
    let mut terms = hl.terms.clone();
    terms.push(term_spec(
        term,
        dim,
        hl.frame_dim,
        1,
        0.0,
        Some(head.to_string()),
    ));
    term_major(terms, hl.frame_dim + dim)
}

/// The force scale of `env`'s force input (N per unit).
fn force_scale(env: &HierEnv) -> f64 {
    if env.root().is_some() {
        ROOT_FORCE_OBS_SCALE_N
    } else {
        FORCE_OBS_SCALE_N
    }
}

/// The `stage2` entries of `spec`'s two networks: (student, force head).
pub fn network_facts(spec: &Stage2Spec) -> Result<(Stage2Network, Stage2Network)> {
    let (student, head) = (network_name(&spec.policy), force_head_name(&spec.policy));
    let root = spec.env.root().is_some();
    let expert = if root {
        None
    } else {
        Some(ExpertLimits::of(
            &ExpertSpec::named(&spec.policy).map_err(|e| ExportError::Spec(e.to_string()))?,
        ))
    };
    let trained_ranges = if root {
        serde_json::json!({
            "root_forces_world": spec.hier.root.forces,
            "walk_probability": spec.env.g1.config().commands.walk_probability,
        })
    } else {
        serde_json::json!({ "ee_forces_heading": spec.hier.forces })
    };
    let facts = Stage2Network {
        role: if root { "root_policy" } else { "ee_expert" }.into(),
        policy: spec.policy.clone(),
        student,
        force_head: head,
        force_scale_n: force_scale(&spec.env),
        step: Some(STEP_RULE.into()),
        apply: Some(if root {
            ROOT_APPLY_RULE.into()
        } else {
            ee_apply_rule()
        }),
        expert,
        trained_ranges,
    };
    let head_facts = Stage2Network {
        role: "force_head".into(),
        step: None,
        apply: None,
        ..facts.clone()
    };
    Ok((facts, head_facts))
}

/// Checks the two networks' widths against the hierarchy.
pub fn check_widths(spec: &Stage2Spec) -> Result<()> {
    let env = &spec.env;
    let (o, f, a) = (env.obs_dim(), env.force_dim(), env.action_dim());
    let (h, s) = (&spec.force_head, &spec.student);
    if (h.obs_dim(), h.action_dim()) != (o, f) || (s.obs_dim(), s.action_dim()) != (o + f, a) {
        return Err(ExportError::Spec(format!(
            "{}: force head {} → {} and student {} → {}, the hierarchy needs {o} → {f} and {} → {a}",
            spec.source,
            h.obs_dim(),
            h.action_dim(),
            s.obs_dim(),
            s.action_dim(),
            o + f
        )));
    }
    Ok(())
}

/// Per row: `obs` `[n, o]` followed by `extra` `[n, k]`.
pub fn with_estimate(obs: &[f32], extra: &[f32], n: usize) -> Vec<f32> {
    let (o, k) = (obs.len() / n.max(1), extra.len() / n.max(1));
    (0..n)
        .flat_map(|e| {
            obs[e * o..(e + 1) * o]
                .iter()
                .chain(&extra[e * k..(e + 1) * k])
                .copied()
        })
        .collect()
}

/// Reference samples of the force head and the student: `count` HL observations, evenly
/// spaced over a `steps`-step closed loop of the deployed pair in `spec.env` (one environment,
/// the training force schedule); the student's inputs are those rows with the head's outputs
/// appended (same rows, same order).
pub fn samples(spec: &mut Stage2Spec, steps: usize, count: usize) -> Result<(Samples, Samples)> {
    let env = &mut spec.env;
    let mut obs = env.reset().obs.clone();
    let mut rows = Vec::with_capacity(steps);
    for _ in 0..steps {
        let est = spec.force_head.act(&obs)?;
        let action = spec.student.act(&with_estimate(&obs, &est, 1))?;
        let next = env.step(&action)?.obs.clone();
        rows.push(std::mem::replace(&mut obs, next));
    }
    let stride = (steps / count.max(1)).max(1);
    let picked: Vec<usize> = (0..steps).step_by(stride).take(count).collect();
    let inputs: Vec<Vec<f32>> = picked.iter().map(|&k| rows[k].clone()).collect();
    let n = inputs.len();
    let flat = inputs.concat();
    let est = spec.force_head.act(&flat)?;
    let student_in = with_estimate(&flat, &est, n);
    let actions = spec.student.act(&student_in)?;
    let split = |v: &[f32], w: usize| -> Vec<Vec<f32>> {
        v.chunks(w.max(1)).map(<[f32]>::to_vec).collect()
    };
    let drawn_from = format!(
        "closed loop of {} (force head + student) in a one-environment hierarchy (G1Env seed \
         {}, observation noise off, the training force schedule), steps {picked:?}",
        network_name(&spec.policy),
        env.g1.config().seed
    );
    let head = Samples {
        drawn_from: drawn_from.clone(),
        inputs,
        outputs: split(&est, spec.force_head.action_dim()),
    };
    let student = Samples {
        drawn_from,
        inputs: split(&student_in, spec.student.obs_dim()),
        outputs: split(&actions, spec.student.action_dim()),
    };
    Ok((head, student))
}
