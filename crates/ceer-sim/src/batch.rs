//! Batched struct-of-arrays [`State`] and [`Data`] of N environments, and the algorithms run over
//! them: environments sit across SIMD lanes ([`Lanes`]) and rayon splits lane groups over threads.
//!
//! Layout: every per-environment quantity is stored component-major, `array[c * n_envs + env]`, so
//! a lane group reads W consecutive floats per component, and a GPU thread per environment reads
//! coalesced memory. The GPU backend uses the same arrays.

use std::sync::Mutex;

use rayon::prelude::*;

use crate::dynamics::{self, BaseState, ExtWrench, Workspace};
use crate::model::Model;
use crate::scalar::{LANES, Lanes, Real};
use crate::spatial::{Inertia, Sv, V3};
use crate::step::{
    self, ContactCandidate, StepConfig, StepInputs, StepScratch, contact_candidates,
};

/// One lane group of environments.
pub type L = Lanes<LANES>;

/// Per-environment state of N environments (MuJoCo's `qpos`/`qvel`, split by meaning).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct State {
    /// Number of environments.
    pub n_envs: usize,
    /// Number of environments rounded up to a whole lane group (storage stride).
    pub stride: usize,
    /// Number of joints.
    pub n_joints: usize,
    /// Base position, world (m), `[3][stride]`.
    pub base_pos: Vec<f32>,
    /// Base orientation quaternion (w, x, y, z), `[4][stride]`.
    pub base_quat: Vec<f32>,
    /// Base velocity of the origin in the base frame (m/s), `[3][stride]`.
    pub base_lin_vel_body: Vec<f32>,
    /// Base angular velocity in the base frame (rad/s), `[3][stride]`.
    pub base_ang_vel_body: Vec<f32>,
    /// Joint positions, `[n_joints][stride]`.
    pub q: Vec<f32>,
    /// Joint velocities, `[n_joints][stride]`.
    pub qd: Vec<f32>,
}

impl State {
    /// N environments at the origin, identity orientation, zero joints and velocities.
    pub fn new(model: &Model, n_envs: usize) -> Self {
        let stride = n_envs.div_ceil(LANES) * LANES;
        let nj = model.n_joints();
        let mut base_quat = vec![0.0; 4 * stride];
        base_quat[..stride].fill(1.0);
        Self {
            n_envs,
            stride,
            n_joints: nj,
            base_pos: vec![0.0; 3 * stride],
            base_quat,
            base_lin_vel_body: vec![0.0; 3 * stride],
            base_ang_vel_body: vec![0.0; 3 * stride],
            q: vec![0.0; nj * stride],
            qd: vec![0.0; nj * stride],
        }
    }

    /// Index of component `c` of environment `env`.
    #[inline(always)]
    pub fn at(&self, c: usize, env: usize) -> usize {
        c * self.stride + env
    }

    /// Bytes of the per-environment buffers.
    pub fn buffer_bytes(&self) -> usize {
        4 * (self.base_pos.len()
            + self.base_quat.len()
            + self.base_lin_vel_body.len()
            + self.base_ang_vel_body.len()
            + self.q.len()
            + self.qd.len())
    }

    /// Sets joint `j` of environment `env`.
    pub fn set_q(&mut self, env: usize, j: usize, value: f32) {
        let i = self.at(j, env);
        self.q[i] = value;
    }
}

/// Per-environment inputs and outputs of the algorithms (MuJoCo's `mjData` minus the state).
#[derive(Debug)]
pub struct Data {
    /// Stride (as in [`State`]).
    pub stride: usize,
    /// Joint torques, `[n_joints][stride]` (N·m).
    pub tau: Vec<f32>,
    /// External force per body, world frame (N), `[n_bodies * 3][stride]`; persists until changed.
    pub(crate) ext_force_world: Vec<f32>,
    /// Its application point in the body frame (m), `[n_bodies * 3][stride]`.
    pub(crate) ext_point_body: Vec<f32>,
    /// External pure torque per body, world frame (N·m), `[n_bodies * 3][stride]`.
    pub(crate) ext_torque_world: Vec<f32>,
    /// Whether any environment's wrench on each body has been set (others are known zeros).
    pub ext_used: Vec<bool>,
    /// Generalised accelerations (base body-frame `[v̇, ω̇]` first), `[nv][stride]`.
    pub qdd: Vec<f32>,
    /// Body positions in the world, `[n_bodies * 3][stride]`.
    pub body_pos_world: Vec<f32>,
    /// Body rotation matrices (row-major) in the world, `[n_bodies * 9][stride]`.
    pub body_rot_world: Vec<f32>,
    /// Joint position targets of the PD actuators, `[n_joints][stride]` (rad).
    pub q_target: Vec<f32>,
    /// Proportional gains, `[n_joints][stride]` (N·m/rad).
    pub kp: Vec<f32>,
    /// Derivative gains, `[n_joints][stride]` (N·m·s/rad).
    pub kd: Vec<f32>,
    /// Coulomb friction coefficient per environment.
    pub friction: Vec<f32>,
    /// Set when an environment's state became non-finite in a step (the environment layer resets it).
    pub nonfinite: Vec<bool>,
    /// Body carrying the randomised payload point mass, if any.
    pub payload_body: Option<usize>,
    /// Payload mass per environment (kg).
    pub payload_mass: Vec<f32>,
    /// Payload position in the payload body's frame, `[3][stride]` (m).
    pub payload_pos_body: Vec<f32>,
    /// Bodies whose centre of mass is shifted per environment (domain randomisation), slot by
    /// slot; `None` leaves a slot unused.
    pub com_shift_bodies: [Option<usize>; MAX_COM_SHIFTS],
    /// Each slot's centre-of-mass shift in its body's frame, `[3·MAX_COM_SHIFTS][stride]` (m):
    /// the body keeps its mass and its inertia about the centre of mass.
    pub com_shift_body: Vec<f32>,
    /// Per-joint armature scale per environment, `[n_joints][stride]` (1 = the model's armature).
    pub armature_scale: Vec<f32>,
    /// Contact candidates (sphere centres, capsule ends, box corners).
    pub candidates: Vec<ContactCandidate>,
    /// Normal contact force per candidate from the last step (N), `[n_candidates][stride]`.
    pub contact_normal_force: Vec<f32>,
    /// Tangential contact force per candidate, world frame (N), `[n_candidates * 3][stride]`.
    pub contact_tangent_force: Vec<f32>,
    scratch: Vec<Mutex<Scratch>>,
    step_scratch: Vec<Mutex<StepLanes>>,
}

/// Per-thread scratch of the step.
#[derive(Debug)]
struct StepLanes {
    gathered: Gathered,
    q_target: Vec<L>,
    kp: Vec<L>,
    kd: Vec<L>,
    armature_extra: Vec<L>,
    sc: StepScratch<L>,
}

/// Per-thread scratch of one lane group: gathered inputs and the algorithms' workspace.
#[derive(Debug)]
struct Scratch {
    gathered: Gathered,
    ws: Workspace<L>,
}

/// Declares [`DataSnapshot`] and [`Data::snapshot`] / [`Data::restore`] from one list of the
/// persistent buffers, so the three cannot disagree on which buffers a snapshot holds.
macro_rules! persistent_data {
    ($($f:ident: $t:ty),* $(,)?) => {
        /// What of [`Data`] persists from one step to the next (inputs set by the environment
        /// layer and the last step's contact forces), for an exact snapshot of a batch; the rest
        /// (kinematics, accelerations, scratch) is recomputed from [`State`] by [`kinematics`]
        /// and the next step.
        #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
        pub struct DataSnapshot {
            $($f: Vec<$t>,)*
        }

        impl Data {
            /// The persistent part of this batch's data.
            pub fn snapshot(&self) -> DataSnapshot {
                DataSnapshot {
                    $($f: self.$f.clone(),)*
                }
            }

            /// Restores a [`DataSnapshot`] of a batch of the same model and size (an error
            /// naming the first buffer whose length differs; nothing is changed then).
            pub fn restore(&mut self, s: &DataSnapshot) -> Result<(), String> {
                self.check_fits(s)?;
                $(self.$f.copy_from_slice(&s.$f);)*
                Ok(())
            }

            /// Whether a [`DataSnapshot`] fits this batch (what [`Data::restore`] checks before
            /// it changes anything): an error naming the first buffer whose length differs.
            pub fn check_fits(&self, s: &DataSnapshot) -> Result<(), String> {
                let lengths = [
                    $((stringify!($f), s.$f.len(), self.$f.len()),)*
                ];
                if let Some((name, saved, mine)) = lengths.iter().find(|(_, a, b)| a != b) {
                    return Err(format!(
                        "snapshot buffer {name} holds {saved} values, this batch {mine}"
                    ));
                }
                Ok(())
            }
        }
    };
}

// In the order of the serialised snapshot (checkpoints written before this list keep loading).
persistent_data!(
    tau: f32,
    ext_force_world: f32,
    ext_point_body: f32,
    ext_torque_world: f32,
    ext_used: bool,
    qdd: f32,
    q_target: f32,
    kp: f32,
    kd: f32,
    friction: f32,
    nonfinite: bool,
    payload_mass: f32,
    payload_pos_body: f32,
    com_shift_body: f32,
    armature_scale: f32,
    contact_normal_force: f32,
    contact_tangent_force: f32,
);

impl Data {
    /// Buffers for `state`'s environments.
    pub fn new(model: &Model, state: &State) -> Self {
        let s = state.stride;
        let nb = model.n_bodies();
        let threads = rayon::current_num_threads().max(1) + 1;
        let candidates = contact_candidates(model);
        Self {
            stride: s,
            tau: vec![0.0; model.n_joints() * s],
            ext_force_world: vec![0.0; nb * 3 * s],
            ext_point_body: vec![0.0; nb * 3 * s],
            ext_torque_world: vec![0.0; nb * 3 * s],
            ext_used: vec![false; nb],
            q_target: vec![0.0; model.n_joints() * s],
            kp: vec![0.0; model.n_joints() * s],
            kd: vec![0.0; model.n_joints() * s],
            friction: vec![1.0; s],
            nonfinite: vec![false; s],
            payload_body: None,
            payload_mass: vec![0.0; s],
            payload_pos_body: vec![0.0; 3 * s],
            com_shift_bodies: [None; MAX_COM_SHIFTS],
            com_shift_body: vec![0.0; 3 * MAX_COM_SHIFTS * s],
            armature_scale: vec![1.0; model.n_joints() * s],
            contact_normal_force: vec![0.0; candidates.len() * s],
            contact_tangent_force: vec![0.0; candidates.len() * 3 * s],
            step_scratch: (0..threads)
                .map(|_| {
                    Mutex::new(StepLanes {
                        gathered: Gathered::new(model),
                        q_target: vec![L::zero(); model.n_joints()],
                        kp: vec![L::zero(); model.n_joints()],
                        kd: vec![L::zero(); model.n_joints()],
                        armature_extra: vec![L::zero(); model.n_joints()],
                        sc: StepScratch::new(model, candidates.len()),
                    })
                })
                .collect(),
            candidates,
            qdd: vec![0.0; model.nv() * s],
            body_pos_world: vec![0.0; nb * 3 * s],
            body_rot_world: vec![0.0; nb * 9 * s],
            scratch: (0..threads)
                .map(|_| {
                    Mutex::new(Scratch {
                        gathered: Gathered::new(model),
                        ws: Workspace::new(model),
                    })
                })
                .collect(),
        }
    }

    /// Sets the external force on `body` of environment `env`: `force_world` at `point_body`.
    pub fn set_external_force(
        &mut self,
        env: usize,
        body: usize,
        force_world: [f32; 3],
        point_body: [f32; 3],
    ) {
        self.ext_used[body] = true;
        for c in 0..3 {
            let i = (body * 3 + c) * self.stride + env;
            self.ext_force_world[i] = force_world[c];
            self.ext_point_body[i] = point_body[c];
        }
    }
}

impl Data {
    /// Bytes of the per-environment buffers (thread scratch excluded).
    pub fn buffer_bytes(&self) -> usize {
        let f32s = self.tau.len()
            + self.ext_force_world.len() * 3
            + self.qdd.len()
            + self.body_pos_world.len()
            + self.body_rot_world.len()
            + self.q_target.len() * 3
            + self.friction.len()
            + self.contact_normal_force.len()
            + self.contact_tangent_force.len();
        4 * f32s + self.nonfinite.len()
    }

    /// Reads back the wrench on `body` of environment `env`: (force world, point body, torque world).
    pub fn external_wrench(&self, env: usize, body: usize) -> [[f32; 3]; 3] {
        let at = |buf: &[f32]| std::array::from_fn(|c| buf[(body * 3 + c) * self.stride + env]);
        [
            at(&self.ext_force_world),
            at(&self.ext_point_body),
            at(&self.ext_torque_world),
        ]
    }

    /// The raw external-wrench buffers (force world, point body, torque world), each
    /// `[n_bodies * 3][stride]`, for backends that upload them (the GPU backend).
    pub fn ext_buffers(&self) -> [&[f32]; 3] {
        [
            &self.ext_force_world,
            &self.ext_point_body,
            &self.ext_torque_world,
        ]
    }

    /// Sets the pure external torque on `body` of environment `env` (world frame, N·m).
    pub fn set_external_torque(&mut self, env: usize, body: usize, torque_world: [f32; 3]) {
        self.ext_used[body] = true;
        for (c, t) in torque_world.into_iter().enumerate() {
            self.ext_torque_world[(body * 3 + c) * self.stride + env] = t;
        }
    }
}

/// A raw pointer that may cross threads; every lane group writes a disjoint set of columns.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// Stores a lane group at `offset`.
    ///
    /// # Safety
    /// `offset + LANES` must be in bounds and no other thread may touch these elements.
    #[inline(always)]
    unsafe fn store(self, offset: usize, v: &L) {
        unsafe { std::ptr::copy_nonoverlapping(v.0.as_ptr(), self.0.add(offset), LANES) };
    }
}

#[inline(always)]
fn load3(buf: &[f32], row: usize, stride: usize, e0: usize) -> V3<L> {
    V3::new(
        L::load(&buf[row * stride + e0..]),
        L::load(&buf[(row + 1) * stride + e0..]),
        L::load(&buf[(row + 2) * stride + e0..]),
    )
}

/// Lane-group inputs gathered from the SoA buffers.
#[derive(Debug)]
struct Gathered {
    base: BaseState<L>,
    q: Vec<L>,
    qd: Vec<L>,
    tau: Vec<L>,
    ext: Vec<ExtWrench<L>>,
}

impl Gathered {
    fn new(model: &Model) -> Self {
        Gathered {
            base: BaseState {
                pos: V3::zero(),
                quat: [L::one(); 4],
                twist: Sv::zero(),
            },
            q: vec![L::zero(); model.n_joints()],
            qd: vec![L::zero(); model.n_joints()],
            tau: vec![L::zero(); model.n_joints()],
            ext: vec![ExtWrench::zero(); model.n_bodies()],
        }
    }
}

fn gather(model: &Model, state: &State, data: &Data, e0: usize, g: &mut Gathered) {
    let s = state.stride;
    g.base = BaseState {
        pos: load3(&state.base_pos, 0, s, e0),
        quat: std::array::from_fn(|c| L::load(&state.base_quat[c * s + e0..])),
        twist: Sv {
            ang: load3(&state.base_ang_vel_body, 0, s, e0),
            lin: load3(&state.base_lin_vel_body, 0, s, e0),
        },
    };
    for j in 0..model.n_joints() {
        g.q[j] = L::load(&state.q[j * s + e0..]);
        g.qd[j] = L::load(&state.qd[j * s + e0..]);
        g.tau[j] = L::load(&data.tau[j * s + e0..]);
    }
    for b in 0..model.n_bodies() {
        if !data.ext_used[b] {
            // Never set for any environment: skip reading nine rows of zeros.
            continue;
        }
        g.ext[b] = ExtWrench {
            force_world: load3(&data.ext_force_world, b * 3, s, e0),
            point_body: load3(&data.ext_point_body, b * 3, s, e0),
            torque_world: load3(&data.ext_torque_world, b * 3, s, e0),
        };
    }
}

/// Centre-of-mass shift slots of [`Data`] (the G1's pelvis and torso).
pub const MAX_COM_SHIFTS: usize = dynamics::MAX_EXTRA_INERTIA - 1;

/// The lane group's inertia additions: the payload point mass, then the centre-of-mass shifts.
fn extra_inertia(
    model: &Model,
    data: &Data,
    e0: usize,
) -> [Option<(usize, Inertia<L>)>; dynamics::MAX_EXTRA_INERTIA] {
    let s = data.stride;
    let p = &model.p32;
    let mut out = [None; dynamics::MAX_EXTRA_INERTIA];
    out[0] = data.payload_body.map(|body| {
        let m = L::load(&data.payload_mass[e0..]);
        let pos = load3(&data.payload_pos_body, 0, s, e0);
        (body, dynamics::point_mass(m, pos))
    });
    for (k, body) in data.com_shift_bodies.iter().enumerate() {
        out[1 + k] = body.map(|b| {
            let mass = L::splat(p.mass[b]);
            // A massless body has no centre of mass to move (its shift adds nothing).
            let inv_mass = if p.mass[b] > 0.0 {
                1.0 / p.mass[b]
            } else {
                0.0
            };
            let com = V3::splat(p.h[b]).scale(L::splat(inv_mass));
            let shift = load3(&data.com_shift_body, 3 * k, s, e0);
            (b, dynamics::com_shift(mass, com, shift))
        });
    }
    out
}

/// Forward dynamics for every environment: fills `data.qdd`.
pub fn forward_dynamics(model: &Model, state: &State, data: &mut Data) {
    let s = state.stride;
    let qdd = SharedMut(data.qdd.as_mut_ptr());
    let data_ref: &Data = data;
    let nv = model.nv();
    (0..s / LANES).into_par_iter().for_each(|group| {
        let e0 = group * LANES;
        let slot = rayon::current_thread_index().map_or(0, |t| t + 1);
        let mut guard = data_ref.scratch[slot % data_ref.scratch.len()]
            .lock()
            .expect("scratch lock");
        let Scratch { gathered: g, ws } = &mut *guard;
        gather(model, state, data_ref, e0, g);
        dynamics::forward_dynamics(model, ws, &g.base, &g.q, &g.qd, &g.tau, &g.ext);
        // SAFETY: lane group `group` owns columns e0..e0+LANES of every row.
        unsafe {
            for k in 0..nv {
                qdd.store(k * s + e0, &ws.rhs[k]);
            }
        }
    });
}

/// Forward kinematics for every environment: fills the body poses in `data`.
pub fn kinematics(model: &Model, state: &State, data: &mut Data) {
    let s = state.stride;
    let pos = SharedMut(data.body_pos_world.as_mut_ptr());
    let rot = SharedMut(data.body_rot_world.as_mut_ptr());
    let data_ref: &Data = data;
    (0..s / LANES).into_par_iter().for_each(|group| {
        let e0 = group * LANES;
        let slot = rayon::current_thread_index().map_or(0, |t| t + 1);
        let mut guard = data_ref.scratch[slot % data_ref.scratch.len()]
            .lock()
            .expect("scratch lock");
        let Scratch { gathered: g, ws } = &mut *guard;
        gather(model, state, data_ref, e0, g);
        dynamics::kinematics(model, ws, &g.base, &g.q);
        // SAFETY: lane group `group` owns columns e0..e0+LANES of every row.
        unsafe {
            for (b, x) in ws.x_world.iter().enumerate() {
                pos.store((b * 3) * s + e0, &x.pos.x);
                pos.store((b * 3 + 1) * s + e0, &x.pos.y);
                pos.store((b * 3 + 2) * s + e0, &x.pos.z);
                for (r, row) in x.rot.r.iter().enumerate() {
                    rot.store((b * 9 + r * 3) * s + e0, &row.x);
                    rot.store((b * 9 + r * 3 + 1) * s + e0, &row.y);
                    rot.store((b * 9 + r * 3 + 2) * s + e0, &row.z);
                }
            }
        }
    });
}

/// Advances every environment by one physics step (`cfg.dt`): PD actuation from `data.q_target`,
/// `kp`, `kd`, feed-forward `data.tau`, external wrenches, contacts, limits. Environments whose
/// state becomes non-finite are flagged in `data.nonfinite` (and left as they are).
pub fn step(model: &Model, cfg: &StepConfig, state: &mut State, data: &mut Data) {
    let s = state.stride;
    let nj = model.n_joints();
    let out = StateOut::new(state);
    let normal = SharedMut(data.contact_normal_force.as_mut_ptr());
    let tangent = SharedMut(data.contact_tangent_force.as_mut_ptr());
    let flags = data.nonfinite.as_mut_ptr() as usize;
    let state_ref: &State = state;
    let data_ref: &Data = data;
    let inv_dt = L::from_f64(1.0 / cfg.dt);
    (0..s / LANES).into_par_iter().for_each(|group| {
        let e0 = group * LANES;
        let slot = rayon::current_thread_index().map_or(0, |t| t + 1);
        let mut guard = data_ref.step_scratch[slot % data_ref.step_scratch.len()]
            .lock()
            .expect("scratch lock");
        let StepLanes {
            gathered: g,
            q_target,
            kp,
            kd,
            armature_extra,
            sc,
        } = &mut *guard;
        gather(model, state_ref, data_ref, e0, g);
        let arm = &model.p32.armature_dof[model.n_base_dofs()..];
        for j in 0..nj {
            q_target[j] = L::load(&data_ref.q_target[j * s + e0..]);
            kp[j] = L::load(&data_ref.kp[j * s + e0..]);
            kd[j] = L::load(&data_ref.kd[j * s + e0..]);
            let scale = L::load(&data_ref.armature_scale[j * s + e0..]);
            armature_extra[j] = (scale - L::one()) * L::splat(arm[j]);
        }
        sc.ws.extra_inertia = extra_inertia(model, data_ref, e0);
        let inputs = StepInputs {
            q_target,
            kp,
            kd,
            armature_extra,
            tau_ff: &g.tau,
            ext: &g.ext,
            friction: L::load(&data_ref.friction[e0..]),
        };
        step::step(
            model,
            cfg,
            &data_ref.candidates,
            sc,
            &mut g.base,
            &mut g.q,
            &mut g.qd,
            &inputs,
        );
        // SAFETY: lane group `group` owns columns e0..e0+LANES of every row of every buffer.
        unsafe {
            out.store(model, e0, g);
            for (c, f) in sc.normal_impulse.iter().enumerate() {
                normal.store(c * s + e0, &(*f * inv_dt));
            }
            for (c, f) in sc.tangent_impulse.iter().enumerate() {
                tangent.store((c * 3) * s + e0, &(f.x * inv_dt));
                tangent.store((c * 3 + 1) * s + e0, &(f.y * inv_dt));
                tangent.store((c * 3 + 2) * s + e0, &(f.z * inv_dt));
            }
            for lane in 0..LANES {
                let bad = !lane_finite(g, lane);
                *(flags as *mut bool).add(e0 + lane) = bad;
            }
        }
    });
}

fn lane_finite(g: &Gathered, lane: usize) -> bool {
    let b = &g.base;
    let scalars = [
        b.pos.x,
        b.pos.y,
        b.pos.z,
        b.quat[0],
        b.quat[1],
        b.quat[2],
        b.quat[3],
        b.twist.ang.x,
        b.twist.ang.y,
        b.twist.ang.z,
        b.twist.lin.x,
        b.twist.lin.y,
        b.twist.lin.z,
    ];
    scalars
        .iter()
        .chain(g.q.iter())
        .chain(g.qd.iter())
        .all(|v| v.0[lane].is_finite())
}

/// Raw pointers into a [`State`] for the lane groups' disjoint writes.
struct StateOut {
    stride: usize,
    base_pos: SharedMut,
    base_quat: SharedMut,
    lin: SharedMut,
    ang: SharedMut,
    q: SharedMut,
    qd: SharedMut,
}

impl StateOut {
    fn new(state: &mut State) -> Self {
        Self {
            stride: state.stride,
            base_pos: SharedMut(state.base_pos.as_mut_ptr()),
            base_quat: SharedMut(state.base_quat.as_mut_ptr()),
            lin: SharedMut(state.base_lin_vel_body.as_mut_ptr()),
            ang: SharedMut(state.base_ang_vel_body.as_mut_ptr()),
            q: SharedMut(state.q.as_mut_ptr()),
            qd: SharedMut(state.qd.as_mut_ptr()),
        }
    }

    /// # Safety
    /// Columns `e0..e0+LANES` must belong to the calling lane group only.
    unsafe fn store(&self, model: &Model, e0: usize, g: &Gathered) {
        let s = self.stride;
        let b = &g.base;
        unsafe {
            for (c, v) in [&b.pos.x, &b.pos.y, &b.pos.z].into_iter().enumerate() {
                self.base_pos.store(c * s + e0, v);
            }
            for (c, v) in b.quat.iter().enumerate() {
                self.base_quat.store(c * s + e0, v);
            }
            for (c, v) in [&b.twist.lin.x, &b.twist.lin.y, &b.twist.lin.z]
                .into_iter()
                .enumerate()
            {
                self.lin.store(c * s + e0, v);
            }
            for (c, v) in [&b.twist.ang.x, &b.twist.ang.y, &b.twist.ang.z]
                .into_iter()
                .enumerate()
            {
                self.ang.store(c * s + e0, v);
            }
            for j in 0..model.n_joints() {
                self.q.store(j * s + e0, &g.q[j]);
                self.qd.store(j * s + e0, &g.qd[j]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::randomize;
    use crate::model::BaseKind;

    /// The lane-vector path must give exactly what the scalar f32 path gives per environment.
    #[test]
    fn batched_forward_dynamics_equals_single_env_f32() {
        let model = crate::g1::load(BaseKind::Floating).unwrap();
        let n = 13; // not a multiple of the lane width
        let mut state = State::new(&model, n);
        let mut data = Data::new(&model, &state);
        randomize(&model, &mut state, &mut data, 7);
        data.set_external_force(3, 29, [0.0, 20.0, -5.0], [0.05, 0.0, 0.0]);
        forward_dynamics(&model, &state, &mut data);
        let s = state.stride;
        for e in 0..n {
            let v = |buf: &[f32], c: usize| buf[c * s + e];
            let base = BaseState {
                pos: V3::new(
                    v(&state.base_pos, 0),
                    v(&state.base_pos, 1),
                    v(&state.base_pos, 2),
                ),
                quat: std::array::from_fn(|c| v(&state.base_quat, c)),
                twist: Sv {
                    ang: V3::new(
                        v(&state.base_ang_vel_body, 0),
                        v(&state.base_ang_vel_body, 1),
                        v(&state.base_ang_vel_body, 2),
                    ),
                    lin: V3::new(
                        v(&state.base_lin_vel_body, 0),
                        v(&state.base_lin_vel_body, 1),
                        v(&state.base_lin_vel_body, 2),
                    ),
                },
            };
            let nj = model.n_joints();
            let q: Vec<f32> = (0..nj).map(|j| v(&state.q, j)).collect();
            let qd: Vec<f32> = (0..nj).map(|j| v(&state.qd, j)).collect();
            let tau: Vec<f32> = (0..nj).map(|j| v(&data.tau, j)).collect();
            let ext: Vec<ExtWrench<f32>> = (0..model.n_bodies())
                .map(|b| {
                    let w = data.external_wrench(e, b);
                    let r = |k: usize| V3::new(w[k][0], w[k][1], w[k][2]);
                    ExtWrench {
                        force_world: r(0),
                        point_body: r(1),
                        torque_world: r(2),
                    }
                })
                .collect();
            let mut ws = Workspace::<f32>::new(&model);
            dynamics::forward_dynamics(&model, &mut ws, &base, &q, &qd, &tau, &ext);
            for k in 0..model.nv() {
                assert_eq!(ws.rhs[k], data.qdd[k * s + e], "env {e} dof {k}");
            }
        }
    }
}
