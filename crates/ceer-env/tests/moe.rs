//! The MoE controller, the oracle-force baseline and the EE suite's metrics, against independent
//! truths: synthetic experts whose offsets are exactly `F/k` (linearity in compliance makes the
//! mixture `F/K`), per-expert histories in each expert's units, online K changes, and synthetic
//! ideal and mis-tuned springs through the protocol's report (spec §3, §4.2).

// Index loops mirror the equations they check.
#![allow(clippy::needless_range_loop)]

use std::sync::{Arc, Mutex};

use ceer_env::commands::Command;
use ceer_env::compliance::ExpertSpec;
use ceer_env::ee_metrics::workspace_errors;
use ceer_env::ee_suite::{
    PAPER_CONFIGS, parse_configs, parse_schedule, range_report, workspace_samples,
};
use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::hier::{HL_ACTION_DIM, HierConfig, HierEnv, hier_env_config};
use ceer_env::hier_eval::{
    ComplianceProtocol, ComplianceReport, HlController, apply_action, protocol_command,
    report_from_means,
};
use ceer_env::mixture::encode_for_expert;
use ceer_env::moe::{ExpertNet, HlObsLayout, MOE_EXPERT_NAMES, MoeController, OracleForce};
use ceer_env::policy::FnPolicy;
use ceer_env::policy::PolicyInput;
use ceer_env::protocol::eval_trials;
use ceer_env::randomize::RandomizeConfig;
use ceer_sim::rng::SplitMix64;

/// A cheap deterministic stand-in for the backbone (bounded linear map of the observation).
fn hier(n: usize) -> HierEnv {
    let mut train = EnvConfig {
        num_envs: n,
        seed: 5,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    train.obs.history = 2;
    let cfg = HierConfig {
        expert: "iso600".into(),
        ..HierConfig::default()
    };
    let g1 = G1Env::new(hier_env_config(&train, &cfg)).unwrap();
    let (od, nj) = (g1.obs_dim(), g1.action_dim());
    let ll = Box::new(FnPolicy {
        name: "linear".into(),
        input: PolicyInput::Actor,
        f: move |obs: &[f32]| {
            let n = obs.len() / od;
            Ok::<_, String>(
                (0..n * nj)
                    .map(|i| (obs[(i / nj) * od + i % od] * 0.01).tanh())
                    .collect(),
            )
        },
    });
    HierEnv::new(cfg, g1, ll).unwrap()
}

type Shared<T> = Arc<Mutex<T>>;

/// Expert `name` outputs the raw action whose decoded offset is exactly `F / k_name` per axis
/// (its own anchor stiffness), `F` read from `force`; it logs the observations it saw.
fn ideal_expert(
    name: &str,
    force: Shared<Vec<[[f64; 3]; 2]>>,
    log: Shared<Vec<Vec<f32>>>,
) -> Box<dyn ExpertNet> {
    let spec = ExpertSpec::named(name).unwrap();
    Box::new(move |obs: &[f32]| {
        log.lock().unwrap().push(obs.to_vec());
        let f = force.lock().unwrap().clone();
        let mut out = Vec::with_capacity(f.len() * HL_ACTION_DIM);
        for fe in &f {
            for h in 0..2 {
                let dx: [f64; 3] = std::array::from_fn(|d| fe[h][d] / spec.stiffness_n_per_m[d]);
                out.extend(
                    encode_for_expert(dx, spec.residual_limit_m)
                        .iter()
                        .map(|a| *a as f32),
                );
            }
        }
        Ok((out, None))
    })
}

struct Rig {
    env: HierEnv,
    moe: MoeController,
    force: Shared<Vec<[[f64; 3]; 2]>>,
    logs: Vec<Shared<Vec<Vec<f32>>>>,
}

fn rig(n: usize) -> Rig {
    let mut env = hier(n);
    env.set_auto_reset(false);
    env.reset();
    let force: Shared<Vec<[[f64; 3]; 2]>> = Arc::new(Mutex::new(vec![[[0.0; 3]; 2]; n]));
    let logs: Vec<Shared<Vec<Vec<f32>>>> = (0..10).map(|_| Arc::default()).collect();
    let experts = MOE_EXPERT_NAMES
        .iter()
        .zip(&logs)
        .map(|(name, log)| {
            (
                name.to_string(),
                ideal_expert(name, force.clone(), log.clone()),
            )
        })
        .collect();
    let moe = MoeController::new(experts, HlObsLayout::of(&env), n).unwrap();
    Rig {
        env,
        moe,
        force,
        logs,
    }
}

fn random_k(rng: &mut SplitMix64) -> [[f64; 3]; 2] {
    std::array::from_fn(|_| std::array::from_fn(|_| rng.range(100.0, 600.0)))
}

#[test]
fn ideal_experts_make_the_controller_output_f_over_k() {
    let n = 3;
    let mut r = rig(n);
    r.moe.reset(n);
    let mut rng = SplitMix64::new(11);
    for step in 0..6 {
        let f: Vec<[[f64; 3]; 2]> = (0..n)
            .map(|_| std::array::from_fn(|_| std::array::from_fn(|_| rng.range(-20.0, 20.0))))
            .collect();
        let ks: Vec<[[f64; 3]; 2]> = (0..n).map(|_| random_k(&mut rng)).collect();
        for e in 0..n {
            r.moe.command_stiffness(e, ks[e]).unwrap();
        }
        *r.force.lock().unwrap() = f.clone();
        let a = r.moe.act(r.env.last()).unwrap();
        let offsets = a.offsets_m.clone().unwrap();
        for e in 0..n {
            for h in 0..2 {
                for d in 0..3 {
                    let want = f[e][h][d] / ks[e][h][d];
                    assert!(
                        (offsets[e][h][d] - want).abs() < 2e-6,
                        "step {step} env {e} hand {h} axis {d}: {} vs F/K = {want}",
                        offsets[e][h][d]
                    );
                }
            }
        }
        apply_action(&mut r.env, &a).unwrap();
        // The env sends exactly the composed offsets.
        for e in 0..n {
            assert_eq!(r.env.last_offsets(e), offsets[e]);
        }
    }
}

#[test]
fn anchor_stiffness_takes_each_axis_from_its_expert() {
    // Every expert outputs a distinct constant raw action; K = [200, 600, 600] takes x from
    // x200 and y, z from iso600 (spec §3).
    let n = 1;
    let mut env = hier(n);
    env.reset();
    let experts: Vec<(String, Box<dyn ExpertNet>)> = MOE_EXPERT_NAMES
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let a = 0.1 * (i as f32 + 1.0);
            let net: Box<dyn ExpertNet> =
                Box::new(move |_: &[f32]| Ok((vec![a; HL_ACTION_DIM], None)));
            (name.to_string(), net)
        })
        .collect();
    let mut moe = MoeController::new(experts, HlObsLayout::of(&env), n).unwrap();
    moe.command_stiffness(0, [[200.0, 600.0, 600.0]; 2])
        .unwrap();
    let out = moe.act(env.last()).unwrap().offsets_m.unwrap()[0];
    let x200 = ((0.1f32 * 3.0) as f64).tanh() * 0.15; // index 2 in MOE_EXPERT_NAMES
    let iso = (0.1f32 as f64).tanh() * 0.15;
    for h in 0..2 {
        assert!((out[h][0] - x200).abs() < 1e-12, "{out:?}");
        assert!((out[h][1] - iso).abs() < 1e-12 && (out[h][2] - iso).abs() < 1e-12);
    }
}

#[test]
fn each_expert_sees_the_composed_offsets_in_its_own_units() {
    let n = 2;
    let mut r = rig(n);
    r.moe.reset(n);
    let f = vec![
        [[10.0, -8.0, 15.0], [0.0; 3]],
        [[0.0; 3], [-12.0, 5.0, -20.0]],
    ];
    *r.force.lock().unwrap() = f;
    let k = [[150.0, 300.0, 500.0], [550.0, 250.0, 120.0]];
    for e in 0..n {
        r.moe.command_stiffness(e, k).unwrap();
    }
    let first = r.moe.act(r.env.last()).unwrap();
    apply_action(&mut r.env, &first).unwrap();
    let second = r.moe.act(r.env.last()).unwrap();
    apply_action(&mut r.env, &second).unwrap();
    let composed = first.offsets_m.unwrap();
    let range = r.env.hl_prev_range();
    let od = r.env.obs_dim();
    let iso_seen = r.logs[0].lock().unwrap()[1].clone();
    for (i, name) in MOE_EXPERT_NAMES.iter().enumerate() {
        let s = ExpertSpec::named(name).unwrap().residual_limit_m;
        let log = r.logs[i].lock().unwrap();
        assert_eq!(log.len(), 2);
        for e in 0..n {
            // Step 1: a fresh episode, the history is all zeros.
            assert!(
                log[0][e * od + range.start..e * od + range.end]
                    .iter()
                    .all(|v| *v == 0.0)
            );
            // Step 2: the newest frame is step 1's composed offset in this expert's units,
            // the older frames still zero.
            let row = &log[1][e * od..(e + 1) * od];
            let hist = &row[range.clone()];
            let newest = &hist[hist.len() - HL_ACTION_DIM..];
            for h in 0..2 {
                let want = encode_for_expert(composed[e][h], s);
                for d in 0..3 {
                    assert_eq!(newest[3 * h + d], want[d] as f32, "{name} env {e}");
                }
            }
            assert!(hist[..hist.len() - HL_ACTION_DIM].iter().all(|v| *v == 0.0));
            // Everything else is the env's own observation.
            assert_eq!(&row[..range.start], &iso_seen[e * od..e * od + range.start]);
        }
    }
}

#[test]
fn stiffness_changes_take_effect_at_the_next_step_without_a_reset() {
    let n = 1;
    let mut r = rig(n);
    r.moe.reset(n);
    *r.force.lock().unwrap() = vec![[[0.0, 0.0, -20.0], [0.0; 3]]];
    let mut z = Vec::new();
    for k in [600.0, 600.0, 100.0, 100.0, 600.0] {
        r.moe.command_stiffness(0, [[600.0, 600.0, k]; 2]).unwrap();
        let a = r.moe.act(r.env.last()).unwrap();
        z.push(a.offsets_m.as_ref().unwrap()[0][0][2]);
        apply_action(&mut r.env, &a).unwrap();
    }
    let want = [-20.0 / 600.0, -20.0 / 600.0, -0.2, -0.2, -20.0 / 600.0];
    for (got, want) in z.iter().zip(want) {
        assert!((got - want).abs() < 2e-6, "{z:?}");
    }
    assert!(
        r.moe
            .command_stiffness(0, [[f64::NAN, 600.0, 600.0]; 2])
            .is_err()
    );
    assert!(r.moe.command_stiffness(5, [[600.0; 3]; 2]).is_err());
}

#[test]
fn missing_or_unknown_experts_are_named() {
    let env = hier(1);
    let only_iso: Vec<(String, Box<dyn ExpertNet>)> = vec![(
        "iso600".into(),
        Box::new(|_: &[f32]| Ok((vec![0.0; 6], None))),
    )];
    let err = MoeController::new(only_iso, HlObsLayout::of(&env), 1)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("x100") && err.contains("z400") && !err.contains("iso600,"),
        "{err}"
    );
    let unknown: Vec<(String, Box<dyn ExpertNet>)> = vec![(
        "w300".into(),
        Box::new(|_: &[f32]| Ok((vec![0.0; 6], None))),
    )];
    assert!(MoeController::new(unknown, HlObsLayout::of(&env), 1).is_err());
}

#[test]
fn oracle_force_commands_f_true_over_k_clipped() {
    let mut env = hier(2);
    env.set_auto_reset(false);
    env.reset();
    let mut oracle = OracleForce::new(2);
    oracle
        .command_stiffness(0, [[200.0, 400.0, 100.0]; 2])
        .unwrap();
    oracle.command_stiffness(1, [[50.0; 3]; 2]).unwrap();
    let f = vec![
        [[10.0, -20.0, 30.0], [0.0; 3]],
        [[0.0; 3], [30.0, 0.0, -5.0]],
    ];
    env.set_force_override(Some(f.clone())).unwrap();
    let a = oracle.act(env.last()).unwrap();
    apply_action(&mut env, &a).unwrap();
    // The observation now holds the true force of that step.
    let o = oracle.act(env.last()).unwrap().offsets_m.unwrap();
    let want0 = [10.0 / 200.0, -20.0 / 400.0, 0.30];
    for d in 0..3 {
        assert!((o[0][0][d] - want0[d]).abs() < 1e-6, "{o:?}");
        assert_eq!(o[0][1][d], 0.0);
    }
    // 30 N / 50 N/m = 0.6 m is clipped to 0.35 m; −5/50 = −0.1.
    assert!((o[1][1][0] - 0.35).abs() < 1e-12 && (o[1][1][2] + 0.1).abs() < 1e-6);
}

/// The protocol's report for a synthetic spring: the pushed hand at `centre + F ⊘ (scale·K)`,
/// the other hand and the baseline at the centre.
fn spring_report(k: [f64; 3], scale: f64, bias_z_m: f64) -> ComplianceReport {
    let proto = ComplianceProtocol {
        stiffness_cmd_n_per_m: k,
        ..ComplianceProtocol::default()
    };
    let nominal = Command {
        lin_vel: [0.0; 2],
        yaw_rate: 0.0,
        height: 0.75,
        hand_pos: [[0.0; 3]; 2],
        hand_quat: [[1.0, 0.0, 0.0, 0.0]; 2],
        foot_pos: [[0.0; 3]; 2],
    };
    let cmd = protocol_command(&nominal, &proto);
    let trials = eval_trials(&proto.perturbation.magnitudes_n);
    let mut x: Vec<[[f64; 3]; 2]> = trials
        .iter()
        .map(|t| {
            let mut x = cmd.hand_pos;
            let h = t.hand as usize;
            let f = t.force_root();
            for d in 0..3 {
                x[h][d] += f[d] / (scale * k[d]);
            }
            x[h][2] += bias_z_m;
            x
        })
        .collect();
    x.push(cmd.hand_pos);
    let fell = vec![false; x.len()];
    report_from_means("spring".into(), &proto, &cmd, &x, &fell, None).unwrap()
}

#[test]
fn ideal_springs_give_zero_errors_and_a_unit_trend() {
    let reports: Vec<ComplianceReport> = PAPER_CONFIGS
        .iter()
        .map(|k| spring_report(*k, 1.0, 0.0))
        .collect();
    let r = range_report("ideal".into(), &reports);
    assert_eq!(r.n_trials, 960);
    assert_eq!(r.n_configs, 16);
    assert!(
        r.compliance_matrix_error.unwrap() < 1e-9,
        "{:?}",
        r.compliance_matrix_error
    );
    assert!(r.ee_comp_err_m.mean < 1e-12);
    assert!(r.stiffness_mape.unwrap() < 1e-9);
    assert!((r.trend.slope.unwrap() - 1.0).abs() < 1e-9);
    assert!((r.trend.r2.unwrap() - 1.0).abs() < 1e-9);
    assert_eq!(r.falls + r.reversed_trials, 0);
    // Fig. 4: every point on y = x.
    for p in r.fig4.x.iter().chain(&r.fig4.y).chain(&r.fig4.z) {
        assert!((p.median - p.k_cmd_n_per_m).abs() < 1e-6 * p.k_cmd_n_per_m);
    }
    // K_z takes the values 100, 150, 200, 300, 400, 500, 600 over the 16 configurations.
    assert_eq!(r.fig4.z.len(), 7);
}

/// A spring twice as stiff as commanded: Ĉ = C*/2 → matrix error ½; K̂ = 2K → MAPE 1, slope 2,
/// R² 1. At K = 200³ the pushed hand misses x* by F/400: mean over the magnitudes
/// {5, 10, 15, 20, 30} N is 16/400 = 0.04 m; pooled with the unpushed hand (error 0) 0.02 m.
#[test]
fn a_spring_twice_as_stiff_has_the_hand_computed_errors() {
    let r = range_report("stiff".into(), &[spring_report([200.0; 3], 2.0, 0.0)]);
    assert!((r.compliance_matrix_error.unwrap() - 0.5).abs() < 1e-9);
    assert!((r.stiffness_mape.unwrap() - 1.0).abs() < 1e-9);
    assert!((r.ee_comp_err_m.pushed.mean - 0.04).abs() < 1e-12);
    assert!((r.ee_comp_err_m.mean - 0.02).abs() < 1e-12);
    assert_eq!(r.trend.slope, None, "one commanded K has no slope");
    let several: Vec<ComplianceReport> = [[100.0, 600.0, 600.0], [150.0, 300.0, 500.0]]
        .iter()
        .map(|k| spring_report(*k, 2.0, 0.0))
        .collect();
    let r = range_report("stiff".into(), &several);
    assert!((r.trend.slope.unwrap() - 2.0).abs() < 1e-9);
    assert!(r.trend.intercept.unwrap().abs() < 1e-6);
    assert!((r.trend.r2.unwrap() - 1.0).abs() < 1e-9);
    assert!((r.compliance_matrix_error.unwrap() - 0.5).abs() < 1e-9);
}

/// A pushed hand that sits 10 mm above the ideal spring's target: the workspace z error is
/// 10 mm at every pose, x and y 0; the worst pose-component is z, 10 mm.
#[test]
fn workspace_errors_of_a_biased_spring() {
    let mut samples = Vec::new();
    for p in 0..7 {
        for k in &PAPER_CONFIGS[..3] {
            samples.extend(workspace_samples(&spring_report(*k, 1.0, 0.010), p));
        }
    }
    let w = workspace_errors(&samples, 7).unwrap();
    assert!(w.component_err_mm[0] < 1e-9 && w.component_err_mm[1] < 1e-9);
    assert!((w.component_err_mm[2] - 10.0).abs() < 1e-9);
    assert_eq!(w.max_pose_component_err_mm.component, 2);
    assert!((w.max_pose_component_err_mm.value - 10.0).abs() < 1e-9);
}

#[test]
fn lists_and_schedules_parse_or_explain() {
    let c = parse_configs("600,600,100; 150,300,500").unwrap();
    assert_eq!(c, vec![[600.0, 600.0, 100.0], [150.0, 300.0, 500.0]]);
    assert!(parse_configs("600,600").is_err());
    assert!(parse_configs("600,0,100").is_err());
    let s = parse_schedule("0:600,600,600;2:600,600,100;4:600,600,600").unwrap();
    assert_eq!(s.len(), 3);
    assert_eq!(s[1].t_s, 2.0);
    assert_eq!(s[1].k_n_per_m, [600.0, 600.0, 100.0]);
    assert!(parse_schedule("1:600,600,600").is_err(), "must start at 0");
    assert!(parse_schedule("0:600,600,600;0:100,100,100").is_err());
    assert!(parse_schedule("0-600,600,600").is_err());
}
