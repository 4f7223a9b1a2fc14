//! `ceer eval compliance`: the paper's 60-trial EE compliance protocol for a Stage-2 controller
//! (`moe`, `oracle-force`, `expert:NAME`, `backbone:NAME`; see [`super::hl_controllers`]), run
//! through the same `HierEnv` as training ([`run_compliance_protocol`]). Writes
//! `compliance.json` (summary and per-trial results) under `--out`; `--json` prints the same
//! object on stdout (stable paths: `falls`, `reversed_trials`, `n_trials`, `ee_comp_err_m.mean`,
//! `ee_comp_err_m.std`, `nominal_ee_err_m.mean`, `stiffness_mape`, `force_head_rmse_n`,
//! `apparent_stiffness_n_per_m.{mean,std}`,
//! `apparent_stiffness_n_per_m.per_axis.{x,y,z}.{median,p25,p75,p95}`, `stiffness_cmd_n_per_m`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ceer_env::compliance::ExpertSpec;
use ceer_env::hier_eval::{
    ComplianceProtocol, ComplianceReport, compliance_env_config, run_compliance_protocol,
};
use ceer_learn::device::init_threads;
use clap::Args;

use super::hl_controllers::{Choice, ControllerArgs, plan};

/// Arguments of `ceer eval compliance`.
#[derive(Args, Debug)]
pub struct ComplianceArgs {
    #[command(flatten)]
    controller: ControllerArgs,
    /// The stiffness commanded to `moe` / `oracle-force` and the one the metrics compare against
    /// (N/m, x y z); default: the expert's (600³ for `moe` and `oracle-force`).
    #[arg(long, num_args = 3, value_names = ["KX", "KY", "KZ"])]
    stiffness: Option<Vec<f64>>,
    /// Output folder.
    #[arg(long, default_value = "runs/eval-compliance")]
    out: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The base protocol of the EE commands: magnitudes, EE centre and orientation from the flags.
pub(crate) fn base_protocol(args: &ControllerArgs) -> Result<ComplianceProtocol> {
    Ok(ComplianceProtocol {
        perturbation: ceer_env::protocol::EvalPerturbationConfig {
            magnitudes_n: args.magnitudes()?,
            ..Default::default()
        },
        ee_center_m: args.centre(),
        hand_orientation: args.orientation(),
        ..ComplianceProtocol::default()
    })
}

/// Runs `ceer eval compliance`.
pub fn run(args: ComplianceArgs) -> Result<()> {
    init_threads(args.controller.threads);
    let plan = plan(&args.controller)?;
    let stiffness = match (&args.stiffness, &plan.choice) {
        (Some(k), _) => [k[0], k[1], k[2]],
        (None, Choice::Expert(n) | Choice::Backbone(n)) => ExpertSpec::named(n)?.stiffness_n_per_m,
        (None, Choice::Moe | Choice::OracleForce) => [600.0; 3],
    };
    anyhow::ensure!(
        stiffness.iter().all(|k| k.is_finite() && *k > 0.0),
        "--stiffness {stiffness:?}: every value must be > 0 N/m"
    );
    let proto = ComplianceProtocol {
        stiffness_cmd_n_per_m: stiffness,
        ..base_protocol(&args.controller)?
    };
    let mut env = plan.build_env(&compliance_env_config(&plan.train_env(), &proto))?;
    let mut ctrl = plan.controller(&env)?;
    let report = run_compliance_protocol(&mut env, ctrl.as_mut(), &proto)?;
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
