//! MCAP recordings of one environment of a batch, viewable in Foxglove.
//!
//! A [`Recorder`] writes one `.mcap` file (zstd-compressed chunks, JSON messages, each channel's
//! schema embedded as a jsonschema) with these channels, one message per channel per
//! [`Recorder::write_frame`] (except `/scene/geometry` in [`GeometryMode::Once`]):
//!
//! | topic             | schema                      | content                                             |
//! |-------------------|-----------------------------|-----------------------------------------------------|
//! | `/tf`             | `foxglove.FrameTransforms`  | `world` → every body's link frame                   |
//! | `/scene/geometry` | `foxglove.SceneUpdate`      | collision primitives on their body frames, ground   |
//! | `/scene/forces`   | `foxglove.SceneUpdate`      | external forces (and pure torques) as arrows        |
//! | `/scene/commands` | `foxglove.SceneUpdate`      | caller-given targets ([`CommandMarker`]) as spheres |
//! | `/joint_states`   | `foxglove.JointStates`      | per joint: position, velocity, torque (effort)      |
//! | `/joint_targets`  | `foxglove.JointStates`      | per joint: the PD target `q*` (as the position)     |
//!
//! Every schema is an official Foxglove schema, which Foxglove recognises by its *name*, so the
//! scene topics show in the 3D panel as they are and a Plot panel picks a joint by name, e.g.
//! `/joint_states.joints[:]{name=="left_elbow_joint"}.position` beside
//! `/joint_targets.joints[:]{name=="left_elbow_joint"}.position`.
//!
//! One file per idea: `messages` (the official schemas' messages as serde types, i.e. their
//! JSON encoding), `schema` (the embedded jsonschemas), `scene` (geometry, force arrows,
//! command markers), `joints` (joint states and targets), `writer` (the MCAP file: schemas,
//! channels, metadata), `recorder` ([`Recorder`]), `options` ([`RecordOptions`]) and `stand`
//! ([`record_perturbed_stand`]).
//!
//! # Why not the Foxglove SDK crate
//! The official SDK crate `foxglove` (0.30.3, MIT; `default-features = false, features =
//! ["zstd"]`, i.e. no WebSocket server, no TLS, no derive) was evaluated in a scratch crate
//! (measured on the project's 2-core machine while two training runs used both cores):
//! * dependency tree: 64 crates with itself (69 with build dependencies), 5 of them new to this workspace's lock
//!   (`foxglove`, `prost-types`, `delegate`, `smallbytes`, `urlencoding`); a fresh build of the
//!   scratch crate took 4 min 10 s wall (3 min 9 s of it the zstd C library, already built here);
//!   the crates the workspace would compile anew take about 45 s (foxglove 16 s, prost-types
//!   11 s, tracing and its macros 12.5 s);
//! * but added to `ceer-env` it changes the features of crates the workspace already builds:
//!   `bytes` (+`std`, used by `burn-std`), `syn` 3 (+`visit-mut`, used by `burn-derive`,
//!   `serde_derive`, `thiserror-impl`, …) and `indexmap` (+`std`, used by `naga` / `wgpu`), so
//!   one added line rebuilds burn, wgpu and nearly every crate of the workspace (about 30 min
//!   here), and every later feature-mismatched build pays it again;
//! * its schema types are protobuf-encoded only, and its channels log fire-and-forget: a failed
//!   write is reported through `tracing::warn!` and lost, where [`Recorder::write_frame`] returns
//!   the I/O error.
//!
//! So the recorder keeps its own small writer on the `mcap` crate (which the SDK wraps itself)
//! and writes the official schemas in Foxglove's JSON encoding; `foxglove.JointStates` replaced
//! the private `ceer.JointState` it used before that schema existed.
//!
//! # Poses
//! The recorder computes every body pose itself, in `f64`, with [`ceer_sim::dynamics::kinematics`]
//! from the recorded environment's base pose and joint positions in the [`State`] (the base
//! quaternion normalised first). The caller does not need to run [`ceer_sim::batch::kinematics`],
//! and [`Data::body_pos_world`] is not read (the physics step does not refresh it).
//!
//! # Conventions
//! * Timestamps: the caller's simulation time `t` (s) is both the MCAP log/publish time and every
//!   message's `timestamp` (`{sec, nsec}`), so the timeline starts at the Unix epoch.
//! * Quaternions are written `(x, y, z, w)` (Foxglove's order; the crate's convention, see
//!   [`crate::geometry`], is `(w, x, y, z)`: [`Quaternion::from_wxyz`] converts).
//! * Numbers are rounded to 1e-6 (µm, µrad, µN) to keep the files small.
//! * Geometry entities have `frame_id` = the body's link name, `frame_locked` = true, lifetime 0,
//!   and the primitive's pose in the body frame. Capsules (no Foxglove primitive) are a cylinder
//!   plus two end spheres; boxes are cubes; the ground is a flat cube whose top face is at
//!   `z = ground_height` in the `world` frame.
//! * Force arrows live in the `world` frame: tail at the application point, pointing along the
//!   force, total length `force_scale · |F|` (default 0.01 m/N). Pure torques, when set, are drawn
//!   at the body origin along the torque axis with `torque_scale` (default 0.05 m/(N·m)). Every
//!   `/scene/forces` and `/scene/commands` message starts with a delete-all of the earlier
//!   entities on its topic, so an arrow shows exactly while its force is on.
//! * The effort (torque) of a joint is the explicit estimate `kp (q* − q) − kd q̇ + τ_ff`, clipped to the
//!   joint's effort limit, at the recorded state (the step itself uses an implicit version).

use std::path::PathBuf;

use ceer_sim::ModelError;

mod joints;
mod messages;
mod options;
mod recorder;
mod scene;
mod schema;
mod stand;
mod writer;

pub use messages::{
    ArrowPrimitive, Color, CubePrimitive, CylinderPrimitive, FoxPose, FrameTransform,
    FrameTransforms, JointState, JointStates, KeyValuePair, Quaternion, SceneEntity,
    SceneEntityDeletion, SceneUpdate, SpherePrimitive, Time, Vector3,
};
pub use options::{GeometryMode, RecordOptions};
pub use recorder::Recorder;
pub use scene::CommandMarker;
pub use schema::{
    SCHEMA_FRAME_TRANSFORMS, SCHEMA_JOINT_STATES, SCHEMA_SCENE_UPDATE, frame_transforms_schema,
    joint_states_schema, scene_update_schema,
};
pub use stand::{PerturbedStand, record_perturbed_stand};

/// Topic of the body frame transforms.
pub const TOPIC_TF: &str = "/tf";
/// Topic of the collision geometry.
pub const TOPIC_GEOMETRY: &str = "/scene/geometry";
/// Topic of the external-force arrows.
pub const TOPIC_FORCES: &str = "/scene/forces";
/// Topic of the command markers.
pub const TOPIC_COMMANDS: &str = "/scene/commands";
/// Topic of the joint states.
pub const TOPIC_JOINT_STATES: &str = "/joint_states";
/// Topic of the joints' PD targets.
pub const TOPIC_JOINT_TARGETS: &str = "/joint_targets";
/// Name of the fixed frame every transform starts from.
pub const WORLD_FRAME: &str = "world";

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The output file could not be created.
    #[error("cannot create recording {path}: {cause}")]
    Create {
        /// The path asked for.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// An I/O error while writing or flushing.
    #[error("writing the recording: {0}")]
    Io(#[from] std::io::Error),
    /// An error of the mcap writer.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message could not be serialised.
    #[error("serialising a message: {0}")]
    Json(#[from] serde_json::Error),
    /// The built-in model could not be loaded.
    #[error("loading the model: {0}")]
    Model(#[from] ModelError),
    /// The environment index is outside the batch.
    #[error("environment {env} is outside the batch of {n_envs}")]
    EnvOutOfRange {
        /// The index asked for.
        env: usize,
        /// Number of environments in the batch.
        n_envs: usize,
    },
    /// The model, state or data do not match the model the recorder was created with.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// The time stamp is negative or not finite.
    #[error("time {0} s is negative or not finite")]
    BadTime(f64),
    /// An option is out of range.
    #[error("invalid record option: {0}")]
    InvalidOption(String),
    /// A frame or link name is not in the model.
    #[error("`{0}` is not a frame of the model")]
    UnknownFrame(String),
    /// The recorder was already finished.
    #[error("the recorder is already finished")]
    Finished,
}
