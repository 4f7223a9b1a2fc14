// One physics step (ceer_sim::step::step), one thread per environment, fused into one kernel:
// kinematics, external wrenches, implicit PD, RNEA bias, CRBA + implicit diagonal, LᵀDL, v*,
// contact/limit rows, PGS, integration. Needs every other stage file. A policy step dispatches
// this kernel n times in one command buffer; the state stays on the device in between.

// Per-step input rows after tau and the external wrenches (host: sim.rs `InputRows`).
fn in_q_target() -> u32 { return n_joints() + 9u * n_bodies(); }
fn in_kp() -> u32 { return in_q_target() + n_joints(); }
fn in_kd() -> u32 { return in_q_target() + 2u * n_joints(); }
fn in_armature_scale() -> u32 { return in_q_target() + 3u * n_joints(); }
fn in_friction() -> u32 { return in_q_target() + 4u * n_joints(); }
fn in_payload_mass() -> u32 { return in_friction() + 1u; }
fn in_payload_pos() -> u32 { return in_friction() + 2u; }
// Centre-of-mass shift of slot k (3 rows each, body frame).
fn in_com_shift(k: u32) -> u32 { return in_payload_pos() + 3u + 3u * k; }
// Step settings: payload body, then one body per centre-of-mass shift slot (−1: none).
const CFG_PAYLOAD_BODY: u32 = 19u;
const CFG_COM_SHIFT_BODY: u32 = 20u;

fn finite(x: f32) -> bool { return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u; }

// ceer_sim::dynamics::point_mass.
fn point_mass(m: f32, p: vec3<f32>) -> Inertia {
    let x = p.x;
    let y = p.y;
    let z = p.z;
    return Inertia(
        m,
        p * m,
        Sym3(
            vec3<f32>(m * (y * y + z * z), m * (x * x + z * z), m * (x * x + y * y)),
            vec3<f32>(-(m * x * y), -(m * x * z), -(m * y * z)),
        ),
    );
}

// Implicit PD: joint torques into tau_j, the implicit diagonal terms into OFF_IMPL.
fn pd_terms(env: u32) {
    let h = cfg_at(CFG_H);
    let nj = n_joints();
    let nb0 = n_base();
    let qr = q_row();
    let qdr = qd_row();
    for (var j = 0u; j < nj; j++) {
        let q = st(qr + j, env);
        let qd = st(qdr + j, env);
        let kp = inp(in_kp() + j, env);
        let kd = inp(in_kd() + j, env);
        let damping = joint_f(j, 2u);
        let effort = joint_f(j, 3u);
        let vmax = joint_f(j, 4u);
        let pd = kp * (inp(in_q_target() + j, env) - q - h * qd) - kd * qd;
        // Past the velocity limit no torque speeds the joint further (ceer_sim::step::torque_bounds).
        let hi = select(effort, 0.0, qd - vmax > 0.0);
        let lo = select(-effort, 0.0, -vmax - qd > 0.0);
        let clipped = min(max(pd, lo), hi);
        // Inside the bounds the torque is implicit in q and q̇; saturated it is constant.
        let saturated = max(pd - hi, 0.0) + max(lo - pd, 0.0);
        let imp = h * kd + h * h * kp;
        let arm_extra = (inp(in_armature_scale() + j, env) - 1.0) * armature(nb0 + j);
        sset(OFF_IMPL + j, select(imp, 0.0, saturated > 0.0) + h * damping + arm_extra);
        set_tau_j(j, clipped - damping * qd + inp(j, env));
    }
}

// q ← q + h v⁺ for the joints; the base by its body twist, quaternion renormalised.
fn integrate(env: u32) {
    let h = cfg_at(CFG_H);
    let nj = n_joints();
    let nb0 = n_base();
    let qr = q_row();
    let qdr = qd_row();
    let s = params.stride;
    for (var j = 0u; j < nj; j++) {
        let qd = vel_k(nb0 + j);
        state[(qdr + j) * s + env] = qd;
        state[(qr + j) * s + env] = st(qr + j, env) + h * qd;
    }
    if (nb0 == 6u) {
        let lin = vec3<f32>(vel_k(0u), vel_k(1u), vel_k(2u));
        let ang = vec3<f32>(vel_k(3u), vel_k(4u), vel_k(5u));
        let root = x_world(0u);
        let pos = root.pos + m3_mul_vec(root.rot, lin) * h;
        let w = st(3u, env);
        let x = st(4u, env);
        let y = st(5u, env);
        let z = st(6u, env);
        let half = 0.5 * h;
        let a = ang.x * half;
        let b = ang.y * half;
        let c = ang.z * half;
        let nw = w - x * a - y * b - z * c;
        let nx = x + w * a + y * c - z * b;
        let ny = y + w * b + z * a - x * c;
        let nz = z + w * c + x * b - y * a;
        let inv = 1.0 / sqrt(nw * nw + nx * nx + ny * ny + nz * nz);
        let quat = vec4<f32>(nw * inv, nx * inv, ny * inv, nz * inv);
        for (var i = 0u; i < 3u; i++) {
            state[i * s + env] = pos[i];
            state[(7u + i) * s + env] = lin[i];
            state[(10u + i) * s + env] = ang[i];
        }
        for (var i = 0u; i < 4u; i++) {
            state[(3u + i) * s + env] = quat[i];
        }
    }
}

fn state_finite(env: u32) -> bool {
    var ok = true;
    let rows = 13u + 2u * n_joints();
    for (var r = 0u; r < rows; r++) {
        ok = ok && finite(st(r, env));
    }
    return ok;
}

// ceer_sim::dynamics::com_shift: what moving body b's centre of mass by `shift` adds to its
// inertia about the body origin (zero mass, first moment m·shift).
fn com_shift(b: u32, shift: vec3<f32>) -> Inertia {
    let base = body_inertia(b);
    let m = base.mass;
    var inv_m = 0.0;
    if (m > 0.0) {
        inv_m = 1.0 / m;
    }
    let com = base.h * inv_m;
    let moved = point_mass(m, com + shift);
    let old = point_mass(m, com);
    return Inertia(0.0, shift * m, Sym3(moved.rot.d - old.rot.d, moved.rot.o - old.rot.o));
}

// Payload and centre-of-mass shifts of this environment, when the step has them.
fn load_payload(env: u32) {
    let pb = cfg_at(CFG_PAYLOAD_BODY);
    if (pb >= 0.0) {
        g_payload_body = u32(pb);
        g_payload = point_mass(inp(in_payload_mass(), env), inp3(in_payload_pos(), env));
    }
    for (var k = 0u; k < MAX_COM_SHIFTS; k++) {
        let sb = cfg_at(CFG_COM_SHIFT_BODY + k);
        if (sb >= 0.0) {
            g_shift_body[k] = u32(sb);
            g_shift[k] = com_shift(u32(sb), inp3(in_com_shift(k), env));
        }
    }
}

// First half of the step: kinematics, implicit PD, M̃ = M + diag(implicit) factorised,
// v* = v + h M̃⁻¹ rhs, and the constraint rows. Returns the row count.
fn step_dynamics_and_rows(env: u32) -> u32 {
    load_payload(env);
    let h = cfg_at(CFG_H);
    let nb0 = n_base();
    let nj = n_joints();
    kinematics(env);
    pd_terms(env);
    bias_into_rhs(env);
    mass_matrix();
    for (var j = 0u; j < nj; j++) {
        let r = row_start(nb0 + j);
        set_mass(r, mass(r) + sget(OFF_IMPL + j));
    }
    factorize();
    solve();
    if (nb0 == 6u) {
        let lin = st3(7u, env);
        let ang = st3(10u, env);
        set_vel_k(0u, lin.x + h * rhs(0u));
        set_vel_k(1u, lin.y + h * rhs(1u));
        set_vel_k(2u, lin.z + h * rhs(2u));
        set_vel_k(3u, ang.x + h * rhs(3u));
        set_vel_k(4u, ang.y + h * rhs(4u));
        set_vel_k(5u, ang.z + h * rhs(5u));
    }
    let qdr = qd_row();
    for (var j = 0u; j < nj; j++) {
        set_vel_k(nb0 + j, st(qdr + j, env) + h * rhs(nb0 + j));
    }
    return assemble_rows(env);
}

// Second half: the impulses, contact forces, integration and the non-finite flag.
fn step_solve_and_integrate(env: u32, rows: u32) {
    if (rows > 0u) {
        solve_constraints(rows, inp(in_friction(), env));
    }
    store_contact_forces(env, rows);
    integrate(env);
    var bad = 0.0;
    if (!state_finite(env)) {
        bad = 1.0;
    }
    outputs[(4u * n_cand()) * params.stride + env] = bad;
}

// The fused step: one dispatch per physics step.
@compute @workgroup_size(WORKGROUP)
fn step_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    let rows = step_dynamics_and_rows(env);
    step_solve_and_integrate(env, rows);
}

// The split step, two dispatches per physics step (smaller kernels, for GPUs where register
// pressure of the fused one limits occupancy): dynamics + rows, the row count kept in scratch ...
@compute @workgroup_size(WORKGROUP)
fn step_rows_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    sset(OFF_N_ROWS, f32(step_dynamics_and_rows(env)));
}

// ... then the solve and the integration (scratch: factor, v*, rows, x_world of the root).
@compute @workgroup_size(WORKGROUP)
fn step_solve_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    step_solve_and_integrate(env, u32(sget(OFF_N_ROWS)));
}
