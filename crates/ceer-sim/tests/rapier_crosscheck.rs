//! Cross-check of the G1 dynamics against rapier3d 0.36, an independent reduced-coordinate engine
//! (Featherstone-style multibody with its own mass matrix, Jacobians and Coriolis terms).
//!
//! The same G1 is built as a rapier multibody with the pelvis welded to the world (fixed base), no
//! colliders, no joint limits or motors, rapier's default joint damping switched off, and the
//! masses, CoMs, inertias, joint frames, axes and rotor armature taken from OUR merged model
//! (`model.bodies[b].inertia`, `model.joints[j].origin / axis / armature`), so that only the
//! dynamics algorithms differ. Both start from the same state (joints within limits, random joint
//! velocities) and swing freely under gravity (−Z) for 0.2 s; one scenario adds constant joint
//! torques (applied in rapier as equal and opposite body torques about the joint axis).
//!
//! Rapier integrates with a first-order scheme (semi-implicit Euler with a linearly implicit
//! Coriolis/gyroscopic term) in f32, so the trajectories agree only to O(dt). We integrate our
//! model twice: with semi-implicit Euler at rapier's dt (the closest scheme) and with RK4 at
//! dt = 0.1 ms (the reference trajectory; its O(dt⁴) error is negligible next to rapier's O(dt)).
//! The test also re-runs rapier at half the step and checks that its distance to the reference
//! shrinks about linearly: that convergence is what shows the two models describe the same
//! dynamics (a modelling mismatch leaves a dt-independent gap, see the negative control at the
//! end, which a plain absolute tolerance of 1e-2 rad would miss).
//!
//! Scenarios: free swing (with armature), constant joint torques (with armature), free swing
//! without armature, and the negative control (rapier given a 5 % heavier torso).

#![allow(clippy::needless_range_loop)]

use ceer_sim::dynamics::{BaseState, ExtWrench, Workspace, forward_dynamics, kinematics};
use ceer_sim::model::Pose as SimPose;
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::{BaseKind, Model, g1};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{Mat3, Quat, Vec3};
use rapier3d::math::Pose;
use rapier3d::prelude::{
    GenericJointBuilder, JointAxesMask, MassProperties, MultibodyJointHandle, PhysicsWorld,
    RigidBodyBuilder, RigidBodyHandle,
};

/// Duration of the comparison (s).
const DURATION: f64 = 0.2;

/// Where the pelvis is welded (identity rotation, so gravity is −Z in the pelvis frame too).
fn fixed_base() -> BaseState<f64> {
    BaseState {
        pos: V3::new(0.0, 0.0, 1.0),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    }
}

fn to_glam_pose(p: &SimPose) -> Pose {
    let r = &p.rot;
    let m = Mat3::from_cols(
        Vec3::new(r[0][0] as f32, r[1][0] as f32, r[2][0] as f32),
        Vec3::new(r[0][1] as f32, r[1][1] as f32, r[2][1] as f32),
        Vec3::new(r[0][2] as f32, r[1][2] as f32, r[2][2] as f32),
    );
    Pose::from_parts(
        Vec3::new(p.pos[0] as f32, p.pos[1] as f32, p.pos[2] as f32),
        Quat::from_mat3(&m).normalize(),
    )
}

fn v3f(a: [f64; 3]) -> Vec3 {
    Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32)
}

/// The G1 as a rapier multibody (fixed pelvis).
struct RapierG1 {
    world: PhysicsWorld,
    /// Rigid body per model body.
    bodies: Vec<RigidBodyHandle>,
    /// Multibody joint per model joint.
    joints: Vec<MultibodyJointHandle>,
    /// Joint axis in the child body frame, per joint.
    axes: Vec<Vec3>,
}

impl RapierG1 {
    fn new(model: &Model, q0: &[f64], qd0: &[f64], dt: f64) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vec3::new(
            model.gravity[0] as f32,
            model.gravity[1] as f32,
            model.gravity[2] as f32,
        );
        world.integration_parameters.dt = dt as f32;
        world.integration_parameters.num_solver_iterations = 8;

        // Body poses at q0 from our kinematics (rapier re-derives them from its joint coordinates;
        // this only makes the inserted bodies start where they will be).
        let mut ws = Workspace::<f64>::new(model);
        kinematics(model, &mut ws, &fixed_base(), q0);
        let mut bodies = Vec::new();
        for (b, body) in model.bodies.iter().enumerate() {
            let x = &ws.x_world[b];
            let pose = SimPose {
                rot: std::array::from_fn(|i| [x.rot.r[i].x, x.rot.r[i].y, x.rot.r[i].z]),
                pos: [x.pos.x, x.pos.y, x.pos.z],
            };
            let builder = if b == 0 {
                RigidBodyBuilder::fixed()
            } else {
                let i = &body.inertia;
                let [xx, yy, zz, xy, xz, yz] = i.inertia.map(|v| v as f32);
                let tensor = Mat3::from_cols(
                    Vec3::new(xx, xy, xz),
                    Vec3::new(xy, yy, yz),
                    Vec3::new(xz, yz, zz),
                );
                RigidBodyBuilder::dynamic().additional_mass_properties(
                    MassProperties::with_inertia_matrix(v3f(i.com), i.mass as f32, tensor),
                )
            };
            let rb = builder.pose(to_glam_pose(&pose)).can_sleep(false).build();
            bodies.push(world.bodies.insert(rb));
        }

        // Revolute joints about the local X axis of both joint frames, X rotated onto our axis.
        let mut joints = Vec::new();
        let mut axes = Vec::new();
        for (j, joint) in model.joints.iter().enumerate() {
            let axis = v3f(joint.axis).normalize();
            let rot = Quat::from_rotation_arc(Vec3::X, axis);
            let frame1 = to_glam_pose(&joint.origin) * Pose::from_rotation(rot);
            let frame2 = Pose::from_rotation(rot);
            let data = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(frame1)
                .local_frame2(frame2)
                .contacts_enabled(false)
                .build();
            let parent = model.bodies[j + 1].parent.expect("non-root body");
            let h = world
                .multibody_joints
                .insert(bodies[parent], bodies[j + 1], data, true)
                .expect("tree joint accepted");
            joints.push(h);
            axes.push(axis);
        }

        // Initial joint state, armature, no default damping (rapier adds 0.1 on angular DoFs).
        let link_id = *world
            .multibody_joints
            .rigid_body_link(bodies[1])
            .expect("body 1 is a multibody link");
        // The root starts as a free joint; forward kinematics turns it into a fixed one (the pelvis
        // body is fixed) and renumbers the DoFs.
        world
            .multibody_joints
            .get_multibody_mut(link_id.multibody)
            .unwrap()
            .forward_kinematics(&world.bodies, true);
        let assembly: Vec<usize> = joints
            .iter()
            .map(|&h| {
                let (mb, link) = world.multibody_joints.get(h).unwrap();
                mb.link(link).unwrap().assembly_id()
            })
            .collect();
        let mb = world
            .multibody_joints
            .get_multibody_mut(link_id.multibody)
            .unwrap();
        assert_eq!(
            mb.ndofs(),
            model.n_joints(),
            "fixed root: one DoF per joint"
        );
        mb.damping_mut().fill(0.0);
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (j, &k) in assembly.iter().enumerate() {
            disp[k] = q0[j] as f32;
            mb.armature_mut()[k] = model.joints[j].armature as f32;
            mb.generalized_velocity_mut()[k] = qd0[j] as f32;
        }
        mb.apply_displacements(&disp);
        mb.forward_kinematics(&world.bodies, true);
        mb.update_rigid_bodies(&mut world.bodies, true);

        let out = Self {
            world,
            bodies,
            joints,
            axes,
        };
        let q = out.q();
        for j in 0..model.n_joints() {
            assert!((q[j] - q0[j]).abs() < 1e-6, "rapier initial q");
        }
        // Rapier's link poses at q0 agree with our kinematics (frames and sign conventions).
        for (b, &h) in out.bodies.iter().enumerate() {
            let p = out.world.bodies[h].position().translation;
            let ours = ws.x_world[b].pos;
            let d = (p - Vec3::new(ours.x as f32, ours.y as f32, ours.z as f32)).length();
            assert!(d < 1e-5, "body {b} position differs by {d} m at q0");
        }
        out
    }

    /// Joint angles (rapier's AngX coordinate, since X is the joint axis).
    fn q(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|&h| {
                let (mb, link) = self.world.multibody_joints.get(h).unwrap();
                mb.link(link).unwrap().joint().coords()[3] as f64
            })
            .collect()
    }

    fn qd(&self) -> Vec<f64> {
        self.joints
            .iter()
            .map(|&h| {
                let (mb, link) = self.world.multibody_joints.get(h).unwrap();
                mb.generalized_velocity()[mb.link(link).unwrap().assembly_id()] as f64
            })
            .collect()
    }

    /// One rapier step with joint torques `tau`, applied as a couple: +τ·axis on the child body,
    /// −τ·axis on the parent (world-frame axis at the start of the step).
    fn step(&mut self, model: &Model, tau: &[f64]) {
        for &h in &self.bodies {
            self.world.bodies[h].reset_torques(false);
        }
        for (j, &t) in tau.iter().enumerate() {
            if t == 0.0 {
                continue;
            }
            let child = self.bodies[j + 1];
            let parent = self.bodies[model.bodies[j + 1].parent.unwrap()];
            let axis_world = self.world.bodies[child].position().rotation * self.axes[j];
            let torque = axis_world * t as f32;
            self.world.bodies[child].add_torque(torque, true);
            self.world.bodies[parent].add_torque(-torque, true);
        }
        self.world.step();
    }
}

/// q̈ of our model (fixed base) at (q, q̇) under torques τ.
fn accel(model: &Model, ws: &mut Workspace<f64>, q: &[f64], qd: &[f64], tau: &[f64]) -> Vec<f64> {
    let ext = vec![ExtWrench::<f64>::zero(); model.n_bodies()];
    forward_dynamics(model, ws, &fixed_base(), q, qd, tau, &ext);
    ws.rhs.clone()
}

/// Our trajectory sampled every `sample_every` steps of size dt (semi-implicit Euler or RK4).
#[allow(clippy::too_many_arguments)]
fn our_trajectory(
    model: &Model,
    q0: &[f64],
    qd0: &[f64],
    tau: &[f64],
    dt: f64,
    steps: usize,
    rk4: bool,
    sample_every: usize,
) -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut ws = Workspace::<f64>::new(model);
    let (mut q, mut qd) = (q0.to_vec(), qd0.to_vec());
    let mut out = vec![(q.clone(), qd.clone())];
    let axpy = |x: &[f64], h: f64, d: &[f64]| -> Vec<f64> {
        x.iter().zip(d).map(|(a, b)| a + h * b).collect()
    };
    for k in 1..=steps {
        if rk4 {
            let a1 = accel(model, &mut ws, &q, &qd, tau);
            let (q2, v2) = (axpy(&q, 0.5 * dt, &qd), axpy(&qd, 0.5 * dt, &a1));
            let a2 = accel(model, &mut ws, &q2, &v2, tau);
            let (q3, v3) = (axpy(&q, 0.5 * dt, &v2), axpy(&qd, 0.5 * dt, &a2));
            let a3 = accel(model, &mut ws, &q3, &v3, tau);
            let (q4, v4) = (axpy(&q, dt, &v3), axpy(&qd, dt, &a3));
            let a4 = accel(model, &mut ws, &q4, &v4, tau);
            for i in 0..q.len() {
                q[i] += dt / 6.0 * (qd[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]);
                qd[i] += dt / 6.0 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]);
            }
        } else {
            let a = accel(model, &mut ws, &q, &qd, tau);
            for i in 0..q.len() {
                qd[i] += dt * a[i];
                q[i] += dt * qd[i];
            }
        }
        if k % sample_every == 0 {
            out.push((q.clone(), qd.clone()));
        }
    }
    out
}

fn rapier_trajectory(
    model: &Model,
    q0: &[f64],
    qd0: &[f64],
    tau: &[f64],
    dt: f64,
    steps: usize,
    sample_every: usize,
) -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut sim = RapierG1::new(model, q0, qd0, dt);
    let mut out = vec![(sim.q(), sim.qd())];
    for k in 1..=steps {
        sim.step(model, tau);
        if k % sample_every == 0 {
            out.push((sim.q(), sim.qd()));
        }
    }
    out
}

/// Worst |Δq| (rad) and |Δq̇| (rad/s) over joints and samples, and the joint where |Δq| peaks.
fn max_diff(a: &[(Vec<f64>, Vec<f64>)], b: &[(Vec<f64>, Vec<f64>)]) -> (f64, f64, usize) {
    assert_eq!(a.len(), b.len());
    let (mut dq, mut dv, mut worst_joint) = (0.0f64, 0.0f64, 0);
    for ((qa, va), (qb, vb)) in a.iter().zip(b) {
        for j in 0..qa.len() {
            let e = (qa[j] - qb[j]).abs();
            if e > dq {
                dq = e;
                worst_joint = j;
            }
            dv = dv.max((va[j] - vb[j]).abs());
        }
    }
    (dq, dv, worst_joint)
}

fn initial_state(model: &Model, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q0 = model
        .joints
        .iter()
        .map(|j| {
            let mid = 0.5 * (j.lower + j.upper);
            let half = 0.25 * (j.upper - j.lower);
            mid + rng.random_range(-half..half)
        })
        .collect();
    let qd0 = (0..model.n_joints())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    (q0, qd0)
}

/// Runs one scenario and returns (rapier@1ms vs RK4 reference, rapier@1ms vs our Euler@1ms,
/// rapier@0.5ms vs RK4 reference) as worst |Δq| in rad.
fn scenario(name: &str, model: &Model, tau: &[f64], seed: u64) -> [f64; 3] {
    scenario_with(name, model, model, tau, seed)
}

/// As [`scenario`], with rapier built from `rapier_model` (for the negative control).
fn scenario_with(
    name: &str,
    model: &Model,
    rapier_model: &Model,
    tau: &[f64],
    seed: u64,
) -> [f64; 3] {
    let (q0, qd0) = initial_state(model, seed);
    let dt = 1e-3;
    let steps = (DURATION / dt).round() as usize;
    // Reference: RK4 at dt/10, sampled at rapier's steps.
    let reference = our_trajectory(model, &q0, &qd0, tau, dt / 10.0, steps * 10, true, 10);
    let euler = our_trajectory(model, &q0, &qd0, tau, dt, steps, false, 1);
    let rapier = rapier_trajectory(rapier_model, &q0, &qd0, tau, dt, steps, 1);
    let rapier_half = rapier_trajectory(rapier_model, &q0, &qd0, tau, dt / 2.0, steps * 2, 2);
    // How far the robot moves, to put the errors in scale.
    let (travel, _, _) = max_diff(&reference, &vec![reference[0].clone(); reference.len()]);

    let (e_ref, v_ref, j_ref) = max_diff(&rapier, &reference);
    let (e_euler, v_euler, _) = max_diff(&rapier, &euler);
    let (e_half, v_half, _) = max_diff(&rapier_half, &reference);
    let (e_ours, _, _) = max_diff(&euler, &reference);
    eprintln!(
        "{name}: max joint travel over {DURATION} s = {travel:.3} rad\n\
         \x20 rapier dt=1ms   vs our RK4 (0.1 ms): max|Δq| = {e_ref:.2e} rad (at {}), max|Δq̇| = {v_ref:.2e} rad/s\n\
         \x20 rapier dt=1ms   vs our semi-implicit Euler dt=1ms: max|Δq| = {e_euler:.2e} rad, max|Δq̇| = {v_euler:.2e} rad/s\n\
         \x20 rapier dt=0.5ms vs our RK4 (0.1 ms): max|Δq| = {e_half:.2e} rad, max|Δq̇| = {v_half:.2e} rad/s\n\
         \x20 (our semi-implicit Euler dt=1ms vs our RK4: max|Δq| = {e_ours:.2e} rad)",
        model.joints[j_ref].name
    );
    [e_ref, e_euler, e_half]
}

/// Tolerances, justified by the O(dt) integrators (our own semi-implicit Euler at 1 ms is 5e-3 to
/// 2e-2 rad from the converged trajectory over 0.2 s, rapier's scheme about 1e-3):
/// * rapier at 1 ms within 1e-2 rad of the converged reference (measured 6e-4 to 3.5e-3);
/// * halving rapier's step brings it closer to the reference, ratio ≤ 0.75 (first order gives 0.5;
///   measured 0.50–0.52);
/// * rapier at 1 ms within `tol_euler` of our semi-implicit Euler at the same step (the two
///   first-order schemes treat the velocity terms differently, so this gap is the larger one).
fn check(errors: [f64; 3], tol_euler: f64) {
    let [e_ref, e_euler, e_half] = errors;
    assert!(e_ref < 1e-2, "rapier vs reference: {e_ref:e} rad");
    assert!(
        e_euler < tol_euler,
        "rapier vs our Euler: {e_euler:e} rad > {tol_euler:e}"
    );
    assert!(
        e_half < 0.75 * e_ref,
        "halving rapier's dt does not converge to our trajectory: {e_half:e} vs {e_ref:e}"
    );
}

#[test]
fn g1_fixed_base_free_swing_matches_rapier() {
    let model = g1::load(BaseKind::Fixed).expect("G1 loads");
    let tau = vec![0.0; model.n_joints()];
    check(
        scenario("G1 fixed base, gravity, zero torque", &model, &tau, 1),
        1e-2,
    );
}

#[test]
fn g1_fixed_base_constant_torques_match_rapier() {
    let model = g1::load(BaseKind::Fixed).expect("G1 loads");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // 1 % of each joint's effort limit, random sign: enough to move every joint visibly.
    let tau: Vec<f64> = model
        .joints
        .iter()
        .map(|j| 0.01 * j.effort * if rng.random_bool(0.5) { 1.0 } else { -1.0 })
        .collect();
    check(
        scenario("G1 fixed base, gravity, constant torques", &model, &tau, 3),
        1e-2,
    );
}

#[test]
fn g1_fixed_base_without_armature_matches_rapier() {
    let mut model = g1::load(BaseKind::Fixed).expect("G1 loads");
    model.clear_armature();
    let tau = vec![0.0; model.n_joints()];
    check(
        scenario(
            "G1 fixed base, no armature, gravity, zero torque",
            &model,
            &tau,
            4,
        ),
        5e-2,
    );
}

/// Negative control: the same comparison with a deliberate modelling error in rapier must fail:
/// the gap to the reference does not shrink with rapier's step. The error: the torso body
/// (waist_pitch joint's body, with the head, logo and IMU links merged in) 5 % heavier, mass and
/// inertia, CoM unchanged. This shows the convergence check can see a small inertial mismatch.
#[test]
fn rapier_crosscheck_detects_a_model_mismatch() {
    let model = g1::load(BaseKind::Fixed).expect("G1 loads");
    let mut wrong = model.clone();
    let torso = wrong
        .bodies
        .iter()
        .position(|b| b.name == "torso_link")
        .expect("torso body");
    let i = &mut wrong.bodies[torso].inertia;
    i.mass *= 1.05;
    i.inertia = i.inertia.map(|v| v * 1.05);
    wrong.rebuild_params();
    let tau = vec![0.0; model.n_joints()];
    let [e_ref, _, e_half] = scenario_with(
        "negative control: rapier with a 5 % heavier torso",
        &model,
        &wrong,
        &tau,
        1,
    );
    // The absolute 1e-2 rad bound alone would not see this error (measured 2.1e-3 rad at 1 ms, vs
    // 6.3e-4 for the true model); the convergence check does: the gap stays (1.8e-3 at 0.5 ms,
    // ratio 0.85 instead of 0.5).
    assert!(
        e_half > 0.75 * e_ref,
        "mismatch looks like convergence: {e_half:e} vs {e_ref:e}"
    );
    assert!(e_ref > 2e-3, "mismatch barely visible: {e_ref:e} rad");
}
