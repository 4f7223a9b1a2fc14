//! The jsonschemas embedded in a recording, one per official Foxglove schema written: the
//! official `foxglove.*` definitions field for field (names, types, required fields) for every
//! message and primitive the recorder writes, with the unused primitive lists of a
//! `foxglove.SceneEntity` (`lines`, `triangles`, `texts`, `models`) as arrays of objects.
//! Foxglove recognises the well-known schemas by their *name*.

use serde_json::{Value, json};

/// Schema name of [`super::FrameTransforms`].
pub const SCHEMA_FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of [`super::SceneUpdate`].
pub const SCHEMA_SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of [`super::JointStates`].
pub const SCHEMA_JOINT_STATES: &str = "foxglove.JointStates";

fn number() -> Value {
    json!({"type": "number"})
}

fn time_schema(title: &str) -> Value {
    let sec = if title == "time" {
        json!({"type": "integer", "minimum": 0})
    } else {
        json!({"type": "integer"})
    };
    json!({
        "type": "object",
        "title": title,
        "properties": {
            "sec": sec,
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
        }
    })
}

fn object(title: &str, properties: Value, required: &[&str]) -> Value {
    json!({"title": title, "type": "object", "properties": properties, "required": required})
}

fn vector3_schema() -> Value {
    object(
        "foxglove.Vector3",
        json!({"x": number(), "y": number(), "z": number()}),
        &["x", "y", "z"],
    )
}

fn quaternion_schema() -> Value {
    object(
        "foxglove.Quaternion",
        json!({"x": number(), "y": number(), "z": number(), "w": number()}),
        &["x", "y", "z", "w"],
    )
}

fn pose_schema() -> Value {
    object(
        "foxglove.Pose",
        json!({"position": vector3_schema(), "orientation": quaternion_schema()}),
        &["position", "orientation"],
    )
}

fn color_schema() -> Value {
    object(
        "foxglove.Color",
        json!({"r": number(), "g": number(), "b": number(), "a": number()}),
        &["r", "g", "b", "a"],
    )
}

fn array_of(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

/// The embedded jsonschema of `foxglove.FrameTransforms`.
pub fn frame_transforms_schema() -> Value {
    let transform = object(
        "foxglove.FrameTransform",
        json!({
            "timestamp": time_schema("time"),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vector3_schema(),
            "rotation": quaternion_schema()
        }),
        &[
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
    );
    let mut s = object(
        SCHEMA_FRAME_TRANSFORMS,
        json!({"transforms": array_of(transform)}),
        &["transforms"],
    );
    s["description"] = json!("An array of FrameTransform messages");
    s
}

/// The embedded jsonschema of `foxglove.SceneUpdate`.
pub fn scene_update_schema() -> Value {
    let shaped = |title: &str, extra: &[(&str, Value)], required: &[&str]| {
        let mut props = json!({"pose": pose_schema(), "color": color_schema()});
        for (k, v) in extra {
            props[*k] = v.clone();
        }
        object(title, props, required)
    };
    let arrow = shaped(
        "foxglove.ArrowPrimitive",
        &[
            ("shaft_length", number()),
            ("shaft_diameter", number()),
            ("head_length", number()),
            ("head_diameter", number()),
        ],
        &[
            "pose",
            "shaft_length",
            "shaft_diameter",
            "head_length",
            "head_diameter",
            "color",
        ],
    );
    let cube = shaped(
        "foxglove.CubePrimitive",
        &[("size", vector3_schema())],
        &["pose", "size", "color"],
    );
    let sphere = shaped(
        "foxglove.SpherePrimitive",
        &[("size", vector3_schema())],
        &["pose", "size", "color"],
    );
    let cylinder = shaped(
        "foxglove.CylinderPrimitive",
        &[
            ("size", vector3_schema()),
            ("bottom_scale", number()),
            ("top_scale", number()),
        ],
        &["pose", "size", "bottom_scale", "top_scale", "color"],
    );
    let kv = object(
        "foxglove.KeyValuePair",
        json!({"key": {"type": "string"}, "value": {"type": "string"}}),
        &["key", "value"],
    );
    let any_object = json!({"type": "object"});
    let entity = object(
        "foxglove.SceneEntity",
        json!({
            "timestamp": time_schema("time"),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": time_schema("duration"),
            "frame_locked": {"type": "boolean"},
            "metadata": array_of(kv),
            "arrows": array_of(arrow),
            "cubes": array_of(cube),
            "spheres": array_of(sphere),
            "cylinders": array_of(cylinder),
            "lines": array_of(any_object.clone()),
            "triangles": array_of(any_object.clone()),
            "texts": array_of(any_object.clone()),
            "models": array_of(any_object)
        }),
        &[
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ],
    );
    let deletion = object(
        "foxglove.SceneEntityDeletion",
        json!({
            "timestamp": time_schema("time"),
            "type": {
                "title": "foxglove.SceneEntityDeletionType",
                "oneOf": [
                    {"title": "MATCHING_ID", "const": 0},
                    {"title": "ALL", "const": 1}
                ]
            },
            "id": {"type": "string"}
        }),
        &["timestamp", "type", "id"],
    );
    let mut s = object(
        SCHEMA_SCENE_UPDATE,
        json!({"deletions": array_of(deletion), "entities": array_of(entity)}),
        &["deletions", "entities"],
    );
    s["description"] = json!("An update to the entities displayed in a 3D scene");
    s
}

/// The embedded jsonschema of `foxglove.JointStates` ([`super::JointStates`]): every value of a
/// joint is optional, its name required.
pub fn joint_states_schema() -> Value {
    let described = |description: &str| json!({"type": "number", "description": description});
    let joint = object(
        "foxglove.JointState",
        json!({
            "name": {"type": "string", "description": "Joint name"},
            "position": described("Joint position: rad (revolute) or m (prismatic)"),
            "velocity": described("Joint velocity: rad/s (revolute) or m/s (prismatic)"),
            "acceleration": described("Joint acceleration: rad/s² (revolute) or m/s² (prismatic)"),
            "effort": described("Joint effort: N·m (revolute) or N (prismatic)")
        }),
        &["name"],
    );
    let mut s = object(
        SCHEMA_JOINT_STATES,
        json!({"timestamp": time_schema("time"), "joints": array_of(joint)}),
        &["timestamp", "joints"],
    );
    s["description"] = json!("The state of a set of joints at a given time.");
    s
}
