//! `ceer export`: the deployable bundle (issue 16). This file only parses arguments and loads
//! the checkpoints; the bundle is written and checked by the `ceer-export` crate.
//!
//! - `ceer export bundle --out DIR [--backbone P] [--experts DIR] [--root DIR] [--json]`
//! - `ceer export verify --bundle DIR [--json]`

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ceer_export::bundle::{BACKBONE, TRACE_SEED, TRACE_STEPS};
use ceer_export::{BundleSpec, NetworkSpec, export_bundle, verify_bundle};
use clap::{Args, Subcommand};

use ceer_stages::stage1::{load_stage1_config, load_student, policy_env_config};

/// The committed 3-kp student, the default backbone.
const DEFAULT_BACKBONE: &str = "experiments/stage1/run/student.policy";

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
    /// Folder of the ten Stage-2 EE experts (not trained yet).
    #[arg(long)]
    experts: Option<PathBuf>,
    /// Folder of the three Stage-2 root policies (not trained yet).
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

/// Stage-2 policies are not trained yet: a given folder that does not exist says so; one that
/// exists cannot be exported by this version either.
fn stage2_folder(flag: &str, what: &str, dir: &Option<PathBuf>) -> Result<()> {
    let Some(dir) = dir else { return Ok(()) };
    if !dir.exists() {
        bail!(
            "{flag} {}: no such folder: the {what} are not trained yet (Stage 2); export the \
             backbone alone by leaving {flag} out",
            dir.display()
        );
    }
    bail!(
        "{flag} {}: exporting the {what} is not implemented yet (the manifest has room for them \
         under `networks`); leave {flag} out",
        dir.display()
    )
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
    stage2_folder("--experts", "EE experts", &args.experts)?;
    stage2_folder("--root", "root policies", &args.root)?;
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
    let not_included = BTreeMap::from([
        (
            "ee".to_string(),
            "not trained yet (Stage 2 EE experts)".to_string(),
        ),
        (
            "root".to_string(),
            "not trained yet (Stage 2 root policies)".to_string(),
        ),
        (
            "moe".to_string(),
            "not trained yet (needs the EE experts)".to_string(),
        ),
    ]);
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
    let summary = export_bundle(&mut spec)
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
