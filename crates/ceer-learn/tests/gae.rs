//! GAE and time-out bootstrapping against hand-computed examples.

use ceer_learn::storage::{RolloutStorage, Transition, gae, normalize_in_place};

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-6, "{a:?} != {b:?}");
    }
}

/// T = 3, N = 1, γ = λ = 0.5, r = [1, 2, 3], V = [0.5, 1, 1.5], V_T = 2, no dones:
/// t=2: δ = 3 + 0.5·2 − 1.5 = 2.5, A = 2.5, R = 4
/// t=1: δ = 2 + 0.5·1.5 − 1 = 1.75, A = 1.75 + 0.25·2.5 = 2.375, R = 3.375
/// t=0: δ = 1 + 0.5·1 − 0.5 = 1, A = 1 + 0.25·2.375 = 1.59375, R = 2.09375
#[test]
fn gae_without_dones_matches_hand_computation() {
    let (mut adv, mut ret) = (vec![0.0; 3], vec![0.0; 3]);
    gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[0.0; 3],
        &[2.0],
        0.5,
        0.5,
        &mut adv,
        &mut ret,
    );
    close(&adv, &[1.59375, 2.375, 2.5]);
    close(&ret, &[2.09375, 3.375, 4.0]);
}

/// Same data with the episode ending at t=1 (d_1 = 1): the recursion is cut there.
/// t=2: A = 2.5; t=1: δ = 2 − 1 = 1, A = 1; t=0: δ = 1, A = 1 + 0.25·1 = 1.25.
/// A second environment (N = 2, interleaved `[T, N]`) with r = 0, V = 0, V_T = 4:
/// t=2: A = 0.5·4 = 2; t=1: A = 0.25·2 = 0.5; t=0: A = 0.125.
#[test]
fn gae_cuts_at_dones_and_keeps_envs_apart() {
    let rewards = [1.0, 0.0, 2.0, 0.0, 3.0, 0.0];
    let values = [0.5, 0.0, 1.0, 0.0, 1.5, 0.0];
    let dones = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let (mut adv, mut ret) = (vec![0.0; 6], vec![0.0; 6]);
    gae(
        &rewards,
        &values,
        &dones,
        &[2.0, 4.0],
        0.5,
        0.5,
        &mut adv,
        &mut ret,
    );
    close(&adv, &[1.25, 0.125, 1.0, 0.5, 2.5, 2.0]);
}

fn storage_with(terminated: bool, truncated: bool) -> RolloutStorage {
    let mut s = RolloutStorage::new(3, 1, 1, 1, 1);
    let rewards = [1.0, 2.0, 3.0];
    let values = [0.5, 1.0, 1.5];
    for t in 0..3 {
        let end = t == 1;
        s.add(
            &Transition {
                obs: &[0.0],
                critic_obs: &[0.0],
                actions: &[0.0],
                action_mean: &[0.0],
                log_prob: &[0.0],
                values: &values[t..t + 1],
                rewards: &rewards[t..t + 1],
                terminated: &[end && terminated],
                truncated: &[end && truncated],
            },
            0.5,
        );
    }
    s.compute_returns(&[2.0], 0.5, 0.5, false);
    s
}

/// A time-out at t=1 adds γ·V(s_1) = 0.5·1 to r_1 (rsl_rl), then cuts the recursion:
/// r_1 = 2.5, A_1 = 2.5 − 1 = 1.5, A_0 = 1 + 0.5·1 − 0.5 + 0.25·1.5 = 1.375.
/// A true termination keeps r_1 = 2: A_1 = 1, A_0 = 1.25.
#[test]
fn timeouts_are_bootstrapped_terminations_are_not() {
    let s = storage_with(false, true);
    close(&s.rewards, &[1.0, 2.5, 3.0]);
    close(&s.dones, &[0.0, 1.0, 0.0]);
    close(&s.advantages, &[1.375, 1.5, 2.5]);
    let s = storage_with(true, false);
    close(&s.rewards, &[1.0, 2.0, 3.0]);
    close(&s.advantages, &[1.25, 1.0, 2.5]);
}

/// [1, 2, 3]: mean 2, unbiased std 1 → [−1, 0, 1].
#[test]
fn advantage_normalisation_uses_unbiased_std() {
    let mut x = vec![1.0, 2.0, 3.0];
    normalize_in_place(&mut x);
    close(&x, &[-1.0, 0.0, 1.0]);
}
