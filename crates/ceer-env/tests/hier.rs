//! The Stage-2 hierarchy: action bounds, the zero-action identity with the plain `G1Env`, the
//! reward and penalty by hand, the EE force schedule and the margin cap.

// Index loops mirror the equations they check.
#![allow(clippy::needless_range_loop)]

use std::sync::{Arc, Mutex};

use ceer_env::commands::Range3;
use ceer_env::compliance::{
    ExpertSpec, compliance_target, ee_tracking_error, force_limit_penalty, margin_force_cap,
    tracking_reward,
};
use ceer_env::ee_force::{EeForceConfig, EeForceSchedule, MarginSampling, mirrored_hand_boxes};
use ceer_env::env::{EnvConfig, EnvStep, G1Env};
use ceer_env::hier::{HL_ACTION_DIM, HierConfig, HierEnv, hier_env_config};
use ceer_env::perturbation::Phase;
use ceer_env::policy::{EnvPolicy, FnPolicy, PolicyInput};
use ceer_env::randomize::RandomizeConfig;

/// A cheap deterministic "LL": a fixed linear map of the observation (bounded by tanh).
fn linear_ll(obs_dim: usize, nj: usize) -> impl FnMut(&[f32]) -> Result<Vec<f32>, String> + Send {
    move |obs: &[f32]| {
        let n = obs.len() / obs_dim;
        let mut out = vec![0.0; n * nj];
        for e in 0..n {
            for j in 0..nj {
                let mut s = 0.0f32;
                for (i, x) in obs[e * obs_dim..(e + 1) * obs_dim].iter().enumerate() {
                    s += x * (((i * 31 + j * 17) % 13) as f32 - 6.0) * 0.002;
                }
                out[e * nj + j] = s.tanh();
            }
        }
        Ok(out)
    }
}

fn train_env(n: usize, episode_s: f64) -> EnvConfig {
    let mut cfg = EnvConfig {
        num_envs: n,
        seed: 3,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    cfg.obs.history = 2;
    cfg.terminations.episode_s = episode_s;
    cfg
}

type Log = Arc<Mutex<Vec<Vec<f32>>>>;

fn logging_ll(obs_dim: usize, nj: usize, log: Log) -> Box<dyn EnvPolicy + Send> {
    let mut f = linear_ll(obs_dim, nj);
    Box::new(FnPolicy {
        name: "linear".into(),
        input: PolicyInput::Actor,
        f: move |obs: &[f32]| {
            log.lock().unwrap().push(obs.to_vec());
            f(obs)
        },
    })
}

fn hier(n: usize, cfg: HierConfig, episode_s: f64, log: Log) -> HierEnv {
    let env_cfg = hier_env_config(&train_env(n, episode_s), &cfg);
    let g1 = G1Env::new(env_cfg).unwrap();
    let (od, nj) = (g1.obs_dim(), g1.action_dim());
    HierEnv::new(cfg, g1, logging_ll(od, nj, log)).unwrap()
}

#[test]
fn offsets_stay_within_the_residual_limit_for_any_action() {
    let mut h = hier(2, HierConfig::default(), 20.0, Log::default());
    h.reset();
    let s = h.expert.residual_limit_m;
    let actions = [
        [1e9f32, -1e9, f32::NAN, 3.0, -0.2, f32::INFINITY],
        [-50.0, 50.0, 0.7, -10.0, 10.0, f32::NEG_INFINITY],
    ];
    let flat: Vec<f32> = actions.iter().flatten().copied().collect();
    h.step(&flat).unwrap();
    for e in 0..2 {
        let dx = h.last_offsets(e);
        for hand in 0..2 {
            for d in 0..3 {
                assert!(dx[hand][d].is_finite());
                assert!(dx[hand][d].abs() <= s[d] + 1e-12, "{dx:?} vs {s:?}");
            }
        }
    }
    // Saturated actions reach the limit; a NaN is a zero offset.
    let dx = h.last_offsets(0);
    assert!(dx[0][0] > 0.99 * s[0] && dx[0][1] < -0.99 * s[1] && dx[0][2] == 0.0);
    let dx = h.last_offsets(1);
    assert!(dx[0][0] < -0.99 * s[0] && dx[0][1] > 0.99 * s[1]);
    assert_eq!(h.obs_dim(), 296);
    assert_eq!(h.last().obs.len(), 2 * 296);
}

#[test]
fn zero_hl_action_reproduces_the_plain_env_bit_for_bit() {
    // No forces, so the plain env (no pushes either) is the exact reference; short episodes so
    // the comparison runs through resets.
    let mut cfg = HierConfig::default();
    cfg.forces.zero_force_prob = 1.0;
    let (n, steps, episode_s) = (3, 40, 0.3);
    let hier_log = Log::default();
    let mut h = hier(n, cfg.clone(), episode_s, hier_log.clone());
    let mut plain = G1Env::new(hier_env_config(&train_env(n, episode_s), &cfg)).unwrap();
    let plain_log = Log::default();
    let mut ll = logging_ll(plain.obs_dim(), plain.action_dim(), plain_log.clone());
    h.reset();
    let mut out: EnvStep = plain.reset().clone();
    let zero = vec![0.0f32; n * HL_ACTION_DIM];
    let mut resets = 0;
    for _ in 0..steps {
        h.step(&zero).unwrap();
        let a = ll.act(&out, n).unwrap();
        out = plain.step(&a).clone();
        resets += out.episodes.len();
        assert_eq!(h.g1.state.q, plain.state.q);
        assert_eq!(h.g1.state.base_pos, plain.state.base_pos);
        assert_eq!(h.g1.last_step().obs, out.obs);
        assert_eq!(h.g1.last_step().critic_obs, out.critic_obs);
        assert_eq!(h.last().terminated, out.terminated);
        assert_eq!(h.last().truncated, out.truncated);
    }
    assert!(resets >= n, "the comparison must cross resets ({resets})");
    assert_eq!(*hier_log.lock().unwrap(), *plain_log.lock().unwrap());
}

#[test]
fn tracking_reward_and_force_penalty_by_hand() {
    // e = ½ (0.1 + 0.1) = 0.1 m → exp(−1); weighted 5·e⁻¹.
    let x_star = [[0.2, 0.2, 0.0], [0.2, -0.2, 0.0]];
    let x = [[0.3, 0.2, 0.0], [0.2, -0.2, -0.1]];
    let e = ee_tracking_error(x, x_star);
    assert!((e - 0.1).abs() < 1e-12);
    assert!((5.0 * tracking_reward(e, 0.1) - 5.0 * (-1.0f64).exp()).abs() < 1e-12);
    // The target: x* = x_nom + F/K, clamped per axis (z100: 20 N / 100 N/m = 0.2 m on z).
    let z100 = ExpertSpec::named("z100").unwrap();
    let t = compliance_target(
        [0.2, 0.2, 0.0],
        [6.0, -60.0, -20.0],
        z100.stiffness_n_per_m,
        z100.max_offset_m,
    );
    assert!((t[0] - 0.21).abs() < 1e-12); // 6/600
    assert!((t[1] - 0.15).abs() < 1e-12); // −60/600 = −0.1 clamped to −0.05
    assert!((t[2] + 0.2).abs() < 1e-12);
    // Penalty: F = −30 N on z of the left hand, limit 15 N, K_z = 100 N/m.
    // Δcmd_z = −0.05 m relieves 5 N → rem 25 N → (25 − 15)/15 over 6 entries.
    let f = [[0.0, 0.0, -30.0], [0.0; 3]];
    let p = force_limit_penalty(
        [[0.0, 0.0, -0.05], [0.0; 3]],
        f,
        z100.stiffness_n_per_m,
        z100.force_limit_n,
    );
    assert!((p + (10.0 / 15.0) / 6.0).abs() < 1e-12, "{p}");
    // An offset the wrong way relieves nothing; one far enough relieves all.
    let p_wrong = force_limit_penalty(
        [[0.0, 0.0, 0.05], [0.0; 3]],
        f,
        z100.stiffness_n_per_m,
        z100.force_limit_n,
    );
    assert!((p_wrong + (15.0 / 15.0) / 6.0).abs() < 1e-12);
    let p_ok = force_limit_penalty(
        [[0.0, 0.0, -0.3], [0.0; 3]],
        f,
        z100.stiffness_n_per_m,
        z100.force_limit_n,
    );
    assert_eq!(p_ok, 0.0);
}

#[test]
fn hier_reward_matches_the_formula_on_the_env_state() {
    // One step with a constant force override: recompute the reward from the state by hand.
    let cfg = HierConfig::default();
    let mut h = hier(2, cfg.clone(), 20.0, Log::default());
    h.reset();
    let force = vec![[[0.0, 0.0, -20.0], [0.0; 3]], [[0.0; 3], [10.0, 0.0, 0.0]]];
    h.set_force_override(Some(force.clone())).unwrap();
    let nominal: Vec<_> = (0..2).map(|e| h.g1.nominal_command(e).hand_pos).collect();
    let a = vec![
        0.3f32, -0.2, -1.0, 0.0, 0.5, 0.1, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0,
    ];
    h.step(&a).unwrap();
    let ex = h.expert.clone();
    let dt = h.policy_dt();
    for e in 0..2 {
        let x = h.hand_pos_heading(e);
        let xs: [[f64; 3]; 2] = std::array::from_fn(|k| {
            compliance_target(
                nominal[e][k],
                force[e][k],
                ex.stiffness_n_per_m,
                ex.max_offset_m,
            )
        });
        let track = 5.0 * tracking_reward(ee_tracking_error(x, xs), 0.1);
        let pen = 2.0
            * force_limit_penalty(
                h.last_offsets(e),
                force[e],
                ex.stiffness_n_per_m,
                ex.force_limit_n,
            );
        let ae: Vec<f64> = a[e * 6..e * 6 + 6].iter().map(|v| *v as f64).collect();
        let sq: f64 = ae.iter().map(|v| v * v).sum();
        // a_{t−1} = a_{t−2} = 0: ‖a‖², ‖a − 0‖², ‖a − 0 + 0‖².
        let smooth = -(0.02 + 0.20 + 0.10) * sq;
        let want = dt * (track + pen + smooth);
        let got = h.last().rewards[e] as f64;
        assert!((got - want).abs() < 1e-5, "env {e}: {got} vs {want}");
        assert_eq!(h.last_force_heading(e), force[e]);
        let fo = &h.last().force[e * 6..e * 6 + 6];
        for i in 0..6 {
            assert!((fo[i] as f64 - force[e][i / 3][i % 3] / 30.0).abs() < 1e-6);
        }
    }
}

#[test]
fn force_schedule_one_hand_sphere_directions_and_magnitudes() {
    let cfg = EeForceConfig {
        zero_force_prob: 0.0,
        ..EeForceConfig::default()
    };
    let mut s = EeForceSchedule::new(&cfg, None, 1, 7).unwrap();
    let x_nom = [[0.2, 0.2, 0.0], [0.2, -0.2, 0.0]];
    let mut dir_sum = [0.0; 3];
    let mut z_abs = 0.0;
    let mut hands = [0usize; 2];
    let n = 4000;
    for _ in 0..n {
        let c = s.new_cycle(0, x_nom);
        assert!((5.0..=30.0).contains(&c.magnitude_n), "{}", c.magnitude_n);
        let norm: f64 = c.dir_heading.iter().map(|d| d * d).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9);
        for d in 0..3 {
            dir_sum[d] += c.dir_heading[d];
        }
        z_abs += c.dir_heading[2].abs();
        hands[c.hand] += 1;
        assert_eq!(c.phase, Phase::RampUp);
    }
    // Uniform on the sphere: mean ≈ 0, E|z| = 1/2; both hands about equally often.
    for d in dir_sum {
        assert!((d / n as f64).abs() < 0.05, "{dir_sum:?}");
    }
    assert!((z_abs / n as f64 - 0.5).abs() < 0.03);
    assert!(hands[0] > n / 3 && hands[1] > n / 3, "{hands:?}");
    // Stepping: only one hand carries force at any step, within [0, 30] N.
    let mut s = EeForceSchedule::new(&cfg, None, 2, 9).unwrap();
    let mut pushed = 0;
    for _ in 0..3000 {
        for e in 0..2 {
            let f = s.advance(e, x_nom);
            let m: [f64; 2] =
                std::array::from_fn(|h| f[h].iter().map(|x| x * x).sum::<f64>().sqrt());
            assert!(m[0] == 0.0 || m[1] == 0.0, "both hands pushed: {f:?}");
            assert!(m[0] <= 30.0 + 1e-9 && m[1] <= 30.0 + 1e-9);
            pushed += usize::from(m[0] > 0.0 || m[1] > 0.0);
        }
    }
    assert!(pushed > 1000, "{pushed}");
}

#[test]
fn margin_cap_keeps_the_target_inside_the_box() {
    let left = Range3 {
        lo: [0.0, -0.02, -0.2],
        hi: [0.5, 0.48, 0.35],
    };
    let boxes = mirrored_hand_boxes(left);
    assert_eq!(boxes[1].lo, [0.0, -0.48, -0.2]);
    let z100 = ExpertSpec::named("z100").unwrap();
    let k = z100.stiffness_n_per_m;
    let margin = MarginSampling {
        stiffness_n_per_m: k,
        hand_box: boxes,
    };
    let cfg = EeForceConfig {
        zero_force_prob: 0.0,
        ..EeForceConfig::default()
    };
    let mut s = EeForceSchedule::new(&cfg, Some(margin), 1, 11).unwrap();
    // Hands low in the box: a downward 30 N at 100 N/m would leave it by 0.2 m.
    let x_nom = [[0.2, 0.2, -0.1], [0.2, -0.2, -0.1]];
    let mut capped = 0;
    for _ in 0..2000 {
        let c = s.new_cycle(0, x_nom);
        let f: [f64; 3] = c.dir_heading.map(|d| d * c.magnitude_n);
        let b = &boxes[c.hand];
        for d in 0..3 {
            let target = x_nom[c.hand][d] + f[d] / k[d];
            let (mid, half) = (0.5 * (b.lo[d] + b.hi[d]), 0.5 * (b.hi[d] - b.lo[d]) * 0.95);
            assert!(target >= mid - half - 1e-9 && target <= mid + half + 1e-9);
        }
        assert!(c.magnitude_n >= 5.0 - 1e-9);
        capped += usize::from(c.magnitude_n < 29.0 && c.dir_heading[2] < -0.5);
    }
    assert!(capped > 0);
    // The cap itself: straight down from z = −0.1 with the box shrunk to z ≥ −0.18625.
    let cap = margin_force_cap(x_nom[0], [0.0, 0.0, -1.0], k, left.lo, left.hi, 0.95);
    assert!((cap - 0.08625 * 100.0).abs() < 1e-9, "{cap}");
}

#[test]
fn bad_expert_names_are_errors() {
    let cfg = HierConfig {
        expert: "q100".into(),
        ..HierConfig::default()
    };
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("q100") && err.contains("z100"), "{err}");
}

#[test]
fn compliance_protocol_runs_through_the_hierarchy() {
    use ceer_env::hier_eval::{
        ComplianceProtocol, ZeroHl, compliance_env_config, run_compliance_protocol,
    };
    use ceer_env::protocol::EvalPerturbationConfig;
    let proto = ComplianceProtocol {
        perturbation: EvalPerturbationConfig {
            magnitudes_n: vec![20.0],
            settle_s: 0.2,
            ramp_s: 0.1,
            hold_s: 0.2,
            measure_s: 0.1,
        },
        stiffness_cmd_n_per_m: [600.0, 600.0, 100.0],
        ..ComplianceProtocol::default()
    };
    let cfg = HierConfig::default();
    let env_cfg = hier_env_config(&compliance_env_config(&train_env(1, 20.0), &proto), &cfg);
    let g1 = G1Env::new(env_cfg).unwrap();
    let (od, nj) = (g1.obs_dim(), g1.action_dim());
    let mut h = HierEnv::new(cfg, g1, logging_ll(od, nj, Log::default())).unwrap();
    let r = run_compliance_protocol(&mut h, &mut ZeroHl, &proto).unwrap();
    assert_eq!(r.n_trials, 12);
    assert_eq!(r.ee_comp_err_m.n, 24);
    assert!(r.force_head_rmse_n.is_none());
    for t in &r.trials {
        let hand = t.trial.hand as usize;
        let c = [0.17, if hand == 0 { 0.25 } else { -0.25 }, 0.08];
        // x* = x_nom + F/K on the pushed hand, x_nom on the other.
        for d in 0..3 {
            let want = c[d] + t.force_heading_n[d] / proto.stiffness_cmd_n_per_m[d];
            assert!((t.x_star_m[hand][d] - want).abs() < 1e-12);
        }
        assert_eq!(
            t.k_cmd_n_per_m,
            proto.stiffness_cmd_n_per_m[t.trial.axis as usize]
        );
        let dp = t.displacement_m;
        let along: f64 = (0..3).map(|d| dp[d] * t.trial.dir_root()[d]).sum();
        assert!((along - t.displacement_along_force_m).abs() < 1e-12);
        assert_eq!(t.reversed, along < 0.0);
    }
    // The protocol holds the frozen command at the EE centre in every env.
    assert_eq!(h.g1.nominal_command(0).hand_pos[1], [0.17, -0.25, 0.08]);
}
