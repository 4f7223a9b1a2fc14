//! The static [`Model`]: the kinematic tree, inertias, joints, frames and collision geometry shared by
//! every environment (MuJoCo's `mjModel`), plus the same figures pre-converted to `f32` and `f64`
//! for the batched and the validation paths.

use crate::scalar::Real;

/// A rigid transform in `f64`: `x_parent = rot · x_child + pos`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation matrix, row-major.
    pub rot: [[f64; 3]; 3],
    /// Translation (m).
    pub pos: [f64; 3],
}

impl Pose {
    /// The identity.
    pub const IDENTITY: Pose = Pose {
        rot: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        pos: [0.0; 3],
    };

    /// A pose from URDF's `xyz` and `rpy` (fixed-axis roll, pitch, yaw: `R = Rz(y) Ry(p) Rx(r)`).
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        let rot = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ];
        Pose { rot, pos: xyz }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &Pose) -> Pose {
        let mut rot = [[0.0; 3]; 3];
        for (i, row) in rot.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.rot[i][k] * other.rot[k][j]).sum();
            }
        }
        Pose {
            rot,
            pos: self.apply(other.pos),
        }
    }

    /// Maps a point from child to parent coordinates.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let mut out = self.pos;
        for (i, o) in out.iter_mut().enumerate() {
            *o += (0..3).map(|k| self.rot[i][k] * p[k]).sum::<f64>();
        }
        out
    }

    /// Rotates a vector from child to parent coordinates.
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..3).map(|k| self.rot[i][k] * v[k]).sum();
        }
        out
    }
}

/// Kind of a one-degree-of-freedom joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis (URDF `revolute` or `continuous`).
    Revolute,
    /// Translation along the axis.
    Prismatic,
}

/// A moving joint between a body and its parent body.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The URDF joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Whether the URDF said `continuous` (no position limits).
    pub continuous: bool,
    /// Joint frame in the parent body's frame (fixed joints upstream already folded in).
    pub origin: Pose,
    /// Unit axis in the joint (child) frame.
    pub axis: [f64; 3],
    /// Position limits (rad or m); infinite when unlimited.
    pub lower: f64,
    /// Upper position limit.
    pub upper: f64,
    /// Effort limit (N·m or N); infinite when not given.
    pub effort: f64,
    /// Velocity limit (rad/s or m/s); infinite when not given.
    pub velocity: f64,
    /// Reflected rotor inertia added to the joint-space mass matrix diagonal (kg·m²).
    pub armature: f64,
    /// Viscous joint damping (N·m·s/rad), from URDF `<dynamics damping>`.
    pub damping: f64,
    /// Coulomb joint friction (N·m), from URDF `<dynamics friction>`.
    pub friction: f64,
}

/// Rigid-body inertia about the body's centre of mass, in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyInertia {
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass in the body frame (m).
    pub com: [f64; 3],
    /// Inertia about the centre of mass, body axes (xx, yy, zz, xy, xz, yz), kg·m².
    pub inertia: [f64; 6],
}

impl BodyInertia {
    /// Zero mass.
    pub const ZERO: BodyInertia = BodyInertia {
        mass: 0.0,
        com: [0.0; 3],
        inertia: [0.0; 6],
    };

    /// Inertia about the frame origin (xx, yy, zz, xy, xz, yz) by the parallel-axis theorem.
    pub fn about_origin(&self) -> [f64; 6] {
        let [x, y, z] = self.com;
        let m = self.mass;
        let i = self.inertia;
        [
            i[0] + m * (y * y + z * z),
            i[1] + m * (x * x + z * z),
            i[2] + m * (x * x + y * y),
            i[3] - m * x * y,
            i[4] - m * x * z,
            i[5] - m * y * z,
        ]
    }

    /// This inertia expressed in a parent frame, the body sitting at `pose` in it.
    pub fn transformed(&self, pose: &Pose) -> BodyInertia {
        let r = &pose.rot;
        let i = self.inertia;
        let full = [[i[0], i[3], i[4]], [i[3], i[1], i[5]], [i[4], i[5], i[2]]];
        let mut rot_i = [[0.0; 3]; 3];
        for a in 0..3 {
            for b in 0..3 {
                rot_i[a][b] = (0..3)
                    .flat_map(|k| (0..3).map(move |l| (k, l)))
                    .map(|(k, l)| r[a][k] * full[k][l] * r[b][l])
                    .sum();
            }
        }
        BodyInertia {
            mass: self.mass,
            com: pose.apply(self.com),
            inertia: [
                rot_i[0][0],
                rot_i[1][1],
                rot_i[2][2],
                rot_i[0][1],
                rot_i[0][2],
                rot_i[1][2],
            ],
        }
    }

    /// Sum of two inertias given in the same frame (centres of mass combined).
    pub fn combined(&self, other: &BodyInertia) -> BodyInertia {
        let m = self.mass + other.mass;
        if m <= 0.0 {
            return BodyInertia::ZERO;
        }
        let com: [f64; 3] =
            std::array::from_fn(|k| (self.mass * self.com[k] + other.mass * other.com[k]) / m);
        let shift = |b: &BodyInertia| {
            let d: [f64; 3] = std::array::from_fn(|k| b.com[k] - com[k]);
            let sq = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let i = b.inertia;
            [
                i[0] + b.mass * (sq - d[0] * d[0]),
                i[1] + b.mass * (sq - d[1] * d[1]),
                i[2] + b.mass * (sq - d[2] * d[2]),
                i[3] - b.mass * d[0] * d[1],
                i[4] - b.mass * d[0] * d[2],
                i[5] - b.mass * d[1] * d[2],
            ]
        };
        let (a, b) = (shift(self), shift(other));
        BodyInertia {
            mass: m,
            com,
            inertia: std::array::from_fn(|k| a[k] + b[k]),
        }
    }
}

/// A rigid body of the reduced tree: one moving joint (or the root) with every fixed-attached link
/// merged into it.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// The URDF link that carries the body frame.
    pub name: String,
    /// Parent body index; `None` for the root.
    pub parent: Option<usize>,
    /// Merged inertia in the body frame.
    pub inertia: BodyInertia,
}

/// A named frame rigidly attached to a body (every URDF link is one, merged or not).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The URDF link name.
    pub name: String,
    /// The body it is attached to.
    pub body: usize,
    /// Its pose in the body frame.
    pub pose: Pose,
}

/// Primitive collision shapes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A sphere of the given radius (m).
    Sphere {
        /// Radius (m).
        radius: f64,
    },
    /// A capsule along its local z axis: segment of half-length `half_length` plus radius.
    Capsule {
        /// Radius (m).
        radius: f64,
        /// Half the length of the inner segment (m).
        half_length: f64,
    },
    /// A box with half-extents along its local axes.
    Box {
        /// Half-extents (m).
        half_extents: [f64; 3],
    },
}

/// A collision primitive attached to a body.
#[derive(Clone, Debug, PartialEq)]
pub struct Geom {
    /// The URDF link it came from.
    pub link: String,
    /// The body it is attached to.
    pub body: usize,
    /// Its pose in the body frame.
    pub pose: Pose,
    /// Its shape.
    pub shape: Shape,
}

/// How the root body is attached to the world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BaseKind {
    /// A 6-DoF free joint (humanoids).
    #[default]
    Floating,
    /// Welded to the world at the base pose.
    Fixed,
}

/// Model parameters converted to one element type, laid out for the algorithms.
#[derive(Clone, Debug)]
pub struct Params<E> {
    /// Joint placement in the parent body frame, per body (index 0 unused for the root).
    pub tree_rot: Vec<[[E; 3]; 3]>,
    /// Joint placement translation, per body.
    pub tree_pos: Vec<[E; 3]>,
    /// Joint axis in the child frame, per body.
    pub axis: Vec<[E; 3]>,
    /// Body mass.
    pub mass: Vec<E>,
    /// First moment `m·c` in the body frame.
    pub h: Vec<[E; 3]>,
    /// Rotational inertia about the body origin (xx, yy, zz, xy, xz, yz).
    pub rot_inertia: Vec<[E; 6]>,
    /// Armature per generalised velocity (zero on the base).
    pub armature_dof: Vec<E>,
}

/// The static model shared by all environments.
#[derive(Clone, Debug)]
pub struct Model {
    /// Robot name from the URDF.
    pub name: String,
    /// Bodies in parent-before-child order; body 0 is the root.
    pub bodies: Vec<Body>,
    /// Moving joints; joint `j` moves body `j + 1`.
    pub joints: Vec<Joint>,
    /// Joint kinds, per body (index 0 unused).
    pub kinds: Vec<JointKind>,
    /// Per body: 0, 1, 2 when the joint axis is exactly +x, +y, +z (a cheaper rotation), else 3.
    pub axis_code: Vec<u8>,
    /// Named frames (one per URDF link).
    pub frames: Vec<Frame>,
    /// Collision primitives.
    pub geoms: Vec<Geom>,
    /// URDF collision elements that are not primitives (meshes), skipped: (link, reason).
    pub skipped_geoms: Vec<(String, String)>,
    /// Floating or fixed base.
    pub base: BaseKind,
    /// Gravity in the world frame (m/s²).
    pub gravity: [f64; 3],
    /// Parent generalised velocity index per velocity index (`usize::MAX` for none); the tree
    /// structure of the mass matrix.
    pub dof_parent: Vec<usize>,
    /// Start of each velocity's row in the sparse mass-matrix storage.
    pub m_row_start: Vec<usize>,
    /// Number of entries of each row (1 + the number of ancestor velocities).
    pub m_row_len: Vec<usize>,
    /// Column of each sparse entry: the row's own index, then its ancestors, nearest first.
    pub m_col: Vec<usize>,
    /// Parameters in `f64`.
    pub p64: Params<f64>,
    /// Parameters in `f32`.
    pub p32: Params<f32>,
}

/// Sentinel for "no parent".
pub const NONE: usize = usize::MAX;

impl Model {
    /// Number of bodies.
    pub fn n_bodies(&self) -> usize {
        self.bodies.len()
    }
    /// Number of moving joints.
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }
    /// Number of base velocities (6 floating, 0 fixed).
    pub fn n_base_dofs(&self) -> usize {
        match self.base {
            BaseKind::Floating => 6,
            BaseKind::Fixed => 0,
        }
    }
    /// Number of generalised velocities.
    pub fn nv(&self) -> usize {
        self.n_base_dofs() + self.n_joints()
    }
    /// Total number of entries of the sparse mass matrix.
    pub fn m_nnz(&self) -> usize {
        self.m_row_start
            .last()
            .map_or(0, |s| s + self.m_row_len[self.nv() - 1])
    }
    /// Total mass (kg).
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.inertia.mass).sum()
    }
    /// Index of a joint by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
    /// Index of a frame (any URDF link) by name.
    pub fn frame_index(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }
    /// Joint names in model order.
    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }
    /// Sets the gravity vector.
    pub fn set_gravity(&mut self, gravity: [f64; 3]) {
        self.gravity = gravity;
    }
    /// Sets every joint's armature to zero (for comparisons with models that have none).
    pub fn clear_armature(&mut self) {
        for j in &mut self.joints {
            j.armature = 0.0;
        }
        self.rebuild_params();
    }

    /// Recomputes the derived layout and typed parameters after editing bodies or joints.
    pub fn rebuild_params(&mut self) {
        let (dof_parent, m_row_start, m_row_len) = sparse_layout(self);
        self.m_col = (0..dof_parent.len())
            .flat_map(|k| {
                let parents = &dof_parent;
                std::iter::successors(Some(k), move |&a| {
                    let p = parents[a];
                    (p != NONE).then_some(p)
                })
            })
            .collect();
        self.dof_parent = dof_parent;
        self.m_row_start = m_row_start;
        self.m_row_len = m_row_len;
        self.axis_code = std::iter::once(3)
            .chain(self.joints.iter().map(|j| match j.axis {
                [1.0, 0.0, 0.0] => 0,
                [0.0, 1.0, 0.0] => 1,
                [0.0, 0.0, 1.0] => 2,
                _ => 3,
            }))
            .collect();
        self.kinds = std::iter::once(JointKind::Revolute)
            .chain(self.joints.iter().map(|j| j.kind))
            .collect();
        self.p64 = build_params(self, |x| x);
        self.p32 = build_params(self, |x| x as f32);
    }
}

/// Which typed parameter set a scalar type uses.
pub trait HasParams: Real {
    /// The model's parameters in this scalar's element type.
    fn params(model: &Model) -> &Params<Self::Elem>;
}
impl HasParams for f64 {
    fn params(model: &Model) -> &Params<f64> {
        &model.p64
    }
}
impl HasParams for f32 {
    fn params(model: &Model) -> &Params<f32> {
        &model.p32
    }
}
impl<const W: usize> HasParams for crate::scalar::Lanes<W> {
    fn params(model: &Model) -> &Params<f32> {
        &model.p32
    }
}

fn sparse_layout(model: &Model) -> (Vec<usize>, Vec<usize>, Vec<usize>) {
    let nb = model.n_base_dofs();
    let nv = model.nv();
    let mut dof_parent = vec![NONE; nv];
    for (k, p) in dof_parent.iter_mut().enumerate().take(nb).skip(1) {
        *p = k - 1;
    }
    for (j, _) in model.joints.iter().enumerate() {
        let body = j + 1;
        let parent_body = model.bodies[body]
            .parent
            .expect("non-root body has a parent");
        dof_parent[nb + j] = if parent_body == 0 {
            if nb > 0 { nb - 1 } else { NONE }
        } else {
            nb + parent_body - 1
        };
    }
    let mut starts = Vec::with_capacity(nv);
    let mut lens = Vec::with_capacity(nv);
    let mut next = 0;
    for k in 0..nv {
        let mut len = 1;
        let mut a = dof_parent[k];
        while a != NONE {
            len += 1;
            a = dof_parent[a];
        }
        starts.push(next);
        lens.push(len);
        next += len;
    }
    (dof_parent, starts, lens)
}

fn build_params<E: Copy>(model: &Model, conv: impl Fn(f64) -> E) -> Params<E> {
    let c3 = |v: [f64; 3]| v.map(&conv);
    let nb = model.n_bodies();
    let mut p = Params {
        tree_rot: Vec::with_capacity(nb),
        tree_pos: Vec::with_capacity(nb),
        axis: Vec::with_capacity(nb),
        mass: Vec::with_capacity(nb),
        h: Vec::with_capacity(nb),
        rot_inertia: Vec::with_capacity(nb),
        armature_dof: vec![conv(0.0); model.nv()],
    };
    for (b, body) in model.bodies.iter().enumerate() {
        let (origin, axis) = if b == 0 {
            (Pose::IDENTITY, [0.0, 0.0, 1.0])
        } else {
            let j = &model.joints[b - 1];
            (j.origin, j.axis)
        };
        p.tree_rot.push(origin.rot.map(c3));
        p.tree_pos.push(c3(origin.pos));
        p.axis.push(c3(axis));
        let i = &body.inertia;
        p.mass.push(conv(i.mass));
        p.h.push(c3(i.com.map(|c| c * i.mass)));
        p.rot_inertia.push(i.about_origin().map(&conv));
    }
    let n_base = model.n_base_dofs();
    for (j, joint) in model.joints.iter().enumerate() {
        p.armature_dof[n_base + j] = conv(joint.armature);
    }
    p
}
