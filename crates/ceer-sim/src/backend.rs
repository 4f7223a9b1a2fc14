//! The physics-step backend an environment runs on, behind one trait: the CPU step of this crate
//! ([`CpuBackend`]) or another crate's implementation of the same physics (the wgpu backend in
//! `ceer-gpu`). Environments own a `Box<dyn StepBackend>` and never name a concrete backend, so
//! data still flows one way (environment → simulator) and the GPU crate plugs in from above.

use crate::batch::{self, Data, State};
use crate::model::Model;
use crate::step::StepConfig;

/// Why a backend could not step (for the GPU: a lost device, a failed read-back).
#[derive(Debug, thiserror::Error)]
#[error("{backend} physics backend failed: {message}")]
pub struct BackendError {
    /// Backend name.
    pub backend: String,
    /// What went wrong.
    pub message: String,
}

/// Advances a batch of environments by whole physics steps.
pub trait StepBackend: Send + Sync {
    /// Human-readable name, e.g. `cpu` or `wgpu (llvmpipe, Vulkan)`.
    fn name(&self) -> String;

    /// Runs `substeps` steps of `cfg` on `state` with the inputs in `data` (PD targets, gains,
    /// friction, external wrenches, payloads, armature scale), leaving `state` and the step
    /// outputs of `data` (contact forces, non-finite flags) as [`batch::step`] called `substeps`
    /// times would. Kinematics outputs of `data` are not refreshed.
    fn step(
        &mut self,
        model: &Model,
        cfg: &StepConfig,
        state: &mut State,
        data: &mut Data,
        substeps: usize,
    ) -> Result<(), BackendError>;
}

/// The CPU step ([`batch::step`], rayon over lane groups).
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

impl StepBackend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn step(
        &mut self,
        model: &Model,
        cfg: &StepConfig,
        state: &mut State,
        data: &mut Data,
        substeps: usize,
    ) -> Result<(), BackendError> {
        for _ in 0..substeps {
            batch::step(model, cfg, state, data);
        }
        Ok(())
    }
}
