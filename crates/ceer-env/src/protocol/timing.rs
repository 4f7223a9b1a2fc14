//! The protocol's force profile and timeline. Time runs in physics steps from the start of the
//! run: a settle period without force, the linear ramp, then the hold; the measurement window is
//! the last `measure_s` of the hold. [`force_scale_at`] is the profile as a pure function of time
//! and [`EvalTiming::force_scale`] its per-step form.

use serde::{Deserialize, Serialize};

use super::EvalPerturbationConfig;
use crate::perturbation::PerturbationError;

/// Fraction of the full force at time `t_s` after the start of the ramp: 0 before it, `t / ramp`
/// during it, 1 during the hold (`ramp ≤ t ≤ ramp + hold`), 0 after.
pub fn force_scale_at(t_s: f64, ramp_s: f64, hold_s: f64) -> f64 {
    if t_s <= 0.0 || t_s > ramp_s + hold_s {
        0.0
    } else if t_s < ramp_s {
        t_s / ramp_s
    } else {
        1.0
    }
}

/// The protocol's timeline in physics steps (0-based, from the start of the run).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvalTiming {
    /// Steps without force.
    pub settle_steps: usize,
    /// Ramp steps.
    pub ramp_steps: usize,
    /// Hold steps.
    pub hold_steps: usize,
    /// Measurement steps (the last of the hold).
    pub measure_steps: usize,
}

impl EvalTiming {
    /// The timeline of `cfg` at physics step `dt_s`; every duration must be a whole number of
    /// steps (to 1e-6), the ramp at least one step and the window no longer than the settle period
    /// or the hold.
    pub fn new(cfg: &EvalPerturbationConfig, dt_s: f64) -> Result<Self, PerturbationError> {
        let steps = |name: &str, t: f64| {
            let n = t / dt_s;
            if !(n.is_finite() && n >= 0.0 && (n - n.round()).abs() < 1e-6) {
                return Err(PerturbationError::InvalidConfig(format!(
                    "{name} = {t} s is not a whole number of {dt_s} s steps"
                )));
            }
            Ok(n.round() as usize)
        };
        let t = Self {
            settle_steps: steps("settle_s", cfg.settle_s)?,
            ramp_steps: steps("ramp_s", cfg.ramp_s)?,
            hold_steps: steps("hold_s", cfg.hold_s)?,
            measure_steps: steps("measure_s", cfg.measure_s)?,
        };
        if t.ramp_steps == 0 || t.measure_steps == 0 {
            return Err(PerturbationError::InvalidConfig(
                "ramp_s and measure_s must be at least one step".into(),
            ));
        }
        if t.measure_steps > t.hold_steps || t.measure_steps > t.settle_steps {
            return Err(PerturbationError::InvalidConfig(
                "measure_s must not exceed hold_s or settle_s".into(),
            ));
        }
        Ok(t)
    }

    /// Total steps of a run (settle + ramp + hold).
    pub fn total_steps(&self) -> usize {
        self.settle_steps + self.ramp_steps + self.hold_steps
    }

    /// Fraction of the full force applied during physics step `step`: the value of
    /// [`force_scale_at`] at the end of the step, `(step − settle + 1) / ramp` on the ramp (full
    /// force on its last step), 1 in the hold, 0 before and after.
    pub fn force_scale(&self, step: usize) -> f64 {
        let ramp_end = self.settle_steps + self.ramp_steps;
        if step < self.settle_steps || step >= self.total_steps() {
            0.0
        } else if step < ramp_end {
            (step + 1 - self.settle_steps) as f64 / self.ramp_steps as f64
        } else {
            1.0
        }
    }

    /// Whether the state after physics step `step` is in the measurement window.
    pub fn is_measured(&self, step: usize) -> bool {
        step >= self.total_steps() - self.measure_steps && step < self.total_steps()
    }

    /// Whether the state after physics step `step` is in the pre-ramp window (the last
    /// `measure_steps` of the settle period), used for the unperturbed nominal error.
    pub fn is_pre_ramp(&self, step: usize) -> bool {
        step + self.measure_steps >= self.settle_steps && step < self.settle_steps
    }
}
