//! The mirror loss ([`ceer_learn::symmetry`]) on the fused engine: its gradient against central
//! finite differences of the loss computed from forward passes alone, its value, and the
//! observation map in normalised coordinates against normalising the mirrored raw rows.

use burn::module::Module;
use ceer_learn::config::{PolicyConfig, PpoConfig, StdKind};
use ceer_learn::device::train_device;
use ceer_learn::fused::{FusedPpo, InferenceBuffers, host_from_burn};
use ceer_learn::normalizer::RunningNorm;
use ceer_learn::policy::{ActorCritic, to_tensor, to_vec};
use ceer_learn::random::{rng_from_seed, standard_normal};
use ceer_learn::storage::RolloutStorage;
use ceer_learn::symmetry::{NormalizedMirror, SignedMap, SymmetryTerm};
use rand_chacha::ChaCha8Rng;

const OBS: usize = 7;
const CRITIC_OBS: usize = 9;
const ACTIONS: usize = 4;
const STEPS: usize = 4;
const ENVS: usize = 32;

fn normal(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    (0..n)
        .map(|_| (standard_normal(rng) * scale) as f32)
        .collect()
}

fn model() -> ActorCritic {
    let cfg = PolicyConfig {
        actor_hidden: vec![16, 8],
        critic_hidden: vec![8],
        init_noise_std: 0.5,
        std_kind: StdKind::PerAction,
        obs_normalization: false,
        max_std: 0.0,
    };
    let mut rng = rng_from_seed(3, 0);
    ActorCritic::new(
        &cfg,
        OBS,
        CRITIC_OBS,
        ACTIONS,
        &mut rng,
        &train_device("ndarray").unwrap(),
    )
}

/// A rollout of `model` with random observations, returns and advantages.
fn storage(model: &ActorCritic) -> RolloutStorage {
    let mut rng = rng_from_seed(5, 1);
    let n = STEPS * ENVS;
    let mut s = RolloutStorage::new(STEPS, ENVS, OBS, CRITIC_OBS, ACTIONS);
    s.obs = normal(&mut rng, n * OBS, 1.0);
    s.critic_obs = normal(&mut rng, n * CRITIC_OBS, 1.0);
    let dev = train_device("ndarray").unwrap().inner();
    let m = model.valid();
    s.action_mean = to_vec(m.actor.mean(to_tensor(&s.obs, n, OBS, &dev)));
    s.log_std = m.actor.log_std_vec();
    s.actions = s
        .action_mean
        .iter()
        .zip(normal(&mut rng, n * ACTIONS, 0.5))
        .map(|(m, e)| m + e)
        .collect();
    s.log_prob = normal(&mut rng, n, 0.2);
    s.values = normal(&mut rng, n, 1.0);
    s.returns = normal(&mut rng, n, 1.0);
    s.advantages = normal(&mut rng, n, 1.0);
    s
}

/// An involutive signed permutation: partners swapped, a sign flipped, a value kept.
fn obs_map() -> SignedMap {
    SignedMap {
        src: vec![1, 0, 2, 4, 3, 5, 6],
        sign: vec![1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0],
    }
}

fn action_map() -> SignedMap {
    SignedMap {
        src: vec![1, 0, 2, 3],
        sign: vec![1.0, 1.0, -1.0, 1.0],
    }
}

fn rows(src: &[f32], width: usize, idx: &[usize]) -> Vec<f32> {
    idx.iter()
        .flat_map(|&i| src[i * width..(i + 1) * width].iter().copied())
        .collect()
}

/// `c · mean (μ(M_o o) − T)²` from forward passes of `fused`'s current actor.
fn mirror_loss(fused: &mut FusedPpo, obs: &[f32], target: &[f32], coef: f64) -> f64 {
    let batch = obs.len() / OBS;
    let mut mirrored = Vec::new();
    obs_map().apply_rows(obs, &mut mirrored);
    let critic = vec![0.0; batch * CRITIC_OBS];
    let (mean, _) = fused.infer(&mirrored, &critic, batch, &mut InferenceBuffers::default());
    let sq: f64 = mean
        .iter()
        .zip(target)
        .map(|(m, t)| f64::from(m - t).powi(2))
        .sum();
    coef * sq / mean.len() as f64
}

#[test]
fn the_mirror_loss_gradient_matches_finite_differences() {
    let model = model();
    let s = storage(&model);
    let idx: Vec<usize> = (0..STEPS * ENVS).step_by(3).collect();
    let cfg = PpoConfig::default();
    let coef = 0.7f32;
    let mut plain = FusedPpo::new(host_from_burn(&model), cfg.adam_epsilon);
    plain.minibatch_gradients(&s, &idx, &cfg, false);
    let mut sym = FusedPpo::new(host_from_burn(&model), cfg.adam_epsilon);
    sym.symmetry = Some(SymmetryTerm {
        obs: NormalizedMirror::new(&obs_map(), None),
        action: action_map(),
        coef,
    });
    let stats = sym.minibatch_gradients(&s, &idx, &cfg, false);

    // The target M_a μ(o) of the unperturbed actor, held fixed (stop-gradient).
    let obs = rows(&s.obs, OBS, &idx);
    let critic = vec![0.0; idx.len() * CRITIC_OBS];
    let (mean, _) = sym.infer(&obs, &critic, idx.len(), &mut InferenceBuffers::default());
    let mut target = Vec::new();
    action_map().apply_rows(&mean, &mut target);
    let loss0 = mirror_loss(&mut sym, &obs, &target, f64::from(coef));
    assert!(loss0 > 1e-4, "a random actor is not equivariant: {loss0}");
    assert!(
        (f64::from(stats.symmetry_loss) - loss0).abs() < 1e-6 * loss0.max(1.0),
        "reported {} vs {loss0}",
        stats.symmetry_loss
    );

    let eps = 1e-3f32;
    let mut worst = 0.0f64;
    for layer in 0..sym.net.actor.weights.len() {
        for k in (0..sym.net.actor.weights[layer].len()).step_by(7) {
            let analytic =
                f64::from(sym.grads.actor.weights[layer][k] - plain.grads.actor.weights[layer][k]);
            let w0 = sym.net.actor.weights[layer][k];
            sym.net.actor.weights[layer][k] = w0 + eps;
            let up = mirror_loss(&mut sym, &obs, &target, f64::from(coef));
            sym.net.actor.weights[layer][k] = w0 - eps;
            let down = mirror_loss(&mut sym, &obs, &target, f64::from(coef));
            sym.net.actor.weights[layer][k] = w0;
            let numeric = (up - down) / (2.0 * f64::from(eps));
            worst = worst.max((analytic - numeric).abs() / (numeric.abs() + 1e-3));
        }
    }
    println!("worst relative gradient error {worst:.2e} (loss {loss0:.4})");
    assert!(worst < 2e-2, "mirror-loss gradient off by {worst}");
    // The critic's gradient is the PPO one alone.
    assert_eq!(sym.grads.critic, plain.grads.critic);
}

#[test]
fn the_normalised_mirror_equals_normalising_the_mirrored_rows() {
    normalised_mirror_matches(&[]);
}

/// The same with gains that respect the mirror: a scaled pair (0, 1) and a hidden feature (2,
/// its own image), as a teacher being weaned off a privileged input has.
#[test]
fn the_normalised_mirror_holds_with_scaled_and_hidden_features() {
    normalised_mirror_matches(&[(&[0, 1], 0.4), (&[2], 0.0)]);
}

fn normalised_mirror_matches(gains: &[(&[usize], f64)]) {
    let mut rng = rng_from_seed(9, 2);
    let raw: Vec<f32> = normal(&mut rng, 200 * OBS, 1.0)
        .iter()
        .enumerate()
        .map(|(i, x)| x * (1.0 + (i % OBS) as f32) + (i % OBS) as f32)
        .collect();
    let mut norm = RunningNorm::new(OBS);
    norm.update(&raw);
    for (indices, gain) in gains {
        norm.set_gain(indices, *gain);
    }
    let map = obs_map();
    let mut expected = Vec::new();
    map.apply_rows(&raw, &mut expected);
    norm.normalize(&mut expected);
    let mut normed = raw.clone();
    norm.normalize(&mut normed);
    let mut got = Vec::new();
    NormalizedMirror::new(&map, Some(&norm)).apply_rows(&normed, &mut got);
    let worst = got
        .iter()
        .zip(&expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "normalised mirror off by {worst}");
}
