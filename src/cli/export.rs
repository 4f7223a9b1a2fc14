//! `ceer export`: the deployable bundle (issue 16). This file only parses arguments and loads
//! the checkpoints; the bundle is written and checked by the `ceer-export` crate.
//!
//! - `ceer export bundle --out DIR [--backbone P] [--experts DIR] [--root DIR] [--json]`
//! - `ceer export verify --bundle DIR [--json]`
//!
//! `--experts DIR` / `--root DIR` hold one `ceer train stage2 --expert NAME --out DIR/NAME`
//! folder per Stage-2 policy (`config.toml`, `force_head.bpk`, `student.policy`); whatever
//! policies are there are exported (a subset is fine), each as its force head
//! (`ee/<expert>/force_head`, `root/<mode>/force_head`) and its student (`ee/<expert>`,
//! `root/<mode>`), over a one-environment hierarchy built from the bundle's backbone, which must
//! be the backbone the policy was trained on. Left out, they default to the committed
//! `experiments/stage2` and `experiments/root` (when those hold trained policies).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ceer_env::compliance::EE_EXPERT_NAMES;
use ceer_env::hier::HierConfig;
use ceer_env::moe::MOE_EXPERT_NAMES;
use ceer_env::root::ROOT_POLICY_NAMES;
use ceer_export::bundle::{BACKBONE, TRACE_SEED, TRACE_STEPS};
use ceer_export::stage2::Stage2Spec;
use ceer_export::{BundleSpec, NetworkSpec, export_bundle_with_stage2, verify_bundle};
use clap::{Args, Subcommand};

use ceer_stages::backend::PhysicsBackend;
use ceer_stages::controller::load_deployed;
use ceer_stages::stage1::{load_stage1_config, load_student, policy_env_config};
use ceer_stages::stage2::{Backbone, Stage2Config, build_hier, load_backbone};

/// The committed 3-kp student, the default backbone.
const DEFAULT_BACKBONE: &str = "experiments/stage1/run/student.policy";
/// The committed EE experts' folder, the default of `--experts`.
const DEFAULT_EXPERTS: &str = "experiments/stage2";
/// The committed root policies' folder, the default of `--root`.
const DEFAULT_ROOT: &str = "experiments/root";
/// The files of a deployed Stage-2 policy, in its folder.
const STAGE2_FILES: [&str; 3] = ["config.toml", "force_head.bpk", "student.policy"];

/// Arguments of `ceer export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    #[command(subcommand)]
    command: ExportCommand,
}

#[derive(Subcommand, Debug)]
enum ExportCommand {
    /// Write a bundle: every network as safetensors + ONNX, manifest.json, reference_io.json.
    Bundle(BundleArgs),
    /// Check a bundle: forward passes, ONNX, closed-loop replay, joint order, digests.
    Verify(VerifyArgs),
}

/// Arguments of `ceer export bundle`.
#[derive(Args, Debug)]
struct BundleArgs {
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// The backbone (a Stage-1 student: `*.policy` or a fine-tuning `*.ckpt`, with its
    /// `config.toml` beside it); default: the committed `experiments/stage1/run/student.policy`.
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// The Stage-1 config of the backbone (default: `config.toml` beside it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Folder of Stage-2 EE experts: one `ceer train stage2 --expert NAME --out DIR/NAME` folder
    /// per expert (`DIR/iso600`, `DIR/z100`, …; any subset), exported as `ee/NAME` and
    /// `ee/NAME/force_head`; default the committed `experiments/stage2` (when it holds any).
    #[arg(long)]
    experts: Option<PathBuf>,
    /// Folder of Stage-2 root policies, laid out as `--experts` (`DIR/resist`, `DIR/b60-yaw`,
    /// …), exported as `root/MODE` and `root/MODE/force_head`; default the committed
    /// `experiments/root` (when it holds any).
    #[arg(long)]
    root: Option<PathBuf>,
    /// Closed-loop trace length (policy steps).
    #[arg(long, default_value_t = TRACE_STEPS)]
    trace_steps: usize,
    /// Closed-loop trace seed.
    #[arg(long, default_value_t = TRACE_SEED)]
    trace_seed: u64,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `ceer export verify`.
#[derive(Args, Debug)]
struct VerifyArgs {
    /// The bundle folder.
    #[arg(long)]
    bundle: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs `ceer export`.
pub fn run(args: ExportArgs) -> Result<()> {
    match args.command {
        ExportCommand::Bundle(a) => bundle(a),
        ExportCommand::Verify(a) => verify(a),
    }
}

/// The Stage-2 policy folders under `--experts` / `--root` (`flag`): the sub-folders named by
/// `names` that exist, in `names` order. A given folder must exist and hold at least one; the
/// committed default may hold none.
fn stage2_dirs(
    flag: &str,
    what: &str,
    arg: &Option<PathBuf>,
    default: &str,
    names: &[&str],
) -> Result<Vec<(String, PathBuf)>> {
    let dir = match arg {
        Some(d) => {
            if !d.is_dir() {
                bail!(
                    "{flag} {}: no such folder: the {what} are not trained yet there (train one \
                     with `ceer train stage2 --expert NAME --out {}/NAME`), or leave {flag} out",
                    d.display(),
                    d.display()
                );
            }
            d.clone()
        }
        None => match super::config::committed_file(default, flag) {
            Ok(d) if d.is_dir() => d,
            _ => return Ok(Vec::new()),
        },
    };
    let found: Vec<(String, PathBuf)> = names
        .iter()
        .map(|n| (n.to_string(), dir.join(n)))
        .filter(|(_, d)| d.is_dir())
        .collect();
    anyhow::ensure!(
        !found.is_empty() || arg.is_none(),
        "{flag} {}: holds none of the {what} (sub-folders named {}, each written by `ceer train \
         stage2 --expert NAME --out {}/NAME`)",
        dir.display(),
        names.join(", "),
        dir.display()
    );
    Ok(found)
}

/// Every file of a deployed Stage-2 policy in `dir`, or an error naming the missing ones.
fn check_stage2_files(name: &str, dir: &Path) -> Result<()> {
    let missing: Vec<String> = STAGE2_FILES
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| !p.exists())
        .map(|p| p.display().to_string())
        .collect();
    anyhow::ensure!(
        missing.is_empty(),
        "the Stage-2 policy {name} in {} is incomplete: missing {} (train it with `ceer train \
         stage2 --expert {name} --out {}`)",
        dir.display(),
        missing.join(", "),
        dir.display()
    );
    Ok(())
}

/// The Stage-2 config of `dir`, checked to hold the policy `name` and to have been trained on
/// the bundle's backbone (the same file contents as `backbone`).
fn stage2_config(name: &str, dir: &Path, backbone: &Path) -> Result<Stage2Config> {
    let cfg_path = dir.join("config.toml");
    let cfg: Stage2Config = super::config::load(Some(&cfg_path), &[])
        .with_context(|| format!("the Stage-2 config {}", cfg_path.display()))?;
    anyhow::ensure!(
        cfg.hier.expert == name,
        "{} holds the policy {}, not {name} (the folder name)",
        dir.display(),
        cfg.hier.expert
    );
    let trained_on = ceer_stages::stage2::backbone_path(None, &cfg.backbone)
        .with_context(|| format!("the backbone {} of {}", cfg.backbone, cfg_path.display()))?;
    let read = |p: &Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
    anyhow::ensure!(
        read(&trained_on)? == read(backbone)?,
        "{name} ({}) was trained on the backbone {}, not the bundle's {}: pass --backbone {}",
        dir.display(),
        trained_on.display(),
        backbone.display(),
        trained_on.display()
    );
    Ok(cfg)
}

/// The deployed Stage-2 policy `name` in `dir`, over a one-environment hierarchy (seed `seed`,
/// observation noise off) on `backbone`.
fn load_stage2(name: &str, dir: &Path, backbone: &Backbone, seed: u64) -> Result<Stage2Spec> {
    check_stage2_files(name, dir)?;
    let cfg = stage2_config(name, dir, &backbone.path)?;
    let hier = HierConfig {
        obs: cfg.hier.obs.noise_free(),
        ..cfg.hier.clone()
    };
    let env = build_hier(backbone, &hier, 1, seed, PhysicsBackend::Cpu)
        .with_context(|| format!("building the hierarchy of {}", dir.display()))?;
    let critic = env.obs_dim() + env.privileged_dim() + env.force_dim();
    let deployed = load_deployed(dir, env.obs_dim(), critic)
        .with_context(|| format!("loading the Stage-2 policy {}", dir.display()))?;
    Ok(Stage2Spec {
        policy: name.to_string(),
        force_head: deployed.force_head,
        student: deployed.actor,
        hier: cfg.hier,
        env,
        source: dir.display().to_string(),
    })
}

/// What the bundle lacks of the paper's policies (`ee`, `root`, `moe`), given the EE experts
/// and root policies it holds.
fn not_included(ee: &[String], root: &[String]) -> BTreeMap<String, String> {
    let missing: Vec<&str> = MOE_EXPERT_NAMES
        .iter()
        .copied()
        .filter(|n| !ee.iter().any(|e| e == n))
        .collect();
    let mut out = BTreeMap::new();
    if ee.is_empty() {
        out.insert(
            "ee".to_string(),
            "not trained yet (Stage 2 EE experts)".to_string(),
        );
    } else if !missing.is_empty() {
        out.insert(
            "ee".to_string(),
            format!("not in this bundle: {}", missing.join(", ")),
        );
    }
    if root.is_empty() {
        out.insert(
            "root".to_string(),
            "not trained yet (Stage 2 root policies)".to_string(),
        );
    }
    if !missing.is_empty() {
        out.insert(
            "moe".to_string(),
            if ee.is_empty() {
                "not trained yet (needs the EE experts)".to_string()
            } else {
                format!("needs the ten EE experts; missing {}", missing.join(", "))
            },
        );
    }
    out
}

/// The backbone checkpoint, the committed one by default.
fn backbone_path(arg: &Option<PathBuf>) -> Result<(PathBuf, String)> {
    match arg {
        Some(p) => {
            anyhow::ensure!(p.exists(), "--backbone {}: no such file", p.display());
            Ok((p.clone(), p.display().to_string()))
        }
        None => Ok((
            super::config::committed_file(DEFAULT_BACKBONE, "--backbone")?,
            DEFAULT_BACKBONE.to_string(),
        )),
    }
}

fn bundle(args: BundleArgs) -> Result<()> {
    let ee_dirs = stage2_dirs(
        "--experts",
        "EE experts",
        &args.experts,
        DEFAULT_EXPERTS,
        &EE_EXPERT_NAMES,
    )?;
    let root_dirs = stage2_dirs(
        "--root",
        "root policies",
        &args.root,
        DEFAULT_ROOT,
        &ROOT_POLICY_NAMES,
    )?;
    anyhow::ensure!(args.trace_steps >= 8, "--trace-steps must be at least 8");
    let (checkpoint, source) = backbone_path(&args.backbone)?;
    let config = args.config.clone().unwrap_or_else(|| {
        checkpoint
            .parent()
            .unwrap_or(Path::new("."))
            .join("config.toml")
    });
    let cfg = load_stage1_config(&config, &[])?;
    // The bundle's q_target rule is `default + scale · a` (with the IK arm feed-forward in
    // `control.arm_feedforward`); the gait leg feed-forward is not in the format, and a bundle
    // without it would drive the legs wrongly.
    anyhow::ensure!(
        !cfg.env.leg_feedforward,
        "{}: env.leg_feedforward = true (gait-clock leg feed-forward) is not representable in ceer-bundle/1 yet",
        config.display()
    );
    let policy = load_student(&checkpoint, &cfg)?;
    let mut stage2 = Vec::new();
    if !(ee_dirs.is_empty() && root_dirs.is_empty()) {
        let backbone = load_backbone(&checkpoint)?;
        for (name, dir) in ee_dirs.iter().chain(&root_dirs) {
            stage2.push(load_stage2(name, dir, &backbone, args.trace_seed)?);
        }
    }
    let names = |d: &[(String, PathBuf)]| d.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>();
    let not_included = not_included(&names(&ee_dirs), &names(&root_dirs));
    let mut spec = BundleSpec {
        out: args.out.clone(),
        networks: vec![NetworkSpec {
            name: BACKBONE.into(),
            policy,
            env: policy_env_config(&cfg, cfg.student_history),
            source,
        }],
        not_included,
        trace_steps: args.trace_steps,
        trace_seed: args.trace_seed,
    };
    let summary = export_bundle_with_stage2(&mut spec, &mut stage2)
        .with_context(|| format!("exporting the bundle to {}", args.out.display()))?;
    // The training environment's settings, for `eval backbone --bundle` (the manifest is the
    // deployable contract; this file is what reproduces the project's own evaluation).
    let cfg_path = args.out.join("stage1_config.toml");
    ceer_learn::checkpoint::write_atomic(&cfg_path, super::config::to_toml(&cfg)?.as_bytes())?;
    eprintln!(
        "bundle {}: {} network(s), {} files, {} bytes; closed-loop trace {} steps (episode ends {:?})",
        summary.out.display(),
        summary.networks.len(),
        summary.files.len(),
        summary.total_bytes,
        summary.trace_steps,
        summary.trace_episode_ends
    );
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    Ok(())
}

fn verify(args: VerifyArgs) -> Result<()> {
    let report = verify_bundle(&args.bundle)
        .with_context(|| format!("verifying the bundle {}", args.bundle.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        eprintln!("{}", serde_json::to_string_pretty(&report)?);
    }
    anyhow::ensure!(
        report.passed,
        "the bundle {} failed verification (see the report)",
        args.bundle.display()
    );
    Ok(())
}
