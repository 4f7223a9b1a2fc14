//! `ceer sim …`: simulator tools.

use clap::{Args, Subcommand};

/// Arguments of `ceer sim`.
#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(subcommand)]
    command: SimCommand,
}

#[derive(Subcommand, Debug)]
enum SimCommand {
    /// Placeholder until the dynamics land.
    Info,
}

/// Runs `ceer sim`.
pub fn run(args: SimArgs) -> anyhow::Result<()> {
    match args.command {
        SimCommand::Info => Ok(()),
    }
}
