//! `ceer sim …`: simulator tools (forward dynamics on given states, benchmarks).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ceer_sim::fd_json::{self, FdInput, Precision};
use ceer_sim::urdf::{LoadOptions, load_urdf_file, parse_armature_toml};
use ceer_sim::{BaseKind, Model, bench, g1};
use clap::{Args, Subcommand, ValueEnum};

/// Arguments of `ceer sim`.
#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(subcommand)]
    command: SimCommand,
}

/// Which robot to load.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// A URDF file instead of the built-in G1.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Armature side file (`[armature] joint = kg·m²`) for `--model`.
    #[arg(long, requires = "model")]
    armature: Option<PathBuf>,
    /// Weld the root link to the world instead of a floating base.
    #[arg(long)]
    fixed_base: bool,
}

impl ModelArgs {
    /// Loads the chosen model.
    pub fn load(&self) -> Result<Model> {
        let base = if self.fixed_base {
            BaseKind::Fixed
        } else {
            BaseKind::Floating
        };
        let Some(path) = &self.model else {
            return g1::load(base).context("loading the built-in G1");
        };
        let armature = match &self.armature {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                parse_armature_toml(&text).with_context(|| format!("in {}", p.display()))?
            }
            None => Default::default(),
        };
        load_urdf_file(path, &LoadOptions { base, armature })
            .with_context(|| format!("loading {}", path.display()))
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PrecisionArg {
    F64,
    F32,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
enum Stage {
    ForwardDynamics,
}

#[derive(Subcommand, Debug)]
enum SimCommand {
    /// Forward dynamics of given states (JSON in, JSON out).
    ForwardDynamics {
        /// Input JSON (see `ceer_sim::fd_json::FdInput`).
        #[arg(long)]
        input: PathBuf,
        /// Output JSON.
        #[arg(long)]
        output: PathBuf,
        /// Arithmetic: f64 (validation path) or f32 (the simulator's).
        #[arg(long, value_enum, default_value = "f64")]
        precision: PrecisionArg,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Throughput of a batched stage.
    Bench {
        /// Stage to time.
        #[arg(long, value_enum, default_value = "forward-dynamics")]
        stage: Stage,
        /// Number of environments.
        #[arg(long, default_value_t = 4096)]
        envs: usize,
        /// Worker threads.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Seconds to run.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: ModelArgs,
    },
}

/// Runs `ceer sim`.
pub fn run(args: SimArgs) -> Result<()> {
    match args.command {
        SimCommand::ForwardDynamics {
            input,
            output,
            precision,
            model,
        } => forward_dynamics(&input, &output, precision, &model),
        SimCommand::Bench {
            stage,
            envs,
            threads,
            seconds,
            json,
            model,
        } => {
            anyhow::ensure!(
                envs > 0 && threads > 0,
                "--envs and --threads must be positive"
            );
            let model = model.load()?;
            let result = match stage {
                Stage::ForwardDynamics => bench::forward_dynamics(&model, envs, threads, seconds),
            };
            if json {
                println!("{}", serde_json::to_string(&result)?);
            } else {
                println!(
                    "{:?}: {} envs, {} threads: {:.0} env evaluations/s ({:.3} µs per env)",
                    stage, result.envs, result.threads, result.per_env_per_s, result.us_per_env
                );
            }
            Ok(())
        }
    }
}

fn forward_dynamics(
    input: &PathBuf,
    output: &PathBuf,
    precision: PrecisionArg,
    model: &ModelArgs,
) -> Result<()> {
    let model = model.load()?;
    let text =
        std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let parsed: FdInput =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", input.display()))?;
    let precision = match precision {
        PrecisionArg::F64 => Precision::F64,
        PrecisionArg::F32 => Precision::F32,
    };
    let out = fd_json::run(&model, &parsed, precision)
        .with_context(|| format!("in {}", input.display()))?;
    let json = serde_json::to_string_pretty(&out)?;
    write_atomically(output, json.as_bytes())
}

/// Writes a file via a temporary sibling and a rename, so a crash never leaves half a file.
pub fn write_atomically(path: &PathBuf, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}
