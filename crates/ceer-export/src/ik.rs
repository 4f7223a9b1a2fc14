//! The arm feed-forward's IK rebuilt from the manifest alone ([`ArmFeedforward`]): what a
//! robot-side program does, written here independently of `ceer-env`'s solver (other
//! arithmetic: Rodrigues rotations, Gaussian elimination instead of Cholesky), so that
//! `export verify` shows the manifest's figures and rules are enough to reproduce the
//! training environment's feed-forward.

use crate::manifest::{ArmFeedforward, IkChain};

type V3 = [f64; 3];
type M3 = [[f64; 3]; 3];

fn mat_mul(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn mat_vec(a: &M3, v: V3) -> V3 {
    std::array::from_fn(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}

fn transpose(a: &M3) -> M3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

fn add(a: V3, b: V3) -> V3 {
    std::array::from_fn(|i| a[i] + b[i])
}

fn sub(a: V3, b: V3) -> V3 {
    std::array::from_fn(|i| a[i] - b[i])
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Rodrigues: the rotation by `angle` about the unit `axis`.
fn axis_angle(axis: V3, angle: f64) -> M3 {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]
}

/// The rotation vector (axis · angle) of a rotation matrix.
fn log_map(r: &M3) -> V3 {
    let cos = ((r[0][0] + r[1][1] + r[2][2] - 1.0) * 0.5).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let skew = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let sin = angle.sin();
    let k = if sin.abs() < 1e-9 {
        0.5
    } else {
        angle / (2.0 * sin)
    };
    skew.map(|v| v * k)
}

/// The rotation matrix of a unit `(w, x, y, z)` quaternion.
pub fn quat_matrix(q: [f64; 4]) -> M3 {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Solves the 6 × 6 system `a x = b` by Gaussian elimination with partial pivoting.
fn solve(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for col in 0..6 {
        let pivot = (col..6)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        a.swap(col, pivot);
        b.swap(col, pivot);
        let pivot_row = a[col];
        for row in col + 1..6 {
            let f = a[row][col] / pivot_row[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x
}

/// The hand pose of `chain` at variables `q` and, per variable, its world axis and origin.
fn forward(chain: &IkChain, q: &[f64]) -> (V3, M3, Vec<(V3, V3)>) {
    let (mut pos, mut rot) = (
        [0.0; 3],
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    );
    let mut axes = vec![([0.0; 3], [0.0; 3]); q.len()];
    for link in &chain.links {
        pos = add(pos, mat_vec(&rot, link.origin_pos));
        rot = mat_mul(&rot, &link.origin_rot);
        let angle = match link.variable_index {
            Some(k) => {
                axes[k] = (mat_vec(&rot, link.axis), pos);
                q[k]
            }
            None => link.fixed_angle,
        };
        rot = mat_mul(&rot, &axis_angle(link.axis, angle));
    }
    let hand_pos = add(pos, mat_vec(&rot, chain.tip_pos));
    (hand_pos, mat_mul(&rot, &chain.tip_rot), axes)
}

/// The feed-forward's solver, read from a manifest.
pub struct ManifestIk<'a> {
    spec: &'a ArmFeedforward,
}

impl<'a> ManifestIk<'a> {
    /// The solver of `spec`.
    pub fn new(spec: &'a ArmFeedforward) -> Self {
        Self { spec }
    }

    /// One update (`iterations_per_update` iterations) of arm `h`'s variables `q` towards the
    /// hand pose (`pos` in m, `quat` (w, x, y, z)) in the heading frame.
    pub fn update(&self, h: usize, pos: V3, quat: [f64; 4], q: &mut [f64]) {
        let target_rot = quat_matrix(quat);
        for _ in 0..self.spec.solver.iterations_per_update {
            self.iterate(h, pos, &target_rot, q);
        }
    }

    /// Arm `h`'s gravity-compensation offsets `τ_g(q) / kp` (rad) by the manifest's
    /// `gravity_compensation` rule; `None` without one.
    pub fn gravity_offsets(&self, h: usize, q: &[f64]) -> Option<Vec<f64>> {
        let g = self.spec.gravity_compensation.as_ref()?;
        let chain = &self.spec.chains[h];
        let (mut pos, mut rot) = (
            [0.0; 3],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        );
        // Per link: its variable (if any) with the joint's world axis and origin, and the
        // link's mass and world centre of mass.
        let mut joints = Vec::new();
        let mut masses = Vec::new();
        for link in &chain.links {
            pos = add(pos, mat_vec(&rot, link.origin_pos));
            rot = mat_mul(&rot, &link.origin_rot);
            joints.push((link.variable_index, mat_vec(&rot, link.axis), pos));
            let angle = link.variable_index.map_or(link.fixed_angle, |k| q[k]);
            rot = mat_mul(&rot, &axis_angle(link.axis, angle));
            masses.push((link.mass_kg, add(pos, mat_vec(&rot, link.com))));
        }
        let mut dq = vec![0.0; q.len()];
        for (i, (variable, axis, origin)) in joints.iter().enumerate() {
            let Some(k) = variable else { continue };
            let mut moment = [0.0; 3];
            for (m, c) in &masses[i..] {
                let f = g.gravity_mps2.map(|x| x * m);
                moment = add(moment, cross(sub(*c, *origin), f));
            }
            let tau = -(0..3).map(|r| axis[r] * moment[r]).sum::<f64>();
            dq[*k] = tau / g.kp[h][*k];
        }
        Some(dq)
    }

    fn iterate(&self, h: usize, target_pos: V3, target_rot: &M3, q: &mut [f64]) {
        let s = &self.spec.solver;
        let w = s.orientation_weight_m_per_rad;
        let (hand_pos, hand_rot, axes) = forward(&self.spec.chains[h], q);
        let dp = sub(target_pos, hand_pos);
        let dr = log_map(&mat_mul(target_rot, &transpose(&hand_rot)));
        let e = [dp[0], dp[1], dp[2], w * dr[0], w * dr[1], w * dr[2]];
        let jac: Vec<[f64; 6]> = axes
            .iter()
            .map(|&(z, o)| {
                let v = cross(z, sub(hand_pos, o));
                [v[0], v[1], v[2], w * z[0], w * z[1], w * z[2]]
            })
            .collect();
        let lambda_sq = s.damping_m * s.damping_m;
        let jjt: [[f64; 6]; 6] = std::array::from_fn(|a| {
            std::array::from_fn(|b| {
                let d = if a == b { lambda_sq } else { 0.0 };
                jac.iter().map(|col| col[a] * col[b]).sum::<f64>() + d
            })
        });
        let y = solve(jjt, e);
        for (k, col) in jac.iter().enumerate() {
            let dq: f64 = (0..6).map(|r| col[r] * y[r]).sum();
            q[k] = (q[k] + dq).clamp(s.lower[h][k], s.upper[h][k]);
        }
    }
}
