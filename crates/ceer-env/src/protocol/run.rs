//! A protocol run of any [`Controller`] on a batched simulation: one environment per trial plus
//! the baseline, the controller at the policy rate, the trial forces and physics at every step.
//! The physics steps through a [`StepBackend`] (the CPU batch by default, or the wgpu kernels), as
//! the environments do.

use ceer_sim::batch::{self, Data, State};
use ceer_sim::dynamics::{self, Workspace};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, CpuBackend, Model, StepBackend, g1, scenario};
use glam::DVec3;

use super::analytic::{identity_base, v3};
use super::frames::base_rot;
use super::samples::Samples;
use super::{
    ControlInput, Controller, EePoint, EeRootCommand, EvalTiming, EvalTrial, Hand, HandCommand,
    Hands, ProtocolConfig, ProtocolError, StepObserver, StepView, StiffnessReport, eval_trials,
};
use crate::geometry::mat3;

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
    run_stiffness_protocol_on(controller, model, cfg, observer, &mut CpuBackend)
}

/// The number of environments a protocol run of `cfg` simulates (one per trial, plus the
/// baseline): what a physics backend must be built for.
pub fn protocol_envs(cfg: &ProtocolConfig) -> usize {
    eval_trials(&cfg.perturbation.magnitudes_n).len() + 1
}

/// [`run_stiffness_protocol_observed`] with the physics on `backend` (built for `model` and
/// [`protocol_envs`] environments).
pub fn run_stiffness_protocol_on(
    controller: &mut dyn Controller,
    model: &Model,
    cfg: &ProtocolConfig,
    observer: &mut dyn StepObserver,
    backend: &mut dyn StepBackend,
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
    let samples = run.simulate(controller, observer, backend, &mut state, &mut data)?;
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
pub(super) fn nominal_command(model: &Model, pose: &[f64], ee: &Hands<EePoint>) -> EeRootCommand {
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
pub(super) struct Run<'a> {
    pub(super) model: &'a Model,
    pub(super) cfg: &'a ProtocolConfig,
    pub(super) timing: EvalTiming,
    pub(super) trials: &'a [EvalTrial],
    pub(super) ee: &'a Hands<EePoint>,
    pub(super) commands: &'a [EeRootCommand],
}

impl Run<'_> {
    pub(super) fn n_envs(&self) -> usize {
        self.trials.len() + 1
    }

    pub(super) fn baseline_env(&self) -> usize {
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
        backend: &mut dyn StepBackend,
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
            backend.step(self.model, &step_cfg, state, data, 1)?;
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
    pub(super) fn apply_forces(&self, k: usize, state: &State, data: &mut Data) {
        let scale = self.timing.force_scale(k);
        for (env, trial) in self.trials.iter().enumerate() {
            let rot_root_world = mat3(&base_rot(state, env));
            let force_root = DVec3::from(trial.force_root()) * scale;
            let force_world = (rot_root_world * force_root).to_array().map(|f| f as f32);
            let p = self.ee.get(trial.hand);
            data.set_external_force(env, p.body, force_world, p.offset.map(|x| x as f32));
        }
    }

    /// Latches falls (free base) and divergence per environment.
    pub(super) fn check_falls(&self, state: &State, data: &Data, fell: &mut [bool]) {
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
}
