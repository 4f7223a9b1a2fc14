//! Invariants of the f64 dynamics that need no external library: RNEA inverts forward dynamics,
//! a free-floating G1 conserves momentum and energy, a double pendulum and a cart-pole match their
//! hand-derived equations of motion, bad URDFs are rejected with errors that name the culprit, and
//! the built-in G1 has the expected structure.

#![allow(clippy::needless_range_loop)]

use std::collections::HashMap;

mod common;
use common::{cross, dot, mat_vec, quat_to_mat};

use ceer_sim::dynamics::{
    BaseState, ExtWrench, Workspace, external_wrenches, forward_dynamics, kinematics, rnea,
    velocities,
};
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::urdf::{LoadOptions, ModelError, load_urdf_file, load_urdf_str};
use ceer_sim::{BaseKind, Model, g1};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------------------------------------
// Small helpers
// ---------------------------------------------------------------------------------------------

fn v3(a: [f64; 3]) -> V3<f64> {
    V3::new(a[0], a[1], a[2])
}

fn arr(v: V3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

fn random_unit_quat(rng: &mut ChaCha8Rng) -> [f64; 4] {
    loop {
        let q: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 0.1 && n <= 1.0 {
            return q.map(|x| x / n);
        }
    }
}

fn random_v3(rng: &mut ChaCha8Rng, scale: f64) -> V3<f64> {
    V3::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
    )
}

/// Random joint positions within limits (±π for unlimited joints).
fn random_joints(model: &Model, rng: &mut ChaCha8Rng) -> Vec<f64> {
    model
        .joints
        .iter()
        .map(|j| {
            let (lo, hi) = if j.lower.is_finite() && j.upper.is_finite() {
                (j.lower, j.upper)
            } else {
                (-std::f64::consts::PI, std::f64::consts::PI)
            };
            rng.random_range(lo..hi)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// 1a. RNEA(FD(τ)) = τ
// ---------------------------------------------------------------------------------------------

/// On 64 random G1 states (random base pose and twist, joints within limits, velocities up to
/// ±3 rad/s, torques within effort limits capped at 100 N·m), half of them with a 20 N world-frame
/// force in a random direction at the left hand frame plus a torque of up to 2 N·m per axis: RNEA
/// applied to the forward-dynamics result returns the input torques, and zero on the (unactuated)
/// base.
/// Tolerance: ‖τ_rnea − τ‖∞ ≤ 1e-9 · max(‖τ‖∞, m·g) (f64; measured ≤ 3e-14).
fn rnea_inverts_fd(base_kind: BaseKind, armature: bool) -> f64 {
    let mut model = g1::load(base_kind).expect("G1 loads");
    if !armature {
        model.clear_armature();
    }
    let nv = model.nv();
    let nb0 = nv - model.n_joints();
    let hand = &model.frames[model.frame_index("left_hand_ee").expect("hand frame")];
    let (hand_body, hand_point) = (hand.body, hand.pose.pos);
    let mut ws = Workspace::<f64>::new(&model);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut worst = 0.0f64;
    let scale_floor = model.total_mass() * 9.81;
    for sample in 0..64 {
        let base = BaseState {
            pos: random_v3(&mut rng, 1.0),
            quat: random_unit_quat(&mut rng),
            twist: Sv {
                ang: random_v3(&mut rng, 2.0),
                lin: random_v3(&mut rng, 2.0),
            },
        };
        let q = random_joints(&model, &mut rng);
        let qd: Vec<f64> = (0..model.n_joints())
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let tau: Vec<f64> = model
            .joints
            .iter()
            .map(|j| {
                let e = j.effort.min(100.0);
                rng.random_range(-e..e)
            })
            .collect();
        let mut ext = vec![ExtWrench::<f64>::zero(); model.n_bodies()];
        if sample % 2 == 1 {
            let dir = random_v3(&mut rng, 1.0);
            let f = dir.scale(20.0 / dir.dot(dir).sqrt());
            ext[hand_body] = ExtWrench {
                force_world: f,
                point_body: v3(hand_point),
                torque_world: random_v3(&mut rng, 2.0),
            };
        }
        forward_dynamics(&model, &mut ws, &base, &q, &qd, &tau, &ext);
        let qdd = ws.rhs.clone();
        assert!(qdd.iter().all(|a| a.is_finite()));
        kinematics(&model, &mut ws, &base, &q);
        external_wrenches(&model, &mut ws, &ext);
        let mut tau_out = vec![0.0; nv];
        rnea(&model, &mut ws, &base, &qd, &qdd, &mut tau_out);
        let mut expected = vec![0.0; nv];
        expected[nb0..].copy_from_slice(&tau);
        let diff: Vec<f64> = tau_out.iter().zip(&expected).map(|(a, b)| a - b).collect();
        let rel = inf_norm(&diff) / inf_norm(&tau).max(scale_floor);
        worst = worst.max(rel);
    }
    eprintln!(
        "RNEA(FD(τ)) = τ, base {base_kind:?}, armature {armature}: worst rel err {worst:.2e}"
    );
    assert!(worst <= 1e-9, "worst relative error {worst:e}");
    worst
}

#[test]
fn rnea_inverts_forward_dynamics_floating_with_armature() {
    rnea_inverts_fd(BaseKind::Floating, true);
}

#[test]
fn rnea_inverts_forward_dynamics_floating_without_armature() {
    rnea_inverts_fd(BaseKind::Floating, false);
}

#[test]
fn rnea_inverts_forward_dynamics_fixed_base() {
    rnea_inverts_fd(BaseKind::Fixed, true);
}

// ---------------------------------------------------------------------------------------------
// 1b. Free-floating G1 without gravity: momentum and energy
// ---------------------------------------------------------------------------------------------

/// The full state of a floating-base system: base pose, joint positions, base twist (body frame)
/// and joint velocities.
#[derive(Clone, Debug)]
struct FloatState {
    pos: [f64; 3],
    quat: [f64; 4],
    q: Vec<f64>,
    /// [v_body (3), ω_body (3), qd (n)].
    v: Vec<f64>,
}

impl FloatState {
    fn base(&self) -> BaseState<f64> {
        let n = self.quat.iter().map(|x| x * x).sum::<f64>().sqrt();
        BaseState {
            pos: v3(self.pos),
            quat: self.quat.map(|x| x / n),
            twist: Sv {
                lin: V3::new(self.v[0], self.v[1], self.v[2]),
                ang: V3::new(self.v[3], self.v[4], self.v[5]),
            },
        }
    }

    /// `self + h · d` component-wise.
    fn axpy(&self, h: f64, d: &FloatState) -> FloatState {
        let add = |a: &[f64], b: &[f64]| -> Vec<f64> {
            a.iter().zip(b).map(|(x, y)| x + h * y).collect()
        };
        FloatState {
            pos: std::array::from_fn(|k| self.pos[k] + h * d.pos[k]),
            quat: std::array::from_fn(|k| self.quat[k] + h * d.quat[k]),
            q: add(&self.q, &d.q),
            v: add(&self.v, &d.v),
        }
    }
}

/// Time derivative of the state under zero torques (test-local kinematic map):
/// ṗ = R v_body, q̇uat = ½ quat ⊗ (0, ω_body), q̇ = qd, and the velocity derivative from forward
/// dynamics.
fn float_derivative(model: &Model, ws: &mut Workspace<f64>, s: &FloatState) -> FloatState {
    let base = s.base();
    let nj = model.n_joints();
    let zero_tau = vec![0.0; nj];
    let ext = vec![ExtWrench::<f64>::zero(); model.n_bodies()];
    forward_dynamics(model, ws, &base, &s.q, &s.v[6..], &zero_tau, &ext);
    let rot = quat_to_mat(base.quat);
    let v_body = [s.v[0], s.v[1], s.v[2]];
    let [wx, wy, wz] = [s.v[3], s.v[4], s.v[5]];
    let [qw, qx, qy, qz] = s.quat;
    // quat ⊗ (0, ω) for (w, x, y, z).
    let quat_dot = [
        0.5 * (-qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
    ];
    FloatState {
        pos: mat_vec(&rot, v_body),
        quat: quat_dot,
        q: s.v[6..].to_vec(),
        v: ws.rhs.clone(),
    }
}

fn rk4_step(model: &Model, ws: &mut Workspace<f64>, s: &FloatState, dt: f64) -> FloatState {
    let k1 = float_derivative(model, ws, s);
    let k2 = float_derivative(model, ws, &s.axpy(0.5 * dt, &k1));
    let k3 = float_derivative(model, ws, &s.axpy(0.5 * dt, &k2));
    let k4 = float_derivative(model, ws, &s.axpy(dt, &k3));
    let mut out = s
        .axpy(dt / 6.0, &k1)
        .axpy(dt / 3.0, &k2)
        .axpy(dt / 3.0, &k3)
        .axpy(dt / 6.0, &k4);
    let n = out.quat.iter().map(|x| x * x).sum::<f64>().sqrt();
    out.quat = out.quat.map(|x| x / n);
    out
}

/// World-frame linear momentum, angular momentum about the world origin, and kinetic energy
/// (bodies plus rotor armature ½·a·q̇²), computed per body from the URDF-level mass, CoM and
/// CoM inertia (not from the spatial-algebra code under test); body poses and velocities come
/// from `kinematics` + `velocities`.
fn momentum_energy(model: &Model, ws: &mut Workspace<f64>, s: &FloatState) -> ([f64; 6], f64) {
    let base = s.base();
    kinematics(model, ws, &base, &s.q);
    velocities(model, ws, &base, &s.v[6..]);
    let mut lin = [0.0; 3];
    let mut ang = [0.0; 3];
    let mut energy = 0.0;
    for (b, body) in model.bodies.iter().enumerate() {
        let x = &ws.x_world[b];
        let rot: [[f64; 3]; 3] = std::array::from_fn(|i| arr(x.rot.r[i]));
        let p = arr(x.pos);
        let vel = ws.vel[b];
        let (w_body, v_body) = (arr(vel.ang), arr(vel.lin));
        let i = &body.inertia;
        let c = i.com;
        // Velocity of the CoM and angular velocity, body frame, then world.
        let vc_body: [f64; 3] = std::array::from_fn(|k| v_body[k] + cross(w_body, c)[k]);
        let vc = mat_vec(&rot, vc_body);
        let [xx, yy, zz, xy, xz, yz] = i.inertia;
        let ic = [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]];
        let lc_body = mat_vec(&ic, w_body);
        let lc = mat_vec(&rot, lc_body);
        let pc: [f64; 3] = std::array::from_fn(|k| p[k] + mat_vec(&rot, c)[k]);
        let pl: [f64; 3] = vc.map(|x| i.mass * x);
        let moment = cross(pc, pl);
        for k in 0..3 {
            lin[k] += pl[k];
            ang[k] += lc[k] + moment[k];
        }
        energy += 0.5 * i.mass * dot(vc_body, vc_body) + 0.5 * dot(w_body, lc_body);
    }
    for (j, joint) in model.joints.iter().enumerate() {
        energy += 0.5 * joint.armature * s.v[6 + j] * s.v[6 + j];
    }
    ([lin[0], lin[1], lin[2], ang[0], ang[1], ang[2]], energy)
}

/// A free-floating G1 without gravity, random base pose/twist and joint velocities (±1 rad/s), zero
/// torques, RK4 at dt = 1 ms for 1 s (1000 steps).
/// Tolerances: world linear and angular momentum (about the world origin) conserved to 1e-9
/// relative (‖h(t) − h₀‖∞ / ‖h₀‖∞, worst over the run; RK4 is not exactly momentum-conserving, its
/// truncation error is O(dt⁴); measured 2e-14 with armature, 8e-13 without); kinetic energy
/// (including the rotor term ½·a·q̇²) drifts less than 1e-7 relative over 1 s (measured 4e-14 with
/// armature, 1.2e-12 without).
fn free_floating_conservation(armature: bool) {
    let mut model = g1::load(BaseKind::Floating).expect("G1 loads");
    model.set_gravity([0.0, 0.0, 0.0]);
    if !armature {
        model.clear_armature();
    }
    let nj = model.n_joints();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut s = FloatState {
        pos: [0.1, -0.2, 0.8],
        quat: random_unit_quat(&mut rng),
        q: model
            .joints
            .iter()
            .map(|j| 0.5 * (j.lower + j.upper) + 0.2 * rng.random_range(-1.0..1.0))
            .collect(),
        v: (0..6 + nj)
            .map(|k| {
                let scale = if k < 6 { 0.5 } else { 1.0 };
                rng.random_range(-scale..scale)
            })
            .collect(),
    };
    let mut ws = Workspace::<f64>::new(&model);
    let (h0, e0) = momentum_energy(&model, &mut ws, &s);
    let dt = 1e-3;
    let mut worst_h = 0.0f64;
    let mut worst_e = 0.0f64;
    for _ in 0..1000 {
        s = rk4_step(&model, &mut ws, &s, dt);
        let (h, e) = momentum_energy(&model, &mut ws, &s);
        let dh: Vec<f64> = h.iter().zip(&h0).map(|(a, b)| a - b).collect();
        worst_h = worst_h.max(inf_norm(&dh) / inf_norm(&h0));
        worst_e = worst_e.max((e - e0).abs() / e0);
    }
    let joint_travel = s.q.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    eprintln!(
        "free-floating G1 (armature {armature}), RK4 dt=1e-3 for 1 s: |h0|∞ = {:.3}, E0 = {e0:.4} J, \
         worst momentum rel drift {worst_h:.2e}, worst energy rel drift {worst_e:.2e}, \
         max |q| at 1 s {joint_travel:.2}",
        inf_norm(&h0)
    );
    assert!(worst_h <= 1e-9, "momentum drift {worst_h:e}");
    assert!(worst_e <= 1e-7, "energy drift {worst_e:e}");
}

#[test]
fn free_floating_g1_conserves_momentum_and_energy_with_armature() {
    free_floating_conservation(true);
}

#[test]
fn free_floating_g1_conserves_momentum_and_energy_without_armature() {
    free_floating_conservation(false);
}

// ---------------------------------------------------------------------------------------------
// 1c. Fixed-base double pendulum vs. closed form
// ---------------------------------------------------------------------------------------------

/// Double-pendulum figures: link 1 (mass m1, CoM at c1 below joint 1, inertia i1 about the CoM
/// along y), joint 2 at distance a below joint 1, link 2 (m2, c2, i2).
struct DoublePendulum {
    m1: f64,
    c1: f64,
    i1: f64,
    a: f64,
    m2: f64,
    c2: f64,
    i2: f64,
}

const DP: DoublePendulum = DoublePendulum {
    m1: 1.3,
    c1: 0.35,
    i1: 0.021,
    a: 0.8,
    m2: 0.7,
    c2: 0.45,
    i2: 0.013,
};

/// Both joints rotate about +y; the links hang along −z at zero angle. The inertia tensors carry
/// products of inertia and other diagonal entries that must not affect planar motion about y.
fn double_pendulum_urdf() -> String {
    let DoublePendulum {
        m1,
        c1,
        i1,
        a,
        m2,
        c2,
        i2,
    } = DP;
    format!(
        r#"<?xml version="1.0"?>
<robot name="double_pendulum">
  <link name="base">
    <inertial><mass value="5.0"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 {nc1}" rpy="0 0 0"/>
      <mass value="{m1}"/>
      <inertia ixx="0.05" iyy="{i1}" izz="0.03" ixy="0.002" ixz="0.001" iyz="-0.003"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 {nc2}" rpy="0 0 0"/>
      <mass value="{m2}"/>
      <inertia ixx="0.04" iyy="{i2}" izz="0.02" ixy="-0.001" ixz="0.002" iyz="0.001"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="50" velocity="10"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 {na}" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/><child link="tip"/>
    <origin xyz="0 0 -0.9" rpy="0 0 0"/>
  </joint>
</robot>
"#,
        nc1 = -c1,
        nc2 = -c2,
        na = -a
    )
}

/// `M(q) q̈ + C(q, q̇) + G(q) = τ` derived by hand from the Lagrangian (θ about +y, links along −z,
/// z up, gravity g downwards), with armature `arm` added to the diagonal:
/// M11 = I1 + m1c1² + I2 + m2(a² + c2² + 2ac2 cos θ2) + arm1, M12 = I2 + m2(c2² + ac2 cos θ2),
/// M22 = I2 + m2c2² + arm2; C1 = −m2ac2 sin θ2 (2θ̇1θ̇2 + θ̇2²), C2 = m2ac2 sin θ2 θ̇1²;
/// G1 = g(m1c1 sin θ1 + m2(a sin θ1 + c2 sin(θ1+θ2))), G2 = g m2c2 sin(θ1+θ2).
fn double_pendulum_closed_form(
    q: [f64; 2],
    qd: [f64; 2],
    g: f64,
    arm: [f64; 2],
) -> ([[f64; 2]; 2], [f64; 2]) {
    let DoublePendulum {
        m1,
        c1,
        i1,
        a,
        m2,
        c2,
        i2,
    } = DP;
    let (s2, co2) = q[1].sin_cos();
    let m11 = i1 + m1 * c1 * c1 + i2 + m2 * (a * a + c2 * c2 + 2.0 * a * c2 * co2) + arm[0];
    let m12 = i2 + m2 * (c2 * c2 + a * c2 * co2);
    let m22 = i2 + m2 * c2 * c2 + arm[1];
    let h = m2 * a * c2 * s2;
    let c = [
        -h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]),
        h * qd[0] * qd[0],
    ];
    let s1 = q[0].sin();
    let s12 = (q[0] + q[1]).sin();
    let grav = [
        g * (m1 * c1 * s1 + m2 * (a * s1 + c2 * s12)),
        g * m2 * c2 * s12,
    ];
    ([[m11, m12], [m12, m22]], [c[0] + grav[0], c[1] + grav[1]])
}

fn solve2(m: [[f64; 2]; 2], b: [f64; 2]) -> [f64; 2] {
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    [
        (m[1][1] * b[0] - m[0][1] * b[1]) / det,
        (m[0][0] * b[1] - m[1][0] * b[0]) / det,
    ]
}

/// A yaw-only base rotation: the joint axes stay horizontal, so the closed form is unchanged.
fn yaw_quat(yaw: f64) -> [f64; 4] {
    let (s, c) = (0.5 * yaw).sin_cos();
    [c, 0.0, 0.0, s]
}

/// Forward dynamics and RNEA of a two-joint fixed-base model against a closed form at 200 random
/// states; returns the worst relative errors (FD, RNEA).
fn check_two_dof(
    model: &Model,
    closed_form: impl Fn([f64; 2], [f64; 2]) -> ([[f64; 2]; 2], [f64; 2]),
    q_range: [f64; 2],
    seed: u64,
) -> (f64, f64) {
    assert_eq!(model.nv(), 2);
    let mut ws = Workspace::<f64>::new(model);
    let ext = vec![ExtWrench::<f64>::zero(); model.n_bodies()];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut worst_fd, mut worst_id) = (0.0f64, 0.0f64);
    for _ in 0..200 {
        let q = [
            rng.random_range(-q_range[0]..q_range[0]),
            rng.random_range(-q_range[1]..q_range[1]),
        ];
        let qd = [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)];
        let tau = [rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0)];
        let base = BaseState {
            pos: random_v3(&mut rng, 1.0),
            quat: yaw_quat(rng.random_range(-3.0..3.0)),
            twist: Sv::zero(),
        };
        let (m, bias) = closed_form(q, qd);
        let expected = solve2(m, [tau[0] - bias[0], tau[1] - bias[1]]);
        forward_dynamics(model, &mut ws, &base, &q, &qd, &tau, &ext);
        let got = [ws.rhs[0], ws.rhs[1]];
        let err = inf_norm(&[got[0] - expected[0], got[1] - expected[1]]);
        worst_fd = worst_fd.max(err / inf_norm(&expected).max(1.0));
        // Inverse dynamics at a random acceleration.
        let qdd = [rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0)];
        let tau_expected = [
            m[0][0] * qdd[0] + m[0][1] * qdd[1] + bias[0],
            m[1][0] * qdd[0] + m[1][1] * qdd[1] + bias[1],
        ];
        kinematics(model, &mut ws, &base, &q);
        external_wrenches(model, &mut ws, &ext);
        let mut tau_out = [0.0; 2];
        rnea(model, &mut ws, &base, &qd, &qdd, &mut tau_out);
        let err = inf_norm(&[tau_out[0] - tau_expected[0], tau_out[1] - tau_expected[1]]);
        worst_id = worst_id.max(err / inf_norm(&tau_expected).max(1.0));
    }
    (worst_fd, worst_id)
}

/// Tolerance 1e-10 relative (‖·‖∞ / max(‖ref‖∞, 1)), with and without armature; measured ≤ 3e-15.
#[test]
fn double_pendulum_matches_closed_form() {
    let urdf = double_pendulum_urdf();
    for arm in [[0.0, 0.0], [0.05, 0.02]] {
        let opts = LoadOptions {
            base: BaseKind::Fixed,
            armature: if arm[0] > 0.0 {
                HashMap::from([("shoulder".into(), arm[0]), ("elbow".into(), arm[1])])
            } else {
                HashMap::new()
            },
        };
        let model = load_urdf_str(&urdf, &opts).expect("double pendulum loads");
        assert_eq!(model.n_bodies(), 3);
        assert_eq!(model.joint_names(), ["shoulder", "elbow"]);
        assert!(model.frame_index("tip").is_some());
        let g = 9.81;
        let (fd, id) = check_two_dof(
            &model,
            |q, qd| double_pendulum_closed_form(q, qd, g, arm),
            [3.0, std::f64::consts::PI],
            3,
        );
        eprintln!("double pendulum (armature {arm:?}): worst rel err FD {fd:.2e}, RNEA {id:.2e}");
        assert!(fd <= 1e-10 && id <= 1e-10, "FD {fd:e}, RNEA {id:e}");
    }
}

// ---------------------------------------------------------------------------------------------
// 1d. Cart-pole vs. closed form
// ---------------------------------------------------------------------------------------------

/// Path of the committed cart-pole asset.
fn cartpole_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/cartpole/cartpole.urdf")
}

/// Cart-pole figures as in the committed asset: cart 1 kg, pole 0.1 kg, 1 m long (uniform rod, CoM
/// at 0.5 m, inertia m L²/12 about the CoM).
const CART_MASS: f64 = 1.0;
const POLE_MASS: f64 = 0.1;
const POLE_LENGTH: f64 = 1.0;

/// Cart along +x (prismatic), pole about +y (continuous), upright at θ = 0 (CoM at +z):
/// M = [[mc + mp, mp l cos θ], [mp l cos θ, mp l² + I]], C = [−mp l sin θ θ̇², 0],
/// G = [0, −mp g l sin θ], with l = L/2, I = mp L²/12.
fn cartpole_closed_form(
    mc: f64,
    mp: f64,
    len: f64,
    q: [f64; 2],
    qd: [f64; 2],
    g: f64,
) -> ([[f64; 2]; 2], [f64; 2]) {
    let l = 0.5 * len;
    let i = mp * len * len / 12.0;
    let (s, c) = q[1].sin_cos();
    let m = [[mc + mp, mp * l * c], [mp * l * c, mp * l * l + i]];
    let bias = [-mp * l * s * qd[1] * qd[1], -mp * g * l * s];
    (m, bias)
}

/// The same cart-pole written inline (with different masses, to exercise the closed form) and the
/// committed asset; tolerance 1e-10 relative, measured ≤ 3e-15.
#[test]
fn cartpole_matches_closed_form() {
    let inline = |mc: f64, mp: f64, len: f64| {
        format!(
            r#"<robot name="cartpole_inline">
  <link name="rail"/>
  <link name="cart">
    <inertial><mass value="{mc}"/><inertia ixx="0.01" iyy="0.02" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="pole">
    <inertial>
      <origin xyz="0 0 {half}"/>
      <mass value="{mp}"/>
      <inertia ixx="{rod}" iyy="{rod}" izz="1e-5" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <joint name="slider" type="prismatic">
    <parent link="rail"/><child link="cart"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="20" velocity="10"/>
  </joint>
  <joint name="hinge" type="continuous">
    <parent link="cart"/><child link="pole"/>
    <origin xyz="0 0 0.1"/>
    <axis xyz="0 1 0"/>
  </joint>
</robot>"#,
            half = 0.5 * len,
            rod = mp * len * len / 12.0
        )
    };
    let fixed = LoadOptions {
        base: BaseKind::Fixed,
        ..Default::default()
    };
    let g = 9.81;
    for (mc, mp, len) in [(2.5, 0.4, 1.6), (CART_MASS, POLE_MASS, POLE_LENGTH)] {
        let model = load_urdf_str(&inline(mc, mp, len), &fixed).expect("inline cart-pole loads");
        let (fd, id) = check_two_dof(
            &model,
            |q, qd| cartpole_closed_form(mc, mp, len, q, qd, g),
            [2.0, std::f64::consts::PI],
            5,
        );
        eprintln!("inline cart-pole ({mc}, {mp}, {len}): worst rel err FD {fd:.2e}, RNEA {id:.2e}");
        assert!(fd <= 1e-10 && id <= 1e-10, "FD {fd:e}, RNEA {id:e}");
    }

    let model = load_urdf_file(&cartpole_path(), &fixed).expect("assets/cartpole loads");
    assert_eq!(model.joint_names(), ["slider", "hinge"]);
    assert_eq!(model.n_bodies(), 3);
    assert!((model.bodies[1].inertia.mass - CART_MASS).abs() < 1e-12);
    assert!((model.bodies[2].inertia.mass - POLE_MASS).abs() < 1e-12);
    let slider = &model.joints[0];
    assert_eq!(slider.kind, ceer_sim::model::JointKind::Prismatic);
    assert!(slider.lower.is_finite() && slider.upper.is_finite());
    assert!(model.joints[1].continuous);
    let (fd, id) = check_two_dof(
        &model,
        |q, qd| cartpole_closed_form(CART_MASS, POLE_MASS, POLE_LENGTH, q, qd, g),
        [2.0, std::f64::consts::PI],
        9,
    );
    eprintln!("assets/cartpole/cartpole.urdf: worst rel err FD {fd:.2e}, RNEA {id:.2e}");
    assert!(fd <= 1e-10 && id <= 1e-10, "FD {fd:e}, RNEA {id:e}");
    // The pole tip frame sits 1 m above the hinge when upright.
    let mut ws = Workspace::<f64>::new(&model);
    let base = BaseState {
        pos: V3::zero(),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    };
    kinematics(&model, &mut ws, &base, &[0.3, 0.0]);
    let tip = &model.frames[model.frame_index("pole_tip").expect("pole_tip frame")];
    let hinge = arr(ws.x_world[2].pos);
    let tip_world = arr(ws.x_world[tip.body].apply_point(v3(tip.pose.pos)));
    assert!((tip_world[0] - 0.3).abs() < 1e-12 && (tip_world[2] - hinge[2] - 1.0).abs() < 1e-12);
}

// ---------------------------------------------------------------------------------------------
// 1e. Bad URDF input
// ---------------------------------------------------------------------------------------------

const GOOD_INERTIAL: &str = r#"<inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>"#;

fn link(name: &str) -> String {
    format!(r#"<link name="{name}">{GOOD_INERTIAL}</link>"#)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

fn robot(parts: &[String]) -> String {
    format!("<robot name=\"bad\">{}</robot>", parts.concat())
}

fn load_err(urdf: &str) -> ModelError {
    load_err_with(urdf, &LoadOptions::default())
}

fn load_err_with(urdf: &str, opts: &LoadOptions) -> ModelError {
    match load_urdf_str(urdf, opts) {
        Ok(_) => panic!("expected an error for:\n{urdf}"),
        Err(e) => e,
    }
}

fn assert_names(e: &ModelError, names: &[&str]) {
    let msg = e.to_string();
    for n in names {
        assert!(msg.contains(n), "error message {msg:?} does not name {n:?}");
    }
    eprintln!("ok: {msg}");
}

#[test]
fn bad_urdf_errors_name_the_culprit() {
    // A valid base case loads.
    let good = robot(&[link("a"), link("b"), joint("j_ab", "revolute", "a", "b")]);
    load_urdf_str(&good, &LoadOptions::default()).expect("valid URDF loads");

    // Missing parent link.
    let e = load_err(&robot(&[
        link("a"),
        link("b"),
        joint("j_ab", "revolute", "a", "b"),
        joint("j_ghost", "revolute", "ghost_link", "a"),
    ]));
    assert!(
        matches!(&e, ModelError::MissingLink { joint, role: "parent", link }
            if joint == "j_ghost" && link == "ghost_link"),
        "{e:?}"
    );
    assert_names(&e, &["j_ghost", "ghost_link"]);

    // Missing child link.
    let e = load_err(&robot(&[
        link("a"),
        joint("j_nochild", "fixed", "a", "nowhere"),
    ]));
    assert!(
        matches!(&e, ModelError::MissingLink { role: "child", .. }),
        "{e:?}"
    );
    assert_names(&e, &["j_nochild", "nowhere"]);

    // A cycle with no root at all: a → b → c → a.
    let e = load_err(&robot(&[
        link("cyc_a"),
        link("cyc_b"),
        link("cyc_c"),
        joint("j1", "revolute", "cyc_a", "cyc_b"),
        joint("j2", "revolute", "cyc_b", "cyc_c"),
        joint("j3", "revolute", "cyc_c", "cyc_a"),
    ]));
    assert!(
        matches!(&e, ModelError::Cycle(l) if l.starts_with("cyc_")),
        "{e:?}"
    );
    assert_names(&e, &["cyc_"]);

    // A cycle detached from a proper root: root → a, and b ⇄ c.
    let e = load_err(&robot(&[
        link("root"),
        link("a"),
        link("loop_b"),
        link("loop_c"),
        joint("j_ra", "revolute", "root", "a"),
        joint("j_bc", "revolute", "loop_b", "loop_c"),
        joint("j_cb", "revolute", "loop_c", "loop_b"),
    ]));
    assert!(
        matches!(&e, ModelError::Cycle(l) if l == "loop_b" || l == "loop_c"),
        "{e:?}"
    );
    assert_names(&e, &["loop_"]);

    // A link with two parent joints.
    let e = load_err(&robot(&[
        link("p1"),
        link("kid"),
        link("p2"),
        joint("j_p1", "revolute", "p1", "kid"),
        joint("j_p2", "revolute", "p2", "kid"),
    ]));
    assert!(matches!(&e, ModelError::SeveralParents { .. }), "{e:?}");
    assert_names(&e, &["kid", "j_p1", "j_p2"]);

    // Several roots.
    let e = load_err(&robot(&[
        link("root_one"),
        link("child"),
        link("root_two"),
        joint("j", "revolute", "root_one", "child"),
    ]));
    assert!(
        matches!(&e, ModelError::Roots(r) if r.len() == 2 && r.contains(&"root_two".to_string())),
        "{e:?}"
    );
    assert_names(&e, &["root_one", "root_two"]);

    // Non-positive-definite inertia on a 1 kg link (izz < 0), and one that violates the triangle
    // inequality only through a product of inertia (det < 0).
    for tensor in [
        r#"ixx="0.1" iyy="0.1" izz="-0.1" ixy="0" ixz="0" iyz="0""#,
        r#"ixx="0.1" iyy="0.1" izz="0.1" ixy="0.2" ixz="0" iyz="0""#,
        r#"ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0""#,
    ] {
        let e = load_err(&robot(&[
            link("a"),
            format!(
                r#"<link name="bad_inertia_link"><inertial><mass value="1"/><inertia {tensor}/></inertial></link>"#
            ),
            joint("j", "revolute", "a", "bad_inertia_link"),
        ]));
        assert!(
            matches!(&e, ModelError::InertiaNotPositiveDefinite { link, .. } if link == "bad_inertia_link"),
            "{e:?}"
        );
        assert_names(&e, &["bad_inertia_link"]);
    }
    // A marker of 1e-9 kg may carry a zero tensor (Unitree's LL_FOOT) — accepted.
    let marker = robot(&[
        link("a"),
        r#"<link name="marker"><inertial><mass value="1e-9"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>"#.into(),
        joint("j_marker", "fixed", "a", "marker"),
    ]);
    load_urdf_str(&marker, &LoadOptions::default()).expect("point-mass marker accepted");

    // Negative mass.
    let e = load_err(&robot(&[
        link("a"),
        r#"<link name="antimatter"><inertial><mass value="-2"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>"#.into(),
        joint("j", "revolute", "a", "antimatter"),
    ]));
    assert!(
        matches!(&e, ModelError::NegativeMass { link, mass } if link == "antimatter" && *mass == -2.0),
        "{e:?}"
    );
    assert_names(&e, &["antimatter"]);

    // Unknown joint types: one urdf-rs does not know ("ball") and ones it knows but the simulator
    // does not support ("floating", "planar").
    for kind in ["ball", "floating", "planar"] {
        let e = load_err(&robot(&[
            link("a"),
            link("b"),
            joint("strange_joint", kind, "a", "b"),
        ]));
        assert!(
            matches!(&e, ModelError::UnknownJointType { joint, kind: k } if joint == "strange_joint" && k == kind),
            "{e:?}"
        );
        assert_names(&e, &["strange_joint", kind]);
    }

    // Zero-length axis.
    let e = load_err(&robot(&[
        link("a"),
        link("b"),
        r#"<joint name="axisless" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#.into(),
    ]));
    assert!(
        matches!(&e, ModelError::ZeroAxis(j) if j == "axisless"),
        "{e:?}"
    );
    assert_names(&e, &["axisless"]);

    // Armature for a joint that does not exist, and for a fixed joint.
    let with_fixed = robot(&[
        link("a"),
        link("b"),
        link("c"),
        joint("j_ab", "revolute", "a", "b"),
        joint("weld", "fixed", "b", "c"),
    ]);
    for name in ["no_such_joint", "weld"] {
        let opts = LoadOptions {
            base: BaseKind::Floating,
            armature: HashMap::from([(name.to_string(), 0.01)]),
        };
        let e = load_err_with(&with_fixed, &opts);
        assert!(matches!(&e, ModelError::Actuators(_)), "{e:?}");
        assert_names(&e, &[name]);
    }

    // A massless moving link without armature (singular mass matrix) names joint and link.
    let e = load_err(&robot(&[
        link("a"),
        r#"<link name="ghost"/>"#.into(),
        joint("j_ghost", "revolute", "a", "ghost"),
    ]));
    assert!(matches!(&e, ModelError::MasslessBody { .. }), "{e:?}");
    assert_names(&e, &["j_ghost", "ghost"]);

    // Not XML at all.
    let e = load_err("<robot name=\"x\"><link name=");
    assert!(matches!(&e, ModelError::Parse(_)), "{e:?}");
}

// ---------------------------------------------------------------------------------------------
// 1f. The built-in G1
// ---------------------------------------------------------------------------------------------

/// The standard Unitree G1 29-DoF joint order (as in unitree_sdk2 / unitree_rl_gym / holosoma).
const G1_JOINTS: [&str; 29] = [
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
];

#[test]
fn g1_model_structure() {
    let model = g1::load(BaseKind::Floating).expect("G1 loads");
    assert_eq!(model.n_bodies(), 30);
    assert_eq!(model.n_joints(), 29);
    assert_eq!(model.nv(), 35);
    assert_eq!(model.joint_names(), G1_JOINTS);
    // Joint j moves body j + 1, whose link is the joint's child (…_joint → …_link).
    for (j, joint) in model.joints.iter().enumerate() {
        let link = match joint.name.as_str() {
            "waist_pitch_joint" => "torso_link".to_string(),
            n => n.replace("_joint", "_link"),
        };
        assert_eq!(model.bodies[j + 1].name, link, "body of {}", joint.name);
        assert!(
            model.bodies[j + 1].parent.unwrap() < j + 1,
            "parent-before-child"
        );
        assert!(joint.lower < joint.upper && joint.lower.is_finite() && joint.upper.is_finite());
        assert!(joint.effort.is_finite() && joint.effort > 0.0);
        assert!(joint.velocity.is_finite() && joint.velocity > 0.0);
        assert!(joint.armature > 0.0, "armature of {}", joint.name);
        assert!((dot(joint.axis, joint.axis) - 1.0).abs() < 1e-12);
    }
    assert_eq!(model.bodies[0].name, "pelvis");
    let total = model.total_mass();
    eprintln!("G1 total mass {total:.5} kg");
    assert!((total - 33.343).abs() <= 1e-3, "total mass {total}");

    // A frame for every URDF link (read from the URDF text independently of urdf-rs).
    let links: Vec<&str> = g1::G1_URDF
        .split("<link name=\"")
        .skip(1)
        .map(|s| &s[..s.find('"').unwrap()])
        .collect();
    assert_eq!(links.len(), 46);
    assert_eq!(model.frames.len(), links.len());
    for l in &links {
        assert!(model.frame_index(l).is_some(), "no frame for link {l}");
    }
    for (frame, body) in [
        ("left_hand_ee", "left_wrist_yaw_link"),
        ("right_hand_ee", "right_wrist_yaw_link"),
        ("left_foot_ee", "left_ankle_roll_link"),
        ("right_foot_ee", "right_ankle_roll_link"),
        ("head_link", "torso_link"),
        ("pelvis", "pelvis"),
    ] {
        let f = &model.frames[model.frame_index(frame).unwrap()];
        assert_eq!(model.bodies[f.body].name, body, "frame {frame}");
    }
    for name in g1::HAND_FRAMES.iter().chain(&g1::FOOT_FRAMES) {
        assert!(model.frame_index(name).is_some(), "{name}");
    }
    assert!(!model.geoms.is_empty());

    // Left/right mirror symmetry of the zero pose: the foot and hand frames mirror in y.
    let mut ws = Workspace::<f64>::new(&model);
    let base = BaseState {
        pos: V3::new(0.0, 0.0, 0.8),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    };
    kinematics(&model, &mut ws, &base, &[0.0; 29]);
    let world = |name: &str| {
        let f = &model.frames[model.frame_index(name).unwrap()];
        arr(ws.x_world[f.body].apply_point(v3(f.pose.pos)))
    };
    for (l, r) in [
        ("left_foot_ee", "right_foot_ee"),
        ("left_hand_ee", "right_hand_ee"),
    ] {
        let (pl, pr) = (world(l), world(r));
        assert!(
            (pl[0] - pr[0]).abs() < 1e-3
                && (pl[1] + pr[1]).abs() < 1e-3
                && (pl[2] - pr[2]).abs() < 1e-3,
            "{l} {pl:?} vs {r} {pr:?}"
        );
        assert!(pl[1] > 0.05, "left is +y");
    }
    // The soles are about 0.8 m below the pelvis (straight legs), the shoulders above it. (Unitree
    // puts the head_link frame at the pelvis origin, so it is not used here.)
    let (foot, shoulder) = (world("left_foot_ee"), world("left_shoulder_pitch_link"));
    eprintln!("zero pose, pelvis at z = 0.8: left foot {foot:?}, left shoulder {shoulder:?}");
    assert!(foot[2].abs() < 0.05 && shoulder[2] > 1.0);

    let fixed = g1::load(BaseKind::Fixed).expect("fixed-base G1 loads");
    assert_eq!(fixed.nv(), 29);
    assert_eq!(fixed.n_bodies(), 30);
    assert_eq!(fixed.joint_names(), G1_JOINTS);
}

/// A missing URDF names the file and the OS error once, also when the error is printed with its
/// whole source chain (as the CLI prints errors).
#[test]
fn a_missing_urdf_names_the_file_and_the_os_error_once() {
    let path = std::path::Path::new("/nonexistent/ceer/robot.urdf");
    let err = load_urdf_file(path, &LoadOptions::default()).unwrap_err();
    assert!(matches!(err, ModelError::Io { .. }));
    let mut chain = err.to_string();
    let mut source = std::error::Error::source(&err);
    while let Some(s) = source {
        chain.push_str(&format!(": {s}"));
        source = s.source();
    }
    assert!(chain.contains("/nonexistent/ceer/robot.urdf"), "{chain}");
    let os_text = std::fs::read(path).unwrap_err().to_string();
    assert_eq!(chain.matches(&os_text).count(), 1, "{chain}");
}
