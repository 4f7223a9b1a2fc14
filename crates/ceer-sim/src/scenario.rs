//! Reproducible scenarios shared by benchmarks, rollouts and tests: `stand` (the G1 under PD on
//! flat ground) and `swing` (the same with random upper-body targets, so contacts and the solver
//! work every step).

use crate::batch::{Data, State};
use crate::dynamics::{BaseState, Workspace, kinematics};
use crate::g1;
use crate::model::Model;
use crate::rng::SplitMix64;
use crate::spatial::{Sv, V3};
use crate::step::contact_candidates;

/// Which scenario.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scenario {
    /// Stand still under PD.
    Stand,
    /// Stand with upper-body PD targets re-drawn every policy step.
    Swing,
}

/// Height of the lowest contact candidate above the ground at the initial state (m).
pub const INITIAL_CLEARANCE: f64 = 0.0005;
/// Amplitude of the swing scenario's upper-body target noise (rad).
pub const SWING_NOISE: f64 = 0.3;

/// Base height that puts the lowest contact candidate `INITIAL_CLEARANCE` above z = 0 with the
/// base upright at joint positions `q`.
pub fn standing_base_height(model: &Model, q: &[f64]) -> f64 {
    let mut ws = Workspace::<f64>::new(model);
    let base = BaseState {
        pos: V3::zero(),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    };
    kinematics(model, &mut ws, &base, q);
    let lowest = contact_candidates(model)
        .iter()
        .map(|c| {
            let p = ws.x_world[c.body].apply_point(V3::new(
                c.pos_body[0],
                c.pos_body[1],
                c.pos_body[2],
            ));
            p.z - c.radius
        })
        .fold(f64::INFINITY, f64::min);
    INITIAL_CLEARANCE - lowest
}

/// Puts every environment in the G1 stand pose with the stand gains, targets at the pose.
pub fn setup_stand(model: &Model, state: &mut State, data: &mut Data) {
    let q0 = g1::stand_pose(model);
    let gains = g1::stand_gains(model);
    let z0 = standing_base_height(model, &q0);
    for e in 0..state.stride {
        for c in 0..3 {
            let i = state.at(c, e);
            state.base_pos[i] = if c == 2 { z0 as f32 } else { 0.0 };
            state.base_lin_vel_body[i] = 0.0;
            state.base_ang_vel_body[i] = 0.0;
        }
        for c in 0..4 {
            let i = state.at(c, e);
            state.base_quat[i] = if c == 0 { 1.0 } else { 0.0 };
        }
        for (j, (kp, kd)) in gains.iter().enumerate() {
            let i = state.at(j, e);
            state.q[i] = q0[j] as f32;
            state.qd[i] = 0.0;
            data.q_target[i] = q0[j] as f32;
            data.kp[i] = *kp as f32;
            data.kd[i] = *kd as f32;
            data.tau[i] = 0.0;
        }
    }
}

/// Draws new upper-body targets around the stand pose (the swing scenario's per-policy-step noise).
pub fn swing_targets(model: &Model, data: &mut Data, n_envs: usize, rng: &mut SplitMix64) {
    let q0 = g1::stand_pose(model);
    for (j, joint) in model.joints.iter().enumerate() {
        if !g1::is_upper_body(&joint.name) {
            continue;
        }
        for e in 0..n_envs {
            let target = q0[j] + rng.range(-SWING_NOISE, SWING_NOISE);
            data.q_target[j * data.stride + e] = target.clamp(joint.lower, joint.upper) as f32;
        }
    }
}
