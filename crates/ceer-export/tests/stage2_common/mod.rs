//! Shared Stage-2 fixtures: random force heads and students over a random backbone, each with
//! its one-environment hierarchy, and a bundle of them.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::hier::{HierConfig, HierEnv, hier_env_config};
use ceer_env::policy::{FnPolicy, PolicyInput};
use ceer_export::stage2::Stage2Spec;
use ceer_export::{BundleSpec, BundleSummary, NetworkSpec, export_bundle_with_stage2};
use ceer_learn::DeterministicPolicy;
use ceer_learn::fused::DenseMlp;
use ceer_sim::rng::SplitMix64;

/// The policies of [`export_stage2`]: two EE experts and a root policy with yaw.
pub const POLICIES: [&str; 3] = ["z100", "iso600", "b60-yaw"];

/// The shared one-env G1 config (the file including this module also includes `common`).
pub use super::common::env_config;

/// A random MLP `[dims…]` with weights ~ U(±1/√fan_in), the last layer's × `out_scale`.
pub fn random_mlp(dims: &[usize], seed: u64, out_scale: f32) -> DenseMlp {
    let mut rng = SplitMix64::new(seed);
    let mut mlp = DenseMlp::zeros(dims);
    for (l, w) in dims.windows(2).enumerate() {
        let k = 1.0 / (w[0] as f32).sqrt();
        let s = if l + 2 == dims.len() { out_scale } else { 1.0 };
        mlp.weights[l]
            .iter_mut()
            .for_each(|x| *x = s * rng.range(-k as f64, k as f64) as f32);
        mlp.biases[l]
            .iter_mut()
            .for_each(|x| *x = s * rng.range(-k as f64, k as f64) as f32);
    }
    mlp
}

/// A random backbone of `cfg`'s widths (small outputs: the robot stays near its default pose).
pub fn random_backbone(cfg: &EnvConfig, seed: u64) -> DeterministicPolicy {
    let env = G1Env::new(cfg.clone()).expect("env builds");
    let mlp = random_mlp(&[env.obs_dim(), 64, env.action_dim()], seed, 0.05);
    DeterministicPolicy::from_mlp(mlp, None).expect("widths match")
}

/// A one-environment hierarchy of `hier` over `backbone` (trained in `train`), seed `seed`.
pub fn hier_env(
    hier: &HierConfig,
    backbone: &DeterministicPolicy,
    train: &EnvConfig,
    seed: u64,
) -> HierEnv {
    let mut cfg = hier_env_config(train, hier);
    cfg.seed = seed;
    let g1 = G1Env::new(cfg).expect("env builds");
    let mut ll = backbone.clone();
    let ll = Box::new(FnPolicy {
        name: "random backbone".into(),
        input: PolicyInput::Actor,
        f: move |obs: &[f32]| ll.act(obs).map_err(|e| e.to_string()),
    });
    HierEnv::new(hier.clone(), g1, ll).expect("hierarchy builds")
}

/// A random deployed `policy` (force head and student) over `backbone`, its hierarchy's
/// observation noise off (the training noise stays in `hier`).
pub fn random_stage2(
    policy: &str,
    backbone: &DeterministicPolicy,
    train: &EnvConfig,
    seed: u64,
) -> Stage2Spec {
    let hier = HierConfig {
        expert: policy.into(),
        ..HierConfig::default()
    };
    let quiet = HierConfig {
        obs: hier.obs.noise_free(),
        ..hier.clone()
    };
    let env = hier_env(&quiet, backbone, train, 11);
    let (o, f, a) = (env.obs_dim(), env.force_dim(), env.action_dim());
    let head = random_mlp(&[o, 32, f], seed, 0.2);
    let student = random_mlp(&[o + f, 32, 16, a], seed + 1, 0.3);
    Stage2Spec {
        policy: policy.into(),
        force_head: DeterministicPolicy::from_mlp(head, None).expect("widths"),
        student: DeterministicPolicy::from_mlp(student, None).expect("widths"),
        hier,
        env,
        source: format!("test:random:{policy}"),
    }
}

/// Exports a random backbone with random [`POLICIES`] into `out` (40-step loops).
pub fn export_stage2(out: &Path) -> BundleSummary {
    let cfg = env_config();
    let backbone = random_backbone(&cfg, 7);
    let mut stage2: Vec<Stage2Spec> = POLICIES
        .iter()
        .enumerate()
        .map(|(i, p)| random_stage2(p, &backbone, &cfg, 100 + 10 * i as u64))
        .collect();
    let mut spec = BundleSpec {
        out: out.to_path_buf(),
        networks: vec![NetworkSpec {
            name: "backbone".into(),
            policy: backbone,
            env: cfg,
            source: "test:random".into(),
        }],
        not_included: BTreeMap::new(),
        trace_steps: 40,
        trace_seed: 3,
    };
    export_bundle_with_stage2(&mut spec, &mut stage2).expect("export succeeds")
}
