//! Throughput benchmarks of the batched stages (`ceer sim bench`).

use std::time::Instant;

use serde::Serialize;

use crate::batch::{self, Data, State};
use crate::model::Model;
use crate::rng::SplitMix64;

/// Result of one benchmark run.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    /// Stage measured.
    pub stage: String,
    /// Number of environments.
    pub envs: usize,
    /// Worker threads.
    pub threads: usize,
    /// Batched calls timed.
    pub iterations: usize,
    /// Wall-clock seconds of the timed calls.
    pub seconds: f64,
    /// Environment evaluations per wall-clock second, summed over environments (the figure to
    /// compare with a single-environment library's calls per second).
    pub per_env_per_s: f64,
    /// The same per thread.
    pub per_env_per_s_per_thread: f64,
    /// Microseconds of wall-clock per environment evaluation.
    pub us_per_env: f64,
}

/// Random G1-like states: joints uniform within limits (±1 rad where unlimited), velocities in
/// ±2 rad/s, torques within ±effort, base twist in ±1.
pub fn randomize(model: &Model, state: &mut State, data: &mut Data, seed: u64) {
    let mut rng = SplitMix64::new(seed);
    for e in 0..state.n_envs {
        for (j, joint) in model.joints.iter().enumerate() {
            let (lo, hi) = if joint.lower.is_finite() {
                (joint.lower, joint.upper)
            } else {
                (-1.0, 1.0)
            };
            let i = state.at(j, e);
            state.q[i] = rng.range(lo, hi) as f32;
            state.qd[i] = rng.range(-2.0, 2.0) as f32;
            let eff = if joint.effort.is_finite() {
                joint.effort
            } else {
                10.0
            };
            data.tau[i] = rng.range(-eff, eff) as f32;
        }
        for c in 0..3 {
            let i = state.at(c, e);
            state.base_pos[i] = rng.range(-1.0, 1.0) as f32;
            state.base_lin_vel_body[i] = rng.range(-1.0, 1.0) as f32;
            state.base_ang_vel_body[i] = rng.range(-1.0, 1.0) as f32;
        }
        let quat: [f64; 4] = std::array::from_fn(|_| rng.range(-1.0, 1.0));
        let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-9);
        for (c, v) in quat.iter().enumerate() {
            let i = state.at(c, e);
            state.base_quat[i] = (v / n) as f32;
        }
    }
}

/// Times batched forward dynamics for about `seconds` on `threads` threads.
pub fn forward_dynamics(model: &Model, envs: usize, threads: usize, seconds: f64) -> BenchResult {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let mut state = State::new(model, envs);
        let mut data = Data::new(model, &state);
        randomize(model, &mut state, &mut data, 1);
        batch::forward_dynamics(model, &state, &mut data); // warm-up
        let start = Instant::now();
        let mut iterations = 0;
        while start.elapsed().as_secs_f64() < seconds || iterations == 0 {
            batch::forward_dynamics(model, &state, &mut data);
            iterations += 1;
        }
        let secs = start.elapsed().as_secs_f64();
        let rate = (envs * iterations) as f64 / secs;
        BenchResult {
            stage: "forward-dynamics".into(),
            envs,
            threads,
            iterations,
            seconds: secs,
            per_env_per_s: rate,
            per_env_per_s_per_thread: rate / threads as f64,
            us_per_env: 1e6 / rate,
        }
    })
}
