//! The messages of the official Foxglove schemas this recorder writes, as serde types whose JSON
//! encoding is Foxglove's JSON encoding of those schemas (field names, `{sec, nsec}` times,
//! `(x, y, z, w)` quaternions). Only the fields and primitives the recorder uses are typed; the
//! unused primitive lists of a [`SceneEntity`] stay empty arrays.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Foxglove's `time` / `duration` in JSON: seconds and nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: u32,
    /// Nanoseconds, 0..1e9.
    pub nsec: u32,
}

impl Time {
    /// Zero (a zero lifetime means "until replaced or deleted").
    pub const ZERO: Time = Time { sec: 0, nsec: 0 };

    /// From nanoseconds.
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000) as u32,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.Vector3`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Vector3 {
    /// From an array, rounded to 1e-6.
    pub fn from_array(v: [f64; 3]) -> Self {
        Self {
            x: round6(v[0]),
            y: round6(v[1]),
            z: round6(v[2]),
        }
    }
}

/// `foxglove.Quaternion`, `(x, y, z, w)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// The identity rotation.
    pub const IDENTITY: Quaternion = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    /// From a `(w, x, y, z)` array (the crate's convention), rounded to 1e-6.
    pub fn from_wxyz(q: [f64; 4]) -> Self {
        let [w, x, y, z] = q.map(round6);
        Self { x, y, z, w }
    }
}

/// `foxglove.Pose`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FoxPose {
    /// Position.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `foxglove.Color`, each channel in 0..1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha.
    pub a: f64,
}

impl Color {
    /// From `[r, g, b, a]`.
    pub fn from_array(c: [f64; 4]) -> Self {
        Self {
            r: c[0],
            g: c[1],
            b: c[2],
            a: c[3],
        }
    }
}

/// `foxglove.FrameTransform`: the child frame's pose in the parent frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTransform {
    /// Time stamp.
    pub timestamp: Time,
    /// Parent frame (here always `world`).
    pub parent_frame_id: String,
    /// Child frame (a body's link name).
    pub child_frame_id: String,
    /// Child origin in the parent frame (m).
    pub translation: Vector3,
    /// Child orientation in the parent frame.
    pub rotation: Quaternion,
}

/// `foxglove.FrameTransforms`: the `/tf` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameTransforms {
    /// One transform per body, in model body order.
    pub transforms: Vec<FrameTransform>,
}

/// `foxglove.ArrowPrimitive`: identity orientation points along +x from the tail at `position`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArrowPrimitive {
    /// Tail position and orientation.
    pub pose: FoxPose,
    /// Shaft length (m).
    pub shaft_length: f64,
    /// Shaft diameter (m).
    pub shaft_diameter: f64,
    /// Head length (m).
    pub head_length: f64,
    /// Head diameter (m).
    pub head_diameter: f64,
    /// Colour.
    pub color: Color,
}

/// `foxglove.CubePrimitive`: a box centred at the pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CubePrimitive {
    /// Centre and orientation.
    pub pose: FoxPose,
    /// Full side lengths (m).
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.SpherePrimitive`: an ellipsoid centred at the pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpherePrimitive {
    /// Centre and orientation.
    pub pose: FoxPose,
    /// Diameters along each axis (m).
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.CylinderPrimitive`: flat faces perpendicular to the local z axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CylinderPrimitive {
    /// Centre and orientation.
    pub pose: FoxPose,
    /// Bounding-box size (m): diameters in x, y and the height in z.
    pub size: Vector3,
    /// Bottom face diameter relative to the bounding box (1 = cylinder).
    pub bottom_scale: f64,
    /// Top face diameter relative to the bounding box (1 = cylinder).
    pub top_scale: f64,
    /// Colour.
    pub color: Color,
}

/// `foxglove.KeyValuePair`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyValuePair {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `foxglove.SceneEntity`: primitives sharing one frame of reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneEntity {
    /// Time stamp.
    pub timestamp: Time,
    /// Frame of reference.
    pub frame_id: String,
    /// Identifier; an entity replaces any earlier one with the same id on the topic.
    pub id: String,
    /// Time after which the entity disappears; zero = until replaced or deleted.
    pub lifetime: Time,
    /// Follow `frame_id` as it moves (true) or stay where first shown in the fixed frame (false).
    pub frame_locked: bool,
    /// Metadata.
    pub metadata: Vec<KeyValuePair>,
    /// Arrows.
    pub arrows: Vec<ArrowPrimitive>,
    /// Boxes.
    pub cubes: Vec<CubePrimitive>,
    /// Spheres.
    pub spheres: Vec<SpherePrimitive>,
    /// Cylinders.
    pub cylinders: Vec<CylinderPrimitive>,
    /// Line primitives (always empty here).
    pub lines: Vec<Value>,
    /// Triangle-list primitives (always empty here).
    pub triangles: Vec<Value>,
    /// Text primitives (always empty here).
    pub texts: Vec<Value>,
    /// Model primitives (always empty here).
    pub models: Vec<Value>,
}

impl SceneEntity {
    /// An empty, frame-locked entity with lifetime 0.
    pub fn new(timestamp: Time, frame_id: &str, id: &str) -> Self {
        Self {
            timestamp,
            frame_id: frame_id.to_string(),
            id: id.to_string(),
            lifetime: Time::ZERO,
            frame_locked: true,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// `foxglove.SceneEntityDeletion`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneEntityDeletion {
    /// Only entities with earlier time stamps are deleted.
    pub timestamp: Time,
    /// 0 = the entity with `id`, 1 = all entities of the topic.
    #[serde(rename = "type")]
    pub kind: u8,
    /// Entity id for `kind` 0.
    pub id: String,
}

impl SceneEntityDeletion {
    /// `foxglove.SceneEntityDeletionType.ALL`.
    pub const ALL: u8 = 1;
}

/// `foxglove.SceneUpdate`: deletions (applied first), then entities to add or replace.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneUpdate {
    /// Deletions.
    pub deletions: Vec<SceneEntityDeletion>,
    /// Entities.
    pub entities: Vec<SceneEntity>,
}

/// `foxglove.JointState`: one joint of a [`JointStates`] message. Every value is optional in the
/// schema; a field left `None` is not written.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Joint name.
    pub name: String,
    /// Position (rad or m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<f64>,
    /// Velocity (rad/s or m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<f64>,
    /// Effort: torque (N·m) or force (N).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effort: Option<f64>,
}

/// `foxglove.JointStates`: the `/joint_states` and `/joint_targets` messages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStates {
    /// Time stamp.
    pub timestamp: Time,
    /// One entry per joint, in model joint order.
    pub joints: Vec<JointState>,
}

/// `v` rounded to 1e-6 (µm, µrad, µN), with −0 written as 0.
pub(super) fn round6(v: f64) -> f64 {
    let r = (v * 1e6).round() / 1e6;
    if r == 0.0 { 0.0 } else { r }
}
