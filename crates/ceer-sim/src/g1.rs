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
