//! `ceer train stage2 --expert NAME`: the arguments of the Stage-2 pipeline
//! ([`ceer_stages::stage2`]), merged into its config (`--config`, the shorthand flags, `--set`).

use std::path::PathBuf;

use anyhow::Result;
use ceer_learn::device::{init_threads, tune_allocator};
use ceer_stages::stage2::{Phase, Stage2Config, Stage2Options};
use clap::Args;

use super::config::{Overrides, load};

/// Arguments of `ceer train stage2`.
#[derive(Args, Debug)]
pub struct Stage2Args {
    /// EE expert (iso600, x100 x200 x400 y100 y200 y400 z100 z200 z400, fixed200) or root
    /// policy (resist, b60, b200, resist-yaw, b60-yaw, b200-yaw); shorthand for
    /// `--set hier.expert=NAME`.
    #[arg(long)]
    expert: String,
    /// Phase to run.
    #[arg(long, value_enum, default_value = "all")]
    phase: Phase,
    /// The frozen Stage-1 student (`*.policy` or `*.ckpt`, its `config.toml` beside it); default
    /// the config's `backbone` (the committed `experiments/stage1/run/student.policy`).
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// Output folder (default `runs/stage2/<expert>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the phase(s) from the files in `--out`.
    #[arg(long)]
    resume: bool,
    /// Number of environments (shorthand for `--set num_envs=N`).
    #[arg(long)]
    num_envs: Option<usize>,
    /// Iterations of every phase (teacher, force head, student).
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed of the environments, networks and minibatch order of every phase.
    #[arg(long)]
    seed: Option<u64>,
    /// TOML merged over the built-in default (`experiments/stage2/default.toml`).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: Overrides,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// The shorthand flags as `--set` overrides, before the explicit ones.
fn flag_overrides(args: &Stage2Args) -> Vec<String> {
    let mut sets = vec![format!("hier.expert=\"{}\"", args.expert)];
    if let Some(n) = args.num_envs {
        sets.push(format!("num_envs={n}"));
    }
    if let Some(seed) = args.seed {
        for key in [
            "seed",
            "teacher.runner.seed",
            "force_head.seed",
            "distill.seed",
        ] {
            sets.push(format!("{key}={seed}"));
        }
    }
    if let Some(it) = args.iterations {
        for phase in ["teacher", "force_head", "student"] {
            sets.push(format!("iterations.{phase}={it}"));
        }
    }
    if let Some(b) = &args.backbone {
        sets.push(format!("backbone=\"{}\"", b.display()));
    }
    sets.extend(args.overrides.set.iter().cloned());
    sets
}

/// Runs `ceer train stage2`.
pub fn run(args: Stage2Args) -> Result<()> {
    init_threads(args.threads);
    tune_allocator();
    ceer_stages::interrupt::install();
    if !ceer_env::root::is_root_policy(&args.expert) {
        ceer_env::compliance::ExpertSpec::named(&args.expert).map_err(|e| {
            anyhow::anyhow!(
                "--expert: {e}, or a root policy: {}",
                ceer_env::root::ROOT_POLICY_NAMES.join(", ")
            )
        })?;
    }
    if let Some(b) = &args.backbone {
        anyhow::ensure!(
            b.exists(),
            "missing backbone checkpoint {} (train one with `ceer train stage1`)",
            b.display()
        );
    }
    let cfg: Stage2Config = load(args.config.as_deref(), &flag_overrides(&args))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/stage2").join(&cfg.hier.expert));
    ceer_stages::stage2::run(
        &cfg,
        &Stage2Options {
            phase: args.phase,
            out,
            resume: args.resume,
        },
    )
}
