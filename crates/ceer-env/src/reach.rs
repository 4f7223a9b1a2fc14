//! Reachable hand targets: hand goals drawn in the arms' joint space, so that every commanded
//! hand pose is one the G1 can take.
//!
//! A box of hand positions is not the arm's workspace: forward kinematics over the arm's joint
//! ranges shows that about a tenth of the configured box lies ≥ 0.12 m from any pose the arm
//! can reach (`tests/hand_workspace.rs`), and a target that cannot be reached teaches the tracker
//! only a constant error. With `commands.hand_targets = "reachable"` the generator instead draws
//! each hand's goal from an [`ArmWorkspace`]: arm configurations sampled within the joint limits
//! (the wrists within `max_hand_rotation` of the default pose), kept when the hand lands inside
//! the command box, with the waist and legs at the default pose. The commanded hand moves
//! towards its goal along a straight line in joint space, and [`HandFk`] turns the current arm
//! reference into the commanded hand pose (heading frame, pelvis upright) every policy step.
//! The reference arm joints are also a privileged observation and the target of the
//! `arm_joint_pos` reward, as the reference joint positions of a tracked motion are in the
//! official CEER2 code; the deployable command stays the hand pose.

use std::sync::Arc;

use ceer_sim::batch::{self, Data, State};
use ceer_sim::model::{BodyInertia, Model, Pose};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::standing_base_height;
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::commands::{CommandConfig, Range3};
use crate::geometry::{mat3, norm, quat_from_mat, quat_to_mat, rows};
use crate::terms::EnvView;

/// Joints per arm (shoulder pitch / roll / yaw, elbow, wrist roll / pitch / yaw).
pub const ARM_DOF: usize = 7;

/// The arm joints of the G1, left arm first, in the order of [`ArmQ`].
pub const ARM_JOINTS: [[&str; ARM_DOF]; 2] = [
    [
        "left_shoulder_pitch_joint",
        "left_shoulder_roll_joint",
        "left_shoulder_yaw_joint",
        "left_elbow_joint",
        "left_wrist_roll_joint",
        "left_wrist_pitch_joint",
        "left_wrist_yaw_joint",
    ],
    [
        "right_shoulder_pitch_joint",
        "right_shoulder_roll_joint",
        "right_shoulder_yaw_joint",
        "right_elbow_joint",
        "right_wrist_roll_joint",
        "right_wrist_pitch_joint",
        "right_wrist_yaw_joint",
    ],
];

/// Joint positions of both arms (rad), `[left, right]` in the order of [`ARM_JOINTS`].
pub type ArmQ = [[f64; ARM_DOF]; 2];

/// One reachable hand target: the arm configuration and the hand pose it gives.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReachablePose {
    /// Arm joint positions (rad).
    pub q: [f64; ARM_DOF],
    /// Hand position in the heading frame (m).
    pub pos: [f64; 3],
    /// Hand orientation in the heading frame (w, x, y, z).
    pub quat: [f64; 4],
}

/// Hand goals the arms can reach, per hand, and the arms' default configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmWorkspace {
    /// Joint indices of the arm joints in the model.
    pub joints: [[usize; ARM_DOF]; 2],
    /// The default pose's arm joints.
    pub default: ArmQ,
    /// Accepted goals per hand (left, right).
    pub poses: [Vec<ReachablePose>; 2],
}

/// Why a workspace could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReachError {
    /// The model lacks an arm joint.
    #[error("the model has no joint `{0}` (reachable hand targets need the G1's arm joints)")]
    MissingJoint(String),
    /// Too few sampled configurations put the hand inside the box.
    #[error(
        "only {accepted} of {candidates} sampled {hand} arm configurations put the hand inside \
         commands.left_hand_box (mirrored for the right hand); widen the box"
    )]
    BoxUnreachable {
        /// Which hand.
        hand: &'static str,
        /// Accepted samples.
        accepted: usize,
        /// Samples tried.
        candidates: usize,
    },
}

/// Arm configurations sampled per hand when a workspace is built.
pub const WORKSPACE_CANDIDATES: usize = 16_384;

/// Fewest accepted goals per hand for a usable workspace.
pub const MIN_REACHABLE_POSES: usize = 256;

/// Model indices of [`ARM_JOINTS`], left arm then right.
pub fn arm_joint_indices(model: &Model) -> Result<[[usize; ARM_DOF]; 2], ReachError> {
    let mut joints = [[0; ARM_DOF]; 2];
    for (h, names) in ARM_JOINTS.iter().enumerate() {
        for (k, name) in names.iter().enumerate() {
            joints[h][k] = model
                .joint_index(name)
                .ok_or_else(|| ReachError::MissingJoint(name.to_string()))?;
        }
    }
    Ok(joints)
}

/// The box of hand `h` (0 left, 1 right: the left box mirrored in y).
pub fn hand_box(cfg: &CommandConfig, h: usize) -> Range3 {
    let b = cfg.left_hand_box;
    if h == 0 {
        b
    } else {
        Range3 {
            lo: [b.lo[0], -b.hi[1], b.lo[2]],
            hi: [b.hi[0], -b.lo[1], b.hi[2]],
        }
    }
}

fn inside(b: &Range3, p: [f64; 3]) -> bool {
    (0..3).all(|k| p[k] >= b.lo[k] && p[k] <= b.hi[k])
}

impl ArmWorkspace {
    /// Samples [`WORKSPACE_CANDIDATES`] arm configurations per hand (seeded by `seed`) and keeps
    /// those whose hand lies in the command box.
    pub fn sample(
        model: &Model,
        default_q: &[f64],
        hand_frames: [usize; 2],
        cfg: &CommandConfig,
        seed: u64,
    ) -> Result<Self, ReachError> {
        let joints = arm_joint_indices(model)?;
        let default: ArmQ = joints.map(|arm| arm.map(|j| default_q[j]));
        let mut rng = SplitMix64::new(seed ^ 0xA2F1_9C3B_5D7E_4081);
        let candidates: Vec<ArmQ> = (0..WORKSPACE_CANDIDATES)
            .map(|_| {
                std::array::from_fn(|h| {
                    std::array::from_fn(|k| {
                        let jt = &model.joints[joints[h][k]];
                        let (lo, hi) = if k >= 4 {
                            // Wrists: within max_hand_rotation of the default pose.
                            let r = cfg.max_hand_rotation;
                            (
                                (default[h][k] - r).max(jt.lower),
                                (default[h][k] + r).min(jt.upper),
                            )
                        } else {
                            let margin = 0.05 * (jt.upper - jt.lower);
                            (jt.lower + margin, jt.upper - margin)
                        };
                        rng.range(lo, hi)
                    })
                })
            })
            .collect();
        let mut fk = HandFk::new(model, default_q, hand_frames, joints, candidates.len());
        let poses_both = fk.poses(&candidates);
        let poses: [Vec<ReachablePose>; 2] = std::array::from_fn(|h| {
            let b = hand_box(cfg, h);
            poses_both
                .iter()
                .map(|p| p[h])
                .filter(|p| inside(&b, p.pos))
                .collect()
        });
        for (h, hand) in ["left", "right"].into_iter().enumerate() {
            if poses[h].len() < MIN_REACHABLE_POSES {
                return Err(ReachError::BoxUnreachable {
                    hand,
                    accepted: poses[h].len(),
                    candidates: WORKSPACE_CANDIDATES,
                });
            }
        }
        Ok(Self {
            joints,
            default,
            poses,
        })
    }

    /// A goal for hand `h`, drawn uniformly from the accepted ones.
    pub fn draw(&self, h: usize, rng: &mut SplitMix64) -> ReachablePose {
        let n = self.poses[h].len();
        self.poses[h][((rng.uniform() * n as f64) as usize).min(n - 1)]
    }
}

/// Forward kinematics of hand poses for arm configurations: the default pose with the given
/// arm joints, pelvis upright at the standing height (a reusable batch).
pub struct HandFk {
    model: Arc<Model>,
    state: State,
    data: Data,
    default_q: Vec<f64>,
    hand_frames: [usize; 2],
    joints: [[usize; ARM_DOF]; 2],
}

impl HandFk {
    /// A kinematics batch for up to `n` configurations at a time.
    pub fn new(
        model: &Model,
        default_q: &[f64],
        hand_frames: [usize; 2],
        joints: [[usize; ARM_DOF]; 2],
        n: usize,
    ) -> Self {
        let mut state = State::new(model, n.max(1));
        let z0 = standing_base_height(model, default_q) as f32;
        for e in 0..state.stride {
            state.base_pos[2 * state.stride + e] = z0;
            state.base_quat[e] = 1.0;
            for (j, v) in default_q.iter().enumerate() {
                state.q[j * state.stride + e] = *v as f32;
            }
        }
        let data = Data::new(model, &state);
        Self {
            model: Arc::new(model.clone()),
            state,
            data,
            default_q: default_q.to_vec(),
            hand_frames,
            joints,
        }
    }

    /// Hand poses (left, right) in the heading frame for each configuration (at most the batch
    /// size given to [`HandFk::new`]).
    pub fn poses(&mut self, qs: &[ArmQ]) -> Vec<[ReachablePose; 2]> {
        let s = self.state.stride;
        assert!(
            qs.len() <= s,
            "{} configurations for a batch of {s}",
            qs.len()
        );
        for (e, q) in qs.iter().enumerate() {
            for h in 0..2 {
                for k in 0..ARM_DOF {
                    self.state.q[self.joints[h][k] * s + e] = q[h][k] as f32;
                }
            }
        }
        batch::kinematics(&self.model, &self.state, &mut self.data);
        qs.iter()
            .enumerate()
            .map(|(env, q)| {
                let v = EnvView {
                    model: &self.model,
                    state: &self.state,
                    data: &self.data,
                    env,
                };
                std::array::from_fn(|h| ReachablePose {
                    q: q[h],
                    pos: v.frame_pos_heading(self.hand_frames[h]),
                    quat: v.frame_quat_heading(self.hand_frames[h]),
                })
            })
            .collect()
    }

    /// The default pose this batch starts from.
    pub fn default_q(&self) -> &[f64] {
        &self.default_q
    }
}

/// Moves `q` towards `goal` along a straight line in joint space, by at most `max_step` (rad)
/// in any joint.
pub fn step_towards(q: &mut [f64; ARM_DOF], goal: &[f64; ARM_DOF], max_step: f64) {
    let largest = q
        .iter()
        .zip(goal)
        .map(|(a, b)| (b - a).abs())
        .fold(0.0, f64::max);
    if largest <= max_step || largest < 1e-12 {
        *q = *goal;
        return;
    }
    let t = max_step / largest;
    for (a, b) in q.iter_mut().zip(goal) {
        *a += t * (b - *a);
    }
}

/// How a link of an [`ArmChain`] moves.
#[derive(Clone, Copy, Debug)]
enum LinkAngle {
    /// The `k`-th arm joint (variable).
    Arm(usize),
    /// A joint held at its default angle (the waist).
    Fixed(f64),
}

/// One joint of an [`ArmIk`] chain, from the pelvis outwards: what a deployed controller needs
/// to rebuild the chain's kinematics without this project's model.
#[derive(Clone, Debug, PartialEq)]
pub struct IkChainLink {
    /// The model joint (index into `model.joints`).
    pub joint: usize,
    /// The joint origin in its parent body (row-major rotation, translation in m).
    pub origin: Pose,
    /// The rotation axis in the joint frame (unit).
    pub axis: [f64; 3],
    /// `Some(k)`: the arm's `k`-th IK variable; `None`: a joint the IK holds at `fixed_angle`.
    pub arm_index: Option<usize>,
    /// The angle of a held joint (rad; 0 for a variable one).
    pub fixed_angle: f64,
    /// Mass (kg) of the body this joint moves (fixed links merged in).
    pub mass: f64,
    /// That body's centre of mass in its own frame (m).
    pub com: [f64; 3],
}

/// One arm's kinematic chain from the pelvis (upright: the heading frame) to the hand frame, in
/// f64, with the analytic Jacobian of a chain of revolute joints.
#[derive(Clone, Debug)]
struct ArmChain {
    /// Each body's joint origin in its parent, axis (joint frame) and angle.
    links: Vec<(Pose, [f64; 3], LinkAngle)>,
    /// The model joint of each link.
    joints: Vec<usize>,
    /// The merged inertia of each link's body.
    inertia: Vec<BodyInertia>,
    /// Gravity in the chain's root frame (m/s²; the pelvis upright, so the world's).
    gravity: [f64; 3],
    /// The hand frame on the last body.
    hand: Pose,
}

/// The hand pose of an [`ArmChain`] and its 6 × 7 Jacobian (position rows, rotation rows).
struct ChainPose {
    pos: [f64; 3],
    rot: [[f64; 3]; 3],
    jac: [[f64; 6]; ARM_DOF],
}

impl ArmChain {
    fn new(model: &Model, default_q: &[f64], hand_frame: usize, arm: &[usize; ARM_DOF]) -> Self {
        let frame = &model.frames[hand_frame];
        let mut bodies = Vec::new();
        let mut b = frame.body;
        while b != 0 {
            bodies.push(b);
            b = model.bodies[b].parent.unwrap_or(0);
        }
        bodies.reverse();
        let links = bodies
            .iter()
            .map(|&b| {
                let j = b - 1;
                let joint = &model.joints[j];
                let angle = match arm.iter().position(|&a| a == j) {
                    Some(k) => LinkAngle::Arm(k),
                    None => LinkAngle::Fixed(default_q[j]),
                };
                (joint.origin, joint.axis, angle)
            })
            .collect();
        Self {
            links,
            joints: bodies.iter().map(|&b| b - 1).collect(),
            inertia: bodies.iter().map(|&b| model.bodies[b].inertia).collect(),
            gravity: model.gravity,
            hand: frame.pose,
        }
    }

    /// The torques (N·m) each arm joint must apply to hold the arm still at `q` against gravity
    /// (the static load of the bodies beyond it: `τ_k = −a_k · Σ_m (c_m − p_k) × m_m g`), with
    /// the pelvis upright and the held joints at their angles. The arm is a serial chain (no
    /// moving body branches off it), so the bodies beyond joint `k` are the chain's later links.
    fn gravity_torques(&self, q: &[f64; ARM_DOF]) -> [f64; ARM_DOF] {
        let mut x = Pose::IDENTITY;
        // Per link: the joint's world axis and origin, and the body's mass and world CoM.
        let mut axes = Vec::with_capacity(self.links.len());
        let mut masses = Vec::with_capacity(self.links.len());
        for ((origin, axis, angle), inertia) in self.links.iter().zip(&self.inertia) {
            x = x.compose(origin);
            axes.push((*angle, x.rotate(*axis), x.pos));
            let a = match angle {
                LinkAngle::Arm(k) => q[*k],
                LinkAngle::Fixed(a) => *a,
            };
            x = x.compose(&Pose {
                rot: rows(DMat3::from_axis_angle(DVec3::from(*axis), a)),
                pos: [0.0; 3],
            });
            masses.push((inertia.mass, DVec3::from(x.apply(inertia.com))));
        }
        let g = DVec3::from(self.gravity);
        let mut tau = [0.0; ARM_DOF];
        for (i, (angle, axis, origin)) in axes.iter().enumerate() {
            let LinkAngle::Arm(k) = angle else { continue };
            let p = DVec3::from(*origin);
            let moment: DVec3 = masses[i..]
                .iter()
                .map(|(m, c)| (*c - p).cross(g * *m))
                .sum();
            tau[*k] = -DVec3::from(*axis).dot(moment);
        }
        tau
    }

    fn pose(&self, q: &[f64; ARM_DOF]) -> ChainPose {
        let mut x = Pose::IDENTITY;
        let mut axes = [([0.0; 3], [0.0; 3]); ARM_DOF];
        for (origin, axis, angle) in &self.links {
            x = x.compose(origin);
            let a = match angle {
                LinkAngle::Arm(k) => {
                    axes[*k] = (x.rotate(*axis), x.pos);
                    q[*k]
                }
                LinkAngle::Fixed(a) => *a,
            };
            x = x.compose(&Pose {
                rot: rows(DMat3::from_axis_angle(DVec3::from(*axis), a)),
                pos: [0.0; 3],
            });
        }
        let hand = x.compose(&self.hand);
        let mut jac = [[0.0; 6]; ARM_DOF];
        for (k, (w, p)) in axes.iter().enumerate() {
            let r = [hand.pos[0] - p[0], hand.pos[1] - p[1], hand.pos[2] - p[2]];
            let v = DVec3::from(*w).cross(DVec3::from(r));
            jac[k] = [v.x, v.y, v.z, w[0], w[1], w[2]];
        }
        ChainPose {
            pos: hand.pos,
            rot: hand.rot,
            jac,
        }
    }
}

/// Damped-least-squares inverse kinematics of both hands' poses over the arm joints, batched over
/// environments: each arm's chain from the pelvis (upright, waist and legs at the default pose),
/// with its analytic Jacobian (the same kinematics as [`HandFk`], checked by the tests). Each
/// solve starts from the caller's previous solution, so a smoothly moving target needs one or
/// two iterations per policy step.
pub struct ArmIk {
    chains: [ArmChain; 2],
    limits: [[(f64, f64); ARM_DOF]; 2],
    /// Damped-least-squares iterations per solve.
    pub iterations: usize,
    /// Damping λ (m): bounds the step near singular configurations.
    pub damping: f64,
    /// Weight of the orientation error against the position error (m/rad).
    pub orientation_weight: f64,
}

/// The rotation vector (axis·angle) of a rotation matrix (the log map).
fn rotation_vector_of(r: &[[f64; 3]; 3]) -> [f64; 3] {
    let cos = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let s = angle.sin();
    if s.abs() < 1e-9 {
        // Near 0 the skew part is 2·ω; near π (not reached from a warm start) this is a fallback.
        return v.map(|x| 0.5 * x);
    }
    v.map(|x| x * angle / (2.0 * s))
}

/// Solves `(A + λ²I) x = b` for a symmetric positive semi-definite 6×6 `A` (Cholesky).
fn solve6(mut a: [[f64; 6]; 6], b: [f64; 6], lambda_sq: f64) -> [f64; 6] {
    for (i, row) in a.iter_mut().enumerate() {
        row[i] += lambda_sq;
    }
    let mut l = [[0.0; 6]; 6];
    for i in 0..6 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                l[i][i] = (a[i][i] - s).max(1e-12).sqrt();
            } else {
                l[i][j] = (a[i][j] - s) / l[j][j];
            }
        }
    }
    let mut y = [0.0; 6];
    for i in 0..6 {
        let s: f64 = (0..i).map(|k| l[i][k] * y[k]).sum();
        y[i] = (b[i] - s) / l[i][i];
    }
    let mut x = [0.0; 6];
    for i in (0..6).rev() {
        let s: f64 = (i + 1..6).map(|k| l[k][i] * x[k]).sum();
        x[i] = (y[i] - s) / l[i][i];
    }
    x
}

/// A hand pose target: position (m) and orientation (w, x, y, z), heading frame.
pub type HandPose = ([f64; 3], [f64; 4]);

impl ArmIk {
    /// The IK of `model`'s arms (`joints`, left then right) at its default pose `default_q`.
    pub fn new(
        model: &Model,
        default_q: &[f64],
        hand_frames: [usize; 2],
        joints: [[usize; ARM_DOF]; 2],
    ) -> Self {
        let chains =
            std::array::from_fn(|h| ArmChain::new(model, default_q, hand_frames[h], &joints[h]));
        let limits = joints.map(|arm| {
            arm.map(|j| {
                let jt = &model.joints[j];
                (jt.lower, jt.upper)
            })
        });
        Self {
            chains,
            limits,
            iterations: 2,
            damping: 0.05,
            orientation_weight: 0.1,
        }
    }

    /// Hand `h`'s chain from the pelvis (upright, at the heading frame's origin) and the hand
    /// frame's pose on its last body.
    pub fn chain(&self, h: usize) -> (Vec<IkChainLink>, Pose) {
        let c = &self.chains[h];
        let links = c
            .links
            .iter()
            .zip(&c.joints)
            .map(|((origin, axis, angle), &joint)| {
                let (arm_index, fixed_angle) = match angle {
                    LinkAngle::Arm(k) => (Some(*k), 0.0),
                    LinkAngle::Fixed(a) => (None, *a),
                };
                IkChainLink {
                    joint,
                    origin: *origin,
                    axis: *axis,
                    arm_index,
                    fixed_angle,
                    mass: 0.0,
                    com: [0.0; 3],
                }
            })
            .zip(&c.inertia)
            .map(|(link, inertia)| IkChainLink {
                mass: inertia.mass,
                com: inertia.com,
                ..link
            })
            .collect();
        (links, c.hand)
    }

    /// Hand `h`'s arm joint limits (rad), in IK variable order.
    pub fn limits(&self, h: usize) -> [(f64, f64); ARM_DOF] {
        self.limits[h]
    }

    /// Hand `h`'s position (m) and orientation (w, x, y, z) at arm joints `q` (heading frame,
    /// pelvis upright).
    pub fn hand_pose(&self, h: usize, q: &[f64; ARM_DOF]) -> HandPose {
        let p = self.chains[h].pose(q);
        (p.pos, quat_from_mat(&p.rot))
    }

    /// The torques (N·m) hand `h`'s arm joints must apply to hold the arm at `q` against gravity,
    /// the pelvis upright and the waist at its default pose (IK variable order). Divided by the
    /// joints' kp, they are the static sag a PD arm would show at `q` (see
    /// [`crate::env::EnvConfig::arm_gravity_comp`]).
    pub fn gravity_torques(&self, h: usize, q: &[f64; ARM_DOF]) -> [f64; ARM_DOF] {
        self.chains[h].gravity_torques(q)
    }

    /// Moves each environment's arm configuration `q[e]` towards the joint positions that put its
    /// hands at `targets[e]`, within the joint limits; returns each hand's position error (m)
    /// before the last iteration's step.
    pub fn solve(&self, targets: &[[HandPose; 2]], q: &mut [ArmQ]) -> Vec<[f64; 2]> {
        assert_eq!(targets.len(), q.len(), "one target pair per configuration");
        targets
            .iter()
            .zip(q.iter_mut())
            .map(|(t, qe)| {
                std::array::from_fn(|h| {
                    let mut err = 0.0;
                    for _ in 0..self.iterations {
                        err = self.iterate(h, &t[h], &mut qe[h]);
                    }
                    err
                })
            })
            .collect()
    }

    /// One damped-least-squares step of hand `h`; returns the position error before it.
    fn iterate(&self, h: usize, target: &HandPose, q: &mut [f64; ARM_DOF]) -> f64 {
        let p = self.chains[h].pose(q);
        // The rotation from the hand to the target, Rₜ · Rₕᵀ.
        let to_target = mat3(&quat_to_mat(target.1)) * mat3(&p.rot).transpose();
        let r = rotation_vector_of(&rows(to_target));
        let w = self.orientation_weight;
        let err = [
            target.0[0] - p.pos[0],
            target.0[1] - p.pos[1],
            target.0[2] - p.pos[2],
            w * r[0],
            w * r[1],
            w * r[2],
        ];
        let mut jac = p.jac;
        for col in &mut jac {
            for v in &mut col[3..] {
                *v *= w;
            }
        }
        // Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e
        let mut jjt = [[0.0; 6]; 6];
        for (a, row) in jjt.iter_mut().enumerate() {
            for (b, v) in row.iter_mut().enumerate() {
                *v = (0..ARM_DOF).map(|k| jac[k][a] * jac[k][b]).sum();
            }
        }
        let y = solve6(jjt, err, self.damping * self.damping);
        for k in 0..ARM_DOF {
            let dq: f64 = (0..6).map(|r| jac[k][r] * y[r]).sum();
            let (lo, hi) = self.limits[h][k];
            q[k] = (q[k] + dq).clamp(lo, hi);
        }
        norm([err[0], err[1], err[2]])
    }
}
