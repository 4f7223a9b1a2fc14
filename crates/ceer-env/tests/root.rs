//! Root compliance (spec §2, §4.2–4.3): the residual map, the damping target, the force-head
//! label, the force schedule against the pure phase profile, the evaluation's case list, timing
//! and metrics on synthetic data, and the root-mode hierarchy's command, force input and rewards.

use std::f64::consts::FRAC_PI_2;

use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::hier::{HierConfig, HierEnv, hier_env_config};
use ceer_env::perturbation::{Phase, cycle_scale};
use ceer_env::policy::{EnvPolicy, FnPolicy, PolicyInput};
use ceer_env::randomize::RandomizeConfig;
use ceer_env::root::{
    N_ROOT_BODIES, ROOT_BODY_FRAMES, ROOT_FORCE_OBS_DIM, ROOT_POLICY_NAMES, ROOT_REWARD_NAMES,
    RootForce, RootForceConfig, RootForceSchedule, RootKind, RootSpec, damping_target_world,
    decode_root_residual, force_head_target, heading_to_world_xy,
};
use ceer_env::root_eval::{
    RootCaseResult, RootProtocol, RootTiming, WindowMeans, WorldAxis, apparent_damping,
    case_metrics, root_cases, summarise, walking_cases,
};

const EPS: f64 = 1e-12;

#[test]
fn policy_names_give_kind_damping_and_action_width() {
    let want = [
        ("resist", None, 2),
        ("b60", Some(60.0), 2),
        ("b200", Some(200.0), 2),
        ("resist-yaw", None, 3),
        ("b60-yaw", Some(60.0), 3),
        ("b200-yaw", Some(200.0), 3),
    ];
    assert_eq!(want.len(), ROOT_POLICY_NAMES.len());
    for (name, b, dim) in want {
        let s = RootSpec::named(name).unwrap();
        assert_eq!(s.damping_ns_per_m(), b, "{name}");
        assert_eq!(s.action_dim(), dim, "{name}");
        assert_eq!(s.kind == RootKind::Resist, b.is_none());
    }
    for bad in ["b100", "resist-", "yaw", "z100", ""] {
        assert!(RootSpec::named(bad).is_err(), "{bad}");
    }
}

#[test]
fn residual_is_half_tanh_and_bounded_by_half_a_metre_per_second() {
    for a in [-1e9f32, -10.0, -2.0, -0.3, 0.0, 0.7, 3.0, 10.0, 1e9] {
        let r = decode_root_residual(&[a, -a, a], true);
        let want = 0.5 * (a as f64).tanh();
        assert!((r.lin_vel[0] - want).abs() < EPS && (r.lin_vel[1] + want).abs() < EPS);
        assert!((r.yaw_rate - want).abs() < EPS);
        assert!(r.lin_vel.iter().all(|v| v.abs() <= 0.5) && r.yaw_rate.abs() <= 0.5);
        assert_eq!(r.hand_pos, [[0.0; 3]; 2], "the hands pass through");
        // Without yaw the third value is ignored.
        assert_eq!(decode_root_residual(&[a, a, a], false).yaw_rate, 0.0);
    }
    // tanh(1)·0.5 by its definition (e² − 1)/(e² + 1).
    let e2 = std::f64::consts::E.powi(2);
    let r = decode_root_residual(&[1.0, 0.0], false);
    assert!((r.lin_vel[0] - 0.5 * (e2 - 1.0) / (e2 + 1.0)).abs() < 1e-7);
}

#[test]
fn damping_target_is_nominal_plus_force_over_b_in_the_world() {
    // 0.3 m/s forward at heading 90° is +y in the world; a 12 N push along +x at B = 60 adds
    // 0.2 m/s along x.
    let v_nom = heading_to_world_xy(FRAC_PI_2, [0.3, 0.0]);
    assert!(v_nom[0].abs() < EPS && (v_nom[1] - 0.3).abs() < EPS);
    let t = damping_target_world(v_nom, [12.0, 0.0], 60.0);
    assert!((t[0] - 0.2).abs() < EPS && (t[1] - 0.3).abs() < EPS);
    let t = damping_target_world([0.0, 0.0], [-20.0, 40.0], 200.0);
    assert!((t[0] + 0.1).abs() < EPS && (t[1] - 0.2).abs() < EPS);
}

#[test]
fn force_head_target_is_force_over_30_then_one_hot_and_zero_without_force() {
    let t = force_head_target([15.0, -6.0, 0.0], Some(4));
    assert_eq!(t.len(), ROOT_FORCE_OBS_DIM);
    assert_eq!(&t[..3], &[0.5, -0.2, 0.0]);
    for b in 0..N_ROOT_BODIES {
        assert_eq!(t[3 + b], if b == 4 { 1.0 } else { 0.0 });
    }
    assert_eq!(force_head_target([0.0; 3], Some(2)), [0.0; 10]);
    assert_eq!(force_head_target([3.0, 0.0, 0.0], None), [0.0; 10]);
    assert_eq!(force_head_target([3.0, 0.0, 0.0], Some(7)), [0.0; 10]);
}

#[test]
fn force_schedule_is_horizontal_in_range_never_zero_and_follows_the_phase_profile() {
    let cfg = RootForceConfig::default();
    let mut s = RootForceSchedule::new(&cfg, 3, 11).unwrap();
    let mut cycles = 0;
    for e in 0..3 {
        let mut k = 0u32;
        let mut cycle = s.cycle(e).clone();
        for _ in 0..5000 {
            let (body, f) = s.advance(e);
            assert!(body < N_ROOT_BODIES);
            assert_eq!(f[2], 0.0, "horizontal");
            if cycle.phase != Phase::Rest || cycle.lengths[0] > 0 {
                // Inside a drawn cycle the force is the profile of its lengths at step k.
                let want = cycle_scale(cycle.lengths, k) * cycle.magnitude_n;
                let got = f[0].hypot(f[1]);
                assert!((got - want).abs() < 1e-9, "step {k}: {got} vs {want}");
            }
            k += 1;
            let next = s.cycle(e);
            if next.phase == Phase::RampUp && next.step_in_phase == 0 {
                cycle = next.clone();
                k = 0;
                cycles += 1;
                let d = cycle.dir_world;
                assert!((d[0].hypot(d[1]) - 1.0).abs() < 1e-12 && d[2] == 0.0);
                assert!(
                    (5.0..=30.0).contains(&cycle.magnitude_n),
                    "no zero-force cycles"
                );
                let l = cycle.lengths;
                assert!((25..=75).contains(&l[0]) && (100..=250).contains(&l[1]));
                assert!((25..=75).contains(&l[2]) && (50..=150).contains(&l[3]));
            }
        }
    }
    assert!(cycles > 20, "{cycles} cycles");
}

#[test]
fn the_112_cases_cover_7_bodies_both_world_axes_both_signs_and_4_magnitudes() {
    let mags = [5.0, 10.0, 20.0, 30.0];
    let cases = root_cases(&mags);
    assert_eq!(cases.len(), 112);
    assert_eq!(RootProtocol::default().magnitudes_n, mags.to_vec());
    for body in 0..N_ROOT_BODIES {
        for axis in [WorldAxis::X, WorldAxis::Y] {
            for sign in [1.0, -1.0] {
                let mut m: Vec<f64> = cases
                    .iter()
                    .filter(|c| c.body == body && c.axis == axis && c.sign == sign)
                    .map(|c| c.magnitude_n)
                    .collect();
                m.sort_by(f64::total_cmp);
                assert_eq!(m, mags.to_vec());
            }
        }
    }
    let mut sum = [0.0; 3];
    for c in &cases {
        assert_eq!(c.body_name, ROOT_BODY_FRAMES[c.body]);
        assert!(!c.walking);
        let d = c.dir_world();
        assert_eq!(d[2], 0.0);
        assert_eq!(
            d.iter().filter(|x| x.abs() == 1.0).count(),
            1,
            "a world axis"
        );
        let f = c.force_world();
        assert!((f[0].hypot(f[1]) - c.magnitude_n).abs() < EPS);
        for k in 0..3 {
            sum[k] += d[k];
        }
    }
    assert_eq!(sum, [0.0; 3], "±x and ±y balance");
    let walk = walking_cases(&mags);
    assert_eq!(walk.len(), 8);
    assert!(
        walk.iter()
            .all(|c| c.walking && c.body == 0 && c.axis == WorldAxis::Y)
    );
    assert_eq!(RootProtocol::default().num_envs(), 120);
}

#[test]
fn timing_is_2_2_2_1_5_seconds_with_1_s_windows() {
    let t = RootTiming::new(&RootProtocol::default(), 0.02).unwrap();
    assert_eq!(t.ramp_start(), 300);
    assert_eq!(t.total(), 600);
    let base: Vec<usize> = (0..600).filter(|&k| t.in_baseline_window(k)).collect();
    assert_eq!(base, (150..200).collect::<Vec<_>>());
    let hold: Vec<usize> = (0..600).filter(|&k| t.in_hold_window(k)).collect();
    assert_eq!(hold, (550..600).collect::<Vec<_>>());
    assert_eq!(t.force_scale(299), 0.0);
    assert!((t.force_scale(300) - 1.0 / 50.0).abs() < EPS);
    assert_eq!(t.force_scale(349), 1.0);
    assert_eq!(t.force_scale(599), 1.0);
    assert_eq!(t.force_scale(600), 0.0);
    let bad = RootProtocol {
        ramp_s: 0.015,
        ..RootProtocol::default()
    };
    assert!(RootTiming::new(&bad, 0.02).is_err());
}

fn result(force: [f64; 3], base: WindowMeans, hold: WindowMeans, b: Option<f64>) -> RootCaseResult {
    let mut case = root_cases(&[force[0].hypot(force[1])])[0].clone();
    case.magnitude_n = force[0].hypot(force[1]);
    RootCaseResult {
        case,
        env: 0,
        baseline: base,
        hold,
        metrics: case_metrics(base, hold, force, b),
        fell: false,
    }
}

#[test]
fn a_trajectory_moving_exactly_at_f_over_b_has_zero_error_and_apparent_b_equal_to_b() {
    // A synthetic pelvis: standing still in the baseline, then moving at v = F/B (B = 60) for
    // the hold window, starting 0.8 m from the baseline position.
    let force = [-18.0, 24.0, 0.0]; // 30 N
    let b = 60.0;
    let v = [force[0] / b, force[1] / b];
    let base_pos: Vec<[f64; 2]> = vec![[1.0, 2.0]; 50];
    let base_vel = vec![[0.0, 0.0]; 50];
    let hold_pos: Vec<[f64; 2]> = (0..50)
        .map(|i| {
            let t = i as f64 * 0.02;
            [1.0 + 0.48 + v[0] * t, 2.0 + v[1] * t]
        })
        .collect();
    let hold_vel = vec![v; 50];
    let base = WindowMeans::of(&base_pos, &base_vel);
    let hold = WindowMeans::of(&hold_pos, &hold_vel);
    let m = case_metrics(base, hold, force, Some(b));
    assert!(m.velocity_error_mps < 1e-12);
    assert!((m.apparent_b_ns_per_m.unwrap() - b).abs() < 1e-9);
    assert!((m.velocity_along_force_mps - 0.5).abs() < 1e-12);
    // Drift: the hold window's mean position minus the baseline's, by hand.
    let mean_t = 0.02 * 49.0 / 2.0;
    let dp = [0.48 + v[0] * mean_t, v[1] * mean_t];
    assert!((m.root_drift_m - dp[0].hypot(dp[1])).abs() < 1e-12);
}

#[test]
fn a_known_velocity_offset_gives_its_norm_as_error_and_resist_compares_with_zero() {
    let force = [0.0, -20.0, 0.0];
    let base = WindowMeans {
        pos_xy_m: [0.0; 2],
        vel_xy_mps: [0.01, 0.02],
    };
    // Δv = F/200 + (0.03, 0.04): the error is 0.05 m/s.
    let hold = WindowMeans {
        pos_xy_m: [0.3, -0.4],
        vel_xy_mps: [0.01 + 0.03, 0.02 - 0.1 + 0.04],
    };
    let m = case_metrics(base, hold, force, Some(200.0));
    assert!((m.velocity_error_mps - 0.05).abs() < 1e-12);
    assert!((m.root_drift_m - 0.5).abs() < 1e-12);
    // Along −y the velocity change is 0.1 − 0.04 = 0.06 m/s: B̂ = 20 / 0.06.
    assert!((m.apparent_b_ns_per_m.unwrap() - 20.0 / 0.06).abs() < 1e-9);
    // Resist / LL-only: Δv* = 0, the error is ‖Δv‖.
    let m = case_metrics(base, hold, force, None);
    assert!((m.velocity_error_mps - 0.03f64.hypot(-0.06)).abs() < 1e-12);
    assert_eq!(m.delta_v_target_mps, [0.0; 2]);
    // Below 1e-5 m/s along the force there is no apparent damping.
    assert_eq!(apparent_damping([10.0, 0.0, 0.0], [0.9e-5, 1.0]), None);
    assert!(apparent_damping([10.0, 0.0, 0.0], [-2e-5, 0.0]).is_some());
    assert_eq!(apparent_damping([0.0; 3], [1.0, 1.0]), None);
}

#[test]
fn the_summary_averages_drift_and_error_and_takes_the_median_damping() {
    let base = WindowMeans::default();
    let mk = |vx: f64, px: f64| WindowMeans {
        pos_xy_m: [px, 0.0],
        vel_xy_mps: [vx, 0.0],
    };
    // 12 N along +x: velocities 0.2, 0.24, 0.12 → B̂ = 60, 50, 100; target B = 60 → errors
    // 0, 0.04, 0.08.
    let mut results = vec![
        result([12.0, 0.0, 0.0], base, mk(0.2, 0.1), Some(60.0)),
        result([12.0, 0.0, 0.0], base, mk(0.24, 0.2), Some(60.0)),
        result([12.0, 0.0, 0.0], base, mk(0.12, 0.6), Some(60.0)),
    ];
    results[2].fell = true;
    let s = summarise("b60", &results);
    assert_eq!(s.mode, "b60");
    assert_eq!(s.cases, 3);
    assert_eq!(s.falls, 1);
    assert!((s.root_drift_m - 0.3).abs() < 1e-12);
    assert!((s.velocity_error_mps - 0.04).abs() < 1e-12);
    assert!((s.apparent_b_median.unwrap() - 60.0).abs() < 1e-9);
    let v = serde_json::to_value(&s).unwrap();
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "apparent_b_median",
            "cases",
            "falls",
            "mode",
            "root_drift_m",
            "velocity_error_mps"
        ]
    );
}

/// A cheap deterministic "LL": a fixed linear map of the observation (bounded by tanh).
fn linear_ll(obs_dim: usize, nj: usize) -> Box<dyn EnvPolicy + Send> {
    Box::new(FnPolicy {
        name: "linear".into(),
        input: PolicyInput::Actor,
        f: move |obs: &[f32]| {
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
        },
    })
}

fn root_hier(n: usize, expert: &str, episode_s: f64) -> HierEnv {
    let mut train = EnvConfig {
        num_envs: n,
        seed: 5,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    train.obs.history = 2;
    train.terminations.episode_s = episode_s;
    let cfg = HierConfig {
        expert: expert.into(),
        ..HierConfig::default()
    };
    let g1 = G1Env::new(hier_env_config(&train, &cfg)).unwrap();
    let (od, nj) = (g1.obs_dim(), g1.action_dim());
    HierEnv::new(cfg, g1, linear_ll(od, nj)).unwrap()
}

#[test]
fn root_mode_sends_the_velocity_residual_and_observes_the_force_label() {
    let n = 2;
    let mut h = root_hier(n, "b60-yaw", 20.0);
    assert_eq!(h.action_dim(), 3);
    assert_eq!(h.force_dim(), ROOT_FORCE_OBS_DIM);
    assert_eq!(h.reward_names(), &ROOT_REWARD_NAMES);
    let nj = h.g1.action_dim();
    let cmd = ceer_env::commands::Command::obs_len(h.g1.cfg.commands.interface);
    assert_eq!(h.obs_dim(), cmd + 6 + 5 * nj + 3 * (nj + 6 + 3));
    // The G1Env reward is the locomotion terms only.
    assert_eq!(h.g1.cfg.rewards.hand_pos, 0.0);
    assert_eq!(h.g1.cfg.rewards.alive, 5.0);
    assert_eq!(h.g1.cfg.rewards.termination, 0.0);
    h.reset();
    let p0 = h.g1.view(1).base_pos_world();
    assert_eq!(h.root().unwrap().origin_world(1), [p0[0], p0[1]]);
    // A known force on the right wrist-roll link of env 1, none on env 0.
    let force = RootForce {
        body: 4,
        force_world: [0.0, 15.0, 0.0],
    };
    h.root_mut()
        .unwrap()
        .set_force_override(Some(vec![None, Some(force)]))
        .unwrap();
    let actions = [0.4f32, -1.2, 2.0, 0.0, 0.0, 0.0];
    let out = h.step(&actions).unwrap().clone();
    for e in 0..n {
        let nom = *h.g1.nominal_command(e);
        let sent = h.g1.sent_command(e);
        for k in 0..2 {
            let want = nom.lin_vel[k] + 0.5 * (actions[3 * e + k] as f64).tanh();
            assert!((sent.lin_vel[k] - want).abs() < 1e-12);
        }
        let yaw = nom.yaw_rate + 0.5 * (actions[3 * e + 2] as f64).tanh();
        assert!((sent.yaw_rate - yaw).abs() < 1e-12);
        assert_eq!(sent.hand_pos, nom.hand_pos);
    }
    assert_eq!(&out.force[..10], &[0.0; 10]);
    let f_heading = h.g1.view(1).world_to_heading(force.force_world);
    assert_eq!(&out.force[10..], &force_head_target(f_heading, Some(4)));
    assert_eq!(h.root().unwrap().net_force_world(1), force.force_world);
    // The newest prev_hl_actions frame is the 3-D action.
    let od = h.obs_dim();
    assert_eq!(&out.obs[2 * od - 3..2 * od], &actions[3..]);
}

#[test]
fn root_episodes_sum_five_reward_terms_and_resist_stands() {
    let mut h = root_hier(2, "resist", 0.1);
    assert_eq!(h.g1.cfg.commands.walk_probability, 0.0, "resist stands");
    h.reset();
    let mut episodes = Vec::new();
    for _ in 0..6 {
        let out = h.step(&[0.1, -0.1, 0.2, 0.3]).unwrap();
        episodes.extend(out.episodes.clone());
        assert!(out.rewards.iter().all(|r| r.is_finite()));
    }
    assert!(!episodes.is_empty(), "0.1 s episodes end");
    for ep in &episodes {
        assert_eq!(ep.reward_terms.len(), ROOT_REWARD_NAMES.len());
        let sum: f64 = ep.reward_terms.iter().sum();
        assert!(
            (sum - ep.ret).abs() < 1e-4 * ep.ret.abs().max(1.0),
            "{sum} vs {}",
            ep.ret
        );
    }
}

#[test]
fn the_shared_phase_clock_spends_each_phase_length_and_skips_empty_phases() {
    use ceer_env::perturbation::advance_phase;
    for lengths in [[2, 0, 1, 1], [3, 5, 2, 4], [1, 1, 1, 1]] {
        let (mut phase, mut step) = (Phase::RampUp, 0u32);
        let mut seen = vec![phase];
        let mut ticks = 1;
        while !advance_phase(&mut phase, &mut step, &lengths) {
            assert!(step < lengths[phase as usize], "inside a non-empty phase");
            if seen.last() != Some(&phase) {
                seen.push(phase);
            }
            ticks += 1;
        }
        // A new cycle is asked for after exactly the cycle's length, every non-empty phase seen.
        assert_eq!(ticks, lengths.iter().sum::<u32>());
        let want: Vec<Phase> = [Phase::RampUp, Phase::Hold, Phase::RampDown, Phase::Rest]
            .into_iter()
            .zip(lengths)
            .filter(|(_, l)| *l > 0)
            .map(|(p, _)| p)
            .collect();
        assert_eq!(seen, want);
    }
}
