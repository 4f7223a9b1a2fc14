//! What the protocol evaluates: the [`Controller`] interface (called at the policy rate with the
//! nominal [`EeRootCommand`]), the [`StepObserver`] hook after every physics step, and the
//! PD-only [`PdController`].

use ceer_sim::batch::{Data, State};
use ceer_sim::{Model, g1};
use serde::{Deserialize, Serialize};

use super::{ControllerError, EvalTrial, Hands};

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
