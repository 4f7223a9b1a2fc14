//! [`record_perturbed_stand`]: a ready-made recording of the PD-only G1 stand under a push.

use std::path::Path;

use ceer_sim::batch::{self, Data, State};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, g1, scenario};
use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::RecordError;
use super::options::RecordOptions;
use super::recorder::Recorder;
use super::scene::CommandMarker;
use crate::geometry::{mat3, norm};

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
    let dir_norm = norm(cfg.push_dir_world);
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
    let origin: [f64; 3] = std::array::from_fn(|i| f64::from(data.body_pos_world[(b * 3 + i) * s]));
    let rot: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|k| f64::from(data.body_rot_world[(b * 9 + i * 3 + k) * s]))
    });
    (DVec3::from(origin) + mat3(&rot) * DVec3::from(point_body)).to_array()
}
