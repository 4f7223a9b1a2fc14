//! Command residuals (the Stage-2 high-level action) reach the backbone's observation through the
//! environment's own observation builder: the newest frame shows `nominal + residual`, older
//! frames keep what was sent then, and a zero residual changes nothing.

#![allow(clippy::needless_range_loop)]

use ceer_env::commands::{Command, Interface};
use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::randomize::RandomizeConfig;
use ceer_env::residual::CommandResidual;
use ceer_sim::rng::SplitMix64;

fn env(history: usize) -> G1Env {
    let mut cfg = EnvConfig {
        num_envs: 3,
        seed: 4,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    cfg.obs.history = history;
    G1Env::new(cfg).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn command_obs(c: &Command) -> Vec<f32> {
    let mut out = vec![0.0; Command::obs_len(Interface::Kp3)];
    c.write_obs(Interface::Kp3, &mut out);
    out
}

/// Offset of the command inside one actor frame with the default terms.
fn command_offset(env: &G1Env) -> usize {
    3 + 3 + 3 * env.action_dim()
}

#[test]
fn a_zero_residual_changes_nothing() {
    let (mut a, mut b) = (env(2), env(2));
    a.reset();
    b.reset();
    let mut rng = SplitMix64::new(1);
    for _ in 0..30 {
        let act: Vec<f32> = (0..3 * a.action_dim())
            .map(|_| rng.range(-0.3, 0.3) as f32)
            .collect();
        let before = a.step(&act).clone();
        let after = a
            .set_command_residuals(&[CommandResidual::default(); 3])
            .unwrap()
            .clone();
        assert_eq!(bits(&before.obs), bits(&after.obs));
        assert_eq!(bits(&before.critic_obs), bits(&after.critic_obs));
        let twin = b.step(&act);
        assert_eq!(bits(&twin.obs), bits(&after.obs));
    }
}

#[test]
fn the_newest_frame_shows_the_sent_command_and_older_frames_keep_theirs() {
    let mut e = env(3);
    e.reset();
    let zeros = vec![0.0f32; 3 * e.action_dim()];
    e.step(&zeros);
    let before = e.step(&zeros).obs.clone();
    let mut r = [CommandResidual::default(); 3];
    r[1].hand_pos = [[0.05, -0.02, 0.1], [0.0, 0.03, -0.04]];
    r[1].lin_vel = [0.2, 0.0];
    r[2].yaw_rate = -0.3;
    let out = e.set_command_residuals(&r).unwrap().obs.clone();
    let (fd, off, n_cmd) = (
        e.obs_dim() / 3,
        command_offset(&e),
        Command::obs_len(Interface::Kp3),
    );
    for env_i in 0..3 {
        let sent = r[env_i].apply(e.nominal_command(env_i));
        assert_eq!(e.sent_command(env_i), &sent);
        let base = env_i * e.obs_dim();
        // Older frames (0, 1) unchanged; the newest frame's command is the sent one.
        assert_eq!(
            bits(&out[base..base + 2 * fd]),
            bits(&before[base..base + 2 * fd])
        );
        let newest = base + 2 * fd + off;
        assert_eq!(
            bits(&out[newest..newest + n_cmd]),
            bits(&command_obs(&sent))
        );
    }
    // The residual holds over the next step: the next newest frame shows it on the new nominal.
    let next = e.step(&zeros).obs.clone();
    let sent = r[1].apply(e.nominal_command(1));
    let newest = e.obs_dim() + 2 * fd + off;
    assert_eq!(
        bits(&next[newest..newest + n_cmd]),
        bits(&command_obs(&sent))
    );
}

#[test]
fn bad_residuals_are_errors() {
    let mut e = env(1);
    e.reset();
    let msg = e
        .set_command_residuals(&[CommandResidual::default(); 2])
        .err()
        .unwrap()
        .to_string();
    assert!(msg.contains("2 command residuals for 3"), "{msg}");
    let mut r = [CommandResidual::default(); 3];
    r[2].hand_pos[0][1] = f64::NAN;
    let msg = e.set_command_residuals(&r).err().unwrap().to_string();
    assert!(msg.contains("environment 2"), "{msg}");
}
