//! Physics tests of the stepping layer (`batch::step`, issue 3): resting and sliding contact with
//! Coulomb friction, the contact model's stated steady penetration, PD steady-state error under
//! gravity, a free G1 standing for 60 s, the static hand compliance `J Kp⁻¹ Jᵀ`, determinism across
//! thread counts, NaN flags and persistent force injection.
//!
//! Every test states its tolerance and the value measured when it was written.

#![allow(clippy::needless_range_loop)]

mod common;
use common::{dot, norm, quat_to_mat, sub};

use ceer_sim::batch::{self, Data, State};
use ceer_sim::dynamics::{BaseState, ExtWrench, Workspace, external_wrenches, kinematics, rnea};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::{self, setup_stand};
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::step::StepConfig;
use ceer_sim::urdf::{LoadOptions, load_urdf_str};
use ceer_sim::{BaseKind, Model, g1};

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// One free link, `mass` kg, with a box collision of full size `size` and the matching inertia.
fn box_urdf(mass: f64, size: [f64; 3]) -> String {
    let [x, y, z] = size;
    let i = |a: f64, b: f64| mass * (a * a + b * b) / 12.0;
    format!(
        r#"<robot name="box">
  <link name="box">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="{x} {y} {z}"/></geometry>
    </collision>
  </link>
</robot>"#,
        ixx = i(y, z),
        iyy = i(x, z),
        izz = i(x, y),
    )
}

/// One free link, `mass` kg, with a sphere collision of `radius` and the matching inertia.
fn sphere_urdf(mass: f64, radius: f64) -> String {
    let i = 0.4 * mass * radius * radius;
    format!(
        r#"<robot name="ball">
  <link name="ball">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="{radius}"/></geometry>
    </collision>
  </link>
</robot>"#
    )
}

fn floating(urdf: &str) -> Model {
    load_urdf_str(
        urdf,
        &LoadOptions {
            base: BaseKind::Floating,
            ..Default::default()
        },
    )
    .expect("test URDF loads")
}

fn g() -> f64 {
    9.81
}

/// Base position of environment `env` (f64).
fn base_pos(state: &State, env: usize) -> [f64; 3] {
    std::array::from_fn(|c| state.base_pos[state.at(c, env)] as f64)
}

/// Sets the base height of environment `env`.
fn set_base_z(state: &mut State, env: usize, z: f32) {
    let i = state.at(2, env);
    state.base_pos[i] = z;
}

/// Base linear velocity of environment `env` in the world frame (f64).
fn base_vel_world(state: &State, env: usize) -> [f64; 3] {
    let q: [f64; 4] = std::array::from_fn(|c| state.base_quat[state.at(c, env)] as f64);
    let v: [f64; 3] = std::array::from_fn(|c| state.base_lin_vel_body[state.at(c, env)] as f64);
    let r = quat_to_mat(q);
    std::array::from_fn(|i| (0..3).map(|k| r[i][k] * v[k]).sum())
}

/// Summed normal contact force of environment `env` from the last step (N).
fn total_normal_force(data: &Data, env: usize) -> f64 {
    (0..data.candidates.len())
        .map(|c| data.contact_normal_force[c * data.stride + env] as f64)
        .sum()
}

/// Joint positions of environment `env` as f64.
fn joints(state: &State, env: usize) -> Vec<f64> {
    (0..state.n_joints)
        .map(|j| state.q[state.at(j, env)] as f64)
        .collect()
}

/// A fixed-base base state at `pos`, identity orientation.
fn fixed_base_at(pos: [f64; 3]) -> BaseState<f64> {
    BaseState {
        pos: V3::new(pos[0], pos[1], pos[2]),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    }
}

/// World position of a point fixed in `body` at joint positions `q` (f64 kinematics).
fn point_world(
    model: &Model,
    ws: &mut Workspace<f64>,
    base: &BaseState<f64>,
    q: &[f64],
    body: usize,
    point: [f64; 3],
) -> [f64; 3] {
    kinematics(model, ws, base, q);
    let p = ws.x_world[body].apply_point(V3::new(point[0], point[1], point[2]));
    [p.x, p.y, p.z]
}

/// Least-squares fit `s(t) = a0 + a1 t + a2 t²`; returns `[a0, a1, a2]`.
fn fit_quadratic(t: &[f64], s: &[f64]) -> [f64; 3] {
    // Normal equations, 3×3, solved by Cramer's rule (t is centred for conditioning).
    let tm = t.iter().sum::<f64>() / t.len() as f64;
    let mut m = [[0.0; 3]; 3];
    let mut r = [0.0; 3];
    for (&ti, &si) in t.iter().zip(s) {
        let x = ti - tm;
        let phi = [1.0, x, x * x];
        for i in 0..3 {
            r[i] += phi[i] * si;
            for k in 0..3 {
                m[i][k] += phi[i] * phi[k];
            }
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    let c: [f64; 3] = std::array::from_fn(|k| {
        let mut mk = m;
        for i in 0..3 {
            mk[i][k] = r[i];
        }
        det(&mk) / d
    });
    // Un-centre: c0 + c1 (t − tm) + c2 (t − tm)².
    [
        c[0] - c[1] * tm + c[2] * tm * tm,
        c[1] - 2.0 * c[2] * tm,
        c[2],
    ]
}

// ---------------------------------------------------------------------------------------------
// 1. Box resting on a plane
// ---------------------------------------------------------------------------------------------

/// A 1 kg box (0.2 × 0.2 × 0.1 m) placed with its bottom corners exactly on the ground drifts
/// horizontally by < 1 mm in 10 s (measured 1.7e-5 m), and its weight is carried by the contacts
/// (Σ normal force = m g within 0.1 %; measured 9.8100 N; it sinks mg/4k = 0.12 mm).
#[test]
fn box_resting_on_plane_does_not_drift() {
    let model = floating(&box_urdf(1.0, [0.2, 0.2, 0.1]));
    let cfg = StepConfig::default();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    assert_eq!(data.candidates.len(), 8);
    set_base_z(&mut state, 0, 0.05);
    let p0 = base_pos(&state, 0);
    let steps = (10.0 / cfg.dt).round() as usize;
    let mut max_drift = 0.0f64;
    for _ in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        let p = base_pos(&state, 0);
        max_drift = max_drift.max((p[0] - p0[0]).hypot(p[1] - p0[1]));
    }
    assert!(!data.nonfinite[0]);
    let fz = total_normal_force(&data, 0);
    let mg = model.total_mass() * g();
    let p = base_pos(&state, 0);
    let sink = 0.05 - p[2];
    eprintln!(
        "box on plane: max horizontal drift {max_drift:.3e} m over 10 s, Σfn {fz:.4} N (mg {mg:.4}), sink {sink:.3e} m (mg/4k {:.3e})",
        mg / 4.0 / cfg.contact_stiffness
    );
    assert!(max_drift < 1e-3, "drift {max_drift} m");
    assert!((fz - mg).abs() < 1e-3 * mg, "Σfn {fz} vs mg {mg}");
}

// ---------------------------------------------------------------------------------------------
// 2. Box on a slope: stick below atan μ, slide with g (sin θ − μ cos θ) above
// ---------------------------------------------------------------------------------------------

/// Runs the 1 kg box on a plane tilted by `theta` about +y (normal `(sin θ, 0, cos θ)`), box
/// aligned with the slope and resting on it, friction `mu`, for `seconds`. Returns the sampled
/// times and displacements along the down-slope direction `(cos θ, 0, −sin θ)`.
fn slope_run(theta: f64, mu: f32, seconds: f64) -> (Vec<f64>, Vec<f64>, f64) {
    let model = floating(&box_urdf(1.0, [0.2, 0.2, 0.1]));
    let cfg = StepConfig {
        ground_normal: [theta.sin(), 0.0, theta.cos()],
        ..StepConfig::default()
    };
    let n = cfg.ground_normal;
    let down = [theta.cos(), 0.0, -theta.sin()];
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    data.friction[0] = mu;
    // Rotation about y by θ takes the box's z axis onto the plane normal.
    let quat = [(theta / 2.0).cos(), 0.0, (theta / 2.0).sin(), 0.0];
    for c in 0..4 {
        let i = state.at(c, 0);
        state.base_quat[i] = quat[c] as f32;
    }
    for c in 0..3 {
        let i = state.at(c, 0);
        state.base_pos[i] = (0.05 * n[c]) as f32;
    }
    let p0 = base_pos(&state, 0);
    let steps = (seconds / cfg.dt).round() as usize;
    let (mut ts, mut ss) = (Vec::new(), Vec::new());
    let mut max_off_plane = 0.0f64;
    for k in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        assert!(!data.nonfinite[0]);
        let d = sub(base_pos(&state, 0), p0);
        ts.push((k + 1) as f64 * cfg.dt);
        ss.push(dot(d, down));
        max_off_plane = max_off_plane.max(dot(d, n).abs());
    }
    (ts, ss, max_off_plane)
}

/// μ = 0.5, θ = 20° and 26° (< atan μ = 26.57°): the box sticks. Tolerance: |displacement along
/// the slope| < 1 mm over 2 s (measured 7.8e-5 m at 20°, 8.1e-5 m at 26°: the settling transient
/// plus a creep of R_t λ_t ≈ 2 µm/s allowed by the friction regularisation).
#[test]
fn box_on_slope_below_friction_angle_sticks() {
    for deg in [20.0f64, 26.0] {
        let (_, s, off) = slope_run(deg.to_radians(), 0.5, 2.0);
        let max_s = s.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        eprintln!("slope {deg}°, μ 0.5: max |s| {max_s:.3e} m over 2 s, max off-plane {off:.3e} m");
        assert!(max_s < 1e-3, "{deg}°: box slid {max_s} m");
    }
}

/// μ = 0.5, θ = 35° and 28° (> atan μ): the box slides with a = g (sin θ − μ cos θ) (1.6088 and
/// 0.2747 m/s²). Tolerance 2 % on a least-squares quadratic fit of the down-slope displacement
/// over t ∈ [0.2, 1.2] s (measured rel err −6.8e-6 at 35°, +4.4e-6 at 28°).
#[test]
fn box_on_slope_above_friction_angle_slides_at_coulomb_rate() {
    let mu = 0.5;
    for deg in [35.0f64, 28.0] {
        let theta = deg.to_radians();
        let (t, s, off) = slope_run(theta, mu as f32, 1.2);
        let (tf, sf): (Vec<f64>, Vec<f64>) = t
            .iter()
            .zip(&s)
            .filter(|(t, _)| **t >= 0.2 - 1e-9)
            .map(|(t, s)| (*t, *s))
            .unzip();
        let a = 2.0 * fit_quadratic(&tf, &sf)[2];
        let expected = g() * (theta.sin() - mu * theta.cos());
        let rel = (a - expected) / expected;
        eprintln!(
            "slope {deg}°, μ 0.5: fitted a {a:.5} m/s², expected {expected:.5}, rel err {rel:+.3e}, off-plane {off:.3e} m"
        );
        assert!(rel.abs() < 0.02, "{deg}°: a {a} vs {expected}");
    }
}

// ---------------------------------------------------------------------------------------------
// 3. Dropped sphere: steady penetration m g / k
// ---------------------------------------------------------------------------------------------

/// A 1 kg sphere of radius 0.1 m dropped from a centre height of 0.5 m settles; its penetration
/// at rest equals the contact model's stated `δ = F / k = m g / k` = 0.4905 mm within 2 %
/// (measured rel err +1.5e-5), its speed after 3 s is < 1e-4 m/s (measured 3.6e-7 m/s) and the
/// contact carries m g within 0.1 % (measured 9.8100 N).
#[test]
fn dropped_sphere_settles_at_stated_penetration() {
    let model = floating(&sphere_urdf(1.0, 0.1));
    let cfg = StepConfig::default();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    assert_eq!(data.candidates.len(), 1);
    set_base_z(&mut state, 0, 0.5);
    let steps = (3.0 / cfg.dt).round() as usize;
    let mut min_z = f64::INFINITY;
    for _ in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        min_z = min_z.min(base_pos(&state, 0)[2]);
    }
    assert!(!data.nonfinite[0]);
    let p = base_pos(&state, 0);
    let v = norm(base_vel_world(&state, 0));
    let depth = 0.1 - p[2];
    let expected = model.total_mass() * g() / cfg.contact_stiffness;
    let rel = (depth - expected) / expected;
    let fz = total_normal_force(&data, 0);
    eprintln!(
        "sphere: penetration {depth:.6e} m, expected {expected:.6e}, rel {rel:+.3e}; |v| {v:.2e} m/s; fn {fz:.4} N; max penetration during impact {:.3e} m; x,y drift {:.1e},{:.1e}",
        0.1 - min_z,
        p[0],
        p[1]
    );
    assert!(rel.abs() < 0.02, "penetration {depth} vs {expected}");
    assert!(v < 1e-4, "still moving at {v} m/s");
    assert!((fz - g()).abs() < 1e-3 * g(), "normal force {fz}");
}

// ---------------------------------------------------------------------------------------------
// 4. Fixed-base G1 under PD: steady-state error τ_gravity / kp
// ---------------------------------------------------------------------------------------------

/// A random pose inside the middle half of every joint's range (SplitMix64 seed 3).
fn random_mid_pose(model: &Model, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix64::new(seed);
    model
        .joints
        .iter()
        .map(|j| {
            let (mid, half) = (0.5 * (j.lower + j.upper), 0.5 * (j.upper - j.lower));
            mid + rng.range(-0.5 * half, 0.5 * half)
        })
        .collect()
}

/// Fixed-base G1 (pelvis welded 2 m above the ground, no contact) under PD with kp = 200 N·m/rad,
/// kd = 5 N·m·s/rad on every joint toward a random in-limit pose, gravity on, 4 s: the error
/// `q* − q` equals `τ_g(q) / kp` with `τ_g` from f64 RNEA at the converged `q` with zero velocity.
/// Tolerance: 2 % where |τ_g| ≥ 0.5 N·m (18 joints, max |τ_g| 8.3 N·m; measured worst rel err
/// 1.2e-5), else 2e-5 rad absolute (measured 7.7e-8 rad).
#[test]
fn fixed_base_pd_steady_state_error_is_gravity_over_kp() {
    let model = g1::load(BaseKind::Fixed).unwrap();
    let nj = model.n_joints();
    let cfg = StepConfig::default();
    let (kp, kd) = (200.0f32, 5.0f32);
    let target = random_mid_pose(&model, 3);
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    set_base_z(&mut state, 0, 2.0);
    for j in 0..nj {
        let i = state.at(j, 0);
        state.q[i] = target[j] as f32;
        data.q_target[i] = target[j] as f32;
        data.kp[i] = kp;
        data.kd[i] = kd;
    }
    let steps = (4.0 / cfg.dt).round() as usize;
    for _ in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
    }
    assert!(!data.nonfinite[0]);
    let max_qd = (0..nj).fold(0.0f32, |m, j| m.max(state.qd[state.at(j, 0)].abs()));
    let q = joints(&state, 0);
    // τ_g = RNEA(q, 0, 0) in f64.
    let mut ws = Workspace::<f64>::new(&model);
    let base = fixed_base_at([0.0, 0.0, 2.0]);
    kinematics(&model, &mut ws, &base, &q);
    external_wrenches(&model, &mut ws, &vec![ExtWrench::zero(); model.n_bodies()]);
    let mut tau_g = vec![0.0; nj];
    rnea(
        &model,
        &mut ws,
        &base,
        &vec![0.0; nj],
        &vec![0.0; nj],
        &mut tau_g,
    );
    let (mut worst_rel, mut worst_abs, mut significant) = (0.0f64, 0.0f64, 0);
    for j in 0..nj {
        let err = data.q_target[state.at(j, 0)] as f64 - q[j];
        let predicted = tau_g[j] / kp as f64;
        if tau_g[j].abs() >= 0.5 {
            significant += 1;
            let rel = (err - predicted).abs() / predicted.abs();
            worst_rel = worst_rel.max(rel);
            assert!(
                rel < 0.02,
                "{}: error {err:.6e} vs τ_g/kp {predicted:.6e} (τ_g {:.3})",
                model.joints[j].name,
                tau_g[j]
            );
        } else {
            worst_abs = worst_abs.max((err - predicted).abs());
            assert!(
                (err - predicted).abs() < 2e-5,
                "{}: error {err:.6e} vs τ_g/kp {predicted:.6e}",
                model.joints[j].name
            );
        }
    }
    let max_tau = tau_g.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    eprintln!(
        "fixed-base PD: {significant} joints with |τ_g| ≥ 0.5 N·m (max {max_tau:.2}), worst rel {worst_rel:.3e}; others worst abs {worst_abs:.2e} rad; max |q̇| {max_qd:.1e}"
    );
    assert!(
        significant >= 8,
        "only {significant} joints carry gravity torque"
    );
}

// ---------------------------------------------------------------------------------------------
// 5. Free G1 standing for 60 s
// ---------------------------------------------------------------------------------------------

/// The free G1 in the stand scenario (stand pose, stand gains, default StepConfig) for 60 s.
/// After settling (t ≥ 15 s): Σ vertical ground reaction = m g within 1 % at every step, the
/// pelvis height stays in a 5 mm band, every joint within its limits (+1e-4 rad), no NaN flag, and
/// the pelvis stays upright (z axis' world z > 0.99); also the pelvis never sinks more than 5 mm
/// below its start (penetration + PD sag). Measured: pelvis z ∈ [0.78346, 0.78347] (band 3.6e-6 m,
/// 3.2 mm below the start 0.78670), worst |Σfz − mg| / mg 4.3e-5, no limit excess (0 rad),
/// min up·z 0.99869, no NaN.
#[test]
fn free_g1_stands_for_60_seconds() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let cfg = StepConfig::default();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    let z0 = base_pos(&state, 0)[2];
    let mg = model.total_mass() * g();
    let steps = (60.0 / cfg.dt).round() as usize;
    let settle = (15.0 / cfg.dt).round() as usize;
    let (mut z_min, mut z_max) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut worst_force = 0.0f64;
    let mut worst_limit = 0.0f64;
    let mut min_up = 1.0f64;
    let nj = model.n_joints();
    for k in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        assert!(!data.nonfinite[0], "NaN flag at step {k}");
        for (j, joint) in model.joints.iter().enumerate() {
            let q = state.q[state.at(j, 0)] as f64;
            worst_limit = worst_limit.max(joint.lower - q).max(q - joint.upper);
        }
        let quat: [f64; 4] = std::array::from_fn(|c| state.base_quat[state.at(c, 0)] as f64);
        let up = quat_to_mat(quat)[2][2];
        min_up = min_up.min(up);
        if k + 1 >= settle {
            let z = base_pos(&state, 0)[2];
            z_min = z_min.min(z);
            z_max = z_max.max(z);
            worst_force = worst_force.max((total_normal_force(&data, 0) - mg).abs() / mg);
        }
    }
    let p = base_pos(&state, 0);
    eprintln!(
        "G1 stand 60 s: pelvis z in [{z_min:.5}, {z_max:.5}] (band {:.2e} m; start {z0:.5}), final x,y {:.4},{:.4}; worst |Σfz − mg|/mg {worst_force:.2e}; worst limit excess {worst_limit:.2e} rad; min up {min_up:.5}; nj {nj}",
        z_max - z_min,
        p[0],
        p[1]
    );
    assert!(z_max - z_min < 5e-3, "pelvis band {}", z_max - z_min);
    assert!(
        z0 - z_min < 5e-3,
        "pelvis sank {} below its start",
        z0 - z_min
    );
    assert!(worst_force < 0.01, "vertical reaction off by {worst_force}");
    assert!(worst_limit < 1e-4, "limit exceeded by {worst_limit}");
    assert!(min_up > 0.99, "tilted: up·z {min_up}");
}

// ---------------------------------------------------------------------------------------------
// 6. Fixed-base G1: static hand compliance J Kp⁻¹ Jᵀ
// ---------------------------------------------------------------------------------------------

/// Settles the fixed-base G1 (pelvis at 2 m) under the stand gains toward the stand pose for 3 s,
/// with `force` (world, N) on the left hand frame's point. Returns the joint positions.
fn hand_run(model: &Model, force: [f32; 3]) -> Vec<f64> {
    let cfg = StepConfig::default();
    let hand = &model.frames[model.frame_index("left_hand_ee").unwrap()];
    let point = hand.pose.pos.map(|x| x as f32);
    let q0 = g1::stand_pose(model);
    let gains = g1::stand_gains(model);
    let mut state = State::new(model, 1);
    let mut data = Data::new(model, &state);
    set_base_z(&mut state, 0, 2.0);
    for (j, (kp, kd)) in gains.iter().enumerate() {
        let i = state.at(j, 0);
        state.q[i] = q0[j] as f32;
        data.q_target[i] = q0[j] as f32;
        data.kp[i] = *kp as f32;
        data.kd[i] = *kd as f32;
    }
    data.set_external_force(0, hand.body, force, point);
    for _ in 0..600 {
        batch::step(model, &cfg, &mut state, &mut data);
    }
    assert!(!data.nonfinite[0]);
    let max_qd = (0..model.n_joints()).fold(0.0f32, |m, j| m.max(state.qd[state.at(j, 0)].abs()));
    assert!(max_qd < 1e-4, "not settled: max |q̇| {max_qd}");
    joints(&state, 0)
}

/// Positional Jacobian (3 × nj, one column per joint) of a point on `body` at `q`, by central
/// differences of f64 kinematics.
fn point_jacobian_fd(
    model: &Model,
    ws: &mut Workspace<f64>,
    base: &BaseState<f64>,
    q: &[f64],
    body: usize,
    point: [f64; 3],
) -> Vec<[f64; 3]> {
    let eps = 1e-6;
    (0..model.n_joints())
        .map(|j| {
            let mut qp = q.to_vec();
            qp[j] += eps;
            let xp = point_world(model, ws, base, &qp, body, point);
            qp[j] -= 2.0 * eps;
            let xm = point_world(model, ws, base, &qp, body, point);
            std::array::from_fn(|c| (xp[c] - xm[c]) / (2.0 * eps))
        })
        .collect()
}

/// A force on the left hand (20 N along x, y, z in turn, and 1 N along z), fixed base, gravity
/// OFF (so the unforced equilibrium is exactly the stand pose and gravity adds no configuration
/// stiffness), stand gains (waist kp 500, arms kp 200).
///
/// * Linear compliance: the static displacement of the hand point matches `J Kp⁻¹ Jᵀ F`, `J` the
///   3×29 positional Jacobian at the unforced equilibrium (central differences of f64
///   kinematics). Tolerance ‖Δx − Δx_pred‖ / ‖Δx_pred‖ < 10 % at 20 N (measured 5.3 %, 3.0 %,
///   7.6 % for x, y, z; |Δx| ≈ 2–3 cm) and < 1 % at 1 N (measured 0.36 %): the gap scales
///   linearly with the force, i.e. it is the geometric nonlinearity of the arm, not a model error.
/// * Exact static balance at the forced equilibrium: `kp (q* − q) = J(q)ᵀ F` per joint to
///   1e-3 N·m (measured ≤ 1.5e-5 N·m, f32 state).
#[test]
fn fixed_base_hand_compliance_matches_j_kpinv_jt() {
    let mut model = g1::load(BaseKind::Fixed).unwrap();
    model.set_gravity([0.0, 0.0, 0.0]);
    let nj = model.n_joints();
    let hand = &model.frames[model.frame_index("left_hand_ee").unwrap()];
    let (body, point) = (hand.body, hand.pose.pos);
    let base = fixed_base_at([0.0, 0.0, 2.0]);
    let mut ws = Workspace::<f64>::new(&model);
    let q_free = hand_run(&model, [0.0; 3]);
    let x_free = point_world(&model, &mut ws, &base, &q_free, body, point);
    let jac = point_jacobian_fd(&model, &mut ws, &base, &q_free, body, point);
    let kp: Vec<f64> = g1::stand_gains(&model).iter().map(|g| g.0).collect();
    for (axis, magnitude, tolerance) in [
        (0, 20.0, 0.10),
        (1, 20.0, 0.10),
        (2, 20.0, 0.10),
        (2, 1.0, 0.01),
    ] {
        let mut f = [0.0f64; 3];
        f[axis] = magnitude;
        let q_f = hand_run(&model, f.map(|x| x as f32));
        let x_f = point_world(&model, &mut ws, &base, &q_f, body, point);
        let dx = sub(x_f, x_free);
        let mut pred = [0.0; 3];
        for j in 0..nj {
            let dq = dot(jac[j], f) / kp[j];
            for c in 0..3 {
                pred[c] += jac[j][c] * dq;
            }
        }
        let rel = norm(sub(dx, pred)) / norm(pred);
        let jac_f = point_jacobian_fd(&model, &mut ws, &base, &q_f, body, point);
        let balance = (0..nj).fold(0.0f64, |m, j| {
            m.max((kp[j] * (q_free[j] - q_f[j]) + dot(jac_f[j], f)).abs())
        });
        eprintln!(
            "hand force {magnitude} N along axis {axis}: Δx {:?} mm, predicted {:?} mm, rel err {rel:.3e}; static balance residual {balance:.2e} N·m",
            dx.map(|v| (v * 1e4).round() / 10.0),
            pred.map(|v| (v * 1e4).round() / 10.0)
        );
        assert!(
            rel < tolerance,
            "{magnitude} N axis {axis}: Δx {dx:?} vs {pred:?}"
        );
        assert!(balance < 1e-3, "static balance residual {balance} N·m");
    }
}

// ---------------------------------------------------------------------------------------------
// 7. Determinism across thread counts
// ---------------------------------------------------------------------------------------------

/// 37 envs of the swing scenario, 200 steps, new upper-body targets every 4 steps.
fn swing_run(threads: usize) -> (State, Vec<f32>) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| {
            let model = g1::load(BaseKind::Floating).unwrap();
            let cfg = StepConfig::default();
            let n = 37;
            let mut state = State::new(&model, n);
            let mut data = Data::new(&model, &state);
            setup_stand(&model, &mut state, &mut data);
            let mut rng = SplitMix64::new(0x5EED);
            for k in 0..200 {
                if k % 4 == 0 {
                    scenario::swing_targets(&model, &mut data, n, &mut rng);
                }
                batch::step(&model, &cfg, &mut state, &mut data);
            }
            assert!(data.nonfinite[..n].iter().all(|b| !b));
            (state, data.contact_normal_force.clone())
        })
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// 1 thread and 2 threads give bit-identical states and contact forces (measured: identical).
#[test]
fn swing_is_bit_identical_for_one_and_two_threads() {
    let (a, fa) = swing_run(1);
    let (b, fb) = swing_run(2);
    for (name, x, y) in [
        ("base_pos", &a.base_pos, &b.base_pos),
        ("base_quat", &a.base_quat, &b.base_quat),
        ("lin", &a.base_lin_vel_body, &b.base_lin_vel_body),
        ("ang", &a.base_ang_vel_body, &b.base_ang_vel_body),
        ("q", &a.q, &b.q),
        ("qd", &a.qd, &b.qd),
        ("contact_normal_force", &fa, &fb),
    ] {
        assert_eq!(bits(x), bits(y), "{name} differs between 1 and 2 threads");
    }
    // The run did something: the envs diverged from each other (different targets).
    assert_ne!(a.q[0], a.q[1]);
}

// ---------------------------------------------------------------------------------------------
// 8. NaN is a flag, not a panic
// ---------------------------------------------------------------------------------------------

/// A NaN in one environment's q̇ (env 5, and env 20 in another lane group): the step returns,
/// exactly those environments are flagged, and every other environment's state is finite and
/// bit-identical to a run without the NaN (measured: flags exact, others bit-identical).
#[test]
fn nan_in_one_env_sets_only_its_flag() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let cfg = StepConfig::default();
    let n = 37;
    let bad = [5usize, 20];
    let run = |poison: bool| {
        let mut state = State::new(&model, n);
        let mut data = Data::new(&model, &state);
        setup_stand(&model, &mut state, &mut data);
        for _ in 0..10 {
            batch::step(&model, &cfg, &mut state, &mut data);
        }
        if poison {
            for &e in &bad {
                let i = state.at(3, e);
                state.qd[i] = f32::NAN;
            }
        }
        let mut flags = Vec::new();
        for _ in 0..3 {
            batch::step(&model, &cfg, &mut state, &mut data);
            flags.push(data.nonfinite[..n].to_vec());
        }
        (state, flags)
    };
    let (clean, clean_flags) = run(false);
    let (poisoned, flags) = run(true);
    assert!(clean_flags.iter().flatten().all(|f| !f));
    for step_flags in &flags {
        for e in 0..n {
            assert_eq!(step_flags[e], bad.contains(&e), "env {e} flag");
        }
    }
    let mut identical = true;
    for e in (0..n).filter(|e| !bad.contains(e)) {
        for j in 0..model.n_joints() {
            let (a, b) = (clean.q[clean.at(j, e)], poisoned.q[poisoned.at(j, e)]);
            assert!(b.is_finite(), "env {e} joint {j} not finite");
            identical &= a.to_bits() == b.to_bits();
        }
        for c in 0..3 {
            let (a, b) = (
                clean.base_pos[clean.at(c, e)],
                poisoned.base_pos[poisoned.at(c, e)],
            );
            assert!(b.is_finite());
            identical &= a.to_bits() == b.to_bits();
        }
    }
    eprintln!("NaN isolation: clean envs bit-identical to the clean run: {identical}");
    assert!(identical, "a NaN env changed other envs' results");
}

// ---------------------------------------------------------------------------------------------
// 9. Force injection persists and reads back
// ---------------------------------------------------------------------------------------------

/// A 1 kg sphere in zero gravity, 10 m above the ground; env 0 pushed by 3 N along world x at its
/// centre, env 1 given a pure torque of 0.02 N·m about z, env 2 left alone. Every wrench reads
/// back unchanged after each of 100 steps; env 0 accelerates at F/m (v = 1.5 m/s after 0.5 s,
/// tolerance 1e-5, measured ≤ 1e-6), env 1 spins up at τ/I (ω = 2.5 rad/s, tolerance 1e-4) without
/// translating, env 2 stays exactly at rest; after env 0's force is cleared its velocity stays.
#[test]
fn external_force_persists_across_steps_and_reads_back() {
    let mut model = floating(&sphere_urdf(1.0, 0.1));
    model.set_gravity([0.0, 0.0, 0.0]);
    let cfg = StepConfig::default();
    let mut state = State::new(&model, 3);
    let mut data = Data::new(&model, &state);
    for e in 0..3 {
        set_base_z(&mut state, e, 10.0);
    }
    let (f, point, torque) = ([3.0f32, 0.0, 0.0], [0.0f32; 3], [0.0f32, 0.0, 0.02]);
    data.set_external_force(0, 0, f, point);
    data.set_external_torque(1, 0, torque);
    let expected = [
        [f, point, [0.0; 3]],
        [[0.0; 3], [0.0; 3], torque],
        [[0.0; 3]; 3],
    ];
    for (e, w) in expected.iter().enumerate() {
        assert_eq!(data.external_wrench(e, 0), *w, "env {e} before stepping");
    }
    for k in 0..100 {
        batch::step(&model, &cfg, &mut state, &mut data);
        for (e, w) in expected.iter().enumerate() {
            assert_eq!(data.external_wrench(e, 0), *w, "env {e} after step {k}");
        }
    }
    let t = 100.0 * cfg.dt;
    let v0 = base_vel_world(&state, 0);
    let v1 = base_vel_world(&state, 1);
    let w1 = state.base_ang_vel_body[state.at(2, 1)] as f64;
    let inertia = 0.4 * 1.0 * 0.1 * 0.1;
    eprintln!(
        "force injection: env 0 v {v0:?} (expected [{:.3}, 0, 0]); env 1 ω_z {w1:.6} (expected {:.6}), |v| {:.1e}",
        3.0 * t,
        0.02 / inertia * t,
        norm(v1)
    );
    assert!((v0[0] - 3.0 * t).abs() < 1e-5 && v0[1].abs() < 1e-9 && v0[2].abs() < 1e-9);
    assert!((w1 - 0.02 / inertia * t).abs() < 1e-4);
    assert!(norm(v1) < 1e-9);
    assert_eq!(norm(base_vel_world(&state, 2)), 0.0);
    assert_eq!(base_pos(&state, 2), [0.0, 0.0, 10.0]);
    // Clearing the force stops the acceleration.
    data.set_external_force(0, 0, [0.0; 3], [0.0; 3]);
    assert_eq!(data.external_wrench(0, 0), [[0.0; 3]; 3]);
    for _ in 0..20 {
        batch::step(&model, &cfg, &mut state, &mut data);
    }
    let v_after = base_vel_world(&state, 0);
    assert!((v_after[0] - v0[0]).abs() < 1e-6, "{v_after:?} vs {v0:?}");
}
