//! The MCAP file of a recording: the `mcap` crate's writer with JSON messages, each channel's
//! schema embedded as a jsonschema, and a `ceer.recording` metadata record.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use ceer_sim::model::Model;
use serde::Serialize;
use serde_json::Value;

use super::schema::{
    SCHEMA_FRAME_TRANSFORMS, SCHEMA_JOINT_STATES, SCHEMA_SCENE_UPDATE, frame_transforms_schema,
    joint_states_schema, scene_update_schema,
};
use super::{
    RecordError, TOPIC_COMMANDS, TOPIC_FORCES, TOPIC_GEOMETRY, TOPIC_JOINT_STATES,
    TOPIC_JOINT_TARGETS, TOPIC_TF,
};

/// The channel ids of a recording, one per topic.
#[derive(Clone, Copy, Debug)]
pub(super) struct Channels {
    /// `/tf`.
    pub tf: u16,
    /// `/scene/geometry`.
    pub geometry: u16,
    /// `/scene/forces`.
    pub forces: u16,
    /// `/scene/commands`.
    pub commands: u16,
    /// `/joint_states`.
    pub joint_states: u16,
    /// `/joint_targets`.
    pub joint_targets: u16,
}

/// An open MCAP file with the recording's schemas and channels.
pub(super) struct McapJsonWriter {
    writer: mcap::Writer<BufWriter<File>>,
    /// The channel of every topic.
    pub channels: Channels,
}

impl McapJsonWriter {
    /// Creates `path` (truncating it), zstd-compressed when `compress`; writes the schemas, the
    /// channels and the metadata record naming `model`.
    pub fn create(path: &Path, model: &Model, compress: bool) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.to_path_buf(),
            cause: source,
        })?;
        let compression = compress.then_some(mcap::Compression::Zstd);
        let mut w = mcap::WriteOptions::new()
            .compression(compression)
            .profile("")
            .create(BufWriter::new(file))?;
        let channels = add_channels(&mut w)?;
        w.write_metadata(&mcap::records::Metadata {
            name: "ceer.recording".to_string(),
            metadata: recording_metadata(model),
        })?;
        Ok(Self {
            writer: w,
            channels,
        })
    }

    /// Writes `msg` as JSON on `channel_id` with log and publish time `t_ns`.
    pub fn write<T: Serialize>(
        &mut self,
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
        self.writer
            .write_to_known_channel(&header, &serde_json::to_vec(msg)?)?;
        Ok(())
    }

    /// Writes the summary section and footer, flushes the file and syncs it to disk.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.writer.finish()?;
        let buf = self.writer.into_inner();
        buf.into_inner()
            .map_err(|e| RecordError::Io(e.into_error()))?
            .sync_all()?;
        Ok(())
    }
}

/// Registers the three schemas and the six channels.
fn add_channels(w: &mut mcap::Writer<BufWriter<File>>) -> Result<Channels, RecordError> {
    let mut schema = |name: &str, s: Value| -> Result<u16, RecordError> {
        Ok(w.add_schema(name, "jsonschema", &serde_json::to_vec(&s)?)?)
    };
    let tf = schema(SCHEMA_FRAME_TRANSFORMS, frame_transforms_schema())?;
    let scene = schema(SCHEMA_SCENE_UPDATE, scene_update_schema())?;
    let joints = schema(SCHEMA_JOINT_STATES, joint_states_schema())?;
    let no_meta = BTreeMap::new();
    let mut channel = |schema_id: u16, topic: &str| -> Result<u16, RecordError> {
        Ok(w.add_channel(schema_id, topic, "json", &no_meta)?)
    };
    Ok(Channels {
        tf: channel(tf, TOPIC_TF)?,
        geometry: channel(scene, TOPIC_GEOMETRY)?,
        forces: channel(scene, TOPIC_FORCES)?,
        commands: channel(scene, TOPIC_COMMANDS)?,
        joint_states: channel(joints, TOPIC_JOINT_STATES)?,
        joint_targets: channel(joints, TOPIC_JOINT_TARGETS)?,
    })
}

/// The `ceer.recording` metadata: robot name, body and joint counts, the writer.
fn recording_metadata(model: &Model) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("robot".to_string(), model.name.clone()),
        ("n_bodies".to_string(), model.n_bodies().to_string()),
        ("n_joints".to_string(), model.n_joints().to_string()),
        ("source".to_string(), "ceer-env record".to_string()),
    ])
}
