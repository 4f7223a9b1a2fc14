//! Stage-by-stage comparison of the GPU kernels with the CPU f32 batched path on the same random
//! states (`ceer_sim::bench::randomize`), and of short stepped horizons from perturbed standing
//! G1 states with ground contact, PD targets and hand forces ([`stepped_states`]).
//!
//! # Relative difference of states
//! The state is split into component groups with a natural unit each: base position (m), base
//! quaternion (1), base linear velocity (m/s), base angular velocity (rad/s), joint positions
//! (rad), joint velocities (rad/s). Per environment and group the difference is
//! `max_i |gpu_i − cpu_i| / max(max_i |cpu_i|, 1)`: relative to the group's scale in that
//! environment, absolute (in the group's unit) below 1. A horizon's figure is the maximum over
//! groups and environments, leaving out the *rounding-sensitive* environments: those whose CPU
//! f32 trajectory is already further than the tolerance from the CPU f64 trajectory of the same
//! initial state, or from the CPU f32 trajectory with the initial velocities perturbed by
//! [`PERTURBATION`] (1e-6 relative). They sit on a discontinuity of the step (an actuator
//! crossing its effort limit drops the implicit PD term; a contact or limit row switching on)
//! that f32 rounding decides, so no f32 implementation can be expected to follow them; they are
//! counted ([`HorizonDiff::rounding_sensitive_envs`]) and the all-environment figure is
//! reported beside.

use ceer_sim::reference::{F64Batch, contacts_f64, forward_dynamics_f64};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::setup_stand;
use ceer_sim::step::{StepConfig, contact_candidates};
use ceer_sim::{Data, Model, State, batch, bench::randomize, g1};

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

/// The state difference after a number of steps from the same initial states.
#[derive(Clone, Debug, PartialEq)]
pub struct HorizonDiff {
    /// Physics steps (run on the GPU as one policy step of this many substeps: one submit).
    pub steps: usize,
    /// Largest relative difference over groups and the environments that are not rounding
    /// sensitive (see the module docs); the figure the tolerance applies to.
    pub max_rel_diff: f64,
    /// The same per component group: (name, max_rel_diff).
    pub groups: Vec<(String, f64)>,
    /// The largest difference over all environments, rounding-sensitive ones included.
    pub max_rel_diff_all_envs: f64,
    /// Environments whose CPU f32 trajectory is already more than the tolerance away from the
    /// CPU f64 trajectory of the same initial state, or from the CPU f32 trajectory with
    /// velocities perturbed by [`PERTURBATION`] (a rounding-decided discontinuity).
    pub rounding_sensitive_envs: usize,
    /// The same measure between the CPU f32 step and an f64 step of the same initial states
    /// (over the environments that are not rounding sensitive): how far f32 rounding alone moves
    /// the state over the horizon.
    pub cpu_f32_vs_f64: Option<f64>,
    /// The same between the CPU f32 step and itself from velocities perturbed by
    /// [`PERTURBATION`] (relative).
    pub cpu_f32_vs_perturbed: Option<f64>,
    /// Environments whose state the CPU flagged non-finite (should be 0).
    pub nonfinite_cpu: usize,
    /// Environments the GPU flagged non-finite (should be 0).
    pub nonfinite_gpu: usize,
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
    /// Stepped horizons (for a fixed base the root stays welded; the legs still touch the ground).
    pub horizons: Vec<HorizonDiff>,
    /// Dispatch chunks the GPU ran the batch in (more than one exercises the chunked scratch).
    pub n_chunks: usize,
}

impl ParityReport {
    /// The largest relative difference over all stages and horizons.
    pub fn max_rel_diff(&self) -> f64 {
        self.stages
            .iter()
            .map(|s| s.max_rel_diff)
            .chain(self.horizons.iter().map(|h| h.max_rel_diff))
            .fold(0.0, f64::max)
    }
}

/// The acceptance tolerance of a stage or horizon figure (`max_rel_diff`): 1e-6 kinematics (the
/// kernels are bit-identical on lavapipe), 1e-4 forward dynamics, 1e-5 contact points, 1e-3
/// contact forces and stepped states.
pub fn tolerance(stage: &str) -> f64 {
    match stage {
        "kinematics" => 1e-6,
        "forward-dynamics" => 1e-4,
        "contacts" => 1e-5,
        _ => 1e-3,
    }
}

impl ParityReport {
    /// Whether every stage and horizon is within [`tolerance`] and no environment went
    /// non-finite.
    pub fn passes(&self) -> bool {
        self.stages
            .iter()
            .all(|s| s.max_rel_diff <= tolerance(&s.stage))
            && self.horizons.iter().all(|h| {
                h.max_rel_diff <= tolerance("step") && h.nonfinite_cpu == 0 && h.nonfinite_gpu == 0
            })
    }
}

/// Relative perturbation of the initial velocities of the second sensitivity probe (≈ 8 f32 ulp).
pub const PERTURBATION: f64 = 1e-6;

/// Horizons compared by [`run`] (physics steps).
pub const HORIZONS: [usize; 3] = [1, 5, 20];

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

    // Contacts on the stepped scenario's states (most candidates near the ground).
    let cfg = StepConfig::default();
    sim.set_step_config(&cfg)?;
    let (state0, data0) = stepped_states(model, n_envs, seed);
    let gpu_c = sim.contacts(&state0)?;
    let cpu_c = contacts_f64(model, &cfg, &state0);
    let nc = contact_candidates(model).len();
    let pos = compare(
        "contacts",
        &gpu_c.point,
        &cpu_c.point,
        3 * nc,
        s,
        n_envs,
        1.0,
    );
    let depth = compare("contacts", &gpu_c.depth, &cpu_c.depth, nc, s, n_envs, 1.0);
    let vel = compare(
        "contacts",
        &gpu_c.velocity,
        &cpu_c.velocity,
        3 * nc,
        s,
        n_envs,
        1.0,
    );
    stages.push(merge(merge(pos, depth), vel));

    let (horizons, forces) = stepped(&sim, model, &cfg, &state0, &data0, &HORIZONS)?;
    stages.push(forces);
    Ok(ParityReport {
        adapter: ctx.adapter_name().into(),
        backend: ctx.backend(),
        n_envs,
        seed,
        stages,
        horizons,
        n_chunks: sim.n_chunks(),
    })
}

/// Standing G1 states with everything the step reads switched on: the stand pose with joint
/// offsets (±0.05 rad) and velocities, the base lowered 0–4 mm into the ground (feet in
/// contact), random yaw and small tilt, base velocities; PD targets around the pose (upper body
/// ±0.3 rad), gains scaled 0.8–1.2, feed-forward torques, friction 0.4–1.2, armature scale
/// 0.8–1.2, a 0–3 kg torso payload, pelvis and torso centre-of-mass shifts of ±0.02 m per axis,
/// forces on both hands and a pelvis torque; every fifth
/// environment has one joint just inside a limit and moving out of it (limit rows).
pub fn stepped_states(model: &Model, n_envs: usize, seed: u64) -> (State, Data) {
    let mut state = State::new(model, n_envs);
    let mut data = Data::new(model, &state);
    setup_stand(model, &mut state, &mut data);
    let mut rng = SplitMix64::new(seed ^ 0x5eed);
    let s = state.stride;
    let nj = model.n_joints();
    let body_point = |name: &str| {
        model.frame_index(name).map(|f| {
            let fr = &model.frames[f];
            (fr.body, fr.pose.pos.map(|x| x as f32))
        })
    };
    let hands: Vec<_> = g1::HAND_FRAMES
        .iter()
        .filter_map(|n| body_point(n))
        .collect();
    let torso = body_point("torso_link").map(|(b, _)| b);
    data.payload_body = torso;
    data.com_shift_bodies = [Some(0), torso];
    let q0 = g1::stand_pose(model);
    for e in 0..n_envs {
        state.base_pos[e] = rf(&mut rng, -0.5, 0.5);
        state.base_pos[s + e] = rf(&mut rng, -0.5, 0.5);
        state.base_pos[2 * s + e] -= rf(&mut rng, 0.0, 0.004);
        let (yaw, roll, pitch) = (
            rf(&mut rng, -3.0, 3.0),
            rf(&mut rng, -0.02, 0.02),
            rf(&mut rng, -0.02, 0.02),
        );
        let quat = [1.0, roll / 2.0, pitch / 2.0, 0.0f32];
        let yq = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
        // yq ⊗ quat, normalised.
        let m = [
            yq[0] * quat[0] - yq[3] * quat[3],
            yq[0] * quat[1] - yq[3] * quat[2],
            yq[0] * quat[2] + yq[3] * quat[1],
            yq[0] * quat[3] + yq[3] * quat[0],
        ];
        let n = m.iter().map(|x| x * x).sum::<f32>().sqrt();
        for (c, x) in m.iter().enumerate() {
            state.base_quat[c * s + e] = x / n;
        }
        for c in 0..3 {
            state.base_lin_vel_body[c * s + e] = rf(&mut rng, -0.1, 0.1);
            state.base_ang_vel_body[c * s + e] = rf(&mut rng, -0.2, 0.2);
        }
        for (j, joint) in model.joints.iter().enumerate() {
            let i = j * s + e;
            let (lo, hi) = if joint.lower.is_finite() {
                (joint.lower, joint.upper)
            } else {
                (-10.0, 10.0)
            };
            state.q[i] = (q0[j] + rng.range(-0.05, 0.05)).clamp(lo, hi) as f32;
            state.qd[i] = rng.range(-0.3, 0.3) as f32;
            let swing = if g1::is_upper_body(&joint.name) {
                0.3
            } else {
                0.05
            };
            data.q_target[i] = (q0[j] + rng.range(-swing, swing)).clamp(lo, hi) as f32;
            data.kp[i] *= rng.range(0.8, 1.2) as f32;
            data.kd[i] *= rng.range(0.8, 1.2) as f32;
            data.tau[i] = rng.range(-2.0, 2.0) as f32;
            data.armature_scale[i] = rng.range(0.8, 1.2) as f32;
        }
        if e % 5 == 0 && nj > 0 {
            let j = (e / 5) % nj;
            let joint = &model.joints[j];
            if joint.lower.is_finite() {
                state.q[j * s + e] = (joint.lower + 0.001) as f32;
                state.qd[j * s + e] = -1.0;
            }
        }
        data.friction[e] = rng.range(0.4, 1.2) as f32;
        data.payload_mass[e] = rng.range(0.0, 3.0) as f32;
        for c in 0..3 {
            data.payload_pos_body[c * s + e] = rng.range(-0.1, 0.1) as f32;
        }
        for row in 0..3 * ceer_sim::batch::MAX_COM_SHIFTS {
            data.com_shift_body[row * s + e] = rng.range(-0.02, 0.02) as f32;
        }
        for &(body, point) in &hands {
            let f = [
                rf(&mut rng, -30.0, 30.0),
                rf(&mut rng, -30.0, 30.0),
                rf(&mut rng, -30.0, 30.0),
            ];
            data.set_external_force(e, body, f, point);
        }
        data.set_external_torque(
            e,
            0,
            [
                rf(&mut rng, -2.0, 2.0),
                rf(&mut rng, -2.0, 2.0),
                rf(&mut rng, -2.0, 2.0),
            ],
        );
    }
    (state, data)
}

fn rf(rng: &mut SplitMix64, lo: f64, hi: f64) -> f32 {
    rng.range(lo, hi) as f32
}

/// The state's component groups: (name, buffer, rows).
fn groups(state: &State) -> [(&'static str, &[f32], usize); 6] {
    let nj = state.n_joints;
    [
        ("base_pos", &state.base_pos, 3),
        ("base_quat", &state.base_quat, 4),
        ("base_lin_vel", &state.base_lin_vel_body, 3),
        ("base_ang_vel", &state.base_ang_vel_body, 3),
        ("q", &state.q, nj),
        ("qd", &state.qd, nj),
    ]
}

/// Per-group and overall state difference (module docs).
pub fn state_diff(gpu: &State, cpu: &State) -> (f64, Vec<(String, f64)>) {
    let all = vec![true; gpu.n_envs];
    state_diff_over(&env_diffs(gpu, cpu), &all)
}

/// Names of the state's component groups, in [`env_diffs`] order.
pub const GROUPS: [&str; 6] = [
    "base_pos",
    "base_quat",
    "base_lin_vel",
    "base_ang_vel",
    "q",
    "qd",
];

/// Per environment, the relative difference of each component group (module docs).
pub fn env_diffs(gpu: &State, cpu: &State) -> Vec<[f64; 6]> {
    let s = gpu.stride;
    let mut out = vec![[0.0; 6]; gpu.n_envs];
    for (gi, ((_, g, rows), (_, c, _))) in groups(gpu).into_iter().zip(groups(cpu)).enumerate() {
        for (e, d) in out.iter_mut().enumerate() {
            let (mut abs, mut scale) = (0.0f64, 1.0f64);
            for r in 0..rows {
                let (x, y) = (g[r * s + e] as f64, c[r * s + e] as f64);
                let a = if x.to_bits() == y.to_bits() {
                    0.0
                } else if x.is_finite() && y.is_finite() {
                    (x - y).abs()
                } else {
                    f64::INFINITY
                };
                abs = abs.max(a);
                scale = scale.max(y.abs());
            }
            d[gi] = abs / scale;
        }
    }
    out
}

/// Overall and per-group maxima of `diffs` over the environments where `include` holds.
fn state_diff_over(diffs: &[[f64; 6]], include: &[bool]) -> (f64, Vec<(String, f64)>) {
    let mut per_group = [0.0f64; 6];
    for (d, _) in diffs.iter().zip(include).filter(|(_, i)| **i) {
        for (p, x) in per_group.iter_mut().zip(d) {
            *p = p.max(*x);
        }
    }
    let worst = per_group.iter().copied().fold(0.0, f64::max);
    let named = GROUPS
        .iter()
        .zip(per_group)
        .map(|(n, d)| (n.to_string(), d))
        .collect();
    (worst, named)
}

/// Runs `horizons` (ascending) on both backends from the same states; returns the horizon
/// differences and the contact-force stage (after the first step; floor 1 N).
fn stepped(
    sim: &GpuSim,
    model: &Model,
    cfg: &StepConfig,
    state0: &State,
    data0: &Data,
    horizons: &[usize],
) -> Result<(Vec<HorizonDiff>, StageDiff), GpuError> {
    let s = state0.stride;
    let n_envs = state0.n_envs;
    let nc = contact_candidates(model).len();
    let last = horizons.iter().copied().max().unwrap_or(0);
    // CPU f32 (the reference) and f64 (the rounding floor), recorded at each horizon.
    let mut cpu_states = Vec::new();
    let mut forces = None;
    let mut state = state0.clone();
    let mut data = Data::new(model, &state);
    copy_inputs(data0, &mut data);
    let mut f64_run = F64Batch::new(model, cfg, state0, data0);
    let mut f64_states = Vec::new();
    // A second sensitivity probe: the CPU f32 step from velocities perturbed by 1e-6 relative.
    let mut pstate = state0.clone();
    for v in pstate
        .qd
        .iter_mut()
        .chain(pstate.base_lin_vel_body.iter_mut())
        .chain(pstate.base_ang_vel_body.iter_mut())
    {
        *v *= 1.0 + PERTURBATION as f32;
    }
    let mut pdata = Data::new(model, &pstate);
    copy_inputs(data0, &mut pdata);
    let mut perturbed_states = Vec::new();
    for k in 1..=last {
        batch::step(model, cfg, &mut state, &mut data);
        batch::step(model, cfg, &mut pstate, &mut pdata);
        f64_run.step();
        if k == 1 {
            forces = Some((
                data.contact_normal_force.clone(),
                data.contact_tangent_force.clone(),
            ));
        }
        if horizons.contains(&k) {
            let bad = data.nonfinite[..n_envs].iter().filter(|f| **f).count();
            cpu_states.push((state.clone(), bad));
            f64_states.push(f64_run.state());
            perturbed_states.push(pstate.clone());
        }
    }
    let mut out = Vec::new();
    let mut force_diff = None;
    for (((&steps, (cpu, bad_cpu)), st64), stp) in horizons
        .iter()
        .zip(&cpu_states)
        .zip(&f64_states)
        .zip(&perturbed_states)
    {
        let mut gstate = state0.clone();
        let mut gdata = Data::new(model, &gstate);
        copy_inputs(data0, &mut gdata);
        sim.upload_state(state0)?;
        sim.step(&mut gstate, &mut gdata, steps)?;
        // Environments where the CPU f32 trajectory is already more than the tolerance from
        // the f64 one, or from its own run with velocities perturbed by 1e-6, sit on a
        // discontinuity (an actuator crossing its effort limit switches the implicit PD term
        // off, a contact or limit row switches on) that rounding alone decides; they are
        // counted, and excluded from the headline figure.
        let gpu_env = env_diffs(&gstate, cpu);
        let floor_env = env_diffs(st64, cpu);
        let perturbed_env = env_diffs(stp, cpu);
        let tol = tolerance("step");
        let well: Vec<bool> = floor_env
            .iter()
            .zip(&perturbed_env)
            .map(|(a, b)| a.iter().chain(b).all(|x| *x <= tol))
            .collect();
        let (max_rel_diff, groups) = state_diff_over(&gpu_env, &well);
        let (max_rel_diff_all_envs, _) = state_diff_over(&gpu_env, &vec![true; n_envs]);
        let (floor, _) = state_diff_over(&floor_env, &well);
        let (floor_perturbed, _) = state_diff_over(&perturbed_env, &well);
        if steps == 1 {
            let (normal, tangent) = forces.as_ref().expect("first step recorded");
            let fnorm = compare(
                "contact-forces",
                &gdata.contact_normal_force,
                normal,
                nc,
                s,
                n_envs,
                1.0,
            );
            let ftan = compare(
                "contact-forces",
                &gdata.contact_tangent_force,
                tangent,
                3 * nc,
                s,
                n_envs,
                1.0,
            );
            force_diff = Some(merge(fnorm, ftan));
        }
        out.push(HorizonDiff {
            steps,
            max_rel_diff,
            groups,
            max_rel_diff_all_envs,
            rounding_sensitive_envs: well.iter().filter(|w| !**w).count(),
            cpu_f32_vs_f64: Some(floor),
            cpu_f32_vs_perturbed: Some(floor_perturbed),
            nonfinite_cpu: *bad_cpu,
            nonfinite_gpu: gdata.nonfinite[..n_envs].iter().filter(|f| **f).count(),
        });
    }
    let force_diff =
        force_diff.unwrap_or_else(|| compare("contact-forces", &[], &[], 0, s, 0, 1.0));
    Ok((out, force_diff))
}

/// Copies the step inputs of `src` into `dst` (same model and stride).
fn copy_inputs(src: &Data, dst: &mut Data) {
    dst.tau.copy_from_slice(&src.tau);
    dst.q_target.copy_from_slice(&src.q_target);
    dst.kp.copy_from_slice(&src.kp);
    dst.kd.copy_from_slice(&src.kd);
    dst.friction.copy_from_slice(&src.friction);
    dst.armature_scale.copy_from_slice(&src.armature_scale);
    dst.payload_body = src.payload_body;
    dst.payload_mass.copy_from_slice(&src.payload_mass);
    dst.payload_pos_body.copy_from_slice(&src.payload_pos_body);
    dst.com_shift_bodies = src.com_shift_bodies;
    dst.com_shift_body.copy_from_slice(&src.com_shift_body);
    for e in 0..src.stride {
        for b in 0..src.ext_used.len() {
            if src.ext_used[b] {
                let [f, p, t] = src.external_wrench(e, b);
                dst.set_external_force(e, b, f, p);
                dst.set_external_torque(e, b, t);
            }
        }
    }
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
