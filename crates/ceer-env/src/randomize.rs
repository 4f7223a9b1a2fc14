//! Per-environment domain randomisation, drawn at each reset of that environment only.

use ceer_sim::batch::{Data, MAX_COM_SHIFTS};
use ceer_sim::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// Randomisation ranges (uniform); a range `[a, a]` disables a term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomizeConfig {
    /// Ground friction coefficient.
    pub friction: [f64; 2],
    /// Payload point mass on the torso (kg).
    pub payload_mass: [f64; 2],
    /// Payload offset from the torso origin, per axis (m).
    pub payload_offset: [f64; 2],
    /// Scale of every joint's kp (one draw per env and joint).
    pub kp_scale: [f64; 2],
    /// Scale of every joint's kd.
    pub kd_scale: [f64; 2],
    /// Scale of every joint's armature.
    pub armature_scale: [f64; 2],
    /// Offset added to each joint's default position (rad).
    pub joint_offset: [f64; 2],
    /// Actuation delay in physics substeps (integer range, inclusive; at most `decimation`): the
    /// targets of a new action reach the actuators that many substeps into the policy step.
    pub action_delay: [usize; 2],
    /// Action filter factor α, drawn per episode (`[a, a]`: the env's nominal `action_filter`).
    pub action_filter: [f64; 2],
    /// Half-width of the per-step jitter added to the episode's α (clamped to [0, 1]).
    pub action_filter_jitter: f64,
    /// Shift of the pelvis' and the torso's centre of mass, per axis, in the body frame (m); the
    /// body keeps its mass and its inertia about the centre of mass.
    pub com_shift: [f64; 2],
}

impl Default for RandomizeConfig {
    fn default() -> Self {
        Self {
            friction: [0.3, 1.6],
            payload_mass: [-1.0, 3.0],
            payload_offset: [-0.05, 0.05],
            kp_scale: [0.9, 1.1],
            kd_scale: [0.9, 1.1],
            armature_scale: [0.75, 1.25],
            joint_offset: [-0.01, 0.01],
            action_delay: [0, 4],
            action_filter: [0.8, 1.0],
            action_filter_jitter: 0.025,
            com_shift: [-0.02, 0.02],
        }
    }
}

impl RandomizeConfig {
    /// No randomisation at all (evaluation).
    pub fn none() -> Self {
        Self {
            friction: [1.0, 1.0],
            payload_mass: [0.0, 0.0],
            payload_offset: [0.0, 0.0],
            kp_scale: [1.0, 1.0],
            kd_scale: [1.0, 1.0],
            armature_scale: [1.0, 1.0],
            joint_offset: [0.0, 0.0],
            action_delay: [0, 0],
            action_filter: [1.0, 1.0],
            action_filter_jitter: 0.0,
            com_shift: [0.0, 0.0],
        }
    }
}

/// The drawn parameters of one environment (privileged information for the critic/teacher).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvParams {
    /// Friction.
    pub friction: f64,
    /// Payload mass and offset (x, y, z).
    pub payload: [f64; 4],
    /// kp scale per joint.
    pub kp_scale: Vec<f64>,
    /// kd scale per joint.
    pub kd_scale: Vec<f64>,
    /// Default-position offset per joint.
    pub joint_offset: Vec<f64>,
    /// Actuation delay in physics substeps.
    pub action_delay: usize,
    /// Action filter factor α of this episode (`None`: the env's nominal one).
    pub action_filter: Option<f64>,
    /// Centre-of-mass shift of each of `Data::com_shift_bodies` (the pelvis, the torso), body
    /// frame (m).
    pub com_shift: [[f64; 3]; MAX_COM_SHIFTS],
}

fn draw(rng: &mut SplitMix64, r: [f64; 2]) -> f64 {
    if r[0] == r[1] {
        r[0]
    } else {
        rng.range(r[0], r[1])
    }
}

/// Draws parameters for environment `env`, writes the simulator-side ones (friction, payload,
/// armature scale, centre-of-mass shifts) into `data`, and returns them; kp/kd scales and offsets are applied by the
/// environment when it sets the PD gains and targets.
pub fn randomize_env(
    cfg: &RandomizeConfig,
    rng: &mut SplitMix64,
    data: &mut Data,
    env: usize,
    n_joints: usize,
) -> EnvParams {
    let s = data.stride;
    let friction = draw(rng, cfg.friction);
    data.friction[env] = friction as f32;
    let mass = draw(rng, cfg.payload_mass);
    let offset: [f64; 3] = std::array::from_fn(|_| draw(rng, cfg.payload_offset));
    data.payload_mass[env] = mass as f32;
    for (c, o) in offset.iter().enumerate() {
        data.payload_pos_body[c * s + env] = *o as f32;
    }
    let mut params = EnvParams {
        friction,
        payload: [mass, offset[0], offset[1], offset[2]],
        kp_scale: Vec::with_capacity(n_joints),
        kd_scale: Vec::with_capacity(n_joints),
        joint_offset: Vec::with_capacity(n_joints),
        action_delay: 0,
        action_filter: None,
        com_shift: [[0.0; 3]; MAX_COM_SHIFTS],
    };
    for j in 0..n_joints {
        params.kp_scale.push(draw(rng, cfg.kp_scale));
        params.kd_scale.push(draw(rng, cfg.kd_scale));
        params.joint_offset.push(draw(rng, cfg.joint_offset));
        data.armature_scale[j * s + env] = draw(rng, cfg.armature_scale) as f32;
    }
    let span = cfg.action_delay[1].saturating_sub(cfg.action_delay[0]) + 1;
    params.action_delay = cfg.action_delay[0] + (rng.next_u64() % span as u64) as usize;
    if cfg.action_filter[0] != cfg.action_filter[1] {
        params.action_filter = Some(rng.range(cfg.action_filter[0], cfg.action_filter[1]));
    }
    // Drawn last, so that a config without it keeps every other draw of the stream.
    for (k, shift) in params.com_shift.iter_mut().enumerate() {
        for (c, v) in shift.iter_mut().enumerate() {
            *v = draw(rng, cfg.com_shift);
            data.com_shift_body[(3 * k + c) * s + env] = *v as f32;
        }
    }
    params
}
