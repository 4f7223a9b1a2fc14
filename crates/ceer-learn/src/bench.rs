//! `bench-update`: the time of one PPO update (epochs × minibatches) on random data.

use std::time::Instant;

use rand::Rng;
use serde::Serialize;

use crate::config::{PolicyConfig, PpoConfig, UpdateEngine};
use crate::device::train_device;
use crate::error::Result;
use crate::policy::ActorCritic;
use crate::ppo::Ppo;
use crate::random::{rng_from_seed, standard_normal};
use crate::storage::RolloutStorage;

/// Shape of the benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct BenchSpec {
    /// Hidden widths of actor and critic.
    pub hidden: Vec<usize>,
    /// Observation width (actor = critic).
    pub obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// Environments.
    pub num_envs: usize,
    /// Steps per environment.
    pub num_steps: usize,
    /// Timed updates (after one warm-up).
    pub repeats: usize,
    /// Backend name (the burn engine's device).
    pub device: String,
    /// Update implementation.
    pub engine: UpdateEngine,
}

/// Benchmark result.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    /// The spec.
    pub spec: BenchSpec,
    /// Wall-clock seconds of every timed update.
    pub update_s: Vec<f64>,
    /// Median update time.
    pub median_update_s: f64,
    /// `num_envs · num_steps · epochs / median_update_s`.
    pub samples_per_s: f64,
    /// Gradient steps per update.
    pub gradient_steps: usize,
    /// Parameters of actor + critic.
    pub params: usize,
    /// Multiply-adds of one actor and one critic forward pass per sample, from the layer shapes.
    pub macs_per_sample: usize,
    /// Achieved rate (GFLOP/s): `3 × 2 × macs_per_sample` per sample and epoch (forward, and
    /// the two products of the backward pass), over `median_update_s`.
    pub gflops: f64,
    /// The rate of the products the fused engine executes (GFLOP/s): as `gflops`, less the
    /// input-layer gradient of actor and critic, which the backward pass skips (nothing reads it).
    pub executed_gflops: f64,
    /// The same thread count's f32 GEMM rate on a large square product (the `gemm` crate, as
    /// the fused engine calls it), measured in the same run (GFLOP/s).
    pub gemm_reference_gflops: f64,
    /// Side of that square product.
    pub gemm_reference_n: usize,
    /// `gflops / gemm_reference_gflops`.
    pub gemm_fraction: f64,
}

/// Multiply-adds of one forward pass through dense layers `input → hidden… → output`.
pub fn mlp_macs(input: usize, hidden: &[usize], output: usize) -> usize {
    let mut widths = vec![input];
    widths.extend_from_slice(hidden);
    widths.push(output);
    widths.windows(2).map(|w| w[0] * w[1]).sum()
}

/// The f32 GEMM rate (GFLOP/s) of an `n × n` by `n × n` product on the current rayon pool, the
/// best of `repeats` after one warm-up (the ceiling the update's products are measured against).
pub fn square_gemm_gflops(n: usize, repeats: usize) -> f64 {
    use crate::fused::kernels::{Operand, matmul};
    let lhs: Vec<f32> = (0..n * n).map(|i| ((i % 7) as f32 - 3.0) * 0.1).collect();
    let rhs: Vec<f32> = (0..n * n).map(|i| ((i % 5) as f32 - 2.0) * 0.1).collect();
    let mut dst = vec![0.0f32; n * n];
    let mut best = f64::INFINITY;
    for i in 0..=repeats {
        let t = Instant::now();
        matmul(
            &mut dst,
            Operand::plain(&lhs, n, n),
            Operand::plain(&rhs, n, n),
            false,
        );
        if i > 0 {
            best = best.min(t.elapsed().as_secs_f64());
        }
    }
    2.0 * (n as f64).powi(3) / best / 1e9
}

/// Side of the reference GEMM of [`bench_update`].
pub const GEMM_REFERENCE_N: usize = 2048;

/// Fills a storage with random observations/actions/rewards, as rsl_rl's benchmark does.
pub fn random_storage(spec: &BenchSpec, seed: u64) -> RolloutStorage {
    let mut rng = rng_from_seed(seed, 3);
    let (o, a) = (spec.obs_dim, spec.action_dim);
    let mut s = RolloutStorage::new(spec.num_steps, spec.num_envs, o, o, a);
    let mut normal = |v: &mut [f32]| {
        v.iter_mut()
            .for_each(|x| *x = standard_normal(&mut rng) as f32)
    };
    normal(&mut s.obs);
    normal(&mut s.actions);
    normal(&mut s.action_mean);
    normal(&mut s.values);
    normal(&mut s.rewards);
    s.critic_obs.copy_from_slice(&s.obs);
    for (lp, d) in s.log_prob.iter_mut().zip(s.dones.iter_mut()) {
        *lp = -0.5 * a as f32 * (1.0 + crate::update_common::HALF_LN_2PI * 2.0);
        *d = if rng.random::<f64>() < 1.0 / 200.0 {
            1.0
        } else {
            0.0
        };
    }
    let last: Vec<f32> = (0..spec.num_envs)
        .map(|_| standard_normal(&mut rng) as f32)
        .collect();
    s.compute_returns(&last, 0.99, 0.95, true);
    s
}

/// Times `repeats` PPO updates (rsl_rl defaults: 5 epochs × 4 minibatches) after one warm-up.
pub fn bench_update(spec: &BenchSpec) -> Result<BenchResult> {
    let device = train_device(&spec.device)?;
    let cfg = PpoConfig {
        engine: spec.engine,
        ..PpoConfig::default()
    };
    let pcfg = PolicyConfig {
        actor_hidden: spec.hidden.clone(),
        critic_hidden: spec.hidden.clone(),
        ..PolicyConfig::default()
    };
    let mut rng = rng_from_seed(0, 0);
    let (o, a) = (spec.obs_dim, spec.action_dim);
    let model = ActorCritic::new(&pcfg, o, o, a, &mut rng, &device);
    let params = burn::module::Module::num_params(&model);
    let mut ppo = Ppo::new(model, cfg.clone(), device);
    let storage = random_storage(spec, 1);
    let mut times = Vec::new();
    for i in 0..=spec.repeats {
        let t = Instant::now();
        ppo.update(&storage, &mut rng);
        if i > 0 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let samples = (spec.num_envs * spec.num_steps * cfg.num_learning_epochs) as f64;
    let macs_per_sample = mlp_macs(o, &spec.hidden, a) + mlp_macs(o, &spec.hidden, 1);
    let gflops = samples * 6.0 * macs_per_sample as f64 / median / 1e9;
    let skipped_macs = 2 * o * spec.hidden.first().copied().unwrap_or(a);
    let executed_gflops =
        samples * 2.0 * (3 * macs_per_sample - skipped_macs) as f64 / median / 1e9;
    let gemm_reference_gflops = square_gemm_gflops(GEMM_REFERENCE_N, 3);
    Ok(BenchResult {
        spec: spec.clone(),
        update_s: times,
        median_update_s: median,
        samples_per_s: samples / median,
        gradient_steps: cfg.num_learning_epochs * cfg.num_mini_batches,
        params,
        macs_per_sample,
        gflops,
        executed_gflops,
        gemm_reference_gflops,
        gemm_reference_n: GEMM_REFERENCE_N,
        gemm_fraction: gflops / gemm_reference_gflops,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The multiply-adds of the Stage-1 teacher's actor and critic plus their biases and the
    /// per-action log-std are exactly the model's parameter count (180 027, as burn counts it).
    #[test]
    fn mlp_macs_plus_biases_count_the_parameters() {
        let (obs, hidden, act) = (150, [256, 128, 128], 29);
        let macs = mlp_macs(obs, &hidden, act) + mlp_macs(obs, &hidden, 1);
        assert_eq!(
            mlp_macs(obs, &hidden, act),
            150 * 256 + 256 * 128 + 128 * 128 + 128 * 29
        );
        let biases: usize = 2 * hidden.iter().sum::<usize>() + act + 1;
        let device = train_device("ndarray").unwrap();
        let pcfg = PolicyConfig {
            actor_hidden: hidden.to_vec(),
            critic_hidden: hidden.to_vec(),
            ..PolicyConfig::default()
        };
        let mut rng = rng_from_seed(0, 0);
        let model = ActorCritic::new(&pcfg, obs, obs, act, &mut rng, &device);
        let params = burn::module::Module::num_params(&model);
        assert_eq!(macs + biases + act, params);
    }
}
