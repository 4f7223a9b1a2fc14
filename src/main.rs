//! `ceer`: the command-line entry point. Data flows one way: CLI → trainer / evaluator → env → sim.

mod cli;

use clap::{Parser, Subcommand};

/// The version and the commit `ceer` was built from (`0.1.0 (abc1234)`; see `build.rs`).
const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (",
    env!("CEER_GIT_COMMIT"),
    ")"
);

/// CEER2 in Rust: simulator, training and evaluation of compliant whole-body controllers for the G1.
#[derive(Parser, Debug)]
#[command(name = "ceer", version = VERSION, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulator tools: forward dynamics on given states, benchmarks, rollouts.
    Sim(cli::sim::SimArgs),
    /// Training: PPO benchmark tasks and the paper's stages.
    Train(cli::train::TrainArgs),
    /// Evaluation protocols: apparent stiffness under the paper's hand perturbations.
    Eval(cli::eval::EvalArgs),
    /// Configs: `config show stage1` prints the effective TOML a run would use.
    Config(cli::config::ConfigArgs),
    /// Deployable bundles: `export bundle` writes every network as safetensors + ONNX with the
    /// whole observation/action contract; `export verify` checks one.
    Export(cli::export::ExportArgs),
    /// Charts re-rendered from a run's metrics CSV or a stiffness report JSON.
    Plot(cli::plot::PlotArgs),
    /// Checkpoints: `checkpoint info` shows what one holds, `checkpoint slim` writes a copy
    /// without the environment state (to commit; a resume from it restarts the environments).
    Checkpoint(cli::checkpoint::CheckpointArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(args) => cli::sim::run(args),
        Command::Train(args) => cli::train::run(args),
        Command::Eval(args) => cli::eval::run(args),
        Command::Config(args) => cli::config::run(args),
        Command::Plot(args) => cli::plot::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Checkpoint(args) => cli::checkpoint::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
