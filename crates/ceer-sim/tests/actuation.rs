//! The deployed G1 actuation (`assets/g1/g1_29dof.pd.toml`) and the actuator's velocity limit.
//!
//! Truth: the gain formula of the official CEER2 code (kp = armature·ω², kd = 2ζ·armature·ω,
//! ω = 2π·10 rad/s, ζ = 2) and the table of its values; the velocity limit's bound
//! follows from the one-step impulse the actuator can no longer add.

use ceer_sim::batch::{self, Data, State};
use ceer_sim::step::{StepConfig, torque_bounds, velocity_limit};
use ceer_sim::{BaseKind, g1};

#[test]
fn deployed_gains_follow_the_armature_formula_and_the_table() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let act = g1::deployed_actuation(&model).unwrap();
    let w = std::f64::consts::TAU * 10.0;
    for (j, joint) in model.joints.iter().enumerate() {
        let arm = model.joints[j].armature;
        let (kp, kd) = (arm * w * w, 2.0 * 2.0 * arm * w);
        assert!(
            (act.kp[j] - kp).abs() < 1e-4 * kp,
            "{}: kp {} vs {kp}",
            joint.name,
            act.kp[j]
        );
        assert!(
            (act.kd[j] - kd).abs() < 1e-4 * kd,
            "{}: kd {} vs {kd}",
            joint.name,
            act.kd[j]
        );
    }
    // The table: (joint, kp, kd, effort, velocity limit, action scale).
    let table = [
        ("left_hip_pitch_joint", 40.179, 2.558, 88.0, 32.0, 0.5),
        ("right_hip_yaw_joint", 40.179, 2.558, 88.0, 32.0, 0.25),
        ("waist_yaw_joint", 40.179, 2.558, 88.0, 32.0, 0.25),
        ("left_hip_roll_joint", 99.098, 6.309, 139.0, 20.0, 0.25),
        ("right_knee_joint", 99.098, 6.309, 139.0, 20.0, 0.5),
        ("left_ankle_roll_joint", 28.501, 1.814, 50.0, 37.0, 0.5),
        ("waist_pitch_joint", 28.501, 1.814, 50.0, 37.0, 0.25),
        ("right_shoulder_yaw_joint", 14.251, 0.9072, 25.0, 37.0, 1.0),
        ("left_elbow_joint", 14.251, 0.9072, 25.0, 37.0, 1.0),
        ("right_wrist_roll_joint", 14.251, 0.9072, 25.0, 37.0, 1.0),
        ("left_wrist_yaw_joint", 16.778, 1.0681, 5.0, 22.0, 1.0),
    ];
    for (name, kp, kd, effort, vel, scale) in table {
        let j = model.joint_index(name).unwrap();
        assert!((act.kp[j] - kp).abs() < 1e-3, "{name}: kp {}", act.kp[j]);
        assert!((act.kd[j] - kd).abs() < 1e-3, "{name}: kd {}", act.kd[j]);
        assert_eq!(model.joints[j].effort, effort, "{name}: effort");
        assert_eq!(model.joints[j].velocity, vel, "{name}: velocity");
        assert_eq!(act.action_scale[j], scale, "{name}: action scale");
    }
}

#[test]
fn actuation_file_errors_name_the_joint() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let missing = g1::G1_PD.replace("left_knee_joint = 99.0984\n", "");
    let e = g1::parse_actuation_toml(&missing, &model)
        .unwrap_err()
        .to_string();
    assert!(e.contains("left_knee_joint") && e.contains("[kp]"), "{e}");
    let unknown = g1::G1_PD.replace("[kd]\n", "[kd]\nleft_tail_joint = 1.0\n");
    let e = g1::parse_actuation_toml(&unknown, &model)
        .unwrap_err()
        .to_string();
    assert!(e.contains("left_tail_joint"), "{e}");
    let negative = g1::G1_PD.replace("waist_yaw_joint = 0.25", "waist_yaw_joint = -0.25");
    let e = g1::parse_actuation_toml(&negative, &model)
        .unwrap_err()
        .to_string();
    assert!(e.contains("waist_yaw_joint"), "{e}");
}

#[test]
fn torque_bounds_cut_only_the_accelerating_side_past_the_limit() {
    assert_eq!(torque_bounds(0.0f64, 25.0, 37.0), (-25.0, 25.0));
    assert_eq!(torque_bounds(36.9f64, 25.0, 37.0), (-25.0, 25.0));
    assert_eq!(torque_bounds(37.5f64, 25.0, 37.0), (-25.0, 0.0));
    assert_eq!(torque_bounds(-40.0f64, 25.0, 37.0), (0.0, 25.0));
}

/// A fixed-base G1 wrist-yaw joint (effort 5 N·m, limit 22 rad/s) driven by a huge PD target
/// for 1 s (the rest of the robot held by a stiff PD):
/// without the limit its speed would keep rising past 22 rad/s; with it, once past 22 rad/s the
/// motor adds nothing, so the speed can exceed the limit by at most one step's acceleration under
/// full effort, `h · τ_max / I_min` with the joint's smallest possible effective inertia
/// (its armature). Measured beside the bound in the message.
/// Peak |q̇| of joint `j` over 1 s, and whether the state stayed finite.
fn wrist_peak_speed(model: &ceer_sim::Model, j: usize) -> (f32, bool) {
    let cfg = StepConfig {
        joint_limits: false,
        ..StepConfig::default()
    };
    let mut state = State::new(model, 1);
    let mut data = Data::new(model, &state);
    state.base_pos[2 * state.stride] = 2.0;
    // Every other joint is held at 0 by a stiff PD, so the passive chain does not flail and feed
    // the wrist through inertial coupling.
    for k in 0..model.n_joints() {
        let i = state.at(k, 0);
        data.kp[i] = 200.0;
        data.kd[i] = 5.0;
    }
    let i = state.at(j, 0);
    data.q_target[i] = 1e4;
    data.kp[i] = 1e3;
    data.kd[i] = 0.0;
    let mut peak = 0.0f32;
    for _ in 0..200 {
        batch::step(model, &cfg, &mut state, &mut data);
        if data.nonfinite[0] {
            return (peak, false);
        }
        peak = peak.max(state.qd[i].abs());
    }
    (peak, true)
}

#[test]
fn a_joint_driven_hard_stays_near_its_velocity_limit() {
    let mut model = g1::load(BaseKind::Fixed).unwrap();
    let j = model.joint_index("left_wrist_yaw_joint").unwrap();
    let joint = model.joints[j].clone();
    let vmax = velocity_limit(&joint);
    let (peak, finite) = wrist_peak_speed(&model, j);
    assert!(finite, "the limited run went non-finite");
    let one_step = StepConfig::default().dt * joint.effort / joint.armature;
    // The same joint without a velocity limit.
    model.joints[j].velocity = 0.0;
    // (It spins up at ~1000 rad/s² until the explicit integration of the spinning hand fails.)
    let (unlimited, _) = wrist_peak_speed(&model, j);
    eprintln!(
        "wrist yaw: peak {peak:.2} rad/s (limit {vmax}, one-step bound {:.1}); without the limit {unlimited:.1}",
        vmax + one_step
    );
    assert!(
        peak as f64 > 0.9 * vmax,
        "the joint never got near its limit: {peak}"
    );
    assert!(
        (peak as f64) < vmax + one_step,
        "peak {peak} rad/s, limit {vmax}"
    );
    assert!(
        unlimited as f64 > 3.0 * vmax,
        "without the limit: {unlimited}"
    );
}

/// The model's joint order (the action order) is Unitree's G1 29-DoF motor order 0–28
/// (`unitree_sdk2` `G1JointIndex`), so a deployed action vector maps to motors by index.
#[test]
fn joint_order_is_the_unitree_motor_order() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let leg = [
        "hip_pitch",
        "hip_roll",
        "hip_yaw",
        "knee",
        "ankle_pitch",
        "ankle_roll",
    ];
    let arm = [
        "shoulder_pitch",
        "shoulder_roll",
        "shoulder_yaw",
        "elbow",
        "wrist_roll",
        "wrist_pitch",
        "wrist_yaw",
    ];
    let mut want: Vec<String> = Vec::new();
    for side in ["left", "right"] {
        want.extend(leg.iter().map(|j| format!("{side}_{j}_joint")));
    }
    want.extend(["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"].map(String::from));
    for side in ["left", "right"] {
        want.extend(arm.iter().map(|j| format!("{side}_{j}_joint")));
    }
    let got: Vec<&str> = model.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(got, want);
}
