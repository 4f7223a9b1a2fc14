//! The left–right mirror of a bilaterally symmetric robot: the reflection `P = diag(1, −1, 1)`
//! through the world's (and the base's) xz plane, written on the generalised coordinates.
//!
//! Under `P` a body's pose `(p, R)` becomes `(P p, P R P)`, so
//! - positions and linear velocities (polar vectors) map as `v ↦ P v = (x, −y, z)`;
//! - angular velocities and torques (axial vectors) as `ω ↦ −P ω = (−ωx, ωy, −ωz)`;
//! - a unit quaternion `(w, x, y, z)` as `(w, −x, y, −z)` (the rotation `P R P`);
//! - joint `j` moves to its mirror partner `perm[j]` (`left_*` ↔ `right_*`; a joint on the
//!   symmetry plane is its own partner), and a rotation about an axis `a` by `θ` becomes a
//!   rotation about `P a` by `−θ`: an angle about y (pitch) keeps its sign, one about x or z
//!   (roll, yaw) flips it.
//!
//! That the G1 model really is symmetric under these maps is a test
//! (`tests/mirror.rs`): a standing G1 and its mirror, driven by mirrored targets and pushes,
//! stay each other's mirror image through contact.

use crate::model::Model;

/// The joint part of the mirror: partner indices and signs, in model order.
#[derive(Clone, Debug, PartialEq)]
pub struct JointMirror {
    /// `perm[j]`: the joint that joint `j` becomes in the mirror image.
    pub perm: Vec<usize>,
    /// `+1` for a joint about y (its angle keeps its sign), `−1` for one about x or z.
    pub sign: Vec<f64>,
}

/// Why a model has no mirror.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MirrorError {
    /// A `left_` / `right_` joint without its partner.
    #[error("joint `{0}` has no mirror partner `{1}` in the model")]
    NoPartner(String, String),
    /// A joint axis that is not along x, y or z (its mirror is not a sign).
    #[error("joint `{0}`: axis {1:?} is not along x, y or z")]
    OffAxis(String, [f64; 3]),
    /// Partners about different axes.
    #[error("joints `{0}` and `{1}` turn about different axes")]
    AxesDiffer(String, String),
}

/// The name of joint `name`'s mirror partner (`left_…` ↔ `right_…`; itself otherwise).
pub fn partner_name(name: &str) -> String {
    if let Some(rest) = name.strip_prefix("left_") {
        format!("right_{rest}")
    } else if let Some(rest) = name.strip_prefix("right_") {
        format!("left_{rest}")
    } else {
        name.to_string()
    }
}

/// The sign of a joint's angle under the mirror, from its unit axis.
fn axis_sign(name: &str, axis: [f64; 3]) -> Result<f64, MirrorError> {
    let along = |k: usize| (axis[k].abs() - 1.0).abs() < 1e-9;
    if along(1) {
        Ok(1.0)
    } else if along(0) || along(2) {
        Ok(-1.0)
    } else {
        Err(MirrorError::OffAxis(name.to_string(), axis))
    }
}

impl JointMirror {
    /// The mirror of `model`'s joints by their names and axes.
    pub fn of(model: &Model) -> Result<Self, MirrorError> {
        let n = model.n_joints();
        let (mut perm, mut sign) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for joint in &model.joints {
            let other = partner_name(&joint.name);
            let k = model
                .joint_index(&other)
                .ok_or_else(|| MirrorError::NoPartner(joint.name.clone(), other.clone()))?;
            let s = axis_sign(&joint.name, joint.axis)?;
            // Equal axes (checked once per pair, from either side) also mean equal signs.
            if joint
                .axis
                .iter()
                .zip(model.joints[k].axis)
                .any(|(a, b)| (a - b).abs() > 1e-9)
            {
                return Err(MirrorError::AxesDiffer(joint.name.clone(), other));
            }
            perm.push(k);
            sign.push(s);
        }
        Ok(Self { perm, sign })
    }

    /// Joint-space vector `v` (angles, rates, torques, targets, actions) of the mirror image.
    pub fn apply<T: Copy + std::ops::Neg<Output = T>>(&self, v: &[T]) -> Vec<T> {
        let mut out = v.to_vec();
        for (j, &x) in v.iter().enumerate() {
            out[self.perm[j]] = if self.sign[j] < 0.0 { -x } else { x };
        }
        out
    }
}

/// A polar vector (position, linear velocity, force) of the mirror image.
pub fn polar(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], v[2]]
}

/// An axial vector (angular velocity, torque) of the mirror image.
pub fn axial(v: [f64; 3]) -> [f64; 3] {
    [-v[0], v[1], -v[2]]
}

/// A unit quaternion `(w, x, y, z)` of the mirror image (the rotation `P R P`).
pub fn quat(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], q[2], -q[3]]
}
