//! [`GpuBackend`]: the wgpu step behind `ceer_sim::StepBackend`, so an environment that owns a
//! `Box<dyn StepBackend>` runs its substeps on the GPU without naming this crate.
//!
//! The trait's contract is `batch::step`'s: the host `State` is authoritative on every call (the
//! environment resets and perturbs it between policy steps), so each call uploads the state and
//! the inputs once, runs the substeps in one submit and reads state, contact forces and
//! non-finite flags back once.

use ceer_sim::step::StepConfig;
use ceer_sim::{BackendError, Data, Model, State, StepBackend};

use crate::{GpuContext, GpuError, GpuSim};

/// The wgpu physics step as a `ceer_sim::StepBackend`.
#[derive(Debug)]
pub struct GpuBackend {
    sim: GpuSim,
    n_bodies: usize,
    n_joints: usize,
    cfg: Option<StepConfig>,
}

impl GpuBackend {
    /// A backend for `n_envs` environments of `model` (compiles the kernels).
    pub fn new(ctx: &GpuContext, model: &Model, n_envs: usize) -> Result<Self, GpuError> {
        Ok(Self::from_sim(GpuSim::new(ctx, model, n_envs)?, model))
    }

    /// Wraps a simulator built for `model`.
    pub fn from_sim(sim: GpuSim, model: &Model) -> Self {
        Self {
            sim,
            n_bodies: model.n_bodies(),
            n_joints: model.n_joints(),
            cfg: None,
        }
    }

    /// The simulator (kernel choice, benchmarks).
    pub fn sim(&self) -> &GpuSim {
        &self.sim
    }

    fn fail(&self, message: String) -> BackendError {
        BackendError {
            backend: self.name(),
            message,
        }
    }
}

impl StepBackend for GpuBackend {
    fn name(&self) -> String {
        let ctx = self.sim.context();
        format!("wgpu ({}, {})", ctx.adapter_name(), ctx.backend())
    }

    fn step(
        &mut self,
        model: &Model,
        cfg: &StepConfig,
        state: &mut State,
        data: &mut Data,
        substeps: usize,
    ) -> Result<(), BackendError> {
        if model.n_bodies() != self.n_bodies || model.n_joints() != self.n_joints {
            return Err(self.fail(format!(
                "model has {} bodies / {} joints, the GPU buffers {} / {}",
                model.n_bodies(),
                model.n_joints(),
                self.n_bodies,
                self.n_joints
            )));
        }
        if self.cfg.as_ref() != Some(cfg) {
            self.sim
                .set_step_config(cfg)
                .map_err(|e| self.fail(e.to_string()))?;
            self.cfg = Some(cfg.clone());
        }
        self.sim
            .upload_state(state)
            .and_then(|()| self.sim.step(state, data, substeps))
            .map_err(|e| self.fail(e.to_string()))
    }
}
