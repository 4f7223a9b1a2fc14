//! The environment's action map on the deployed actuation: the exponential filter, per-joint
//! scales, the actuation delay in physics substeps, and what the previous-action term holds.
//!
//! Truth: the formulas of the action map written out independently here, and the simulator run
//! by hand with the targets switched at the delayed substep.

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::randomize::RandomizeConfig;
use ceer_sim::rng::SplitMix64;
use ceer_sim::{BaseKind, g1};

fn env_with(delay: usize, alpha: f64, decimation: usize) -> G1Env {
    let cfg = EnvConfig {
        num_envs: 2,
        seed: 11,
        decimation,
        action_filter: alpha,
        perturb: false,
        randomize: RandomizeConfig {
            action_delay: [delay, delay],
            ..RandomizeConfig::none()
        },
        ..EnvConfig::default()
    };
    G1Env::new(cfg).expect("env builds")
}

fn random_actions(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.range(-0.5, 0.5) as f32).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn targets_follow_the_filter_recursion_and_per_joint_scales() {
    let alpha = 0.8f32;
    let mut env = env_with(0, alpha as f64, 4);
    env.reset();
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let scale = g1::deployed_actuation(&model).unwrap().action_scale;
    let (n, nj) = (env.num_envs(), env.action_dim());
    let mut filtered = vec![0.0f32; n * nj];
    let mut rng = SplitMix64::new(3);
    for _ in 0..10 {
        let a = random_actions(&mut rng, n * nj);
        env.step(&a);
        for e in 0..n {
            for j in 0..nj {
                let i = e * nj + j;
                filtered[i] = alpha * a[i] + (1.0 - alpha) * filtered[i];
                let joint = &model.joints[j];
                let want = (q0[j] + scale[j] * filtered[i] as f64).clamp(joint.lower, joint.upper);
                let got = env.data.q_target[j * env.data.stride + e];
                assert_eq!(got, want as f32, "env {e} joint {}", joint.name);
            }
        }
    }
}

#[test]
fn the_previous_action_term_is_the_raw_action_just_sent() {
    let mut env = env_with(2, 0.9, 4);
    env.reset();
    let (n, nj, dim) = (env.num_envs(), env.action_dim(), env.obs_dim());
    // Default actor terms: angular velocity 3, gravity 3, joint positions and velocities 29 each,
    // then the previous actions.
    let offset = 3 + 3 + 2 * nj;
    let mut rng = SplitMix64::new(9);
    for _ in 0..20 {
        let a = random_actions(&mut rng, n * nj);
        let obs = env.step(&a).obs.clone();
        for e in 0..n {
            let seen = &obs[e * dim + offset..e * dim + offset + nj];
            assert_eq!(bits(seen), bits(&a[e * nj..(e + 1) * nj]), "env {e}");
        }
    }
}

/// A delay of a whole policy step (4 substeps) leaves that step's physics as a zero action's;
/// a delay of 2 equals 2 substeps at the old targets and 2 at the new ones.
#[test]
fn the_delay_switches_targets_at_the_right_substep() {
    let mut rng = SplitMix64::new(5);
    let nj = 29;
    let a = random_actions(&mut rng, 2 * nj);
    let zeros = vec![0.0f32; 2 * nj];

    let mut delayed = env_with(4, 0.9, 4);
    let mut still = env_with(0, 0.9, 4);
    delayed.reset();
    still.reset();
    delayed.step(&a);
    still.step(&zeros);
    assert_eq!(bits(&delayed.state.q), bits(&still.state.q));
    assert_eq!(bits(&delayed.state.base_pos), bits(&still.state.base_pos));
    // The targets are in place for the next step.
    delayed.step(&zeros);
    let mut once = env_with(0, 0.9, 4);
    once.reset();
    once.step(&a);
    assert_ne!(bits(&delayed.state.q), bits(&once.state.q));

    // Delay 2 of 4 substeps vs. the same physics by hand: an env with 2-substep policy steps,
    // a zero action (old targets) for one step, then the action (the filter state is still 0,
    // so the filtered action is the same α·a).
    let mut half = env_with(2, 0.9, 4);
    half.reset();
    half.step(&a);
    let mut by_hand = env_with(0, 0.9, 2);
    by_hand.reset();
    by_hand.step(&zeros);
    by_hand.step(&a);
    assert_eq!(bits(&half.state.q), bits(&by_hand.state.q));
    assert_eq!(bits(&half.state.qd), bits(&by_hand.state.qd));
    assert_eq!(bits(&half.state.base_quat), bits(&by_hand.state.base_quat));
}

#[test]
fn a_delay_longer_than_the_policy_step_is_an_error() {
    let cfg = EnvConfig {
        num_envs: 1,
        decimation: 4,
        randomize: RandomizeConfig {
            action_delay: [0, 5],
            ..RandomizeConfig::none()
        },
        ..EnvConfig::default()
    };
    let e = G1Env::new(cfg).err().expect("must fail").to_string();
    assert!(
        e.contains("action_delay") && e.contains("decimation"),
        "{e}"
    );
}
