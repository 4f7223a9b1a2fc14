//! `ceer checkpoint`: what a checkpoint holds, a copy without its environment state, and a
//! copy whose networks ignore one observation term (`zero-inputs`).
//!
//! A checkpoint of 1024 G1 environments is ~17 MB, of which ~13 MB is the environments' state
//! (simulator state, command generators, perturbation schedules) that makes `--resume` an exact
//! continuation. `checkpoint slim` writes the ~5 MB rest (weights, optimiser, normalisers,
//! history): the form to commit, from which a resumed run restarts its environments.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::terms::ObsTerm;
use ceer_learn::checkpoint::{summarize, write_without_environment, zero_input_weights};
use ceer_stages::config::load;
use ceer_stages::stage1::{Stage1Config, privileged_term_indices};
use clap::{Args, Subcommand};

/// Arguments of `ceer checkpoint`.
#[derive(Args, Debug)]
pub struct CheckpointArgs {
    #[command(subcommand)]
    command: CheckpointCommand,
}

#[derive(Subcommand, Debug)]
enum CheckpointCommand {
    /// Print a checkpoint's iteration, env steps, seed and section sizes.
    Info {
        /// The checkpoint file (`teacher.ckpt`, …).
        path: PathBuf,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Write a copy without the environments' state (a run resumed from it restarts its
    /// environments; weights, optimiser, normalisers and history are kept).
    Slim {
        /// The checkpoint to read.
        input: PathBuf,
        /// Where to write the copy (may equal the input).
        output: PathBuf,
    },
    /// Write a copy of a Stage-1 teacher checkpoint whose actor and critic ignore one
    /// privileged observation term (first-layer weights from its features and their Adam
    /// moments set to zero): the step before showing a teacher trained with the term in
    /// `env.obs.zeroed` that term, so that its use of the term is learned from a no-op.
    ZeroInputs {
        /// The teacher checkpoint to read.
        input: PathBuf,
        /// Where to write the copy (may equal the input).
        output: PathBuf,
        /// The observation term (its TOML name, e.g. `external_forces`).
        #[arg(long, default_value = "external_forces")]
        term: String,
        /// The Stage-1 config the checkpoint was trained with (its observation layout).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Overrides of that config (`key=value`, dotted keys).
        #[arg(long = "set")]
        set: Vec<String>,
    },
}

/// Runs `ceer checkpoint …`.
pub fn run(args: CheckpointArgs) -> Result<()> {
    match args.command {
        CheckpointCommand::Info { path, json } => info(&path, json),
        CheckpointCommand::Slim { input, output } => {
            let (before, after) = write_without_environment(&input, &output)
                .with_context(|| format!("slimming checkpoint {}", input.display()))?;
            eprintln!(
                "{} ({:.1} MB) → {} ({:.1} MB) without the environment state",
                input.display(),
                before as f64 / 1e6,
                output.display(),
                after as f64 / 1e6
            );
            Ok(())
        }
        CheckpointCommand::ZeroInputs {
            input,
            output,
            term,
            config,
            set,
        } => zero_inputs(&input, &output, &term, config.as_deref(), &set),
    }
}

fn zero_inputs(
    input: &Path,
    output: &Path,
    term: &str,
    config: Option<&Path>,
    sets: &[String],
) -> Result<()> {
    let cfg: Stage1Config = load(config, sets).context("loading the Stage-1 config")?;
    let term: ObsTerm = toml::Value::String(term.to_string())
        .try_into()
        .with_context(|| format!("`{term}` is not an observation term"))?;
    let inputs = privileged_term_indices(&cfg, term)?;
    let zeroed = zero_input_weights(input, output, &inputs, &inputs)
        .with_context(|| format!("zeroing the {term:?} inputs of {}", input.display()))?;
    eprintln!(
        "{} → {}: {zeroed} first-layer weights from the {} features of {term:?} (observation \
         {}..{}) set to zero in the actor and the critic",
        input.display(),
        output.display(),
        inputs.len(),
        inputs.first().copied().unwrap_or(0),
        inputs.last().map_or(0, |i| i + 1),
    );
    Ok(())
}

fn info(path: &Path, json: bool) -> Result<()> {
    let s = summarize(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    let text = if json {
        serde_json::to_string_pretty(&s)? + "\n"
    } else {
        info_text(path, &s)
    };
    // A closed pipe (`… | head`) ends the output quietly instead of panicking in `println!`.
    match std::io::stdout().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn info_text(path: &Path, s: &ceer_learn::checkpoint::CheckpointSummary) -> String {
    let mut out = format!(
        "{}: iteration {}, {} env steps, seed {}, {} envs, environment state {}\n",
        path.display(),
        s.iteration,
        s.env_steps,
        s.seed,
        s.num_envs,
        if s.has_environment_state {
            "stored (exact resume)"
        } else {
            "absent (a resume restarts the environments)"
        }
    );
    for (name, bytes) in &s.sections {
        out += &format!("  {name:<12} {:>10.3} MB\n", *bytes as f64 / 1e6);
    }
    out
}
