//! `ceer eval compliance`: the paper's 60-trial EE compliance protocol for a Stage-2 controller,
//! run through the same [`HierEnv`] as training ([`run_compliance_protocol`]). Writes
//! `compliance.json` (summary and per-trial results) under `--out`; `--json` prints the same
//! object on stdout (stable paths: `falls`, `reversed_trials`, `n_trials`, `ee_comp_err_m.mean`,
//! `ee_comp_err_m.std`, `nominal_ee_err_m.mean`, `stiffness_mape`, `force_head_rmse_n`,
//! `apparent_stiffness_n_per_m.{mean,std}`,
//! `apparent_stiffness_n_per_m.per_axis.{x,y,z}.{median,p25,p75,p95}`, `stiffness_cmd_n_per_m`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::compliance::ExpertSpec;
use ceer_env::hier::{HierConfig, HierStep, hier_env_config};
use ceer_env::hier_eval::{
    ComplianceProtocol, ComplianceReport, HandOrientation, HlAction, HlController, ZeroHl,
    compliance_env_config, run_compliance_protocol,
};
use ceer_env::policy::PolicyError;
use ceer_learn::device::init_threads;
use clap::Args;

use super::config::{committed_file, load};
use super::stage2::{
    DeployedExpert, Stage2Config, backbone_path, build_hier_from, load_backbone, load_deployed,
};

/// Arguments of `ceer eval compliance`.
#[derive(Args, Debug)]
pub struct ComplianceArgs {
    /// `expert:NAME` (a trained expert: force head + student) or `backbone:NAME` (the zero HL
    /// action under NAME's settings: the backbone alone).
    #[arg(long)]
    controller: String,
    /// The stiffness the metrics compare against (N/m, x y z); default: the expert's.
    #[arg(long, num_args = 3, value_names = ["KX", "KY", "KZ"])]
    stiffness: Option<Vec<f64>>,
    /// Force magnitudes (N), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,30")]
    magnitudes: Vec<f64>,
    /// A `ceer train stage2` output folder or its `student.policy` (default: the committed
    /// `experiments/stage2/NAME/`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Override the backbone the expert was trained on.
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "runs/eval-compliance")]
    out: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Left-hand EE centre (m, heading frame; the right hand mirrors it in y).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    ee_center: Option<Vec<f64>>,
    /// Commanded hand orientation at the EE centre: `identity` ([C]) or `nominal` (the default
    /// pose's, as the backbone was trained around).
    #[arg(long, value_enum, default_value_t = OrientationArg::Identity)]
    hand_orientation: OrientationArg,
    /// CPU threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// `--hand-orientation`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum OrientationArg {
    /// Identity in the heading frame.
    Identity,
    /// The default pose's hand orientation.
    Nominal,
}

/// The deployed expert as a protocol controller.
struct ExpertController {
    name: String,
    expert: DeployedExpert,
}

impl HlController for ExpertController {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        let (actions, est) = self.expert.act(&step.obs).map_err(|e| PolicyError {
            policy: self.name.clone(),
            message: e.to_string(),
        })?;
        Ok(HlAction {
            actions,
            force_estimate: Some(est),
        })
    }
}

/// `expert:NAME` / `backbone:NAME` → (is an expert, NAME).
fn parse_controller(s: &str) -> Result<(bool, String)> {
    let (kind, name) = s
        .split_once(':')
        .with_context(|| format!("--controller {s}: expected expert:NAME or backbone:NAME"))?;
    ExpertSpec::named(name).map_err(|e| anyhow::anyhow!("--controller {s}: {e}"))?;
    match kind {
        "expert" => Ok((true, name.to_string())),
        "backbone" => Ok((false, name.to_string())),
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
            .with_context(|| format!("no committed expert {name}"))?;
            Ok(file.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
    }
}

/// Runs `ceer eval compliance`.
pub fn run(args: ComplianceArgs) -> Result<()> {
    init_threads(args.threads);
    let (is_expert, name) = parse_controller(&args.controller)?;
    let spec = ExpertSpec::named(&name)?;
    let (hier, configured_backbone, dir) = if is_expert {
        let dir = run_dir(args.checkpoint.as_deref(), &name)?;
        let cfg: Stage2Config = load(Some(&dir.join("config.toml")), &[])
            .with_context(|| format!("the Stage-2 config of {}", dir.display()))?;
        anyhow::ensure!(
            cfg.hier.expert == name,
            "{} holds the expert {}, not {name}",
            dir.display(),
            cfg.hier.expert
        );
        (cfg.hier.clone(), cfg.backbone.clone(), Some(dir))
    } else {
        let cfg: Stage2Config = load(None, &[])?;
        let hier = HierConfig {
            expert: name.clone(),
            ..cfg.hier
        };
        (hier, cfg.backbone, None)
    };
    let hier = HierConfig {
        obs: hier.obs.noise_free(),
        ..hier
    };
    let stiffness = match &args.stiffness {
        Some(k) => [k[0], k[1], k[2]],
        None => spec.stiffness_n_per_m,
    };
    anyhow::ensure!(
        stiffness.iter().all(|k| k.is_finite() && *k > 0.0),
        "--stiffness {stiffness:?}: every value must be > 0 N/m"
    );
    anyhow::ensure!(
        !args.magnitudes.is_empty() && args.magnitudes.iter().all(|m| m.is_finite() && *m > 0.0),
        "--magnitudes {:?}: need positive forces",
        args.magnitudes
    );
    let proto = ComplianceProtocol {
        perturbation: ceer_env::perturbation::EvalPerturbationConfig {
            magnitudes_n: args.magnitudes.clone(),
            ..Default::default()
        },
        stiffness_cmd_n_per_m: stiffness,
        ee_center_m: match &args.ee_center {
            Some(c) => [c[0], c[1], c[2]],
            None => ceer_env::hier_eval::EE_CENTER_LEFT_M,
        },
        hand_orientation: match args.hand_orientation {
            OrientationArg::Identity => HandOrientation::Identity,
            OrientationArg::Nominal => HandOrientation::Nominal,
        },
    };
    let backbone = load_backbone(&backbone_path(
        args.backbone.as_deref(),
        &configured_backbone,
    )?)?;
    let mut train = backbone.cfg.env.clone();
    train.obs.history = backbone.cfg.student_history;
    let env_cfg = hier_env_config(&compliance_env_config(&train, &proto), &hier);
    let mut env = build_hier_from(&backbone, &hier, env_cfg, backbone.cfg.backend)?;
    let report = match &dir {
        Some(dir) => {
            let critic = env.obs_dim() + env.privileged_dim() + ceer_env::hier::FORCE_OBS_DIM;
            let expert = load_deployed(dir, env.obs_dim(), critic)?;
            let mut ctrl = ExpertController {
                name: format!("expert:{name} ({})", dir.display()),
                expert,
            };
            run_compliance_protocol(&mut env, &mut ctrl, &proto)?
        }
        None => run_compliance_protocol(&mut env, &mut ZeroHl, &proto)?,
    };
    log(&report);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let path = args.out.join("compliance.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("writing {}", path.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

fn log(r: &ComplianceReport) {
    let a = &r.apparent_stiffness_n_per_m;
    eprintln!(
        "{}: {} trials, {} falls, {} reversed; EE compliance error {:.4} ± {:.4} m (pushed {:.4}), \
         nominal {:.4} m; apparent stiffness {:.0} ± {:.0} N/m (median x {:.0}, y {:.0}, z {:.0}; \
         commanded {:?}), MAPE {:.2}, force head RMSE {}",
        r.controller,
        r.n_trials,
        r.falls,
        r.reversed_trials,
        r.ee_comp_err_m.mean,
        r.ee_comp_err_m.std,
        r.ee_comp_err_m.pushed.mean,
        r.nominal_ee_err_m.mean,
        a.mean,
        a.std,
        a.per_axis.x.median,
        a.per_axis.y.median,
        a.per_axis.z.median,
        r.stiffness_cmd_n_per_m,
        r.stiffness_mape,
        r.force_head_rmse_n
            .map_or("-".into(), |v| format!("{v:.2} N"))
    );
}
