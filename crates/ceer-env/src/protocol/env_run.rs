//! The stiffness protocol run through a [`G1Env`] itself: the policy sees exactly the
//! observations of training (the env's terms, history, noise, previous action) and its actions go
//! through the env's action map (scale, filter, delay, limits) and physics backend
//! ([`ceer_sim::StepBackend`], so the protocol also runs on wgpu).
//!
//! One environment per trial plus the nominal (baseline) one, the last. The env's automatic
//! resets are off (a fall is latched here, not reset), every command is held at the nominal
//! standing command, and the training perturbation scheduler is off; the trial's force, fixed in
//! the pelvis frame, is rotated into the world and set on the hand link (at its EE point) before
//! every policy step. The timeline ([`EvalTiming`]) is counted in policy steps: settle, ramp,
//! hold, the last `measure_s` averaged. Measurements and statistics are those of
//! [`super::run_stiffness_protocol`].

use ceer_sim::BaseKind;

use super::run::{Run, nominal_command};
use super::samples::Samples;
use super::{
    EePoint, EvalTiming, Hand, Hands, ProtocolConfig, ProtocolError, StiffnessReport, eval_trials,
};
use crate::env::{EnvConfig, EnvStep, G1Env};
use crate::policy::EnvPolicy;
use crate::randomize::RandomizeConfig;

/// The environment settings of a protocol run derived from a training config: one environment
/// per trial plus the baseline, no randomisation, no observation noise, no training pushes
/// (everything else, including the action filter and the physics, as trained).
pub fn protocol_env_config(train: &EnvConfig, cfg: &ProtocolConfig) -> EnvConfig {
    let mut env = train.clone();
    env.num_envs = super::protocol_envs(cfg);
    env.randomize = RandomizeConfig::none();
    env.obs.noise.clear();
    env.perturb = false;
    env
}

/// Turns `env` into an evaluation batch: no automatic resets, every command held at the nominal
/// standing command, no training perturbations.
pub fn prepare_for_protocol(env: &mut G1Env) {
    env.set_auto_reset(false);
    env.freeze_commands_at_nominal();
    env.cfg.perturb = false;
}

/// Runs the stiffness protocol on `env` (`12 × magnitudes + 1` environments) driven by `policy`.
/// `cfg.step` and `cfg.policy_decimation` are replaced by the env's own physics settings in the
/// report. The env is left prepared for evaluation ([`prepare_for_protocol`]) and reset.
pub fn run_env_stiffness_protocol(
    env: &mut G1Env,
    policy: &mut dyn EnvPolicy,
    cfg: &ProtocolConfig,
) -> Result<StiffnessReport, ProtocolError> {
    run_env_stiffness_protocol_observed(env, policy, cfg, &mut |_, _| {})
}

/// [`run_env_stiffness_protocol`] with `on_step(k, step)` called after every policy step `k`
/// with the env's outputs (observations, flags).
pub fn run_env_stiffness_protocol_observed(
    env: &mut G1Env,
    policy: &mut dyn EnvPolicy,
    cfg: &ProtocolConfig,
    on_step: &mut dyn FnMut(usize, &EnvStep),
) -> Result<StiffnessReport, ProtocolError> {
    let trials = eval_trials(&cfg.perturbation.magnitudes_n);
    let n = trials.len() + 1;
    if env.num_envs() != n {
        return Err(ProtocolError::InvalidConfig(format!(
            "the environment has {} environments, the protocol needs {n} ({} trials + 1 baseline)",
            env.num_envs(),
            trials.len()
        )));
    }
    let model = env.model.clone();
    if model.base != BaseKind::Floating {
        return Err(ProtocolError::InvalidConfig(
            "the environment protocol needs a floating base".into(),
        ));
    }
    let timing = EvalTiming::new(&cfg.perturbation, env.policy_dt())?;
    let ee = Hands {
        left: EePoint::resolve(&model, Hand::Left)?,
        right: EePoint::resolve(&model, Hand::Right)?,
    };
    prepare_for_protocol(env);
    let pose = env.default_pose().to_vec();
    let command = nominal_command(&model, &pose, &ee);
    let commands = vec![command; n];
    let mut run_cfg = cfg.clone();
    run_cfg.step = env.cfg.physics.clone();
    run_cfg.policy_decimation = env.cfg.decimation;
    let run = Run {
        model: &model,
        cfg: &run_cfg,
        timing,
        trials: &trials,
        ee: &ee,
        commands: &commands,
    };
    let mut samples = Samples::new(n, model.n_joints());
    let mut actions = policy.act(env.reset(), n)?;
    for k in 0..timing.total_steps() {
        run.apply_forces(k, &env.state, &mut env.data);
        let out = env.try_step(&actions)?;
        on_step(k, out);
        for (fell, t) in samples.fell.iter_mut().zip(&out.terminated) {
            *fell |= *t;
        }
        if k + 1 < timing.total_steps() {
            actions = policy.act(out, n)?;
        }
        run.check_falls(&env.state, &env.data, &mut samples.fell);
        let measured = timing.is_measured(k);
        if measured || timing.is_pre_ramp(k) {
            samples.add(measured, &env.state, &env.data, &ee, run.baseline_env());
        }
    }
    Ok(run.report(policy.name(), None, &env.data, &command, &pose, &samples))
}
