//! Where the protocol measures: a hand's EE point, and its position in the root (pelvis) frame
//! and in the heading frame (the pelvis yaw only) from the batched kinematics.

use ceer_sim::Model;
use ceer_sim::batch::{Data, State};
use serde::{Deserialize, Serialize};

use super::{Hand, ProtocolError};

/// The EE point of a hand: a frame, the body (link) it is attached to and its offset there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EePoint {
    /// Frame name (`left_hand_ee`).
    pub frame: String,
    /// Link (simulated body) carrying the frame.
    pub link: String,
    /// The EE point in the link frame (m).
    pub offset: [f64; 3],
    #[serde(skip)]
    pub(super) body: usize,
}

impl EePoint {
    /// Resolves the EE frame of `hand` in `model`.
    pub fn resolve(model: &Model, hand: Hand) -> Result<Self, ProtocolError> {
        let name = hand.frame_name();
        let f = model
            .frame_index(name)
            .map(|i| &model.frames[i])
            .ok_or_else(|| ProtocolError::UnknownFrame(name.into()))?;
        Ok(Self {
            frame: name.into(),
            link: model.bodies[f.body].name.clone(),
            offset: f.pose.pos,
            body: f.body,
        })
    }

    /// The simulated body carrying the point.
    pub fn body(&self) -> usize {
        self.body
    }
}

/// The pelvis (root body) pose of one environment from the batched kinematics.
pub(super) struct PelvisPose {
    /// Position in the world (m).
    pub(super) pos_world: [f64; 3],
    /// Rotation, root → world, row-major.
    pub(super) rot_world: [[f64; 3]; 3],
}

impl PelvisPose {
    pub(super) fn of(data: &Data, env: usize) -> Self {
        let s = data.stride;
        Self {
            pos_world: std::array::from_fn(|c| f64::from(data.body_pos_world[c * s + env])),
            rot_world: std::array::from_fn(|r| {
                std::array::from_fn(|c| f64::from(data.body_rot_world[(r * 3 + c) * s + env]))
            }),
        }
    }

    /// Angle between the pelvis z axis and the world vertical (deg).
    pub(super) fn tilt_deg(&self) -> f64 {
        self.rot_world[2][2].clamp(-1.0, 1.0).acos().to_degrees()
    }

    /// An EE point's position relative to the pelvis in the root frame and in the heading frame
    /// (the pelvis yaw only).
    pub(super) fn ee_root_and_heading(
        &self,
        data: &Data,
        env: usize,
        ee: &EePoint,
    ) -> ([f64; 3], [f64; 3]) {
        let root = ee_pos_root(data, env, ee);
        let rel_world = crate::terms::mat_vec(&self.rot_world, root);
        let yaw = self.rot_world[1][0].atan2(self.rot_world[0][0]);
        let (sin, cos) = yaw.sin_cos();
        let heading = [
            cos * rel_world[0] + sin * rel_world[1],
            -sin * rel_world[0] + cos * rel_world[1],
            rel_world[2],
        ];
        (root, heading)
    }
}

pub(super) fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>().sqrt()
}

/// Root (base) rotation of `env`, root → world, row-major, from the state's quaternion.
pub(super) fn base_rot(state: &State, env: usize) -> [[f64; 3]; 3] {
    let q: [f64; 4] = std::array::from_fn(|c| f64::from(state.base_quat[state.at(c, env)]));
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    crate::commands::quat_to_mat(q.map(|v| v / n))
}

/// EE position of `env` in its root frame from the batched kinematics in `data`.
pub(super) fn ee_pos_root(data: &Data, env: usize, ee: &EePoint) -> [f64; 3] {
    let s = data.stride;
    let pos = |b: usize, c: usize| f64::from(data.body_pos_world[(b * 3 + c) * s + env]);
    let rot = |b: usize, r: usize, c: usize| {
        f64::from(data.body_rot_world[(b * 9 + r * 3 + c) * s + env])
    };
    let b = ee.body;
    let ee_world: [f64; 3] = std::array::from_fn(|r| {
        pos(b, r) + (0..3).map(|c| rot(b, r, c) * ee.offset[c]).sum::<f64>()
    });
    let rel_world: [f64; 3] = std::array::from_fn(|r| ee_world[r] - pos(0, r));
    std::array::from_fn(|c| (0..3).map(|r| rot(0, r, c) * rel_world[r]).sum())
}
