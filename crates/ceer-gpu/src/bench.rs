//! Throughput of the GPU stages: kernel dispatches over all environments, state resident on the
//! device (no upload or readback inside the timed loop).

use std::time::Instant;

use ceer_sim::{Data, Model, State, bench::randomize};

use crate::{GpuContext, GpuError, GpuSim, Stage};

/// One measured configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuBench {
    /// Stage measured.
    pub stage: Stage,
    /// Environments.
    pub envs: usize,
    /// Dispatches timed.
    pub iterations: usize,
    /// Wall-clock seconds of the timed dispatches (submit to completion).
    pub seconds: f64,
    /// Environment evaluations per second.
    pub per_env_per_s: f64,
}

/// Times `stage` over `envs` random G1 environments for about `seconds` (after one warm-up
/// dispatch, which includes pipeline compilation on lazy drivers).
pub fn run(
    ctx: &GpuContext,
    model: &Model,
    stage: Stage,
    envs: usize,
    seconds: f64,
) -> Result<GpuBench, GpuError> {
    let mut state = State::new(model, envs);
    let mut data = Data::new(model, &state);
    randomize(model, &mut state, &mut data, 1);
    let sim = GpuSim::new(ctx, model, envs)?;
    sim.upload_state(&state)?;
    sim.upload_inputs(&data)?;
    sim.dispatch(stage, 1);
    ctx.wait()?;
    // Calibrate a batch size of about a tenth of the budget.
    let t = Instant::now();
    sim.dispatch(stage, 1);
    ctx.wait()?;
    let one = t.elapsed().as_secs_f64().max(1e-6);
    let batch = ((seconds / 10.0 / one) as usize).clamp(1, 1000);
    let start = Instant::now();
    let mut iterations = 0;
    while start.elapsed().as_secs_f64() < seconds || iterations == 0 {
        sim.dispatch(stage, batch);
        ctx.wait()?;
        iterations += batch;
    }
    let secs = start.elapsed().as_secs_f64();
    Ok(GpuBench {
        stage,
        envs,
        iterations,
        seconds: secs,
        per_env_per_s: (envs * iterations) as f64 / secs,
    })
}

/// One measured configuration of the GPU physics step.
#[derive(Clone, Debug, PartialEq)]
pub struct GpuStepBench {
    /// Scenario name (`stand`, `swing`).
    pub scenario: String,
    /// Environments.
    pub envs: usize,
    /// Physics steps per policy step (one upload, one submit, one read-back each).
    pub substeps: usize,
    /// Physics time step (s).
    pub dt: f64,
    /// Policy steps timed.
    pub iterations: usize,
    /// Wall-clock seconds of the timed policy steps.
    pub seconds: f64,
    /// Physics env-steps per second, end to end: host targets, input upload, the substeps and
    /// the state + contact-force read-back of every policy step.
    pub per_env_per_s: f64,
    /// Policy env-steps per second (`per_env_per_s / substeps`).
    pub policy_steps_per_s: f64,
    /// Physics env-steps per second of the step kernel alone (state resident, no host I/O).
    pub kernel_per_env_per_s: f64,
    /// The same with the split step (two kernels per step, [`crate::StepKernel::Split`]).
    pub kernel_split_per_env_per_s: f64,
    /// Mean number of candidates with a positive normal force per environment.
    pub mean_active_contacts: f64,
    /// Environments flagged non-finite at the end.
    pub nonfinite_envs: usize,
    /// Bytes of the host state + data buffers per environment.
    pub bytes_per_env: usize,
}

/// Times the GPU step on a scenario (as `ceer_sim::bench::step`: the stand pose under PD, swing
/// re-draws upper-body targets every policy step) after `settle` physics steps. Each policy step
/// uploads the inputs, runs `substeps` steps in one submit and reads the state back (fused
/// kernel); the kernel-only rates (fused and split) are measured after it on the resident state.
#[allow(clippy::too_many_arguments)]
pub fn step(
    ctx: &GpuContext,
    model: &Model,
    cfg: &ceer_sim::step::StepConfig,
    scenario: ceer_sim::scenario::Scenario,
    envs: usize,
    substeps: usize,
    settle: usize,
    seconds: f64,
) -> Result<GpuStepBench, GpuError> {
    use ceer_sim::rng::SplitMix64;
    use ceer_sim::scenario::{Scenario, setup_stand, swing_targets};
    let substeps = substeps.max(1);
    let mut state = State::new(model, envs);
    let mut data = Data::new(model, &state);
    setup_stand(model, &mut state, &mut data);
    let sim = GpuSim::new(ctx, model, envs)?;
    sim.set_step_config(cfg)?;
    sim.upload_state(&state)?;
    let mut rng = SplitMix64::new(1);
    let mut advance = |state: &mut State, data: &mut Data| -> Result<(), GpuError> {
        if scenario == Scenario::Swing {
            swing_targets(model, data, envs, &mut rng);
        }
        sim.step(state, data, substeps)
    };
    for _ in 0..settle.div_ceil(substeps).max(1) {
        advance(&mut state, &mut data)?;
    }
    let start = Instant::now();
    let mut iterations = 0;
    let mut active = 0usize;
    while start.elapsed().as_secs_f64() < seconds || iterations == 0 {
        advance(&mut state, &mut data)?;
        active += data
            .contact_normal_force
            .iter()
            .filter(|f| **f > 0.0)
            .count();
        iterations += 1;
    }
    let secs = start.elapsed().as_secs_f64();
    let rate = (envs * iterations * substeps) as f64 / secs;
    // Kernel only: the same substeps back to back on the resident state, one wait per batch.
    let kernel_rate = |kernel: crate::StepKernel| -> Result<f64, GpuError> {
        sim.set_step_kernel(kernel);
        let t = Instant::now();
        sim.dispatch_steps(substeps);
        ctx.wait()?;
        let one = t.elapsed().as_secs_f64().max(1e-6);
        let batch = ((seconds / 8.0 / one) as usize).clamp(1, 250) * substeps;
        let start = Instant::now();
        let mut kernel_steps = 0;
        while start.elapsed().as_secs_f64() < seconds / 2.0 || kernel_steps == 0 {
            sim.dispatch_steps(batch);
            ctx.wait()?;
            kernel_steps += batch;
        }
        Ok((envs * kernel_steps) as f64 / start.elapsed().as_secs_f64())
    };
    let kernel_split = kernel_rate(crate::StepKernel::Split)?;
    let kernel_fused = kernel_rate(crate::StepKernel::Fused)?;
    Ok(GpuStepBench {
        scenario: format!("{scenario:?}").to_lowercase(),
        envs,
        substeps,
        dt: cfg.dt,
        iterations,
        seconds: secs,
        per_env_per_s: rate,
        policy_steps_per_s: rate / substeps as f64,
        kernel_per_env_per_s: kernel_fused,
        kernel_split_per_env_per_s: kernel_split,
        mean_active_contacts: active as f64 / (iterations * envs) as f64,
        nonfinite_envs: data.nonfinite[..envs].iter().filter(|f| **f).count(),
        bytes_per_env: (state.buffer_bytes() + data.buffer_bytes()) / envs,
    })
}
