//! `ceer train stage1`: the arguments of the Stage-1 pipeline ([`ceer_stages::stage1`]), merged
//! into its config (`--config`, the shorthand flags, then `--set`).

use std::path::PathBuf;

use anyhow::Result;
use ceer_learn::device::{init_threads, tune_allocator};
use ceer_stages::backend::PhysicsBackend;
use ceer_stages::stage1::{Phase, Stage1Config, Stage1Run};
use clap::{Args, ValueEnum};

use super::config::{Overrides, load};

/// Keypoint interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InterfaceArg {
    /// Root + two hands.
    #[value(name = "3kp")]
    Kp3,
    /// Root + hands + feet.
    #[value(name = "5kp")]
    Kp5,
}

/// Arguments of `ceer train stage1`.
#[derive(Args, Debug)]
pub struct Stage1Args {
    /// Phase to run (default: all three in order).
    #[arg(long, value_enum, default_value = "all")]
    phase: Phase,
    /// TOML merged over the built-in default (`experiments/stage1/default.toml`, compiled in):
    /// any subset of its keys; `ceer config show stage1` prints the result.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: Overrides,
    /// Output folder.
    #[arg(long, default_value = "runs/stage1")]
    out: PathBuf,
    /// Continue the phase(s) from the checkpoints in `--out` (an error if there are none).
    #[arg(long)]
    resume: bool,
    /// Replace an earlier run's outputs in `--out` (without it, a run refuses to write over the
    /// checkpoint, policy or metrics of a phase it runs, and keeps a differing `config.toml` as
    /// `config.before-N.toml`).
    #[arg(long)]
    overwrite: bool,
    /// Number of environments (shorthand for `--set env.num_envs=N`).
    #[arg(long)]
    num_envs: Option<usize>,
    /// Command interface (shorthand for `--set env.commands.interface=…`).
    #[arg(long, value_enum)]
    interface: Option<InterfaceArg>,
    /// Iterations of every phase (shorthand for `--set iterations.teacher=N` and the same for
    /// `student` and `finetune`).
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed of the environments, the networks' initialisation and the minibatch order of every
    /// phase (overrides the config's `env.seed`, `*.runner.seed` and `distill.seed`).
    #[arg(long)]
    seed: Option<u64>,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Physics backend of the environments (shorthand for `--set backend=…`).
    #[arg(long, value_enum)]
    backend: Option<PhysicsBackend>,
    #[command(flatten)]
    mpi: super::mpi::MpiArgs,
}

/// The shorthand flags as `--set` overrides, before the explicit ones (which win).
fn flag_overrides(args: &Stage1Args) -> Vec<String> {
    let mut sets = Vec::new();
    if let Some(n) = args.num_envs {
        sets.push(format!("env.num_envs={n}"));
    }
    if let Some(b) = args.backend {
        let name = b.to_possible_value().map(|v| v.get_name().to_string());
        sets.push(format!("backend={}", name.unwrap_or_default()));
    }
    if let Some(seed) = args.seed {
        for key in [
            "env.seed",
            "teacher.runner.seed",
            "finetune.runner.seed",
            "distill.seed",
        ] {
            sets.push(format!("{key}={seed}"));
        }
    }
    if let Some(i) = args.interface {
        let name = if i == InterfaceArg::Kp3 { "3kp" } else { "5kp" };
        sets.push(format!("env.commands.interface={name}"));
    }
    if let Some(it) = args.iterations {
        for phase in ["teacher", "student", "finetune"] {
            sets.push(format!("iterations.{phase}={it}"));
        }
    }
    sets.extend(args.overrides.set.iter().cloned());
    sets
}

/// The effective config of `ceer train stage1`.
fn load_config(args: &Stage1Args) -> Result<Stage1Config> {
    load(args.config.as_deref(), &flag_overrides(args))
}

/// Runs `ceer train stage1`.
pub fn run(args: Stage1Args) -> Result<()> {
    init_threads(args.threads);
    tune_allocator();
    ceer_stages::interrupt::install();
    let cfg = load_config(&args)?;
    let run = Stage1Run {
        phase: args.phase,
        out: args.out.clone(),
        resume: args.resume,
        overwrite: args.overwrite,
    };
    if let Some(collective) = args.mpi.collective_if_launched()? {
        return ceer_stages::stage1::run_distributed(
            &cfg,
            &run,
            collective,
            args.mpi.mpi_check_every,
        );
    }
    ceer_stages::stage1::run(&cfg, &run)
}
