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

/// Result of a stepping benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct StepBenchResult {
    /// Scenario name.
    pub scenario: String,
    /// Number of environments.
    pub envs: usize,
    /// Worker threads.
    pub threads: usize,
    /// Physics time step (s).
    pub dt: f64,
    /// Batched steps timed.
    pub iterations: usize,
    /// Wall-clock seconds inside `batch::step` (the benchmark's bookkeeping between steps is
    /// not counted).
    pub seconds: f64,
    /// Physics steps per wall-clock second summed over environments (env-steps/s).
    pub per_env_per_s: f64,
    /// The same per thread.
    pub per_env_per_s_per_thread: f64,
    /// Policy steps (4 physics steps each) per second, summed over environments.
    pub policy_steps_per_s: f64,
    /// Mean number of active contact candidates per environment and step.
    pub mean_active_contacts: f64,
    /// Environments flagged non-finite at the end.
    pub nonfinite_envs: usize,
    /// Bytes of state + data per environment (buffers only).
    pub bytes_per_env: usize,
}

/// Times `batch::step` on a scenario; swing re-draws upper-body targets every 4 steps.
pub fn step(
    model: &Model,
    cfg: &crate::step::StepConfig,
    scenario: crate::scenario::Scenario,
    envs: usize,
    threads: usize,
    seconds: f64,
) -> StepBenchResult {
    use crate::scenario::{Scenario, setup_stand, swing_targets};
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let mut state = State::new(model, envs);
        let mut data = Data::new(model, &state);
        setup_stand(model, &mut state, &mut data);
        let mut rng = SplitMix64::new(1);
        let mut k = 0usize;
        // Only `batch::step` is timed: the swing targets and the contact count are the
        // benchmark's own serial bookkeeping, which would otherwise count against the threads.
        let mut stepped = 0.0f64;
        let mut advance = |state: &mut State, data: &mut Data, k: &mut usize, stepped: &mut f64| {
            if scenario == Scenario::Swing && (*k).is_multiple_of(4) {
                swing_targets(model, data, envs, &mut rng);
            }
            let t = Instant::now();
            batch::step(model, cfg, state, data);
            *stepped += t.elapsed().as_secs_f64();
            *k += 1;
        };
        // Settle onto the ground before timing.
        for _ in 0..100 {
            advance(&mut state, &mut data, &mut k, &mut 0.0);
        }
        let start = Instant::now();
        let mut iterations = 0;
        let mut active = 0usize;
        while start.elapsed().as_secs_f64() < seconds || iterations == 0 {
            advance(&mut state, &mut data, &mut k, &mut stepped);
            active += data
                .contact_normal_force
                .iter()
                .filter(|f| **f > 0.0)
                .count();
            iterations += 1;
        }
        let secs = stepped;
        let rate = (envs * iterations) as f64 / secs;
        StepBenchResult {
            scenario: format!("{scenario:?}").to_lowercase(),
            envs,
            threads,
            dt: cfg.dt,
            iterations,
            seconds: secs,
            per_env_per_s: rate,
            per_env_per_s_per_thread: rate / threads as f64,
            policy_steps_per_s: rate / 4.0,
            mean_active_contacts: active as f64 / (iterations * envs) as f64,
            nonfinite_envs: data.nonfinite[..envs].iter().filter(|f| **f).count(),
            bytes_per_env: (state.buffer_bytes() + data.buffer_bytes()) / envs,
        }
    })
}
