//! `ceer config show`, and the `--set` flag every layered config takes (the loader itself is
//! [`ceer_stages::config`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};

pub use ceer_stages::config::{committed_file, load, to_toml, with_overrides};

/// `--set KEY=VALUE` overrides (repeatable; the last one of a key wins).
#[derive(Args, Debug, Clone, Default)]
pub struct Overrides {
    /// Override one config value: a dotted key and a TOML value (`env.num_envs=64`,
    /// `teacher.ppo.learning_rate=3e-4`, `env.commands.interface=5kp`); repeatable, applied
    /// after `--config`. `ceer config show` lists the keys.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Arguments of `ceer config`.
#[derive(Args, Debug)]
pub struct ConfigArgs {
    #[command(subcommand)]
    command: ConfigCommand,
}

#[derive(Subcommand, Debug)]
enum ConfigCommand {
    /// Print the effective config (the built-in default, `--config` and `--set` merged over
    /// it) as TOML: the text a run writes as its `config.toml`.
    Show(ShowArgs),
}

/// Which config to show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ConfigName {
    /// `ceer train stage1` (default: `experiments/stage1/default.toml`).
    Stage1,
    /// `ceer train stage2` (default: `experiments/stage2/default.toml`).
    Stage2,
    /// The stiffness protocol of `ceer eval stiffness`.
    Protocol,
}

/// Arguments of `ceer config show`.
#[derive(Args, Debug)]
struct ShowArgs {
    /// The config.
    #[arg(value_enum)]
    name: ConfigName,
    /// A TOML file merged over the built-in default.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: Overrides,
}

/// Runs `ceer config`.
pub fn run(args: ConfigArgs) -> Result<()> {
    let ConfigCommand::Show(a) = args.command;
    let file = a.config.as_deref();
    let text = match a.name {
        ConfigName::Stage1 => to_toml(&load::<ceer_stages::stage1::Stage1Config>(
            file,
            &a.overrides.set,
        )?)?,
        ConfigName::Stage2 => to_toml(&load::<ceer_stages::stage2::Stage2Config>(
            file,
            &a.overrides.set,
        )?)?,
        ConfigName::Protocol => to_toml(&load::<ceer_env::protocol::ProtocolConfig>(
            file,
            &a.overrides.set,
        )?)?,
    };
    print!("{text}");
    Ok(())
}
