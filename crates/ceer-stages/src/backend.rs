//! Which physics backend the environments step on (`backend = "cpu" | "wgpu"` in a config,
//! `--backend` on the command line).

use anyhow::Result;
use ceer_env::env::G1Env;
use ceer_sim::{BackendError, CpuBackend, Model, StepBackend};
use serde::{Deserialize, Serialize};

/// Simulator backend.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum PhysicsBackend {
    /// The CPU batch path (rayon + SIMD lanes).
    #[default]
    Cpu,
    /// The wgpu compute kernels (`crates/ceer-gpu`).
    Wgpu,
}

/// Puts `env`'s physics on `backend` (the CPU needs nothing); says which adapter it got.
pub fn install(env: &mut G1Env, backend: PhysicsBackend) -> Result<()> {
    install_env_backend(env, backend).map_err(anyhow::Error::from)
}

/// [`install`] with the environment layer's error type (for `ceer_env::bench::env_step_on`).
pub fn install_env_backend(env: &mut G1Env, backend: PhysicsBackend) -> Result<(), BackendError> {
    if backend == PhysicsBackend::Cpu {
        return Ok(());
    }
    let stepper = step_backend(backend, &env.model, env.num_envs())?;
    env.set_backend(stepper);
    Ok(())
}

/// A physics stepper of kind `backend` for `n_envs` environments of `model` (the wgpu one says
/// which adapter it got).
pub fn step_backend(
    backend: PhysicsBackend,
    model: &Model,
    n_envs: usize,
) -> Result<Box<dyn StepBackend>, BackendError> {
    match backend {
        PhysicsBackend::Cpu => Ok(Box::new(CpuBackend)),
        PhysicsBackend::Wgpu => {
            let fail = |e: ceer_gpu::GpuError| BackendError {
                backend: "wgpu".into(),
                message: e.to_string(),
            };
            let ctx = ceer_gpu::GpuContext::new().map_err(fail)?;
            let gpu = ceer_gpu::GpuBackend::new(&ctx, model, n_envs).map_err(fail)?;
            eprintln!("physics backend: {}", gpu.name());
            Ok(Box::new(gpu))
        }
    }
}
