//! Typed configuration (TOML-loadable, every field defaulted to rsl_rl's value).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{LearnError, Result};

/// Learning-rate schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// rsl_rl's adaptive-KL rule: lr ÷ factor when KL > 2·desired, × factor when KL < desired/2.
    Adaptive,
    /// Constant learning rate.
    Fixed,
}

/// Which implementation runs the PPO update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpdateEngine {
    /// burn autodiff on `runner.device` (any backend).
    Burn,
    /// The hand-fused CPU update ([`crate::fused`]): the same computation, several times faster
    /// on CPU; the burn model stays the model of record.
    #[default]
    Fused,
}

/// PPO hyperparameters (defaults = rsl_rl's `PPO` defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Rollout length per environment and iteration.
    pub num_steps_per_env: usize,
    /// Initial (or fixed) Adam learning rate.
    pub learning_rate: f64,
    /// Learning-rate schedule.
    pub schedule: LrSchedule,
    /// Target KL of the adaptive schedule.
    pub desired_kl: f64,
    /// Multiplicative lr step of the adaptive schedule.
    pub lr_factor: f64,
    /// Lower lr bound of the adaptive schedule.
    pub lr_min: f64,
    /// Upper lr bound of the adaptive schedule.
    pub lr_max: f64,
    /// PPO ratio clip ε (also the value-clip range).
    pub clip_param: f32,
    /// Passes over the rollout per update.
    pub num_learning_epochs: usize,
    /// Minibatches per epoch.
    pub num_mini_batches: usize,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ.
    pub lam: f32,
    /// Global gradient-norm clip, applied separately to actor and critic as rsl_rl does.
    pub max_grad_norm: f32,
    /// Weight of the value loss.
    pub value_loss_coef: f32,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Clip the value loss around the rollout values.
    pub use_clipped_value_loss: bool,
    /// Normalise advantages over the whole rollout.
    pub normalize_advantage: bool,
    /// Adam ε (PyTorch's default 1e-8; burn's own default is 1e-5).
    pub adam_epsilon: f32,
    /// Implementation of the update (`"fused"` CPU kernels or `"burn"` autodiff).
    pub engine: UpdateEngine,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            num_steps_per_env: 24,
            learning_rate: 1e-3,
            schedule: LrSchedule::Adaptive,
            desired_kl: 0.01,
            lr_factor: 1.5,
            lr_min: 1e-5,
            lr_max: 1e-2,
            clip_param: 0.2,
            num_learning_epochs: 5,
            num_mini_batches: 4,
            gamma: 0.99,
            lam: 0.95,
            max_grad_norm: 1.0,
            value_loss_coef: 1.0,
            entropy_coef: 0.01,
            use_clipped_value_loss: true,
            normalize_advantage: true,
            adam_epsilon: 1e-8,
            engine: UpdateEngine::Fused,
        }
    }
}

/// How the Gaussian policy's state-independent log-std is parameterised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StdKind {
    /// One log-std shared by all action dimensions.
    Scalar,
    /// One log-std per action dimension.
    PerAction,
}

/// Actor-critic network shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyConfig {
    /// Hidden layer widths of the actor (ELU between layers).
    pub actor_hidden: Vec<usize>,
    /// Hidden layer widths of the critic.
    pub critic_hidden: Vec<usize>,
    /// Initial action standard deviation.
    pub init_noise_std: f32,
    /// Scalar or per-action log-std.
    pub std_kind: StdKind,
    /// Empirical (running mean/var) normalisation of actor and critic observations.
    pub obs_normalization: bool,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![512, 256, 128],
            critic_hidden: vec![512, 256, 128],
            init_noise_std: 1.0,
            std_kind: StdKind::PerAction,
            obs_normalization: false,
        }
    }
}

/// Training-loop settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunnerConfig {
    /// Number of parallel environments.
    pub num_envs: usize,
    /// Master seed (network init, sampling, minibatch order, environment resets).
    pub seed: u64,
    /// Write a checkpoint every this many iterations (and at the end); 0 = only at the end.
    pub save_interval: usize,
    /// Episodes of the final deterministic evaluation.
    pub eval_episodes: usize,
    /// Start every environment at a random point of its episode (rsl_rl's `init_at_random_ep_len`).
    pub init_at_random_ep_len: bool,
    /// Compute backend: `ndarray` or `flex` (if compiled in).
    pub device: String,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self {
            num_envs: 4096,
            seed: 0,
            save_interval: 50,
            eval_episodes: 20,
            init_at_random_ep_len: true,
            device: "ndarray".into(),
        }
    }
}

/// Everything a PPO run needs: `[ppo]`, `[policy]` and `[runner]` tables of one TOML file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// PPO hyperparameters.
    pub ppo: PpoConfig,
    /// Network shape.
    pub policy: PolicyConfig,
    /// Loop settings.
    pub runner: RunnerConfig,
}

impl TrainConfig {
    /// Parses TOML text; `origin` names the source in error messages.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self> {
        let cfg: Self = toml::from_str(text).map_err(|e| LearnError::Config {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a TOML file.
    pub fn from_toml_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
        Self::from_toml_str(&text, path)
    }

    /// Serialises to TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("TrainConfig is always serialisable")
    }

    /// Checks values that serde cannot.
    pub fn validate(&self) -> Result<()> {
        let p = &self.ppo;
        let batch = p.num_steps_per_env * self.runner.num_envs;
        let check = |ok: bool, msg: &str| {
            if ok {
                Ok(())
            } else {
                Err(LearnError::InvalidConfig(msg.to_string()))
            }
        };
        check(p.num_steps_per_env > 0, "ppo.num_steps_per_env must be > 0")?;
        check(self.runner.num_envs > 0, "runner.num_envs must be > 0")?;
        check(p.num_mini_batches > 0, "ppo.num_mini_batches must be > 0")?;
        check(
            batch.is_multiple_of(p.num_mini_batches),
            "num_envs × num_steps_per_env must be divisible by ppo.num_mini_batches",
        )?;
        check(p.learning_rate > 0.0, "ppo.learning_rate must be > 0")?;
        check(p.lr_min <= p.lr_max, "ppo.lr_min must be <= ppo.lr_max")?;
        check(
            self.policy.init_noise_std > 0.0,
            "policy.init_noise_std must be > 0",
        )?;
        Ok(())
    }
}
