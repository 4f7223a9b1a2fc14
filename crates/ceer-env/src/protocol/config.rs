//! The settings of a protocol run.

use ceer_sim::step::StepConfig;
use serde::{Deserialize, Serialize};

use super::EvalPerturbationConfig;

/// Settings of a protocol run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProtocolConfig {
    /// Trial magnitudes and timing.
    pub perturbation: EvalPerturbationConfig,
    /// Physics steps per policy step (4 → 50 Hz at dt = 5 ms).
    pub policy_decimation: usize,
    /// Physics settings.
    pub step: StepConfig,
    /// Ground plane offset used with a fixed base (m), far below so that no contact acts.
    pub fixed_base_ground_offset_m: f64,
    /// Free base: a pelvis lower than this counts as a fall (m).
    pub fall_height_m: f64,
    /// Free base: a pelvis tilt above this counts as a fall (degrees).
    pub fall_tilt_deg: f64,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            perturbation: EvalPerturbationConfig::default(),
            policy_decimation: 4,
            step: StepConfig::default(),
            fixed_base_ground_offset_m: -10.0,
            fall_height_m: 0.5,
            fall_tilt_deg: 60.0,
        }
    }
}
