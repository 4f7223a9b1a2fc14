// Forward kinematics (ceer_sim::dynamics::kinematics), one thread per environment.
// Needs common.wgsl.

// `rot · R(axis, angle)`, with the cheap column mix for the coordinate axes.
fn rotate_about_axis(rot: M3, code: u32, axis: vec3<f32>, s: f32, c: f32) -> M3 {
    if (code == 0u) {
        return M3(
            vec3<f32>(rot.r0.x, c * rot.r0.y + s * rot.r0.z, c * rot.r0.z - s * rot.r0.y),
            vec3<f32>(rot.r1.x, c * rot.r1.y + s * rot.r1.z, c * rot.r1.z - s * rot.r1.y),
            vec3<f32>(rot.r2.x, c * rot.r2.y + s * rot.r2.z, c * rot.r2.z - s * rot.r2.y),
        );
    }
    if (code == 1u) {
        return M3(
            vec3<f32>(c * rot.r0.x - s * rot.r0.z, rot.r0.y, c * rot.r0.z + s * rot.r0.x),
            vec3<f32>(c * rot.r1.x - s * rot.r1.z, rot.r1.y, c * rot.r1.z + s * rot.r1.x),
            vec3<f32>(c * rot.r2.x - s * rot.r2.z, rot.r2.y, c * rot.r2.z + s * rot.r2.x),
        );
    }
    if (code == 2u) {
        return M3(
            vec3<f32>(c * rot.r0.x + s * rot.r0.y, c * rot.r0.y - s * rot.r0.x, rot.r0.z),
            vec3<f32>(c * rot.r1.x + s * rot.r1.y, c * rot.r1.y - s * rot.r1.x, rot.r1.z),
            vec3<f32>(c * rot.r2.x + s * rot.r2.y, c * rot.r2.y - s * rot.r2.x, rot.r2.z),
        );
    }
    return m3_mul_mat(rot, m3_axis_angle(axis, s, c));
}

// Every body's pose in its parent (x_local) and in the world (x_world), from the state buffer.
fn kinematics(env: u32) {
    let root = Xf(m3_from_quat(st(3u, env), st(4u, env), st(5u, env), st(6u, env)), st3(0u, env));
    set_x_local(0u, root);
    set_x_world(0u, root);
    let nb = n_bodies();
    let qr = q_row();
    for (var b = 1u; b < nb; b++) {
        let t_rot = tree_rot(b);
        let t_pos = tree_pos(b);
        let axis = axis_of(b);
        let qj = st(qr + b - 1u, env);
        var local: Xf;
        if (kind_of(b) == 0u) {
            let sc = sin_cos(qj);
            local = Xf(rotate_about_axis(t_rot, axis_code_of(b), axis, sc.x, sc.y), t_pos);
        } else {
            local = Xf(t_rot, t_pos + m3_mul_vec(t_rot, axis * qj));
        }
        set_x_local(b, local);
        set_x_world(b, xf_compose(x_world(parent_of(b)), local));
    }
}

// Writes x_world into the output rows body_pos_world (nb*3) and body_rot_world (nb*9).
fn store_poses(env: u32) {
    let nb = n_bodies();
    let s = params.stride;
    for (var b = 0u; b < nb; b++) {
        let x = x_world(b);
        outputs[(b * 3u) * s + env] = x.pos.x;
        outputs[(b * 3u + 1u) * s + env] = x.pos.y;
        outputs[(b * 3u + 2u) * s + env] = x.pos.z;
        let o = 3u * nb + b * 9u;
        outputs[(o + 0u) * s + env] = x.rot.r0.x;
        outputs[(o + 1u) * s + env] = x.rot.r0.y;
        outputs[(o + 2u) * s + env] = x.rot.r0.z;
        outputs[(o + 3u) * s + env] = x.rot.r1.x;
        outputs[(o + 4u) * s + env] = x.rot.r1.y;
        outputs[(o + 5u) * s + env] = x.rot.r1.z;
        outputs[(o + 6u) * s + env] = x.rot.r2.x;
        outputs[(o + 7u) * s + env] = x.rot.r2.y;
        outputs[(o + 8u) * s + env] = x.rot.r2.z;
    }
}

@compute @workgroup_size(WORKGROUP)
fn kinematics_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let env = gid.x + params.env_offset;
    if (env >= params.n_envs) {
        return;
    }
    g_env = env;
    g_col = gid.x;
    kinematics(env);
    store_poses(env);
}
