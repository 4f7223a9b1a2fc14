//! The swing-leg reference of the `leg_gait_ref` reward, checked on the G1's own kinematics.
//!
//! The offsets (hip −A, knee +2A, ankle −A) rotate the thigh by −A and the shank by +A about
//! parallel pitch axes, so the foot keeps its orientation (the three pitch rotations cancel) and
//! the ankle rises by what planar two-link geometry predicts from the default pose's link
//! vectors.

use ceer_env::terms::{EnvView, GaitClock, GaitConfig};
use ceer_sim::batch::{self, Data, State};
use ceer_sim::g1;
use ceer_sim::model::{BaseKind, Model};
use ceer_sim::scenario::standing_base_height;

/// World positions of `frames` (and the world rotation of the last one's body) with the legs at
/// `q`.
fn fk(model: &Model, q: &[f64], frames: &[usize]) -> (Vec<[f64; 3]>, [[f64; 3]; 3]) {
    let mut state = State::new(model, 1);
    state.base_pos[2 * state.stride] = standing_base_height(model, q) as f32;
    state.base_quat[0] = 1.0;
    for (j, v) in q.iter().enumerate() {
        state.q[j * state.stride] = *v as f32;
    }
    let mut data = Data::new(model, &state);
    batch::kinematics(model, &state, &mut data);
    let v = EnvView {
        model,
        state: &state,
        data: &data,
        env: 0,
    };
    let pos = frames.iter().map(|&f| v.frame_pos_world(f)).collect();
    let last = model.frames[*frames.last().unwrap()].body;
    (pos, v.body_rot(last))
}

fn walking_at(phase: f64) -> GaitClock {
    GaitClock {
        walking: true,
        phase,
    }
}

#[test]
fn swing_bump_is_zero_in_stance_and_one_at_mid_swing() {
    let cfg = GaitConfig::default();
    let mid_swing = cfg.stance_fraction + 0.5 * (1.0 - cfg.stance_fraction);
    assert_eq!(GaitClock::default().swing_bump(&cfg, 0), 0.0);
    assert_eq!(walking_at(0.1).swing_bump(&cfg, 0), 0.0);
    assert!((walking_at(mid_swing).swing_bump(&cfg, 0) - 1.0).abs() < 1e-12);
    // The right foot runs half a cycle behind the left.
    assert!((walking_at(mid_swing - 0.5).swing_bump(&cfg, 1) - 1.0).abs() < 1e-12);
    assert_eq!(walking_at(mid_swing).swing_bump(&cfg, 1), 0.0);
    let offsets = walking_at(mid_swing).leg_reference_offsets(&cfg, 0);
    let a = cfg.swing_joint_amplitude;
    assert_eq!(offsets, [-a, 2.0 * a, -a]);
}

#[test]
fn swing_reference_lifts_the_foot_with_its_sole_level() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let joint = |n: &str| model.joint_index(n).unwrap();
    // A URDF link's frame sits on the joint that moves it.
    let frame = |n: &str| model.frame_index(n).unwrap();
    let (hip, knee, ankle) = (
        joint("left_hip_pitch_joint"),
        joint("left_knee_joint"),
        joint("left_ankle_pitch_joint"),
    );
    let frames = [
        frame("left_hip_pitch_link"),
        frame("left_knee_link"),
        frame("left_ankle_pitch_link"),
        frame(g1::FOOT_FRAMES[0]),
    ];
    let cfg = GaitConfig::default();
    let mid_swing = cfg.stance_fraction + 0.5 * (1.0 - cfg.stance_fraction);
    let offsets = walking_at(mid_swing).leg_reference_offsets(&cfg, 0);
    let mut q = q0.clone();
    for (j, d) in [hip, knee, ankle].into_iter().zip(offsets) {
        q[j] += d;
    }
    // Same base height for both, so world z differences are the leg's own.
    let (p0, r0) = fk(&model, &q0, &frames);
    let (p1, r1) = fk(&model, &q, &frames);
    let max_diff = (0..9)
        .map(|k| (r0[k / 3][k % 3] - r1[k / 3][k % 3]).abs())
        .fold(0.0, f64::max);
    assert!(max_diff < 1e-5, "foot orientation changed: {r0:?} → {r1:?}");
    // Planar prediction: rotate the thigh by the hip offset and the shank by hip + knee about y
    // (x' = x cos θ + z sin θ, z' = −x sin θ + z cos θ).
    let rot_z = |v: [f64; 3], th: f64| -v[0] * th.sin() + v[2] * th.cos();
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let thigh = sub(p0[1], p0[0]);
    let shank = sub(p0[2], p0[1]);
    let predicted_rise =
        rot_z(thigh, offsets[0]) + rot_z(shank, offsets[0] + offsets[1]) - thigh[2] - shank[2];
    let rise = (p1[3][2] - p1[0][2]) - (p0[3][2] - p0[0][2]);
    assert!(predicted_rise > 0.03, "mid-swing lift {predicted_rise} m");
    assert!(
        (rise - predicted_rise).abs() < 2e-3,
        "foot rise {rise} m, planar prediction {predicted_rise} m"
    );
}

/// With `velocity_sweep`, a planted foot at the start of its stance sits half a stance's travel
/// ahead of (and to the commanded side of) its default place, with its sole still level, and
/// turned by half a stance's yaw: measured on the G1's forward kinematics. (The hip yaw axis
/// does not pass through the ankle, so a yaw sweep also moves the ankle a little: translation
/// and yaw are checked with separate commands.)
#[test]
fn velocity_sweep_places_the_foot_by_the_commanded_travel() {
    use ceer_env::commands::Command;
    let model = g1::load(BaseKind::Floating).unwrap();
    let q0 = g1::stand_pose(&model);
    let frame = |n: &str| model.frame_index(n).unwrap();
    let frames = [frame("left_hip_pitch_link"), frame("left_ankle_roll_link")];
    let cfg = GaitConfig {
        velocity_sweep: true,
        ..GaitConfig::default()
    };
    let (p0, r0) = fk(&model, &q0, &frames);
    let leg_length = (0..3)
        .map(|k| (p0[0][k] - p0[1][k]).powi(2))
        .sum::<f64>()
        .sqrt();
    // Phase 0: the left foot's stance begins (sweep +1, no lift).
    let clock = walking_at(0.0);
    assert_eq!(clock.sweep(&cfg, 0), 1.0);
    // Ankle displacement relative to the hip, and sole yaw change, under `command`.
    let placed = |lin_vel: [f64; 2], yaw_rate: f64| {
        let command = Command {
            lin_vel,
            yaw_rate,
            height: 0.75,
            hand_pos: [[0.0; 3]; 2],
            hand_quat: [[1.0, 0.0, 0.0, 0.0]; 2],
            foot_pos: [[0.0; 3]; 2],
        };
        let offsets = clock.leg_reference(&cfg, 0, &command, leg_length);
        let mut q = q0.clone();
        for (name, delta) in ceer_env::terms::LEG_REFERENCE_JOINTS.iter().zip(offsets) {
            q[model.joint_index(&format!("left_{name}")).unwrap()] += delta;
        }
        let (p1, r1) = fk(&model, &q, &frames);
        let moved: [f64; 2] =
            std::array::from_fn(|k| (p1[1][k] - p1[0][k]) - (p0[1][k] - p0[0][k]));
        let yaw = |r: [[f64; 3]; 3]| r[1][0].atan2(r[0][0]);
        (moved, yaw(r1) - yaw(r0), r1[2][2])
    };
    let stance_s = cfg.stance_fraction * cfg.period_s;
    let (moved, _, z_axis_z) = placed([0.4, 0.2], 0.0);
    for (k, v) in [0.4, 0.2].into_iter().enumerate() {
        let want = 0.5 * v * stance_s;
        assert!(
            (moved[k] - want).abs() < 0.15 * want,
            "axis {k}: the ankle moved {} m, expected {want} m",
            moved[k]
        );
    }
    // Roll and pitch of the sole unchanged: its z axis stays vertical.
    assert!((z_axis_z - r0[2][2]).abs() < 1e-3, "sole tilted");
    let (_, yaw, _) = placed([0.0, 0.0], 0.5);
    let want_yaw = 0.5 * 0.5 * stance_s;
    assert!(
        (yaw - want_yaw).abs() < 0.1 * want_yaw,
        "sole yaw {yaw} rad, expected {want_yaw}"
    );
}

/// `step_in_place`: the clock runs under a standing command (one full period comes back to the
/// same phase, each foot swings once), and without it a standing command holds phase 0.
#[test]
fn step_in_place_runs_the_clock_under_a_standing_command() {
    let stand = ceer_env::commands::Command {
        lin_vel: [0.0; 2],
        yaw_rate: 0.0,
        height: 0.75,
        hand_pos: [[0.0; 3]; 2],
        hand_quat: [[1.0, 0.0, 0.0, 0.0]; 2],
        foot_pos: [[0.0; 3]; 2],
    };
    let dt = 0.02;
    let marching = GaitConfig {
        step_in_place: true,
        ..GaitConfig::default()
    };
    let steps = (marching.period_s / dt).round() as usize;
    let mut clock = GaitClock::default();
    let mut swing_steps = [0usize; 2];
    for _ in 0..steps {
        clock.advance(&marching, &stand, dt);
        assert!(clock.walking);
        for (f, n) in swing_steps.iter_mut().enumerate() {
            *n += usize::from(!clock.stance(&marching, f));
        }
    }
    assert!(
        clock.phase < 1e-9 || (1.0 - clock.phase) < 1e-9,
        "{}",
        clock.phase
    );
    let expected = ((1.0 - marching.stance_fraction) * steps as f64).round() as usize;
    for n in swing_steps {
        assert!(
            n.abs_diff(expected) <= 1,
            "{n} swing steps, expected {expected}"
        );
    }
    let still = GaitConfig::default();
    let mut clock = GaitClock::default();
    for _ in 0..steps {
        clock.advance(&still, &stand, dt);
        assert!(!clock.walking && clock.phase == 0.0);
    }
}
