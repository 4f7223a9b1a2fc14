//! The G1 environment's contract: shapes, standing with zero actions, resets that touch only the
//! reset environments, terms on hand-made states.

#![allow(clippy::needless_range_loop)]

use ceer_env::commands::Interface;
use ceer_env::env::{ActuationKind, EnvConfig, G1Env};
use ceer_env::geometry::mat_vec;
use ceer_env::geometry::quat_from_axis_angle;
use ceer_env::randomize::RandomizeConfig;
use ceer_env::terms::{EnvView, REWARD_NAMES, RewardConfig, TermInputs, reward_terms};
use ceer_sim::batch::{self, Data, State};
use ceer_sim::{BaseKind, g1};

/// Without force perturbations and randomisation: a PD-only G1 is knocked over by the 30 N training
/// pushes, and can be by an unlucky draw of payload, friction and gains.
fn small_env(n: usize) -> G1Env {
    env_on(n, ActuationKind::Stand)
}

fn env_on(n: usize, actuation: ActuationKind) -> G1Env {
    let cfg = EnvConfig {
        num_envs: n,
        seed: 5,
        actuation,
        perturb: false,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    G1Env::new(cfg).expect("env builds")
}

/// Zero actions for `steps` policy steps; returns the number of falls.
fn falls_under_zero_actions(env: &mut G1Env, steps: usize) -> usize {
    let zeros = vec![0.0; env.num_envs() * env.action_dim()];
    let mut falls = 0;
    for _ in 0..steps {
        let out = env.step(&zeros);
        assert!(out.obs.iter().all(|x| x.is_finite()));
        assert!(out.rewards.iter().all(|x| x.is_finite()));
        falls += out.terminated.iter().filter(|t| **t).count();
    }
    falls
}

#[test]
fn training_perturbations_reach_the_simulator() {
    let cfg = EnvConfig {
        num_envs: 4,
        seed: 2,
        ..EnvConfig::default()
    };
    let mut env = G1Env::new(cfg).unwrap();
    env.reset();
    let zeros = vec![0.0; 4 * env.action_dim()];
    let mut seen = 0.0f32;
    for _ in 0..200 {
        env.step(&zeros);
        let bodies = env.perturbed_bodies().to_vec();
        for e in 0..4 {
            for &b in &bodies {
                let f = env.data.external_wrench(e, b)[0];
                seen = seen.max((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt());
            }
        }
    }
    assert!(seen > 1.0 && seen <= 30.0 + 1e-3, "largest force {seen} N");
}

#[test]
fn zero_actions_keep_the_robot_standing_and_shapes_hold() {
    let mut env = small_env(8);
    let obs = env.reset().clone();
    assert_eq!(obs.obs.len(), 8 * env.obs_dim());
    assert_eq!(obs.critic_obs.len(), 8 * env.critic_obs_dim());
    // 3 + 3 + 29·3 + 22 = 115 actor values per frame with the default terms.
    assert_eq!(env.obs_dim(), 115);
    // Commands move the hands, the PD-only controller ignores them, but on the stiff stand gains
    // the robot stays up.
    let falls = falls_under_zero_actions(&mut env, 150);
    assert_eq!(falls, 0, "PD on the stand gains must stand for 3 s");
}

/// The deployed gains (kp 28–99 N·m/rad on the legs) are ~5–18× softer than the stand gains:
/// PD alone at the default pose cannot hold the G1 up, so standing must be learned.
#[test]
fn pd_alone_on_the_deployed_gains_falls() {
    let mut env = env_on(8, ActuationKind::Deployed);
    env.reset();
    let falls = falls_under_zero_actions(&mut env, 150);
    assert!(falls >= 8, "only {falls} of 8 envs fell in 3 s");
}

#[test]
fn resets_change_only_the_reset_environments() {
    let mut env = small_env(4);
    env.reset();
    let nj = env.action_dim();
    let mut actions = vec![0.0; 4 * nj];
    for _ in 0..20 {
        env.step(&actions);
    }
    // Knock env 2 over with a huge action, others keep zero actions; compare to a twin run.
    let mut twin = small_env(4);
    twin.reset();
    for _ in 0..20 {
        twin.step(&actions);
    }
    assert_eq!(env.state, twin.state, "identical runs");
    for a in &mut actions[2 * nj..3 * nj] {
        *a = 40.0;
    }
    let mut ended = false;
    for _ in 0..200 {
        let out = env.step(&actions);
        let zeros = vec![0.0; 4 * nj];
        twin.step(&zeros);
        if out.terminated[2] {
            ended = true;
            break;
        }
    }
    assert!(ended, "env 2 should fall");
    let s = env.state.stride;
    for e in [0usize, 1, 3] {
        for j in 0..nj {
            assert_eq!(
                env.state.q[j * s + e],
                twin.state.q[j * s + e],
                "env {e} joint {j} changed"
            );
        }
    }
    // Env 2 is back at the default pose.
    let q0 = g1::stand_pose(&env.model);
    for j in 0..nj {
        assert_eq!(env.state.q[j * s + 2], q0[j] as f32);
    }
}

#[test]
fn projected_gravity_and_heading_frame_on_a_tilted_yawed_base() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    // Yaw 0.7 rad, then pitch 0.3 rad about the body y axis.
    let q = ceer_env::geometry::quat_mul(
        quat_from_axis_angle([0.0, 0.0, 1.0], 0.7),
        quat_from_axis_angle([0.0, 1.0, 0.0], 0.3),
    );
    for c in 0..4 {
        state.base_quat[c * state.stride] = q[c] as f32;
    }
    batch::kinematics(&model, &state, &mut data);
    let v = EnvView {
        model: &model,
        state: &state,
        data: &data,
        env: 0,
    };
    let g = v.projected_gravity();
    // Gravity in a frame pitched by θ: (sin θ, 0, −cos θ).
    assert!(
        (g[0] - 0.3f64.sin()).abs() < 1e-6
            && g[1].abs() < 1e-6
            && (g[2] + 0.3f64.cos()).abs() < 1e-6,
        "{g:?}"
    );
    assert!((v.heading() - 0.7).abs() < 1e-6);
    // A world vector along the heading maps to +x of the heading frame.
    let h = v.world_to_heading([0.7f64.cos(), 0.7f64.sin(), 0.0]);
    assert!((h[0] - 1.0).abs() < 1e-6 && h[1].abs() < 1e-6);
    let r = v.base_rot();
    let x_axis = mat_vec(&r, [1.0, 0.0, 0.0]);
    assert!((x_axis[2] + 0.3f64.sin()).abs() < 1e-6);
}

#[test]
fn tracking_rewards_follow_their_kernels() {
    // At the nominal command with zero velocity the kernels are 1; a 0.1 m hand offset on one
    // hand gives (1 + e^{-1})/2 with σ = 0.1 m.
    let cfg = EnvConfig {
        num_envs: 1,
        randomize: RandomizeConfig::none(),
        ..EnvConfig::default()
    };
    let mut env = G1Env::new(cfg).unwrap();
    env.reset();
    let model = env.model.clone();
    let e = 0;
    let v = EnvView {
        model: &model,
        state: &env.state,
        data: &env.data,
        env: e,
    };
    let cmd = *env.commands.command(e);
    let hand = model.frame_index("left_hand_ee").unwrap();
    let p = v.frame_pos_heading(hand);
    for k in 0..3 {
        assert!(
            (p[k] - cmd.hand_pos[0][k]).abs() < 1e-5,
            "nominal hand target is the default-pose hand"
        );
    }
    // Offset the left-hand target by 0.1 m and evaluate the reward terms.
    let mut offset = cmd;
    offset.hand_pos[0][0] += 0.1;
    let q0 = g1::stand_pose(&model);
    let zeros = vec![0.0f32; model.n_joints()];
    let hands = [hand, model.frame_index("right_hand_ee").unwrap()];
    let feet = [
        model.frame_index("left_foot_ee").unwrap(),
        model.frame_index("right_foot_ee").unwrap(),
    ];
    let t = TermInputs {
        command: &offset,
        interface: Interface::Kp3,
        default_q: &q0,
        prev_action: &zeros,
        prev_prev_action: &zeros,
        hand_frames: hands,
        foot_frames: feet,
        perturbed_bodies: &[],
        friction: 1.0,
        payload: [0.0; 4],
        foot_speed_sq: [0.0; 2],
        touchdown_air_s: [Some(0.5), Some(0.05)],
        foot_candidates: [&[], &[]],
        arm_reference: None,
        waist_joints: &[],
        leg_joints: &[[0; 6]; 2],
        leg_length_m: 0.6,
        arm_feedforward_offset: None,
        gait: Default::default(),
        gait_cfg: &Default::default(),
        foot_z_stand: 0.0,
        // The reset base stands above the origin: the reference 0.3 m ahead of it.
        root_ref_xy: [0.3, 0.0],
        root_ref_heading: None,
    };
    let r = RewardConfig {
        root_pos: 2.0,
        feet_air_time: 10.0,
        ..RewardConfig::default()
    };
    let terms = reward_terms(&r, &v, &t, &zeros);
    // Feet air time: nothing while standing (the default gait clock), whatever touches down.
    let air_term = |terms: &[f64]| {
        terms[REWARD_NAMES
            .iter()
            .position(|n| *n == "feet_air_time")
            .unwrap()]
    };
    assert_eq!(air_term(&terms), 0.0);
    // Walking, t* = 0.3 s: touchdowns after 0.5 s and 0.05 s pay 10 · (0.2 − 0.25); a swing of
    // 1 s saturates at t*.
    let walking = TermInputs {
        gait: ceer_env::terms::GaitClock {
            walking: true,
            phase: 0.1,
        },
        ..t
    };
    let walk_terms = reward_terms(&r, &v, &walking, &zeros);
    assert!((air_term(&walk_terms) - 10.0 * (0.2 - 0.25)).abs() < 1e-12);
    let long = TermInputs {
        touchdown_air_s: [Some(1.0), None],
        ..walking
    };
    assert!((air_term(&reward_terms(&r, &v, &long, &zeros)) - 3.0).abs() < 1e-12);
    // Foot height reference: the standing pose's feet at z_stand, the left foot at mid-swing
    // (phase 0.55 + 0.45 / 2): its reference is 0.08 m higher, the right foot's (phase 0.275,
    // stance) is its own height: 0.5 e^{-(0.08 / 0.03)^2} + 0.5; nothing while standing.
    let height_term = |terms: &[f64]| {
        terms[REWARD_NAMES
            .iter()
            .position(|n| *n == "foot_height_ref")
            .unwrap()]
    };
    let r = RewardConfig {
        foot_height_ref: 1.0,
        ..r
    };
    let z_left = v.frame_pos_world(feet[0])[2];
    let z_right = v.frame_pos_world(feet[1])[2];
    assert!((z_left - z_right).abs() < 1e-9, "a symmetric standing pose");
    let mid_swing = TermInputs {
        gait: ceer_env::terms::GaitClock {
            walking: true,
            phase: 0.55 + 0.45 / 2.0,
        },
        foot_z_stand: z_left,
        ..long
    };
    let expected = 0.5 * (-(0.08f64 / 0.03).powi(2)).exp() + 0.5;
    let got = height_term(&reward_terms(&r, &v, &mid_swing, &zeros));
    assert!(
        (got - expected).abs() < 1e-9,
        "foot_height_ref {got} vs {expected}"
    );
    let standing = TermInputs {
        gait: Default::default(),
        ..mid_swing
    };
    assert_eq!(height_term(&reward_terms(&r, &v, &standing, &zeros)), 0.0);
    let term = |name: &str| terms[REWARD_NAMES.iter().position(|n| *n == name).unwrap()];
    let expected = r.hand_pos * 0.5 * (1.0 + (-1.0f64).exp());
    assert!(
        (term("hand_pos") - expected).abs() < 1e-4,
        "hand_pos {} vs {expected}",
        term("hand_pos")
    );
    // Zero velocity command and zero velocity: the velocity kernel is 1; height at nominal: 1.
    assert!((term("root_lin_vel") - r.root_lin_vel).abs() < 1e-6);
    assert!(
        (term("height") - r.height).abs() < 1e-3,
        "height {}",
        term("height")
    );
    // Root reference 0.3 m away with σ = 0.3 m: 2 · e^{-1}.
    let expected = 2.0 * (-1.0f64).exp();
    assert!(
        (term("root_pos") - expected).abs() < 1e-6,
        "root_pos {} vs {expected}",
        term("root_pos")
    );
    // No action change, no torque → zero penalties.
    assert_eq!(term("action_rate"), 0.0);
    assert_eq!(term("torques"), 0.0);
}

/// The tracking termination ends an episode exactly when the mean hand error has stayed above
/// its threshold for longer than the grace time, counts it as a termination (not a time-out),
/// and is off at threshold 0.
#[test]
fn tracking_termination_ends_the_episode_after_the_grace_time() {
    use ceer_env::commands::Command;
    let run = |hand_error_m: f64| -> Option<usize> {
        let mut cfg = EnvConfig {
            num_envs: 1,
            seed: 4,
            perturb: false,
            ..EnvConfig::default()
        };
        cfg.randomize = ceer_env::randomize::RandomizeConfig::none();
        cfg.terminations.hand_error_m = hand_error_m;
        cfg.terminations.hand_error_grace_s = 0.1;
        let mut env = G1Env::new(cfg).unwrap();
        env.set_auto_reset(false);
        let nominal = env.commands.nominal.command();
        // The left hand target 0.3 m ahead of the hand: mean error ≈ 0.15 m over both hands.
        let mut off = nominal;
        off.hand_pos[0][0] += 0.3;
        let commands: Vec<Command> = vec![off];
        env.freeze_commands(Some(commands)).unwrap();
        env.reset();
        let zeros = vec![0.0f32; env.action_dim()];
        (0..20).find(|_| {
            let out = env.step(&zeros);
            assert!(!out.truncated[0]);
            if out.terminated[0] {
                assert_eq!(out.episodes[0].end, ceer_env::env::EpisodeEnd::HandLost);
            }
            out.terminated[0]
        })
    };
    // 0.1 s of grace at 50 Hz: the 6th step over the threshold (0.12 s) ends it.
    assert_eq!(run(0.1), Some(5));
    assert_eq!(run(0.0), None, "off at threshold 0");
    assert_eq!(run(0.5), None, "an error below the threshold never ends it");
}

/// One undisturbed G1Env on the stand gains, reset, without auto-reset, whose critic observes
/// only `term`, with `configure` applied to its config and its command frozen at the nominal
/// one changed by `command`.
fn standing_env_under(
    term: ceer_env::terms::ObsTerm,
    configure: impl FnOnce(&mut EnvConfig),
    command: impl FnOnce(&mut ceer_env::commands::Command),
) -> G1Env {
    let mut cfg = EnvConfig {
        num_envs: 1,
        seed: 4,
        perturb: false,
        actuation: ActuationKind::Stand,
        ..EnvConfig::default()
    };
    cfg.randomize = RandomizeConfig::none();
    cfg.obs.critic = vec![term];
    configure(&mut cfg);
    let mut env = G1Env::new(cfg).unwrap();
    env.set_auto_reset(false);
    let mut c = env.commands.nominal.command();
    command(&mut c);
    env.freeze_commands(Some(vec![c])).unwrap();
    env.reset();
    env
}

/// The root position reference integrates the commanded velocity in the robot's heading frame
/// and stays on a leash; the root tracking termination ends an episode whose robot stands still
/// under a walking command once the reference is `root_error_m` ahead, and never when off.
#[test]
fn root_reference_integrates_the_command_and_its_termination_fires_on_standing() {
    use ceer_env::terms::{ObsTerm, advance_root_reference};
    // Analytic: heading +90°, 0.3 m/s forward for 1 s moves the reference +0.3 m in world y;
    // the leash keeps it 0.5 m from a robot that does not move.
    let mut r = [0.0; 2];
    for _ in 0..50 {
        r = advance_root_reference(
            r,
            [0.0; 2],
            std::f64::consts::FRAC_PI_2,
            [0.3, 0.0],
            0.02,
            9.0,
        );
    }
    assert!(r[0].abs() < 1e-12 && (r[1] - 0.3).abs() < 1e-12, "{r:?}");
    for _ in 0..200 {
        r = advance_root_reference(r, [0.0; 2], 0.0, [0.0, 0.3], 0.02, 0.5);
    }
    assert!(
        (r[0].hypot(r[1]) - 0.5).abs() < 1e-12,
        "leashed at 0.5 m: {r:?}"
    );

    // Per step: the observed error and the pelvis's world xy.
    type Trace = Vec<([f32; 2], [f64; 2])>;
    let run = |root_error_m: f64| -> (Option<usize>, Trace) {
        let mut env = standing_env_under(
            ObsTerm::RootPosError,
            |cfg| cfg.terminations.root_error_m = root_error_m,
            |walk| walk.lin_vel = [0.3, 0.0],
        );
        let zeros = vec![0.0f32; env.action_dim()];
        let mut errors = Vec::new();
        let ended = (0..100).find(|_| {
            let out = env.step(&zeros);
            let obs = [out.critic_obs[0], out.critic_obs[1]];
            let terminated = out.terminated[0];
            if terminated {
                assert_eq!(out.episodes[0].end, ceer_env::env::EpisodeEnd::RootLost);
            }
            let (x, y) = (env.state.at(0, 0), env.state.at(1, 0));
            let pos = [env.state.base_pos[x] as f64, env.state.base_pos[y] as f64];
            errors.push((obs, pos));
            terminated
        });
        (ended, errors)
    };
    let (ended, errors) = run(0.0);
    assert_eq!(ended, None, "off at threshold 0");
    // The reference after k + 1 steps is 0.3 m/s · (k + 1) · 0.02 s ahead of the start (the
    // heading stays ≈ 0), until the leash holds it 0.5 m from the pelvis.
    for (k, (e, pos)) in errors.iter().enumerate() {
        let reference = 0.3 * 0.02 * (k + 1) as f64;
        let expected = [(reference - pos[0]).min(0.5), -pos[1]];
        assert!(
            (e[0] as f64 - expected[0]).abs() < 2e-3 && (e[1] as f64 - expected[1]).abs() < 2e-3,
            "step {k}: error {e:?}, expected {expected:?}"
        );
    }
    assert!(errors.last().unwrap().0[0] > 0.49, "leashed at 0.5 m");
    // The same run with the termination at 0.15 m ends at the first step whose error exceeds it
    // (about 0.5 s in; the trace is the same up to there).
    let first_over = errors
        .iter()
        .position(|(e, _)| (e[0] as f64).hypot(e[1] as f64) > 0.15)
        .unwrap();
    assert!((20..=35).contains(&first_over), "{first_over}");
    assert_eq!(run(0.15).0, Some(first_over));
}

/// The heading reference integrates the yaw command and stays on its leash, wrapped to
/// (−π, π]; with it on, the root position reference advances along the reference's arc (the
/// analytic integral of a constant-rate turn), and a standing G1Env under a yaw command observes
/// the heading error grow at the commanded rate up to the leash.
#[test]
fn heading_reference_integrates_the_yaw_command_and_turns_the_root_reference() {
    use ceer_env::terms::{ObsTerm, advance_heading_reference, advance_root_reference, wrap_angle};
    use std::f64::consts::PI;
    assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
    assert!((wrap_angle(-PI) - PI).abs() < 1e-12, "(−π, π]");
    // 0.5 rad/s for 1 s with the robot turning along: +0.5 rad, no leash involved.
    let (mut r, dt) = (0.0, 0.02);
    for _ in 0..50 {
        r = advance_heading_reference(r, r, 0.5, dt, 0.3);
    }
    assert!((r - 0.5).abs() < 1e-12, "{r}");
    // A robot that does not turn holds the reference at the leash, on the commanded side.
    let mut r = 0.0;
    for _ in 0..200 {
        r = advance_heading_reference(r, 0.0, -0.5, dt, 0.3);
    }
    assert!((r + 0.3).abs() < 1e-12, "{r}");
    // Across ±π the reference wraps.
    assert!((advance_heading_reference(3.1, 3.1, 1.0, 0.1, 0.5) - (3.2 - 2.0 * PI)).abs() < 1e-12);
    // 0.3 m/s along a 0.5 rad/s turn for 2 s. Each step moves along the heading reached at
    // its end, i.e. the midpoint rule on the arc turned ahead by half a step, ωdt/2:
    // (v/ω)(sin(ωt + ωdt/2) − sin(ωdt/2), cos(ωdt/2) − cos(ωt + ωdt/2)), to O(dt²).
    let (mut heading, mut p) = (0.0, [0.0; 2]);
    for _ in 0..100 {
        heading = advance_heading_reference(heading, heading, 0.5, dt, 0.3);
        p = advance_root_reference(p, p, heading, [0.3, 0.0], dt, 9.0);
    }
    let (v, w, t) = (0.3f64, 0.5f64, 2.0f64);
    let half = w * dt / 2.0;
    let arc = [
        v / w * ((w * t + half).sin() - half.sin()),
        v / w * (half.cos() - (w * t + half).cos()),
    ];
    assert!(
        (p[0] - arc[0]).abs() < 1e-5 && (p[1] - arc[1]).abs() < 1e-5,
        "{p:?} vs {arc:?}"
    );

    // In a standing G1Env under a 0.5 rad/s command with a 0.4 rad leash, the observed heading
    // error grows by 0.01 rad per step until it sits at the leash; off, it stays 0.
    let run = |leash: f64| -> Vec<f32> {
        let mut env = standing_env_under(
            ObsTerm::RootHeadingError,
            |cfg| cfg.commands.heading_leash_rad = leash,
            |turn| turn.yaw_rate = 0.5,
        );
        let zeros = vec![0.0f32; env.action_dim()];
        (0..60).map(|_| env.step(&zeros).critic_obs[0]).collect()
    };
    let on = run(0.4);
    for (k, e) in on.iter().enumerate() {
        let expected = (0.01 * (k + 1) as f64).min(0.4);
        assert!(
            (*e as f64 - expected).abs() < 2e-3,
            "step {k}: {e} vs {expected}"
        );
    }
    assert!(run(0.0).iter().all(|e| *e == 0.0));
}

/// The fixed velocity cases report a fall's upright time and the velocities of the steps before
/// it: PD alone on the deployed gains falls (finite means over its upright steps, upright time
/// below the duration), on the stand gains it stands the whole time at ≈ 0 m/s.
#[test]
fn fixed_cases_report_upright_time_and_the_velocity_before_a_fall() {
    use ceer_env::policy::ZeroAction;
    use ceer_env::tracking::{fixed_cases, run_fixed_cases};
    for (actuation, falls) in [
        (ActuationKind::Deployed, true),
        (ActuationKind::Stand, false),
    ] {
        let mut env = env_on(4, actuation);
        let mut policy = ZeroAction {
            action_dim: env.action_dim(),
        };
        let results = run_fixed_cases(&mut env, &mut policy, &fixed_cases(), 6.0, 2.0).unwrap();
        for r in &results {
            assert_eq!(r.fell, falls, "{actuation:?} {}", r.case.name);
            assert!(
                r.achieved_lin_vel_mps.iter().all(|v| v.is_finite()),
                "{r:?}"
            );
            assert!(r.achieved_yaw_rate_radps.is_finite(), "{r:?}");
            if falls {
                assert!(r.upright_s > 0.0 && r.upright_s < 6.0, "{r:?}");
            } else {
                assert!((r.upright_s - 6.0).abs() < 1e-9, "{r:?}");
                assert!(r.achieved_lin_vel_mps[0].abs() < 0.05, "{r:?}");
                // Standing on both feet with constant (zero) actions.
                assert_eq!(r.foot_load_fraction, [1.0, 1.0], "{r:?}");
                assert_eq!(r.action_change_sq, 0.0, "{r:?}");
            }
        }
    }
}

/// Runs 60 policy steps of a default G1Env (pushes, randomisation, action filter jitter and
/// delays on, random actions, auto-resets) on a pool of `threads` threads; returns every
/// step's observations, rewards and done flags as bits.
fn trajectory_bits(threads: usize) -> Vec<u32> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let mut env = G1Env::new(EnvConfig {
            num_envs: 24,
            seed: 11,
            ..EnvConfig::default()
        })
        .unwrap();
        let n = env.num_envs() * env.action_dim();
        let mut rng = ceer_sim::rng::SplitMix64::new(3);
        let mut bits: Vec<u32> = env.reset().obs.iter().map(|x| x.to_bits()).collect();
        for _ in 0..60 {
            let actions: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect();
            let out = env.step(&actions);
            bits.extend(out.obs.iter().map(|x| x.to_bits()));
            bits.extend(out.critic_obs.iter().map(|x| x.to_bits()));
            bits.extend(out.rewards.iter().map(|x| x.to_bits()));
            bits.extend(out.terminated.iter().map(|t| *t as u32));
            bits.extend(out.truncated.iter().map(|t| *t as u32));
        }
        bits
    })
}

/// The environment layer's parallel passes (action map, rewards, observations) keep every
/// value independent of the thread count: 1, 2 and 3 threads give bit-identical trajectories.
#[test]
fn env_steps_are_bit_identical_for_any_thread_count() {
    let one = trajectory_bits(1);
    assert_eq!(one, trajectory_bits(2), "1 vs 2 threads");
    assert_eq!(one, trajectory_bits(3), "1 vs 3 threads");
}

/// A tracking fall names the push before it. PD alone on the stand gains, pushed only on the
/// torso with up to 600 N, falls, and each event names the torso with a force
/// no larger than the maximum, whose heading-frame vector has the reported magnitude; unpushed,
/// PD alone on the deployed gains falls with no push named. One event per fall, in time order.
#[test]
fn tracking_fall_events_name_the_push_before_the_fall() {
    use ceer_env::perturbation::StepRange;
    use ceer_env::policy::ZeroAction;
    use ceer_env::tracking::{TrackingConfig, run_tracking};
    let tracking = TrackingConfig {
        episodes: 4,
        episode_s: 8.0,
        ..TrackingConfig::default()
    };
    for (actuation, pushed) in [
        (ActuationKind::Stand, true),
        (ActuationKind::Deployed, false),
    ] {
        let mut cfg = EnvConfig {
            num_envs: 4,
            seed: 5,
            actuation,
            perturb: pushed,
            randomize: RandomizeConfig::none(),
            ..EnvConfig::default()
        };
        let p = &mut cfg.perturbation;
        p.links = vec!["torso_link".into()];
        p.max_force_n = 600.0;
        p.zero_force_prob = 0.0;
        p.rest_steps = StepRange::new(5, 10);
        p.hold_steps = StepRange::new(100, 200);
        let mut env = G1Env::new(cfg).unwrap();
        let mut policy = ZeroAction {
            action_dim: env.action_dim(),
        };
        let report = run_tracking(&mut env, &mut policy, &tracking).unwrap();
        // Unpushed, the deployed gains fall every time; the stand gains fall to large pushes.
        let least = if pushed { 2 } else { 4 };
        assert!(
            report.falls >= least,
            "{actuation:?}: {} falls",
            report.falls
        );
        assert_eq!(report.fall_events.len(), report.falls);
        let times: Vec<f64> = report.fall_events.iter().map(|e| e.time_s).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
        for e in &report.fall_events {
            assert!(e.time_s > 0.0 && e.time_s <= 8.0, "{e:?}");
            assert!(e.tilt_rad > 1.0 - 1e-9 || e.height_m < 0.45 + 1e-9, "{e:?}");
            if pushed {
                assert_eq!(e.link.as_deref(), Some("torso_link"), "{e:?}");
                let f = e.peak_force_heading_n;
                let norm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
                assert!((norm - e.peak_force_n).abs() < 1e-3, "{e:?}");
                assert!(
                    e.peak_force_n > 0.0 && e.peak_force_n <= 600.0 + 1e-3,
                    "{e:?}"
                );
                assert!(e.peak_before_fall_s < 1.0 + 1e-9, "{e:?}");
            } else {
                assert_eq!(e.link, None, "{e:?}");
                assert_eq!(e.peak_force_n, 0.0, "{e:?}");
            }
        }
    }
}

/// `obs.zeroed` blinds a policy to a term and to nothing else: under the same pushes, the
/// zeroed env's critic frame has zeros where the forces were (which are nonzero in the plain
/// env) and is bit-identical elsewhere, and the physics does not change (same rewards).
#[test]
fn zeroed_terms_read_zero_and_change_nothing_else() {
    use ceer_env::terms::ObsTerm;
    let make = |zeroed: Vec<ObsTerm>| {
        let mut cfg = EnvConfig {
            num_envs: 3,
            seed: 4,
            ..EnvConfig::default()
        };
        cfg.obs.zeroed = zeroed;
        G1Env::new(cfg).unwrap()
    };
    let mut plain = make(Vec::new());
    let mut blind = make(vec![ObsTerm::ExternalForces]);
    // The force slice of the critic frame: the terms before it, then 3 per pushed link.
    let cfg = plain.config().clone();
    let n_pert = plain.perturbed_bodies().len();
    let at = cfg
        .obs
        .critic
        .iter()
        .take_while(|t| **t != ObsTerm::ExternalForces)
        .map(|t| t.dim(&plain.model, cfg.commands.interface, n_pert))
        .sum::<usize>();
    let forces = at..at + 3 * n_pert;
    let width = plain.critic_obs_dim();
    plain.reset();
    blind.reset();
    let zeros = vec![0.0; 3 * plain.action_dim()];
    let mut pushed = 0;
    for _ in 0..150 {
        let a = plain.step(&zeros).clone();
        let b = blind.step(&zeros);
        assert_eq!(a.rewards, b.rewards);
        for (ra, rb) in a.critic_obs.chunks(width).zip(b.critic_obs.chunks(width)) {
            for j in 0..width {
                if forces.contains(&j) {
                    assert_eq!(rb[j], 0.0);
                    pushed += usize::from(ra[j] != 0.0);
                } else {
                    assert_eq!(ra[j].to_bits(), rb[j].to_bits(), "critic obs {j}");
                }
            }
        }
    }
    assert!(pushed > 0, "no push in 150 steps");
}

/// `obs.critic_noise` gives the critic (the teacher's input) the actor's own noisy values of the
/// terms they share: the joint velocities then agree between the two frames exactly, while the
/// noise-free base velocity stays clean; without it the critic's joint velocities differ from
/// the actor's by the uniform noise, never beyond its half-width.
#[test]
fn critic_noise_shares_the_actors_noisy_values() {
    use ceer_env::terms::ObsTerm;
    let run = |critic_noise: bool| {
        let mut cfg = EnvConfig {
            num_envs: 4,
            seed: 5,
            perturb: false,
            randomize: RandomizeConfig::none(),
            ..EnvConfig::default()
        };
        cfg.obs.actor = vec![ObsTerm::JointVel, ObsTerm::ProjectedGravity];
        cfg.obs.critic = vec![ObsTerm::BaseLinVel, ObsTerm::JointVel];
        cfg.obs.noise = vec![(ObsTerm::JointVel, 1.5), (ObsTerm::ProjectedGravity, 0.05)];
        cfg.obs.critic_noise = critic_noise;
        let mut env = G1Env::new(cfg).unwrap();
        env.reset();
        let zeros = vec![0.0; 4 * env.action_dim()];
        let out = env.step(&zeros).clone();
        let (a, c) = (env.obs_dim(), env.critic_obs_dim());
        assert_eq!((a, c), (29 + 3, 3 + 29));
        let gap: f32 = (0..4)
            .flat_map(|e| {
                let actor = out.obs[e * a..e * a + 29].to_vec();
                let critic = out.critic_obs[e * c + 3..e * c + 32].to_vec();
                actor.into_iter().zip(critic).map(|(x, y)| (x - y).abs())
            })
            .fold(0.0, f32::max);
        let base_vel: Vec<f32> = (0..4)
            .flat_map(|e| out.critic_obs[e * c..e * c + 3].to_vec())
            .collect();
        (gap, base_vel)
    };
    let (shared_gap, shared_vel) = run(true);
    let (clean_gap, clean_vel) = run(false);
    assert_eq!(
        shared_gap, 0.0,
        "the critic reads the actor's noisy joint velocities"
    );
    assert!(
        clean_gap > 0.5 && clean_gap <= 1.5 + 1e-4,
        "noise gap {clean_gap}"
    );
    assert_eq!(
        shared_vel, clean_vel,
        "terms without actor noise stay clean"
    );
}
