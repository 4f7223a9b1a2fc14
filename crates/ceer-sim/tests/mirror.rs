//! `ceer_sim::mirror`'s maps are the G1's left–right symmetry: on a symmetrised copy of the model
//! a standing G1 with an asymmetric pose, velocities, targets and a push, and its mirror image
//! driven by the mirrored targets and push, stay each other's mirror through PD actuation and
//! foot contact. (The G1's own model is symmetric only to CAD precision: the torso's centre of
//! mass is 0.68 mm off the symmetry plane, the waist yaw link's 0.47 mm, the knees' inertias
//! differ by 9e-5 kg·m², the shoulder joints' origins by 1e-5 m. The test measures that too.)

use ceer_sim::batch::{self, Data, State};
use ceer_sim::mirror::{self, JointMirror};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::setup_stand;
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, Model, g1};

/// `P R P` for a row-major rotation, `P = diag(1, −1, 1)`.
fn mirror_rot(r: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let p = [1.0, -1.0, 1.0];
    std::array::from_fn(|i| std::array::from_fn(|j| r[i][j] * p[i] * p[j]))
}

/// The model with every right-side body and joint frame replaced by the mirror of its left
/// partner, and the bodies on the symmetry plane made symmetric.
fn symmetrized(mut model: Model) -> Model {
    let partner = |names: &[String], n: &str| {
        names
            .iter()
            .position(|x| *x == mirror::partner_name(n))
            .unwrap()
    };
    let body_names: Vec<String> = model.bodies.iter().map(|b| b.name.clone()).collect();
    for i in 0..model.bodies.len() {
        let k = partner(&body_names, &body_names[i]);
        let mut m = model.bodies[i].inertia;
        m.com = mirror::polar(m.com);
        m.inertia[3] = -m.inertia[3];
        m.inertia[5] = -m.inertia[5];
        if k == i {
            // On the plane: the average of the body and its own mirror.
            let a = model.bodies[i].inertia;
            for c in 0..3 {
                m.com[c] = 0.5 * (a.com[c] + m.com[c]);
            }
            for c in 0..6 {
                m.inertia[c] = 0.5 * (a.inertia[c] + m.inertia[c]);
            }
            model.bodies[i].inertia = m;
        } else if body_names[i].starts_with("left_") {
            model.bodies[k].inertia = m;
        }
    }
    let joint_names: Vec<String> = model.joints.iter().map(|j| j.name.clone()).collect();
    for j in 0..model.joints.len() {
        let k = partner(&joint_names, &joint_names[j]);
        if joint_names[j].starts_with("left_") {
            let o = model.joints[j].origin;
            model.joints[k].origin.pos = mirror::polar(o.pos);
            model.joints[k].origin.rot = mirror_rot(o.rot);
        }
    }
    model.rebuild_params();
    model
}

fn read3(buf: &[f32], s: usize, e: usize) -> [f64; 3] {
    std::array::from_fn(|c| buf[c * s + e] as f64)
}

fn write3(buf: &mut [f32], s: usize, e: usize, v: [f64; 3]) {
    for c in 0..3 {
        buf[c * s + e] = v[c] as f32;
    }
}

#[test]
fn the_g1_joint_mirror_pairs_left_and_right_and_keeps_the_stand_pose() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let m = JointMirror::of(&model).unwrap();
    let name = |j: usize| model.joints[j].name.as_str();
    for j in 0..model.n_joints() {
        assert_eq!(m.perm[m.perm[j]], j, "an involution");
        assert_eq!(name(m.perm[j]), mirror::partner_name(name(j)));
        let want =
            if name(j).contains("pitch") || name(j).contains("knee") || name(j).contains("elbow") {
                1.0
            } else {
                -1.0
            };
        assert_eq!(m.sign[j], want, "{}", name(j));
    }
    let q0 = g1::stand_pose(&model);
    assert_eq!(m.apply(&q0), q0, "the stand pose is its own mirror");
}

/// Runs env 0 and its mirror image for 0.5 s on `model`; returns the largest gaps between env 1
/// and the mirror of env 0: base position (m), orientation (quaternion components), joint
/// angles (rad), and how far the joints moved (rad).
fn mirror_gaps(model: &Model, in_air: bool, solver_iterations: usize) -> (f64, f64, f64, f64) {
    let model = model.clone();
    let m = JointMirror::of(&model).unwrap();
    let cfg = StepConfig {
        solver_iterations,
        ..StepConfig::default()
    };
    let mut state = State::new(&model, 2);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    let s = state.stride;
    let nj = model.n_joints();
    let mut rng = SplitMix64::new(4);
    let q0: Vec<f64> = (0..nj).map(|j| state.q[j * s] as f64).collect();
    let q: Vec<f64> = q0.iter().map(|v| v + rng.range(-0.1, 0.1)).collect();
    let qd: Vec<f64> = (0..nj).map(|_| rng.range(-0.5, 0.5)).collect();
    let target: Vec<f64> = q0.iter().map(|v| v + rng.range(-0.2, 0.2)).collect();
    let (mq, mqd, mt) = (m.apply(&q), m.apply(&qd), m.apply(&target));
    for j in 0..nj {
        state.q[j * s] = q[j] as f32;
        state.qd[j * s] = qd[j] as f32;
        data.q_target[j * s] = target[j] as f32;
        state.q[j * s + 1] = mq[j] as f32;
        state.qd[j * s + 1] = mqd[j] as f32;
        data.q_target[j * s + 1] = mt[j] as f32;
    }
    if in_air {
        // 2 m up: 0.5 s of free fall covers 1.23 m, so no contact.
        for e in 0..2 {
            state.base_pos[2 * s + e] += 2.0;
        }
    }
    let lin = [0.05, 0.08, 0.0];
    let ang = [0.1, -0.05, 0.2];
    write3(&mut state.base_lin_vel_body, s, 0, lin);
    write3(&mut state.base_ang_vel_body, s, 0, ang);
    write3(&mut state.base_lin_vel_body, s, 1, mirror::polar(lin));
    write3(&mut state.base_ang_vel_body, s, 1, mirror::axial(ang));
    let elbow = |side: &str| {
        model
            .bodies
            .iter()
            .position(|b| b.name == format!("{side}_elbow_link"))
            .unwrap()
    };
    let (force, point) = ([8.0, 15.0, -5.0], [0.05, 0.02, 0.0]);
    let to32 = |v: [f64; 3]| v.map(|x| x as f32);
    data.set_external_force(0, elbow("left"), to32(force), to32(point));
    data.set_external_force(
        1,
        elbow("right"),
        to32(mirror::polar(force)),
        to32(mirror::polar(point)),
    );
    for _ in 0..100 {
        batch::step(&model, &cfg, &mut state, &mut data);
    }
    assert!(!data.nonfinite[0] && !data.nonfinite[1]);
    let pos_gap = {
        let (a, b) = (read3(&state.base_pos, s, 0), read3(&state.base_pos, s, 1));
        let ma = mirror::polar(a);
        (0..3).map(|c| (ma[c] - b[c]).abs()).fold(0.0, f64::max)
    };
    let quat =
        |e: usize| -> [f64; 4] { std::array::from_fn(|c| state.base_quat[c * s + e] as f64) };
    let mq0 = mirror::quat(quat(0));
    let q1 = quat(1);
    let quat_gap = (0..4).map(|c| (mq0[c] - q1[c]).abs()).fold(0.0, f64::max);
    let qa: Vec<f64> = (0..nj).map(|j| state.q[j * s] as f64).collect();
    let qb: Vec<f64> = (0..nj).map(|j| state.q[j * s + 1] as f64).collect();
    let joint_gap = m
        .apply(&qa)
        .iter()
        .zip(&qb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let moved = (0..nj).map(|j| (qa[j] - q[j]).abs()).fold(0.0, f64::max);
    (pos_gap, quat_gap, joint_gap, moved)
}

/// Env 0: the stand with random joint offsets (±0.1 rad), joint rates and base velocities,
/// random targets and a 20 N push on the left elbow; env 1: its mirror image; 0.5 s (100 steps).
/// - In the air, on the symmetrised model, the mirror of env 0 is env 1 to f32 rounding
///   (bound 1e-6; measured 2.4e-7).
/// - On the ground the contact impulses come from projected Gauss–Seidel sweeps, which visit the
///   candidates in an order the mirror permutes (left foot first), so an unconverged solve is
///   not exactly symmetric. With 300 sweeps the gap is 7.7e-6 m (base), 2.2e-5 (quaternion) and
///   9.2e-6 rad (joints): bound 1e-4. With the default 30 sweeps it is 1.6e-4 m, 1.2e-4 and
///   1.8e-5 rad, most of it from the first impact (bound 1e-3, a 5× regression).
/// - The G1's own model adds its CAD asymmetry: 4.0e-4 m, 3.0e-4, 4.8e-5 rad at 30 sweeps. A
///   mirror-symmetric policy or data augmentation can rely on the simulator's symmetry to
///   about 1e-3 over half a second, far below anything a policy observes.
#[test]
fn a_pushed_g1_and_its_mirror_image_stay_mirrored() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let sym = symmetrized(model.clone());
    let cases = [
        ("symmetrised, in the air", mirror_gaps(&sym, true, 30), 1e-6),
        (
            "symmetrised, 300 sweeps",
            mirror_gaps(&sym, false, 300),
            1e-4,
        ),
        ("symmetrised, 30 sweeps", mirror_gaps(&sym, false, 30), 1e-3),
        ("G1 model, 30 sweeps", mirror_gaps(&model, false, 30), 1e-3),
    ];
    for (name, (pos, quat, joint, moved), bound) in cases {
        eprintln!(
            "{name}: base {pos:.2e} m, quaternion {quat:.2e}, joints {joint:.2e} rad (joints moved up to {moved:.3} rad)"
        );
        assert!(
            moved > 0.05,
            "{name}: the joints must move for the test to mean anything"
        );
        for (what, gap) in [("base", pos), ("quaternion", quat), ("joints", joint)] {
            assert!(gap < bound, "{name}: {what} gap {gap:e} above {bound:e}");
        }
    }
}
