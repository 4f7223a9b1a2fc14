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
    /// Weight of the mirror loss ([`crate::symmetry`]; 0: none). Needs an environment with a
    /// mirror ([`crate::VecEnv::mirror`]) and the fused engine.
    pub symmetry_coef: f32,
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
            symmetry_coef: 0.0,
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
    /// Ceiling of the action std (0: none). Above 0, every PPO update ends by projecting each
    /// action dimension's std to at most this value: a policy whose exploration noise grows
    /// learns to rely on it, and its mean action then balances worse than its samples.
    pub max_std: f32,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            actor_hidden: vec![512, 256, 128],
            critic_hidden: vec![512, 256, 128],
            init_noise_std: 1.0,
            std_kind: StdKind::PerAction,
            obs_normalization: false,
            max_std: 0.0,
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

    /// Checks every value against its range; the error names the offending key (`ppo.…`).
    pub fn validate(&self) -> Result<()> {
        self.check()
            .map_err(|e| LearnError::InvalidConfig(e.to_string()))
    }

    /// Like [`TrainConfig::validate`], with the offending key kept apart (for callers that nest
    /// this config under their own key).
    pub fn check(&self) -> std::result::Result<(), FieldError> {
        self.ppo.check().map_err(|e| e.under("ppo"))?;
        self.policy.check().map_err(|e| e.under("policy"))?;
        self.runner.check().map_err(|e| e.under("runner"))?;
        let batch = self.ppo.num_steps_per_env * self.runner.num_envs;
        require(
            batch >= self.ppo.num_mini_batches,
            "ppo.num_mini_batches",
            format!(
                "{} minibatches exceed the batch of {batch} samples (runner.num_envs × \
                 ppo.num_steps_per_env)",
                self.ppo.num_mini_batches
            ),
        )?;
        require(
            batch.is_multiple_of(self.ppo.num_mini_batches),
            "ppo.num_mini_batches",
            format!(
                "{} does not divide the batch of {batch} samples (runner.num_envs × \
                 ppo.num_steps_per_env)",
                self.ppo.num_mini_batches
            ),
        )
    }
}

/// A config value outside its allowed range, named by its dotted key (`ppo.learning_rate`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct FieldError {
    /// Dotted key of the value, relative to the config that was checked.
    pub key: String,
    /// What is wrong with it (the rule and the value).
    pub message: String,
}

impl FieldError {
    /// A violation of `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }

    /// The same error seen from a config that holds this one under `prefix`.
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = format!("{prefix}.{}", self.key);
        self
    }
}

/// `Ok` if `ok`, else a [`FieldError`] for `key`.
pub fn require(
    ok: bool,
    key: &str,
    message: impl Into<String>,
) -> std::result::Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(FieldError::new(key, message))
    }
}

/// `value > 0` and finite.
fn positive(key: &str, value: f64) -> std::result::Result<(), FieldError> {
    require(
        value > 0.0 && value.is_finite(),
        key,
        format!("must be > 0 and finite, got {value}"),
    )
}

/// `value ≥ 0` and finite.
fn non_negative(key: &str, value: f64) -> std::result::Result<(), FieldError> {
    require(
        value >= 0.0 && value.is_finite(),
        key,
        format!("must be ≥ 0 and finite, got {value}"),
    )
}

/// `value ≥ 1`.
fn at_least_one(key: &str, value: usize) -> std::result::Result<(), FieldError> {
    require(value >= 1, key, format!("must be ≥ 1, got {value}"))
}

/// `value` in `[0, 1]`.
fn unit_interval(key: &str, value: f64) -> std::result::Result<(), FieldError> {
    require(
        (0.0..=1.0).contains(&value),
        key,
        format!("must be in [0, 1], got {value}"),
    )
}

/// Every hidden width ≥ 1.
fn widths(key: &str, hidden: &[usize]) -> std::result::Result<(), FieldError> {
    require(
        hidden.iter().all(|&w| w >= 1),
        key,
        format!("every layer width must be ≥ 1, got {hidden:?}"),
    )
}

impl PpoConfig {
    /// Checks every field's range; keys are relative to `[ppo]`.
    pub fn check(&self) -> std::result::Result<(), FieldError> {
        at_least_one("num_steps_per_env", self.num_steps_per_env)?;
        positive("learning_rate", self.learning_rate)?;
        positive("desired_kl", self.desired_kl)?;
        require(
            self.lr_factor >= 1.0 && self.lr_factor.is_finite(),
            "lr_factor",
            format!("must be ≥ 1 and finite, got {}", self.lr_factor),
        )?;
        positive("lr_min", self.lr_min)?;
        positive("lr_max", self.lr_max)?;
        require(
            self.lr_min <= self.lr_max,
            "lr_min",
            format!("{} exceeds lr_max = {}", self.lr_min, self.lr_max),
        )?;
        positive("clip_param", f64::from(self.clip_param))?;
        at_least_one("num_learning_epochs", self.num_learning_epochs)?;
        at_least_one("num_mini_batches", self.num_mini_batches)?;
        unit_interval("gamma", f64::from(self.gamma))?;
        unit_interval("lam", f64::from(self.lam))?;
        positive("max_grad_norm", f64::from(self.max_grad_norm))?;
        non_negative("value_loss_coef", f64::from(self.value_loss_coef))?;
        non_negative("entropy_coef", f64::from(self.entropy_coef))?;
        non_negative("symmetry_coef", f64::from(self.symmetry_coef))?;
        if self.symmetry_coef > 0.0 && self.engine != UpdateEngine::Fused {
            return Err(FieldError::new(
                "symmetry_coef",
                "the mirror loss runs on the fused engine only (engine = \"fused\")".to_string(),
            ));
        }
        positive("adam_epsilon", f64::from(self.adam_epsilon))
    }
}

impl PolicyConfig {
    /// Checks every field's range; keys are relative to `[policy]`.
    pub fn check(&self) -> std::result::Result<(), FieldError> {
        widths("actor_hidden", &self.actor_hidden)?;
        widths("critic_hidden", &self.critic_hidden)?;
        positive("init_noise_std", f64::from(self.init_noise_std))?;
        non_negative("max_std", f64::from(self.max_std))
    }
}

impl RunnerConfig {
    /// Checks every field's range; keys are relative to `[runner]`.
    pub fn check(&self) -> std::result::Result<(), FieldError> {
        at_least_one("num_envs", self.num_envs)?;
        require(!self.device.is_empty(), "device", "must name a backend")
    }
}

impl crate::distill::DistillConfig {
    /// Checks every field's range; keys are relative to `[distill]`. The batch (environments ×
    /// steps) is the caller's to check against `num_mini_batches`.
    pub fn check(&self) -> std::result::Result<(), FieldError> {
        at_least_one("num_steps_per_env", self.num_steps_per_env)?;
        at_least_one("num_learning_epochs", self.num_learning_epochs)?;
        at_least_one("num_mini_batches", self.num_mini_batches)?;
        positive("learning_rate", self.learning_rate)?;
        positive("max_grad_norm", f64::from(self.max_grad_norm))?;
        widths("aux_hidden", &self.aux_hidden)?;
        non_negative("aux_loss_coef", f64::from(self.aux_loss_coef))?;
        if let Some(c) = self.label_clip {
            positive("label_clip", f64::from(c))?;
        }
        at_least_one("aggregate_rollouts", self.aggregate_rollouts)?;
        require(
            (0.0..=1.0).contains(&self.teacher_action_share),
            "teacher_action_share",
            format!("must be in [0, 1], got {}", self.teacher_action_share),
        )?;
        require(
            (0.0..=self.teacher_action_share).contains(&self.teacher_action_share_floor),
            "teacher_action_share_floor",
            format!(
                "must be in [0, teacher_action_share = {}], got {}",
                self.teacher_action_share, self.teacher_action_share_floor
            ),
        )?;
        require(!self.device.is_empty(), "device", "must name a backend")
    }
}
