//! The project's built-in Unitree G1 (29 DoF) description from `assets/g1/`, compiled into the
//! binary so that no file needs to be found at run time.

use crate::model::{BaseKind, Model};
use crate::urdf::{LoadOptions, ModelError, load_urdf_str, parse_armature_toml};

/// The G1 URDF text.
pub const G1_URDF: &str = include_str!("../../../assets/g1/g1_29dof.urdf");
/// The G1 rotor-armature side file.
pub const G1_ACTUATORS: &str = include_str!("../../../assets/g1/g1_29dof.actuators.toml");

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
