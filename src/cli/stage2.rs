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
    /// `--set hier.expert=NAME`. `all`: the paper's fourteen policies (the eleven EE experts, then
    /// resist, b60, b200) one after another, each in `<out>/<name>` (default `runs/stage2/<name>`),
    /// each resumed from its own checkpoint when it has one, so the command continues where an
    /// interrupted one stopped.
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
    #[command(flatten)]
    mpi: super::mpi::MpiArgs,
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

/// The policies of `--expert all`, in training order.
pub fn all_policies() -> Vec<&'static str> {
    let mut names: Vec<&str> = ceer_env::compliance::EE_EXPERT_NAMES.to_vec();
    names.extend(&ceer_env::root::ROOT_POLICY_NAMES[..3]);
    names
}

/// Runs `ceer train stage2`.
pub fn run(args: Stage2Args) -> Result<()> {
    init_threads(args.threads);
    tune_allocator();
    ceer_stages::interrupt::install();
    if args.expert == "all" {
        anyhow::ensure!(
            !super::mpi::launched(),
            "--expert all under an MPI launcher: launch one data-parallel run per policy"
        );
        return run_all(args);
    }
    run_one(args)
}

/// `--expert all`: every policy in its own folder, resumed where it has a checkpoint.
fn run_all(args: Stage2Args) -> Result<()> {
    let base = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/stage2"));
    let names = all_policies();
    for (i, name) in names.iter().enumerate() {
        let out = base.join(name);
        let resume = out.join("teacher.ckpt").exists();
        eprintln!(
            "stage2 all: policy {}/{} {name} in {}{}",
            i + 1,
            names.len(),
            out.display(),
            if resume { " (resuming)" } else { "" }
        );
        run_one(Stage2Args {
            expert: name.to_string(),
            out: Some(out),
            resume,
            overrides: args.overrides.clone(),
            config: args.config.clone(),
            backbone: args.backbone.clone(),
            ..args
        })
        .map_err(|e| e.context(format!("stage2 all: policy {name}")))?;
    }
    Ok(())
}

/// One policy.
fn run_one(args: Stage2Args) -> Result<()> {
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
    let opts = Stage2Options {
        phase: args.phase,
        out,
        resume: args.resume,
    };
    if let Some(collective) = args.mpi.collective_if_launched()? {
        return ceer_stages::stage2::run_distributed(
            &cfg,
            &opts,
            collective,
            args.mpi.mpi_check_every,
        );
    }
    ceer_stages::stage2::run(&cfg, &opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--expert all` trains the paper's fourteen policies: the ten directional / isotropic EE
    /// experts, the fixed-200 baseline and the three root modes, each name once.
    #[test]
    fn all_is_the_papers_fourteen_policies() {
        let names = all_policies();
        assert_eq!(names.len(), 14);
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 14);
        for n in [
            "iso600", "x100", "z400", "fixed200", "resist", "b60", "b200",
        ] {
            assert!(names.contains(&n), "{n}");
        }
        for n in &names {
            assert!(
                ceer_env::root::is_root_policy(n)
                    || ceer_env::compliance::ExpertSpec::named(n).is_ok(),
                "{n} is a policy `train stage2` accepts"
            );
        }
    }
}
