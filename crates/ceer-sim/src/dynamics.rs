//! Kinematics and dynamics of one environment (or one lane vector of environments), generic over
//! the scalar: forward kinematics, RNEA, the composite-rigid-body mass matrix with its sparse
//! `LᵀDL` factorisation, and forward dynamics.
//!
//! Forward dynamics is `M(q) q̈ = τ − C(q, q̇) + Jᵀ f_ext`, with `C` from RNEA at `q̈ = 0` and `M`
//! from CRBA (plus armature on the diagonal), factorised as `M = LᵀDL` exploiting branch-induced
//! sparsity (Featherstone, RBDA §6.5). We chose CRBA + sparse factorisation over ABA because the
//! factor is what the stepping layer needs anyway: implicit joint damping/PD (`M + h·D + h²·K`),
//! and contact/constraint solves (`M⁻¹Jᵀ`, `J M⁻¹ Jᵀ`) reuse it at O(n·depth) per right-hand side,
//! which ABA cannot offer without one extra recursion per column. For the G1 (35 DoF, depth ≤ 16)
//! the cost is comparable to ABA.
//!
//! Generalised velocity of a floating base: the base twist in the base frame, ordered
//! `[v (3), ω (3)]` (as Pinocchio); its "acceleration" is the time derivative of that body-frame
//! twist, so the classical acceleration of the base origin is `v̇ + ω × v` (body frame).

use crate::model::{BaseKind, HasParams, JointKind, Model};
use crate::scalar::Real;
use crate::spatial::{Inertia, M3, Sv, Sym3, V3, Xform};

/// The base state of one environment.
#[derive(Clone, Copy, Debug)]
pub struct BaseState<S> {
    /// Base origin in the world (m).
    pub pos: V3<S>,
    /// Base orientation, unit quaternion (w, x, y, z).
    pub quat: [S; 4],
    /// Base twist in the base frame: `ang` = ω, `lin` = velocity of the base origin.
    pub twist: Sv<S>,
}

/// An external wrench on one body: a world-frame force applied at a point fixed in the body, plus
/// a world-frame torque.
#[derive(Clone, Copy, Debug)]
pub struct ExtWrench<S> {
    /// Force in the world frame (N).
    pub force_world: V3<S>,
    /// Application point in the body frame (m).
    pub point_body: V3<S>,
    /// Additional pure torque in the world frame (N·m).
    pub torque_world: V3<S>,
}

impl<S: Real> ExtWrench<S> {
    /// No wrench.
    pub fn zero() -> Self {
        Self {
            force_world: V3::zero(),
            point_body: V3::zero(),
            torque_world: V3::zero(),
        }
    }
}

/// Per-environment scratch and outputs of the algorithms (allocated once).
#[derive(Clone, Debug)]
pub struct Workspace<S> {
    /// Body pose in its parent body's frame (the root: in the world).
    pub x_local: Vec<Xform<S>>,
    /// Body pose in the world.
    pub x_world: Vec<Xform<S>>,
    /// Body spatial velocity in the body frame.
    pub vel: Vec<Sv<S>>,
    /// Body spatial acceleration (RNEA scratch).
    pub acc: Vec<Sv<S>>,
    /// Body force (RNEA scratch).
    pub force: Vec<Sv<S>>,
    /// Composite inertias (CRBA scratch).
    pub composite: Vec<Inertia<S>>,
    /// Joint motion subspaces in root-centred world axes (CRBA scratch).
    pub subspace: Vec<Sv<S>>,
    /// External wrench per body in the body frame.
    pub ext_body: Vec<Sv<S>>,
    /// Sparse mass matrix, then its `LᵀDL` factor.
    pub mass: Vec<S>,
    /// Right-hand side, then the solution `q̈`.
    pub rhs: Vec<S>,
    /// Per-environment additions to body inertias (domain randomisation): a payload point mass
    /// ([`point_mass`]) and centre-of-mass shifts ([`com_shift`]), each on one body; unused
    /// slots are `None`.
    pub extra_inertia: [Option<(usize, Inertia<S>)>; MAX_EXTRA_INERTIA],
}

/// Most per-environment inertia additions a step carries: the payload and
/// [`crate::batch::MAX_COM_SHIFTS`] centre-of-mass shifts.
pub const MAX_EXTRA_INERTIA: usize = 3;

impl<S: HasParams> Workspace<S> {
    /// A workspace sized for `model`.
    pub fn new(model: &Model) -> Self {
        let nb = model.n_bodies();
        Self {
            x_local: vec![Xform::identity(); nb],
            x_world: vec![Xform::identity(); nb],
            vel: vec![Sv::zero(); nb],
            acc: vec![Sv::zero(); nb],
            force: vec![Sv::zero(); nb],
            composite: vec![Inertia::zero(); nb],
            subspace: vec![Sv::zero(); nb],
            ext_body: vec![Sv::zero(); nb],
            mass: vec![S::zero(); model.m_nnz()],
            rhs: vec![S::zero(); model.nv()],
            extra_inertia: [None; MAX_EXTRA_INERTIA],
        }
    }
}

#[inline(always)]
fn body_inertia<S: HasParams>(model: &Model, ws: &Workspace<S>, b: usize) -> Inertia<S> {
    let p = S::params(model);
    let base = Inertia {
        mass: S::splat(p.mass[b]),
        h: V3::splat(p.h[b]),
        rot: Sym3 {
            e: p.rot_inertia[b].map(S::splat),
        },
    };
    ws.extra_inertia
        .iter()
        .flatten()
        .filter(|(body, _)| *body == b)
        .fold(base, |acc, (_, extra)| acc.add(extra))
}

/// What moving a body's centre of mass from `com` by `shift` (body frame) adds to its inertia
/// about the body origin, keeping its mass and its rotational inertia about the centre of mass:
/// `point_mass(m, com + shift) − point_mass(m, com)` (zero mass, first moment `m·shift`).
pub fn com_shift<S: Real>(mass: S, com: V3<S>, shift: V3<S>) -> Inertia<S> {
    let moved = point_mass(mass, com.add(shift));
    let old = point_mass(mass, com);
    let mut rot = moved.rot.e;
    for (r, o) in rot.iter_mut().zip(old.rot.e) {
        *r -= o;
    }
    Inertia {
        mass: S::zero(),
        h: shift.scale(mass),
        rot: Sym3 { e: rot },
    }
}

/// The inertia of a point mass `mass` at `pos` (body frame), about the body origin.
pub fn point_mass<S: Real>(mass: S, pos: V3<S>) -> Inertia<S> {
    let (x, y, z) = (pos.x, pos.y, pos.z);
    Inertia {
        mass,
        h: pos.scale(mass),
        rot: Sym3 {
            e: [
                mass * (y * y + z * z),
                mass * (x * x + z * z),
                mass * (x * x + y * y),
                -(mass * x * y),
                -(mass * x * z),
                -(mass * y * z),
            ],
        },
    }
}

/// Motion subspace of body `b`'s joint, times `rate`.
#[inline(always)]
fn joint_motion<S: HasParams>(model: &Model, b: usize, rate: S) -> Sv<S> {
    let axis = V3::splat(S::params(model).axis[b]).scale(rate);
    match model.kinds[b] {
        JointKind::Revolute => Sv {
            ang: axis,
            lin: V3::zero(),
        },
        JointKind::Prismatic => Sv {
            ang: V3::zero(),
            lin: axis,
        },
    }
}

/// `Sᵀ f` for body `b`'s joint.
#[inline(always)]
fn joint_project<S: HasParams>(model: &Model, b: usize, f: Sv<S>) -> S {
    let axis = V3::splat(S::params(model).axis[b]);
    match model.kinds[b] {
        JointKind::Revolute => axis.dot(f.ang),
        JointKind::Prismatic => axis.dot(f.lin),
    }
}

/// Forward kinematics: every body's pose in its parent and in the world.
pub fn kinematics<S: HasParams>(
    model: &Model,
    ws: &mut Workspace<S>,
    base: &BaseState<S>,
    q: &[S],
) {
    let p = S::params(model);
    let [w, x, y, z] = base.quat;
    let root = Xform {
        rot: M3::from_quat(w, x, y, z),
        pos: base.pos,
    };
    ws.x_local[0] = root;
    ws.x_world[0] = root;
    for b in 1..model.n_bodies() {
        let tree = Xform {
            rot: M3::splat(p.tree_rot[b]),
            pos: V3::splat(p.tree_pos[b]),
        };
        let axis = V3::splat(p.axis[b]);
        let qj = q[b - 1];
        let local = match model.kinds[b] {
            JointKind::Revolute => {
                let (s, c) = qj.sin_cos();
                Xform {
                    rot: rotate_about_axis(&tree.rot, model.axis_code[b], axis, s, c),
                    pos: tree.pos,
                }
            }
            JointKind::Prismatic => Xform {
                rot: tree.rot,
                pos: tree.pos.add(tree.rot.mul_vec(axis.scale(qj))),
            },
        };
        let parent = model.bodies[b].parent.unwrap_or(0);
        ws.x_local[b] = local;
        ws.x_world[b] = ws.x_world[parent].compose(&local);
    }
}

/// `rot · R(axis, angle)`, with a 12-operation path for the coordinate axes.
#[inline(always)]
fn rotate_about_axis<S: Real>(rot: &M3<S>, code: u8, axis: V3<S>, s: S, c: S) -> M3<S> {
    // Right-multiplying by a coordinate rotation mixes two columns of `rot`.
    let mix = |a: S, b: S| (c * a + s * b, c * b - s * a);
    let mut out = *rot;
    for r in out.r.iter_mut() {
        match code {
            0 => (r.y, r.z) = mix(r.y, r.z),
            1 => (r.z, r.x) = mix(r.z, r.x),
            2 => (r.x, r.y) = mix(r.x, r.y),
            _ => return rot.mul_mat(&M3::axis_angle(axis, s, c)),
        }
    }
    out
}

/// Body-frame external wrenches from world-frame force buffers (after [`kinematics`]).
pub fn external_wrenches<S: HasParams>(model: &Model, ws: &mut Workspace<S>, ext: &[ExtWrench<S>]) {
    for b in 0..model.n_bodies() {
        let e = &ext[b];
        let rot = &ws.x_world[b].rot;
        let f = rot.tmul_vec(e.force_world);
        let n = rot.tmul_vec(e.torque_world).add(e.point_body.cross(f));
        ws.ext_body[b] = Sv { ang: n, lin: f };
    }
}

/// Gravity as a spatial acceleration of the root body (Featherstone's trick: accelerate the base
/// upwards instead of pulling every body down).
#[inline(always)]
fn gravity_root_acc<S: HasParams>(model: &Model, ws: &Workspace<S>) -> Sv<S> {
    let g = V3::new(
        S::from_f64(model.gravity[0]),
        S::from_f64(model.gravity[1]),
        S::from_f64(model.gravity[2]),
    );
    Sv {
        ang: V3::zero(),
        lin: ws.x_world[0].rot.tmul_vec(g.neg()),
    }
}

/// Recursive Newton–Euler: generalised forces `M q̈ + C − Jᵀf_ext` (armature included) for given
/// `q̈`, written into `tau_out` (length nv; base first). Needs [`kinematics`] and
/// [`external_wrenches`] first.
pub fn rnea<S: HasParams>(
    model: &Model,
    ws: &mut Workspace<S>,
    base: &BaseState<S>,
    qd: &[S],
    qdd: &[S],
    tau_out: &mut [S],
) {
    let nb0 = model.n_base_dofs();
    let floating = model.base == BaseKind::Floating;
    let mut a0 = gravity_root_acc(model, ws);
    if floating {
        ws.vel[0] = base.twist;
        a0 = a0.add(Sv {
            lin: V3::new(qdd[0], qdd[1], qdd[2]),
            ang: V3::new(qdd[3], qdd[4], qdd[5]),
        });
    } else {
        ws.vel[0] = Sv::zero();
    }
    ws.acc[0] = a0;
    let i0 = body_inertia(model, ws, 0);
    ws.force[0] = body_force(&i0, ws.acc[0], ws.vel[0], ws.ext_body[0]);
    for b in 1..model.n_bodies() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        let x = ws.x_local[b];
        let vj = joint_motion(model, b, qd[b - 1]);
        let v = x.motion_to_child(ws.vel[parent]).add(vj);
        let a = x
            .motion_to_child(ws.acc[parent])
            .add(joint_motion(model, b, qdd[nb0 + b - 1]))
            .add(v.cross_motion(vj));
        ws.vel[b] = v;
        ws.acc[b] = a;
        ws.force[b] = body_force(&body_inertia(model, ws, b), a, v, ws.ext_body[b]);
    }
    let arm = &S::params(model).armature_dof;
    for b in (1..model.n_bodies()).rev() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        let k = nb0 + b - 1;
        tau_out[k] = joint_project(model, b, ws.force[b]) + S::splat(arm[k]) * qdd[k];
        let f_parent = ws.x_local[b].force_to_parent(ws.force[b]);
        ws.force[parent] = ws.force[parent].add(f_parent);
    }
    if floating {
        let f = ws.force[0];
        tau_out[..6].copy_from_slice(&[f.lin.x, f.lin.y, f.lin.z, f.ang.x, f.ang.y, f.ang.z]);
    }
}

#[inline(always)]
fn body_force<S: Real>(inertia: &Inertia<S>, acc: Sv<S>, vel: Sv<S>, ext: Sv<S>) -> Sv<S> {
    inertia
        .mul_motion(acc)
        .add(vel.cross_force(inertia.mul_motion(vel)))
        .sub(ext)
}

/// Body velocities only (after [`kinematics`]).
pub fn velocities<S: HasParams>(
    model: &Model,
    ws: &mut Workspace<S>,
    base: &BaseState<S>,
    qd: &[S],
) {
    ws.vel[0] = if model.base == BaseKind::Floating {
        base.twist
    } else {
        Sv::zero()
    };
    for b in 1..model.n_bodies() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        ws.vel[b] = ws.x_local[b]
            .motion_to_child(ws.vel[parent])
            .add(joint_motion(model, b, qd[b - 1]));
    }
}

/// Composite-rigid-body algorithm: the joint-space mass matrix (armature on the diagonal) into
/// `ws.mass` in the model's sparse row layout. Needs [`kinematics`].
///
/// Works in world-aligned coordinates centred at the root origin, so that each mass-matrix entry
/// `M_ij = S_jᵀ (I^c_i S_i)` is a single 6-D dot product with no force transform per ancestor;
/// centring at the root keeps lever arms small, which matters in `f32` far from the world origin.
pub fn mass_matrix<S: HasParams>(model: &Model, ws: &mut Workspace<S>) {
    let nb = model.n_bodies();
    let origin = ws.x_world[0].pos;
    for b in 0..nb {
        let x = Xform {
            rot: ws.x_world[b].rot,
            pos: ws.x_world[b].pos.sub(origin),
        };
        ws.composite[b] = body_inertia::<S>(model, ws, b).to_parent(&x);
        ws.subspace[b] = world_motion_subspace(model, b, &x);
    }
    for b in (1..nb).rev() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        let c = ws.composite[b];
        ws.composite[parent] = ws.composite[parent].add(&c);
    }
    // Joint motion subspaces in world coordinates (reusing the acceleration scratch).
    let nb0 = model.n_base_dofs();
    let arm = &S::params(model).armature_dof;
    // The root frame relative to the root-centred frame: a pure rotation.
    let root = Xform {
        rot: ws.x_world[0].rot,
        pos: V3::zero(),
    };
    for b in 1..nb {
        let k = nb0 + b - 1;
        let row = model.m_row_start[k];
        let s_b = ws.subspace[b];
        let f = ws.composite[b].mul_motion(s_b);
        ws.mass[row] = s_b.dot(f) + S::splat(arm[k]);
        let mut pos = row + 1;
        let mut j = model.bodies[b].parent.unwrap_or(0);
        while j != 0 {
            ws.mass[pos] = ws.subspace[j].dot(f);
            pos += 1;
            j = model.bodies[j].parent.unwrap_or(0);
        }
        if nb0 == 6 {
            // Base velocities are the body-frame twist: project the force into the base frame.
            // Ancestors of a joint on the base are base velocities 5, 4, …, 0 = ωz, ωy, ωx, vz, vy, vx.
            let fb = root.force_to_child(f);
            let vals = [fb.ang.z, fb.ang.y, fb.ang.x, fb.lin.z, fb.lin.y, fb.lin.x];
            ws.mass[pos..pos + 6].copy_from_slice(&vals);
        }
    }
    if nb0 == 6 {
        ws.composite[0] = ws.composite[0].to_parent(&root.inverse());
        write_base_block(model, ws);
    }
}

/// Joint motion subspace of body `b` as a motion vector in the frame `x_world` is given in.
#[inline(always)]
fn world_motion_subspace<S: HasParams>(model: &Model, b: usize, x_world: &Xform<S>) -> Sv<S> {
    let axis_world = x_world.rot.mul_vec(V3::splat(S::params(model).axis[b]));
    match model.kinds[b] {
        // Rotation about a line through the body origin p: v(0) = p × ω.
        JointKind::Revolute => Sv {
            ang: axis_world,
            lin: x_world.pos.cross(axis_world),
        },
        JointKind::Prismatic => Sv {
            ang: V3::zero(),
            lin: axis_world,
        },
    }
}

/// The base's 6×6 block `[[m·1, −[h]×], [[h]×, I]]` in rows `[diag, k−1, …, 0]`.
fn write_base_block<S: HasParams>(model: &Model, ws: &mut Workspace<S>) {
    let c = ws.composite[0];
    let (m, h, i) = (c.mass, c.h, c.rot.e);
    let z = S::zero();
    let rows: [&[S]; 6] = [
        &[m],
        &[m, z],
        &[m, z, z],
        &[i[0], h.y, -h.z, z],
        &[i[1], i[3], -h.x, z, h.z],
        &[i[2], i[5], i[4], z, h.x, -h.y],
    ];
    for (k, vals) in rows.iter().enumerate() {
        let start = model.m_row_start[k];
        ws.mass[start..start + vals.len()].copy_from_slice(vals);
    }
}

/// In-place sparse `LᵀDL` factorisation of `ws.mass` (D on the diagonal slots, L below).
pub fn factorize<S: HasParams>(model: &Model, ws: &mut Workspace<S>) {
    let m = &mut ws.mass;
    for k in (0..model.nv()).rev() {
        let rk = model.m_row_start[k];
        let len = model.m_row_len[k];
        let inv_d = S::one() / m[rk];
        for p in 1..len {
            let i = model.m_col[rk + p];
            let a = m[rk + p] * inv_d;
            let ri = model.m_row_start[i];
            for q in p..len {
                let v = m[rk + q] * a;
                m[ri + q - p] -= v;
            }
            m[rk + p] = a;
        }
    }
}

/// Solves `M x = ws.rhs` in place with the factor from [`factorize`].
pub fn solve<S: HasParams>(model: &Model, ws: &mut Workspace<S>) {
    solve_with(model, &ws.mass, &mut ws.rhs);
}

/// Solves `M x = b` in place (`x` holds `b` on entry) with a factor from [`factorize`].
pub fn solve_with<S: HasParams>(model: &Model, m: &[S], x: &mut [S]) {
    let nv = model.nv();
    for k in (0..nv).rev() {
        let rk = model.m_row_start[k];
        let xk = x[k];
        for p in 1..model.m_row_len[k] {
            let i = model.m_col[rk + p];
            x[i] -= m[rk + p] * xk;
        }
    }
    for k in 0..nv {
        x[k] = x[k] / m[model.m_row_start[k]];
    }
    for k in 0..nv {
        let rk = model.m_row_start[k];
        let mut acc = x[k];
        for p in 1..model.m_row_len[k] {
            acc -= m[rk + p] * x[model.m_col[rk + p]];
        }
        x[k] = acc;
    }
}

/// Forward dynamics: `q̈` (length nv, base first) into `ws.rhs`, given joint torques `tau`
/// (length n_joints) and external wrenches per body.
pub fn forward_dynamics<S: HasParams>(
    model: &Model,
    ws: &mut Workspace<S>,
    base: &BaseState<S>,
    q: &[S],
    qd: &[S],
    tau: &[S],
    ext: &[ExtWrench<S>],
) {
    kinematics(model, ws, base, q);
    external_wrenches(model, ws, ext);
    bias_into_rhs(model, ws, base, qd, tau);
    mass_matrix(model, ws);
    factorize(model, ws);
    solve(model, ws);
}

/// `ws.rhs = τ − C(q, q̇) + Jᵀ f_ext` (RNEA at zero acceleration, without a scratch vector).
pub fn bias_into_rhs<S: HasParams>(
    model: &Model,
    ws: &mut Workspace<S>,
    base: &BaseState<S>,
    qd: &[S],
    tau: &[S],
) {
    let nb0 = model.n_base_dofs();
    ws.vel[0] = if model.base == BaseKind::Floating {
        base.twist
    } else {
        Sv::zero()
    };
    ws.acc[0] = gravity_root_acc(model, ws);
    ws.force[0] = body_force(
        &body_inertia(model, ws, 0),
        ws.acc[0],
        ws.vel[0],
        ws.ext_body[0],
    );
    for b in 1..model.n_bodies() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        let x = ws.x_local[b];
        let vj = joint_motion(model, b, qd[b - 1]);
        let v = x.motion_to_child(ws.vel[parent]).add(vj);
        let a = x.motion_to_child(ws.acc[parent]).add(v.cross_motion(vj));
        ws.vel[b] = v;
        ws.acc[b] = a;
        ws.force[b] = body_force(&body_inertia(model, ws, b), a, v, ws.ext_body[b]);
    }
    for b in (1..model.n_bodies()).rev() {
        let parent = model.bodies[b].parent.unwrap_or(0);
        let k = nb0 + b - 1;
        ws.rhs[k] = tau[b - 1] - joint_project(model, b, ws.force[b]);
        let f_parent = ws.x_local[b].force_to_parent(ws.force[b]);
        ws.force[parent] = ws.force[parent].add(f_parent);
    }
    if nb0 == 6 {
        let f = ws.force[0];
        let c = [f.lin.x, f.lin.y, f.lin.z, f.ang.x, f.ang.y, f.ang.z];
        for (r, v) in ws.rhs[..6].iter_mut().zip(c) {
            *r = -v;
        }
    }
}
