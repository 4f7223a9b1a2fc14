//! Hand targets and the G1's reachable hand workspace.
//!
//! Forward kinematics over the arm's joint ranges (waist and legs at the default pose) gives a
//! cloud of reachable left-hand positions in the heading frame. Targets drawn uniformly from the
//! configured box are measured by their distance to the nearest reachable point: a sizeable
//! share of the box is out of reach (why `hand_targets = "reachable"` exists). Reachable targets
//! are checked end to end: the environment's commanded hand pose is the pose the robot's own
//! kinematics gives when its arms are put at the command's arm reference.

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
