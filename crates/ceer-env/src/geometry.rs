//! The environment crate's 3-D math on glam's `f64` types ([`DVec3`], [`DMat3`], [`DQuat`]), and
//! the one convention every module of the crate uses.
//!
//! # Convention
//! * **Frames.** A rotation `R` of a body (or of the heading frame, or of a command) maps vectors
//!   of that frame into its parent, usually the world: `v_world = R · v_body`. A quaternion `q`
//!   is the same rotation, Hamilton convention, `v_world = q ⊗ v_body ⊗ q*`; `a ⊗ b` applies `b`
//!   first.
//! * **Storage.** At the crate's boundaries (the simulator's buffers, observation buffers, serde
//!   commands and snapshots, checkpoints) rotations stay plain arrays: matrices row-major
//!   `[[f64; 3]; 3]` (`r[row][col]`, the layout of the simulator's `M3` and of
//!   `Data::body_rot_world`) and quaternions `[f64; 4]` in **`(w, x, y, z)`** order (the order of
//!   `State::base_quat`). glam stores matrices by column and quaternions as `(x, y, z, w)`; [`mat3`]
//!   / [`rows`] and [`quat`] / [`wxyz`] convert (a change of storage, never of the rotation).
//!   Foxglove messages order quaternions `(x, y, z, w)`; the recorder converts at its boundary.
//! * **Matrix → quaternion.** [`quat_from_mat`] is the only conversion: normalised, and in the
//!   `w ≥ 0` hemisphere (`q` and `−q` are the same rotation; every consumer here is
//!   sign-invariant, and the fixed hemisphere makes the stored numbers reproducible).
//!
//! The functions below are glam's operations; where glam's own method would change a result by
//! more than rounding (its `slerp` switches to a normalised lerp near `q·p = 0.9995`), the formula
//! is written out with glam's types and says why.

use glam::{DMat3, DQuat, DVec3};

/// The rotation matrix of a row-major array.
pub fn mat3(r: &[[f64; 3]; 3]) -> DMat3 {
    // The rows of `r` are the columns of `Rᵀ`.
    DMat3::from_cols_array_2d(r).transpose()
}

/// The row-major array of a rotation matrix.
pub fn rows(m: DMat3) -> [[f64; 3]; 3] {
    m.transpose().to_cols_array_2d()
}

/// The quaternion of a `(w, x, y, z)` array.
pub fn quat(q: [f64; 4]) -> DQuat {
    let [w, x, y, z] = q;
    DQuat::from_xyzw(x, y, z, w)
}

/// The `(w, x, y, z)` array of a quaternion.
pub fn wxyz(q: DQuat) -> [f64; 4] {
    [q.w, q.x, q.y, q.z]
}

/// `R · v`.
pub fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    (mat3(r) * DVec3::from(v)).to_array()
}

/// `Rᵀ · v` (a world vector in the frame of `R`).
pub fn mat_t_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    // The columns of the stored `Rᵀ` are the rows of `r`.
    (DMat3::from_cols_array_2d(r) * DVec3::from(v)).to_array()
}

/// The rotation matrix of a unit `(w, x, y, z)` quaternion, row-major (the same numbers as the
/// simulator's `M3::from_quat`).
pub fn quat_to_mat(q: [f64; 4]) -> [[f64; 3]; 3] {
    rows(DMat3::from_quat(quat(q)))
}

/// The unit `(w, x, y, z)` quaternion of a row-major rotation matrix, `w ≥ 0` (see the module
/// docs).
pub fn quat_from_mat(r: &[[f64; 3]; 3]) -> [f64; 4] {
    quat_of_mat3(&mat3(r))
}

/// The unit `(w, x, y, z)` quaternion of a rotation matrix, `w ≥ 0` (see the module docs).
pub fn quat_of_mat3(m: &DMat3) -> [f64; 4] {
    let q = DQuat::from_mat3(m);
    let q = q / q.length();
    wxyz(if q.w < 0.0 { -q } else { q })
}

/// The Hamilton product `a ⊗ b` of `(w, x, y, z)` quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    wxyz(quat(a) * quat(b))
}

/// The `(w, x, y, z)` quaternion of a rotation by `angle` (rad) about the unit `axis`.
pub fn quat_from_axis_angle(axis: [f64; 3], angle: f64) -> [f64; 4] {
    wxyz(DQuat::from_axis_angle(DVec3::from(axis), angle))
}

/// The angle (rad) of the rotation between two unit `(w, x, y, z)` quaternions, in `[0, π]`.
pub fn quat_angle(a: [f64; 4], b: [f64; 4]) -> f64 {
    quat(a).angle_between(quat(b))
}

/// The rotation from `a` towards `b` by at most `max_angle` (rad) along the shortest arc: `b`
/// itself when it is that close.
pub fn rotate_towards(a: [f64; 4], b: [f64; 4], max_angle: f64) -> [f64; 4] {
    let angle = quat_angle(a, b);
    if angle <= max_angle || angle < 1e-9 {
        return b;
    }
    let (a, b) = (quat(a), quat(b));
    // Spherical interpolation by t = max_angle / angle, written out: glam's `slerp` lerps when
    // the quaternions are within 0.9995 of each other, which would move the command generator's
    // hand orientations by more than rounding.
    let t = max_angle / angle;
    let dot = a.dot(b);
    let (b, dot) = if dot < 0.0 { (-b, -dot) } else { (b, dot) };
    let theta = dot.min(1.0).acos();
    let wa = ((1.0 - t) * theta).sin() / theta.sin();
    let wb = (t * theta).sin() / theta.sin();
    let q = a * wa + b * wb;
    wxyz(q / q.length())
}

/// The rotation of the heading frame with yaw `yaw` (rad) about the world z axis, heading →
/// world, row-major.
pub fn yaw_rotation(yaw: f64) -> [[f64; 3]; 3] {
    rows(DMat3::from_rotation_z(yaw))
}

/// The shortest rotation taking `from` onto `to` (unit vectors), `(w, x, y, z)`.
pub fn quat_from_arc(from: [f64; 3], to: [f64; 3]) -> [f64; 4] {
    wxyz(DQuat::from_rotation_arc(DVec3::from(from), DVec3::from(to)))
}

/// `|v|`.
pub fn norm(v: [f64; 3]) -> f64 {
    DVec3::from(v).length()
}

/// `|a − b|`.
pub fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    DVec3::from(a).distance(DVec3::from(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-12;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < TOL)
    }

    /// A quaternion with all components non-zero and `w > 0`.
    fn q0() -> [f64; 4] {
        quat_mul(
            quat_from_axis_angle([0.0, 0.0, 1.0], 0.7),
            quat_from_axis_angle([0.0, 1.0, 0.0], 0.3),
        )
    }

    #[test]
    fn matrix_and_quaternion_agree_in_the_documented_convention() {
        let q = q0();
        let r = quat_to_mat(q);
        // A yaw of 0.7 applied last: the body x axis is the first column of R.
        let x_body_in_world = mat_vec(&r, [1.0, 0.0, 0.0]);
        assert!(close(&x_body_in_world, &[r[0][0], r[1][0], r[2][0]]));
        let round_trip = quat_from_mat(&r);
        assert!(close(&round_trip, &q), "{round_trip:?} vs {q:?}");
        assert!(close(
            &mat_t_vec(&r, mat_vec(&r, [0.3, -0.2, 0.5])),
            &[0.3, -0.2, 0.5]
        ));
        let id = rows(mat3(&r) * mat3(&r).transpose());
        assert!(close(&id.concat(), &rows(DMat3::IDENTITY).concat()));
    }

    #[test]
    fn matrix_to_quaternion_picks_the_w_non_negative_hemisphere() {
        // A rotation by 3 rad about x: the quaternion's w = cos(1.5) > 0 is kept; -q is mapped
        // back to q.
        let q = quat_from_axis_angle([1.0, 0.0, 0.0], 3.0);
        let minus: [f64; 4] = q.map(|c| -c);
        let from_minus = quat_from_mat(&quat_to_mat(minus));
        assert!(from_minus[0] >= 0.0);
        assert!(close(&from_minus, &q));
    }

    #[test]
    fn rotate_towards_moves_by_the_step_and_snaps_at_the_goal() {
        let a = [1.0, 0.0, 0.0, 0.0];
        let b = quat_from_axis_angle([0.0, 0.0, 1.0], 1.0);
        let step = rotate_towards(a, b, 0.25);
        assert!((quat_angle(a, step) - 0.25).abs() < 1e-12);
        assert!((quat_angle(step, b) - 0.75).abs() < 1e-12);
        assert_eq!(rotate_towards(a, b, 1.5), b);
        // The far hemisphere of the goal is the same rotation.
        let far = rotate_towards(a, b.map(|c| -c), 0.25);
        assert!(quat_angle(far, step) < 1e-12);
    }

    #[test]
    fn yaw_rotation_and_arc() {
        let r = yaw_rotation(std::f64::consts::FRAC_PI_2);
        assert!(close(&mat_vec(&r, [1.0, 0.0, 0.0]), &[0.0, 1.0, 0.0]));
        let q = quat_from_arc([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        assert!(close(
            &mat_vec(&quat_to_mat(q), [1.0, 0.0, 0.0]),
            &[0.0, 1.0, 0.0]
        ));
        assert!((norm([3.0, 4.0, 12.0]) - 13.0).abs() < TOL);
        assert!((dist([1.0, 1.0, 1.0], [4.0, 5.0, 13.0]) - 13.0).abs() < TOL);
    }
}
