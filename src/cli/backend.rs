//! `--backend cpu|wgpu`: which physics backend the simulator commands and the environments use.

use anyhow::Result;
use ceer_env::env::G1Env;
use ceer_sim::{BackendError, StepBackend};
use clap::ValueEnum;
use serde::{Deserialize, Serialize};

/// Simulator backend.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendArg {
    /// The CPU batch path (rayon + SIMD lanes).
    #[default]
    Cpu,
    /// The wgpu compute kernels (`crates/ceer-gpu`).
    Wgpu,
}

/// Puts `env`'s physics on `backend` (the CPU needs nothing); says which adapter it got.
pub fn install(env: &mut G1Env, backend: BackendArg) -> Result<()> {
    install_env_backend(env, backend).map_err(anyhow::Error::from)
}

/// [`install`] with the environment layer's error type (for `ceer_env::bench::env_step_on`).
pub fn install_env_backend(env: &mut G1Env, backend: BackendArg) -> Result<(), BackendError> {
    if backend == BackendArg::Cpu {
        return Ok(());
    }
    let fail = |e: ceer_gpu::GpuError| BackendError {
        backend: "wgpu".into(),
        message: e.to_string(),
    };
    let ctx = ceer_gpu::GpuContext::new().map_err(fail)?;
    let gpu = ceer_gpu::GpuBackend::new(&ctx, &env.model, env.num_envs()).map_err(fail)?;
    eprintln!("physics backend: {}", gpu.name());
    env.set_backend(Box::new(gpu));
    Ok(())
}
