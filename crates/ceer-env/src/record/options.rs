//! The settings of a [`super::Recorder`] and their validation.

use serde::{Deserialize, Serialize};

use super::RecordError;

/// When the collision geometry is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum GeometryMode {
    /// With every frame (robust to seeking and to panels opened late; compresses to little).
    #[default]
    EveryFrame,
    /// Once, with the first frame (entities with lifetime 0 stay until replaced).
    Once,
}

/// Options of a [`Recorder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordOptions {
    /// Write a frame on every `every`-th call of [`Recorder::record_step`] (1 = every call; with
    /// one call per physics step and 4 substeps per policy step, 4 = the policy rate).
    pub every: usize,
    /// When the collision geometry is written.
    pub geometry: GeometryMode,
    /// Arrow length per newton of force (m/N).
    pub force_scale: f64,
    /// Arrow length per newton-metre of pure torque (m/(N·m)).
    pub torque_scale: f64,
    /// Forces and torques below this magnitude are not drawn (N or N·m).
    pub min_magnitude: f64,
    /// Height of the ground plane's top face (m); `None` draws no ground.
    pub ground_height: Option<f64>,
    /// Half the side length of the square ground plane (m).
    pub ground_half_size: f64,
    /// Compress chunks with zstd (Foxglove reads zstd, lz4 and uncompressed files).
    pub compress: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            every: 1,
            geometry: GeometryMode::EveryFrame,
            force_scale: 0.01,
            torque_scale: 0.05,
            min_magnitude: 1e-6,
            ground_height: Some(0.0),
            ground_half_size: 5.0,
            compress: true,
        }
    }
}

/// Checks every option's range.
pub(super) fn validate_options(o: &RecordOptions) -> Result<(), RecordError> {
    let bad = |m: String| Err(RecordError::InvalidOption(m));
    if o.every == 0 {
        return bad("every must be at least 1".into());
    }
    for (name, v) in [
        ("force_scale", o.force_scale),
        ("torque_scale", o.torque_scale),
        ("min_magnitude", o.min_magnitude),
        ("ground_half_size", o.ground_half_size),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(format!("{name} = {v} must be finite and non-negative"));
        }
    }
    if let Some(h) = o.ground_height
        && !h.is_finite()
    {
        return bad(format!("ground_height = {h} must be finite"));
    }
    Ok(())
}
