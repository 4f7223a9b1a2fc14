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
