//! The Stage-2 controllers the EE evaluation commands drive (`--controller`), and the hierarchy
//! they run in: `moe` (the ten experts of `experiments/stage2/<name>/` mixed analytically,
//! `ceer_env::moe::MoeController`), `oracle-force` (the backbone with `x_nom + F_true/K`),
//! `expert:NAME` (one trained expert) and `backbone:NAME` (the zero HL action under NAME's
//! settings). Flow: CLI → these loaders → `ceer_env` protocol → `HierEnv` → simulator.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::compliance::ExpertSpec;
use ceer_env::env::EnvConfig;
use ceer_env::hier::{FORCE_OBS_DIM, HierConfig, HierEnv, hier_env_config};
use ceer_env::hier_eval::{HandOrientation, HlController, ZeroHl};
use ceer_env::moe::{ExpertNet, HlObsLayout, MOE_EXPERT_NAMES, MoeController, OracleForce};
use clap::Args;

use super::config::{committed_file, load};
use ceer_stages::controller::{ExpertController, load_deployed};
use ceer_stages::stage2::{Backbone, Stage2Config, backbone_path, build_hier_from, load_backbone};

/// The files of a deployed expert, in its run folder.
const EXPERT_FILES: [&str; 3] = ["config.toml", "force_head.bpk", "student.policy"];

/// Controller flags shared by the EE evaluation commands.
#[derive(Args, Debug, Clone)]
pub(crate) struct ControllerArgs {
    /// `moe`, `oracle-force`, `expert:NAME` (a trained expert: force head + student) or
    /// `backbone:NAME` (the zero HL action under NAME's settings: the backbone alone).
    #[arg(long)]
    pub controller: String,
    /// `moe`: the folder holding one `ceer train stage2` output folder per expert
    /// (`DIR/iso600`, `DIR/x100`, …); default the committed `experiments/stage2`.
    #[arg(long)]
    pub experts: Option<PathBuf>,
    /// `expert:NAME`: a `ceer train stage2` output folder or its `student.policy` (default: the
    /// committed `experiments/stage2/NAME/`).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Override the backbone the experts were trained on.
    #[arg(long)]
    pub backbone: Option<PathBuf>,
    /// Force magnitudes (N), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,30")]
    pub magnitudes: Vec<f64>,
    /// Left-hand EE centre (m, heading frame; the right hand mirrors it in y).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub ee_center: Option<Vec<f64>>,
    /// Commanded hand orientation at the EE centre: `identity` ([C]) or `nominal` (the default
    /// pose's, as the backbone was trained around).
    #[arg(long, value_enum, default_value_t = OrientationArg::Identity)]
    pub hand_orientation: OrientationArg,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// `--hand-orientation`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum OrientationArg {
    /// Identity in the heading frame.
    Identity,
    /// The default pose's hand orientation.
    Nominal,
}

impl ControllerArgs {
    /// The protocol's hand orientation.
    pub(crate) fn orientation(&self) -> HandOrientation {
        match self.hand_orientation {
            OrientationArg::Identity => HandOrientation::Identity,
            OrientationArg::Nominal => HandOrientation::Nominal,
        }
    }

    /// The left-hand EE centre (m).
    pub(crate) fn centre(&self) -> [f64; 3] {
        match &self.ee_center {
            Some(c) => [c[0], c[1], c[2]],
            None => ceer_env::hier_eval::EE_CENTER_LEFT_M,
        }
    }

    /// Checked `--magnitudes`.
    pub(crate) fn magnitudes(&self) -> Result<Vec<f64>> {
        anyhow::ensure!(
            !self.magnitudes.is_empty()
                && self.magnitudes.iter().all(|m| m.is_finite() && *m > 0.0),
            "--magnitudes {:?}: need positive forces",
            self.magnitudes
        );
        Ok(self.magnitudes.clone())
    }
}

/// What `--controller` names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Choice {
    /// The analytical mixture.
    Moe,
    /// The oracle-force baseline.
    OracleForce,
    /// One trained expert.
    Expert(String),
    /// The zero HL action under an expert's settings.
    Backbone(String),
}

/// Parses `--controller`.
pub(crate) fn parse_choice(s: &str) -> Result<Choice> {
    match s {
        "moe" => return Ok(Choice::Moe),
        "oracle-force" => return Ok(Choice::OracleForce),
        _ => {}
    }
    let (kind, name) = s.split_once(':').with_context(|| {
        format!("--controller {s}: expected moe, oracle-force, expert:NAME or backbone:NAME")
    })?;
    ExpertSpec::named(name).map_err(|e| anyhow::anyhow!("--controller {s}: {e}"))?;
    match kind {
        "expert" => Ok(Choice::Expert(name.to_string())),
        "backbone" => Ok(Choice::Backbone(name.to_string())),
        other => anyhow::bail!("--controller {s}: unknown kind `{other}` (expert or backbone)"),
    }
}

/// The run folder of `--checkpoint` (a folder, or a file inside one).
fn run_dir(arg: Option<&Path>, name: &str) -> Result<PathBuf> {
    match arg {
        Some(p) if p.is_dir() => Ok(p.to_path_buf()),
        Some(p) => {
            anyhow::ensure!(p.exists(), "missing expert checkpoint {}", p.display());
            Ok(p.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
        None => {
            let file = committed_file(
                &format!("experiments/stage2/{name}/student.policy"),
                "--checkpoint",
            )
            .with_context(|| {
                format!(
                    "no committed expert {name} (train it with `ceer train stage2 --expert {name} \
                     --out experiments/stage2/{name}`)"
                )
            })?;
            Ok(file.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
    }
}

/// The folder of the mixture's experts: `--experts` or the committed `experiments/stage2`.
fn experts_root(arg: Option<&Path>) -> PathBuf {
    match arg {
        Some(p) => p.to_path_buf(),
        None => {
            let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/stage2");
            if built.exists() {
                built
            } else {
                PathBuf::from("experiments/stage2")
            }
        }
    }
}

/// The ten expert folders under `root`, or one error naming every missing file and the command
/// that trains it.
pub(crate) fn moe_expert_dirs(root: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut missing = Vec::new();
    let mut dirs = Vec::new();
    for name in MOE_EXPERT_NAMES {
        let dir = root.join(name);
        for f in EXPERT_FILES {
            let path = dir.join(f);
            if !path.exists() {
                missing.push(format!(
                    "  {} (train it with `ceer train stage2 --expert {name} --out {}`)",
                    path.display(),
                    dir.display()
                ));
            }
        }
        dirs.push((name.to_string(), dir));
    }
    anyhow::ensure!(
        missing.is_empty(),
        "--controller moe needs the ten EE experts ({}) under {}; missing expert checkpoint \
         files:\n{}",
        MOE_EXPERT_NAMES.join(", "),
        root.display(),
        missing.join("\n")
    );
    Ok(dirs)
}

/// A resolved controller: the hierarchy settings, the backbone and where its networks are.
pub(crate) struct Plan {
    /// What `--controller` named.
    pub choice: Choice,
    /// The hierarchy settings (noise-free observation).
    pub hier: HierConfig,
    /// The backbone.
    pub backbone: Backbone,
    /// Expert folders (one for `expert:`, ten for `moe`).
    pub dirs: Vec<(String, PathBuf)>,
}

/// Resolves `args.controller`: reads the experts' Stage-2 configs (all ten must share the
/// observation settings and the backbone) and loads the backbone.
pub(crate) fn plan(args: &ControllerArgs) -> Result<Plan> {
    let choice = parse_choice(&args.controller)?;
    let (hier, configured, dirs) = match &choice {
        Choice::Expert(name) => {
            let dir = run_dir(args.checkpoint.as_deref(), name)?;
            let cfg = expert_config(&dir)?;
            anyhow::ensure!(
                cfg.hier.expert == *name,
                "{} holds the expert {}, not {name}",
                dir.display(),
                cfg.hier.expert
            );
            (cfg.hier, cfg.backbone, vec![(name.clone(), dir)])
        }
        Choice::Moe => {
            let dirs = moe_expert_dirs(&experts_root(args.experts.as_deref()))?;
            let cfgs = dirs
                .iter()
                .map(|(_, d)| expert_config(d))
                .collect::<Result<Vec<_>>>()?;
            for ((name, dir), c) in dirs.iter().zip(&cfgs) {
                anyhow::ensure!(
                    c.hier.expert == *name,
                    "{} holds the expert {}, not {name}",
                    dir.display(),
                    c.hier.expert
                );
                anyhow::ensure!(
                    c.hier.obs == cfgs[0].hier.obs
                        && c.hier.privileged == cfgs[0].hier.privileged
                        && c.backbone == cfgs[0].backbone,
                    "the mixture's experts must share the HL observation settings, the \
                     privileged terms and the backbone: {} differs from {}",
                    dir.display(),
                    dirs[0].1.display()
                );
            }
            let first = cfgs[0].clone();
            (first.hier, first.backbone, dirs)
        }
        Choice::OracleForce | Choice::Backbone(_) => {
            let cfg: Stage2Config = load(None, &[])?;
            let expert = match &choice {
                Choice::Backbone(name) => name.clone(),
                _ => "iso600".into(),
            };
            let hier = HierConfig { expert, ..cfg.hier };
            (hier, cfg.backbone, Vec::new())
        }
    };
    let hier = HierConfig {
        obs: hier.obs.noise_free(),
        ..hier
    };
    let backbone = load_backbone(&backbone_path(args.backbone.as_deref(), &configured)?)?;
    Ok(Plan {
        choice,
        hier,
        backbone,
        dirs,
    })
}

fn expert_config(dir: &Path) -> Result<Stage2Config> {
    load(Some(&dir.join("config.toml")), &[])
        .with_context(|| format!("the Stage-2 config of {}", dir.display()))
}

impl Plan {
    /// The backbone's training env with its student history: the base of every eval env.
    pub(crate) fn train_env(&self) -> EnvConfig {
        let mut train = self.backbone.cfg.env.clone();
        train.obs.history = self.backbone.cfg.student_history;
        train
    }

    /// The hierarchy over `env` (a protocol's `G1Env` settings, before [`hier_env_config`]).
    pub(crate) fn build_env(&self, env: &EnvConfig) -> Result<HierEnv> {
        let env_cfg = hier_env_config(env, &self.hier);
        build_hier_from(
            &self.backbone,
            &self.hier,
            env_cfg,
            self.backbone.cfg.backend,
        )
    }

    /// The controller for `env`.
    pub(crate) fn controller(&self, env: &HierEnv) -> Result<Box<dyn HlController>> {
        let n = env.num_envs();
        let critic = env.obs_dim() + env.privileged_dim() + FORCE_OBS_DIM;
        Ok(match &self.choice {
            Choice::Moe => {
                let experts = self
                    .dirs
                    .iter()
                    .map(|(name, dir)| {
                        let mut expert = load_deployed(dir, env.obs_dim(), critic)
                            .with_context(|| format!("loading the expert {}", dir.display()))?;
                        let net: Box<dyn ExpertNet> = Box::new(move |obs: &[f32]| {
                            expert
                                .act(obs)
                                .map(|(a, est)| (a, Some(est)))
                                .map_err(|e| e.to_string())
                        });
                        Ok((name.clone(), net))
                    })
                    .collect::<Result<Vec<_>>>()?;
                Box::new(MoeController::new(experts, HlObsLayout::of(env), n)?)
            }
            Choice::OracleForce => Box::new(OracleForce::new(n)),
            Choice::Expert(name) => {
                let (_, dir) = &self.dirs[0];
                Box::new(ExpertController::new(
                    format!("expert:{name} ({})", dir.display()),
                    load_deployed(dir, env.obs_dim(), critic)?,
                ))
            }
            Choice::Backbone(_) => Box::new(ZeroHl),
        })
    }
}
