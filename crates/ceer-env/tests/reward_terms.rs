//! Per-term episode reward sums: every ended episode's terms add up to its return, the
//! termination column holds exactly the fall penalty, the `alive` column is `alive · dt · length`,
//! and the per-step rewards the environment returned sum to the same return. A robot that stands
//! through its episode reports both feet loaded in every step.

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::randomize::RandomizeConfig;
use ceer_env::terms::{EPISODE_REWARD_NAMES, REWARD_NAMES};

#[test]
fn episode_term_sums_add_up_to_the_return() {
    let n = 4;
    let mut cfg = EnvConfig {
        num_envs: n,
        seed: 11,
        perturb: false,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    cfg.terminations.episode_s = 1.0;
    let (alive_weight, termination) = (cfg.rewards.alive, cfg.rewards.termination);
    let mut env = G1Env::new(cfg).expect("env builds");
    let dt = env.policy_dt();
    let nj = env.action_dim();
    env.reset();
    // Envs 0 and 1 stand (time-outs after 50 steps); 2 and 3 are thrown over by huge actions.
    let mut actions = vec![0.0f32; n * nj];
    for (i, a) in actions[2 * nj..].iter_mut().enumerate() {
        *a = if i % 2 == 0 { 40.0 } else { -40.0 };
    }
    let mut step_sums = vec![0.0f64; n];
    let (mut timeouts, mut falls) = (0, 0);
    for _ in 0..160 {
        let out = env.step(&actions).clone();
        for (sum, r) in step_sums.iter_mut().zip(&out.rewards) {
            *sum += f64::from(*r);
        }
        for ep in &out.episodes {
            assert_eq!(ep.reward_terms.len(), EPISODE_REWARD_NAMES.len());
            let total: f64 = ep.reward_terms.iter().sum();
            let scale = ep.ret.abs().max(1.0);
            assert!(
                (total - ep.ret).abs() <= 1e-9 * scale,
                "env {}: terms sum to {total}, return {}",
                ep.env,
                ep.ret
            );
            // Independent of the bookkeeping: the f32 per-step rewards of the episode.
            assert!(
                (step_sums[ep.env] - ep.ret).abs() <= 1e-4 * scale,
                "env {}: step rewards sum to {}, return {}",
                ep.env,
                step_sums[ep.env],
                ep.ret
            );
            step_sums[ep.env] = 0.0;
            let term = |name: &str| {
                let i = EPISODE_REWARD_NAMES
                    .iter()
                    .position(|n| *n == name)
                    .unwrap();
                ep.reward_terms[i]
            };
            let alive = alive_weight * dt * ep.length as f64;
            assert!(
                (term("alive") - alive).abs() <= 1e-9,
                "alive {}",
                term("alive")
            );
            let loaded = ep.foot_loaded_fraction.expect("G1Env tracks the feet");
            if ep.fell {
                falls += 1;
                assert_eq!(term("termination"), termination);
                assert!(loaded.iter().all(|f| (0.0..=1.0).contains(f)), "{loaded:?}");
            } else {
                timeouts += 1;
                assert_eq!(term("termination"), 0.0);
                assert_eq!(ep.length, 50);
                // Standing for the whole second: both feet loaded at every step.
                assert_eq!(loaded, [1.0, 1.0], "env {}", ep.env);
            }
        }
    }
    assert!(timeouts >= 4, "{timeouts} time-outs");
    assert!(falls >= 2, "{falls} falls");
}

#[test]
fn episode_names_are_the_reward_terms_then_termination() {
    assert_eq!(EPISODE_REWARD_NAMES[..REWARD_NAMES.len()], REWARD_NAMES);
    assert_eq!(EPISODE_REWARD_NAMES.last(), Some(&"termination"));
}
