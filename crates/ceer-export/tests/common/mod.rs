//! Shared test fixtures: a random policy of a G1 environment's widths, with a trained-looking
//! normaliser, and a bundle of it.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

use ceer_env::env::{EnvConfig, G1Env};
use ceer_export::{BundleSpec, BundleSummary, NetworkSpec, export_bundle};
use ceer_learn::DeterministicPolicy;
use ceer_learn::fused::DenseMlp;
use ceer_learn::normalizer::RunningNorm;
use ceer_sim::rng::SplitMix64;

/// A one-env G1 config with a two-frame history (default terms, 3-kp).
pub fn env_config() -> EnvConfig {
    let mut cfg = EnvConfig {
        num_envs: 1,
        ..EnvConfig::default()
    };
    cfg.obs.history = 2;
    cfg
}

/// A random MLP `[dims…]` with weights ~ U(±1/√fan_in).
pub fn random_mlp(dims: &[usize], seed: u64) -> DenseMlp {
    let mut rng = SplitMix64::new(seed);
    let mut mlp = DenseMlp::zeros(dims);
    for (l, w) in dims.windows(2).enumerate() {
        let k = 1.0 / (w[0] as f32).sqrt();
        mlp.weights[l]
            .iter_mut()
            .for_each(|x| *x = rng.range(-k as f64, k as f64) as f32);
        mlp.biases[l]
            .iter_mut()
            .for_each(|x| *x = rng.range(-k as f64, k as f64) as f32);
    }
    mlp
}

/// A normaliser of `dim` features that has seen 64 rows with per-feature means in ±2 and
/// standard deviations in [0.01, 3]; feature 0 is hidden (gain 0) and feature 1 halved, so
/// every exporter carries the gains too.
pub fn random_norm(dim: usize, seed: u64) -> RunningNorm {
    let mut rng = SplitMix64::new(seed ^ 0xABCD);
    let centre: Vec<f32> = (0..dim).map(|_| rng.range(-2.0, 2.0) as f32).collect();
    let spread: Vec<f32> = (0..dim).map(|_| rng.range(0.01, 3.0) as f32).collect();
    let rows: Vec<f32> = (0..64)
        .flat_map(|_| {
            (0..dim)
                .map(|j| centre[j] + spread[j] * rng.range(-1.7, 1.7) as f32)
                .collect::<Vec<_>>()
        })
        .collect();
    let mut norm = RunningNorm::new(dim);
    norm.update(&rows);
    norm.set_gain(&[0], 0.0);
    norm.set_gain(&[1], 0.5);
    norm
}

/// Random observation rows near the normaliser's data.
pub fn random_obs(norm: &RunningNorm, rows: usize, seed: u64) -> Vec<f32> {
    let mut rng = SplitMix64::new(seed);
    let var = norm.variance();
    (0..rows)
        .flat_map(|_| {
            (0..norm.dim())
                .map(|j| (norm.mean[j] + var[j].sqrt() * rng.range(-2.0, 2.0)) as f32)
                .collect::<Vec<_>>()
        })
        .collect()
}

/// A random policy of `env`'s widths with a normaliser.
pub fn random_policy(cfg: &EnvConfig, seed: u64) -> DeterministicPolicy {
    let env = G1Env::new(cfg.clone()).expect("env builds");
    let (d, a) = (env.obs_dim(), env.action_dim());
    // Small output weights keep the robot near its default pose.
    let mut mlp = random_mlp(&[d, 64, 32, a], seed);
    mlp.weights[2].iter_mut().for_each(|w| *w *= 0.05);
    DeterministicPolicy::from_mlp(mlp, Some(random_norm(d, seed))).expect("widths match")
}

/// Exports a bundle of a random backbone into `out` (a 40-step trace).
pub fn export_random(out: &Path) -> BundleSummary {
    let cfg = env_config();
    let mut spec = BundleSpec {
        out: out.to_path_buf(),
        networks: vec![NetworkSpec {
            name: "backbone".into(),
            policy: random_policy(&cfg, 7),
            env: cfg,
            source: "test:random".into(),
        }],
        not_included: BTreeMap::new(),
        trace_steps: 40,
        trace_seed: 3,
    };
    export_bundle(&mut spec).expect("export succeeds")
}

/// A fresh, empty folder under the system temp dir, removed on drop.
pub struct TempDir(std::path::PathBuf);

impl TempDir {
    /// Creates the folder.
    pub fn new() -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "ceer-export-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }
    /// Its path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Default for TempDir {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}
