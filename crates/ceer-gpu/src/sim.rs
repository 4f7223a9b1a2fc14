//! [`GpuSim`]: the model uploaded once, the batched state and inputs in GPU buffers with the CPU
//! backend's struct-of-arrays layout, and the stage kernels (one thread per environment).

use ceer_sim::batch::MAX_COM_SHIFTS;
use ceer_sim::model::{BaseKind, JointKind, Model};
use ceer_sim::step::{StepConfig, contact_candidates, tangents};
use ceer_sim::{Data, State};
use wgpu::util::DeviceExt;

use crate::context::{GpuContext, GpuError};

/// WGSL shared by every stage: bindings, model access, spatial algebra.
pub const COMMON_WGSL: &str = include_str!("../../../shaders/common.wgsl");
/// Forward-kinematics kernel.
pub const KINEMATICS_WGSL: &str = include_str!("../../../shaders/kinematics.wgsl");
/// Forward-dynamics kernel (bias RNEA + CRBA + LᵀDL + solve).
pub const DYNAMICS_WGSL: &str = include_str!("../../../shaders/dynamics.wgsl");
/// Contact candidates, penetration and constraint rows of the step (and the contact stage).
pub const CONTACT_WGSL: &str = include_str!("../../../shaders/contact.wgsl");
/// PGS contact/friction/limit solve of the step.
pub const SOLVER_WGSL: &str = include_str!("../../../shaders/solver.wgsl");
/// The fused physics step (implicit PD, constraints, integration).
pub const STEP_WGSL: &str = include_str!("../../../shaders/step.wgsl");

/// Threads per workgroup of every kernel.
pub const WORKGROUP: u32 = 64;

/// Number of state rows per environment before the joints (base pos 3, quat 4, lin 3, ang 3).
const BASE_ROWS: usize = 13;
/// Floats per body in the model's f32 buffer (see `shaders/common.wgsl`).
const BODY_F: usize = 25;
/// u32 header words of the model structure buffer.
const HDR: usize = 8;
/// Floats of the step settings at the end of the model's f32 buffer (`CFG_*` in contact.wgsl).
const CFG_FLOATS: usize = 22;
/// Index of the payload body among the step settings.
const CFG_PAYLOAD_BODY: usize = 19;
/// Index of the first centre-of-mass shift body among the step settings (one per slot).
const CFG_COM_SHIFT_BODY: usize = 20;

/// A pipeline stage with its own kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Forward kinematics: body poses.
    Kinematics,
    /// Forward dynamics: `q̈`.
    ForwardDynamics,
    /// Contact candidates: lowest points, penetration, point velocities.
    Contacts,
    /// One physics step (the fused step kernel; state advanced in place).
    Step,
}

impl Stage {
    /// The stage's name as the CLI spells it.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Kinematics => "kinematics",
            Stage::ForwardDynamics => "forward-dynamics",
            Stage::Contacts => "contacts",
            Stage::Step => "step",
        }
    }
}

/// The contact stage's outputs (the simulator crate's layout, shared with its `f64` reference).
pub use ceer_sim::reference::ContactPoints;

/// Body poses read back from the GPU, in `ceer_sim::Data`'s layout.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyPoses {
    /// Body positions, world (m), `[n_bodies * 3][stride]`.
    pub pos: Vec<f32>,
    /// Body rotation matrices (row-major), world, `[n_bodies * 9][stride]`.
    pub rot: Vec<f32>,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n_envs: u32,
    stride: u32,
    env_offset: u32,
    scratch_stride: u32,
}

/// The model's parameters flattened for upload: (f32 buffer, u32 buffer); layouts documented in
/// `shaders/common.wgsl`.
pub fn model_buffers(model: &Model) -> (Vec<f32>, Vec<u32>) {
    let p = &model.p32;
    let nb = model.n_bodies();
    let nv = model.nv();
    let mut f = Vec::with_capacity(nb * BODY_F + nv + 3);
    for b in 0..nb {
        for row in &p.tree_rot[b] {
            f.extend_from_slice(row);
        }
        f.extend_from_slice(&p.tree_pos[b]);
        f.extend_from_slice(&p.axis[b]);
        f.push(p.mass[b]);
        f.extend_from_slice(&p.h[b]);
        f.extend_from_slice(&p.rot_inertia[b]);
    }
    f.extend_from_slice(&p.armature_dof);
    f.extend(model.gravity.iter().map(|&g| g as f32));
    let candidates = contact_candidates(model);
    for c in &candidates {
        f.extend(c.pos_body.iter().map(|&x| x as f32));
        f.push(c.radius as f32);
    }
    for j in &model.joints {
        let (lo, hi) = if j.lower.is_finite() {
            (j.lower as f32, j.upper as f32)
        } else {
            (0.0, 0.0)
        };
        let vmax = ceer_sim::step::velocity_limit(j) as f32;
        f.extend_from_slice(&[lo, hi, j.damping as f32, j.effort.min(1e30) as f32, vmax]);
    }
    f.extend_from_slice(&step_config_floats(
        &StepConfig::default(),
        None,
        [None; MAX_COM_SHIFTS],
    ));
    let nb0 = match model.base {
        BaseKind::Floating => 6,
        BaseKind::Fixed => 0,
    };
    let mut u = vec![
        nb as u32,
        nv as u32,
        nb0,
        model.n_joints() as u32,
        model.m_nnz() as u32,
        candidates.len() as u32,
        0,
        0,
    ];
    debug_assert_eq!(u.len(), HDR);
    u.extend(model.bodies.iter().map(|b| b.parent.unwrap_or(0) as u32));
    u.extend(model.kinds.iter().map(|k| match k {
        JointKind::Revolute => 0u32,
        JointKind::Prismatic => 1,
    }));
    u.extend(model.axis_code.iter().map(|&c| c as u32));
    u.extend(model.m_row_start.iter().map(|&x| x as u32));
    u.extend(model.m_row_len.iter().map(|&x| x as u32));
    u.extend(model.m_col.iter().map(|&x| x as u32));
    u.extend(candidates.iter().map(|c| c.body as u32));
    u.extend(model.joints.iter().map(|j| u32::from(j.lower.is_finite())));
    (f, u)
}

/// The step settings as the kernels read them (`CFG_*` in contact.wgsl), rounded to f32 the way
/// `ceer_sim::step` rounds them (constants in f64, then f32; `R_t = f32(R_n) · f32(ε)`).
pub fn step_config_floats(
    cfg: &StepConfig,
    payload_body: Option<usize>,
    com_shift_bodies: [Option<usize>; MAX_COM_SHIFTS],
) -> [f32; CFG_FLOATS] {
    let (k, c, dt) = (cfg.contact_stiffness, cfg.contact_damping, cfg.dt);
    let h = dt as f32;
    let r_normal = (1.0 / (dt * (c + dt * k))) as f32;
    let (t1, t2) = tangents(cfg.ground_normal);
    let mut out = [0.0f32; CFG_FLOATS];
    out[..9].copy_from_slice(&[
        h,
        1.0 / h,
        (k / (c + dt * k)) as f32,
        r_normal,
        r_normal * cfg.friction_regularization as f32,
        cfg.ground_offset as f32,
        (1.0 / dt) as f32,
        cfg.solver_iterations as f32,
        if cfg.joint_limits { 1.0 } else { 0.0 },
    ]);
    for i in 0..3 {
        out[9 + i] = cfg.ground_normal[i] as f32;
        out[12 + i] = t1[i] as f32;
        out[15 + i] = t2[i] as f32;
    }
    out[18] = 1e-6;
    out[CFG_PAYLOAD_BODY] = payload_body.map_or(-1.0, |b| b as f32);
    for (k, body) in com_shift_bodies.iter().enumerate() {
        out[CFG_COM_SHIFT_BODY + k] = body.map_or(-1.0, |b| b as f32);
    }
    out
}

/// Longest ancestor chain of any body in velocities (its joints plus the base's).
fn max_chain(model: &Model) -> usize {
    (0..model.n_bodies())
        .map(|b| {
            let mut depth = 0;
            let mut x = b;
            while x != 0 {
                depth += 1;
                x = model.bodies[x].parent.unwrap_or(0);
            }
            depth + model.n_base_dofs()
        })
        .max()
        .unwrap_or(0)
        .max(1)
}

/// Most constraint rows one environment can have: three per candidate, one per joint.
fn max_rows(model: &Model) -> usize {
    (3 * contact_candidates(model).len() + model.n_joints()).max(1)
}

/// The WGSL module of all stages for `model`: compile-time bounds of the per-thread scratch,
/// then `common.wgsl`, `kinematics.wgsl`, `dynamics.wgsl`.
pub fn shader_source(model: &Model) -> String {
    format!(
        "const MAX_BODIES: u32 = {}u;\nconst MAX_NV: u32 = {}u;\nconst MAX_NNZ: u32 = {}u;\n\
         const MAX_JOINTS: u32 = {}u;\nconst MAX_ROWS: u32 = {}u;\nconst MAX_CHAIN: u32 = {}u;\n\
         const WORKGROUP: u32 = {WORKGROUP}u;\n\n{COMMON_WGSL}\n{KINEMATICS_WGSL}\n{DYNAMICS_WGSL}\n\
         {CONTACT_WGSL}\n{SOLVER_WGSL}\n{STEP_WGSL}",
        model.n_bodies().max(1),
        model.nv().max(1),
        model.m_nnz().max(1),
        model.n_joints().max(1),
        max_rows(model),
        max_chain(model),
    )
}

/// Per-environment scratch floats of the kernels (slot layout in `shaders/common.wgsl`).
pub fn scratch_slots(model: &Model) -> usize {
    let nb = model.n_bodies().max(1);
    let (nv, nj) = (model.nv().max(1), model.n_joints().max(1));
    let dynamics = (12 + 12 + 6 * 4 + 10) * nb + model.m_nnz().max(1) + nv + nj;
    let rows = max_rows(model);
    dynamics + nj + 4 * nv + 7 * rows + rows * max_chain(model) + 1
}

/// Rows of the input buffer: tau (nj), external force/point/torque (3·nb each), q_target, kp,
/// kd, armature scale (nj each), friction, payload mass, payload position (3), centre-of-mass
/// shifts (3 per slot).
fn input_rows(model: &Model) -> usize {
    5 * model.n_joints() + 9 * model.n_bodies() + 5 + 3 * MAX_COM_SHIFTS
}

/// Rows the step writes to the output buffer: normal force (n_cand), tangential force
/// (3·n_cand), non-finite flag (1). The stages' outputs share the buffer (each from row 0,
/// forward dynamics after the poses), valid until another stage runs.
fn step_output_rows(n_cand: usize) -> usize {
    4 * n_cand + 1
}

/// The GPU simulator of `n_envs` environments of one model.
#[derive(Debug)]
pub struct GpuSim {
    ctx: GpuContext,
    n_envs: usize,
    stride: usize,
    n_bodies: usize,
    nv: usize,
    nj: usize,
    n_cand: usize,
    /// Byte offset of the step settings in `model_f`.
    cfg_offset: u64,
    model_f: wgpu::Buffer,
    state: wgpu::Buffer,
    inputs: wgpu::Buffer,
    outputs: wgpu::Buffer,
    _scratch: wgpu::Buffer,
    readback: wgpu::Buffer,
    /// One bind group per chunk of environments, with its width.
    bind_groups: Vec<(wgpu::BindGroup, usize)>,
    kinematics: wgpu::ComputePipeline,
    forward_dynamics: wgpu::ComputePipeline,
    contacts: wgpu::ComputePipeline,
    step: wgpu::ComputePipeline,
    step_rows: wgpu::ComputePipeline,
    step_solve: wgpu::ComputePipeline,
    split_step: std::sync::atomic::AtomicBool,
    cfg: std::sync::Mutex<StepConfig>,
    /// Bodies whose external-wrench rows on the device may be non-zero.
    ext_on_device: std::sync::Mutex<Vec<bool>>,
}

/// How a physics step is dispatched (same functions, same results bit for bit).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepKernel {
    /// One kernel per step.
    Fused,
    /// Two kernels per step: dynamics + constraint rows, then solve + integration (smaller
    /// kernels, state handed over in the scratch).
    Split,
}

impl StepKernel {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            StepKernel::Fused => "fused",
            StepKernel::Split => "split",
        }
    }
}

fn storage(read_only: bool, binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl GpuSim {
    /// Uploads `model` and allocates the batched buffers of `n_envs` environments (the stride
    /// rounds up as `ceer_sim::State`'s does), then compiles the kernels.
    pub fn new(ctx: &GpuContext, model: &Model, n_envs: usize) -> Result<GpuSim, GpuError> {
        let ctx = ctx.clone();
        let dev = &ctx.device;
        let stride = n_envs.div_ceil(ceer_sim::scalar::LANES) * ceer_sim::scalar::LANES;
        let (nb, nv, nj) = (model.n_bodies(), model.nv(), model.n_joints());
        let n_cand = contact_candidates(model).len();
        let state_rows = BASE_ROWS + 2 * nj;
        let input_rows = input_rows(model);
        let output_rows = (12 * nb + nv).max(7 * n_cand).max(step_output_rows(n_cand));
        let scratch_rows = scratch_slots(model);
        let limit = ctx.limits.max_storage_buffer_binding_size;
        let sized = |what: &str, rows: usize| -> Result<u64, GpuError> {
            let bytes = (rows * stride * 4) as u64;
            if bytes > limit || bytes > ctx.limits.max_buffer_size {
                return Err(GpuError::TooLarge {
                    what: what.into(),
                    bytes,
                    limit: limit.min(ctx.limits.max_buffer_size),
                });
            }
            Ok(bytes)
        };
        let (state_bytes, input_bytes, output_bytes, _) = (
            sized("state", state_rows)?,
            sized("inputs", input_rows)?,
            sized("outputs", output_rows)?,
            0,
        );
        // The scratch holds `chunk` environments; larger batches dispatch chunk by chunk.
        let max_bytes = limit.min(ctx.limits.max_buffer_size);
        let chunk = ((max_bytes / (4 * scratch_rows.max(1) as u64)) as usize / WORKGROUP as usize
            * WORKGROUP as usize)
            .min(stride)
            .max(WORKGROUP as usize);
        let scratch_bytes = (scratch_rows * chunk * 4) as u64;
        if scratch_bytes > max_bytes {
            return Err(GpuError::TooLarge {
                what: "scratch".into(),
                bytes: scratch_bytes,
                limit: max_bytes,
            });
        }
        let (mf, mu) = model_buffers(model);
        let cfg_offset = (4 * (mf.len() - CFG_FLOATS)) as u64;
        let init = |label: &str, contents: &[u8], usage| {
            dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage,
            })
        };
        let model_f = init(
            "model_f",
            bytemuck::cast_slice(&mf),
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
        );
        let model_u = init(
            "model_u",
            bytemuck::cast_slice(&mu),
            wgpu::BufferUsages::STORAGE,
        );
        let rw = wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_DST
            | wgpu::BufferUsages::COPY_SRC;
        let buffer = |label: &str, size: u64, usage| {
            dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        };
        let state = buffer("state", state_bytes, rw);
        let inputs = buffer("inputs", input_bytes, rw);
        let outputs = buffer("outputs", output_bytes, rw);
        let scratch = buffer("scratch", scratch_bytes, wgpu::BufferUsages::STORAGE);
        let step_out_bytes = (step_output_rows(n_cand) * stride * 4) as u64;
        let readback = buffer(
            "readback",
            output_bytes.max(state_bytes + step_out_bytes),
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        let layout = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("ceer-gpu"),
            entries: &[
                storage(true, 0),
                storage(true, 1),
                storage(false, 2),
                storage(true, 3),
                storage(false, 4),
                wgpu::BindGroupLayoutEntry {
                    binding: 5,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                storage(false, 6),
            ],
        });
        let bind_groups = (0..n_envs.div_ceil(chunk).max(1))
            .map(|c| {
                let params = init(
                    "params",
                    bytemuck::bytes_of(&Params {
                        n_envs: n_envs as u32,
                        stride: stride as u32,
                        env_offset: (c * chunk) as u32,
                        scratch_stride: chunk as u32,
                    }),
                    wgpu::BufferUsages::UNIFORM,
                );
                let entries: Vec<_> = [
                    &model_f, &model_u, &state, &inputs, &outputs, &params, &scratch,
                ]
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource: b.as_entire_binding(),
                })
                .collect();
                let group = dev.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("ceer-gpu"),
                    layout: &layout,
                    entries: &entries,
                });
                (group, n_envs.saturating_sub(c * chunk).min(chunk))
            })
            .collect();
        let pipeline_layout = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("ceer-gpu"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("ceer-gpu stages"),
            source: wgpu::ShaderSource::Wgsl(shader_source(model).into()),
        });
        let pipeline = |entry: &str| {
            dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let kinematics = pipeline("kinematics_main");
        let forward_dynamics = pipeline("forward_dynamics_main");
        let contacts = pipeline("contacts_main");
        let step = pipeline("step_main");
        let step_rows = pipeline("step_rows_main");
        let step_solve = pipeline("step_solve_main");
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Shader {
                stage: "kinematics/dynamics/contacts/step".into(),
                message: err.to_string(),
            });
        }
        Ok(GpuSim {
            ctx,
            n_envs,
            stride,
            n_bodies: nb,
            nv,
            nj,
            n_cand,
            cfg_offset,
            model_f,
            state,
            inputs,
            outputs,
            _scratch: scratch,
            readback,
            bind_groups,
            kinematics,
            forward_dynamics,
            contacts,
            step,
            step_rows,
            step_solve,
            split_step: std::sync::atomic::AtomicBool::new(false),
            cfg: std::sync::Mutex::new(StepConfig::default()),
            ext_on_device: std::sync::Mutex::new(vec![false; nb]),
        })
    }

    /// The context this simulator runs on.
    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// Environments per dispatch: batches whose scratch would exceed the device's binding limit
    /// run in chunks of this many environments (one compute pass each, sharing the scratch).
    pub fn chunk_envs(&self) -> usize {
        self.bind_groups.first().map_or(0, |(_, w)| *w)
    }

    /// Number of chunks per dispatch.
    pub fn n_chunks(&self) -> usize {
        self.bind_groups.len()
    }

    /// Storage stride (environments rounded up to the CPU lane width).
    pub fn stride(&self) -> usize {
        self.stride
    }

    fn check_stride(&self, what: &str, stride: usize) -> Result<(), GpuError> {
        if stride != self.stride {
            return Err(GpuError::Layout(format!(
                "{what} has stride {stride}, the GPU buffers {}",
                self.stride
            )));
        }
        Ok(())
    }

    /// Writes `state` into the state buffer (rows base_pos, base_quat, lin, ang, q, qd).
    pub fn upload_state(&self, state: &State) -> Result<(), GpuError> {
        self.check_stride("state", state.stride)?;
        if state.n_joints != self.nj {
            return Err(GpuError::Layout(format!(
                "state has {} joints, the model {}",
                state.n_joints, self.nj
            )));
        }
        let mut off = 0u64;
        for buf in [
            &state.base_pos,
            &state.base_quat,
            &state.base_lin_vel_body,
            &state.base_ang_vel_body,
            &state.q,
            &state.qd,
        ] {
            self.ctx
                .queue
                .write_buffer(&self.state, off, bytemuck::cast_slice(buf));
            off += 4 * buf.len() as u64;
        }
        Ok(())
    }

    /// Writes `data`'s host-side inputs: joint torques and the external-wrench buffers.
    pub fn upload_inputs(&self, data: &Data) -> Result<(), GpuError> {
        self.check_data(data)?;
        self.write_rows(0, &data.tau);
        self.write_ext(data);
        Ok(())
    }

    fn check_data(&self, data: &Data) -> Result<(), GpuError> {
        self.check_stride("data", data.stride)?;
        if data.ext_used.len() != self.n_bodies || data.q_target.len() != self.nj * self.stride {
            return Err(GpuError::Layout(format!(
                "data has {} bodies / {} joint rows, the model {} / {}",
                data.ext_used.len(),
                data.q_target.len() / self.stride.max(1),
                self.n_bodies,
                self.nj
            )));
        }
        Ok(())
    }

    fn write_rows(&self, first_row: usize, buf: &[f32]) {
        let off = (first_row * self.stride * 4) as u64;
        self.ctx
            .queue
            .write_buffer(&self.inputs, off, bytemuck::cast_slice(buf));
    }

    /// Writes the external-wrench rows of the bodies `data` uses (`Data::ext_used`); rows of
    /// other bodies are zero on the device (zeroed once when a body stops being used), so a
    /// policy step uploads 9 rows per pushed body instead of 9 per body.
    fn write_ext(&self, data: &Data) {
        let (nb, nj, s) = (self.n_bodies, self.nj, self.stride);
        let mut on_device = self.ext_on_device.lock().expect("ext lock");
        let zeros = vec![0.0f32; 3 * s];
        for (b, on) in on_device.iter_mut().enumerate() {
            let used = data.ext_used.get(b).copied().unwrap_or(false);
            if !used && !*on {
                continue;
            }
            for (k, buf) in data.ext_buffers().into_iter().enumerate() {
                let src = if used {
                    &buf[3 * b * s..(3 * b + 3) * s]
                } else {
                    &zeros[..]
                };
                self.write_rows(nj + 3 * k * nb + 3 * b, src);
            }
            *on = used;
        }
    }

    /// Queues `repeats` dispatches of `stage` over all environments (no upload, no readback).
    pub fn dispatch(&self, stage: Stage, repeats: usize) {
        let split = [&self.step_rows, &self.step_solve];
        let pipelines: &[&wgpu::ComputePipeline] = match stage {
            Stage::Kinematics => &[&self.kinematics],
            Stage::ForwardDynamics => &[&self.forward_dynamics],
            Stage::Contacts => &[&self.contacts],
            Stage::Step if self.step_kernel() == StepKernel::Split => &split,
            Stage::Step => &[&self.step],
        };
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        for _ in 0..repeats {
            for (group, width) in &self.bind_groups {
                for pipeline in pipelines {
                    // One pass per chunk and kernel: passes are ordered, so chunks may share
                    // the scratch and the split step's halves hand over through it.
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                    pass.set_pipeline(pipeline);
                    pass.set_bind_group(0, group, &[]);
                    pass.dispatch_workgroups((*width as u32).div_ceil(WORKGROUP), 1, 1);
                }
            }
        }
        self.ctx.queue.submit([enc.finish()]);
    }

    /// Which step kernel [`GpuSim::step`] dispatches (default [`StepKernel::Fused`]).
    pub fn set_step_kernel(&self, kernel: StepKernel) {
        self.split_step.store(
            kernel == StepKernel::Split,
            std::sync::atomic::Ordering::Relaxed,
        );
    }

    /// The step kernel in use.
    pub fn step_kernel(&self) -> StepKernel {
        if self.split_step.load(std::sync::atomic::Ordering::Relaxed) {
            StepKernel::Split
        } else {
            StepKernel::Fused
        }
    }

    /// Reads `n_rows` rows of the output buffer from row `first_row` (waits for queued work).
    fn read_outputs(&self, first_row: usize, n_rows: usize) -> Result<Vec<f32>, GpuError> {
        let row = (self.stride * 4) as u64;
        self.read_back(&[(&self.outputs, first_row as u64 * row, n_rows as u64 * row)])
    }

    /// Copies `(buffer, byte offset, bytes)` ranges one after the other into the read-back
    /// buffer in one submit and returns them concatenated (waits for queued work).
    fn read_back(&self, ranges: &[(&wgpu::Buffer, u64, u64)]) -> Result<Vec<f32>, GpuError> {
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        let mut bytes = 0u64;
        for (buf, off, len) in ranges {
            enc.copy_buffer_to_buffer(buf, *off, &self.readback, bytes, *len);
            bytes += len;
        }
        self.ctx.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.ctx.wait()?;
        rx.recv()
            .map_err(|e| GpuError::Readback(e.to_string()))?
            .map_err(|e| GpuError::Readback(e.to_string()))?;
        let out = {
            let view = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Readback(e.to_string()))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        self.readback.unmap();
        Ok(out)
    }

    /// Forward kinematics of every environment of `state`: body poses in `Data`'s layout.
    pub fn forward_kinematics(&self, state: &State) -> Result<BodyPoses, GpuError> {
        self.upload_state(state)?;
        self.dispatch(Stage::Kinematics, 1);
        let nb = self.n_bodies;
        let mut all = self.read_outputs(0, 12 * nb)?;
        let rot = all.split_off(3 * nb * self.stride);
        Ok(BodyPoses { pos: all, rot })
    }

    /// Forward dynamics of every environment: `q̈` as `[nv][stride]` (as `Data::qdd`), from the
    /// state and `data`'s joint torques and external wrenches.
    pub fn forward_dynamics(&self, state: &State, data: &Data) -> Result<Vec<f32>, GpuError> {
        self.upload_state(state)?;
        self.upload_inputs(data)?;
        self.dispatch(Stage::ForwardDynamics, 1);
        self.read_outputs(12 * self.n_bodies, self.nv)
    }

    /// Contact candidates of every environment of `state` (the contact stage on its own): lowest
    /// sphere points, penetration and point velocities, against the current step settings' plane.
    pub fn contacts(&self, state: &State) -> Result<ContactPoints, GpuError> {
        self.upload_state(state)?;
        self.write_step_config(None, [None; MAX_COM_SHIFTS]);
        self.dispatch(Stage::Contacts, 1);
        let nc = self.n_cand;
        let mut point = self.read_outputs(0, 7 * nc)?;
        let mut depth = point.split_off(3 * nc * self.stride);
        let velocity = depth.split_off(nc * self.stride);
        Ok(ContactPoints {
            point,
            depth,
            velocity,
        })
    }

    /// Sets the contact and solver settings of later steps (default: `StepConfig::default()`).
    pub fn set_step_config(&self, cfg: &StepConfig) -> Result<(), GpuError> {
        if !(cfg.dt > 0.0 && cfg.dt.is_finite()) {
            return Err(GpuError::Layout(format!(
                "step dt must be positive, got {}",
                cfg.dt
            )));
        }
        *self.cfg.lock().expect("config lock") = cfg.clone();
        Ok(())
    }

    /// The step settings in use.
    pub fn step_config(&self) -> StepConfig {
        self.cfg.lock().expect("config lock").clone()
    }

    fn write_step_config(
        &self,
        payload_body: Option<usize>,
        com_shift_bodies: [Option<usize>; MAX_COM_SHIFTS],
    ) {
        let floats = step_config_floats(&self.step_config(), payload_body, com_shift_bodies);
        self.ctx.queue.write_buffer(
            &self.model_f,
            self.cfg_offset,
            bytemuck::cast_slice(&floats),
        );
    }

    /// Writes every per-step input of `data` (as `ceer_sim::batch::step` reads them): feed-forward
    /// torques, external wrenches, PD targets and gains, armature scale, friction, payload; and
    /// the step settings. Called once per policy step by [`GpuSim::step`].
    pub fn upload_step_inputs(&self, data: &Data) -> Result<(), GpuError> {
        self.check_data(data)?;
        let bodies = std::iter::once(("payload", data.payload_body)).chain(
            data.com_shift_bodies
                .iter()
                .map(|b| ("centre-of-mass shift", *b)),
        );
        for (what, body) in bodies {
            if let Some(b) = body
                && b >= self.n_bodies
            {
                return Err(GpuError::Layout(format!(
                    "{what} body {b} out of range ({} bodies)",
                    self.n_bodies
                )));
            }
        }
        self.write_rows(0, &data.tau);
        self.write_ext(data);
        let mut off = ((self.nj + 9 * self.n_bodies) * self.stride * 4) as u64;
        for buf in [
            &data.q_target,
            &data.kp,
            &data.kd,
            &data.armature_scale,
            &data.friction,
            &data.payload_mass,
            &data.payload_pos_body,
            &data.com_shift_body,
        ] {
            self.ctx
                .queue
                .write_buffer(&self.inputs, off, bytemuck::cast_slice(buf));
            off += 4 * buf.len() as u64;
        }
        self.write_step_config(data.payload_body, data.com_shift_bodies);
        Ok(())
    }

    /// Queues `n_substeps` physics steps of every environment in one command buffer and one
    /// submit (the state stays on the device between them; nothing is read back).
    pub fn dispatch_steps(&self, n_substeps: usize) {
        self.dispatch(Stage::Step, n_substeps);
    }

    /// Reads the device state into `state` and the last step's contact forces and non-finite
    /// flags into `data` (one read-back).
    pub fn download_step(&self, state: &mut State, data: &mut Data) -> Result<(), GpuError> {
        self.check_stride("state", state.stride)?;
        self.check_stride("data", data.stride)?;
        let s = self.stride;
        let state_bytes = ((BASE_ROWS + 2 * self.nj) * s * 4) as u64;
        let out_bytes = (step_output_rows(self.n_cand) * s * 4) as u64;
        let all =
            self.read_back(&[(&self.state, 0, state_bytes), (&self.outputs, 0, out_bytes)])?;
        let mut rest = &all[..];
        let mut take = |dst: &mut [f32]| {
            let (a, b) = rest.split_at(dst.len());
            dst.copy_from_slice(a);
            rest = b;
        };
        take(&mut state.base_pos);
        take(&mut state.base_quat);
        take(&mut state.base_lin_vel_body);
        take(&mut state.base_ang_vel_body);
        take(&mut state.q);
        take(&mut state.qd);
        take(&mut data.contact_normal_force);
        take(&mut data.contact_tangent_force);
        for (flag, v) in data.nonfinite.iter_mut().zip(&rest[..s]) {
            *flag = *v != 0.0;
        }
        Ok(())
    }

    /// One policy step of `n_substeps` physics steps (`cfg.dt` each) of every environment, with
    /// `ceer_sim::batch::step`'s semantics: uploads `data`'s inputs once, runs the substeps in one
    /// submit, then reads the state back into `state` and the last substep's contact forces and
    /// non-finite flags into `data`. The device state is the simulator's: after changing `state`
    /// on the host (resets), call [`GpuSim::upload_state`].
    pub fn step(
        &self,
        state: &mut State,
        data: &mut Data,
        n_substeps: usize,
    ) -> Result<(), GpuError> {
        self.upload_step_inputs(data)?;
        self.dispatch_steps(n_substeps);
        self.download_step(state, data)
    }
}
