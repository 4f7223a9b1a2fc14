//! Hand targets and the G1's reachable hand workspace.
//!
//! Forward kinematics over the arm's joint ranges (waist and legs at the default pose) gives a
//! cloud of reachable left-hand positions in the heading frame. Targets drawn uniformly from the
//! configured box are measured by their distance to the nearest reachable point: a sizeable
//! share of the box is out of reach (why `hand_targets = "reachable"` exists). Reachable targets
//! are checked end to end: the environment's commanded hand pose is the pose the robot's own
//! kinematics gives when its arms are put at the command's arm reference.

#![allow(clippy::needless_range_loop)]

use ceer_env::commands::{CommandConfig, HandTargets};
use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::randomize::RandomizeConfig;
use ceer_env::reach::{ARM_DOF, ArmWorkspace};
use ceer_env::terms::EnvView;
use ceer_sim::batch::{self, Data, State};
use ceer_sim::g1;
use ceer_sim::model::BaseKind;
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::standing_base_height;

/// Left-hand positions (heading frame) at `n` random arm configurations within the joint limits.
fn reachable_cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let arm: Vec<usize> = ceer_env::reach::ARM_JOINTS[0]
        .iter()
        .map(|j| model.joint_index(j).unwrap())
        .collect();
    let hand = model.frame_index(g1::HAND_FRAMES[0]).unwrap();
    let mut state = State::new(&model, n);
    let z0 = standing_base_height(&model, &q0) as f32;
    let mut rng = SplitMix64::new(seed);
    for e in 0..n {
        state.base_pos[2 * state.stride + e] = z0;
        for (j, v) in q0.iter().enumerate() {
            state.q[j * state.stride + e] = *v as f32;
        }
        for &j in &arm {
            let jt = &model.joints[j];
            state.q[j * state.stride + e] = rng.range(jt.lower, jt.upper) as f32;
        }
    }
    let mut data = Data::new(&model, &state);
    batch::kinematics(&model, &state, &mut data);
    (0..n)
        .map(|env| {
            EnvView {
                model: &model,
                state: &state,
                data: &data,
                env,
            }
            .frame_pos_heading(hand)
        })
        .collect()
}

fn nearest(cloud: &[[f64; 3]], p: [f64; 3]) -> f64 {
    cloud
        .iter()
        .map(|c| (0..3).map(|k| (c[k] - p[k]).powi(2)).sum::<f64>())
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Gap quantiles (P50, P90) of targets drawn by `draw` to the reachable cloud.
fn gaps(cloud: &[[f64; 3]], mut draw: impl FnMut() -> [f64; 3]) -> (f64, f64) {
    let mut g: Vec<f64> = (0..1000).map(|_| nearest(cloud, draw())).collect();
    (quantile(&mut g, 0.5), quantile(&mut g, 0.9))
}

#[test]
fn box_targets_are_partly_out_of_reach_and_reachable_targets_are_not() {
    let cloud = reachable_cloud(40_000, 3);
    let cfg = CommandConfig::default();
    let b = cfg.left_hand_box;
    let mut rng = SplitMix64::new(9);
    let (box_p50, box_p90) = gaps(&cloud, || {
        std::array::from_fn(|k| rng.range(b.lo[k], b.hi[k]))
    });
    // The 40k-point cloud itself resolves about 2 cm (its P50 gap to its own box's reachable
    // points): a box target ≥ 10 cm from every cloud point is out of reach.
    eprintln!("box targets: gap to the reachable cloud P50 {box_p50:.3} P90 {box_p90:.3} m");
    assert!(box_p90 > 0.10, "box P90 gap {box_p90:.3} m");
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
    let ws = ArmWorkspace::sample(&model, &q0, hands, &cfg, 1).unwrap();
    let mut rng = SplitMix64::new(10);
    let (ws_p50, ws_p90) = gaps(&cloud, || ws.draw(0, &mut rng).pos);
    eprintln!("reachable targets: P50 {ws_p50:.3} P90 {ws_p90:.3} m");
    assert!(ws_p90 < 0.03, "reachable P90 gap {ws_p90:.3} m");
    for (h, poses) in ws.poses.iter().enumerate() {
        let bx = ceer_env::reach::hand_box(&cfg, h);
        assert!(poses.len() > 1000, "hand {h}: {} goals", poses.len());
        for p in poses {
            assert!((0..3).all(|k| p.pos[k] >= bx.lo[k] && p.pos[k] <= bx.hi[k]));
        }
    }
}

/// Teleporting the arms of a standing robot to the command's arm reference puts each hand at the
/// commanded position (the privileged `hand_pos` term, the simulator's own kinematics) to < 1 mm,
/// at every step of smooth reachable command trajectories.
#[test]
fn commanded_hands_are_where_the_arm_reference_puts_them() {
    let mut cfg = EnvConfig {
        num_envs: 4,
        seed: 7,
        randomize: RandomizeConfig::none(),
        perturb: false,
        ..EnvConfig::default()
    };
    cfg.commands.hand_targets = HandTargets::Reachable;
    cfg.commands.resample_s = [0.3, 0.6];
    let mut env = G1Env::new(cfg).unwrap();
    env.set_auto_reset(false);
    env.reset();
    let n = env.num_envs();
    let nj = env.action_dim();
    let joints = env.commands.workspace.as_ref().unwrap().joints;
    let mut moved = 0.0f64;
    let mut before = env.sent_command(0).hand_pos[0];
    for _ in 0..100 {
        env.step(&vec![0.0; n * nj]);
        // Put the robot back upright at the default pose with its arms at the reference.
        let s = env.state.stride;
        for e in 0..n {
            for c in 0..3 {
                env.state.base_pos[c * s + e] = if c == 2 { 0.8 } else { 0.0 };
            }
            env.state.base_quat[e] = 1.0;
            for c in 1..4 {
                env.state.base_quat[c * s + e] = 0.0;
            }
            for (j, v) in env.default_pose().to_vec().into_iter().enumerate() {
                env.state.q[j * s + e] = v as f32;
            }
            let r = env.commands.arm_reference(e);
            for h in 0..2 {
                for k in 0..ARM_DOF {
                    env.state.q[joints[h][k] * s + e] = r[h][k] as f32;
                }
            }
        }
        batch::kinematics(&env.model, &env.state, &mut env.data);
        for e in 0..n {
            let v = EnvView {
                model: &env.model,
                state: &env.state,
                data: &env.data,
                env: e,
            };
            for (h, f) in g1::HAND_FRAMES.iter().enumerate() {
                let actual = v.frame_pos_heading(env.model.frame_index(f).unwrap());
                let commanded = env.sent_command(e).hand_pos[h];
                let err = (0..3)
                    .map(|k| (actual[k] - commanded[k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(err < 1e-3, "env {e} hand {h}: {err:.4} m");
            }
        }
        let now = env.sent_command(0).hand_pos[0];
        moved += (0..3)
            .map(|k| (now[k] - before[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        before = now;
    }
    assert!(
        moved > 0.3,
        "the left hand command moved only {moved:.3} m in 2 s"
    );
}

fn g1_ik(n: usize) -> (ArmWorkspace, ceer_env::reach::ArmIk, [[f64; ARM_DOF]; 2]) {
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
    let ws = ArmWorkspace::sample(&model, &q0, hands, &CommandConfig::default(), 2).unwrap();
    let _ = n;
    let ik = ceer_env::reach::ArmIk::new(&model, &q0, hands, ws.joints);
    let default = ws.default;
    (ws, ik, default)
}

/// From the default pose, damped least squares reaches sampled reachable hand poses (the
/// workspace's own forward kinematics): position to < 1 mm for ≥ 95 % of 200 targets.
#[test]
fn ik_reaches_reachable_poses_from_the_default_pose() {
    let n = 200;
    let (ws, mut ik, default) = g1_ik(n);
    ik.iterations = 40;
    // The IK's chain is the simulator's kinematics: its hand poses equal HandFk's.
    {
        let model = g1::load(BaseKind::Floating).unwrap();
        let q0 = g1::stand_pose(&model);
        let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
        let mut fk = ceer_env::reach::HandFk::new(&model, &q0, hands, ws.joints, 64);
        let mut r = SplitMix64::new(1);
        let qs: Vec<_> = (0..64)
            .map(|_| [ws.draw(0, &mut r).q, ws.draw(1, &mut r).q])
            .collect();
        for (p, q) in fk.poses(&qs).iter().zip(&qs) {
            for h in 0..2 {
                let (pos, quat) = ik.hand_pose(h, &q[h]);
                let dp = (0..3)
                    .map(|c| (pos[c] - p[h].pos[c]).abs())
                    .fold(0.0, f64::max);
                let dq = ceer_env::geometry::quat_angle(quat, p[h].quat);
                assert!(dp < 1e-5 && dq < 1e-4, "hand {h}: {dp:.2e} m, {dq:.2e} rad");
            }
        }
    }
    let mut rng = SplitMix64::new(5);
    let targets: Vec<[ceer_env::reach::HandPose; 2]> = (0..n)
        .map(|_| {
            std::array::from_fn(|h| {
                let p = ws.draw(h, &mut rng);
                (p.pos, p.quat)
            })
        })
        .collect();
    let mut q = vec![default; n];
    ik.solve(&targets, &mut q);
    // The achieved error, measured by the simulator's own kinematics (not the IK's chain).
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
    let mut fk = ceer_env::reach::HandFk::new(&model, &q0, hands, ws.joints, n);
    let reached = fk.poses(&q);
    let mut all: Vec<f64> = reached
        .iter()
        .zip(&targets)
        .flat_map(|(p, t)| {
            (0..2).map(move |h| {
                (0..3)
                    .map(|c| (p[h].pos[c] - t[h].0[c]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
        })
        .collect();
    let p95 = quantile(&mut all, 0.95);
    eprintln!(
        "IK from default: position error P50 {:.2e} P95 {p95:.2e} m",
        quantile(&mut all, 0.5)
    );
    assert!(p95 < 1e-3, "P95 {p95}");
}

/// Warm-started from the last solution, two iterations per 20 ms step follow a reference moving
/// at the generator's joint speed (1.5 rad/s) to < 5 mm at every step.
#[test]
fn warm_started_ik_follows_a_moving_reference() {
    let n = 16;
    let (ws, ik, default) = g1_ik(n);
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
    let mut fk = ceer_env::reach::HandFk::new(&model, &q0, hands, ws.joints, n);
    let mut rng = SplitMix64::new(8);
    let mut reference = vec![default; n];
    let mut goals: Vec<_> = (0..n)
        .map(|_| [ws.draw(0, &mut rng).q, ws.draw(1, &mut rng).q])
        .collect();
    let mut q = vec![default; n];
    let mut worst = 0.0f64;
    for step in 0..250 {
        if step % 100 == 99 {
            goals = (0..n)
                .map(|_| [ws.draw(0, &mut rng).q, ws.draw(1, &mut rng).q])
                .collect();
        }
        for (r, g) in reference.iter_mut().zip(&goals) {
            for h in 0..2 {
                ceer_env::reach::step_towards(&mut r[h], &g[h], 1.5 * 0.02);
            }
        }
        let targets: Vec<[ceer_env::reach::HandPose; 2]> = fk
            .poses(&reference)
            .iter()
            .map(|p| std::array::from_fn(|h| (p[h].pos, p[h].quat)))
            .collect();
        ik.solve(&targets, &mut q);
        for (p, t) in fk.poses(&q).iter().zip(&targets) {
            for h in 0..2 {
                let e = (0..3)
                    .map(|c| (p[h].pos[c] - t[h].0[c]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                worst = worst.max(e);
            }
        }
    }
    eprintln!("warm-started IK: worst position error {worst:.2e} m over 250 steps");
    assert!(worst < 5e-3, "{worst}");
}

/// With `arm_feedforward` the zero action sends the arm joints to the inverse kinematics of the
/// sent hand command: the hand pose of the arm targets (simulator kinematics) is the commanded
/// one to < 5 mm at every step of moving reachable commands; without it they stay at the default.
#[test]
fn the_arm_feedforward_targets_the_commanded_hand_pose() {
    let mut cfg = EnvConfig {
        num_envs: 4,
        seed: 3,
        randomize: RandomizeConfig::none(),
        perturb: false,
        arm_feedforward: true,
        ..EnvConfig::default()
    };
    cfg.commands.hand_targets = HandTargets::Reachable;
    cfg.commands.resample_s = [0.4, 0.8];
    let mut env = G1Env::new(cfg.clone()).unwrap();
    env.set_auto_reset(false);
    env.reset();
    let joints = env.commands.workspace.as_ref().unwrap().joints;
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let hands = g1::HAND_FRAMES.map(|f| model.frame_index(f).unwrap());
    let mut fk = ceer_env::reach::HandFk::new(&model, &q0, hands, joints, 4);
    let (n, nj) = (env.num_envs(), env.action_dim());
    let s = env.state.stride;
    let mut worst = 0.0f64;
    let mut moved = 0.0f64;
    for step in 0..40 {
        // The targets the next action will use are those of the command now sent.
        let commands: Vec<_> = (0..n).map(|e| *env.sent_command(e)).collect();
        env.step(&vec![0.0; n * nj]);
        let arm_targets: Vec<_> = (0..n)
            .map(|e| joints.map(|arm| arm.map(|j| env.data.q_target[j * s + e] as f64)))
            .collect();
        if step < 5 {
            continue; // the IK converging from the default pose after the first goal
        }
        for (p, command) in fk.poses(&arm_targets).iter().zip(&commands) {
            for h in 0..2 {
                let c = command.hand_pos[h];
                let err = (0..3)
                    .map(|k| (p[h].pos[k] - c[k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                worst = worst.max(err);
                let d = command.hand_pos[h];
                let nominal = env.commands.nominal.hand_pos[h];
                moved = moved.max(
                    (0..3)
                        .map(|k| (d[k] - nominal[k]).powi(2))
                        .sum::<f64>()
                        .sqrt(),
                );
            }
        }
    }
    eprintln!(
        "feed-forward hand pose error ≤ {worst:.2e} m; commands up to {moved:.2} m from nominal"
    );
    assert!(worst < 5e-3, "{worst}");
    assert!(moved > 0.1, "{moved}");
    cfg.arm_feedforward = false;
    let mut plain = G1Env::new(cfg).unwrap();
    plain.reset();
    for _ in 0..10 {
        plain.step(&vec![0.0; n * nj]);
    }
    for (h, arm) in joints.iter().enumerate() {
        for &j in arm {
            let t = plain.data.q_target[j * s] as f64;
            assert!(
                (t - plain.default_pose()[j]).abs() < 1e-6,
                "hand {h} joint {j}: {t}"
            );
        }
    }
}

/// The arm feed-forward's gravity torques (`ArmIk::gravity_torques`, a serial-chain sum over the
/// bodies beyond each arm joint) equal the simulator's f64 RNEA at zero velocity and
/// acceleration on the fixed-base G1 (pelvis upright, waist and legs at the default pose, the
/// arms at random in-limit configurations): the torque that holds the arm still. RNEA is the
/// project's validated dynamics (against Pinocchio), an independent computation over the whole
/// tree. Tolerance 1e-9 N·m (measured ≈ 1e-15).
#[test]
fn arm_gravity_torques_equal_rnea_holding_torques() {
    use ceer_sim::dynamics::{
        BaseState, ExtWrench, Workspace, external_wrenches, kinematics, rnea,
    };
    use ceer_sim::spatial::{Sv, V3};
    let (ws, ik, default) = g1_ik(1);
    let model = g1::load(BaseKind::Fixed).unwrap();
    let nj = model.n_joints();
    let base = BaseState {
        pos: V3::new(0.0, 0.0, 1.0),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    };
    let mut rng = SplitMix64::new(11);
    let mut worst = 0.0f64;
    let mut largest = 0.0f64;
    for sample in 0..20 {
        let mut q = g1::stand_pose(&model);
        let mut arms = default;
        for (h, arm) in arms.iter_mut().enumerate() {
            for (k, qk) in arm.iter_mut().enumerate() {
                let j = &model.joints[ws.joints[h][k]];
                if sample > 0 {
                    *qk = rng.range(j.lower, j.upper);
                }
                q[ws.joints[h][k]] = *qk;
            }
        }
        let mut w = Workspace::<f64>::new(&model);
        kinematics(&model, &mut w, &base, &q);
        external_wrenches(&model, &mut w, &vec![ExtWrench::zero(); model.n_bodies()]);
        let mut tau = vec![0.0; nj];
        rnea(
            &model,
            &mut w,
            &base,
            &vec![0.0; nj],
            &vec![0.0; nj],
            &mut tau,
        );
        for (h, arm) in arms.iter().enumerate() {
            let mine = ik.gravity_torques(h, arm);
            for k in 0..ARM_DOF {
                let reference = tau[ws.joints[h][k]];
                worst = worst.max((mine[k] - reference).abs());
                largest = largest.max(reference.abs());
            }
        }
    }
    eprintln!("worst |Δτ| {worst:.3e} N·m, largest |τ| {largest:.2} N·m");
    assert!(largest > 1.0, "the samples load the arms ({largest} N·m)");
    assert!(
        worst < 1e-9,
        "gravity torques differ from RNEA by {worst:.3e} N·m"
    );
}
