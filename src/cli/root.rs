//! `ceer eval root`: the paper's root-compliance evaluation (Table V; spec §4.3) of a root mode,
//! run through the same [`ceer_env::hier::HierEnv`] as training
//! ([`ceer_env::root_eval::run_root_protocol`]): 112 standing cases (7 bodies × ±x/±y world × 4
//! magnitudes) and the walking cases beside them.
//!
//! `--mode ll-only` is the backbone alone (zero residual); `--mode resist|b60|b200[-yaw]` loads a
//! trained root policy (`--checkpoint`, default the committed `experiments/root/<mode>/`).
//!
//! Writes under `--out`: `root.json` (summary, walking summary, per-case results),
//! `summary.json` (the two summaries), `cases.csv`, `root_velocity.png` (applied force against
//! the root velocity change along it, with the lines F/B). `--json` prints the summary on stdout
//! (stable fields: `mode`, `cases`, `root_drift_m`, `velocity_error_mps`, `apparent_b_median`,
//! `falls`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::hier::{HierConfig, hier_env_config};
use ceer_env::root_eval::{
    RootCaseResult, RootEvalMode, RootProtocol, RootReport, ZeroRootHl, root_env_config,
    run_root_protocol,
};
use ceer_learn::device::init_threads;
use ceer_plot::{LineChart, Series};
use clap::Args;

use super::config::{committed_file, load};
use ceer_stages::controller::{ExpertController, load_deployed};
use ceer_stages::stage2::{Stage2Config, backbone_path, build_hier_from, load_backbone};

/// Arguments of `ceer eval root`.
#[derive(Args, Debug)]
pub struct RootArgs {
    /// `ll-only` (the backbone alone) or a root policy: resist, b60, b200, resist-yaw, b60-yaw,
    /// b200-yaw.
    #[arg(long)]
    mode: String,
    /// Force magnitudes (N), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "5,10,20,30")]
    magnitudes: Vec<f64>,
    /// A `ceer train stage2 --expert MODE` output folder (default: the committed
    /// `experiments/root/MODE/`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Override the backbone.
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// Leave out the walking cases.
    #[arg(long)]
    no_walking: bool,
    /// Output folder (default `runs/eval-root-MODE`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// The trained policy's folder: `--checkpoint` (a folder or a file in one) or the committed one.
fn policy_dir(arg: Option<&Path>, mode: &str) -> Result<PathBuf> {
    match arg {
        Some(p) if p.is_dir() => Ok(p.to_path_buf()),
        Some(p) => {
            anyhow::ensure!(p.exists(), "missing root policy checkpoint {}", p.display());
            Ok(p.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
        None => {
            let file = committed_file(
                &format!("experiments/root/{mode}/student.policy"),
                "--checkpoint",
            )
            .with_context(|| {
                format!(
                    "no committed root policy {mode} (train one with `ceer train stage2 --expert \
                     {mode}` and pass --checkpoint)"
                )
            })?;
            Ok(file.parent().unwrap_or(Path::new(".")).to_path_buf())
        }
    }
}

/// Runs `ceer eval root`.
pub fn run(args: RootArgs) -> Result<()> {
    init_threads(args.threads);
    let mode = RootEvalMode::named(&args.mode)
        .map_err(|e| anyhow::anyhow!("--mode {}: {e} (or ll-only)", args.mode))?;
    anyhow::ensure!(
        !args.magnitudes.is_empty() && args.magnitudes.iter().all(|m| m.is_finite() && *m > 0.0),
        "--magnitudes {:?}: need positive forces",
        args.magnitudes
    );
    let name = mode.name();
    let (hier, configured_backbone, dir) = match &mode {
        RootEvalMode::LlOnly => {
            let cfg: Stage2Config = load(None, &[])?;
            // Any root policy's hierarchy: with a zero action the residual is zero.
            let hier = HierConfig {
                expert: "resist".into(),
                ..cfg.hier
            };
            (hier, cfg.backbone, None)
        }
        RootEvalMode::Policy(_) => {
            let dir = policy_dir(args.checkpoint.as_deref(), &name)?;
            let cfg: Stage2Config = load(Some(&dir.join("config.toml")), &[])
                .with_context(|| format!("the Stage-2 config of {}", dir.display()))?;
            anyhow::ensure!(
                cfg.hier.expert == name,
                "{} holds the policy {}, not {name}",
                dir.display(),
                cfg.hier.expert
            );
            (cfg.hier.clone(), cfg.backbone.clone(), Some(dir))
        }
    };
    let hier = HierConfig {
        obs: hier.obs.noise_free(),
        ..hier
    };
    let proto = RootProtocol {
        magnitudes_n: args.magnitudes.clone(),
        walking: !args.no_walking,
        ..RootProtocol::default()
    };
    let backbone = load_backbone(&backbone_path(
        args.backbone.as_deref(),
        &configured_backbone,
    )?)?;
    let mut train = backbone.cfg.env.clone();
    train.obs.history = backbone.cfg.student_history;
    let env_cfg = hier_env_config(&root_env_config(&train, &proto), &hier);
    let mut env = build_hier_from(&backbone, &hier, env_cfg, backbone.cfg.backend)?;
    eprintln!(
        "eval root: mode {name}, {} cases ({} walking), {:.1} s each",
        env.num_envs(),
        if proto.walking {
            2 * proto.magnitudes_n.len()
        } else {
            0
        },
        proto.warmup_s + proto.baseline_s + proto.recovery_s + proto.ramp_s + proto.hold_s
    );
    let report = match &dir {
        Some(dir) => {
            let critic = env.obs_dim() + env.privileged_dim() + env.force_dim();
            let policy = load_deployed(dir, env.obs_dim(), critic)?;
            let mut ctrl =
                ExpertController::new(format!("root:{name} ({})", dir.display()), policy);
            run_root_protocol(&mut env, &mut ctrl, &proto, &mode)?
        }
        None => {
            let mut ctrl = ZeroRootHl {
                action_dim: env.action_dim(),
            };
            run_root_protocol(&mut env, &mut ctrl, &proto, &mode)?
        }
    };
    log(&report);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/eval-root-{name}")));
    write_outputs(&out, &report)?;
    if args.json {
        println!("{}", serde_json::to_string(&report.summary)?);
    }
    Ok(())
}

fn log(r: &RootReport) {
    for s in std::iter::once(&r.summary).chain(&r.walking) {
        eprintln!(
            "{}: {} cases, {} falls; drift {:.4} m, velocity error {:.4} m/s, apparent B median {}",
            s.mode,
            s.cases,
            s.falls,
            s.root_drift_m,
            s.velocity_error_mps,
            s.apparent_b_median
                .map_or("-".into(), |b| format!("{b:.1} N·s/m"))
        );
    }
}

/// `root.json`, `summary.json`, `cases.csv` and `root_velocity.png` under `out`.
fn write_outputs(out: &Path, report: &RootReport) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let write = |file: &str, text: String| {
        let path = out.join(file);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write("root.json", serde_json::to_string_pretty(report)?)?;
    let summary = serde_json::json!({ "summary": report.summary, "walking": report.walking });
    write("summary.json", serde_json::to_string_pretty(&summary)?)?;
    write(
        "cases.csv",
        cases_csv(&report.case_results, &report.walking_results),
    )?;
    let path = out.join("root_velocity.png");
    velocity_chart(report)
        .save_png(&path)
        .with_context(|| format!("drawing {}", path.display()))?;
    Ok(())
}

fn cases_csv(stand: &[RootCaseResult], walk: &[RootCaseResult]) -> String {
    let mut csv = String::from(
        "env,body,axis,sign,magnitude_n,walking,root_drift_m,delta_v_x_mps,delta_v_y_mps,\
         velocity_error_mps,velocity_along_force_mps,apparent_b_ns_per_m,fell\n",
    );
    for r in stand.iter().chain(walk) {
        let m = &r.metrics;
        csv.push_str(&format!(
            "{},{},{:?},{},{},{},{},{},{},{},{},{},{}\n",
            r.env,
            r.case.body_name,
            r.case.axis,
            r.case.sign,
            r.case.magnitude_n,
            r.case.walking,
            m.root_drift_m,
            m.delta_v_mps[0],
            m.delta_v_mps[1],
            m.velocity_error_mps,
            m.velocity_along_force_mps,
            m.apparent_b_ns_per_m
                .map_or(String::new(), |b| b.to_string()),
            r.fell
        ));
    }
    csv
}

/// Mean `Δv·d̂` per magnitude of `results`, in increasing magnitude.
fn mean_along_per_magnitude(results: &[RootCaseResult]) -> Vec<(f64, f64)> {
    let mut mags: Vec<f64> = results.iter().map(|r| r.case.magnitude_n).collect();
    mags.sort_by(f64::total_cmp);
    mags.dedup();
    mags.iter()
        .map(|&m| {
            let v: Vec<f64> = results
                .iter()
                .filter(|r| r.case.magnitude_n == m)
                .map(|r| r.metrics.velocity_along_force_mps)
                .collect();
            (m, v.iter().sum::<f64>() / v.len().max(1) as f64)
        })
        .collect()
}

/// Applied force against the root velocity change along it, with the lines F/60 and F/200.
fn velocity_chart(report: &RootReport) -> LineChart {
    let mode = &report.summary.mode;
    let mut chart = LineChart::new(
        &format!("Root response, mode {mode}: velocity change along the applied force"),
        "applied force ‖F‖ (N)",
        "root velocity change along the force, Δv·d (m/s)",
    );
    chart.series.push(Series {
        label: format!("{mode}: mean over the standing cases"),
        points: mean_along_per_magnitude(&report.case_results),
    });
    if !report.walking_results.is_empty() {
        chart.series.push(Series {
            label: format!("{mode}: walking 0.3 m/s, lateral torso push"),
            points: mean_along_per_magnitude(&report.walking_results),
        });
    }
    let f_max = report
        .case_results
        .iter()
        .map(|r| r.case.magnitude_n)
        .fold(0.0, f64::max);
    for b in [60.0, 200.0] {
        chart.series.push(Series {
            label: format!("F/B, B = {b:.0} N·s/m"),
            points: vec![(0.0, 0.0), (f_max, f_max / b)],
        });
    }
    chart
}
