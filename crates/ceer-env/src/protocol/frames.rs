//! Where the protocol measures: a hand's EE point, and its position in the root (pelvis) frame
//! and in the heading frame (the pelvis yaw only) from the batched kinematics.

use ceer_sim::Model;
use ceer_sim::batch::{Data, State};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use super::{Hand, ProtocolError};
use crate::geometry::{mat3, quat, quat_to_mat, wxyz};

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
    pub(super) pos_world: DVec3,
    /// Rotation, root → world.
    pub(super) rot_world: DMat3,
}

impl PelvisPose {
    pub(super) fn of(data: &Data, env: usize) -> Self {
        let (rot_world, pos_world) = body_pose(data, env, 0);
        Self {
            pos_world,
            rot_world,
        }
    }

    /// Angle between the pelvis z axis and the world vertical (deg).
    pub(super) fn tilt_deg(&self) -> f64 {
        self.rot_world.z_axis.z.clamp(-1.0, 1.0).acos().to_degrees()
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
        let rel_world = self.rot_world * DVec3::from(root);
        let x_axis = self.rot_world.x_axis;
        let heading_world = DMat3::from_rotation_z(x_axis.y.atan2(x_axis.x));
        (root, (heading_world.transpose() * rel_world).to_array())
    }
}

/// Root (base) rotation of `env`, root → world, row-major, from the state's quaternion
/// (normalised here).
pub(super) fn base_rot(state: &State, env: usize) -> [[f64; 3]; 3] {
    let q = quat(std::array::from_fn(|c| {
        f64::from(state.base_quat[state.at(c, env)])
    }));
    quat_to_mat(wxyz(q / q.length()))
}

/// Body `b`'s rotation (body → world) and origin (m) in environment `env` from the batched
/// kinematics in `data`.
fn body_pose(data: &Data, env: usize, b: usize) -> (DMat3, DVec3) {
    let s = data.stride;
    let pos = std::array::from_fn(|c| f64::from(data.body_pos_world[(b * 3 + c) * s + env]));
    let rot = std::array::from_fn(|r| {
        std::array::from_fn(|c| f64::from(data.body_rot_world[(b * 9 + r * 3 + c) * s + env]))
    });
    (mat3(&rot), DVec3::from(pos))
}

/// EE position of `env` in its root frame from the batched kinematics in `data`.
pub(super) fn ee_pos_root(data: &Data, env: usize, ee: &EePoint) -> [f64; 3] {
    let (rot_ee, pos_ee) = body_pose(data, env, ee.body);
    let (rot_root, pos_root) = body_pose(data, env, 0);
    let ee_world = pos_ee + rot_ee * DVec3::from(ee.offset);
    (rot_root.transpose() * (ee_world - pos_root)).to_array()
}
