//! The batched stages evaluated in `f64`, environment by environment, from the `f32`
//! struct-of-arrays buffers of [`State`] and [`Data`]: the reference the `f32` paths (the SIMD CPU
//! batch and the wgpu kernels) are compared with. Every function reads one environment's inputs
//! exactly as [`crate::batch::step`] does (PD targets and gains, armature scales, feed-forward
//! torques, external wrenches, payload and centre-of-mass shifts, friction), widens them to `f64`
//! and runs the scalar algorithms of [`crate::dynamics`] and [`crate::step`].

use crate::dynamics::{self, BaseState, ExtWrench, Workspace};
use crate::model::{HasParams, Model};
use crate::spatial::{Inertia, Sv, V3};
use crate::step::{self as cstep, StepConfig, StepInputs, StepScratch, contact_candidates};
use crate::{Data, State};

/// The contact stage's outputs, `[rows][stride]` each, candidates in
/// [`contact_candidates`] order.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactPoints {
    /// Lowest point of each candidate's sphere, world (m), `[n_candidates * 3][stride]`.
    pub point: Vec<f32>,
    /// Penetration below the ground plane (m; negative when clear), `[n_candidates][stride]`.
    pub depth: Vec<f32>,
    /// Velocity of that point (fixed to its body), world (m/s), `[n_candidates * 3][stride]`.
    pub velocity: Vec<f32>,
}

/// A body's extra inertia (payload or centre-of-mass shift) of one environment, at most
/// [`dynamics::MAX_EXTRA_INERTIA`].
pub type ExtraInertia = [Option<(usize, Inertia<f64>)>; dynamics::MAX_EXTRA_INERTIA];

/// Contact-stage reference in f64 from the f32 states: lowest sphere points, penetration and
/// point velocities (from the body velocities, independent of the GPU's Jacobian rows).
pub fn contacts_f64(model: &Model, cfg: &StepConfig, state: &State) -> ContactPoints {
    let s = state.stride;
    let cands = contact_candidates(model);
    let nc = cands.len();
    let mut out = ContactPoints {
        point: vec![0.0; 3 * nc * s],
        depth: vec![0.0; nc * s],
        velocity: vec![0.0; 3 * nc * s],
    };
    let mut ws = Workspace::<f64>::new(model);
    let n = V3::new(
        cfg.ground_normal[0],
        cfg.ground_normal[1],
        cfg.ground_normal[2],
    );
    for e in 0..state.n_envs {
        let (base, q, qd) = env_state_f64(model, state, e);
        dynamics::kinematics(model, &mut ws, &base, &q);
        dynamics::velocities(model, &mut ws, &base, &qd);
        for (c, cand) in cands.iter().enumerate() {
            let x = ws.x_world[cand.body];
            let p = cand.pos_body;
            let centre = x.apply_point(V3::new(p[0], p[1], p[2]));
            let depth = cand.radius - (n.dot(centre) - cfg.ground_offset);
            let point = centre.sub(n.scale(cand.radius));
            let local = x.inv_apply_point(point);
            let v = ws.vel[cand.body];
            let vw = x.rot.mul_vec(v.lin.add(v.ang.cross(local)));
            for (a, (pa, va)) in [(point.x, vw.x), (point.y, vw.y), (point.z, vw.z)]
                .into_iter()
                .enumerate()
            {
                out.point[(3 * c + a) * s + e] = pa as f32;
                out.velocity[(3 * c + a) * s + e] = va as f32;
            }
            out.depth[c * s + e] = depth as f32;
        }
    }
    out
}

/// Environment `e`'s base state, joint positions and joint velocities in `f64`.
pub fn env_state_f64(
    model: &Model,
    state: &State,
    e: usize,
) -> (BaseState<f64>, Vec<f64>, Vec<f64>) {
    let s = state.stride;
    let v = |buf: &[f32], c: usize| buf[c * s + e] as f64;
    let v3 = |buf: &[f32], c: usize| V3::new(v(buf, c), v(buf, c + 1), v(buf, c + 2));
    let base = BaseState {
        pos: v3(&state.base_pos, 0),
        quat: std::array::from_fn(|c| v(&state.base_quat, c)),
        twist: Sv {
            ang: v3(&state.base_ang_vel_body, 0),
            lin: v3(&state.base_lin_vel_body, 0),
        },
    };
    let nj = model.n_joints();
    let q = (0..nj).map(|j| v(&state.q, j)).collect();
    let qd = (0..nj).map(|j| v(&state.qd, j)).collect();
    (base, q, qd)
}

/// The external wrenches of environment `e` in `f64`.
pub fn ext_wrenches_f64(model: &Model, data: &Data, e: usize) -> Vec<ExtWrench<f64>> {
    (0..model.n_bodies())
        .map(|b| {
            let w = data.external_wrench(e, b);
            let r = |k: usize| V3::new(w[k][0] as f64, w[k][1] as f64, w[k][2] as f64);
            ExtWrench {
                force_world: r(0),
                point_body: r(1),
                torque_world: r(2),
            }
        })
        .collect()
}

/// Environment `e`'s payload and centre-of-mass shifts in `f64` (as [`crate::batch::step`] builds
/// them in `f32`).
pub fn extra_inertia_f64(model: &Model, data: &Data, e: usize) -> ExtraInertia {
    let s = data.stride;
    let col3 = |buf: &[f32], row: usize| {
        V3::new(
            buf[row * s + e] as f64,
            buf[(row + 1) * s + e] as f64,
            buf[(row + 2) * s + e] as f64,
        )
    };
    let p = &model.p64;
    let mut out = [None; dynamics::MAX_EXTRA_INERTIA];
    out[0] = data.payload_body.map(|b| {
        let pos = col3(&data.payload_pos_body, 0);
        (b, dynamics::point_mass(data.payload_mass[e] as f64, pos))
    });
    for (k, body) in data.com_shift_bodies.iter().enumerate() {
        out[1 + k] = body.map(|b| {
            let inv_mass = if p.mass[b] > 0.0 {
                1.0 / p.mass[b]
            } else {
                0.0
            };
            let com = V3::new(p.h[b][0], p.h[b][1], p.h[b][2]).scale(inv_mass);
            (
                b,
                dynamics::com_shift(p.mass[b], com, col3(&data.com_shift_body, 3 * k)),
            )
        });
    }
    out
}

/// The CPU step in `f64`, environment by environment (the scalar [`cstep::step`]), from a batch's
/// `f32` state and step inputs; the inputs are held fixed over the steps.
pub struct F64Batch<'a> {
    model: &'a Model,
    cfg: &'a StepConfig,
    template: State,
    envs: Vec<F64Env>,
    sc: StepScratch<f64>,
    cands: Vec<cstep::ContactCandidate>,
}

/// One environment's `f64` state and step inputs.
struct F64Env {
    base: BaseState<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    q_target: Vec<f64>,
    kp: Vec<f64>,
    kd: Vec<f64>,
    armature_extra: Vec<f64>,
    tau: Vec<f64>,
    ext: Vec<ExtWrench<f64>>,
    friction: f64,
    extra_inertia: ExtraInertia,
}

impl<'a> F64Batch<'a> {
    /// The `f64` copy of every environment of `state` with the step inputs of `data`.
    pub fn new(model: &'a Model, cfg: &'a StepConfig, state: &State, data: &Data) -> Self {
        let s = state.stride;
        let nj = model.n_joints();
        let nb0 = model.n_base_dofs();
        let arm = &<f64 as HasParams>::params(model).armature_dof;
        let envs = (0..state.n_envs)
            .map(|e| {
                let (base, q, qd) = env_state_f64(model, state, e);
                let col =
                    |buf: &[f32]| -> Vec<f64> { (0..nj).map(|j| buf[j * s + e] as f64).collect() };
                let ext = ext_wrenches_f64(model, data, e);
                let extra_inertia = extra_inertia_f64(model, data, e);
                F64Env {
                    base,
                    q,
                    qd,
                    q_target: col(&data.q_target),
                    kp: col(&data.kp),
                    kd: col(&data.kd),
                    armature_extra: (0..nj)
                        .map(|j| (data.armature_scale[j * s + e] as f64 - 1.0) * arm[nb0 + j])
                        .collect(),
                    tau: col(&data.tau),
                    ext,
                    friction: data.friction[e] as f64,
                    extra_inertia,
                }
            })
            .collect();
        let cands = contact_candidates(model);
        F64Batch {
            model,
            cfg,
            template: state.clone(),
            envs,
            sc: StepScratch::new(model, cands.len()),
            cands,
        }
    }

    /// One physics step of every environment.
    pub fn step(&mut self) {
        for env in &mut self.envs {
            self.sc.ws.extra_inertia = env.extra_inertia;
            let inputs = StepInputs {
                q_target: &env.q_target,
                kp: &env.kp,
                kd: &env.kd,
                armature_extra: &env.armature_extra,
                tau_ff: &env.tau,
                ext: &env.ext,
                friction: env.friction,
            };
            cstep::step(
                self.model,
                self.cfg,
                &self.cands,
                &mut self.sc,
                &mut env.base,
                &mut env.q,
                &mut env.qd,
                &inputs,
            );
        }
    }

    /// The `f64` states rounded to `f32` in a [`State`].
    pub fn state(&self) -> State {
        let mut st = self.template.clone();
        let s = st.stride;
        for (e, env) in self.envs.iter().enumerate() {
            let b = &env.base;
            for (c, v) in [b.pos.x, b.pos.y, b.pos.z].into_iter().enumerate() {
                st.base_pos[c * s + e] = v as f32;
            }
            for c in 0..4 {
                st.base_quat[c * s + e] = b.quat[c] as f32;
            }
            let (l, a) = (b.twist.lin, b.twist.ang);
            for (c, (lv, av)) in [(l.x, a.x), (l.y, a.y), (l.z, a.z)].into_iter().enumerate() {
                st.base_lin_vel_body[c * s + e] = lv as f32;
                st.base_ang_vel_body[c * s + e] = av as f32;
            }
            for j in 0..env.q.len() {
                st.q[j * s + e] = env.q[j] as f32;
                st.qd[j * s + e] = env.qd[j] as f32;
            }
        }
        st
    }
}

/// `q̈` of every environment evaluated in f64 (rounded to f32 for comparison), `[nv][stride]`.
pub fn forward_dynamics_f64(model: &Model, state: &State, data: &Data) -> Vec<f32> {
    let s = state.stride;
    let mut out = vec![0.0f32; model.nv() * s];
    let mut ws = Workspace::<f64>::new(model);
    let nj = model.n_joints();
    for e in 0..state.n_envs {
        let (base, q, qd) = env_state_f64(model, state, e);
        let tau: Vec<f64> = (0..nj).map(|j| data.tau[j * s + e] as f64).collect();
        let ext = ext_wrenches_f64(model, data, e);
        dynamics::forward_dynamics(model, &mut ws, &base, &q, &qd, &tau, &ext);
        for k in 0..model.nv() {
            out[k * s + e] = ws.rhs[k] as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{BaseKind, batch, g1, scenario};

    /// Largest `|a − b|` over the first `n_envs` columns of `rows` rows.
    fn max_diff(a: &[f32], b: &[f32], rows: usize, stride: usize, n_envs: usize) -> f32 {
        (0..rows)
            .flat_map(|r| (0..n_envs).map(move |e| r * stride + e))
            .map(|i| (a[i] - b[i]).abs())
            .fold(0.0, f32::max)
    }

    /// The `f64` reference follows the `f32` batch on a standing G1 with a hand push: the same
    /// inputs, read the same way, to `f32` rounding.
    #[test]
    fn f64_reference_follows_the_f32_batch() {
        let model = g1::load(BaseKind::Floating).unwrap();
        let cfg = StepConfig::default();
        let mut state = State::new(&model, 3);
        let mut data = Data::new(&model, &state);
        scenario::setup_stand(&model, &mut state, &mut data);
        let hand = &model.frames[model.frame_index(g1::HAND_FRAMES[0]).unwrap()];
        data.set_external_force(1, hand.body, [0.0, 20.0, 0.0], [0.0; 3]);

        batch::forward_dynamics(&model, &state, &mut data);
        let qdd64 = forward_dynamics_f64(&model, &state, &data);
        let s = state.stride;
        assert!(max_diff(&qdd64, &data.qdd, model.nv(), s, 3) < 1e-2);

        let mut f64_batch = F64Batch::new(&model, &cfg, &state, &data);
        for _ in 0..5 {
            batch::step(&model, &cfg, &mut state, &mut data);
            f64_batch.step();
        }
        let st64 = f64_batch.state();
        let nj = model.n_joints();
        assert!(max_diff(&st64.q, &state.q, nj, s, 3) < 1e-4);
        assert!(max_diff(&st64.base_pos, &state.base_pos, 3, s, 3) < 1e-5);
    }
}
