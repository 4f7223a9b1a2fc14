//! The project's built-in Unitree G1 (29 DoF) description from `assets/g1/`, compiled into the
//! binary so that no file needs to be found at run time.

use std::collections::HashMap;

use crate::model::{BaseKind, Model};
use crate::urdf::{LoadOptions, ModelError, load_urdf_str, parse_armature_toml};

/// The G1 URDF text.
pub const G1_URDF: &str = include_str!("../../../assets/g1/g1_29dof.urdf");
/// The G1 rotor-armature side file.
pub const G1_ACTUATORS: &str = include_str!("../../../assets/g1/g1_29dof.actuators.toml");
/// The deployed G1 actuation (per-joint kp, kd and action scale).
pub const G1_PD: &str = include_str!("../../../assets/g1/g1_29dof.pd.toml");

/// Left and right hand end-effector frames.
pub const HAND_FRAMES: [&str; 2] = ["left_hand_ee", "right_hand_ee"];
/// Left and right foot frames (sole centre).
pub const FOOT_FRAMES: [&str; 2] = ["left_foot_ee", "right_foot_ee"];

/// Loads the built-in G1 with its armature.
pub fn load(base: BaseKind) -> Result<Model, ModelError> {
    let armature = parse_armature_toml(G1_ACTUATORS)?;
    load_urdf_str(G1_URDF, &LoadOptions { base, armature })
}

/// The standing pose used by the `stand` and `swing` scenarios (rad); joints not listed are 0.
pub const STAND_POSE: [(&str, f64); 10] = [
    ("left_hip_pitch_joint", -0.1),
    ("right_hip_pitch_joint", -0.1),
    ("left_knee_joint", 0.3),
    ("right_knee_joint", 0.3),
    ("left_ankle_pitch_joint", -0.2),
    ("right_ankle_pitch_joint", -0.2),
    ("left_shoulder_roll_joint", 0.2),
    ("right_shoulder_roll_joint", -0.2),
    ("left_elbow_joint", 0.9),
    ("right_elbow_joint", 0.9),
];

/// Whether a G1 joint belongs to the upper body (waist and arms).
pub fn is_upper_body(joint: &str) -> bool {
    joint.starts_with("waist")
        || ["shoulder", "elbow", "wrist"]
            .iter()
            .any(|k| joint.contains(k))
}

/// PD gains that hold the G1 up without a policy (5× unitree_rl_gym's): legs and waist
/// kp 500 N·m/rad, kd 10 N·m·s/rad; arms kp 200, kd 5. Returns (kp, kd) per joint in model order.
pub fn stand_gains(model: &Model) -> Vec<(f64, f64)> {
    model
        .joints
        .iter()
        .map(|j| {
            let arm = ["shoulder", "elbow", "wrist"]
                .iter()
                .any(|k| j.name.contains(k));
            if arm { (200.0, 5.0) } else { (500.0, 10.0) }
        })
        .collect()
}

/// The stand pose as joint positions in model order.
pub fn stand_pose(model: &Model) -> Vec<f64> {
    let mut q = vec![0.0; model.n_joints()];
    for (name, v) in STAND_POSE {
        if let Some(j) = model.joint_index(name) {
            q[j] = v;
        }
    }
    q
}

/// Per-joint actuation in model order: PD gains and the action → target scale.
#[derive(Clone, Debug, PartialEq)]
pub struct Actuation {
    /// Proportional gain (N·m/rad).
    pub kp: Vec<f64>,
    /// Derivative gain (N·m·s/rad).
    pub kd: Vec<f64>,
    /// Joint-target offset per unit action (rad): `q_target = q_default + scale · a`.
    pub action_scale: Vec<f64>,
}

/// Parses an actuation file (`[kp]`, `[kd]`, `[action_scale]` tables keyed by joint name) for
/// `model`; every actuated joint must be in every table, and no unknown joint may appear.
pub fn parse_actuation_toml(text: &str, model: &Model) -> Result<Actuation, ModelError> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        #[allow(dead_code)]
        natural_frequency_hz: f64,
        #[allow(dead_code)]
        damping_ratio: f64,
        kp: HashMap<String, f64>,
        kd: HashMap<String, f64>,
        action_scale: HashMap<String, f64>,
    }
    let f: File = toml::from_str(text).map_err(|e| ModelError::Actuators(e.to_string()))?;
    let column = |table: &HashMap<String, f64>, what: &str| -> Result<Vec<f64>, ModelError> {
        if let Some(name) = table.keys().find(|n| model.joint_index(n).is_none()) {
            return Err(ModelError::Actuators(format!(
                "[{what}] names joint '{name}', which the model does not have"
            )));
        }
        model
            .joints
            .iter()
            .map(|j| match table.get(&j.name) {
                Some(v) if v.is_finite() && *v >= 0.0 => Ok(*v),
                Some(v) => Err(ModelError::Actuators(format!(
                    "[{what}] {} = {v} must be finite and ≥ 0",
                    j.name
                ))),
                None => Err(ModelError::Actuators(format!(
                    "[{what}] has no value for joint '{}'",
                    j.name
                ))),
            })
            .collect()
    };
    Ok(Actuation {
        kp: column(&f.kp, "kp")?,
        kd: column(&f.kd, "kd")?,
        action_scale: column(&f.action_scale, "action_scale")?,
    })
}

/// The deployed actuation of the built-in G1 (`assets/g1/g1_29dof.pd.toml`).
pub fn deployed_actuation(model: &Model) -> Result<Actuation, ModelError> {
    parse_actuation_toml(G1_PD, model)
}

/// The stand gains with a uniform action scale of 1 (the project's first, non-deployed setup).
pub fn stand_actuation(model: &Model) -> Actuation {
    let gains = stand_gains(model);
    Actuation {
        kp: gains.iter().map(|g| g.0).collect(),
        kd: gains.iter().map(|g| g.1).collect(),
        action_scale: vec![1.0; model.n_joints()],
    }
}
