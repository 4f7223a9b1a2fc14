//! The `foxglove.JointStates` messages of a frame: the measured joint states and the PD targets.

use ceer_sim::batch::{Data, State};
use ceer_sim::model::Model;

use super::messages::{JointState, JointStates, Time, round6};

/// `/joint_states` of environment `env`: per joint (model order) the position, the velocity and,
/// as the effort, the explicit torque estimate `kp (q* − q) − kd q̇ + τ_ff` clipped to the
/// joint's effort limit (the step itself uses an implicit version).
pub(super) fn joint_states(
    model: &Model,
    state: &State,
    data: &Data,
    env: usize,
    stamp: Time,
) -> JointStates {
    let joints = model
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let i = state.at(j, env);
            let (q, qd) = (f64::from(state.q[i]), f64::from(state.qd[i]));
            let target = f64::from(data.q_target[i]);
            let pd = f64::from(data.kp[i]) * (target - q) - f64::from(data.kd[i]) * qd
                + f64::from(data.tau[i]);
            let limit = joint.effort;
            let torque = if limit.is_finite() {
                pd.clamp(-limit, limit)
            } else {
                pd
            };
            JointState {
                name: joint.name.clone(),
                position: Some(round6(q)),
                velocity: Some(round6(qd)),
                effort: Some(round6(torque)),
            }
        })
        .collect();
    JointStates {
        timestamp: stamp,
        joints,
    }
}

/// `/joint_targets` of environment `env`: per joint (model order) the PD position target `q*` as
/// the position (the official schema has no target field, so the targets are a second
/// `foxglove.JointStates` topic, as ROS drivers publish commands beside states).
pub(super) fn joint_targets(
    model: &Model,
    state: &State,
    data: &Data,
    env: usize,
    stamp: Time,
) -> JointStates {
    let joints = model
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| JointState {
            name: joint.name.clone(),
            position: Some(round6(f64::from(data.q_target[state.at(j, env)]))),
            velocity: None,
            effort: None,
        })
        .collect();
    JointStates {
        timestamp: stamp,
        joints,
    }
}
