//! `ceer checkpoint`: what a checkpoint holds, and a copy without its environment state.
//!
//! A checkpoint of 1024 G1 environments is ~17 MB, of which ~13 MB is the environments' state
//! (simulator state, command generators, perturbation schedules) that makes `--resume` an exact
//! continuation. `checkpoint slim` writes the ~5 MB rest (weights, optimiser, normalisers,
//! history): the form to commit, from which a resumed run restarts its environments.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_learn::checkpoint::{summarize, write_without_environment};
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
    }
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
