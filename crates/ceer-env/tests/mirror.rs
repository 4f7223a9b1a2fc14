//! `ceer_env::mirror`: the observation mirror is an involution on every term layout, agrees with
//! the struct-level command mirror, and is what a mirrored G1 observes: a G1 driven by random
//! actions under an asymmetric command and its mirror image (mirrored command, mirrored actions)
//! observe each other's mirrored observations, actor and critic, for 20 policy steps.

use ceer_env::commands::Interface;
use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::mirror::{
    SignedPermutation, action_mirror, command_mirror, mirror_command, obs_mirror,
};
use ceer_env::randomize::RandomizeConfig;
use ceer_env::terms::ObsTerm;
use ceer_sim::rng::SplitMix64;

fn assert_involution(p: &SignedPermutation, what: &str) {
    for i in 0..p.len() {
        assert_eq!(p.src[p.src[i]], i, "{what}: index {i}");
        assert_eq!(p.sign[i] * p.sign[p.src[i]], 1.0, "{what}: sign {i}");
    }
}

#[test]
fn every_term_mirror_is_an_involution() {
    let env = G1Env::new(EnvConfig {
        num_envs: 1,
        ..EnvConfig::default()
    })
    .unwrap();
    let all = [
        ObsTerm::BaseAngVel,
        ObsTerm::ProjectedGravity,
        ObsTerm::BaseLinVel,
        ObsTerm::JointPos,
        ObsTerm::JointVel,
        ObsTerm::PrevActions,
        ObsTerm::Command,
        ObsTerm::ExternalForces,
        ObsTerm::Friction,
        ObsTerm::GaitPhase,
        ObsTerm::Payload,
        ObsTerm::FootContacts,
        ObsTerm::HandPos,
        ObsTerm::ArmReference,
        ObsTerm::ArmFeedforward,
        ObsTerm::RootPosError,
        ObsTerm::RootHeadingError,
    ];
    for interface in [Interface::Kp3, Interface::Kp5] {
        let p = obs_mirror(&all, 3, env.model(), interface, env.perturbed_bodies()).unwrap();
        let width: usize = all
            .iter()
            .map(|t| t.dim(env.model(), interface, env.perturbed_bodies().len()))
            .sum();
        assert_eq!(p.len(), 3 * width);
        assert_involution(&p, &format!("{interface:?}"));
    }
    assert_involution(&action_mirror(env.model()).unwrap(), "actions");
}

#[test]
fn the_command_mirror_agrees_with_the_mirrored_command() {
    let env = G1Env::new(EnvConfig {
        num_envs: 1,
        ..EnvConfig::default()
    })
    .unwrap();
    let mut c = *env.nominal_command(0);
    c.lin_vel = [0.3, 0.1];
    c.yaw_rate = 0.4;
    c.hand_pos[0][1] += 0.05;
    c.hand_pos[1][0] -= 0.07;
    // An asymmetric hand orientation (30° about an oblique axis).
    let (s, k) = (15f64.to_radians().sin(), 15f64.to_radians().cos());
    let n = (1.0f64 + 4.0 + 9.0).sqrt();
    c.hand_quat[0] = [k, s / n, 2.0 * s / n, 3.0 * s / n];
    c.foot_pos[1] = [0.1, -0.2, 0.03];
    for interface in [Interface::Kp3, Interface::Kp5] {
        let len = ceer_env::commands::Command::obs_len(interface);
        let (mut a, mut b) = (vec![0.0f32; len], vec![0.0f32; len]);
        c.write_obs(interface, &mut a);
        mirror_command(&c).write_obs(interface, &mut b);
        let mut m = vec![0.0f32; len];
        command_mirror(interface).apply_row(&a, &mut m);
        for i in 0..len {
            assert!(
                (m[i] - b[i]).abs() < 1e-6,
                "{interface:?} value {i}: {} vs {}",
                m[i],
                b[i]
            );
        }
    }
}

/// Bound on |obs₁ − M(obs₀)|. The simulator keeps a G1 and its mirror image mirrored to about
/// 1e-4 in pose (`ceer-sim/tests/mirror.rs`); joint rates amplify that. Measured 1.55e-2, on
/// the waist roll rate (0.033 rad/s), the joint that carries the torso whose centre of mass
/// sits 0.68 mm off the symmetry plane in the G1 model. A sign error in any term that moves
/// (angular velocity, gravity, joints, actions: values of 0.1–1) would show as 0.1–2.
const OBS_TOL: f32 = 3e-2;

#[test]
fn a_mirrored_g1_observes_the_mirrored_observation() {
    let mut cfg = EnvConfig {
        num_envs: 2,
        seed: 3,
        perturb: false,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    // Observation noise is drawn per env, not mirrored.
    cfg.obs.noise.clear();
    let mut env = G1Env::new(cfg).unwrap();
    env.set_auto_reset(false);
    let mut c = *env.nominal_command(0);
    c.hand_pos[0][1] += 0.05;
    c.hand_pos[1][2] += 0.04;
    env.freeze_commands(Some(vec![c, mirror_command(&c)]))
        .unwrap();
    env.reset();
    let cfg = env.config().clone();
    let interface = cfg.commands.interface;
    let actor = obs_mirror(
        &cfg.obs.actor,
        cfg.obs.history,
        env.model(),
        interface,
        env.perturbed_bodies(),
    )
    .unwrap();
    let critic = obs_mirror(
        &cfg.obs.critic,
        1,
        env.model(),
        interface,
        env.perturbed_bodies(),
    )
    .unwrap();
    let act = action_mirror(env.model()).unwrap();
    let nj = env.action_dim();
    let mut rng = SplitMix64::new(9);
    let mut worst = [0.0f32; 2];
    let mut worst_at = [(0usize, 0usize, 0.0f32); 2];
    for step in 0..20 {
        let a0: Vec<f32> = (0..nj).map(|_| rng.range(-0.3, 0.3) as f32).collect();
        let mut a1 = vec![0.0; nj];
        act.apply_row(&a0, &mut a1);
        let out = env.step(&[a0, a1].concat()).clone();
        assert!(
            !out.terminated[0] && !out.terminated[1],
            "step {step}: a fall"
        );
        for (k, (p, obs)) in [(&actor, &out.obs), (&critic, &out.critic_obs)]
            .into_iter()
            .enumerate()
        {
            let w = p.len();
            let mut m = vec![0.0f32; w];
            p.apply_row(&obs[..w], &mut m);
            for i in 0..w {
                let gap = (m[i] - obs[w + i]).abs();
                if gap > worst[k] {
                    worst_at[k] = (i, step, m[i]);
                }
                worst[k] = worst[k].max(gap);
                assert!(
                    gap < OBS_TOL,
                    "step {step}, {} value {i}: mirrored {} vs {}",
                    ["actor", "critic"][k],
                    m[i],
                    obs[w + i]
                );
            }
        }
    }
    eprintln!(
        "largest gap over 20 steps: actor {:.2e}, critic {:.2e} (value, step, magnitude: {:?})",
        worst[0], worst[1], worst_at
    );
}
