//! The deterministic (mean-action) policy every inference path uses: evaluation protocols,
//! tracking and survival episodes, [`crate::runner::evaluate_policy`], and distillation's teacher
//! labels and student rollouts.
//!
//! It is a host copy of the actor's mean network ([`DenseMlp`], the fused engine's forward pass)
//! behind the observation normaliser the policy was trained with (if any): `act(obs) = μ(norm(obs))`.

use crate::error::{LearnError, Result};
use crate::fused::DenseMlp;
use crate::fused::mlp::Activations;
use crate::fused::mlp_from_burn;
use crate::normalizer::RunningNorm;
use crate::policy::ActorCritic;

/// The mean action of a trained actor with its observation normaliser.
#[derive(Debug, Clone)]
pub struct DeterministicPolicy {
    /// The actor's mean network.
    pub mean: DenseMlp,
    /// The normaliser applied to raw observations first (`None`: raw inputs).
    pub obs_norm: Option<RunningNorm>,
    acts: Activations,
}

impl DeterministicPolicy {
    /// The mean action of `model`'s actor behind `obs_norm`; an error when the normaliser's width
    /// is not the actor's input width.
    pub fn new(model: &ActorCritic, obs_norm: Option<RunningNorm>) -> Result<Self> {
        Self::from_mlp(mlp_from_burn(&model.actor.mlp), obs_norm)
    }

    /// The same from a host network.
    pub fn from_mlp(mean: DenseMlp, obs_norm: Option<RunningNorm>) -> Result<Self> {
        if let Some(norm) = &obs_norm
            && norm.dim() != mean.input_dim()
        {
            return Err(LearnError::Env(format!(
                "observation normaliser has {} features, the actor takes {}",
                norm.dim(),
                mean.input_dim()
            )));
        }
        Ok(Self {
            mean,
            obs_norm,
            acts: Activations::default(),
        })
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.mean.input_dim()
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.mean.output_dim()
    }

    /// Mean actions `[n, action_dim]` of raw observations `[n, obs_dim]` (row-major); an error
    /// when `obs` is not a whole number of rows.
    pub fn act(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        let d = self.obs_dim();
        if obs.is_empty() || !obs.len().is_multiple_of(d) {
            return Err(LearnError::Env(format!(
                "{} observation values are not rows of the policy's width {d}",
                obs.len()
            )));
        }
        let batch = obs.len() / d;
        match &self.obs_norm {
            Some(norm) => {
                let mut x = obs.to_vec();
                norm.normalize(&mut x);
                self.mean.forward(&x, batch, &mut self.acts);
            }
            None => self.mean.forward(obs, batch, &mut self.acts),
        }
        Ok(self.acts.output().to_vec())
    }
}
