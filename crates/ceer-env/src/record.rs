//! MCAP recordings of one environment of a batch, viewable in Foxglove.
//!
//! A [`Recorder`] writes one `.mcap` file (zstd-compressed chunks, JSON messages, each channel's
//! schema embedded as a jsonschema) with these channels, one message per channel per
//! [`Recorder::write_frame`] (except `/scene/geometry` in [`GeometryMode::Once`]):
//!
//! | topic             | schema                      | content                                           |
//! |-------------------|-----------------------------|---------------------------------------------------|
//! | `/tf`             | `foxglove.FrameTransforms`  | `world` → every body's link frame                 |
//! | `/scene/geometry` | `foxglove.SceneUpdate`      | collision primitives on their body frames, ground |
//! | `/scene/forces`   | `foxglove.SceneUpdate`      | external forces (and pure torques) as arrows      |
//! | `/scene/commands` | `foxglove.SceneUpdate`      | caller-given targets ([`CommandMarker`]) as spheres |
//! | `/joint_states`   | `ceer.JointState`           | per joint: position, velocity, torque, target     |
//!
//! Foxglove recognises its well-known schemas by the schema *name*, so the first four topics show
//! in the 3D panel as they are. The jsonschemas embedded here are written for this module: they
//! follow the official `foxglove.*` schemas field for field (names, types, required fields) for
//! every primitive written, and leave the unused primitive lists (`lines`, `triangles`, `texts`,
//! `models`) as arrays of objects, always empty here. Foxglove has no joint-state schema, so
//! `/joint_states` uses the custom `ceer.JointState` ([`JointStateMsg`]): an array of objects with
//! one entry per joint, so that a Plot panel can pick a joint by name, e.g.
//! `/joint_states.joints[:]{name=="left_elbow_joint"}.position`.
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
//! * Quaternions are written `(x, y, z, w)` (Foxglove's order; the simulator stores `(w, x, y, z)`).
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
//! * The `torque` of a joint is the explicit estimate `kp (q* − q) − kd q̇ + τ_ff`, clipped to the
//!   joint's effort limit, at the recorded state (the step itself uses an implicit version).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use ceer_sim::batch::{self, Data, State};
use ceer_sim::dynamics::{self, BaseState, Workspace};
use ceer_sim::model::{Model, Shape};
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, ModelError, g1, scenario};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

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
/// Schema name of [`FrameTransforms`].
pub const SCHEMA_FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of [`SceneUpdate`].
pub const SCHEMA_SCENE_UPDATE: &str = "foxglove.SceneUpdate";
/// Schema name of [`JointStateMsg`].
pub const SCHEMA_JOINT_STATE: &str = "ceer.JointState";
/// Name of the fixed frame every transform starts from.
pub const WORLD_FRAME: &str = "world";

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The output file could not be created.
    #[error("cannot create recording {path}: {source}")]
    Create {
        /// The path asked for.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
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

/// When the collision geometry is written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum GeometryMode {
    /// With every frame (robust to seeking and to panels opened late; compresses to little).
    #[default]
    EveryFrame,
    /// Once, with the first frame (entities with lifetime 0 stay until replaced).
    Once,
}

/// Options of a [`Recorder`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordOptions {
    /// Write a frame on every `every`-th call of [`Recorder::record_step`] (1 = every call; with
    /// one call per physics step and 4 substeps per policy step, 4 = the policy rate).
    pub every: usize,
    /// When the collision geometry is written.
    pub geometry: GeometryMode,
    /// Arrow length per newton of force (m/N).
    pub force_scale: f64,
    /// Arrow length per newton-metre of pure torque (m/(N·m)).
    pub torque_scale: f64,
    /// Forces and torques below this magnitude are not drawn (N or N·m).
    pub min_magnitude: f64,
    /// Height of the ground plane's top face (m); `None` draws no ground.
    pub ground_height: Option<f64>,
    /// Half the side length of the square ground plane (m).
    pub ground_half_size: f64,
    /// Compress chunks with zstd (Foxglove reads zstd, lz4 and uncompressed files).
    pub compress: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            every: 1,
            geometry: GeometryMode::EveryFrame,
            force_scale: 0.01,
            torque_scale: 0.05,
            min_magnitude: 1e-6,
            ground_height: Some(0.0),
            ground_half_size: 5.0,
            compress: true,
        }
    }
}

/// A commanded target drawn as a sphere on `/scene/commands` (e.g. a hand target), in the world
/// frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandMarker {
    /// Label, written as the entity metadata key `name` (e.g. `left_hand_target`).
    pub name: String,
    /// Target position in the world frame (m).
    pub position: [f64; 3],
    /// Sphere diameter (m).
    pub diameter: f64,
    /// Colour (r, g, b, a), each in 0..1.
    pub color: [f64; 4],
}

impl CommandMarker {
    /// A 4 cm green marker at `position` (world frame).
    pub fn new(name: impl Into<String>, position: [f64; 3]) -> Self {
        Self {
            name: name.into(),
            position,
            diameter: 0.04,
            color: [0.1, 0.9, 0.2, 0.8],
        }
    }
}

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

    /// From `[x, y, z, w]`, rounded to 1e-6.
    pub fn from_xyzw(q: [f64; 4]) -> Self {
        Self {
            x: round6(q[0]),
            y: round6(q[1]),
            z: round6(q[2]),
            w: round6(q[3]),
        }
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

/// One joint's sample in a [`JointStateMsg`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointSample {
    /// Joint name.
    pub name: String,
    /// Position (rad or m).
    pub position: f64,
    /// Velocity (rad/s or m/s).
    pub velocity: f64,
    /// Estimated actuator torque `kp (q* − q) − kd q̇ + τ_ff`, clipped to the effort limit (N·m).
    pub torque: f64,
    /// PD position target `q*` (rad or m).
    pub target: f64,
}

/// `ceer.JointState`: the `/joint_states` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointStateMsg {
    /// Time stamp.
    pub timestamp: Time,
    /// One sample per joint, in model joint order.
    pub joints: Vec<JointSample>,
}

/// Writes an `.mcap` recording of one environment of a batched simulation (see the module docs).
///
/// The file's summary is written by [`Recorder::finish`]; dropping an unfinished recorder finishes
/// it best-effort (errors are lost).
pub struct Recorder {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    options: RecordOptions,
    channel_tf: u16,
    channel_geometry: u16,
    channel_forces: u16,
    channel_commands: u16,
    channel_joints: u16,
    n_bodies: usize,
    n_joints: usize,
    frames: u64,
    calls: u64,
    geometry: Vec<SceneEntity>,
    ws: Workspace<f64>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.path)
            .field("options", &self.options)
            .field("frames", &self.frames)
            .field("finished", &self.writer.is_none())
            .finish()
    }
}

impl Recorder {
    /// Creates `path` (truncating it) with the default [`RecordOptions`].
    pub fn create(path: &Path, model: &Model) -> Result<Recorder, RecordError> {
        Self::create_with(path, model, RecordOptions::default())
    }

    /// Creates `path` (truncating it) with `options`; writes the schemas, channels and a
    /// `ceer.recording` metadata record (robot name, bodies, joints).
    pub fn create_with(
        path: &Path,
        model: &Model,
        options: RecordOptions,
    ) -> Result<Recorder, RecordError> {
        validate_options(&options)?;
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let compression = options.compress.then_some(mcap::Compression::Zstd);
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .create(BufWriter::new(file))?;
        let schema_tf = w.add_schema(
            SCHEMA_FRAME_TRANSFORMS,
            "jsonschema",
            &serde_json::to_vec(&frame_transforms_schema())?,
        )?;
        let schema_scene = w.add_schema(
            SCHEMA_SCENE_UPDATE,
            "jsonschema",
            &serde_json::to_vec(&scene_update_schema())?,
        )?;
        let schema_joints = w.add_schema(
            SCHEMA_JOINT_STATE,
            "jsonschema",
            &serde_json::to_vec(&joint_state_schema())?,
        )?;
        let no_meta = BTreeMap::new();
        let channel_tf = w.add_channel(schema_tf, TOPIC_TF, "json", &no_meta)?;
        let channel_geometry = w.add_channel(schema_scene, TOPIC_GEOMETRY, "json", &no_meta)?;
        let channel_forces = w.add_channel(schema_scene, TOPIC_FORCES, "json", &no_meta)?;
        let channel_commands = w.add_channel(schema_scene, TOPIC_COMMANDS, "json", &no_meta)?;
        let channel_joints = w.add_channel(schema_joints, TOPIC_JOINT_STATES, "json", &no_meta)?;
        let metadata = BTreeMap::from([
            ("robot".to_string(), model.name.clone()),
            ("n_bodies".to_string(), model.n_bodies().to_string()),
            ("n_joints".to_string(), model.n_joints().to_string()),
            ("source".to_string(), "ceer-env record.rs".to_string()),
        ]);
        w.write_metadata(&mcap::records::Metadata {
            name: "ceer.recording".to_string(),
            metadata,
        })?;
        Ok(Recorder {
            writer: Some(w),
            path: path.to_path_buf(),
            geometry: geometry_entities(model, &options),
            options,
            channel_tf,
            channel_geometry,
            channel_forces,
            channel_commands,
            channel_joints,
            n_bodies: model.n_bodies(),
            n_joints: model.n_joints(),
            frames: 0,
            calls: 0,
            ws: Workspace::new(model),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The options.
    pub fn options(&self) -> &RecordOptions {
        &self.options
    }

    /// Number of frames written so far.
    pub fn frames_written(&self) -> u64 {
        self.frames
    }

    /// Writes a frame on every [`RecordOptions::every`]-th call (the first call included) and
    /// returns whether it did; otherwise as [`Recorder::write_frame`].
    pub fn record_step(
        &mut self,
        t_seconds: f64,
        model: &Model,
        state: &State,
        data: &Data,
        env: usize,
        commands: &[CommandMarker],
    ) -> Result<bool, RecordError> {
        let due = self.calls.is_multiple_of(self.options.every as u64);
        self.calls += 1;
        if due {
            self.write_frame(t_seconds, model, state, data, env, commands)?;
        }
        Ok(due)
    }

    /// Writes one frame of environment `env` at simulation time `t_seconds`: one message on each
    /// topic (see the module docs). Body poses are computed here from `state`; forces are read
    /// with [`Data::external_wrench`]; joint targets, gains and feed-forward torques from `data`.
    pub fn write_frame(
        &mut self,
        t_seconds: f64,
        model: &Model,
        state: &State,
        data: &Data,
        env: usize,
        commands: &[CommandMarker],
    ) -> Result<(), RecordError> {
        if self.writer.is_none() {
            return Err(RecordError::Finished);
        }
        if !t_seconds.is_finite() || t_seconds < 0.0 {
            return Err(RecordError::BadTime(t_seconds));
        }
        self.check_shapes(model, state, data, env)?;
        let t_ns = (t_seconds * 1e9).round() as u64;
        let stamp = Time::from_nanos(t_ns);
        self.kinematics(model, state, env);

        let tf = self.frame_transforms(model, stamp);
        let geometry = (self.options.geometry == GeometryMode::EveryFrame || self.frames == 0)
            .then(|| {
                let mut entities = self.geometry.clone();
                for e in &mut entities {
                    e.timestamp = stamp;
                }
                SceneUpdate {
                    deletions: Vec::new(),
                    entities,
                }
            });
        let forces = self.force_arrows(model, data, env, stamp);
        let commands = command_markers(commands, stamp);
        let joints = joint_states(model, state, data, env, stamp);

        let seq = self.frames as u32;
        let (c_tf, c_geo, c_f, c_cmd, c_j) = (
            self.channel_tf,
            self.channel_geometry,
            self.channel_forces,
            self.channel_commands,
            self.channel_joints,
        );
        let w = self.writer.as_mut().ok_or(RecordError::Finished)?;
        write_json(w, c_tf, seq, t_ns, &tf)?;
        if let Some(g) = &geometry {
            write_json(w, c_geo, seq, t_ns, g)?;
        }
        write_json(w, c_f, seq, t_ns, &forces)?;
        write_json(w, c_cmd, seq, t_ns, &commands)?;
        write_json(w, c_j, seq, t_ns, &joints)?;
        self.frames += 1;
        Ok(())
    }

    /// Writes the summary section and footer and flushes the file; returns the number of frames
    /// written. A second call returns [`RecordError::Finished`].
    pub fn finish(&mut self) -> Result<u64, RecordError> {
        let mut w = self.writer.take().ok_or(RecordError::Finished)?;
        w.finish()?;
        let buf = w.into_inner();
        buf.into_inner()
            .map_err(|e| RecordError::Io(e.into_error()))?
            .sync_all()?;
        Ok(self.frames)
    }

    fn check_shapes(
        &self,
        model: &Model,
        state: &State,
        data: &Data,
        env: usize,
    ) -> Result<(), RecordError> {
        if env >= state.n_envs {
            return Err(RecordError::EnvOutOfRange {
                env,
                n_envs: state.n_envs,
            });
        }
        if model.n_bodies() != self.n_bodies || model.n_joints() != self.n_joints {
            return Err(RecordError::Shape(format!(
                "model has {} bodies and {} joints, the recorder was created for {} and {}",
                model.n_bodies(),
                model.n_joints(),
                self.n_bodies,
                self.n_joints
            )));
        }
        if state.n_joints != self.n_joints || data.stride != state.stride {
            return Err(RecordError::Shape(format!(
                "state has {} joints and stride {}, data stride {}",
                state.n_joints, state.stride, data.stride
            )));
        }
        Ok(())
    }

    /// Forward kinematics of environment `env` in `f64` into `self.ws`.
    fn kinematics(&mut self, model: &Model, state: &State, env: usize) {
        let v = |buf: &[f32], c: usize| f64::from(buf[state.at(c, env)]);
        let mut quat: [f64; 4] = std::array::from_fn(|c| v(&state.base_quat, c));
        let norm = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 0.0 && norm.is_finite() {
            quat.iter_mut().for_each(|x| *x /= norm);
        }
        let base = BaseState {
            pos: V3::new(
                v(&state.base_pos, 0),
                v(&state.base_pos, 1),
                v(&state.base_pos, 2),
            ),
            quat,
            twist: Sv::zero(),
        };
        let q: Vec<f64> = (0..model.n_joints()).map(|j| v(&state.q, j)).collect();
        dynamics::kinematics(model, &mut self.ws, &base, &q);
    }

    fn body_pose(&self, b: usize) -> ([[f64; 3]; 3], [f64; 3]) {
        let x = &self.ws.x_world[b];
        let rot = x.rot.r.map(|row| [row.x, row.y, row.z]);
        (rot, [x.pos.x, x.pos.y, x.pos.z])
    }

    fn frame_transforms(&self, model: &Model, stamp: Time) -> FrameTransforms {
        let transforms = model
            .bodies
            .iter()
            .enumerate()
            .map(|(b, body)| {
                let (rot, pos) = self.body_pose(b);
                FrameTransform {
                    timestamp: stamp,
                    parent_frame_id: WORLD_FRAME.to_string(),
                    child_frame_id: body.name.clone(),
                    translation: Vector3::from_array(pos),
                    rotation: Quaternion::from_xyzw(quat_from_rot(&rot)),
                }
            })
            .collect();
        FrameTransforms { transforms }
    }

    fn force_arrows(&self, model: &Model, data: &Data, env: usize, stamp: Time) -> SceneUpdate {
        let o = &self.options;
        let mut entities = Vec::new();
        for (b, body) in model.bodies.iter().enumerate() {
            if !data.ext_used.get(b).copied().unwrap_or(false) {
                continue;
            }
            let [f, p, tq] = data.external_wrench(env, b).map(|v| v.map(f64::from));
            let (rot, pos) = self.body_pose(b);
            let mut e = SceneEntity::new(stamp, WORLD_FRAME, &format!("force/{}", body.name));
            e.frame_locked = false;
            let fm = norm3(f);
            if fm > o.min_magnitude {
                let point: [f64; 3] =
                    std::array::from_fn(|i| pos[i] + (0..3).map(|k| rot[i][k] * p[k]).sum::<f64>());
                e.arrows
                    .push(arrow(point, f, fm * o.force_scale, [0.9, 0.1, 0.1, 1.0]));
                e.metadata.push(kv("force_n", fm));
            }
            let tm = norm3(tq);
            if tm > o.min_magnitude {
                e.arrows
                    .push(arrow(pos, tq, tm * o.torque_scale, [0.7, 0.1, 0.8, 1.0]));
                e.metadata.push(kv("torque_nm", tm));
            }
            if !e.arrows.is_empty() {
                entities.push(e);
            }
        }
        SceneUpdate {
            deletions: vec![delete_all(stamp)],
            entities,
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            let _ = self.finish();
        }
    }
}

/// The perturbed-standing rollout of [`record_perturbed_stand`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerturbedStand {
    /// Length of the rollout (s).
    pub seconds: f64,
    /// Push magnitude (N).
    pub push_n: f64,
    /// Push direction in the world frame (normalised here).
    pub push_dir_world: [f64; 3],
    /// Start of the push (s, inclusive).
    pub push_start_s: f64,
    /// End of the push (s, exclusive).
    pub push_end_s: f64,
    /// The frame (any URDF link) whose body is pushed, at that frame's origin.
    pub push_frame: String,
    /// Record one frame every this many physics steps (4 = 50 Hz at dt 0.005 s).
    pub record_every: usize,
}

impl Default for PerturbedStand {
    /// 3 s, 20 N on `left_hand_ee` along world +y (outwards, to the robot's left) from 1 s to
    /// 2 s, 50 Hz. (The PD-only stand survives this push; the same push along +x, forwards, makes
    /// it tip over and fall about 1.5 s after the push ends.)
    fn default() -> Self {
        Self {
            seconds: 3.0,
            push_n: 20.0,
            push_dir_world: [0.0, 1.0, 0.0],
            push_start_s: 1.0,
            push_end_s: 2.0,
            push_frame: g1::HAND_FRAMES[0].to_string(),
            record_every: 4,
        }
    }
}

/// Runs the built-in floating-base G1 standing under the stand PD gains (one environment,
/// [`scenario::setup_stand`], the default [`StepConfig`], dt 0.005 s) with the push of `cfg`, and
/// records it to `path`. The commands topic shows both hands' initial positions as targets, so
/// the hand's displacement under the push is visible. Returns the number of frames written.
pub fn record_perturbed_stand(path: &Path, cfg: &PerturbedStand) -> Result<u64, RecordError> {
    let dir_norm = norm3(cfg.push_dir_world);
    if !(cfg.seconds.is_finite()
        && cfg.seconds > 0.0
        && cfg.push_n.is_finite()
        && dir_norm.is_finite()
        && dir_norm > 0.0
        && cfg.push_start_s.is_finite()
        && cfg.push_end_s.is_finite())
    {
        return Err(RecordError::InvalidOption(format!("{cfg:?}")));
    }
    let model = g1::load(BaseKind::Floating)?;
    let step_cfg = StepConfig::default();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    scenario::setup_stand(&model, &mut state, &mut data);

    let frame = |name: &str| {
        model
            .frame_index(name)
            .map(|i| model.frames[i].clone())
            .ok_or_else(|| RecordError::UnknownFrame(name.to_string()))
    };
    let pushed = frame(&cfg.push_frame)?;
    let hands = [frame(g1::HAND_FRAMES[0])?, frame(g1::HAND_FRAMES[1])?];
    batch::kinematics(&model, &state, &mut data);
    let s = state.stride;
    let targets: Vec<CommandMarker> = hands
        .iter()
        .map(|f| {
            let p = data_point(&data, s, f.body, f.pose.pos);
            CommandMarker::new(format!("{}_target", f.name), p)
        })
        .collect();

    let options = RecordOptions {
        every: cfg.record_every,
        ..RecordOptions::default()
    };
    let mut rec = Recorder::create_with(path, &model, options)?;
    let dt = step_cfg.dt;
    let steps = (cfg.seconds / dt).round() as u64;
    let push = (cfg.push_start_s / dt).round() as u64..(cfg.push_end_s / dt).round() as u64;
    let force = cfg
        .push_dir_world
        .map(|c| (cfg.push_n * c / dir_norm) as f32);
    let point = pushed.pose.pos.map(|x| x as f32);
    for k in 0..=steps {
        let f = if push.contains(&k) { force } else { [0.0; 3] };
        data.set_external_force(0, pushed.body, f, point);
        rec.record_step(k as f64 * dt, &model, &state, &data, 0, &targets)?;
        if k < steps {
            batch::step(&model, &step_cfg, &mut state, &mut data);
        }
    }
    rec.finish()
}

/// World position of `point_body` on body `b` of environment 0 from [`Data`]'s kinematics output.
fn data_point(data: &Data, s: usize, b: usize, point_body: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| {
        let p = f64::from(data.body_pos_world[(b * 3 + i) * s]);
        p + (0..3)
            .map(|k| f64::from(data.body_rot_world[(b * 9 + i * 3 + k) * s]) * point_body[k])
            .sum::<f64>()
    })
}

fn validate_options(o: &RecordOptions) -> Result<(), RecordError> {
    let bad = |m: String| Err(RecordError::InvalidOption(m));
    if o.every == 0 {
        return bad("every must be at least 1".into());
    }
    for (name, v) in [
        ("force_scale", o.force_scale),
        ("torque_scale", o.torque_scale),
        ("min_magnitude", o.min_magnitude),
        ("ground_half_size", o.ground_half_size),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(format!("{name} = {v} must be finite and non-negative"));
        }
    }
    if let Some(h) = o.ground_height
        && !h.is_finite()
    {
        return bad(format!("ground_height = {h} must be finite"));
    }
    Ok(())
}

fn write_json<T: Serialize>(
    w: &mut mcap::Writer<BufWriter<File>>,
    channel_id: u16,
    sequence: u32,
    t_ns: u64,
    msg: &T,
) -> Result<(), RecordError> {
    let header = mcap::records::MessageHeader {
        channel_id,
        sequence,
        log_time: t_ns,
        publish_time: t_ns,
    };
    w.write_to_known_channel(&header, &serde_json::to_vec(msg)?)?;
    Ok(())
}

/// The collision geometry as one entity per body (frame = the body's link), plus the ground.
fn geometry_entities(model: &Model, o: &RecordOptions) -> Vec<SceneEntity> {
    let color = Color::from_array([0.75, 0.75, 0.8, 0.9]);
    let mut per_body: Vec<SceneEntity> = model
        .bodies
        .iter()
        .map(|b| SceneEntity::new(Time::ZERO, &b.name, &format!("geom/{}", b.name)))
        .collect();
    for g in &model.geoms {
        let e = &mut per_body[g.body];
        let pose = FoxPose {
            position: Vector3::from_array(g.pose.pos),
            orientation: Quaternion::from_xyzw(quat_from_rot(&g.pose.rot)),
        };
        match g.shape {
            Shape::Sphere { radius } => e.spheres.push(SpherePrimitive {
                pose,
                size: Vector3::from_array([2.0 * radius; 3]),
                color,
            }),
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let d = 2.0 * radius;
                e.cylinders.push(CylinderPrimitive {
                    pose,
                    size: Vector3::from_array([d, d, 2.0 * half_length]),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color,
                });
                for sign in [-1.0, 1.0] {
                    e.spheres.push(SpherePrimitive {
                        pose: FoxPose {
                            position: Vector3::from_array(g.pose.apply([
                                0.0,
                                0.0,
                                sign * half_length,
                            ])),
                            orientation: pose.orientation,
                        },
                        size: Vector3::from_array([d; 3]),
                        color,
                    });
                }
            }
            Shape::Box { half_extents } => e.cubes.push(CubePrimitive {
                pose,
                size: Vector3::from_array(half_extents.map(|h| 2.0 * h)),
                color,
            }),
        }
    }
    let mut entities: Vec<SceneEntity> = per_body
        .into_iter()
        .filter(|e| !(e.spheres.is_empty() && e.cylinders.is_empty() && e.cubes.is_empty()))
        .collect();
    if let Some(h) = o.ground_height {
        let thickness = 0.02;
        let mut ground = SceneEntity::new(Time::ZERO, WORLD_FRAME, "ground");
        ground.cubes.push(CubePrimitive {
            pose: FoxPose {
                position: Vector3::from_array([0.0, 0.0, h - 0.5 * thickness]),
                orientation: Quaternion::IDENTITY,
            },
            size: Vector3::from_array([
                2.0 * o.ground_half_size,
                2.0 * o.ground_half_size,
                thickness,
            ]),
            color: Color::from_array([0.35, 0.37, 0.4, 1.0]),
        });
        entities.push(ground);
    }
    entities
}

fn command_markers(commands: &[CommandMarker], stamp: Time) -> SceneUpdate {
    let mut entities = Vec::new();
    if !commands.is_empty() {
        let mut e = SceneEntity::new(stamp, WORLD_FRAME, "commands");
        e.frame_locked = false;
        for (i, c) in commands.iter().enumerate() {
            e.spheres.push(SpherePrimitive {
                pose: FoxPose {
                    position: Vector3::from_array(c.position),
                    orientation: Quaternion::IDENTITY,
                },
                size: Vector3::from_array([c.diameter; 3]),
                color: Color::from_array(c.color),
            });
            e.metadata.push(KeyValuePair {
                key: format!("name{i}"),
                value: c.name.clone(),
            });
        }
        entities.push(e);
    }
    SceneUpdate {
        deletions: vec![delete_all(stamp)],
        entities,
    }
}

fn joint_states(
    model: &Model,
    state: &State,
    data: &Data,
    env: usize,
    stamp: Time,
) -> JointStateMsg {
    let joints = model
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let i = state.at(j, env);
            let (q, qd) = (f64::from(state.q[i]), f64::from(state.qd[i]));
            let target = f64::from(data.q_target[i]);
            let pd = f64::from(data.kp[i]) * (target - q) - f64::from(data.kd[i]) * qd
                + f64::from(data.tau[i]);
            let limit = joint.effort;
            let torque = if limit.is_finite() {
                pd.clamp(-limit, limit)
            } else {
                pd
            };
            JointSample {
                name: joint.name.clone(),
                position: round6(q),
                velocity: round6(qd),
                torque: round6(torque),
                target: round6(target),
            }
        })
        .collect();
    JointStateMsg {
        timestamp: stamp,
        joints,
    }
}

fn delete_all(stamp: Time) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: stamp,
        kind: SceneEntityDeletion::ALL,
        id: String::new(),
    }
}

fn kv(key: &str, v: f64) -> KeyValuePair {
    KeyValuePair {
        key: key.to_string(),
        value: format!("{v:.3}"),
    }
}

/// An arrow from `tail` along `dir` of total length `length` (head 20 % of it, 1–5 cm).
fn arrow(tail: [f64; 3], dir: [f64; 3], length: f64, color: [f64; 4]) -> ArrowPrimitive {
    let head = (0.2 * length).clamp(0.01, 0.05).min(length);
    ArrowPrimitive {
        pose: FoxPose {
            position: Vector3::from_array(tail),
            orientation: Quaternion::from_xyzw(quat_x_to(dir)),
        },
        shaft_length: round6(length - head),
        shaft_diameter: 0.01,
        head_length: round6(head),
        head_diameter: 0.025,
        color: Color::from_array(color),
    }
}

fn norm3(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn round6(v: f64) -> f64 {
    let r = (v * 1e6).round() / 1e6;
    if r == 0.0 { 0.0 } else { r }
}

/// The shortest rotation taking +x onto `dir`, `(x, y, z, w)`.
fn quat_x_to(dir: [f64; 3]) -> [f64; 4] {
    let n = norm3(dir);
    if n == 0.0 || !n.is_finite() {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let d = dir.map(|c| c / n);
    if d[0] < -1.0 + 1e-12 {
        return [0.0, 0.0, 1.0, 0.0];
    }
    // q = (x̂ × d, 1 + x̂·d), normalised.
    let q = [0.0, -d[2], d[1], 1.0 + d[0]];
    let qn = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / qn)
}

/// Unit quaternion `(x, y, z, w)` of a row-major rotation matrix (Shepperd's method).
pub fn quat_from_rot(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
            0.25 * s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[2][1] - r[1][2]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
            (r[0][2] - r[2][0]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
            (r[1][0] - r[0][1]) / s,
        ]
    };
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / n)
}

// ---- jsonschemas (subsets of the official foxglove-sdk schemas, same names and required fields) ----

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

/// The embedded jsonschema of `ceer.JointState` ([`JointStateMsg`]).
pub fn joint_state_schema() -> Value {
    let sample = object(
        "ceer.JointSample",
        json!({
            "name": {"type": "string"},
            "position": {"type": "number", "description": "rad or m"},
            "velocity": {"type": "number", "description": "rad/s or m/s"},
            "torque": {
                "type": "number",
                "description": "kp (q* - q) - kd qd + tau_ff, clipped to the effort limit (N m)"
            },
            "target": {"type": "number", "description": "PD position target q*"}
        }),
        &["name", "position", "velocity", "torque", "target"],
    );
    let mut s = object(
        SCHEMA_JOINT_STATE,
        json!({"timestamp": time_schema("time"), "joints": array_of(sample)}),
        &["timestamp", "joints"],
    );
    s["description"] = json!("Joint states of one environment, one entry per joint in model order");
    s
}
