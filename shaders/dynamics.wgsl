// Forward dynamics (ceer_sim::dynamics::forward_dynamics), one thread per environment:
// external wrenches, RNEA bias into the right-hand side, CRBA in root-centred world axes, sparse
// LᵀDL factorisation over the model's row layout, and the solve. Needs common.wgsl and
// kinematics.wgsl.


fn joint_motion(b: u32, rate: f32) -> Sv {
    let a = axis_of(b) * rate;
    if (kind_of(b) == 0u) {
        return Sv(a, vec3<f32>(0.0));
    }
    return Sv(vec3<f32>(0.0), a);
}

fn joint_project(b: u32, f: Sv) -> f32 {
    let a = axis_of(b);
    if (kind_of(b) == 0u) {
        return d3(a, f.ang);
    }
    return d3(a, f.lin);
}

// Body-frame external wrench on body b from the world-frame input rows (after kinematics).
fn ext_body(b: u32) -> Sv {
    let nb = n_bodies();
    let nj = n_joints();
    let fw = inp3(nj + b * 3u, g_env);
    let pb = inp3(nj + 3u * nb + b * 3u, g_env);
    let tw = inp3(nj + 6u * nb + b * 3u, g_env);
    let rot = x_world(b).rot;
    let f = m3_tmul_vec(rot, fw);
    let n = m3_tmul_vec(rot, tw) + cr3(pb, f);
    return Sv(n, f);
}

fn base_twist(env: u32) -> Sv {
    if (n_base() == 6u) {
        return Sv(st3(10u, env), st3(7u, env));
    }
    return sv_zero();
}

fn body_force(i: Inertia, a: Sv, v: Sv, ext: Sv) -> Sv {
    return sv_sub(sv_add(in_mul_motion(i, a), sv_cross_force(v, in_mul_motion(i, v))), ext);
}

// rhs = τ − C(q, q̇) + Jᵀ f_ext (RNEA at zero acceleration). Joint torques from tau_j.
fn bias_into_rhs(env: u32) {
    let nb = n_bodies();
    let nb0 = n_base();
    let qdr = qd_row();
    let v0 = base_twist(env);
    let a0 = Sv(vec3<f32>(0.0), m3_tmul_vec(x_world(0u).rot, -gravity()));
    set_vel(0u, v0);
    set_acc(0u, a0);
    set_force(0u, body_force(body_inertia_p(0u), a0, v0, ext_body(0u)));
    for (var b = 1u; b < nb; b++) {
        let p = parent_of(b);
        let x = x_local(b);
        let vj = joint_motion(b, st(qdr + b - 1u, env));
        let v = sv_add(xf_motion_to_child(x, vel(p)), vj);
        let a = sv_add(xf_motion_to_child(x, acc(p)), sv_cross_motion(v, vj));
        set_vel(b, v);
        set_acc(b, a);
        set_force(b, body_force(body_inertia_p(b), a, v, ext_body(b)));
    }
    for (var b = nb - 1u; b >= 1u; b--) {
        let p = parent_of(b);
        let k = nb0 + b - 1u;
        let fb = force(b);
        set_rhs(k, tau_j(b - 1u) - joint_project(b, fb));
        set_force(p, sv_add(force(p), xf_force_to_parent(x_local(b), fb)));
    }
    if (nb0 == 6u) {
        let f = force(0u);
        set_rhs(0u, -f.lin.x);
        set_rhs(1u, -f.lin.y);
        set_rhs(2u, -f.lin.z);
        set_rhs(3u, -f.ang.x);
        set_rhs(4u, -f.ang.y);
        set_rhs(5u, -f.ang.z);
    }
}

// Joint motion subspace of body b as a motion vector in the frame x is given in.
fn world_motion_subspace(b: u32, x: Xf) -> Sv {
    let aw = m3_mul_vec(x.rot, axis_of(b));
    if (kind_of(b) == 0u) {
        return Sv(aw, cr3(x.pos, aw));
    }
    return Sv(vec3<f32>(0.0), aw);
}

// CRBA: the sparse joint-space mass matrix (armature on the diagonal) into `mass`.
fn mass_matrix() {
    let nb = n_bodies();
    let nb0 = n_base();
    let origin = x_world(0u).pos;
    for (var b = 0u; b < nb; b++) {
        let xw = x_world(b);
        let x = Xf(xw.rot, xw.pos - origin);
        set_composite(b, in_to_parent(body_inertia_p(b), x));
        set_subspace(b, world_motion_subspace(b, x));
    }
    for (var b = nb - 1u; b >= 1u; b--) {
        let p = parent_of(b);
        set_composite(p, in_add(composite(p), composite(b)));
    }
    let root = Xf(x_world(0u).rot, vec3<f32>(0.0));
    for (var b = 1u; b < nb; b++) {
        let k = nb0 + b - 1u;
        let row = row_start(k);
        let s_b = subspace(b);
        let f = in_mul_motion(composite(b), s_b);
        set_mass(row, sv_dot(s_b, f) + armature(k));
        var pos = row + 1u;
        var j = parent_of(b);
        while (j != 0u) {
            set_mass(pos, sv_dot(subspace(j), f));
            pos++;
            j = parent_of(j);
        }
        if (nb0 == 6u) {
            let fb = xf_force_to_child(root, f);
            set_mass(pos, fb.ang.z);
            set_mass(pos + 1u, fb.ang.y);
            set_mass(pos + 2u, fb.ang.x);
            set_mass(pos + 3u, fb.lin.z);
            set_mass(pos + 4u, fb.lin.y);
            set_mass(pos + 5u, fb.lin.x);
        }
    }
    if (nb0 == 6u) {
        let c = in_to_parent(composite(0u), xf_inverse(root));
        set_composite(0u, c);
        let m = c.mass;
        let h = c.h;
        // Rows [diag, k-1, ..., 0] of the base block [[m·1, −[h]×], [[h]×, I]].
        set_mass(row_start(0u), m);
        let r1 = row_start(1u);
        set_mass(r1, m);
        set_mass(r1 + 1u, 0.0);
        let r2 = row_start(2u);
        set_mass(r2, m);
        set_mass(r2 + 1u, 0.0);
        set_mass(r2 + 2u, 0.0);
        let r3 = row_start(3u);
        set_mass(r3, c.rot.d.x);
        set_mass(r3 + 1u, h.y);
        set_mass(r3 + 2u, -h.z);
        set_mass(r3 + 3u, 0.0);
        let r4 = row_start(4u);
        set_mass(r4, c.rot.d.y);
        set_mass(r4 + 1u, c.rot.o.x);
        set_mass(r4 + 2u, -h.x);
        set_mass(r4 + 3u, 0.0);
        set_mass(r4 + 4u, h.z);
        let r5 = row_start(5u);
        set_mass(r5, c.rot.d.z);
        set_mass(r5 + 1u, c.rot.o.z);
        set_mass(r5 + 2u, c.rot.o.y);
        set_mass(r5 + 3u, 0.0);
        set_mass(r5 + 4u, h.x);
        set_mass(r5 + 5u, -h.y);
    }
}

// In-place sparse LᵀDL of `mass` (D on the diagonal slots, L below).
fn factorize() {
    let nv = n_v();
    for (var kk = nv; kk > 0u; kk--) {
        let k = kk - 1u;
        let rk = row_start(k);
        let len = row_len(k);
        let inv_d = 1.0 / mass(rk);
        for (var p = 1u; p < len; p++) {
            let i = m_col(rk + p);
            let a = mass(rk + p) * inv_d;
            let ri = row_start(i);
            for (var q = p; q < len; q++) {
                set_mass(ri + q - p, mass(ri + q - p) - mass(rk + q) * a);
            }
            set_mass(rk + p, a);
        }
    }
}

// Solves M x = rhs in place with the factor.
fn solve() {
    let nv = n_v();
    for (var kk = nv; kk > 0u; kk--) {
        let k = kk - 1u;
        let rk = row_start(k);
        let xk = rhs(k);
        for (var p = 1u; p < row_len(k); p++) {
            let i = m_col(rk + p);
            set_rhs(i, rhs(i) - mass(rk + p) * xk);
        }
    }
    for (var k = 0u; k < nv; k++) {
        set_rhs(k, rhs(k) / mass(row_start(k)));
    }
    for (var k = 0u; k < nv; k++) {
        let rk = row_start(k);
        var a = rhs(k);
        for (var p = 1u; p < row_len(k); p++) {
            a -= mass(rk + p) * rhs(m_col(rk + p));
        }
        set_rhs(k, a);
    }
}

@compute @workgroup_size(WORKGROUP)
fn forward_dynamics_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    let nj = n_joints();
    for (var j = 0u; j < nj; j++) {
        set_tau_j(j, inp(j, env));
    }
    kinematics(env);
    bias_into_rhs(env);
    mass_matrix();
    factorize();
    solve();
    let o = 12u * n_bodies();
    let nv = n_v();
    for (var k = 0u; k < nv; k++) {
        outputs[(o + k) * params.stride + env] = rhs(k);
    }
}
