//! `ceer eval backbone`: the paper's low-level backbone characterisation of a trained Stage-1
//! student (floating base), every figure measured through `G1Env` itself (the training
//! observation and action pipelines and physics backend):
//! - the 60 + 1-trial stiffness protocol ([`run_env_stiffness_protocol`]), and the same env with
//!   the zero action as the PD-only baseline;
//! - command tracking over 100 random-command episodes with the training pushes and
//!   randomisation ([`run_tracking`]), the survival fraction without them, and four fixed
//!   velocity commands ([`run_fixed_cases`]).
//!
//! The student is one [`DeterministicPolicy`] (mean action behind its normaliser).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::env::{EnvConfig, G1Env};
use ceer_env::policy::{EnvPolicy, FnPolicy, PolicyInput, ZeroAction};
use ceer_env::protocol::{
    ProtocolConfig, StiffnessReport, protocol_env_config, run_env_stiffness_protocol,
};
use ceer_env::tracking::{
    FixedCaseResult, FixedCaseTrace, TrackingConfig, TrackingReport, fixed_cases,
    run_fixed_cases_traced, run_tracking, tracking_env_config,
};
use ceer_learn::{DeterministicPolicy, Runner};
use clap::Args;

use ceer_stages::backend::install;
use ceer_stages::stage1::{
    Stage1Config, load_stage1_config, load_student, policy_env_config, teacher_env,
};

/// Arguments of `ceer eval backbone`.
#[derive(Args, Debug)]
pub struct BackboneArgs {
    /// Student: a fine-tuning checkpoint (`*.ckpt`) or distilled parameters (`*.policy`);
    /// default: the committed 3-kp student `experiments/stage1/run/student.policy` (found in the
    /// repository `ceer` was built from, from any working directory).
    #[arg(long, conflicts_with = "bundle")]
    checkpoint: Option<PathBuf>,
    /// Evaluate the backbone of a deployable bundle (`ceer export bundle --out DIR`): its
    /// network from the bundle's safetensors file, its environment from the Stage-1 config the
    /// bundle carries (`stage1_config.toml`, unless `--config`). Gives the figures of the
    /// checkpoint it was exported from.
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// The Stage-1 config the checkpoint was trained with (default: `config.toml` beside it),
    /// merged over the built-in default.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overrides of that Stage-1 config (e.g. `--set env.action_scale=0.2`).
    #[command(flatten)]
    overrides: super::config::Overrides,
    /// Output folder for the reports.
    #[arg(long, default_value = "runs/eval-backbone")]
    out: PathBuf,
    /// Episodes of the tracking and survival runs (one environment each).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the tracking and survival runs (commands, pushes, randomisation).
    #[arg(long, default_value_t = 12_345)]
    seed: u64,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Which policy the checkpoint holds: the proprioceptive `student` (deployable) or the
    /// privileged `teacher` (`teacher.ckpt`, actor on the critic observation; a diagnostic).
    #[arg(long, value_enum, default_value_t = PolicyKind::Student)]
    policy: PolicyKind,
    /// Command interface of the checkpoint (shorthand for `--set env.commands.interface=…`).
    #[arg(long, value_parser = ["3kp", "5kp"])]
    interface: Option<String>,
    /// Diagnostic, teachers only: sample each action from the policy's Gaussian (its learned
    /// std, as in training rollouts) instead of taking the mean, to measure how much a policy
    /// relies on its exploration noise. Reports say `"actions": "sampled"`.
    #[arg(long)]
    sample_actions: bool,
}

/// The two kinds of Stage-1 policy a checkpoint can hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyKind {
    /// Proprioceptive history, deployable.
    Student,
    /// Privileged observation (true forces, base velocity, contacts): a training-time teacher.
    Teacher,
}

/// A loaded policy and the observation it reads.
struct LoadedPolicy {
    policy: DeterministicPolicy,
    input: PolicyInput,
    /// Proprioceptive history length of the environment it was trained in.
    history: usize,
    /// With `--sample-actions`: the per-action std and the sampling stream.
    sampling: Option<(Vec<f32>, ceer_learn::random::ChaCha8Rng)>,
}

/// Loads the checkpoint's policy as a deterministic policy (see [`load_student`]); a teacher is
/// a `teacher.ckpt` with its normaliser.
fn load_policy(
    checkpoint: &Path,
    cfg: &Stage1Config,
    kind: PolicyKind,
    sample_seed: Option<u64>,
) -> Result<LoadedPolicy> {
    match kind {
        PolicyKind::Student => {
            anyhow::ensure!(
                sample_seed.is_none(),
                "--sample-actions needs --policy teacher (a student file holds no action std)"
            );
            Ok(LoadedPolicy {
                policy: load_student(checkpoint, cfg)?,
                input: PolicyInput::Actor,
                history: cfg.student_history,
                sampling: None,
            })
        }
        PolicyKind::Teacher => {
            let runner = Runner::resume_with_config(
                teacher_env(cfg)?,
                Some(cfg.teacher.clone()),
                checkpoint,
            )
            .with_context(|| format!("loading the teacher {}", checkpoint.display()))?;
            let policy = DeterministicPolicy::new(&runner.ppo.model, runner.obs_norm.clone())
                .with_context(|| format!("the teacher in {}", checkpoint.display()))?;
            let std: Vec<f32> = runner
                .ppo
                .model
                .actor
                .log_std_vec()
                .iter()
                .map(|l| l.exp())
                .collect();
            Ok(LoadedPolicy {
                policy,
                input: PolicyInput::Privileged,
                history: cfg.env.obs.history,
                sampling: sample_seed.map(|s| (std, ceer_learn::random::rng_from_seed(s, 7))),
            })
        }
    }
}

/// A `G1Env` of `env_cfg` on the config's physics backend.
fn build_env(env_cfg: EnvConfig, cfg: &Stage1Config) -> Result<G1Env> {
    let mut env = G1Env::new(env_cfg).context("building the evaluation environments")?;
    install(&mut env, cfg.backend).context("choosing the physics backend")?;
    Ok(env)
}

/// The policy behind the environment's policy interface.
fn as_env_policy<'a>(name: &'a str, loaded: &'a mut LoadedPolicy) -> impl EnvPolicy + 'a {
    let policy = &mut loaded.policy;
    let sampling = &mut loaded.sampling;
    FnPolicy {
        name: name.to_string(),
        input: loaded.input,
        f: move |obs: &[f32]| {
            let mut actions = policy.act(obs).map_err(|e| e.to_string())?;
            if let Some((std, rng)) = sampling.as_mut() {
                for row in actions.chunks_mut(std.len()) {
                    for (a, s) in row.iter_mut().zip(std.iter()) {
                        *a += s * ceer_learn::random::standard_normal(rng) as f32;
                    }
                }
            }
            Ok(actions)
        },
    }
}

/// Every figure of one evaluation.
struct Figures {
    student: StiffnessReport,
    pd_only: StiffnessReport,
    tracking: TrackingReport,
    survival: TrackingReport,
    fixed: Vec<FixedCaseResult>,
    /// Every upright step of the fixed cases (`fixed_cases_trace.csv`).
    fixed_trace: FixedCaseTrace,
    /// Whether the tracking episodes had the training pushes: they take the training config's
    /// disturbances, so a config trained without pushes (`env.perturb = false`) is tracked
    /// without them.
    tracking_pushes: bool,
}

fn measure(
    cfg: &Stage1Config,
    name: &str,
    student: &mut LoadedPolicy,
    args: &BackboneArgs,
) -> Result<Figures> {
    let train = policy_env_config(cfg, student.history);
    let protocol = ProtocolConfig::default();
    let mut env = build_env(protocol_env_config(&train, &protocol), cfg)?;
    let student_report =
        run_env_stiffness_protocol(&mut env, &mut as_env_policy(name, student), &protocol)?;
    let mut env = build_env(protocol_env_config(&train, &protocol), cfg)?;
    let mut zero = ZeroAction {
        action_dim: env.action_dim(),
    };
    let pd_only = run_env_stiffness_protocol(&mut env, &mut zero, &protocol)?;
    let tracking_cfg = TrackingConfig {
        episodes: args.episodes,
        seed: args.seed,
        ..TrackingConfig::default()
    };
    let mut env = build_env(tracking_env_config(&train, &tracking_cfg), cfg)?;
    let tracking = run_tracking(&mut env, &mut as_env_policy(name, student), &tracking_cfg)?;
    // Survival: the same episodes without pushes or randomisation, half of the commands walking.
    let survival_cfg = TrackingConfig {
        training_disturbances: false,
        walk_probability: Some(0.5),
        ..tracking_cfg
    };
    let mut env = build_env(tracking_env_config(&train, &survival_cfg), cfg)?;
    let survival = run_tracking(&mut env, &mut as_env_policy(name, student), &survival_cfg)?;
    let cases = fixed_cases();
    let mut fixed_cfg = protocol_env_config(&train, &protocol);
    fixed_cfg.num_envs = cases.len();
    let mut env = build_env(fixed_cfg, cfg)?;
    let (fixed, fixed_trace) = run_fixed_cases_traced(
        &mut env,
        &mut as_env_policy(name, student),
        &cases,
        10.0,
        5.0,
    )?;
    Ok(Figures {
        student: student_report,
        pd_only,
        tracking,
        survival,
        fixed,
        fixed_trace,
        tracking_pushes: train.perturb,
    })
}

/// The stiffness figures of one report (the paper's `|dᵀΔp|` headline and the right-signed view).
fn stiffness_summary(r: &StiffnessReport) -> serde_json::Value {
    serde_json::json!({
        "controller": r.controller,
        "nominal_ee_err_mean_m": r.nominal_error.perturbed.mean,
        "nominal_ee_err_std_m": r.nominal_error.perturbed.std,
        "apparent_stiffness_median_n_per_m": r.overall.apparent_median,
        "apparent_stiffness_p95_n_per_m": r.overall.apparent_p95,
        "apparent_stiffness_median_right_signed_n_per_m": r.overall_right_signed.apparent_median,
        "apparent_stiffness_p95_right_signed_n_per_m": r.overall_right_signed.apparent_p95,
        "right_signed_trials": r.overall_right_signed.n_trials,
        "reversed_trials": r.reversed_trials,
        "trials_below_5mm": r.trials_below_5mm,
        "falls": r.falls,
        "per_axis": r.per_axis,
    })
}

/// The `--json` object: stable top-level names, the PD-only baseline and the details beside them.
fn summary(f: &Figures, cfg: &Stage1Config, seed: u64) -> Result<serde_json::Value> {
    let mut s = stiffness_summary(&f.student);
    s["survival_upright_fraction"] = f.survival.upright_fraction.into();
    s["survival_falls"] = f.survival.falls.into();
    s["survival_episodes"] = f.survival.config.episodes.into();
    s["tracking_upright_fraction"] = f.tracking.upright_fraction.into();
    s["tracking_pushes"] = f.tracking_pushes.into();
    s["tracking_falls"] = f.tracking.falls.into();
    s["tracking_episodes"] = f.tracking.config.episodes.into();
    s["tracking_hand_err_m"] = f.tracking.hand_pos_err_m.into();
    s["tracking_velocity_err_mps"] = f.tracking.base_vel_err_heading_mps.into();
    s["tracking_yaw_rate_err_radps"] = f.tracking.yaw_rate_err_radps.into();
    s["tracking_height_err_m"] = f.tracking.height_err_m.into();
    // Diagnostics of the hand error (the tracking report's docs).
    s["tracking_hand_err_pelvis_m"] = f.tracking.hand_pos_err_pelvis_m.into();
    s["tracking_arm_ik_err_m"] = f.tracking.arm_ik_err_m.into();
    s["tracking_arm_joint_err_rad"] = f.tracking.arm_joint_err_rad.into();
    s["tracking_waist_joint_err_rad"] = f.tracking.waist_joint_err_rad.into();
    s["tracking_falls_by_pushed_link"] = falls_by_pushed_link(&f.tracking.fall_events);
    s["fixed_cases"] = serde_json::to_value(&f.fixed)?;
    s["seed"] = seed.into();
    s["training_seed"] = cfg.env.seed.into();
    s["actuation"] = serde_json::to_value(cfg.env.actuation)?;
    s["interface"] = serde_json::to_value(cfg.env.commands.interface)?;
    s["kp"] = serde_json::to_value(&f.student.kp)?;
    s["kd"] = serde_json::to_value(&f.student.kd)?;
    s["pd_only"] = stiffness_summary(&f.pd_only);
    Ok(s)
}

/// Tracking falls counted by the link pushed hardest in the second before each (`none`: no
/// push), with how many of them fell while walking (the details are in `tracking.json`).
fn falls_by_pushed_link(events: &[ceer_env::tracking::FallEvent]) -> serde_json::Value {
    let mut by_link = serde_json::Map::new();
    for e in events {
        let name = e.link.clone().unwrap_or_else(|| "none".into());
        let entry = by_link
            .entry(name)
            .or_insert_with(|| serde_json::json!({"falls": 0, "walking": 0}));
        entry["falls"] = (entry["falls"].as_u64().unwrap_or(0) + 1).into();
        entry["walking"] = (entry["walking"].as_u64().unwrap_or(0) + u64::from(e.walking)).into();
    }
    serde_json::Value::Object(by_link)
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

fn log(f: &Figures) {
    for (name, r) in [("student", &f.student), ("pd-only", &f.pd_only)] {
        eprintln!(
            "{name}: nominal EE error {:.4} ± {:.4} m, apparent stiffness median {:.0} N/m \
             (right-signed {:.0} N/m over {} trials), P95 {:.0} N/m, {} reversed, {} below 5 mm, \
             falls {}",
            r.nominal_error.perturbed.mean,
            r.nominal_error.perturbed.std,
            r.overall.apparent_median,
            r.overall_right_signed.apparent_median,
            r.overall_right_signed.n_trials,
            r.overall.apparent_p95,
            r.reversed_trials,
            r.trials_below_5mm,
            r.falls
        );
    }
    let t = &f.tracking;
    eprintln!(
        "tracking ({} episodes, randomisation on, training pushes {}): {:.1} % upright, hand \
         {:.3} m, velocity {:.3} m/s, yaw rate {:.3} rad/s, height {:.3} m",
        t.config.episodes,
        if f.tracking_pushes {
            "on"
        } else {
            "off (the config trains without them)"
        },
        100.0 * t.upright_fraction,
        t.hand_pos_err_m,
        t.base_vel_err_heading_mps,
        t.yaw_rate_err_radps,
        t.height_err_m
    );
    eprintln!(
        "survival ({} episodes, no pushes): {:.1} % upright ({} falls)",
        f.survival.config.episodes,
        100.0 * f.survival.upright_fraction,
        f.survival.falls
    );
    for c in &f.fixed {
        eprintln!(
            "fixed {}: commanded ({:.2}, {:.2}) m/s, {:.2} rad/s; achieved ({:.3}, {:.3}) m/s, \
             {:.3} rad/s; feet loaded {:.0} % / {:.0} %, action change {:.2}{}",
            c.case.name,
            c.case.lin_vel_mps[0],
            c.case.lin_vel_mps[1],
            c.case.yaw_rate_radps,
            c.achieved_lin_vel_mps[0],
            c.achieved_lin_vel_mps[1],
            c.achieved_yaw_rate_radps,
            100.0 * c.foot_load_fraction[0],
            100.0 * c.foot_load_fraction[1],
            c.action_change_sq,
            if c.fell {
                format!(
                    " (fell after {:.1} s; means over its last upright steps)",
                    c.upright_s
                )
            } else {
                String::new()
            }
        );
    }
}

/// The backbone of the bundle `dir` as the evaluated policy, with the bundle's Stage-1 config
/// (or `config`).
fn load_bundle(
    dir: &Path,
    config: Option<&Path>,
    sets: &[String],
) -> Result<(LoadedPolicy, Stage1Config)> {
    let manifest = ceer_export::verify::read_manifest(dir)
        .with_context(|| format!("reading the bundle {}", dir.display()))?;
    let policy = ceer_export::verify::load_network(dir, &manifest, "backbone")
        .with_context(|| format!("loading the backbone of the bundle {}", dir.display()))?;
    let config = config.map_or_else(|| dir.join("stage1_config.toml"), Path::to_path_buf);
    anyhow::ensure!(
        config.exists(),
        "{} is missing (bundles written before it carry no Stage-1 config: pass --config)",
        config.display()
    );
    let cfg = load_stage1_config(&config, sets)?;
    let history = manifest.networks["backbone"].observation.history;
    anyhow::ensure!(
        history == cfg.student_history,
        "the bundle's backbone stacks {history} frames, {} says student_history = {}",
        config.display(),
        cfg.student_history
    );
    let loaded = LoadedPolicy {
        policy,
        input: PolicyInput::Actor,
        history,
        sampling: None,
    };
    Ok((loaded, cfg))
}

/// Runs `ceer eval backbone`.
pub fn run(args: BackboneArgs) -> Result<()> {
    const DEFAULT_STUDENT: &str = "experiments/stage1/run/student.policy";
    anyhow::ensure!(args.episodes >= 1, "--episodes must be at least 1");
    let mut sets = args.overrides.set.clone();
    if let Some(interface) = &args.interface {
        sets.push(format!("env.commands.interface=\"{interface}\""));
    }
    if let Some(dir) = &args.bundle {
        anyhow::ensure!(
            !args.sample_actions && args.policy == PolicyKind::Student,
            "--bundle holds the deployable backbone: no --policy teacher or --sample-actions"
        );
        let (mut loaded, cfg) = load_bundle(dir, args.config.as_deref(), &sets)?;
        let name = format!("bundle:{}", dir.display());
        return report(&args, &cfg, &name, &mut loaded);
    }
    let checkpoint = match &args.checkpoint {
        Some(path) => path.clone(),
        None => super::config::committed_file(DEFAULT_STUDENT, "--checkpoint")?,
    };
    anyhow::ensure!(
        checkpoint.exists(),
        "no checkpoint at {} (train with `ceer train stage1` first)",
        checkpoint.display()
    );
    let config_path = args.config.clone().unwrap_or_else(|| {
        checkpoint
            .parent()
            .unwrap_or(Path::new("."))
            .join("config.toml")
    });
    let cfg = load_stage1_config(&config_path, &sets)?;
    let sample_seed = args.sample_actions.then_some(args.seed);
    let mut student = load_policy(&checkpoint, &cfg, args.policy, sample_seed)?;
    // Reports name the committed student the same way wherever the repository lies.
    let name = if args.checkpoint.is_none() {
        format!("student:{DEFAULT_STUDENT}")
    } else {
        let kind = match args.policy {
            PolicyKind::Student => "student",
            PolicyKind::Teacher => "teacher",
        };
        format!("{kind}:{}", checkpoint.display())
    };
    report(&args, &cfg, &name, &mut student)
}

/// Measures `policy` under `cfg` and writes every report of `eval backbone`.
fn report(
    args: &BackboneArgs,
    cfg: &Stage1Config,
    name: &str,
    student: &mut LoadedPolicy,
) -> Result<()> {
    let figures = measure(cfg, name, student, args)?;
    log(&figures);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut s = summary(&figures, cfg, args.seed)?;
    s["actions"] = serde_json::json!(if args.sample_actions {
        "sampled"
    } else {
        "mean"
    });
    write_json(&args.out.join("backbone.json"), &s)?;
    let trace_path = args.out.join("fixed_cases_trace.csv");
    std::fs::write(&trace_path, figures.fixed_trace.to_csv())
        .with_context(|| format!("writing {}", trace_path.display()))?;
    write_json(&args.out.join("student_report.json"), &figures.student)?;
    write_json(&args.out.join("pd_report.json"), &figures.pd_only)?;
    write_json(
        &args.out.join("tracking.json"),
        &serde_json::json!({
            "tracking": figures.tracking,
            "survival": figures.survival,
            "fixed_cases": figures.fixed,
        }),
    )?;
    // Per-axis distributions (P5–P95 bar, IQR box, median) per hand: student and PD-only.
    ceer_env::protocol::plot_stiffness(&figures.student, &args.out.join("stiffness_student.png"))?;
    ceer_env::protocol::plot_stiffness(&figures.pd_only, &args.out.join("stiffness_pd_only.png"))?;
    if args.json {
        println!("{s}");
    }
    Ok(())
}
