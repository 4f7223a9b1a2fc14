//! A short Pendulum run improves clearly over a random policy.

use ceer_learn::random::rng_from_seed;
use ceer_learn::tasks::pendulum::{PendulumObs, PendulumVecEnv, anchor_config};
use ceer_learn::{Runner, VecEnv};
use rand::Rng;

/// Mean return of uniformly random torques over 20 episodes.
fn random_policy_return() -> f64 {
    let mut env = PendulumVecEnv::new(20, 99, PendulumObs::Full);
    let mut rng = rng_from_seed(1, 0);
    let mut total = 0.0;
    for _ in 0..200 {
        let a: Vec<f32> = (0..20).map(|_| rng.random_range(-2.0..2.0)).collect();
        total += env.step(&a).episodes.iter().map(|e| e.ret).sum::<f64>();
    }
    total / 20.0
}

#[test]
fn hundred_thousand_steps_beat_a_random_policy() {
    let random = random_policy_return();
    assert!(
        (-1500.0..-900.0).contains(&random),
        "random policy {random}"
    );
    let cfg = anchor_config(12345);
    let env = PendulumVecEnv::new(cfg.runner.num_envs, 12345, PendulumObs::Full);
    let mut runner = Runner::new(env, cfg).unwrap();
    runner.learn(25, |_, _| Ok(())).unwrap(); // 25 × 4096 = 102 400 steps
    let mut eval = PendulumVecEnv::new(20, 777, PendulumObs::Full);
    let returns = runner.evaluate(&mut eval, 400).unwrap();
    assert_eq!(returns.len(), 20);
    let mean = returns.iter().sum::<f64>() / 20.0;
    assert!(mean > random + 500.0, "trained {mean} vs random {random}");
    assert!(mean > -500.0, "trained {mean}");
}

/// `policy.max_std` projects the std after every update: a run that starts at std 1.0 with a
/// 0.25 ceiling is at 0.25 after its first update (to f32 rounding of the log) and never above
/// it, on the fused and the burn engine; without a ceiling it stays above 0.5.
#[test]
fn max_std_caps_the_action_std_after_every_update() {
    for engine in [
        ceer_learn::UpdateEngine::Fused,
        ceer_learn::UpdateEngine::Burn,
    ] {
        let mut cfg = anchor_config(3);
        cfg.runner.num_envs = 8;
        cfg.ppo.num_steps_per_env = 16;
        cfg.ppo.engine = engine;
        cfg.policy.init_noise_std = 1.0;
        let free = {
            let env = PendulumVecEnv::new(8, 3, PendulumObs::Full);
            let mut r = Runner::new(env, cfg.clone()).unwrap();
            r.learn(2, |_, _| Ok(())).unwrap();
            r.ppo.model.actor.log_std_vec()
        };
        assert!(free.iter().all(|l| l.exp() > 0.5), "{free:?}");
        cfg.policy.max_std = 0.25;
        let env = PendulumVecEnv::new(8, 3, PendulumObs::Full);
        let mut r = Runner::new(env, cfg).unwrap();
        r.learn(2, |_, _| Ok(())).unwrap();
        // The first update would leave the std near 1: it ends at the ceiling. Later updates
        // may move it below, never above.
        assert!(
            (r.history[0].action_std - 0.25).abs() < 1e-6,
            "{engine:?}: {}",
            r.history[0].action_std
        );
        let capped = r.ppo.model.actor.log_std_vec();
        assert!(
            capped.iter().all(|l| l.exp() <= 0.25 + 1e-6),
            "{engine:?}: {capped:?}"
        );
    }
}
