//! The fused CPU update engine against burn autodiff: same function, same gradients, same update.

use burn::module::Module;
use burn::tensor::Device;
use ceer_learn::config::{PolicyConfig, PpoConfig, StdKind, UpdateEngine};
use ceer_learn::device::train_device;
use ceer_learn::fused::{FusedPpo, HostActorCritic, host_from_burn};
use ceer_learn::policy::{ActorCritic, to_tensor, to_vec};
use ceer_learn::ppo::Ppo;
use ceer_learn::random::{rng_from_seed, standard_normal};
use ceer_learn::runner::sample_actions;
use ceer_learn::storage::RolloutStorage;
use rand_chacha::ChaCha8Rng;

const OBS: usize = 11;
const CRITIC_OBS: usize = 13;
const ACTIONS: usize = 5;
const STEPS: usize = 8;
const ENVS: usize = 64;

fn device() -> Device {
    train_device("ndarray").expect("ndarray backend")
}

fn model(std_kind: StdKind, seed: u64) -> ActorCritic {
    let cfg = PolicyConfig {
        actor_hidden: vec![32, 16],
        critic_hidden: vec![24, 12],
        init_noise_std: 0.7,
        std_kind,
        obs_normalization: false,
        max_std: 0.0,
    };
    let mut rng = rng_from_seed(seed, 0);
    ActorCritic::new(&cfg, OBS, CRITIC_OBS, ACTIONS, &mut rng, &device())
}

fn normal(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f32> {
    (0..n)
        .map(|_| (standard_normal(rng) * scale) as f32)
        .collect()
}

/// A rollout as the runner would store it for `model`, with the stored log-probabilities and
/// values perturbed so that the ratio and value clipping are active for part of the batch.
fn storage(model: &ActorCritic, seed: u64) -> RolloutStorage {
    storage_of(model, seed, ENVS)
}

/// [`storage`] with `envs` environments.
fn storage_of(model: &ActorCritic, seed: u64, envs: usize) -> RolloutStorage {
    let mut rng = rng_from_seed(seed, 7);
    let n = STEPS * envs;
    let mut s = RolloutStorage::new(STEPS, envs, OBS, CRITIC_OBS, ACTIONS);
    s.obs = normal(&mut rng, n * OBS, 1.0);
    s.critic_obs = normal(&mut rng, n * CRITIC_OBS, 1.0);
    let dev = device().inner();
    let m = model.valid();
    s.action_mean = to_vec(m.actor.mean(to_tensor(&s.obs, n, OBS, &dev)));
    s.log_std = m.actor.log_std_vec();
    let (actions, logp) = sample_actions(&s.action_mean, &s.log_std, ACTIONS, &mut rng);
    s.actions = actions;
    s.log_prob = logp
        .iter()
        .zip(normal(&mut rng, n, 0.3))
        .map(|(l, e)| l + e)
        .collect();
    let values = to_vec(m.value(to_tensor(&s.critic_obs, n, CRITIC_OBS, &dev)));
    s.values = values
        .iter()
        .zip(normal(&mut rng, n, 0.4))
        .map(|(v, e)| v + e)
        .collect();
    s.returns = normal(&mut rng, n, 1.0);
    s.advantages = normal(&mut rng, n, 1.0);
    s
}

/// Largest `|a − b| / (max|b| + floor)` over one tensor.
fn rel_diff(a: &[f32], b: &[f32], floor: f32) -> f32 {
    let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs())) + floor;
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

fn worst_tensor_diff(a: &HostActorCritic, b: &HostActorCritic, floor: f32) -> f32 {
    a.tensors()
        .iter()
        .zip(b.tensors())
        .map(|(x, y)| rel_diff(x, y, floor))
        .fold(0.0, f32::max)
}

fn check_gradients(std_kind: StdKind, cfg: &PpoConfig, actor_frozen: bool) {
    let model = model(std_kind, 3);
    let s = storage(&model, 4);
    let idx: Vec<usize> = (0..s.len()).rev().step_by(2).collect();
    let mut burn_ppo = Ppo::new(model.clone(), cfg.clone(), device());
    burn_ppo.actor_frozen = actor_frozen;
    let (want, want_stats) = burn_ppo.burn_gradients(&s, &idx);
    let mut fused = FusedPpo::new(host_from_burn(&model), cfg.adam_epsilon);
    let got_stats = fused.minibatch_gradients(&s, &idx, cfg, actor_frozen);
    let diff = worst_tensor_diff(&fused.grads, &want, 1e-6);
    eprintln!("{std_kind:?} frozen={actor_frozen}: gradient rel diff {diff:.2e}");
    assert!(
        diff < 2e-5,
        "{std_kind:?}: gradient relative difference {diff}"
    );
    for (name, a, b) in [
        (
            "surrogate",
            got_stats.surrogate_loss,
            want_stats.surrogate_loss,
        ),
        ("value", got_stats.value_loss, want_stats.value_loss),
        ("entropy", got_stats.entropy, want_stats.entropy),
        ("kl", got_stats.kl, want_stats.kl),
    ] {
        assert!(
            (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
            "{name}: {a} vs {b}"
        );
    }
}

#[test]
fn gradients_equal_burn_autodiff_with_clipping_active() {
    let cfg = PpoConfig::default();
    check_gradients(StdKind::PerAction, &cfg, false);
    check_gradients(StdKind::Scalar, &cfg, false);
    let unclipped = PpoConfig {
        use_clipped_value_loss: false,
        entropy_coef: 0.05,
        value_loss_coef: 0.5,
        ..cfg.clone()
    };
    check_gradients(StdKind::PerAction, &unclipped, false);
    check_gradients(StdKind::PerAction, &cfg, true);
}

/// A minibatch of more than `SHARD_ROWS` samples is cut into shards, differentiated one shard
/// per thread and combined: the gradient equals burn autodiff's on the whole minibatch, and is
/// bit for bit the same on one thread and on two.
#[test]
fn sharded_minibatches_equal_burn_autodiff_on_any_thread_count() {
    let cfg = PpoConfig::default();
    let model = model(StdKind::PerAction, 3);
    let s = storage_of(&model, 4, 320); // 2560 samples: 3 shards of at most 1024
    let idx: Vec<usize> = (0..s.len()).rev().collect();
    assert!(idx.len() > 2 * ceer_learn::fused::SHARD_ROWS);
    let burn_ppo = Ppo::new(model.clone(), cfg.clone(), device());
    let (want, want_stats) = burn_ppo.burn_gradients(&s, &idx);
    let on_threads = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut fused = FusedPpo::new(host_from_burn(&model), cfg.adam_epsilon);
            let stats = fused.minibatch_gradients(&s, &idx, &cfg, false);
            (fused.grads, stats)
        })
    };
    let (one, one_stats) = on_threads(1);
    let (two, _) = on_threads(2);
    let diff = worst_tensor_diff(&one, &want, 1e-6);
    eprintln!("sharded minibatch: gradient rel diff to burn {diff:.2e}");
    assert!(diff < 2e-5, "gradient relative difference {diff}");
    assert!((one_stats.kl - want_stats.kl).abs() <= 1e-5 * (1.0 + want_stats.kl.abs()));
    assert_eq!(one.tensors(), two.tensors(), "one thread and two differ");
}

#[test]
fn a_whole_update_matches_the_burn_engine() {
    let model = model(StdKind::PerAction, 5);
    let s = storage(&model, 6);
    let cfg = PpoConfig {
        num_mini_batches: 4,
        num_learning_epochs: 5,
        ..PpoConfig::default()
    };
    let run = |engine: UpdateEngine| {
        let cfg = PpoConfig {
            engine,
            ..cfg.clone()
        };
        let mut ppo = Ppo::new(model.clone(), cfg, device());
        let mut rng = rng_from_seed(9, 1);
        let stats = ppo.update(&s, &mut rng);
        (host_from_burn(&ppo.model), stats)
    };
    let (burn, burn_stats) = run(UpdateEngine::Burn);
    let (fused, fused_stats) = run(UpdateEngine::Fused);
    let start = host_from_burn(&model);
    // Parameters moved by 20 Adam steps of lr ~1e-3; the engines must agree far below that.
    let moved = worst_tensor_diff(&burn, &start, 0.0);
    let diff = worst_tensor_diff(&fused, &burn, 0.0);
    eprintln!("whole update: parameters moved {moved:.3e}, engines differ {diff:.3e}");
    assert!(
        moved > 1e-3,
        "the update should move the parameters ({moved})"
    );
    assert!(
        diff < 1e-4 * moved,
        "engines differ by {diff} (moved {moved})"
    );
    assert_eq!(burn_stats.learning_rate, fused_stats.learning_rate);
    assert!((burn_stats.kl - fused_stats.kl).abs() < 1e-4 * (1.0 + burn_stats.kl.abs()));
}

#[test]
fn the_frozen_actor_stays_put_on_the_fused_engine() {
    let model = model(StdKind::PerAction, 8);
    let s = storage(&model, 9);
    let mut ppo = Ppo::new(model.clone(), PpoConfig::default(), device());
    ppo.actor_frozen = true;
    ppo.update(&s, &mut rng_from_seed(1, 1));
    let (before, after) = (host_from_burn(&model), host_from_burn(&ppo.model));
    let n_actor = before.num_actor_tensors();
    for (a, b) in before.tensors()[..n_actor]
        .iter()
        .zip(&after.tensors()[..n_actor])
    {
        assert_eq!(a, b);
    }
    assert!(
        worst_tensor_diff(&after, &before, 0.0) > 0.0,
        "critic must train"
    );
}

#[test]
fn rollout_inference_on_the_fused_engine_equals_burn() {
    let model = model(StdKind::PerAction, 10);
    let s = storage(&model, 11);
    let n = s.len();
    let mut fused = Ppo::new(model.clone(), PpoConfig::default(), device());
    fused.begin_rollout();
    let (mean, values) = fused.act(&s.obs, &s.critic_obs, n);
    let burn_cfg = PpoConfig {
        engine: UpdateEngine::Burn,
        ..PpoConfig::default()
    };
    let mut burn = Ppo::new(model, burn_cfg, device());
    burn.begin_rollout();
    let (want_mean, want_values) = burn.act(&s.obs, &s.critic_obs, n);
    let dm = rel_diff(&mean, &want_mean, 1e-6);
    let dv = rel_diff(&values, &want_values, 1e-6);
    eprintln!("inference: means {dm:.2e}, values {dv:.2e}");
    assert!(dm < 1e-5 && dv < 1e-5, "means {dm}, values {dv}");
    assert_eq!(fused.values(&s.critic_obs, n), values);
}

/// A non-finite sample poisons exactly the minibatch it lands in: that step is skipped (counted,
/// weights and optimiser untouched), the others run; with every sample poisoned nothing moves.
#[test]
fn non_finite_minibatches_are_skipped_on_both_engines() {
    let model = model(StdKind::PerAction, 5);
    let mut one_bad = storage(&model, 6);
    one_bad.advantages[17] = f32::NAN;
    let mut all_bad = one_bad.clone();
    all_bad.returns.fill(f32::INFINITY);
    all_bad.advantages.fill(f32::NAN);
    let cfg = PpoConfig {
        num_mini_batches: 4,
        num_learning_epochs: 5,
        normalize_advantage: false,
        ..PpoConfig::default()
    };
    for engine in [UpdateEngine::Burn, UpdateEngine::Fused] {
        let run = |s: &RolloutStorage| {
            let cfg = PpoConfig {
                engine,
                ..cfg.clone()
            };
            let mut ppo = Ppo::new(model.clone(), cfg, device());
            let mut rng = rng_from_seed(9, 1);
            let stats = ppo.update(s, &mut rng);
            (host_from_burn(&ppo.model), stats)
        };
        let (net, stats) = run(&one_bad);
        // One poisoned sample per epoch: 5 of the 20 steps.
        assert_eq!(stats.skipped_steps, 5, "{engine:?}");
        assert!(stats.is_finite(), "{engine:?}: {stats:?}");
        assert!(
            net.tensors()
                .iter()
                .all(|t| t.iter().all(|x| x.is_finite())),
            "{engine:?}: non-finite weights"
        );
        let (net, stats) = run(&all_bad);
        assert_eq!(stats.skipped_steps, 20, "{engine:?}");
        let start = host_from_burn(&model);
        assert_eq!(
            worst_tensor_diff(&net, &start, 0.0),
            0.0,
            "{engine:?}: weights moved"
        );
    }
}
