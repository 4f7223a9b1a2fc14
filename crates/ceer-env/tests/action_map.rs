//! One policy path: the previous-action observation is the raw action last sent, and the
//! stiffness protocol's policy sees exactly the observations of a plain `G1Env` run with the same
//! forces (filter, delay, history and observation noise on).

use ceer_env::env::{EnvConfig, EnvStep, G1Env};
use ceer_env::geometry::quat_to_mat;
use ceer_env::policy::{EnvPolicy, PolicyError};
use ceer_env::protocol::{
    EvalPerturbationConfig, ProtocolConfig, eval_trials, run_env_stiffness_protocol_observed,
};
use ceer_env::terms::ObsTerm;
use ceer_sim::g1;
use ceer_sim::rng::SplitMix64;

/// Offset of the `PrevActions` term in one actor frame.
fn prev_actions_offset(env: &G1Env) -> usize {
    let iface = env.cfg.commands.interface;
    let n_pert = env.perturbed_bodies().len();
    env.cfg
        .obs
        .actor
        .iter()
        .take_while(|t| **t != ObsTerm::PrevActions)
        .map(|t| t.dim(&env.model, iface, n_pert))
        .sum()
}

#[test]
fn prev_actions_is_the_action_just_sent() {
    let cfg = EnvConfig {
        num_envs: 3,
        seed: 5,
        // A filter: the observed action must be the raw one, not the filtered target.
        action_filter: 0.5,
        ..EnvConfig::default()
    };
    let mut env = G1Env::new(cfg).unwrap();
    env.set_auto_reset(false);
    let (n, nj) = (env.num_envs(), env.action_dim());
    let fd = env.obs_dim() / env.cfg.obs.history;
    let off = prev_actions_offset(&env);
    let first = env.reset().obs.clone();
    for e in 0..n {
        let prev = &first[e * fd + off..e * fd + off + nj];
        assert!(prev.iter().all(|a| *a == 0.0), "after a reset: zeros");
    }
    let mut rng = SplitMix64::new(17);
    for k in 0..20 {
        let mut actions: Vec<f32> = (0..n * nj).map(|_| rng.range(-0.3, 0.3) as f32).collect();
        if k == 7 {
            actions[3] = f32::NAN; // applied (and observed) as 0
        }
        let out = env.step(&actions);
        for e in 0..n {
            // History 1: the newest (only) frame of env e.
            let seen = &out.obs[e * fd + off..e * fd + off + nj];
            for j in 0..nj {
                let sent = actions[e * nj + j];
                let want = if sent.is_finite() { sent } else { 0.0 };
                assert_eq!(
                    seen[j].to_bits(),
                    want.to_bits(),
                    "step {k}, env {e}, joint {j}: observed {} sent {want}",
                    seen[j]
                );
            }
        }
        assert_eq!(
            env.last_sent_actions()[3],
            if k == 7 { 0.0 } else { actions[3] }
        );
    }
}

/// A fixed deterministic policy: `a = 0.1 tanh(W o)` with `W` drawn once.
struct Linear {
    w: Vec<f32>,
    obs_dim: usize,
    action_dim: usize,
}

impl Linear {
    fn new(obs_dim: usize, action_dim: usize) -> Self {
        let mut rng = SplitMix64::new(99);
        let k = 1.0 / (obs_dim as f64).sqrt();
        Self {
            w: (0..obs_dim * action_dim)
                .map(|_| rng.range(-k, k) as f32)
                .collect(),
            obs_dim,
            action_dim,
        }
    }

    fn actions(&self, obs: &[f32]) -> Vec<f32> {
        obs.chunks(self.obs_dim)
            .flat_map(|o| {
                (0..self.action_dim).map(move |a| {
                    let row = &self.w[a * self.obs_dim..(a + 1) * self.obs_dim];
                    let z: f32 = row.iter().zip(o).map(|(w, x)| w * x).sum();
                    0.1 * z.tanh()
                })
            })
            .collect()
    }
}

impl EnvPolicy for Linear {
    fn name(&self) -> String {
        "linear".into()
    }
    fn act(&mut self, step: &EnvStep, _n: usize) -> Result<Vec<f32>, PolicyError> {
        Ok(self.actions(&step.obs))
    }
}

fn eval_env_config(n_envs: usize) -> EnvConfig {
    let mut cfg = EnvConfig {
        num_envs: n_envs,
        seed: 21,
        action_filter: 0.6,
        ..EnvConfig::default()
    };
    cfg.obs.history = 3;
    cfg.randomize = ceer_env::randomize::RandomizeConfig::none();
    cfg.randomize.action_delay = [2, 2];
    cfg
}

/// Fraction of the trial force at policy step `k` of a 50-step settle and a 25-step ramp.
fn force_scale(k: usize) -> f64 {
    match k {
        0..50 => 0.0,
        50..75 => (k + 1 - 50) as f64 / 25.0,
        _ => 1.0,
    }
}

#[test]
fn protocol_observations_equal_a_plain_env_run_with_the_same_forces() {
    let perturbation = EvalPerturbationConfig {
        magnitudes_n: vec![10.0, 30.0],
        settle_s: 1.0,
        ramp_s: 0.5,
        hold_s: 2.5,
        measure_s: 0.5,
    };
    let trials = eval_trials(&perturbation.magnitudes_n);
    let n = trials.len() + 1;
    let protocol = ProtocolConfig {
        perturbation,
        ..ProtocolConfig::default()
    };
    // The protocol's run, recording what the policy was given at every step.
    let mut env = G1Env::new(eval_env_config(n)).unwrap();
    let mut policy = Linear::new(env.obs_dim(), env.action_dim());
    let mut seen: Vec<Vec<f32>> = Vec::new();
    let report =
        run_env_stiffness_protocol_observed(&mut env, &mut policy, &protocol, &mut |_, s| {
            seen.push(s.obs.clone())
        })
        .unwrap();
    assert_eq!(seen.len(), 200, "50 + 25 + 125 policy steps");
    assert_eq!(report.trials.len(), trials.len());

    // A plain env: the same settings, forces written by hand before every step.
    let mut plain = G1Env::new(eval_env_config(n)).unwrap();
    plain.set_auto_reset(false);
    plain.freeze_commands_at_nominal();
    plain.cfg.perturb = false;
    let model = plain.model.clone();
    let ee: Vec<(usize, [f32; 3])> = g1::HAND_FRAMES
        .iter()
        .map(|name| {
            let f = &model.frames[model.frame_index(name).unwrap()];
            (f.body, f.pose.pos.map(|x| x as f32))
        })
        .collect();
    let mut actions = policy.actions(&plain.reset().obs);
    for (k, want) in seen.iter().enumerate() {
        for (e, t) in trials.iter().enumerate() {
            let s = plain.state.stride;
            let q: [f64; 4] = std::array::from_fn(|c| f64::from(plain.state.base_quat[c * s + e]));
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            let rot = quat_to_mat(q.map(|v| v / norm));
            let f_root = t.force_root().map(|f| f * force_scale(k));
            let f_world: [f32; 3] =
                std::array::from_fn(|r| (0..3).map(|c| rot[r][c] * f_root[c]).sum::<f64>() as f32);
            let (body, offset) = ee[t.hand as usize];
            plain.data.set_external_force(e, body, f_world, offset);
        }
        let out = plain.step(&actions);
        assert_eq!(out.obs.len(), want.len());
        let same = out
            .obs
            .iter()
            .zip(want)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "policy step {k}: observations differ");
        actions = policy.actions(&out.obs);
    }
}

/// The gait leg feed-forward adds exactly the gait clock's swing flexion to the hip pitch, knee
/// and ankle pitch targets (the clock the policy observed when choosing the action), and nothing
/// to any other joint: two identical batches, with and without it, fed zero actions under a
/// walking command, differ in their joint targets by those offsets alone.
#[test]
fn leg_feedforward_adds_the_swing_flexion_to_the_targets() {
    use ceer_env::commands::Command;
    use ceer_env::terms::GaitClock;
    let make = |leg_feedforward: bool| {
        let mut cfg = EnvConfig {
            num_envs: 1,
            seed: 9,
            leg_feedforward,
            perturb: false,
            ..EnvConfig::default()
        };
        cfg.randomize = ceer_env::randomize::RandomizeConfig::none();
        let mut env = G1Env::new(cfg).unwrap();
        env.set_auto_reset(false);
        let walk = Command {
            lin_vel: [0.3, 0.0],
            ..env.commands.nominal.command()
        };
        env.freeze_commands(Some(vec![walk])).unwrap();
        env.reset();
        (env, walk)
    };
    let (mut plain, walk) = make(false);
    let (mut ff, _) = make(true);
    let joint = |n: &str| plain.model.joint_index(n).unwrap();
    let legs = ["left", "right"]
        .map(|side| ceer_env::terms::LEG_REFERENCE_JOINTS.map(|j| joint(&format!("{side}_{j}"))));
    let gait_cfg = plain.cfg.gait.clone();
    let mut clock = GaitClock::default();
    clock.advance(&gait_cfg, &walk, 0.0);
    let zeros = vec![0.0f32; plain.action_dim()];
    let mut max_offset = 0.0f64;
    for _ in 0..60 {
        plain.step(&zeros);
        ff.step(&zeros);
        let mut expected = vec![0.0; plain.action_dim()];
        for (f, joints) in legs.iter().enumerate() {
            for (&j, d) in joints
                .iter()
                .zip(clock.leg_reference(&gait_cfg, f, &walk, 0.6))
            {
                expected[j] = d;
                max_offset = max_offset.max(d.abs());
            }
        }
        for (j, want) in expected.iter().enumerate() {
            let i = j * plain.data.stride;
            let got = (ff.data.q_target[i] - plain.data.q_target[i]) as f64;
            assert!(
                (got - want).abs() < 1e-5,
                "joint {j}: target difference {got}, expected {want}"
            );
        }
        clock.advance(&gait_cfg, &walk, plain.policy_dt());
    }
    // 60 steps (1.2 s) span both feet's swings, so the test saw the full flexion.
    assert!(
        max_offset > 1.9 * gait_cfg.swing_joint_amplitude,
        "{max_offset}"
    );
}

/// The arm gravity compensation adds exactly `τ_g(q_ik) / kp` (the torque that holds the arm at
/// its IK solution, `ArmIk::gravity_torques`, over the nominal kp) to each arm joint's target and
/// nothing elsewhere: two identical walkers' batches with the arm feed-forward, with and without
/// the compensation, fed zero actions under the same moving hand commands. The offsets are
/// large enough to matter on the deployed gains (> 0.1 rad at the shoulder).
#[test]
fn arm_gravity_compensation_adds_gravity_over_kp_to_the_arm_targets() {
    let make = |arm_gravity_comp: bool| {
        let mut cfg = EnvConfig {
            num_envs: 2,
            seed: 4,
            arm_feedforward: true,
            arm_gravity_comp,
            perturb: false,
            ..EnvConfig::default()
        };
        cfg.randomize = ceer_env::randomize::RandomizeConfig::none();
        let mut env = G1Env::new(cfg).unwrap();
        env.set_auto_reset(false);
        env.reset();
        env
    };
    let (mut plain, mut comp) = (make(false), make(true));
    assert!(plain.arm_gravity_offset(0).is_none());
    let (ik, joints) = comp
        .arm_ik()
        .map(|(ik, j)| (ik.gravity_torques(0, &[0.0; 7]), j))
        .unwrap();
    assert!(ik.iter().any(|t| t.abs() > 0.1));
    let zeros = vec![0.0f32; plain.action_dim() * 2];
    let (mut largest, mut checked) = (0.0f64, 0);
    for _ in 0..50 {
        // The targets of a step come from the feed-forward of the command sent before it.
        let before: Vec<_> = (0..2).map(|e| comp.arm_feedforward_q(e).unwrap()).collect();
        plain.step(&zeros);
        comp.step(&zeros);
        for (e, &q_ik) in before.iter().enumerate() {
            assert_eq!(
                comp.arm_feedforward_q(e),
                plain.arm_feedforward_q(e),
                "same commands, same IK"
            );
            let (ik, _) = comp.arm_ik().unwrap();
            let mut expected = vec![0.0; plain.action_dim()];
            for h in 0..2 {
                let tau = ik.gravity_torques(h, &q_ik[h]);
                for k in 0..7 {
                    let j = joints[h][k];
                    expected[j] = tau[k] / comp.gains()[j].0;
                }
            }
            for (j, want) in expected.iter().enumerate() {
                let i = j * plain.data.stride + e;
                let (lo, hi) = (plain.model.joints[j].lower, plain.model.joints[j].upper);
                let target = plain.data.q_target[i] as f64 + want;
                if target <= lo + 1e-3 || target >= hi - 1e-3 {
                    continue; // clamped at a joint limit
                }
                let got = (comp.data.q_target[i] - plain.data.q_target[i]) as f64;
                assert!(
                    (got - want).abs() < 1e-5,
                    "env {e} joint {j}: target difference {got}, expected {want}"
                );
                largest = largest.max(want.abs());
                checked += 1;
            }
        }
    }
    assert!(largest > 0.1, "largest offset {largest} rad");
    assert!(checked > 2000, "{checked}");
}
