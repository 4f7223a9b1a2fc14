//! What both PPO update engines share, the burn path ([`crate::ppo`]) and the fused CPU path
//! ([`crate::fused`]): the Gaussian log-density constant, rsl_rl's adaptive-KL learning-rate rule
//! and the statistics of one update. Both engines depend on this module and the burn path on the
//! fused one, never the other way round.

use serde::{Deserialize, Serialize};

use crate::config::PpoConfig;

/// `½·ln(2π)`.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// rsl_rl's adaptive-KL rule: `lr/f` if `kl > 2·kl*`, `lr·f` if `0 < kl < kl*/2`, clamped to `[min, max]`.
pub fn adapt_learning_rate(lr: f64, kl: f64, cfg: &PpoConfig) -> f64 {
    if kl > 2.0 * cfg.desired_kl {
        (lr / cfg.lr_factor).max(cfg.lr_min)
    } else if kl < cfg.desired_kl / 2.0 && kl > 0.0 {
        (lr * cfg.lr_factor).min(cfg.lr_max)
    } else {
        lr
    }
}

/// Means of the per-minibatch losses of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Surrogate loss.
    pub surrogate_loss: f32,
    /// Value loss.
    pub value_loss: f32,
    /// Policy entropy.
    pub entropy: f32,
    /// KL(old ‖ new) before each step.
    pub kl: f32,
    /// The weighted mirror loss ([`crate::symmetry`]; 0 without one).
    #[serde(default)]
    pub symmetry_loss: f32,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// Minibatch steps skipped because their loss or gradient was not finite (the weights and
    /// the optimiser state are left as they were; the loss means exclude them).
    pub skipped_steps: u32,
}

impl UpdateStats {
    /// Whether every loss term is finite.
    pub fn is_finite(&self) -> bool {
        self.surrogate_loss.is_finite()
            && self.value_loss.is_finite()
            && self.entropy.is_finite()
            && self.kl.is_finite()
    }
}
