//! [`GpuSim`]: the model uploaded once, the batched state and inputs in GPU buffers with the CPU
//! backend's struct-of-arrays layout, and the stage kernels (one thread per environment).

use ceer_sim::model::{BaseKind, JointKind, Model};
use ceer_sim::{Data, State};
use wgpu::util::DeviceExt;

use crate::context::{GpuContext, GpuError};

/// WGSL shared by every stage: bindings, model access, spatial algebra.
pub const COMMON_WGSL: &str = include_str!("../../../shaders/common.wgsl");
/// Forward-kinematics kernel.
pub const KINEMATICS_WGSL: &str = include_str!("../../../shaders/kinematics.wgsl");
/// Forward-dynamics kernel (bias RNEA + CRBA + LᵀDL + solve).
pub const DYNAMICS_WGSL: &str = include_str!("../../../shaders/dynamics.wgsl");

/// Threads per workgroup of every kernel.
pub const WORKGROUP: u32 = 64;

/// Number of state rows per environment before the joints (base pos 3, quat 4, lin 3, ang 3).
const BASE_ROWS: usize = 13;
/// Floats per body in the model's f32 buffer (see `shaders/common.wgsl`).
const BODY_F: usize = 25;
/// u32 header words of the model structure buffer.
const HDR: usize = 8;

/// A pipeline stage with its own kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Forward kinematics: body poses.
    Kinematics,
    /// Forward dynamics: `q̈`.
    ForwardDynamics,
}

impl Stage {
    /// The stage's name as the CLI spells it.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Kinematics => "kinematics",
            Stage::ForwardDynamics => "forward-dynamics",
        }
    }
}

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
        0,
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
    (f, u)
}

/// The WGSL module of all stages for `model`: compile-time bounds of the per-thread scratch,
/// then `common.wgsl`, `kinematics.wgsl`, `dynamics.wgsl`.
pub fn shader_source(model: &Model) -> String {
    format!(
        "const MAX_BODIES: u32 = {}u;\nconst MAX_NV: u32 = {}u;\nconst MAX_NNZ: u32 = {}u;\n\
         const MAX_JOINTS: u32 = {}u;\nconst WORKGROUP: u32 = {WORKGROUP}u;\n\n{COMMON_WGSL}\n\
         {KINEMATICS_WGSL}\n{DYNAMICS_WGSL}",
        model.n_bodies().max(1),
        model.nv().max(1),
        model.m_nnz().max(1),
        model.n_joints().max(1),
    )
}

/// Per-environment scratch floats of the kernels (slot layout in `shaders/common.wgsl`).
pub fn scratch_slots(model: &Model) -> usize {
    let nb = model.n_bodies().max(1);
    (12 + 12 + 6 * 4 + 10) * nb + model.m_nnz().max(1) + model.nv().max(1) + model.n_joints().max(1)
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
    state: wgpu::Buffer,
    inputs: wgpu::Buffer,
    outputs: wgpu::Buffer,
    _scratch: wgpu::Buffer,
    readback: wgpu::Buffer,
    /// One bind group per chunk of environments, with its width.
    bind_groups: Vec<(wgpu::BindGroup, usize)>,
    kinematics: wgpu::ComputePipeline,
    forward_dynamics: wgpu::ComputePipeline,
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
        let state_rows = BASE_ROWS + 2 * nj;
        let input_rows = nj + 9 * nb;
        let output_rows = 12 * nb + nv;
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
            wgpu::BufferUsages::STORAGE,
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
        let readback = buffer(
            "readback",
            output_bytes.max(state_bytes),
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
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Shader {
                stage: "kinematics/dynamics".into(),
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
            state,
            inputs,
            outputs,
            _scratch: scratch,
            readback,
            bind_groups,
            kinematics,
            forward_dynamics,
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
        self.check_stride("data", data.stride)?;
        let [force, point, torque] = data.ext_buffers();
        let mut off = 0u64;
        for buf in [&data.tau[..], force, point, torque] {
            self.ctx
                .queue
                .write_buffer(&self.inputs, off, bytemuck::cast_slice(buf));
            off += 4 * buf.len() as u64;
        }
        Ok(())
    }

    /// Queues `repeats` dispatches of `stage` over all environments (no upload, no readback).
    pub fn dispatch(&self, stage: Stage, repeats: usize) {
        let pipeline = match stage {
            Stage::Kinematics => &self.kinematics,
            Stage::ForwardDynamics => &self.forward_dynamics,
        };
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        for _ in 0..repeats {
            for (group, width) in &self.bind_groups {
                // One pass per chunk: passes are ordered, so chunks may share the scratch.
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor::default());
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, group, &[]);
                pass.dispatch_workgroups((*width as u32).div_ceil(WORKGROUP), 1, 1);
            }
        }
        self.ctx.queue.submit([enc.finish()]);
    }

    /// Reads `n_rows` rows of the output buffer from row `first_row` (waits for queued work).
    fn read_outputs(&self, first_row: usize, n_rows: usize) -> Result<Vec<f32>, GpuError> {
        let bytes = (n_rows * self.stride * 4) as u64;
        let mut enc = self
            .ctx
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        enc.copy_buffer_to_buffer(
            &self.outputs,
            (first_row * self.stride * 4) as u64,
            &self.readback,
            0,
            bytes,
        );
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
}
