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
