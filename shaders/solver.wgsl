// Contact, friction and joint-limit impulses of the step (ceer_sim::step's solve_constraints):
// projected Gauss–Seidel with a fixed number of sweeps on A = J M̃⁻¹ Jᵀ = Zᵀ D⁻¹ Z, Z = L⁻ᵀ Jᵀ,
// then v⁺ = v* + M̃⁻¹ Jᵀ λ. Needs contact.wgsl (rows, chains) and the factor in `mass`.
//
// The CPU forms the dense Delassus matrix A; here it is applied matrix-free: the sweep keeps
// u = Σⱼ zⱼ λⱼ (an nv-vector) so that (A λ)ᵢ = zᵢᵀ D⁻¹ u costs one pass over row i's chain and no
// rows × rows scratch is needed. The diagonal Aᵢᵢ, the projections, the row order and the final
// velocity update are the CPU's; only the rounding of the off-diagonal sums differs.

fn dinv(k: u32) -> f32 { return sget(OFF_DINV + k); }
fn u_k(k: u32) -> f32 { return sget(OFF_U + k); }
fn lam(i: u32) -> f32 { return sget(OFF_ROW_LAM + i); }
fn set_lam(i: u32, x: f32) { sset(OFF_ROW_LAM + i, x); }

// The unprojected Gauss–Seidel update of row i (chain of len entries loaded).
fn pgs_update(i: u32, len: u32) -> f32 {
    var a_lam = 0.0;
    for (var c = 0u; c < len; c++) {
        let k = g_chain[c];
        a_lam += z_at(i, c) * (dinv(k) * u_k(k));
    }
    let l = lam(i);
    let r = row_r(i);
    let residual = row_b(i) - a_lam - r * l;
    return l + residual / (sget(OFF_ROW_DIAG + i) + r);
}

// u += z_i · delta over row i's chain.
fn add_to_u(i: u32, len: u32, delta: f32) {
    if (delta == 0.0) {
        return;
    }
    for (var c = 0u; c < len; c++) {
        let k = g_chain[c];
        sset(OFF_U + k, u_k(k) + z_at(i, c) * delta);
    }
}

// Solves the rows from assemble_rows, updates v in OFF_V and writes the contact forces.
fn solve_constraints(rows: u32, mu: f32) {
    let nv = n_v();
    for (var k = 0u; k < nv; k++) {
        sset(OFF_DINV + k, 1.0 / mass(row_start(k)));
        sset(OFF_U + k, 0.0);
    }
    // Z = L⁻ᵀ Jᵀ row by row (the back-substitution stays on the chain), and Aᵢᵢ.
    for (var i = 0u; i < rows; i++) {
        let len = load_chain(row_body(i));
        for (var c = 0u; c < len; c++) {
            let k = g_chain[c];
            let rk = row_start(k);
            let zk = z_at(i, c);
            let n = row_len(k);
            for (var p = 1u; p < n; p++) {
                set_z(i, c + p, z_at(i, c + p) - mass(rk + p) * zk);
            }
        }
        var d = 0.0;
        for (var c = 0u; c < len; c++) {
            let z = z_at(i, c);
            d += z * z * dinv(g_chain[c]);
        }
        sset(OFF_ROW_DIAG + i, d);
        set_lam(i, 0.0);
    }
    let iterations = u32(cfg_at(CFG_ITERATIONS));
    for (var it = 0u; it < iterations; it++) {
        var i = 0u;
        while (i < rows) {
            let len = load_chain(row_body(i));
            if (row_kind(i) == ROW_TANGENT) {
                let normal = lam(i - 1u);
                let l1 = pgs_update(i, len);
                let l2 = pgs_update(i + 1u, len);
                let norm = sqrt(l1 * l1 + l2 * l2);
                let limit = mu * normal;
                let scale = select(1.0, limit / (norm + 1e-20), norm - limit > 0.0);
                let n1 = l1 * scale;
                let n2 = l2 * scale;
                add_to_u(i, len, n1 - lam(i));
                add_to_u(i + 1u, len, n2 - lam(i + 1u));
                set_lam(i, n1);
                set_lam(i + 1u, n2);
                i += 2u;
            } else {
                let l = max(pgs_update(i, len), 0.0);
                add_to_u(i, len, l - lam(i));
                set_lam(i, l);
                i += 1u;
            }
        }
    }
    // v⁺ = v* + L⁻¹ D⁻¹ (Z λ), Z λ accumulated afresh in row order as on the CPU.
    for (var k = 0u; k < nv; k++) {
        sset(OFF_DV + k, 0.0);
    }
    for (var i = 0u; i < rows; i++) {
        let len = load_chain(row_body(i));
        let l = lam(i);
        for (var c = 0u; c < len; c++) {
            let k = g_chain[c];
            sset(OFF_DV + k, sget(OFF_DV + k) + z_at(i, c) * l);
        }
    }
    for (var k = 0u; k < nv; k++) {
        let rk = row_start(k);
        var acc = sget(OFF_DV + k) * dinv(k);
        let n = row_len(k);
        for (var p = 1u; p < n; p++) {
            acc -= mass(rk + p) * sget(OFF_DV + m_col(rk + p));
        }
        sset(OFF_DV + k, acc);
        set_vel_k(k, vel_k(k) + acc);
    }
}

// Contact forces of the step (impulse / dt) into the output rows: normal (n_cand), tangential
// world (3·n_cand); zero for candidates without rows.
fn store_contact_forces(env: u32, rows: u32) {
    let s = params.stride;
    let nc = n_cand();
    for (var c = 0u; c < 4u * nc; c++) {
        outputs[c * s + env] = 0.0;
    }
    let inv_dt = cfg_at(CFG_INV_DT);
    let t1 = cfg3(CFG_T1);
    let t2 = cfg3(CFG_T2);
    for (var i = 0u; i < rows; i++) {
        let kind = row_kind(i);
        let c = row_cand(i);
        if (kind == ROW_NORMAL) {
            outputs[c * s + env] = lam(i) * inv_dt;
        } else if (kind == ROW_TANGENT) {
            let f = t1 * lam(i) + t2 * lam(i + 1u);
            outputs[(nc + 3u * c) * s + env] = f.x * inv_dt;
            outputs[(nc + 3u * c + 1u) * s + env] = f.y * inv_dt;
            outputs[(nc + 3u * c + 2u) * s + env] = f.z * inv_dt;
        }
    }
}
