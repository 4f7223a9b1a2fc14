//! `export verify`: loads every network of a bundle (the backbone and each Stage-2 force head
//! and student) from its files and checks it against the training model's recorded outputs,
//! checks that each Stage-2 student's reference input is built as its manifest says (the force
//! head's input and output on the same rows) and that the `moe` / `root_modes` sections are this
//! build's, re-runs the closed-loop trace with the bundle's weights, checks the joint order, the
//! URDF and every file's digest.

use std::path::{Path, PathBuf};

use ceer_learn::DeterministicPolicy;
use serde::Serialize;

use crate::error::{ExportError, Result};
use crate::ik::ManifestIk;
use crate::manifest::{self, Manifest, UNITREE_G1_29DOF_MOTOR_ORDER};
use crate::onnx::OnnxNet;
use crate::reference::{self, ArmIkStep, ReferenceIo, Samples, Trace};
use crate::safetensors::{SafeTensors, policy_from_tensors};

/// Largest accepted |bundle forward − training model| on the reference inputs.
pub const MAX_ABS_ERR: f32 = 1e-5;
/// Largest accepted |ONNX − training model|.
pub const ONNX_MAX_ABS_ERR: f32 = 1e-4;
/// Largest accepted closed-loop action difference (the replay is expected to be exact).
pub const CLOSED_LOOP_MAX_ERR: f32 = 1e-5;
/// Largest accepted |manifest IK − training environment's IK| (rad): two f64 implementations
/// of the same iteration differ by rounding only, and the warm-started iteration contracts.
pub const ARM_IK_MAX_ERR: f64 = 1e-8;

/// The figures of `export verify --json` (field names kept stable).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VerifyReport {
    /// Networks loaded and compared.
    pub networks_checked: usize,
    /// Largest |safetensors + project forward − training model| over every network's samples.
    pub max_abs_err: f32,
    /// Largest |ONNX − training model| over every network's samples.
    pub onnx_max_abs_err: f32,
    /// The runtime that produced `onnx_max_abs_err`.
    pub onnx_runtime: String,
    /// Largest action difference over the replayed closed-loop trace.
    pub closed_loop_max_err: f32,
    /// Largest observation difference over the replayed trace.
    pub closed_loop_obs_max_err: f32,
    /// Steps replayed.
    pub closed_loop_steps: usize,
    /// With the arm feed-forward: the largest |q_ik| difference (rad) between the IK rebuilt
    /// from the manifest alone and the training environment's, over the trace, and with a
    /// gravity compensation the largest difference of its offsets (null without).
    pub arm_ik_max_err_rad: Option<f64>,
    /// Whether `robot.joint_names` is Unitree's G1 29-DoF motor order and the model's.
    pub joint_order_matches_unitree: bool,
    /// Whether `robot.urdf_sha256` is this build's G1 URDF.
    pub urdf_matches: bool,
    /// Whether every file has the size and SHA-256 the manifest lists.
    pub files_match: bool,
    /// With Stage-2 networks: the largest difference between a student's reference input and
    /// what its manifest says it is built from (the force head's reference input and output on
    /// the same rows); null without.
    pub stage2_input_max_err: Option<f32>,
    /// With a `moe` / `root_modes` section: whether it equals this build's mixture and root
    /// modes for the networks the bundle holds (null without either).
    pub stage2_sections_match: Option<bool>,
    /// Every check within its bound.
    pub passed: bool,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = crate::error::read(path)?;
    serde_json::from_slice(&bytes).map_err(|source| ExportError::Json {
        path: path.to_path_buf(),
        cause: source,
    })
}

/// The manifest of the bundle in `dir`, checked for its format tag.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join("manifest.json");
    let m: Manifest = read_json(&path)?;
    if m.format != manifest::FORMAT {
        return Err(ExportError::invalid(
            &path,
            format!(
                "format is '{}', this ceer reads '{}'",
                m.format,
                manifest::FORMAT
            ),
        ));
    }
    Ok(m)
}

/// The network `name` of a bundle, from its safetensors file, checked against the manifest's
/// widths.
pub fn load_network(dir: &Path, m: &Manifest, name: &str) -> Result<DeterministicPolicy> {
    let net = m.networks.get(name).ok_or_else(|| {
        ExportError::invalid(dir.join("manifest.json"), format!("no network '{name}'"))
    })?;
    let path = dir.join(&net.safetensors);
    let policy = policy_from_tensors(&SafeTensors::read(&path)?, &path)?;
    check_widths(&path, policy.obs_dim(), policy.action_dim(), net)?;
    Ok(policy)
}

fn check_widths(path: &Path, d: usize, a: usize, net: &manifest::Network) -> Result<()> {
    if (d, a) != (net.input_dim, net.output_dim) {
        return Err(ExportError::invalid(
            path,
            format!(
                "maps {d} → {a}, the manifest says {} → {}",
                net.input_dim, net.output_dim
            ),
        ));
    }
    let frame = net.observation.frame_dim * net.observation.history;
    if frame != d {
        return Err(ExportError::invalid(
            path,
            format!("input width {d}, the manifest's observation has {frame} values"),
        ));
    }
    Ok(())
}

/// Largest |a − b| over two equally long sequences of rows (∞ when the shapes differ).
fn max_err(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    if a.len() != b.len() || a.iter().zip(b).any(|(x, y)| x.len() != y.len()) {
        return f32::INFINITY;
    }
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn rows(flat: &[f32], width: usize) -> Vec<Vec<f32>> {
    flat.chunks(width.max(1)).map(<[f32]>::to_vec).collect()
}

/// (project forward error, ONNX error) of one network on its samples.
fn check_network(
    dir: &Path,
    m: &Manifest,
    name: &str,
    s: &Samples,
) -> Result<(f32, f32, DeterministicPolicy)> {
    let mut policy = load_network(dir, m, name)?;
    let net = &m.networks[name];
    let flat = s.inputs.concat();
    let ours = rows(&policy.act(&flat)?, policy.action_dim());
    let onnx_path = dir.join(&net.onnx);
    let onnx = OnnxNet::read(&onnx_path)?;
    check_widths(&onnx_path, onnx.input_dim, onnx.output_dim, net)?;
    let theirs = rows(&onnx.run(&flat, &onnx_path)?, onnx.output_dim);
    Ok((
        max_err(&ours, &s.outputs),
        max_err(&theirs, &s.outputs),
        policy,
    ))
}

/// Whether every listed file has its recorded size and digest (missing files are errors).
fn files_match(dir: &Path, m: &Manifest) -> Result<bool> {
    let mut all = true;
    for (rel, d) in &m.files {
        let bytes = crate::error::read(&dir.join(rel))?;
        all &= bytes.len() as u64 == d.bytes && manifest::sha256_hex(&bytes) == d.sha256;
    }
    Ok(all)
}

fn joint_order_ok(m: &Manifest) -> Result<bool> {
    let model = ceer_sim::g1::load(ceer_sim::model::BaseKind::Floating)
        .map_err(|e| ExportError::Spec(format!("loading the G1 model: {e}")))?;
    let unitree = m
        .robot
        .joint_names
        .iter()
        .map(String::as_str)
        .eq(UNITREE_G1_29DOF_MOTOR_ORDER);
    let model_order = m
        .robot
        .joint_names
        .iter()
        .eq(model.joints.iter().map(|j| &j.name));
    Ok(unitree && model_order)
}

/// Replays the trace's arm feed-forward with the IK rebuilt from the manifest alone
/// ([`ManifestIk`]) and returns the largest joint difference (rad); `None` without a feed-forward.
fn arm_ik_err(m: &Manifest, t: &Trace, ref_path: &Path) -> Result<Option<f64>> {
    let Some(ff) = &m.control.arm_feedforward else {
        return Ok(None);
    };
    let invalid = |msg: String| ExportError::invalid(ref_path, msg);
    if t.arm_ik.len() != t.steps + 1 {
        return Err(invalid(format!(
            "the manifest has an arm feed-forward, so the trace needs {} arm_ik entries, not {}",
            t.steps + 1,
            t.arm_ik.len()
        )));
    }
    // The default pose's arm joints: the solution after a reset.
    let mut default = Vec::new();
    for arm in &ff.joints {
        let mut q = Vec::new();
        for name in arm {
            let j = m
                .robot
                .joint_names
                .iter()
                .position(|n| n == name)
                .ok_or_else(|| {
                    invalid(format!("arm joint '{name}' is not in robot.joint_names"))
                })?;
            q.push(m.control.default_joint_pos[j]);
        }
        default.push(q);
    }
    let ik = ManifestIk::new(ff);
    let mut q = default.clone();
    let mut worst = 0.0f64;
    if ff.gravity_compensation.is_some() && t.arm_ik.iter().any(|s| s.gravity_dq.is_none()) {
        return Err(invalid(
            "the manifest has a gravity compensation, so every arm_ik entry needs gravity_dq"
                .into(),
        ));
    }
    let mut compare = |q: &[Vec<f64>], recorded: &ArmIkStep| {
        for (h, (arm, rec)) in q.iter().zip(&recorded.q).enumerate() {
            for (a, b) in arm.iter().zip(rec) {
                worst = worst.max((a - b).abs());
            }
            // The gravity offsets from the manifest's rule at the recorded solution.
            if let (Some(dq), Some(rec_dq)) = (ik.gravity_offsets(h, rec), &recorded.gravity_dq) {
                for (a, b) in dq.iter().zip(&rec_dq[h]) {
                    worst = worst.max((a - b).abs());
                }
            }
        }
    };
    compare(&q, &t.arm_ik[0]);
    for k in 0..t.steps {
        let next = &t.arm_ik[k + 1];
        if t.episode_ends.contains(&k) {
            q.clone_from(&default);
        } else {
            for (h, arm) in q.iter_mut().enumerate() {
                ik.update(h, next.hand_pos[h], next.hand_quat[h], arm);
            }
        }
        compare(&q, next);
    }
    Ok(Some(worst))
}

/// The largest |a − b| over equally long slices (∞ when the lengths differ).
fn slice_err(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// For every network with a `from_network` term: its reference inputs against that network's
/// reference inputs (the other terms) and outputs (the term itself), row by row. `None` when no
/// network has such a term.
fn stage2_input_err(m: &Manifest, refs: &ReferenceIo, ref_path: &Path) -> Result<Option<f32>> {
    let mut worst = None;
    for (name, net) in &m.networks {
        for term in &net.observation.terms {
            let Some(src) = &term.from_network else {
                continue;
            };
            let missing = |n: &str| ExportError::invalid(ref_path, format!("no samples for '{n}'"));
            let (s, h) = (
                refs.networks.get(name).ok_or_else(|| missing(name))?,
                refs.networks.get(src).ok_or_else(|| missing(src))?,
            );
            let span = term.offset..term.offset + term.dim * term.history;
            let mut e = if s.inputs.len() == h.inputs.len() {
                0.0f32
            } else {
                f32::INFINITY
            };
            for ((x, hx), hy) in s.inputs.iter().zip(&h.inputs).zip(&h.outputs) {
                if span.end > x.len() {
                    e = f32::INFINITY;
                    continue;
                }
                let rest: Vec<f32> = x[..span.start]
                    .iter()
                    .chain(&x[span.end..])
                    .copied()
                    .collect();
                e = e
                    .max(slice_err(&x[span.clone()], hy))
                    .max(slice_err(&rest, hx));
            }
            worst = Some(worst.map_or(e, |w: f32| w.max(e)));
        }
    }
    Ok(worst)
}

/// Whether the manifest's `moe` and `root_modes` equal this build's for the networks it holds
/// (`None` when it has neither).
fn stage2_sections_ok(m: &Manifest) -> Result<Option<bool>> {
    if m.moe.is_none() && m.root_modes.is_none() {
        return Ok(None);
    }
    let policies: Vec<String> = m
        .networks
        .values()
        .filter_map(|n| n.stage2.as_ref())
        .filter(|s| s.role != "force_head")
        .map(|s| s.policy.clone())
        .collect();
    let (ee, root): (Vec<String>, Vec<String>) = policies
        .into_iter()
        .partition(|p| !ceer_env::root::is_root_policy(p));
    let moe = m
        .moe
        .as_ref()
        .map(|s| crate::stage2::moe_section(&ee).map(|ours| ours == *s))
        .transpose()?;
    let root = m
        .root_modes
        .as_ref()
        .map(|s| crate::stage2::root_modes_section(&root).map(|ours| ours == *s))
        .transpose()?;
    Ok(Some(moe.unwrap_or(true) && root.unwrap_or(true)))
}

/// Verifies the bundle in `dir`.
pub fn verify_bundle(dir: &Path) -> Result<VerifyReport> {
    let m = read_manifest(dir)?;
    let ref_path: PathBuf = dir.join(&m.reference_io);
    let refs: ReferenceIo = read_json(&ref_path)?;
    let (mut err, mut onnx_err) = (0.0f32, 0.0f32);
    let mut trace_policy = None;
    for name in m.networks.keys() {
        let s = refs.networks.get(name).ok_or_else(|| {
            ExportError::invalid(&ref_path, format!("no samples for network '{name}'"))
        })?;
        let (e, o, policy) = check_network(dir, &m, name, s)?;
        err = err.max(e);
        onnx_err = onnx_err.max(o);
        if *name == refs.closed_loop.network {
            trace_policy = Some(policy);
        }
    }
    let t = &refs.closed_loop;
    let mut policy = trace_policy.ok_or_else(|| {
        ExportError::invalid(
            &ref_path,
            format!("the trace's network '{}' is not in the manifest", t.network),
        )
    })?;
    let replay = reference::closed_loop(&t.network, &mut policy, &t.env_config, t.steps)?;
    let closed = max_err(&replay.action, &t.action);
    let closed_obs = max_err(&replay.obs, &t.obs);
    let arm_ik = arm_ik_err(&m, t, &ref_path)?;
    let joints = joint_order_ok(&m)?;
    let urdf = m.robot.urdf_sha256 == manifest::sha256_hex(ceer_sim::g1::G1_URDF.as_bytes());
    let files = files_match(dir, &m)?;
    let stage2_input = stage2_input_err(&m, &refs, &ref_path)?;
    let sections = stage2_sections_ok(&m)?;
    let passed = err <= MAX_ABS_ERR
        && stage2_input.is_none_or(|e| e <= MAX_ABS_ERR)
        && sections.unwrap_or(true)
        && onnx_err <= ONNX_MAX_ABS_ERR
        && closed <= CLOSED_LOOP_MAX_ERR
        && arm_ik.is_none_or(|e| e <= ARM_IK_MAX_ERR)
        && joints
        && urdf
        && files;
    Ok(VerifyReport {
        networks_checked: m.networks.len(),
        max_abs_err: err,
        onnx_max_abs_err: onnx_err,
        onnx_runtime: "ceer-export minimal interpreter (Gemm/Elu/Clip); independent runtimes: \
                       tract test, scripts/check_bundle_onnxruntime.py"
            .into(),
        closed_loop_max_err: closed,
        closed_loop_obs_max_err: closed_obs,
        closed_loop_steps: t.steps,
        arm_ik_max_err_rad: arm_ik,
        joint_order_matches_unitree: joints,
        urdf_matches: urdf,
        files_match: files,
        stage2_input_max_err: stage2_input,
        stage2_sections_match: sections,
        passed,
    })
}
