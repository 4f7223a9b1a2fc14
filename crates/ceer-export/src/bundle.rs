//! `export bundle`: writes every network (safetensors + ONNX), `manifest.json` and
//! `reference_io.json` into one folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ceer_env::env::{EnvConfig, G1Env};
use ceer_learn::DeterministicPolicy;
use serde::Serialize;

use crate::error::{ExportError, Result, write};
use crate::manifest::{self, FileDigest, Manifest, Network};
use crate::reference::{self, ReferenceIo, Samples};
use crate::safetensors::network_tensors;
use crate::stage2::{self, Stage2Network, Stage2Spec};

/// The name of the network every bundle has.
pub const BACKBONE: &str = "backbone";
/// Reference samples per network.
pub const SAMPLES: usize = 8;
/// Default closed-loop trace length (policy steps).
pub const TRACE_STEPS: usize = 200;
/// Default seed of the closed-loop trace.
pub const TRACE_SEED: u64 = 12_345;

/// One network to export.
pub struct NetworkSpec {
    /// Bundle name (`backbone`: lower-case, digits, `_`, `-`, `/`; the Stage-2 networks are
    /// [`Stage2Spec`]s).
    pub name: String,
    /// The trained policy (mean action behind its normaliser).
    pub policy: DeterministicPolicy,
    /// The environment it was trained in (its observation and actuation).
    pub env: EnvConfig,
    /// The checkpoint it came from (recorded in the manifest).
    pub source: String,
}

/// What to export.
pub struct BundleSpec {
    /// Output folder (created).
    pub out: PathBuf,
    /// Networks; the first must be [`BACKBONE`].
    pub networks: Vec<NetworkSpec>,
    /// Policies not in the bundle, with the reason (e.g. `"ee": "not trained yet"`).
    pub not_included: BTreeMap<String, String>,
    /// Closed-loop trace length.
    pub trace_steps: usize,
    /// Closed-loop trace seed.
    pub trace_seed: u64,
}

/// What `export bundle` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct BundleSummary {
    /// Folder.
    pub out: PathBuf,
    /// Networks written.
    pub networks: Vec<String>,
    /// Every file and its size (bytes).
    pub files: BTreeMap<String, u64>,
    /// Total size (bytes).
    pub total_bytes: u64,
    /// Steps of the closed-loop trace and where its episodes ended.
    pub trace_steps: usize,
    /// Steps at which the trace's episode ended.
    pub trace_episode_ends: Vec<usize>,
}

/// Whether `name` is a safe relative network name.
fn check_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.split('/').all(|p| {
            !p.is_empty()
                && !p.starts_with('-')
                && p.chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-')
        });
    if ok {
        Ok(())
    } else {
        Err(ExportError::Spec(format!(
            "network name '{name}' must be lower-case words, digits, '_' and '-' (not first) separated by '/'"
        )))
    }
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ExportError::io(dir, e))
}

/// Writes `rel` under `out`, recording its digest.
fn put(
    out: &Path,
    rel: &str,
    bytes: &[u8],
    files: &mut BTreeMap<String, FileDigest>,
) -> Result<()> {
    let path = out.join(rel);
    if let Some(dir) = path.parent() {
        create_dir(dir)?;
    }
    write(&path, bytes)?;
    files.insert(
        rel.into(),
        FileDigest {
            sha256: manifest::sha256_hex(bytes),
            bytes: bytes.len() as u64,
        },
    );
    Ok(())
}

/// Writes `policy`'s safetensors and ONNX files as network `name`; returns their paths.
fn write_files(
    out: &Path,
    name: &str,
    policy: &DeterministicPolicy,
    source: &str,
    files: &mut BTreeMap<String, FileDigest>,
) -> Result<(String, String)> {
    check_name(name)?;
    let (st, onnx) = (
        format!("networks/{name}.safetensors"),
        format!("networks/{name}.onnx"),
    );
    put(out, &st, &network_tensors(policy).to_bytes(), files)?;
    let meta = [
        ("network".to_string(), name.to_string()),
        ("manifest".to_string(), "manifest.json".to_string()),
        ("source".to_string(), source.to_string()),
    ];
    put(
        out,
        &onnx,
        &crate::onnx::policy_to_onnx(policy, name, &meta),
        files,
    )?;
    Ok((st, onnx))
}

/// One network to write: its name, model, input, output and provenance.
struct Entry<'a> {
    name: &'a str,
    policy: &'a DeterministicPolicy,
    observation: manifest::Observation,
    output: String,
    source: &'a str,
    stage2: Option<Stage2Network>,
}

/// Writes `e`'s two files under `out` and returns its manifest entry.
fn write_entry(
    out: &Path,
    e: Entry<'_>,
    files: &mut BTreeMap<String, FileDigest>,
) -> Result<Network> {
    let (safetensors, onnx) = write_files(out, e.name, e.policy, e.source, files)?;
    let p = e.policy;
    Ok(Network {
        onnx,
        safetensors,
        input_dim: p.obs_dim(),
        output_dim: p.action_dim(),
        dims: p.mean.dims.clone(),
        activation: "elu(alpha=1) after every layer but the last".into(),
        normalizer: p.obs_norm.as_ref().is_some_and(|n| n.count > 0.0),
        observation: e.observation,
        output: e.output,
        source: e.source.to_string(),
        stage2: e.stage2,
    })
}

/// The manifest entry of one backbone-like network and its two files (written under `out`).
fn write_network(
    out: &Path,
    spec: &NetworkSpec,
    env: &G1Env,
    files: &mut BTreeMap<String, FileDigest>,
) -> Result<Network> {
    check_name(&spec.name)?;
    let p = &spec.policy;
    if p.obs_dim() != env.obs_dim() || p.action_dim() != env.action_dim() {
        return Err(ExportError::Spec(format!(
            "network '{}' maps {} → {}, its environment {} → {}",
            spec.name,
            p.obs_dim(),
            p.action_dim(),
            env.obs_dim(),
            env.action_dim()
        )));
    }
    let entry = Entry {
        name: &spec.name,
        policy: p,
        observation: manifest::observation(env),
        output: format!(
            "action [N, {}] in robot.joint_names order, turned into joint targets by control.q_target_rule",
            p.action_dim()
        ),
        source: &spec.source,
        stage2: None,
    };
    write_entry(out, entry, files)
}

/// Writes one Stage-2 policy's force head and student; returns their (name, entry, samples).
fn write_stage2(
    out: &Path,
    spec: &mut Stage2Spec,
    steps: usize,
    files: &mut BTreeMap<String, FileDigest>,
) -> Result<Vec<(String, Network, Samples)>> {
    stage2::check_widths(spec)?;
    let (student_name, head_name) = (
        stage2::network_name(&spec.policy),
        stage2::force_head_name(&spec.policy),
    );
    let hl = stage2::hl_observation(&spec.env, &spec.hier.obs)?;
    let student_obs = stage2::student_observation(&hl, &spec.env, &head_name);
    let (facts, head_facts) = stage2::network_facts(spec)?;
    let (head_samples, student_samples) = stage2::samples(spec, steps, SAMPLES)?;
    let head = Entry {
        name: &head_name,
        policy: &spec.force_head,
        observation: hl,
        output: format!(
            "force estimate [N, {}]: the force terms times stage2.force_scale_n = N; the              `from_network` term of {student_name}'s input",
            spec.force_head.action_dim()
        ),
        source: &spec.source,
        stage2: Some(head_facts),
    };
    let head = write_entry(out, head, files)?;
    let student = Entry {
        name: &student_name,
        policy: &spec.student,
        observation: student_obs,
        output: format!(
            "raw HL action [N, {}], applied to the nominal command by stage2.apply",
            spec.student.action_dim()
        ),
        source: &spec.source,
        stage2: Some(facts),
    };
    let student = write_entry(out, student, files)?;
    Ok(vec![
        (head_name, head, head_samples),
        (student_name, student, student_samples),
    ])
}

fn to_json<T: Serialize>(v: &T) -> Vec<u8> {
    let mut s = serde_json::to_string_pretty(v).expect("bundle JSON serialises");
    s.push('\n');
    s.into_bytes()
}

/// Writes the bundle of `spec` (the backbone networks only).
pub fn export_bundle(spec: &mut BundleSpec) -> Result<BundleSummary> {
    export_bundle_with_stage2(spec, &mut [])
}

/// Writes the bundle of `spec` with the Stage-2 policies `policies` (each its force head and
/// student, sampled over a `spec.trace_steps`-step closed loop), and the manifest's `moe` (when
/// any EE expert is among them) and `root_modes` (when any root policy is).
pub fn export_bundle_with_stage2(
    spec: &mut BundleSpec,
    policies: &mut [Stage2Spec],
) -> Result<BundleSummary> {
    if spec.networks.first().map(|n| n.name.as_str()) != Some(BACKBONE) {
        return Err(ExportError::Spec(format!(
            "the first network must be '{BACKBONE}'"
        )));
    }
    create_dir(&spec.out)?;
    let mut files = BTreeMap::new();
    let mut networks = BTreeMap::new();
    let mut samples = BTreeMap::new();
    let mut trace = None;
    let mut robot_env = None;
    for net in spec.networks.iter_mut() {
        let mut cfg = net.env.clone();
        cfg.num_envs = 1;
        cfg.seed = spec.trace_seed;
        let env = G1Env::new(cfg.clone())?;
        let entry = write_network(&spec.out, net, &env, &mut files)?;
        let t = reference::closed_loop(&net.name, &mut net.policy, &cfg, spec.trace_steps)?;
        samples.insert(
            net.name.clone(),
            reference::samples_from_trace(&t, &mut net.policy, SAMPLES)?,
        );
        networks.insert(net.name.clone(), entry);
        if trace.is_none() {
            trace = Some(t);
            robot_env = Some(env);
        }
    }
    let mut names: Vec<String> = spec.networks.iter().map(|n| n.name.clone()).collect();
    let control = manifest::control(robot_env.as_ref().expect("a backbone"));
    for s in policies.iter_mut() {
        if manifest::control(&s.env.g1) != control {
            return Err(ExportError::Spec(format!(
                "{}: its hierarchy's robot control (gains, scales, default pose, feed-forward) \
                 differs from the backbone's",
                s.source
            )));
        }
        for (name, entry, sample) in write_stage2(&spec.out, s, spec.trace_steps, &mut files)? {
            if networks.insert(name.clone(), entry).is_some() {
                return Err(ExportError::Spec(format!("network '{name}' given twice")));
            }
            samples.insert(name.clone(), sample);
            names.push(name);
        }
    }
    let (ee, root): (Vec<String>, Vec<String>) = policies
        .iter()
        .map(|s| s.policy.clone())
        .partition(|p| !ceer_env::root::is_root_policy(p));
    let (trace, env) = (trace.expect("a backbone"), robot_env.expect("a backbone"));
    let trace_episode_ends = trace.episode_ends.clone();
    let reference = ReferenceIo {
        format: reference::FORMAT.into(),
        networks: samples,
        closed_loop: trace,
    };
    put(
        &spec.out,
        "reference_io.json",
        &to_json(&reference),
        &mut files,
    )?;
    let manifest = Manifest {
        format: manifest::FORMAT.into(),
        producer: format!("ceer {}", env!("CARGO_PKG_VERSION")),
        robot: manifest::robot(&env),
        control: manifest::control(&env),
        command: manifest::command(&env),
        trained_ranges: manifest::trained_ranges(&env),
        networks,
        moe: (!ee.is_empty())
            .then(|| stage2::moe_section(&ee))
            .transpose()?,
        root_modes: (!root.is_empty())
            .then(|| stage2::root_modes_section(&root))
            .transpose()?,
        not_included: spec.not_included.clone(),
        reference_io: "reference_io.json".into(),
        files: files.clone(),
    };
    let bytes = to_json(&manifest);
    write(&spec.out.join("manifest.json"), &bytes)?;
    let mut sizes: BTreeMap<String, u64> =
        files.iter().map(|(k, v)| (k.clone(), v.bytes)).collect();
    sizes.insert("manifest.json".into(), bytes.len() as u64);
    Ok(BundleSummary {
        out: spec.out.clone(),
        networks: names,
        total_bytes: sizes.values().sum(),
        files: sizes,
        trace_steps: spec.trace_steps,
        trace_episode_ends,
    })
}
