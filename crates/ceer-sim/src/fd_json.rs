//! The JSON interface of `ceer sim forward-dynamics`: world-frame states in, accelerations out.
//! Used by the CLI and by the tests that compare with the committed Pinocchio fixtures.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::dynamics::{BaseState, ExtWrench, Workspace, forward_dynamics, kinematics};
use crate::model::{BaseKind, HasParams, Model};
use crate::scalar::Real;
use crate::spatial::{Sv, V3};

/// One external force in an input sample.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceIn {
    /// Link (any URDF link, merged or not).
    pub link: String,
    /// Force in the world frame (N).
    pub force_world: Vec<f64>,
    /// Application point in the world frame (m); default: the link frame's origin.
    #[serde(default)]
    pub point_world: Option<Vec<f64>>,
}

/// One state of the robot.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleIn {
    /// Base origin in the world (m).
    pub base_pos: Vec<f64>,
    /// Base orientation (w, x, y, z).
    pub base_quat_wxyz: Vec<f64>,
    /// Velocity of the base origin, world frame (m/s).
    pub base_lin_vel_world: Vec<f64>,
    /// Base angular velocity, world frame (rad/s).
    pub base_ang_vel_world: Vec<f64>,
    /// Joint positions by name (missing: 0).
    #[serde(default)]
    pub joint_pos: BTreeMap<String, f64>,
    /// Joint velocities by name (missing: 0).
    #[serde(default)]
    pub joint_vel: BTreeMap<String, f64>,
    /// Joint torques by name (missing: 0).
    #[serde(default)]
    pub joint_torque: BTreeMap<String, f64>,
    /// External forces.
    #[serde(default)]
    pub external_forces: Vec<ForceIn>,
}

/// The input file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FdInput {
    /// Whether the joints carry their rotor armature.
    pub armature: bool,
    /// Gravity (default `[0, 0, -9.81]`).
    #[serde(default)]
    pub gravity: Option<Vec<f64>>,
    /// The states.
    pub samples: Vec<SampleIn>,
}

/// Accelerations of one sample.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SampleOut {
    /// Classical acceleration of the base origin, world frame (m/s²).
    pub base_lin_acc_world: [f64; 3],
    /// Base angular acceleration, world frame (rad/s²).
    pub base_ang_acc_world: [f64; 3],
    /// Joint accelerations in `joint_names` order.
    pub joint_acc: Vec<f64>,
}

/// The output file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FdOutput {
    /// Joint names in model order.
    pub joint_names: Vec<String>,
    /// One entry per input sample.
    pub samples: Vec<SampleOut>,
}

/// A bad input, naming the sample and field.
#[derive(Debug, thiserror::Error)]
#[error("sample {sample}, field '{field}': {message}")]
pub struct FdInputError {
    /// Sample index.
    pub sample: usize,
    /// Field path.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// Numeric precision of the evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// The validation path.
    F64,
    /// The simulator's batched precision.
    F32,
}

fn vec3(sample: usize, field: &str, v: &[f64]) -> Result<[f64; 3], FdInputError> {
    let err = |message: String| FdInputError {
        sample,
        field: field.to_string(),
        message,
    };
    if v.len() != 3 {
        return Err(err(format!("expected 3 numbers, got {}", v.len())));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(err("contains a non-finite number".into()));
    }
    Ok([v[0], v[1], v[2]])
}

/// A validated sample in model coordinates.
struct Prepared {
    base_pos: [f64; 3],
    quat: [f64; 4],
    v_world: [f64; 3],
    w_world: [f64; 3],
    q: Vec<f64>,
    qd: Vec<f64>,
    tau: Vec<f64>,
    /// (frame index, force world, point world or None).
    forces: Vec<(usize, [f64; 3], Option<[f64; 3]>)>,
}

fn joint_vector(
    model: &Model,
    sample: usize,
    field: &str,
    map: &BTreeMap<String, f64>,
) -> Result<Vec<f64>, FdInputError> {
    let mut out = vec![0.0; model.n_joints()];
    for (name, v) in map {
        let j = model.joint_index(name).ok_or_else(|| FdInputError {
            sample,
            field: format!("{field}.{name}"),
            message: "unknown joint".into(),
        })?;
        if !v.is_finite() {
            return Err(FdInputError {
                sample,
                field: format!("{field}.{name}"),
                message: "not a finite number".into(),
            });
        }
        out[j] = *v;
    }
    Ok(out)
}

fn prepare(model: &Model, i: usize, s: &SampleIn) -> Result<Prepared, FdInputError> {
    if s.base_quat_wxyz.len() != 4 {
        return Err(FdInputError {
            sample: i,
            field: "base_quat_wxyz".into(),
            message: format!("expected 4 numbers, got {}", s.base_quat_wxyz.len()),
        });
    }
    let quat = [
        s.base_quat_wxyz[0],
        s.base_quat_wxyz[1],
        s.base_quat_wxyz[2],
        s.base_quat_wxyz[3],
    ];
    let norm = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !norm.is_finite() || (norm - 1.0).abs() > 1e-3 {
        return Err(FdInputError {
            sample: i,
            field: "base_quat_wxyz".into(),
            message: format!("norm {norm} is more than 1e-3 from 1"),
        });
    }
    let mut forces = Vec::new();
    for (k, f) in s.external_forces.iter().enumerate() {
        let frame = model.frame_index(&f.link).ok_or_else(|| FdInputError {
            sample: i,
            field: format!("external_forces[{k}].link"),
            message: format!("unknown link '{}'", f.link),
        })?;
        let force = vec3(
            i,
            &format!("external_forces[{k}].force_world"),
            &f.force_world,
        )?;
        let point = match &f.point_world {
            Some(p) => Some(vec3(i, &format!("external_forces[{k}].point_world"), p)?),
            None => None,
        };
        forces.push((frame, force, point));
    }
    Ok(Prepared {
        base_pos: vec3(i, "base_pos", &s.base_pos)?,
        quat: quat.map(|x| x / norm),
        v_world: vec3(i, "base_lin_vel_world", &s.base_lin_vel_world)?,
        w_world: vec3(i, "base_ang_vel_world", &s.base_ang_vel_world)?,
        q: joint_vector(model, i, "joint_pos", &s.joint_pos)?,
        qd: joint_vector(model, i, "joint_vel", &s.joint_vel)?,
        tau: joint_vector(model, i, "joint_torque", &s.joint_torque)?,
        forces,
    })
}

fn v3<S: Real>(a: [f64; 3]) -> V3<S> {
    V3::new(S::from_f64(a[0]), S::from_f64(a[1]), S::from_f64(a[2]))
}

/// Converts a scalar back to f64 (only the two plain scalar types are used here).
pub trait ToF64: Real {
    /// The value as f64.
    fn to_f64(self) -> f64;
}
impl ToF64 for f64 {
    fn to_f64(self) -> f64 {
        self
    }
}
impl ToF64 for f32 {
    fn to_f64(self) -> f64 {
        self as f64
    }
}

fn evaluate<S: HasParams + ToF64>(model: &Model, p: &Prepared) -> SampleOut {
    let mut ws = Workspace::<S>::new(model);
    let quat = p.quat.map(S::from_f64);
    // Rotate world velocities into the base frame: v_body = Rᵀ v_world.
    let probe = BaseState {
        pos: v3(p.base_pos),
        quat,
        twist: Sv::zero(),
    };
    let q: Vec<S> = p.q.iter().map(|&x| S::from_f64(x)).collect();
    kinematics(model, &mut ws, &probe, &q);
    let rot = ws.x_world[0].rot;
    let floating = model.base == BaseKind::Floating;
    let twist = if floating {
        Sv {
            ang: rot.tmul_vec(v3(p.w_world)),
            lin: rot.tmul_vec(v3(p.v_world)),
        }
    } else {
        Sv::zero()
    };
    let mut ext = vec![ExtWrench::<S>::zero(); model.n_bodies()];
    for &(frame, force, point) in &p.forces {
        let fr = &model.frames[frame];
        let x_body = ws.x_world[fr.body];
        let point_world = match point {
            Some(pt) => v3(pt),
            None => x_body.apply_point(v3(fr.pose.pos)),
        };
        // Several forces on one body: accumulate the force at the body origin plus the moment.
        let r = point_world.sub(x_body.pos);
        let e = &mut ext[fr.body];
        e.force_world = e.force_world.add(v3(force));
        e.torque_world = e.torque_world.add(r.cross(v3(force)));
    }
    let qd: Vec<S> = p.qd.iter().map(|&x| S::from_f64(x)).collect();
    let tau: Vec<S> = p.tau.iter().map(|&x| S::from_f64(x)).collect();
    let base = BaseState {
        pos: v3(p.base_pos),
        quat,
        twist,
    };
    forward_dynamics(model, &mut ws, &base, &q, &qd, &tau, &ext);
    let nb0 = model.n_base_dofs();
    let (lin_world, ang_world) = if floating {
        let a = &ws.rhs;
        let dv = V3::new(a[0], a[1], a[2]);
        let dw = V3::new(a[3], a[4], a[5]);
        let classical = dv.add(twist.ang.cross(twist.lin));
        (rot.mul_vec(classical), rot.mul_vec(dw))
    } else {
        (V3::zero(), V3::zero())
    };
    let f = |v: V3<S>| [v.x.to_f64(), v.y.to_f64(), v.z.to_f64()];
    SampleOut {
        base_lin_acc_world: f(lin_world),
        base_ang_acc_world: f(ang_world),
        joint_acc: ws.rhs[nb0..].iter().map(|x| x.to_f64()).collect(),
    }
}

/// Validates the input and evaluates forward dynamics for every sample. `model` should carry its
/// armature; it is cleared here when the input says `"armature": false`.
pub fn run(model: &Model, input: &FdInput, precision: Precision) -> Result<FdOutput, FdInputError> {
    let mut model = model.clone();
    if !input.armature {
        model.clear_armature();
    }
    if let Some(g) = &input.gravity {
        let g = vec3(0, "gravity", g).map_err(|e| FdInputError { sample: 0, ..e })?;
        model.set_gravity(g);
    }
    let prepared = input
        .samples
        .iter()
        .enumerate()
        .map(|(i, s)| prepare(&model, i, s))
        .collect::<Result<Vec<_>, _>>()?;
    let samples = prepared
        .iter()
        .map(|p| match precision {
            Precision::F64 => evaluate::<f64>(&model, p),
            Precision::F32 => evaluate::<f32>(&model, p),
        })
        .collect();
    Ok(FdOutput {
        joint_names: model.joint_names(),
        samples,
    })
}
