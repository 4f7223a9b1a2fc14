//! The analytic reference of a joint-PD arm: its static Cartesian stiffness from the EE
//! Jacobian.

use ceer_sim::Model;
use ceer_sim::dynamics::{self, BaseState, Workspace};
use ceer_sim::spatial::{Sv, V3};

use super::EePoint;

/// The analytic static Cartesian stiffness of a joint-PD arm at configuration `q`: per root-frame
/// axis `d`, `1 / (J K_p⁻¹ Jᵀ)_dd` (N/m), `J` the EE point's 3 × n positional Jacobian in the root
/// frame (central finite differences of f64 kinematics with the base at the identity).
pub fn pd_analytic_stiffness(model: &Model, q: &[f64], kp: &[f64], ee: &EePoint) -> [f64; 3] {
    let jac = ee_jacobian_root(model, q, ee);
    std::array::from_fn(|d| {
        let compliance: f64 = jac.iter().zip(kp).map(|(col, k)| col[d] * col[d] / k).sum();
        1.0 / compliance
    })
}

/// The EE point's positional Jacobian in the root frame, one `[x, y, z]` column per joint.
pub fn ee_jacobian_root(model: &Model, q: &[f64], ee: &EePoint) -> Vec<[f64; 3]> {
    const EPS: f64 = 1e-6;
    let mut ws = Workspace::<f64>::new(model);
    let mut pos = |q: &[f64]| {
        dynamics::kinematics(model, &mut ws, &identity_base(), q);
        let p = ws.x_world[ee.body].apply_point(v3(ee.offset));
        [p.x, p.y, p.z]
    };
    let mut qq = q.to_vec();
    (0..q.len())
        .map(|j| {
            qq[j] = q[j] + EPS;
            let plus = pos(&qq);
            qq[j] = q[j] - EPS;
            let minus = pos(&qq);
            qq[j] = q[j];
            std::array::from_fn(|c| (plus[c] - minus[c]) / (2.0 * EPS))
        })
        .collect()
}

pub(super) fn identity_base() -> BaseState<f64> {
    BaseState {
        pos: V3::zero(),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    }
}

pub(super) fn v3(a: [f64; 3]) -> V3<f64> {
    V3::new(a[0], a[1], a[2])
}
