// Contact candidates, penetration and the constraint rows of the step (ceer_sim::step's
// assemble_rows and point_jacobian), one thread per environment. Needs common.wgsl,
// kinematics.wgsl and dynamics.wgsl (the CRBA's world-aligned joint subspaces).
//
// A row's Jacobian is non-zero only on its body's ancestor chain (leaf to root, then the base
// velocities 5..0), so rows are stored compacted onto that chain: position c of row i is
// velocity g_chain[c] after load_chain(row_body(i)).

// Step settings after the model tail (host: sim.rs `step_config_floats`).
const CFG_H: u32 = 0u;
const CFG_INV_H: u32 = 1u;
const CFG_V_REF_GAIN: u32 = 2u;
const CFG_R_NORMAL: u32 = 3u;
const CFG_R_TANGENT: u32 = 4u;
const CFG_OFFSET: u32 = 5u;
const CFG_INV_DT: u32 = 6u;
const CFG_ITERATIONS: u32 = 7u;
const CFG_JOINT_LIMITS: u32 = 8u;
const CFG_NORMAL: u32 = 9u;
const CFG_T1: u32 = 12u;
const CFG_T2: u32 = 15u;
const CFG_LIMIT_REG: u32 = 18u;

// Row kinds.
const ROW_NORMAL: u32 = 0u;
const ROW_TANGENT: u32 = 1u;
const ROW_TANGENT2: u32 = 2u;
const ROW_LIMIT: u32 = 3u;

fn n_cand() -> u32 { return model_u[5]; }
fn u_tail() -> u32 { return HDR + 3u * n_bodies() + 2u * n_v() + model_u[4]; }
fn cand_body(c: u32) -> u32 { return model_u[u_tail() + c]; }
fn joint_has_limit(j: u32) -> bool { return model_u[u_tail() + n_cand() + j] != 0u; }
fn cand_pos(c: u32) -> vec3<f32> { return mf3(model_f_tail() + 4u * c); }
fn cand_radius(c: u32) -> f32 { return model_f[model_f_tail() + 4u * c + 3u]; }
fn joint_f(j: u32, i: u32) -> f32 { return model_f[model_f_tail() + 4u * n_cand() + 5u * j + i]; }
fn cfg_at(i: u32) -> f32 { return model_f[model_f_tail() + 4u * n_cand() + 5u * n_joints() + i]; }
fn cfg3(i: u32) -> vec3<f32> { return vec3<f32>(cfg_at(i), cfg_at(i + 1u), cfg_at(i + 2u)); }

// Velocity indices of `body`'s ancestor chain (leaf to root, then base 5..0).
var<private> g_chain: array<u32, MAX_CHAIN>;

fn load_chain(body: u32) -> u32 {
    let nb0 = n_base();
    var b = body;
    var c = 0u;
    while (b != 0u) {
        g_chain[c] = nb0 + b - 1u;
        c++;
        b = parent_of(b);
    }
    for (var d = 0u; d < nb0; d++) {
        g_chain[c] = nb0 - 1u - d;
        c++;
    }
    return c;
}

fn vel_k(k: u32) -> f32 { return sget(OFF_V + k); }
fn set_vel_k(k: u32, x: f32) { sset(OFF_V + k, x); }
fn z_at(i: u32, c: u32) -> f32 { return sget(OFF_Z + i * MAX_CHAIN + c); }
fn set_z(i: u32, c: u32, x: f32) { sset(OFF_Z + i * MAX_CHAIN + c, x); }
fn row_body(i: u32) -> u32 { return u32(sget(OFF_ROW_BODY + i)); }
fn row_kind(i: u32) -> u32 { return u32(sget(OFF_ROW_KIND + i)); }
fn row_cand(i: u32) -> u32 { return u32(sget(OFF_ROW_CAND + i)); }
fn row_b(i: u32) -> f32 { return sget(OFF_ROW_B + i); }
fn row_r(i: u32) -> f32 { return sget(OFF_ROW_R + i); }

// Jacobian row (compacted) of the world direction u at world point p on `body` into row i.
// Needs the CRBA's subspaces (root-centred world axes).
fn point_jacobian(i: u32, body: u32, p: vec3<f32>, u: vec3<f32>) {
    let r = p - x_world(0u).pos;
    let ru = cr3(r, u);
    var b = body;
    var c = 0u;
    while (b != 0u) {
        let s = subspace(b);
        set_z(i, c, d3(u, s.lin) + d3(s.ang, ru));
        c++;
        b = parent_of(b);
    }
    if (n_base() == 6u) {
        let rot = x_world(0u).rot;
        let lin = m3_tmul_vec(rot, u);
        let ang = m3_tmul_vec(rot, ru);
        // Base velocity d sits at chain position c + 5 - d.
        set_z(i, c + 5u, lin.x);
        set_z(i, c + 4u, lin.y);
        set_z(i, c + 3u, lin.z);
        set_z(i, c + 2u, ang.x);
        set_z(i, c + 1u, ang.y);
        set_z(i, c, ang.z);
    }
}

// J_i · v over the chain loaded for row i (len entries), in ascending velocity order as the CPU's
// dense dot product.
fn row_dot_v(i: u32, len: u32) -> f32 {
    var acc = 0.0;
    for (var cc = len; cc > 0u; cc--) {
        let c = cc - 1u;
        acc += z_at(i, c) * vel_k(g_chain[c]);
    }
    return acc;
}

fn push_row(i: u32, body: u32, kind: u32, cand: u32, b: f32, r: f32) {
    sset(OFF_ROW_BODY + i, f32(body));
    sset(OFF_ROW_KIND + i, f32(kind));
    sset(OFF_ROW_CAND + i, f32(cand));
    sset(OFF_ROW_B + i, b);
    sset(OFF_ROW_R + i, r);
}

// Contact rows (normal, two tangents per penetrating candidate) and joint-limit rows, in the
// CPU's order; needs kinematics, CRBA subspaces and v* in OFF_V. Returns the row count.
fn assemble_rows(env: u32) -> u32 {
    let n = cfg3(CFG_NORMAL);
    let t1 = cfg3(CFG_T1);
    let t2 = cfg3(CFG_T2);
    let offset = cfg_at(CFG_OFFSET);
    let v_ref_gain = cfg_at(CFG_V_REF_GAIN);
    let r_normal = cfg_at(CFG_R_NORMAL);
    let r_tangent = cfg_at(CFG_R_TANGENT);
    var rows = 0u;
    let nc = n_cand();
    for (var ci = 0u; ci < nc; ci++) {
        let body = cand_body(ci);
        let centre = xf_apply_point(x_world(body), cand_pos(ci));
        let radius = cand_radius(ci);
        let depth = radius - (d3(n, centre) - offset);
        if (!(depth > 0.0)) {
            continue;
        }
        let point = centre - n * radius;
        let len = load_chain(body);
        let v_ref = v_ref_gain * max(depth, 0.0);
        point_jacobian(rows, body, point, n);
        push_row(rows, body, ROW_NORMAL, ci, v_ref - row_dot_v(rows, len), r_normal);
        rows++;
        point_jacobian(rows, body, point, t1);
        push_row(rows, body, ROW_TANGENT, ci, 0.0 - row_dot_v(rows, len), r_tangent);
        rows++;
        point_jacobian(rows, body, point, t2);
        push_row(rows, body, ROW_TANGENT2, ci, 0.0 - row_dot_v(rows, len), r_tangent);
        rows++;
    }
    if (cfg_at(CFG_JOINT_LIMITS) != 0.0) {
        let h = cfg_at(CFG_H);
        let inv_h = cfg_at(CFG_INV_H);
        let nb0 = n_base();
        let qr = q_row();
        let nj = n_joints();
        for (var j = 0u; j < nj; j++) {
            if (!joint_has_limit(j)) {
                continue;
            }
            let kv = nb0 + j;
            let qj = st(qr + j, env);
            let predicted = qj + h * vel_k(kv);
            let lo = joint_f(j, 0u);
            let hi = joint_f(j, 1u);
            for (var side = 0u; side < 2u; side++) {
                var excess = lo - predicted;
                var sign = 1.0;
                var limit = lo;
                if (side == 1u) {
                    excess = predicted - hi;
                    sign = -1.0;
                    limit = hi;
                }
                if (!(excess > 0.0)) {
                    continue;
                }
                let len = load_chain(j + 1u);
                set_z(rows, 0u, sign);
                for (var c = 1u; c < len; c++) {
                    set_z(rows, c, 0.0);
                }
                // Land on the limit: sign·v⁺ ≥ sign·(limit − q)/h.
                let b = sign * (limit - qj) * inv_h - sign * vel_k(kv);
                push_row(rows, j + 1u, ROW_LIMIT, 0u, b, cfg_at(CFG_LIMIT_REG));
                rows++;
            }
        }
    }
    return rows;
}

// World-aligned, root-centred joint subspaces only (the CRBA's, without the inertias).
fn joint_subspaces() {
    let origin = x_world(0u).pos;
    for (var b = 0u; b < n_bodies(); b++) {
        let xw = x_world(b);
        set_subspace(b, world_motion_subspace(b, Xf(xw.rot, xw.pos - origin)));
    }
}

// Contact stage on its own: per candidate the lowest point of its sphere (world), the
// penetration and that point's velocity J·v (world), as output rows point (3·n_cand), depth
// (n_cand), velocity (3·n_cand).
@compute @workgroup_size(WORKGROUP)
fn contacts_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    kinematics(env);
    joint_subspaces();
    let nb0 = n_base();
    if (nb0 == 6u) {
        let lin = st3(7u, env);
        let ang = st3(10u, env);
        set_vel_k(0u, lin.x);
        set_vel_k(1u, lin.y);
        set_vel_k(2u, lin.z);
        set_vel_k(3u, ang.x);
        set_vel_k(4u, ang.y);
        set_vel_k(5u, ang.z);
    }
    let nj = n_joints();
    for (var j = 0u; j < nj; j++) {
        set_vel_k(nb0 + j, st(qd_row() + j, env));
    }
    let n = cfg3(CFG_NORMAL);
    let offset = cfg_at(CFG_OFFSET);
    let nc = n_cand();
    let s = params.stride;
    for (var ci = 0u; ci < nc; ci++) {
        let body = cand_body(ci);
        let centre = xf_apply_point(x_world(body), cand_pos(ci));
        let radius = cand_radius(ci);
        let depth = radius - (d3(n, centre) - offset);
        let point = centre - n * radius;
        let len = load_chain(body);
        for (var a = 0u; a < 3u; a++) {
            var u = vec3<f32>(0.0);
            u[a] = 1.0;
            point_jacobian(0u, body, point, u);
            outputs[(3u * ci + a) * s + env] = point[a];
            outputs[(4u * nc + 3u * ci + a) * s + env] = row_dot_v(0u, len);
        }
        outputs[(3u * nc + ci) * s + env] = depth;
    }
}
