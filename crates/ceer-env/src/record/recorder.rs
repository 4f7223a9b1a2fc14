//! [`Recorder`]: one environment of a batch, frame by frame, into an `.mcap` file.

use std::path::{Path, PathBuf};

use ceer_sim::batch::{Data, State};
use ceer_sim::dynamics::{self, BaseState, Workspace};
use ceer_sim::model::Model;
use ceer_sim::spatial::{Sv, V3};

use super::joints::{joint_states, joint_targets};
use super::messages::{FrameTransform, FrameTransforms, Quaternion, SceneEntity, SceneUpdate};
use super::messages::{Time, Vector3};
use super::options::{GeometryMode, RecordOptions, validate_options};
use super::scene::{BodyPose, CommandMarker, command_markers, force_arrows, geometry_entities};
use super::writer::McapJsonWriter;
use super::{RecordError, WORLD_FRAME};
use crate::geometry::quat_from_mat;

/// Writes an `.mcap` recording of one environment of a batched simulation (see the module docs).
///
/// The file's summary is written by [`Recorder::finish`]; dropping an unfinished recorder finishes
/// it best-effort (errors are lost).
pub struct Recorder {
    writer: Option<McapJsonWriter>,
    path: PathBuf,
    options: RecordOptions,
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
        let writer = McapJsonWriter::create(path, model, options.compress)?;
        Ok(Recorder {
            writer: Some(writer),
            path: path.to_path_buf(),
            geometry: geometry_entities(model, &options),
            options,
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
        let geometry = self.geometry_update(stamp);
        let forces = force_arrows(model, data, env, stamp, &self.options, |b| {
            body_pose(&self.ws, b)
        });
        let commands = command_markers(commands, stamp);
        let joints = joint_states(model, state, data, env, stamp);
        let targets = joint_targets(model, state, data, env, stamp);

        let seq = self.frames as u32;
        let w = self.writer.as_mut().ok_or(RecordError::Finished)?;
        let c = w.channels;
        w.write(c.tf, seq, t_ns, &tf)?;
        if let Some(g) = &geometry {
            w.write(c.geometry, seq, t_ns, g)?;
        }
        w.write(c.forces, seq, t_ns, &forces)?;
        w.write(c.commands, seq, t_ns, &commands)?;
        w.write(c.joint_states, seq, t_ns, &joints)?;
        w.write(c.joint_targets, seq, t_ns, &targets)?;
        self.frames += 1;
        Ok(())
    }

    /// Writes the summary section and footer and flushes the file; returns the number of frames
    /// written. A second call returns [`RecordError::Finished`].
    pub fn finish(&mut self) -> Result<u64, RecordError> {
        let w = self.writer.take().ok_or(RecordError::Finished)?;
        w.finish()?;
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

    /// The `/scene/geometry` message of this frame: every frame, or only the first in
    /// [`GeometryMode::Once`].
    fn geometry_update(&self, stamp: Time) -> Option<SceneUpdate> {
        let due = self.options.geometry == GeometryMode::EveryFrame || self.frames == 0;
        due.then(|| {
            let mut entities = self.geometry.clone();
            for e in &mut entities {
                e.timestamp = stamp;
            }
            SceneUpdate {
                deletions: Vec::new(),
                entities,
            }
        })
    }

    fn frame_transforms(&self, model: &Model, stamp: Time) -> FrameTransforms {
        let transforms = model
            .bodies
            .iter()
            .enumerate()
            .map(|(b, body)| {
                let (rot, pos) = body_pose(&self.ws, b);
                FrameTransform {
                    timestamp: stamp,
                    parent_frame_id: WORLD_FRAME.to_string(),
                    child_frame_id: body.name.clone(),
                    translation: Vector3::from_array(pos),
                    rotation: Quaternion::from_wxyz(quat_from_mat(&rot)),
                }
            })
            .collect();
        FrameTransforms { transforms }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            let _ = self.finish();
        }
    }
}

/// Body `b`'s world pose from the kinematics in `ws`.
fn body_pose(ws: &Workspace<f64>, b: usize) -> BodyPose {
    let x = &ws.x_world[b];
    let rot = x.rot.r.map(|row| [row.x, row.y, row.z]);
    (rot, [x.pos.x, x.pos.y, x.pos.z])
}
