// Shared bindings, model access and spatial algebra of the ceer-gpu kernels.
//
// Mirrors crates/ceer-sim/src/spatial.rs (Featherstone body-frame form) and the model's parameter
// layout. The host prepends compile-time array bounds (MAX_BODIES, MAX_NV, MAX_NNZ, ...) for the
// per-thread private scratch; loop bounds are read from the model header at run time.
//
// Batched buffers are struct-of-arrays, `buf[row * stride + env]`, as in ceer_sim::batch: one
// thread per environment, consecutive threads read consecutive floats.

struct Params {
    n_envs: u32,
    stride: u32,
    // First environment of this dispatch (large batches run in chunks that share the scratch).
    env_offset: u32,
    // Column count of the scratch buffer (the chunk width).
    scratch_stride: u32,
}

// Model parameters, f32. Per body b at b * BODY_F: tree_rot (9, row-major), tree_pos (3), axis (3),
// mass (1), h = m·c (3), rotational inertia about the origin (xx, yy, zz, xy, xz, yz) (6). Then
// armature per velocity (nv), gravity (3), then the step's tail: per contact candidate (sphere
// centre in the body frame (3), radius (1)), per joint (lower, upper, damping, effort) and the
// step settings (contact.wgsl, CFG_*; rewritten by the host when the StepConfig changes).
@group(0) @binding(0) var<storage, read> model_f: array<f32>;
// Model structure, u32: header [nb, nv, nb0, nj, nnz, n_cand, 0, 0], then parents (nb, root -> 0),
// kinds (nb, 0 revolute / 1 prismatic), axis codes (nb), m_row_start (nv), m_row_len (nv),
// m_col (nnz), then the step's tail: candidate bodies (n_cand), joint has-limit flags (nj).
@group(0) @binding(1) var<storage, read> model_u: array<u32>;
// State rows: base_pos (3), base_quat (4, w x y z), base_lin_vel_body (3), base_ang_vel_body (3),
// q (nj), qd (nj).
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
// Input rows: tau (nj), ext_force_world (nb*3), ext_point_body (nb*3), ext_torque_world (nb*3),
// then stage-specific rows (q_target, kp, kd, armature_scale (nj each), friction (1)).
@group(0) @binding(3) var<storage, read> inputs: array<f32>;
// Output rows: body_pos_world (nb*3), body_rot_world (nb*9), qdd (nv), then stage-specific rows.
@group(0) @binding(4) var<storage, read_write> outputs: array<f32>;
@group(0) @binding(5) var<uniform> params: Params;
// Per-environment scratch of the algorithms, slot-major `scratch[slot * stride + env]` (coalesced
// across threads; GPUs and software rasterisers alike handle it better than large private arrays
// indexed at run time). Slots: x_local (12/body), x_world (12/body), vel, acc, force, subspace
// (6/body each), composite inertia (10/body), sparse M (nnz), rhs (nv), joint torques (nj).
@group(0) @binding(6) var<storage, read_write> scratch: array<f32>;

const OFF_XL: u32 = 0u;
const OFF_XW: u32 = OFF_XL + 12u * MAX_BODIES;
const OFF_VEL: u32 = OFF_XW + 12u * MAX_BODIES;
const OFF_ACC: u32 = OFF_VEL + 6u * MAX_BODIES;
const OFF_FORCE: u32 = OFF_ACC + 6u * MAX_BODIES;
const OFF_SUB: u32 = OFF_FORCE + 6u * MAX_BODIES;
const OFF_COMP: u32 = OFF_SUB + 6u * MAX_BODIES;
const OFF_MASS: u32 = OFF_COMP + 10u * MAX_BODIES;
const OFF_RHS: u32 = OFF_MASS + MAX_NNZ;
const OFF_TAU: u32 = OFF_RHS + MAX_NV;
// Step-only slots (step.wgsl, contact.wgsl, solver.wgsl): implicit PD diagonal terms (nj),
// generalised velocity v (nv), D⁻¹ of the factor (nv), the PGS accumulator u = Σ zᵢ λᵢ (nv), the
// velocity change (nv); per constraint row: body, kind, candidate, b, R, A_ii, λ (MAX_ROWS each);
// then each row's Z = L⁻ᵀ Jᵀ compacted onto its body's ancestor chain (MAX_ROWS × MAX_CHAIN).
const OFF_IMPL: u32 = OFF_TAU + MAX_JOINTS;
const OFF_V: u32 = OFF_IMPL + MAX_JOINTS;
const OFF_DINV: u32 = OFF_V + MAX_NV;
const OFF_U: u32 = OFF_DINV + MAX_NV;
const OFF_DV: u32 = OFF_U + MAX_NV;
const OFF_ROW_BODY: u32 = OFF_DV + MAX_NV;
const OFF_ROW_KIND: u32 = OFF_ROW_BODY + MAX_ROWS;
const OFF_ROW_CAND: u32 = OFF_ROW_KIND + MAX_ROWS;
const OFF_ROW_B: u32 = OFF_ROW_CAND + MAX_ROWS;
const OFF_ROW_R: u32 = OFF_ROW_B + MAX_ROWS;
const OFF_ROW_DIAG: u32 = OFF_ROW_R + MAX_ROWS;
const OFF_ROW_LAM: u32 = OFF_ROW_DIAG + MAX_ROWS;
const OFF_Z: u32 = OFF_ROW_LAM + MAX_ROWS;
// Row count, kept between the two halves of the split step (step.wgsl).
const OFF_N_ROWS: u32 = OFF_Z + MAX_ROWS * MAX_CHAIN;
const SCRATCH_SLOTS: u32 = OFF_N_ROWS + 1u;

// The environment this thread works on and its scratch column (set once by the entry point).
var<private> g_env: u32;
var<private> g_col: u32;

fn si(slot: u32) -> u32 { return slot * params.scratch_stride + g_col; }
fn sget(slot: u32) -> f32 { return scratch[si(slot)]; }
fn sset(slot: u32, v: f32) { scratch[si(slot)] = v; }
fn sget3(slot: u32) -> vec3<f32> { return vec3<f32>(sget(slot), sget(slot + 1u), sget(slot + 2u)); }
fn sset3(slot: u32, v: vec3<f32>) {
    sset(slot, v.x);
    sset(slot + 1u, v.y);
    sset(slot + 2u, v.z);
}
fn xf_get(slot: u32) -> Xf { return Xf(M3(sget3(slot), sget3(slot + 3u), sget3(slot + 6u)), sget3(slot + 9u)); }
fn xf_set(slot: u32, x: Xf) {
    sset3(slot, x.rot.r0);
    sset3(slot + 3u, x.rot.r1);
    sset3(slot + 6u, x.rot.r2);
    sset3(slot + 9u, x.pos);
}
fn sv_get(slot: u32) -> Sv { return Sv(sget3(slot), sget3(slot + 3u)); }
fn sv_set(slot: u32, v: Sv) {
    sset3(slot, v.ang);
    sset3(slot + 3u, v.lin);
}
fn in_get(slot: u32) -> Inertia { return Inertia(sget(slot), sget3(slot + 1u), Sym3(sget3(slot + 4u), sget3(slot + 7u))); }
fn in_set(slot: u32, i: Inertia) {
    sset(slot, i.mass);
    sset3(slot + 1u, i.h);
    sset3(slot + 4u, i.rot.d);
    sset3(slot + 7u, i.rot.o);
}

fn x_local(b: u32) -> Xf { return xf_get(OFF_XL + 12u * b); }
fn set_x_local(b: u32, x: Xf) { xf_set(OFF_XL + 12u * b, x); }
fn x_world(b: u32) -> Xf { return xf_get(OFF_XW + 12u * b); }
fn set_x_world(b: u32, x: Xf) { xf_set(OFF_XW + 12u * b, x); }
fn vel(b: u32) -> Sv { return sv_get(OFF_VEL + 6u * b); }
fn set_vel(b: u32, v: Sv) { sv_set(OFF_VEL + 6u * b, v); }
fn acc(b: u32) -> Sv { return sv_get(OFF_ACC + 6u * b); }
fn set_acc(b: u32, v: Sv) { sv_set(OFF_ACC + 6u * b, v); }
fn force(b: u32) -> Sv { return sv_get(OFF_FORCE + 6u * b); }
fn set_force(b: u32, v: Sv) { sv_set(OFF_FORCE + 6u * b, v); }
fn subspace(b: u32) -> Sv { return sv_get(OFF_SUB + 6u * b); }
fn set_subspace(b: u32, v: Sv) { sv_set(OFF_SUB + 6u * b, v); }
fn composite(b: u32) -> Inertia { return in_get(OFF_COMP + 10u * b); }
fn set_composite(b: u32, i: Inertia) { in_set(OFF_COMP + 10u * b, i); }
fn mass(i: u32) -> f32 { return sget(OFF_MASS + i); }
fn set_mass(i: u32, v: f32) { sset(OFF_MASS + i, v); }
fn rhs(k: u32) -> f32 { return sget(OFF_RHS + k); }
fn set_rhs(k: u32, v: f32) { sset(OFF_RHS + k, v); }
fn tau_j(j: u32) -> f32 { return sget(OFF_TAU + j); }
fn set_tau_j(j: u32, v: f32) { sset(OFF_TAU + j, v); }

const BODY_F: u32 = 25u;
const HDR: u32 = 8u;

fn n_bodies() -> u32 { return model_u[0]; }
fn n_v() -> u32 { return model_u[1]; }
fn n_base() -> u32 { return model_u[2]; }
fn n_joints() -> u32 { return model_u[3]; }
fn parent_of(b: u32) -> u32 { return model_u[HDR + b]; }
fn kind_of(b: u32) -> u32 { return model_u[HDR + n_bodies() + b]; }
fn axis_code_of(b: u32) -> u32 { return model_u[HDR + 2u * n_bodies() + b]; }
fn row_start(k: u32) -> u32 { return model_u[HDR + 3u * n_bodies() + k]; }
fn row_len(k: u32) -> u32 { return model_u[HDR + 3u * n_bodies() + n_v() + k]; }
fn m_col(i: u32) -> u32 { return model_u[HDR + 3u * n_bodies() + 2u * n_v() + i]; }

fn mf3(o: u32) -> vec3<f32> { return vec3<f32>(model_f[o], model_f[o + 1u], model_f[o + 2u]); }
fn tree_rot(b: u32) -> M3 {
    let o = b * BODY_F;
    return M3(mf3(o), mf3(o + 3u), mf3(o + 6u));
}
fn tree_pos(b: u32) -> vec3<f32> { return mf3(b * BODY_F + 9u); }
fn axis_of(b: u32) -> vec3<f32> { return mf3(b * BODY_F + 12u); }
fn body_inertia(b: u32) -> Inertia {
    let o = b * BODY_F + 15u;
    return Inertia(model_f[o], mf3(o + 1u), Sym3(mf3(o + 4u), mf3(o + 7u)));
}
// The payload point mass of the step (ceer_sim::Data::payload_*), added to one body's inertia.
var<private> g_payload_body: u32 = 0xffffffffu;
var<private> g_payload: Inertia;
// Centre-of-mass shifts of the step (ceer_sim::Data::com_shift_*), one body per slot.
const MAX_COM_SHIFTS: u32 = 2u;
var<private> g_shift_body: array<u32, 2> = array<u32, 2>(0xffffffffu, 0xffffffffu);
var<private> g_shift: array<Inertia, 2>;
// Body inertia with this environment's payload and centre-of-mass shifts (the step; other
// stages leave them off).
fn body_inertia_p(b: u32) -> Inertia {
    var i = body_inertia(b);
    if (b == g_payload_body) {
        i = in_add(i, g_payload);
    }
    for (var k = 0u; k < MAX_COM_SHIFTS; k++) {
        if (b == g_shift_body[k]) {
            i = in_add(i, g_shift[k]);
        }
    }
    return i;
}
fn armature(k: u32) -> f32 { return model_f[n_bodies() * BODY_F + k]; }
fn gravity() -> vec3<f32> { return mf3(n_bodies() * BODY_F + n_v()); }
// First float after the common model parameters.
fn model_f_tail() -> u32 { return n_bodies() * BODY_F + n_v() + 3u; }

fn st(row: u32, env: u32) -> f32 { return state[row * params.stride + env]; }
fn inp(row: u32, env: u32) -> f32 { return inputs[row * params.stride + env]; }
fn st3(row: u32, env: u32) -> vec3<f32> {
    return vec3<f32>(st(row, env), st(row + 1u, env), st(row + 2u, env));
}
fn inp3(row: u32, env: u32) -> vec3<f32> {
    return vec3<f32>(inp(row, env), inp(row + 1u, env), inp(row + 2u, env));
}
fn q_row() -> u32 { return 13u; }
fn qd_row() -> u32 { return 13u + n_joints(); }

// ---------------------------------------------------------------------------------------------
// Spatial algebra (spatial.rs).

struct M3 { r0: vec3<f32>, r1: vec3<f32>, r2: vec3<f32> }
struct Xf { rot: M3, pos: vec3<f32> }
struct Sv { ang: vec3<f32>, lin: vec3<f32> }
// Symmetric 3×3: d = (xx, yy, zz), o = (xy, xz, yz).
struct Sym3 { d: vec3<f32>, o: vec3<f32> }
struct Inertia { mass: f32, h: vec3<f32>, rot: Sym3 }

fn d3(a: vec3<f32>, b: vec3<f32>) -> f32 { return a.x * b.x + a.y * b.y + a.z * b.z; }
fn cr3(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

fn m3_identity() -> M3 {
    return M3(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
}
fn m3_mul_vec(m: M3, v: vec3<f32>) -> vec3<f32> { return vec3<f32>(d3(m.r0, v), d3(m.r1, v), d3(m.r2, v)); }
fn m3_tmul_vec(m: M3, v: vec3<f32>) -> vec3<f32> { return m.r0 * v.x + m.r1 * v.y + m.r2 * v.z; }
fn m3_mul_mat(a: M3, b: M3) -> M3 { return M3(m3_tmul_vec(b, a.r0), m3_tmul_vec(b, a.r1), m3_tmul_vec(b, a.r2)); }
fn m3_transpose(m: M3) -> M3 {
    return M3(vec3<f32>(m.r0.x, m.r1.x, m.r2.x), vec3<f32>(m.r0.y, m.r1.y, m.r2.y), vec3<f32>(m.r0.z, m.r1.z, m.r2.z));
}
fn m3_axis_angle(a: vec3<f32>, s: f32, c: f32) -> M3 {
    let t = 1.0 - c;
    return M3(
        vec3<f32>(t * a.x * a.x + c, t * a.x * a.y - s * a.z, t * a.x * a.z + s * a.y),
        vec3<f32>(t * a.x * a.y + s * a.z, t * a.y * a.y + c, t * a.y * a.z - s * a.x),
        vec3<f32>(t * a.x * a.z - s * a.y, t * a.y * a.z + s * a.x, t * a.z * a.z + c),
    );
}
fn m3_from_quat(w: f32, x: f32, y: f32, z: f32) -> M3 {
    return M3(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        vec3<f32>(2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        vec3<f32>(2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn xf_compose(a: Xf, b: Xf) -> Xf { return Xf(m3_mul_mat(a.rot, b.rot), a.pos + m3_mul_vec(a.rot, b.pos)); }
fn xf_apply_point(x: Xf, p: vec3<f32>) -> vec3<f32> { return x.pos + m3_mul_vec(x.rot, p); }
fn xf_motion_to_child(x: Xf, m: Sv) -> Sv {
    return Sv(m3_tmul_vec(x.rot, m.ang), m3_tmul_vec(x.rot, m.lin + cr3(m.ang, x.pos)));
}
fn xf_force_to_child(x: Xf, f: Sv) -> Sv {
    return Sv(m3_tmul_vec(x.rot, f.ang - cr3(x.pos, f.lin)), m3_tmul_vec(x.rot, f.lin));
}
fn xf_force_to_parent(x: Xf, f: Sv) -> Sv {
    let lin = m3_mul_vec(x.rot, f.lin);
    return Sv(m3_mul_vec(x.rot, f.ang) + cr3(x.pos, lin), lin);
}
fn xf_inverse(x: Xf) -> Xf {
    let rot = m3_transpose(x.rot);
    return Xf(rot, -m3_mul_vec(rot, x.pos));
}

fn sv_zero() -> Sv { return Sv(vec3<f32>(0.0), vec3<f32>(0.0)); }
fn sv_add(a: Sv, b: Sv) -> Sv { return Sv(a.ang + b.ang, a.lin + b.lin); }
fn sv_sub(a: Sv, b: Sv) -> Sv { return Sv(a.ang - b.ang, a.lin - b.lin); }
fn sv_dot(a: Sv, f: Sv) -> f32 { return d3(a.ang, f.ang) + d3(a.lin, f.lin); }
fn sv_cross_motion(s: Sv, m: Sv) -> Sv { return Sv(cr3(s.ang, m.ang), cr3(s.ang, m.lin) + cr3(s.lin, m.ang)); }
fn sv_cross_force(s: Sv, f: Sv) -> Sv { return Sv(cr3(s.ang, f.ang) + cr3(s.lin, f.lin), cr3(s.ang, f.lin)); }

fn sym_mul_vec(s: Sym3, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(
        s.d.x * v.x + s.o.x * v.y + s.o.y * v.z,
        s.o.x * v.x + s.d.y * v.y + s.o.z * v.z,
        s.o.y * v.x + s.o.z * v.y + s.d.z * v.z,
    );
}
fn sym_add(a: Sym3, b: Sym3) -> Sym3 { return Sym3(a.d + b.d, a.o + b.o); }
fn sym_rotate(s: Sym3, r: M3) -> Sym3 {
    let a0 = sym_mul_vec(s, r.r0);
    let a1 = sym_mul_vec(s, r.r1);
    let a2 = sym_mul_vec(s, r.r2);
    return Sym3(vec3<f32>(d3(r.r0, a0), d3(r.r1, a1), d3(r.r2, a2)), vec3<f32>(d3(r.r1, a0), d3(r.r2, a0), d3(r.r2, a1)));
}
fn sym_cross(a: vec3<f32>, b: vec3<f32>) -> Sym3 {
    let d = d3(a, b);
    return Sym3(
        vec3<f32>(2.0 * (d - a.x * b.x), 2.0 * (d - a.y * b.y), 2.0 * (d - a.z * b.z)),
        vec3<f32>(-(a.x * b.y + a.y * b.x), -(a.x * b.z + a.z * b.x), -(a.y * b.z + a.z * b.y)),
    );
}
fn sym_half_scaled(s: Sym3, k: f32) -> Sym3 {
    let h = k * 0.5;
    return Sym3(s.d * h, s.o * h);
}

fn in_zero() -> Inertia { return Inertia(0.0, vec3<f32>(0.0), Sym3(vec3<f32>(0.0), vec3<f32>(0.0))); }
fn in_mul_motion(i: Inertia, v: Sv) -> Sv {
    return Sv(sym_mul_vec(i.rot, v.ang) + cr3(i.h, v.lin), v.lin * i.mass - cr3(i.h, v.ang));
}
fn in_add(a: Inertia, b: Inertia) -> Inertia { return Inertia(a.mass + b.mass, a.h + b.h, sym_add(a.rot, b.rot)); }
fn in_to_parent(i: Inertia, x: Xf) -> Inertia {
    let h_rot = m3_mul_vec(x.rot, i.h);
    let p = x.pos;
    let rot = sym_add(sym_add(sym_rotate(i.rot, x.rot), sym_cross(h_rot, p)), sym_half_scaled(sym_cross(p, p), i.mass));
    return Inertia(i.mass, h_rot + p * i.mass, rot);
}

// Branch-free sine and cosine, the same Cephes polynomials and Cody–Waite reduction as
// ceer_sim::scalar::sin_cos_f32 (WGSL's round() is round-half-to-even, like round_ties_even).
fn sin_cos(x: f32) -> vec2<f32> {
    let j = round(x * 0.63661977);
    let r = ((x - j * 1.5703125) - j * 4.837513e-4) - j * 7.54979e-8;
    let r2 = r * r;
    let s = r + r * r2 * (-1.6666655e-1 + r2 * (8.332161e-3 + r2 * -1.9515296e-4));
    let c = 1.0 - 0.5 * r2 + r2 * r2 * (4.1666646e-2 + r2 * (-1.3887316e-3 + r2 * 2.4433157e-5));
    let quadrant = i32(j) & 3;
    var sv = s;
    var cv = c;
    if ((quadrant & 1) != 0) {
        sv = c;
        cv = s;
    }
    var sn = sv;
    if ((quadrant & 2) != 0) {
        sn = -sv;
    }
    var cs = cv;
    if (((quadrant + 1) & 2) != 0) {
        cs = -cv;
    }
    return vec2<f32>(sn, cs);
}
