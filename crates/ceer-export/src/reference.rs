//! `reference_io.json`: per network, input/output samples drawn from real environment
//! observations, and a closed-loop trace (obs, action) of the backbone in `G1Env` with a fixed
//! seed, which `verify` replays with the bundle's weights.

use std::collections::BTreeMap;

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::reach::ARM_DOF;
use ceer_learn::DeterministicPolicy;
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// The file's format tag.
pub const FORMAT: &str = "ceer-reference-io/1";

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferenceIo {
    /// [`FORMAT`].
    pub format: String,
    /// Samples per network.
    pub networks: BTreeMap<String, Samples>,
    /// The backbone's closed-loop trace.
    pub closed_loop: Trace,
}

/// Input rows and the training model's outputs on them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Samples {
    /// Where the inputs come from.
    pub drawn_from: String,
    /// Inputs `[n][D]` (raw observations).
    pub inputs: Vec<Vec<f32>>,
    /// The training model's outputs `[n][A]`.
    pub outputs: Vec<Vec<f32>>,
}

/// A closed-loop run of one network in one environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// The network that acted.
    pub network: String,
    /// The environment (one env, its seed, every setting), as `G1Env::new` takes it.
    pub env_config: EnvConfig,
    /// Policy steps.
    pub steps: usize,
    /// Observation before each step `[steps][D]`.
    pub obs: Vec<Vec<f32>>,
    /// Action of each step `[steps][A]`.
    pub action: Vec<Vec<f32>>,
    /// Steps at which the episode ended (fall or time-out; the env then resets itself).
    pub episode_ends: Vec<usize>,
    /// With the arm feed-forward, `steps + 1` entries: the sent hand command and the IK's
    /// solution after the reset (entry 0) and after each step (entry k + 1 after step k); empty
    /// without it. `verify` replays the IK from the manifest alone against these.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub arm_ik: Vec<ArmIkStep>,
}

/// The arm feed-forward's input and output at one instant (left hand / arm first).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmIkStep {
    /// The sent hand positions (heading frame, m).
    pub hand_pos: [[f64; 3]; 2],
    /// The sent hand orientations (heading frame, w x y z).
    pub hand_quat: [[f64; 4]; 2],
    /// The IK solution (rad), in `arm_feedforward.joints` order.
    pub q: [[f64; ARM_DOF]; 2],
    /// The gravity compensation's offsets (rad, same order), with
    /// `arm_feedforward.gravity_compensation`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity_dq: Option<[[f64; ARM_DOF]; 2]>,
}

fn arm_ik_step(env: &G1Env) -> Option<ArmIkStep> {
    let q = env.arm_feedforward_q(0)?;
    let c = env.sent_command(0);
    Some(ArmIkStep {
        hand_pos: c.hand_pos,
        hand_quat: c.hand_quat,
        q,
        gravity_dq: env.arm_gravity_offset(0),
    })
}

/// Runs `policy` in a one-environment `G1Env` of `env_config` (its `num_envs` set to 1) for
/// `steps` policy steps from a reset.
pub fn closed_loop(
    network: &str,
    policy: &mut DeterministicPolicy,
    env_config: &EnvConfig,
    steps: usize,
) -> Result<Trace> {
    let mut cfg = env_config.clone();
    cfg.num_envs = 1;
    let mut env = G1Env::new(cfg.clone())?;
    let mut obs = env.reset().obs.clone();
    let mut trace = Trace {
        network: network.into(),
        env_config: cfg,
        steps,
        obs: Vec::with_capacity(steps),
        action: Vec::with_capacity(steps),
        episode_ends: Vec::new(),
        arm_ik: arm_ik_step(&env).into_iter().collect(),
    };
    for k in 0..steps {
        let action = policy.act(&obs)?;
        let out = env.try_step(&action)?;
        if out.terminated[0] || out.truncated[0] {
            trace.episode_ends.push(k);
        }
        trace.obs.push(std::mem::replace(&mut obs, out.obs.clone()));
        trace.action.push(action);
        trace.arm_ik.extend(arm_ik_step(&env));
    }
    Ok(trace)
}

/// `count` rows of the trace's observations, evenly spaced, with `policy`'s outputs on them
/// (one batch).
pub fn samples_from_trace(
    trace: &Trace,
    policy: &mut DeterministicPolicy,
    count: usize,
) -> Result<Samples> {
    let stride = (trace.steps / count.max(1)).max(1);
    let picked: Vec<usize> = (0..trace.steps).step_by(stride).take(count).collect();
    let inputs: Vec<Vec<f32>> = picked.iter().map(|&k| trace.obs[k].clone()).collect();
    let flat: Vec<f32> = inputs.concat();
    let a = policy.action_dim();
    let outputs = policy.act(&flat)?.chunks(a).map(<[f32]>::to_vec).collect();
    Ok(Samples {
        drawn_from: format!(
            "closed-loop trace of '{}' (G1Env seed {}), steps {picked:?}",
            trace.network, trace.env_config.seed
        ),
        inputs,
        outputs,
    })
}
