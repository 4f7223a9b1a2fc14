//! The policy as evaluation sees it: one environment step's observations in, one action per
//! environment out. Learned policies (`ceer_learn::deterministic::DeterministicPolicy`) enter
//! through [`FnPolicy`]; the PD-only baseline is [`ZeroAction`].

use crate::env::EnvStep;

/// A policy failed to produce actions.
#[derive(Debug, thiserror::Error)]
#[error("policy `{policy}`: {message}")]
pub struct PolicyError {
    /// Policy name.
    pub policy: String,
    /// What went wrong.
    pub message: String,
}

/// A deterministic controller of a [`crate::env::G1Env`] batch.
pub trait EnvPolicy {
    /// Short name for reports.
    fn name(&self) -> String;

    /// Actions `[num_envs, action_dim]` (row-major, the env's action units) for the
    /// observations of the last step (`step.obs` for a proprioceptive student,
    /// `step.critic_obs` for a privileged teacher).
    fn act(&mut self, step: &EnvStep, num_envs: usize) -> Result<Vec<f32>, PolicyError>;
}

/// The zero action: joint targets at the default pose with the environment's PD gains (the
/// paper's PD-only baseline).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ZeroAction {
    /// Action width (number of joints).
    pub action_dim: usize,
}

impl EnvPolicy for ZeroAction {
    fn name(&self) -> String {
        "pd-only (zero action)".into()
    }

    fn act(&mut self, _step: &EnvStep, num_envs: usize) -> Result<Vec<f32>, PolicyError> {
        Ok(vec![0.0; num_envs * self.action_dim])
    }
}

/// Which observation of an environment step a policy reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum PolicyInput {
    /// The deployable actor observation (`EnvStep::obs`): a student.
    #[default]
    Actor,
    /// The privileged observation (`EnvStep::critic_obs`): a teacher.
    Privileged,
}

/// A named closure of the observations `[num_envs, obs_dim]` it reads (e.g. a learned policy's
/// mean action).
pub struct FnPolicy<F> {
    /// Name for reports.
    pub name: String,
    /// Which observation the closure receives.
    pub input: PolicyInput,
    /// Observations → actions; an error message on failure.
    pub f: F,
}

impl<F: FnMut(&[f32]) -> Result<Vec<f32>, String>> EnvPolicy for FnPolicy<F> {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn act(&mut self, step: &EnvStep, _num_envs: usize) -> Result<Vec<f32>, PolicyError> {
        let obs = match self.input {
            PolicyInput::Actor => &step.obs,
            PolicyInput::Privileged => &step.critic_obs,
        };
        (self.f)(obs).map_err(|message| PolicyError {
            policy: self.name.clone(),
            message,
        })
    }
}
