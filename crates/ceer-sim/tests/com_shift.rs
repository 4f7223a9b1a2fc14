//! Per-environment centre-of-mass shifts (`Data::com_shift_*`, the G1's pelvis and torso CoM
//! randomisation). Truth: the same model with the body's inertial origin moved in the model
//! itself (the URDF path, `BodyInertia::com`, rebuilt parameters). Stepping the batch with the
//! shift in `Data` must follow the moved model, and a zero shift must change nothing.

#![allow(clippy::needless_range_loop)]

use ceer_sim::batch::{self, Data, MAX_COM_SHIFTS, State};
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, Model, g1};

const SHIFTS: [[f64; 3]; MAX_COM_SHIFTS] = [[0.02, -0.015, 0.01], [-0.02, 0.02, -0.012]];

/// A standing G1 with PD at the stand pose, a torso payload, both slots configured.
fn setup(model: &Model, shifts_in_data: bool, bodies: [usize; 2]) -> (State, Data) {
    let mut state = State::new(model, 1);
    let mut data = Data::new(model, &state);
    let q0 = g1::stand_pose(model);
    // In the air: smooth free-floating dynamics, no contact events to amplify differences.
    state.base_pos[2 * state.stride] = 2.0;
    // The deployed gains: the stand gains' kp 200 on the light wrists is a fast, lightly damped
    // mode that makes any 1e-6 difference grow, hiding what is compared.
    let act = g1::deployed_actuation(model).unwrap();
    for j in 0..model.n_joints() {
        let i = state.at(j, 0);
        state.q[i] = q0[j] as f32;
        data.q_target[i] = q0[j] as f32 + 0.05;
        data.kp[i] = act.kp[j] as f32;
        data.kd[i] = act.kd[j] as f32;
    }
    state.base_ang_vel_body[0] = 0.3;
    state.base_lin_vel_body[state.stride] = 0.2;
    data.payload_body = Some(bodies[1]);
    data.payload_mass[0] = 1.5;
    data.payload_pos_body[0] = 0.05;
    data.com_shift_bodies = bodies.map(Some);
    if shifts_in_data {
        for (k, d) in SHIFTS.iter().enumerate() {
            for c in 0..3 {
                data.com_shift_body[(3 * k + c) * state.stride] = d[c] as f32;
            }
        }
    }
    (state, data)
}

fn run(model: &Model, state: &mut State, data: &mut Data, steps: usize) -> Vec<f32> {
    // No joint-limit rows: a joint grazing its limit switches a constraint on or off on a 1e-7
    // difference, and the trajectories part for that reason alone.
    let cfg = StepConfig {
        joint_limits: false,
        ..StepConfig::default()
    };
    for _ in 0..steps {
        batch::step(model, &cfg, state, data);
    }
    // Environment 0's column of every state row (the other lanes are padding).
    let s = state.stride;
    [
        &state.q,
        &state.qd,
        &state.base_pos,
        &state.base_quat,
        &state.base_lin_vel_body,
        &state.base_ang_vel_body,
    ]
    .iter()
    .flat_map(|buf| buf.iter().step_by(s).copied())
    .collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn a_shift_in_data_moves_the_body_like_a_moved_model() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let torso = model.frames[model.frame_index("torso_link").unwrap()].body;
    let bodies = [0, torso];
    let mut moved = model.clone();
    for (k, &b) in bodies.iter().enumerate() {
        for c in 0..3 {
            moved.bodies[b].inertia.com[c] += SHIFTS[k][c];
        }
    }
    moved.rebuild_params();
    let (mut s_data, mut d_data) = setup(&model, true, bodies);
    let (mut s_model, mut d_model) = setup(&moved, false, bodies);
    let (mut s_plain, mut d_plain) = setup(&model, false, bodies);
    let steps = 50;
    let with_shift = run(&model, &mut s_data, &mut d_data, steps);
    let truth = run(&moved, &mut s_model, &mut d_model, steps);
    let unshifted = run(&model, &mut s_plain, &mut d_plain, steps);
    let err = max_abs_diff(&with_shift, &truth);
    let effect = max_abs_diff(&unshifted, &truth);
    eprintln!(
        "after {steps} steps: shift in Data vs moved model {err:.2e}, effect of the shift {effect:.2e}"
    );
    assert!(effect > 1e-3, "the shift must matter: {effect}");
    // f32 rounding of the two routes (the moved model's parameters against base + delta).
    assert!(err < effect / 100.0, "{err} against an effect of {effect}");
}

#[test]
fn a_zero_shift_changes_nothing() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let torso = model.frames[model.frame_index("torso_link").unwrap()].body;
    let (mut a, mut da) = setup(&model, false, [0, torso]);
    let (mut b, mut db) = setup(&model, false, [0, torso]);
    db.com_shift_bodies = [None; MAX_COM_SHIFTS];
    let x = run(&model, &mut a, &mut da, 50);
    let y = run(&model, &mut b, &mut db, 50);
    assert_eq!(max_abs_diff(&x, &y), 0.0);
}
