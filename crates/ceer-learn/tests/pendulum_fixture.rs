//! Replays rollouts of gymnasium 1.4.0's Pendulum-v1 (scripts/gen_pendulum_fixture.py).

use ceer_learn::VecEnv;
use ceer_learn::tasks::pendulum::{
    MAX_EPISODE_STEPS, PendulumObs, PendulumVecEnv, pendulum_obs, pendulum_step,
};
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/pendulum_gymnasium.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn dynamics_observation_and_reward_match_gymnasium() {
    let fx = fixture();
    let mut checked = 0;
    for case in fx["cases"].as_array().unwrap() {
        let (mut th, mut w) = (f(&case["initial_state"][0]), f(&case["initial_state"][1]));
        for step in case["steps"].as_array().unwrap() {
            let (nth, nw, r) = pendulum_step(th, w, f(&step["action"]) as f32);
            let obs = pendulum_obs(nth, nw);
            assert!(
                (nth - f(&step["state"][0])).abs() < 1e-9,
                "theta at {checked}"
            );
            assert!(
                (nw - f(&step["state"][1])).abs() < 1e-9,
                "theta_dot at {checked}"
            );
            assert!((r - f(&step["reward"])).abs() < 1e-6, "reward at {checked}");
            for k in 0..3 {
                assert!(
                    (obs[k] as f64 - f(&step["obs"][k])).abs() < 1e-6,
                    "obs at {checked}"
                );
            }
            (th, w) = (nth, nw);
            checked += 1;
        }
    }
    assert_eq!(checked, 620);
}

#[test]
fn vec_env_rewards_and_time_limit_match_gymnasium() {
    let fx = fixture();
    for case in fx["cases"].as_array().unwrap() {
        let mut env = PendulumVecEnv::new(1, 0, PendulumObs::Full);
        env.set_state(
            0,
            f(&case["initial_state"][0]),
            f(&case["initial_state"][1]),
        );
        let steps = case["steps"].as_array().unwrap();
        for (i, step) in steps.iter().enumerate() {
            let out = env.step(&[f(&step["action"]) as f32]);
            assert!((out.rewards[0] as f64 - f(&step["reward"])).abs() < 1e-5);
            assert_eq!(out.truncated[0], step["truncated"].as_bool().unwrap());
            assert!(!out.terminated[0]);
            if out.truncated[0] {
                assert_eq!(i + 1, MAX_EPISODE_STEPS);
                assert_eq!(out.episodes.len(), 1);
                let total: f64 = steps.iter().map(|s| f(&s["reward"])).sum();
                assert!((out.episodes[0].ret - total).abs() < 1e-6);
                assert_eq!(out.episodes[0].length, MAX_EPISODE_STEPS);
            } else {
                let o = &out.obs.obs;
                assert!((o[2] as f64 - f(&step["obs"][2])).abs() < 1e-6);
            }
        }
    }
}
