//! The left–right mirror of `G1Env`'s observations and actions ([`ceer_sim::mirror`] on the
//! simulator's coordinates): for symmetry losses and mirrored data.
//!
//! Every observation term is mirrored by a signed permutation of its values, so the mirror of a
//! whole observation (terms in order, stacked over the history) is one [`SignedPermutation`]:
//! - base angular velocity (axial): `(−x, y, −z)`; projected gravity, base linear velocity,
//!   hand positions, root position error, external forces (polar): `(x, −y, z)`;
//! - joint positions, velocities, previous actions: the [`JointMirror`]; the arm reference and
//!   feed-forward: the two arms swapped with the same signs;
//! - the command: `(v_x, −v_y, −ω_z, h)`, the hands swapped with their positions mirrored and
//!   their rotation-matrix columns `R'[r][c] = p_r p_c R[r][c]` (`P R P`, `p = (1, −1, 1)`),
//!   the feet (5-kp) swapped and mirrored;
//! - the gait clock `(sin 2πφ, cos 2πφ, on)`: the right foot runs half a cycle behind the left,
//!   so swapping the feet is `φ ↦ φ + ½`, i.e. `(−sin, −cos, on)`;
//! - foot contacts swapped; friction unchanged; payload `(m, x, −y, z)`; heading error negated.
//!
//! The external forces are mirrored only when every perturbed body's partner is perturbed too.

use ceer_sim::Model;
use ceer_sim::mirror::{JointMirror, MirrorError, partner_name};

use crate::commands::{Command, Interface};
use crate::reach::{ARM_DOF, arm_joint_indices};
use crate::terms::ObsTerm;

/// `out[i] = sign[i] · in[src[i]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct SignedPermutation {
    /// Source index of each output value.
    pub src: Vec<usize>,
    /// Sign of each output value (±1).
    pub sign: Vec<f32>,
}

impl SignedPermutation {
    /// The identity on `n` values.
    pub fn identity(n: usize) -> Self {
        Self {
            src: (0..n).collect(),
            sign: vec![1.0; n],
        }
    }

    /// Width.
    pub fn len(&self) -> usize {
        self.src.len()
    }

    /// Whether it maps nothing.
    pub fn is_empty(&self) -> bool {
        self.src.is_empty()
    }

    /// Mirrors one row.
    pub fn apply_row(&self, row: &[f32], out: &mut [f32]) {
        for ((o, &s), &g) in out.iter_mut().zip(&self.src).zip(&self.sign) {
            *o = g * row[s];
        }
    }

    /// Mirrors every `len()`-wide row of `rows`.
    pub fn apply_rows(&self, rows: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; rows.len()];
        for (r, o) in rows.chunks(self.len()).zip(out.chunks_mut(self.len())) {
            self.apply_row(r, o);
        }
        out
    }

    /// Appends `other` shifted by this map's width.
    fn extend(&mut self, other: &SignedPermutation) {
        let base = self.len();
        self.src.extend(other.src.iter().map(|s| s + base));
        self.sign.extend_from_slice(&other.sign);
    }

    fn signs(signs: &[f32]) -> Self {
        Self {
            src: (0..signs.len()).collect(),
            sign: signs.to_vec(),
        }
    }
}

/// Why an observation layout has no mirror.
#[derive(Debug, thiserror::Error)]
pub enum ObsMirrorError {
    /// The model is not symmetric by name and axis.
    #[error(transparent)]
    Model(#[from] MirrorError),
    /// A perturbed body whose partner is not perturbed.
    #[error("perturbed body `{0}` has no perturbed mirror partner `{1}`")]
    PerturbedBody(String, String),
    /// The arm joints are missing.
    #[error("arm joints: {0}")]
    Arm(String),
}

const POLAR: [f32; 3] = [1.0, -1.0, 1.0];
const AXIAL: [f32; 3] = [-1.0, 1.0, -1.0];

/// Two blocks of `width` values (left, right) swapped, each with `signs`.
fn swapped(width: usize, signs: &[f32]) -> SignedPermutation {
    let mut p = SignedPermutation {
        src: Vec::with_capacity(2 * width),
        sign: Vec::with_capacity(2 * width),
    };
    for h in 0..2 {
        for k in 0..width {
            p.src.push((1 - h) * width + k);
            p.sign.push(signs[k]);
        }
    }
    p
}

/// The action (joint-space) mirror of `model`.
pub fn action_mirror(model: &Model) -> Result<SignedPermutation, MirrorError> {
    let m = JointMirror::of(model)?;
    // out[perm[j]] = sign[j] in[j]; the partners have equal signs and perm is an involution.
    Ok(SignedPermutation {
        src: m.perm.clone(),
        sign: m.perm.iter().map(|&k| m.sign[k] as f32).collect(),
    })
}

/// The command's mirror for `interface`.
pub fn command_mirror(interface: Interface) -> SignedPermutation {
    let mut p = SignedPermutation::signs(&[1.0, -1.0, -1.0, 1.0]);
    p.extend(&swapped(3, &POLAR));
    let rot: Vec<f32> = (0..2)
        .flat_map(|c| (0..3).map(move |r| POLAR[r] * POLAR[c]))
        .collect();
    p.extend(&swapped(6, &rot));
    if interface == Interface::Kp5 {
        p.extend(&swapped(3, &POLAR));
    }
    debug_assert_eq!(p.len(), Command::obs_len(interface));
    p
}

/// The mirror of one observation term.
pub fn term_mirror(
    term: ObsTerm,
    model: &Model,
    interface: Interface,
    perturbed_bodies: &[usize],
) -> Result<SignedPermutation, ObsMirrorError> {
    Ok(match term {
        ObsTerm::BaseAngVel => SignedPermutation::signs(&AXIAL),
        ObsTerm::ProjectedGravity | ObsTerm::BaseLinVel => SignedPermutation::signs(&POLAR),
        ObsTerm::JointPos | ObsTerm::JointVel | ObsTerm::PrevActions => action_mirror(model)?,
        ObsTerm::Command => command_mirror(interface),
        ObsTerm::GaitPhase => SignedPermutation::signs(&[-1.0, -1.0, 1.0]),
        ObsTerm::ExternalForces => {
            let mut p = SignedPermutation {
                src: Vec::new(),
                sign: Vec::new(),
            };
            for &b in perturbed_bodies {
                let name = &model.bodies[b].name;
                let other = partner_name(name);
                let k = perturbed_bodies
                    .iter()
                    .position(|&c| model.bodies[c].name == other)
                    .ok_or_else(|| ObsMirrorError::PerturbedBody(name.clone(), other.clone()))?;
                for c in 0..3 {
                    p.src.push(3 * k + c);
                    p.sign.push(POLAR[c]);
                }
            }
            p
        }
        ObsTerm::Friction => SignedPermutation::identity(1),
        ObsTerm::Payload => SignedPermutation::signs(&[1.0, 1.0, -1.0, 1.0]),
        ObsTerm::FootContacts => swapped(1, &[1.0]),
        ObsTerm::HandPos => swapped(3, &POLAR),
        ObsTerm::ArmReference | ObsTerm::ArmFeedforward => {
            let joints =
                arm_joint_indices(model).map_err(|e| ObsMirrorError::Arm(e.to_string()))?;
            let m = JointMirror::of(model)?;
            let signs: Vec<f32> = joints[0].iter().map(|&j| m.sign[j] as f32).collect();
            debug_assert_eq!(signs.len(), ARM_DOF);
            swapped(ARM_DOF, &signs)
        }
        ObsTerm::RootPosError => SignedPermutation::signs(&[1.0, -1.0]),
        ObsTerm::RootHeadingError => SignedPermutation::signs(&[-1.0]),
    })
}

/// The mirror of an observation of `terms` (in order) stacked over `history` frames.
pub fn obs_mirror(
    terms: &[ObsTerm],
    history: usize,
    model: &Model,
    interface: Interface,
    perturbed_bodies: &[usize],
) -> Result<SignedPermutation, ObsMirrorError> {
    let mut frame = SignedPermutation {
        src: Vec::new(),
        sign: Vec::new(),
    };
    for &t in terms {
        let p = term_mirror(t, model, interface, perturbed_bodies)?;
        debug_assert_eq!(p.len(), t.dim(model, interface, perturbed_bodies.len()));
        frame.extend(&p);
    }
    let mut out = SignedPermutation {
        src: Vec::new(),
        sign: Vec::new(),
    };
    for _ in 0..history.max(1) {
        out.extend(&frame);
    }
    Ok(out)
}

/// The mirror image of a command: velocities `(v_x, −v_y)`, yaw rate negated, the hands and
/// feet swapped with their positions mirrored and their orientations `P R P`.
pub fn mirror_command(c: &Command) -> Command {
    use ceer_sim::mirror::{polar, quat};
    Command {
        lin_vel: [c.lin_vel[0], -c.lin_vel[1]],
        yaw_rate: -c.yaw_rate,
        height: c.height,
        hand_pos: [polar(c.hand_pos[1]), polar(c.hand_pos[0])],
        hand_quat: [quat(c.hand_quat[1]), quat(c.hand_quat[0])],
        foot_pos: [polar(c.foot_pos[1]), polar(c.foot_pos[0])],
    }
}
