//! Environment snapshots: a snapshot that does not fit the batch is refused with a message and
//! changes nothing, whichever part of it is wrong.

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::randomize::RandomizeConfig;

fn env() -> G1Env {
    let cfg = EnvConfig {
        num_envs: 3,
        seed: 5,
        perturb: true,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    let mut env = G1Env::new(cfg).expect("env builds");
    env.reset();
    env
}

/// `snapshot` with one array (a JSON path of object keys) cut to its first element.
fn truncated(snapshot: &[u8], path: &[&str]) -> Vec<u8> {
    let mut v: serde_json::Value = serde_json::from_slice(snapshot).unwrap();
    let mut node = &mut v;
    for key in path {
        node = node
            .get_mut(*key)
            .unwrap_or_else(|| panic!("no {key} in the snapshot"));
    }
    let array = node.as_array_mut().expect("an array");
    assert!(array.len() > 1);
    array.truncate(1);
    serde_json::to_vec(&v).unwrap()
}

#[test]
fn a_snapshot_that_does_not_fit_changes_nothing() {
    let mut env = env();
    let actions = vec![0.1f32; env.num_envs() * env.action_dim()];
    let saved = env.save_state();
    for _ in 0..5 {
        env.step(&actions);
    }
    let before = env.save_state();
    assert_ne!(before, saved, "the steps changed the state");
    // The simulator data, the command generator and the perturbation scheduler are checked in
    // that order: a bad scheduler snapshot comes after two parts that fit.
    for path in [
        &["data", "tau"][..],
        &["commands", "envs"][..],
        &["perturbations", "rngs"][..],
    ] {
        let bad = truncated(&saved, path);
        let err = env
            .load_state(&bad)
            .expect_err("a snapshot that does not fit");
        assert!(err.to_string().contains("environment snapshot"), "{err}");
        assert_eq!(
            env.save_state(),
            before,
            "{path:?}: the failed load changed the env"
        );
    }
    // The intact snapshot loads, and puts the env back where it was saved.
    assert!(env.load_state(&saved).unwrap());
    assert_eq!(env.save_state(), saved);
}
