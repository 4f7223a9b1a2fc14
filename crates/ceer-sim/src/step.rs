//! One physics step of one environment (or one lane group): implicit PD actuation, soft contact
//! with Coulomb friction against a ground plane, joint limits, and semi-implicit integration.
//!
//! # Model and equations
//! With generalised velocity `v` (base twist in the base frame, then joint rates), time step `h`:
//!
//! 1. **Implicit PD.** Each joint's actuator torque `τ = kp (q* − q) − kd q̇` is evaluated at the
//!    end of the step, `q ← q + h v⁺`, `q̇ ← v⁺`, which adds `h (kd + d) + h² kp` to the diagonal of
//!    the mass matrix (`d` = joint damping): `M̃ = M + diag(h kd + h² kp + h d)` and
//!    `M̃ (v* − v) = h [τ − C(q, v) + Jᵀ f_ext]` with `τ = kp (q* − q − h q̇) − (kd + d) q̇`.
//!    A joint whose predicted torque exceeds its effort limit gets the clipped torque as a constant
//!    and no implicit term for that step. **Velocity limits** (the URDF's `velocity`) act on the
//!    same bounds: once `|q̇|` exceeds the limit, the bound on the side that would speed the joint
//!    further drops to 0 ([`torque_bounds`]), so the motor can brake but not accelerate it; the
//!    joint can overshoot the limit by at most what one step's gravity and contact impulses add.
//! 2. **Soft contact.** Every collision primitive contributes contact candidates (sphere centre,
//!    capsule end spheres, box corners). A candidate with penetration `δ > 0` below the plane
//!    `n·x = h₀` gets a normal impulse `λₙ ≥ 0` from a spring-damper of stiffness `k` (N/m) and
//!    damping `c` (N·s/m) taken implicitly at the end of the step:
//!    `λₙ / h = k (δ − h vₙ⁺) − c vₙ⁺`, `vₙ⁺` the separating normal velocity after the step. As a
//!    regularised constraint this is `vₙ⁺ = v_ref − R λₙ` with `v_ref = k δ / (c + h k)` and
//!    `R = 1 / (h (c + h k))`. At rest `λₙ / h = k δ`: **the steady penetration is `δ = F / k`**
//!    for a normal load `F` per candidate.
//! 3. **Friction.** Two tangential impulses per contact with target velocity 0 and a small
//!    regularisation `R_t = ε R`, projected onto the disc `|λ_t| ≤ μ λₙ` (exact Coulomb cone;
//!    `μ` per environment).
//! 4. **Joint limits.** A joint whose predicted position `q + h v*` leaves `[lower, upper]` gets a
//!    one-sided velocity constraint that lands it on the limit.
//! 5. The impulses solve `(J M̃⁻¹ Jᵀ + R) λ = b` with projected Gauss–Seidel (a fixed number of
//!    sweeps, so the cost and the result are deterministic), `v⁺ = v* + M̃⁻¹ Jᵀ λ`, then
//!    `q ← q + h v⁺` for the joints, `p ← p + h R v⁺_lin`, and the quaternion is advanced by the
//!    body rate and renormalised.

use crate::dynamics::{self, BaseState, ExtWrench, Workspace};
use crate::model::{BaseKind, HasParams, Model, Shape};
use crate::scalar::Real;
use crate::spatial::{Sv, V3, Xform};

/// Contact and solver settings shared by all environments.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StepConfig {
    /// Physics time step (s).
    pub dt: f64,
    /// Contact stiffness per candidate point (N/m).
    pub contact_stiffness: f64,
    /// Contact damping per candidate point (N·s/m).
    pub contact_damping: f64,
    /// Tangential regularisation relative to the normal one (smaller = stiffer sticking).
    pub friction_regularization: f64,
    /// Projected Gauss–Seidel sweeps.
    pub solver_iterations: usize,
    /// Ground plane unit normal (world).
    pub ground_normal: [f64; 3],
    /// Ground plane offset: points with `n·x = offset` are on the plane.
    pub ground_offset: f64,
    /// Enforce joint position limits.
    pub joint_limits: bool,
}

impl Default for StepConfig {
    fn default() -> Self {
        Self {
            dt: 0.005,
            contact_stiffness: 2.0e4,
            contact_damping: 400.0,
            friction_regularization: 1e-3,
            solver_iterations: 30,
            ground_normal: [0.0, 0.0, 1.0],
            ground_offset: 0.0,
            joint_limits: true,
        }
    }
}

/// A point of a collision primitive that may touch the ground: a sphere of `radius` at `pos_body`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactCandidate {
    /// Body it is attached to.
    pub body: usize,
    /// Sphere centre in the body frame (m).
    pub pos_body: [f64; 3],
    /// Radius (m); 0 for box corners.
    pub radius: f64,
}

/// Contact candidates of every collision primitive of `model`.
pub fn contact_candidates(model: &Model) -> Vec<ContactCandidate> {
    let mut out = Vec::new();
    for g in &model.geoms {
        let mut push = |local: [f64; 3], radius: f64| {
            out.push(ContactCandidate {
                body: g.body,
                pos_body: g.pose.apply(local),
                radius,
            })
        };
        match g.shape {
            Shape::Sphere { radius } => push([0.0; 3], radius),
            Shape::Capsule {
                radius,
                half_length,
            } => {
                push([0.0, 0.0, -half_length], radius);
                push([0.0, 0.0, half_length], radius);
            }
            Shape::Box {
                half_extents: [x, y, z],
            } => {
                for sx in [-1.0, 1.0] {
                    for sy in [-1.0, 1.0] {
                        for sz in [-1.0, 1.0] {
                            push([sx * x, sy * y, sz * z], 0.0);
                        }
                    }
                }
            }
        }
    }
    out
}

/// What a constraint row acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowKind {
    /// Normal of contact candidate `c`.
    Normal(usize),
    /// First tangent of candidate `c` (the next row is the second tangent).
    Tangent(usize),
    /// Second tangent.
    Tangent2(usize),
    /// Lower limit of joint velocity index `k`.
    Lower(usize),
    /// Upper limit of joint velocity index `k`.
    Upper(usize),
}

/// Per-step inputs of one environment that are not state.
#[derive(Clone, Debug)]
pub struct StepInputs<'a, S> {
    /// Joint position targets.
    pub q_target: &'a [S],
    /// Proportional gains.
    pub kp: &'a [S],
    /// Derivative gains.
    pub kd: &'a [S],
    /// Armature added to each joint's diagonal on top of the model's (randomisation), kg·m².
    pub armature_extra: &'a [S],
    /// Extra joint torques (feed-forward).
    pub tau_ff: &'a [S],
    /// External wrenches per body.
    pub ext: &'a [ExtWrench<S>],
    /// Friction coefficient.
    pub friction: S,
}

/// Scratch of the step (allocated once per thread).
#[derive(Clone, Debug)]
pub struct StepScratch<S> {
    /// Dynamics workspace.
    pub ws: Workspace<S>,
    /// Generalised velocity.
    pub v: Vec<S>,
    /// Rows in use.
    pub kinds: Vec<RowKind>,
    /// Body each row acts on (its Jacobian's support is that body's ancestor chain).
    pub row_body: Vec<usize>,
    /// Ancestor-chain velocity indices of every row, concatenated (leaf to root).
    pub chain: Vec<usize>,
    /// Start of each row's chain in `chain`.
    pub chain_start: Vec<usize>,
    /// Inverse of the factor's diagonal.
    pub d_inv: Vec<S>,
    /// Velocity change accumulator.
    pub dv: Vec<S>,
    /// Jacobian rows (`rows × nv`).
    pub jac: Vec<S>,
    /// `M̃⁻¹ Jᵀ` columns (`rows × nv`).
    pub y: Vec<S>,
    /// Delassus matrix (`rows × rows`).
    pub a: Vec<S>,
    /// Right-hand side per row.
    pub b: Vec<S>,
    /// Regularisation per row.
    pub r: Vec<S>,
    /// 1 where the row is active in a lane, else 0.
    pub mask: Vec<S>,
    /// Impulses.
    pub lambda: Vec<S>,
    /// Contact normal impulse per candidate after the step (N·s), for reporting.
    pub normal_impulse: Vec<S>,
    /// Contact tangential impulse per candidate (world frame, N·s).
    pub tangent_impulse: Vec<V3<S>>,
    /// Penetration per candidate (m).
    pub depth: Vec<S>,
    /// Candidate contact point in world coordinates.
    pub point_world: Vec<V3<S>>,
}

impl<S: HasParams> StepScratch<S> {
    /// Scratch sized for `model` and its candidates.
    pub fn new(model: &Model, n_candidates: usize) -> Self {
        let nv = model.nv();
        let max_rows = 3 * n_candidates + model.n_joints();
        Self {
            ws: Workspace::new(model),
            v: vec![S::zero(); nv],
            kinds: Vec::with_capacity(max_rows),
            row_body: Vec::with_capacity(max_rows),
            chain: Vec::with_capacity(max_rows * nv),
            chain_start: Vec::with_capacity(max_rows + 1),
            d_inv: vec![S::zero(); nv],
            dv: vec![S::zero(); nv],
            jac: vec![S::zero(); max_rows * nv],
            y: vec![S::zero(); max_rows * nv],
            a: vec![S::zero(); max_rows * max_rows],
            b: vec![S::zero(); max_rows],
            r: vec![S::zero(); max_rows],
            mask: vec![S::zero(); max_rows],
            lambda: vec![S::zero(); max_rows],
            normal_impulse: vec![S::zero(); n_candidates],
            tangent_impulse: vec![V3::zero(); n_candidates],
            depth: vec![S::zero(); n_candidates],
            point_world: vec![V3::zero(); n_candidates],
        }
    }
}

/// Two unit tangents orthogonal to the unit normal `n` (the friction directions; the GPU
/// backend uploads the same pair).
pub fn tangents(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let helper = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t1 = cross(n, helper);
    let norm = (t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]).sqrt();
    let t1 = t1.map(|x| x / norm);
    (t1, cross(n, t1))
}

fn c3<S: Real>(v: [f64; 3]) -> V3<S> {
    V3::new(S::from_f64(v[0]), S::from_f64(v[1]), S::from_f64(v[2]))
}

/// Advances one environment (or lane group) by one step. `base`, `q` and `qd` are updated in
/// place. Needs nothing precomputed.
#[allow(clippy::too_many_arguments)]
pub fn step<S: HasParams>(
    model: &Model,
    cfg: &StepConfig,
    candidates: &[ContactCandidate],
    sc: &mut StepScratch<S>,
    base: &mut BaseState<S>,
    q: &mut [S],
    qd: &mut [S],
    inp: &StepInputs<'_, S>,
) {
    let h = S::from_f64(cfg.dt);
    let nv = model.nv();
    let nb0 = model.n_base_dofs();
    let nj = model.n_joints();
    // 1. Kinematics, explicit forces, implicit PD terms.
    dynamics::kinematics(model, &mut sc.ws, base, q);
    dynamics::external_wrenches(model, &mut sc.ws, inp.ext);
    let mut tau = [S::zero(); 64];
    let mut implicit = [S::zero(); 64];
    assert!(nj <= 64, "at most 64 joints");
    for j in 0..nj {
        let joint = &model.joints[j];
        let damping = S::from_f64(joint.damping);
        let pd = inp.kp[j] * (inp.q_target[j] - q[j] - h * qd[j]) - inp.kd[j] * qd[j];
        let effort = S::from_f64(joint.effort.min(1e30));
        let (lo, hi) = torque_bounds(qd[j], effort, S::from_f64(velocity_limit(joint)));
        let clipped = pd.max(lo).min(hi);
        // Inside the bounds the torque is implicit in q and q̇; saturated it is constant.
        let saturated = (pd - hi).max(S::zero()) + (lo - pd).max(S::zero());
        let imp = h * inp.kd[j] + h * h * inp.kp[j];
        implicit[j] =
            S::select_pos(saturated, S::zero(), imp) + h * damping + inp.armature_extra[j];
        tau[j] = clipped - damping * qd[j] + inp.tau_ff[j];
    }
    dynamics::bias_into_rhs(model, &mut sc.ws, base, qd, &tau[..nj]);
    dynamics::mass_matrix(model, &mut sc.ws);
    for j in 0..nj {
        let k = nb0 + j;
        sc.ws.mass[model.m_row_start[k]] += implicit[j];
    }
    dynamics::factorize(model, &mut sc.ws);
    dynamics::solve(model, &mut sc.ws);
    // v* = v + h M̃⁻¹ (…)
    if nb0 == 6 {
        let t = base.twist;
        let v0 = [t.lin.x, t.lin.y, t.lin.z, t.ang.x, t.ang.y, t.ang.z];
        for k in 0..6 {
            sc.v[k] = v0[k] + h * sc.ws.rhs[k];
        }
    }
    for j in 0..nj {
        sc.v[nb0 + j] = qd[j] + h * sc.ws.rhs[nb0 + j];
    }
    // 2.–4. Constraints.
    assemble_rows(model, cfg, candidates, sc, q, h);
    if !sc.kinds.is_empty() {
        solve_constraints(model, cfg, sc, inp.friction);
    }
    // 5. Integrate.
    qd[..nj].copy_from_slice(&sc.v[nb0..nb0 + nj]);
    for j in 0..nj {
        q[j] += h * qd[j];
    }
    if model.base == BaseKind::Floating {
        integrate_base(base, &sc.v[..6], &sc.ws.x_world[0], h);
    }
    let _ = nv;
}

/// A joint's velocity limit (rad/s); a missing or non-positive URDF value means none.
pub fn velocity_limit(joint: &crate::model::Joint) -> f64 {
    if joint.velocity.is_finite() && joint.velocity > 0.0 {
        joint.velocity
    } else {
        1e30
    }
}

/// The actuator's torque bounds at joint rate `qd`: `±effort`, except that past the velocity
/// limit the bound on the side that would speed the joint further is 0 (the motor's
/// torque–speed limit, simplified to a cut-off), so no torque drives a joint beyond it.
pub fn torque_bounds<S: Real>(qd: S, effort: S, vmax: S) -> (S, S) {
    let hi = S::select_pos(qd - vmax, S::zero(), effort);
    let lo = S::select_pos(-vmax - qd, S::zero(), -effort);
    (lo, hi)
}

fn integrate_base<S: Real>(base: &mut BaseState<S>, v: &[S], root: &Xform<S>, h: S) {
    let lin = V3::new(v[0], v[1], v[2]);
    let ang = V3::new(v[3], v[4], v[5]);
    base.twist = Sv { ang, lin };
    base.pos = base.pos.add(root.rot.mul_vec(lin).scale(h));
    // q ← normalize(q ⊗ (1, ω h / 2)): second-order accurate in the rotation angle per step.
    let [w, x, y, z] = base.quat;
    let half = S::from_f64(0.5) * h;
    let (a, b, c) = (ang.x * half, ang.y * half, ang.z * half);
    let nw = w - x * a - y * b - z * c;
    let nx = x + w * a + y * c - z * b;
    let ny = y + w * b + z * a - x * c;
    let nz = z + w * c + x * b - y * a;
    let inv = S::one() / (nw * nw + nx * nx + ny * ny + nz * nz).sqrt();
    base.quat = [nw * inv, nx * inv, ny * inv, nz * inv];
}

/// Builds the Jacobian row of a world direction `u` at world point `p` on `body` into `row`.
fn point_jacobian<S: HasParams>(
    model: &Model,
    ws: &Workspace<S>,
    body: usize,
    p: V3<S>,
    u: V3<S>,
    row: &mut [S],
) {
    for x in row.iter_mut() {
        *x = S::zero();
    }
    let origin = ws.x_world[0].pos;
    let r = p.sub(origin);
    let nb0 = model.n_base_dofs();
    let mut b = body;
    while b != 0 {
        let s = ws.subspace[b];
        row[nb0 + b - 1] = u.dot(s.lin) + s.ang.dot(r.cross(u));
        b = model.bodies[b].parent.unwrap_or(0);
    }
    if nb0 == 6 {
        let rot = &ws.x_world[0].rot;
        let lin = rot.tmul_vec(u);
        let ang = rot.tmul_vec(r.cross(u));
        row[..6].copy_from_slice(&[lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]);
    }
}

#[inline(always)]
fn dot<S: Real>(a: &[S], b: &[S]) -> S {
    let mut acc = S::zero();
    for (x, y) in a.iter().zip(b) {
        acc += *x * *y;
    }
    acc
}

fn assemble_rows<S: HasParams>(
    model: &Model,
    cfg: &StepConfig,
    candidates: &[ContactCandidate],
    sc: &mut StepScratch<S>,
    q: &[S],
    h: S,
) {
    let nv = model.nv();
    let nb0 = model.n_base_dofs();
    sc.kinds.clear();
    sc.row_body.clear();
    let n = c3::<S>(cfg.ground_normal);
    let (t1, t2) = tangents(cfg.ground_normal);
    let (t1, t2) = (c3::<S>(t1), c3::<S>(t2));
    let offset = S::from_f64(cfg.ground_offset);
    let k = cfg.contact_stiffness;
    let c = cfg.contact_damping;
    let v_ref_gain = S::from_f64(k / (c + cfg.dt * k));
    let r_normal = S::from_f64(1.0 / (cfg.dt * (c + cfg.dt * k)));
    let r_tangent = r_normal * S::from_f64(cfg.friction_regularization);
    for (ci, cand) in candidates.iter().enumerate() {
        let x = sc.ws.x_world[cand.body];
        let centre = x.apply_point(c3(cand.pos_body));
        let radius = S::from_f64(cand.radius);
        let depth = radius - (n.dot(centre) - offset);
        sc.depth[ci] = depth;
        sc.point_world[ci] = centre.sub(n.scale(radius));
        sc.normal_impulse[ci] = S::zero();
        sc.tangent_impulse[ci] = V3::zero();
        if !depth.any_pos() {
            continue;
        }
        let mask = S::select_pos(depth, S::one(), S::zero());
        let v_ref = v_ref_gain * depth.max(S::zero());
        for (kind, dir, target, reg) in [
            (RowKind::Normal(ci), n, v_ref, r_normal),
            (RowKind::Tangent(ci), t1, S::zero(), r_tangent),
            (RowKind::Tangent2(ci), t2, S::zero(), r_tangent),
        ] {
            let i = sc.kinds.len();
            let row = &mut sc.jac[i * nv..(i + 1) * nv];
            point_jacobian(model, &sc.ws, cand.body, sc.point_world[ci], dir, row);
            sc.b[i] = target - dot(row, &sc.v);
            sc.r[i] = reg;
            sc.mask[i] = mask;
            sc.kinds.push(kind);
            sc.row_body.push(cand.body);
        }
    }
    if cfg.joint_limits {
        let inv_h = S::one() / h;
        for (j, joint) in model.joints.iter().enumerate() {
            if !joint.lower.is_finite() {
                continue;
            }
            let kv = nb0 + j;
            let predicted = q[j] + h * sc.v[kv];
            let (lo, hi) = (S::from_f64(joint.lower), S::from_f64(joint.upper));
            for (kind, excess, sign, limit) in [
                (RowKind::Lower(kv), lo - predicted, S::one(), lo),
                (RowKind::Upper(kv), predicted - hi, -S::one(), hi),
            ] {
                if !excess.any_pos() {
                    continue;
                }
                let i = sc.kinds.len();
                let row = &mut sc.jac[i * nv..(i + 1) * nv];
                row.iter_mut().for_each(|x| *x = S::zero());
                row[kv] = sign;
                // Land on the limit: sign·v⁺ ≥ sign·(limit − q)/h.
                sc.b[i] = sign * (limit - q[j]) * inv_h - sign * sc.v[kv];
                sc.r[i] = S::from_f64(1e-6);
                sc.mask[i] = S::select_pos(excess, S::one(), S::zero());
                sc.kinds.push(kind);
                sc.row_body.push(j + 1);
            }
        }
    }
}

fn solve_constraints<S: HasParams>(
    model: &Model,
    cfg: &StepConfig,
    sc: &mut StepScratch<S>,
    mu: S,
) {
    let nv = model.nv();
    let rows = sc.kinds.len();
    // With M̃ = LᵀDL: A = J M̃⁻¹ Jᵀ = Zᵀ D⁻¹ Z for Z = L⁻ᵀ Jᵀ. Row i of Z is non-zero only on the
    // velocities of its body's ancestor chain (the back-substitution never leaves the chain), so
    // Z and A cost O(chain) instead of O(nv) per row, and no dense M̃⁻¹Jᵀ is formed.
    sc.chain.clear();
    sc.chain_start.clear();
    for i in 0..rows {
        sc.chain_start.push(sc.chain.len());
        let nb0 = model.n_base_dofs();
        let mut b = sc.row_body[i];
        while b != 0 {
            sc.chain.push(nb0 + b - 1);
            b = model.bodies[b].parent.unwrap_or(0);
        }
        sc.chain.extend((0..nb0).rev());
    }
    sc.chain_start.push(sc.chain.len());
    for k in 0..nv {
        sc.d_inv[k] = S::one() / sc.ws.mass[model.m_row_start[k]];
    }
    for i in 0..rows {
        let z = &mut sc.y[i * nv..(i + 1) * nv];
        z.copy_from_slice(&sc.jac[i * nv..(i + 1) * nv]);
        for &k in &sc.chain[sc.chain_start[i]..sc.chain_start[i + 1]] {
            let rk = model.m_row_start[k];
            let zk = z[k];
            for p in 1..model.m_row_len[k] {
                z[model.m_col[rk + p]] -= sc.ws.mass[rk + p] * zk;
            }
        }
    }
    for i in 0..rows {
        let chain_i = &sc.chain[sc.chain_start[i]..sc.chain_start[i + 1]];
        for j in 0..=i {
            let (zi, zj) = (&sc.y[i * nv..(i + 1) * nv], &sc.y[j * nv..(j + 1) * nv]);
            let mut v = S::zero();
            for &k in chain_i {
                v += zi[k] * zj[k] * sc.d_inv[k];
            }
            sc.a[i * rows + j] = v;
            sc.a[j * rows + i] = v;
        }
        sc.lambda[i] = S::zero();
    }
    let mut i;
    for _ in 0..cfg.solver_iterations {
        i = 0;
        while i < rows {
            match sc.kinds[i] {
                RowKind::Tangent(_) => {
                    let normal = sc.lambda[i - 1];
                    let l1 = pgs_update(sc, rows, i);
                    let l2 = pgs_update(sc, rows, i + 1);
                    let norm = (l1 * l1 + l2 * l2).sqrt();
                    let limit = mu * normal;
                    let scale =
                        S::select_pos(norm - limit, limit / (norm + S::from_f64(1e-20)), S::one());
                    sc.lambda[i] = l1 * scale * sc.mask[i];
                    sc.lambda[i + 1] = l2 * scale * sc.mask[i + 1];
                    i += 2;
                }
                _ => {
                    let l = pgs_update(sc, rows, i);
                    sc.lambda[i] = l.max(S::zero()) * sc.mask[i];
                    i += 1;
                }
            }
        }
    }
    // v⁺ = v* + M̃⁻¹Jᵀλ = v* + L⁻¹ D⁻¹ (Z λ): accumulate on the chains, then one forward solve.
    for w in sc.dv.iter_mut() {
        *w = S::zero();
    }
    for i in 0..rows {
        let l = sc.lambda[i];
        for &k in &sc.chain[sc.chain_start[i]..sc.chain_start[i + 1]] {
            sc.dv[k] += sc.y[i * nv + k] * l;
        }
    }
    for k in 0..nv {
        let rk = model.m_row_start[k];
        let mut acc = sc.dv[k] * sc.d_inv[k];
        for p in 1..model.m_row_len[k] {
            acc -= sc.ws.mass[rk + p] * sc.dv[model.m_col[rk + p]];
        }
        sc.dv[k] = acc;
        sc.v[k] += acc;
    }
    let (t1, t2) = tangents(cfg.ground_normal);
    for i in 0..rows {
        match sc.kinds[i] {
            RowKind::Normal(c) => sc.normal_impulse[c] = sc.lambda[i],
            RowKind::Tangent(c) => {
                sc.tangent_impulse[c] = c3::<S>(t1)
                    .scale(sc.lambda[i])
                    .add(c3::<S>(t2).scale(sc.lambda[i + 1]))
            }
            _ => {}
        }
    }
}

/// The unprojected Gauss–Seidel update of row `i`.
#[inline(always)]
fn pgs_update<S: Real>(sc: &StepScratch<S>, rows: usize, i: usize) -> S {
    let a_row = &sc.a[i * rows..(i + 1) * rows];
    let residual = sc.b[i] - dot(a_row, &sc.lambda[..rows]) - sc.r[i] * sc.lambda[i];
    sc.lambda[i] + residual / (a_row[i] + sc.r[i])
}
