//! Stage-by-stage comparison of the GPU kernels with the CPU f32 batched path on the same random
//! states (`ceer_sim::bench::randomize`).

use ceer_sim::dynamics::{self, BaseState, ExtWrench, Workspace};
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::{Data, Model, State, batch, bench::randomize};

use crate::{GpuContext, GpuError, GpuSim};

/// The difference of one stage's outputs between the backends.
#[derive(Clone, Debug, PartialEq)]
pub struct StageDiff {
    /// Stage name (`kinematics`, `forward-dynamics`).
    pub stage: String,
    /// Largest per-environment `max_i |gpu_i − cpu_i| / max(max_i |cpu_i|, floor)`: the difference
    /// relative to the scale of that environment's output vector (the headline figure).
    pub max_rel_diff: f64,
    /// Largest element-wise `|gpu − cpu| / max(|cpu|, floor)` (stricter: small components of
    /// an ill-conditioned solve carry the rounding of the large ones).
    pub max_rel_diff_elementwise: f64,
    /// Largest `|gpu − cpu|`.
    pub max_abs_diff: f64,
    /// The floor of the relative measure (outputs' natural unit: 1 m, 1, 1 rad/s²).
    pub floor: f64,
    /// Largest `|cpu|` (scale of the outputs).
    pub max_abs_value: f64,
    /// Number of values compared.
    pub count: usize,
    /// The same measure between the CPU f32 path and an f64 evaluation of the same states: the
    /// f32 rounding floor the GPU difference should be compared with (where computed).
    pub cpu_f32_vs_f64: Option<f64>,
}

/// Both backends on the same states.
#[derive(Clone, Debug, PartialEq)]
pub struct ParityReport {
    /// Adapter name.
    pub adapter: String,
    /// Backend (Vulkan, Metal, ...).
    pub backend: String,
    /// Environments compared.
    pub n_envs: usize,
    /// Seed of the random states.
    pub seed: u64,
    /// Per-stage differences.
    pub stages: Vec<StageDiff>,
}

impl ParityReport {
    /// The largest relative difference over all stages.
    pub fn max_rel_diff(&self) -> f64 {
        self.stages
            .iter()
            .map(|s| s.max_rel_diff)
            .fold(0.0, f64::max)
    }
}

/// Compares `gpu` with `cpu` over the first `n_envs` columns of `rows` rows of stride `stride`.
pub fn compare(
    stage: &str,
    gpu: &[f32],
    cpu: &[f32],
    rows: usize,
    stride: usize,
    n_envs: usize,
    floor: f64,
) -> StageDiff {
    let mut d = StageDiff {
        stage: stage.into(),
        max_rel_diff: 0.0,
        max_rel_diff_elementwise: 0.0,
        max_abs_diff: 0.0,
        floor,
        max_abs_value: 0.0,
        count: 0,
        cpu_f32_vs_f64: None,
    };
    for e in 0..n_envs {
        let (mut env_abs, mut env_scale) = (0.0f64, floor);
        for r in 0..rows {
            let (g, c) = (gpu[r * stride + e] as f64, cpu[r * stride + e] as f64);
            let abs = if g.to_bits() == c.to_bits() {
                0.0
            } else if g.is_finite() && c.is_finite() {
                (g - c).abs()
            } else {
                f64::INFINITY
            };
            d.max_abs_diff = d.max_abs_diff.max(abs);
            d.max_rel_diff_elementwise = d.max_rel_diff_elementwise.max(abs / c.abs().max(floor));
            d.max_abs_value = d.max_abs_value.max(c.abs());
            env_abs = env_abs.max(abs);
            env_scale = env_scale.max(c.abs());
            d.count += 1;
        }
        d.max_rel_diff = d.max_rel_diff.max(env_abs / env_scale);
    }
    d
}

/// Runs kinematics and forward dynamics on `n_envs` random states (seed `seed`, plus an
/// external hand force on every environment) on both backends and compares them.
pub fn run(
    ctx: &GpuContext,
    model: &Model,
    n_envs: usize,
    seed: u64,
) -> Result<ParityReport, GpuError> {
    let mut state = State::new(model, n_envs);
    let mut data = Data::new(model, &state);
    randomize(model, &mut state, &mut data, seed);
    let nb = model.n_bodies();
    for e in 0..n_envs {
        let k = e as f32 / n_envs.max(1) as f32;
        data.set_external_force(e, nb - 1, [10.0 * k, 20.0, -5.0], [0.05, 0.0, 0.01]);
        data.set_external_torque(e, 1, [0.0, 2.0 * k, 1.0]);
    }
    let sim = GpuSim::new(ctx, model, n_envs)?;
    let s = state.stride;
    let mut stages = Vec::new();

    batch::kinematics(model, &state, &mut data);
    let poses = sim.forward_kinematics(&state)?;
    let pos = compare(
        "kinematics",
        &poses.pos,
        &data.body_pos_world,
        nb * 3,
        s,
        n_envs,
        1.0,
    );
    let rot = compare(
        "kinematics",
        &poses.rot,
        &data.body_rot_world,
        nb * 9,
        s,
        n_envs,
        1.0,
    );
    stages.push(merge(pos, rot));

    batch::forward_dynamics(model, &state, &mut data);
    let qdd = sim.forward_dynamics(&state, &data)?;
    let mut fd = compare(
        "forward-dynamics",
        &qdd,
        &data.qdd,
        model.nv(),
        s,
        n_envs,
        1.0,
    );
    let qdd64 = forward_dynamics_f64(model, &state, &data);
    let floor64 = compare("", &data.qdd, &qdd64, model.nv(), s, n_envs, 1.0);
    fd.cpu_f32_vs_f64 = Some(floor64.max_rel_diff);
    stages.push(fd);
    Ok(ParityReport {
        adapter: ctx.adapter_name().into(),
        backend: ctx.backend(),
        n_envs,
        seed,
        stages,
    })
}

fn merge(a: StageDiff, b: StageDiff) -> StageDiff {
    StageDiff {
        stage: a.stage,
        max_rel_diff: a.max_rel_diff.max(b.max_rel_diff),
        max_rel_diff_elementwise: a.max_rel_diff_elementwise.max(b.max_rel_diff_elementwise),
        max_abs_diff: a.max_abs_diff.max(b.max_abs_diff),
        floor: a.floor,
        max_abs_value: a.max_abs_value.max(b.max_abs_value),
        count: a.count + b.count,
        cpu_f32_vs_f64: None,
    }
}

/// `q̈` of every environment evaluated in f64 (rounded to f32 for comparison), `[nv][stride]`.
pub fn forward_dynamics_f64(model: &Model, state: &State, data: &Data) -> Vec<f32> {
    let s = state.stride;
    let mut out = vec![0.0f32; model.nv() * s];
    let mut ws = Workspace::<f64>::new(model);
    let nj = model.n_joints();
    for e in 0..state.n_envs {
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
        let q: Vec<f64> = (0..nj).map(|j| v(&state.q, j)).collect();
        let qd: Vec<f64> = (0..nj).map(|j| v(&state.qd, j)).collect();
        let tau: Vec<f64> = (0..nj).map(|j| v(&data.tau, j)).collect();
        let ext: Vec<ExtWrench<f64>> = (0..model.n_bodies())
            .map(|b| {
                let w = data.external_wrench(e, b);
                let r = |k: usize| V3::new(w[k][0] as f64, w[k][1] as f64, w[k][2] as f64);
                ExtWrench {
                    force_world: r(0),
                    point_body: r(1),
                    torque_world: r(2),
                }
            })
            .collect();
        dynamics::forward_dynamics(model, &mut ws, &base, &q, &qd, &tau, &ext);
        for k in 0..model.nv() {
            out[k * s + e] = ws.rhs[k] as f32;
        }
    }
    out
}
