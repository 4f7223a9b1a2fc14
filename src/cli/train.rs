//! `ceer train …`: PPO benchmark tasks and the paper's training stages.

use clap::{Args, Subcommand};

/// Arguments of `ceer train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(subcommand)]
    task: TrainTask,
}

#[derive(Subcommand, Debug)]
enum TrainTask {
    /// Not yet available.
    Stage1,
}

/// Runs `ceer train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    match args.task {
        TrainTask::Stage1 => anyhow::bail!("train stage1 is not implemented yet (issue 6)"),
    }
}
