//! TensorBoard event files (`events.out.tfevents.*`), written without TensorFlow or a protobuf
//! crate: the format is small and fixed — TFRecord framing (length, masked CRC-32C of the
//! length, payload, masked CRC-32C of the payload) around `Event` protobufs with a wall time, a
//! step and a `Summary` of scalar values. Checked byte for byte against a file written by
//! tensorboardX (`tests/tensorboard.rs`, `scripts/gen_tfevents_fixture.py`).

use std::path::Path;

use crate::error::Result;
use crate::runner::IterationMetrics;

/// The file name the runs use (one file per run folder, rewritten whole like the CSV).
pub const EVENT_FILE: &str = "events.out.tfevents.ceer";

/// One scalar point: `tag` at `step`, logged at `wall_time` (Unix seconds).
#[derive(Debug, Clone, PartialEq)]
pub struct Scalar {
    /// Step (the training iteration).
    pub step: i64,
    /// Series name, e.g. `train/mean_return`.
    pub tag: String,
    /// Value.
    pub value: f32,
    /// Unix time in seconds.
    pub wall_time: f64,
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bitwise.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// TFRecord's masked CRC: rotate right by 15 and add a constant.
fn masked_crc(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xA282_EAD8)
}

/// Appends one TFRecord frame around `payload`.
fn push_record(out: &mut Vec<u8>, payload: &[u8]) {
    let len = (payload.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
}

fn push_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited protobuf field.
fn push_bytes_field(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    push_varint(out, ((field << 3) | 2) as u64);
    push_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// `Event { wall_time = 1; step = 2 (omitted when 0, as proto3 does); <body> }`.
fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend_from_slice(&wall_time.to_le_bytes());
    if step != 0 {
        e.push(0x10);
        push_varint(&mut e, step as u64);
    }
    body(&mut e);
    e
}

/// The bytes of an event file: the `brain.Event:2` header event at `start_wall_time`, then one
/// event per scalar (as tensorboardX's `add_scalar` writes them).
pub fn encode(start_wall_time: f64, scalars: &[Scalar]) -> Vec<u8> {
    let mut out = Vec::new();
    let header = event(start_wall_time, 0, |e| {
        push_bytes_field(e, 3, b"brain.Event:2");
    });
    push_record(&mut out, &header);
    for s in scalars {
        let mut value = Vec::new();
        push_bytes_field(&mut value, 1, s.tag.as_bytes());
        value.push(0x15); // simple_value = 2, fixed32
        value.extend_from_slice(&s.value.to_le_bytes());
        let mut summary = Vec::new();
        push_bytes_field(&mut summary, 1, &value);
        let ev = event(s.wall_time, s.step, |e| push_bytes_field(e, 5, &summary));
        push_record(&mut out, &ev);
    }
    out
}

/// The scalars TensorBoard shows for a run, one point per iteration per series. Wall times are
/// reconstructed from the iteration durations, ending at `end_wall_time`.
pub fn history_scalars(history: &[IterationMetrics], end_wall_time: f64) -> Vec<Scalar> {
    let total: f64 = history.iter().map(|m| m.iteration_s).sum();
    let mut wall = end_wall_time - total;
    let mut out = Vec::new();
    for m in history {
        wall += m.iteration_s;
        let mut push = |tag: &str, v: Option<f64>| {
            if let Some(v) = v.filter(|v| v.is_finite()) {
                out.push(Scalar {
                    step: m.iteration as i64,
                    tag: tag.to_string(),
                    value: v as f32,
                    wall_time: wall,
                });
            }
        };
        push("train/mean_return", m.mean_return);
        push("train/mean_episode_length", m.mean_episode_length);
        push("loss/surrogate", Some(m.surrogate_loss));
        push("loss/value", Some(m.value_loss));
        push("policy/entropy", Some(m.entropy));
        push("policy/kl", Some(m.kl));
        push("loss/symmetry", Some(m.symmetry_loss));
        push("policy/learning_rate", Some(m.learning_rate));
        push("policy/action_std", Some(m.action_std));
        push("loss/skipped_updates", Some(m.skipped_updates as f64));
        push("perf/env_steps", Some(m.env_steps as f64));
        push("perf/steps_per_s", Some(m.steps_per_s));
        push("perf/env_s", Some(m.env_s));
        push("perf/inference_s", Some(m.inference_s));
        push("perf/update_s", Some(m.update_s));
        push("perf/logging_s", Some(m.logging_s));
        for (name, _) in &m.reward_term_sums {
            // rsl_rl / Isaac Lab's tag for a term's mean episode sum; a grouped statistic
            // (`stat/…`) under its own name.
            let tag = if name.contains('/') {
                name.clone()
            } else {
                format!("Episode_Reward/{name}")
            };
            push(&tag, m.reward_term_mean(name));
        }
        for (cause, _) in &m.episode_ends {
            // Isaac Lab's tag for a termination term's share.
            push(
                &format!("Episode_Termination/{cause}"),
                m.episode_end_share(cause),
            );
        }
    }
    out
}

/// Writes a run's whole history as `dir/`[`EVENT_FILE`] (atomically rewritten, so a resumed run
/// stays one consistent file); `tensorboard --logdir dir` shows it.
pub fn write_history(dir: &Path, history: &[IterationMetrics]) -> Result<()> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);
    let scalars = history_scalars(history, now);
    let start = scalars.first().map_or(now, |s| s.wall_time);
    crate::checkpoint::write_atomic(&dir.join(EVENT_FILE), &encode(start, &scalars))
}
