//! `ceer eval compliance-range | workspace | stiffness-schedule`: the paper's EE evaluation suite
//! (Table IV and Fig. 4, the workspace study, online stiffness changes) for any Stage-2
//! controller (`--controller moe|oracle-force|expert:NAME|backbone:NAME`), through
//! `ceer_env::ee_suite` on one `HierEnv` batch. Each command writes its report as JSON and its
//! figures as PNG under `--out`, and with `--json` prints the report as one JSON object.
//!
//! Stable JSON paths:
//! - `compliance-range`: `n_trials`, `n_configs`, `compliance_matrix_error`, `ee_comp_err_m.mean`,
//!   `nominal_ee_err_m.mean`, `stiffness_mape`, `trend.{slope,intercept,r2}`, `falls`,
//!   `reversed_trials`, `configs[].{stiffness_cmd_n_per_m, compliance_matrix_error, …}`;
//!   figures `fig4_{x,y,z}.png`;
//! - `workspace`: `n_trials`, `component_err_mm.{x,y,z}`, `max_pose_component_err_mm.value`,
//!   `poses[]`; figure `workspace.png`;
//! - `stiffness-schedule`: `falls`, `segments[].{t0_s,t1_s,k_cmd_n_per_m,displacement_m,target_m}`;
//!   figures `schedule_{displacement,stiffness,force}.png`, optional `--record F.mcap`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use ceer_env::ee_suite::{
    Fig4Point, PAPER_CONFIGS, RangeReport, ScheduleConfig, ScheduleSample, WORKSPACE_STEP_M,
    WorkspaceReport, parse_configs, parse_schedule, parse_vec3, run_compliance_range,
    run_stiffness_schedule, run_workspace, workspace_poses,
};
use ceer_env::geometry::mat_vec;
use ceer_env::hier::HierEnv;
use ceer_env::hier_eval::{ComplianceReport, compliance_env_config};
use ceer_env::record::{CommandMarker, RecordOptions, Recorder};
use ceer_learn::device::init_threads;
use ceer_plot::{LineChart, Series};
use clap::Args;

use super::compliance::base_protocol;
use super::hl_controllers::{ControllerArgs, plan};

/// Arguments of `ceer eval compliance-range`.
#[derive(Args, Debug)]
pub struct RangeArgs {
    #[command(flatten)]
    controller: ControllerArgs,
    /// Stiffness configurations `"kx,ky,kz;kx,ky,kz;…"` (N/m); default the paper's 16.
    #[arg(long)]
    configs: Option<String>,
    /// Output folder.
    #[arg(long, default_value = "runs/eval-compliance-range")]
    out: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `ceer eval workspace`.
#[derive(Args, Debug)]
pub struct WorkspaceArgs {
    #[command(flatten)]
    controller: ControllerArgs,
    /// Stiffness configurations `"kx,ky,kz;…"` (N/m); default the paper's 16.
    #[arg(long)]
    configs: Option<String>,
    /// Pose step (m): the centre and ± this along x, y, z (both hands moved by the same offset).
    #[arg(long, default_value_t = WORKSPACE_STEP_M)]
    pose_step: f64,
    /// Output folder.
    #[arg(long, default_value = "runs/eval-workspace")]
    out: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `ceer eval stiffness-schedule`.
#[derive(Args, Debug)]
pub struct ScheduleArgs {
    #[command(flatten)]
    controller: ControllerArgs,
    /// The constant push `"fx,fy,fz"` (N, heading frame).
    #[arg(long, default_value = "0,0,-20", allow_hyphen_values = true)]
    push: String,
    /// Pushed hand.
    #[arg(long, value_enum, default_value_t = HandArg::Left)]
    hand: HandArg,
    /// `"t:kx,ky,kz;…"`: from t (s after the push onset) on, K (N/m) on both hands.
    #[arg(long, default_value = "0:600,600,600;2:600,600,100;4:600,600,600")]
    schedule: String,
    /// End of the last segment (s after the push onset); default the last entry + 2 s.
    #[arg(long)]
    end: Option<f64>,
    /// Time at the first K before the push (s).
    #[arg(long, default_value_t = 1.0)]
    settle: f64,
    /// Linear force ramp at the onset (s).
    #[arg(long, default_value_t = 0.5)]
    ramp: f64,
    /// Each segment is measured over its last this many seconds.
    #[arg(long, default_value_t = 0.5)]
    measure: f64,
    /// Write an MCAP recording of the pushed environment (Foxglove).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "runs/eval-stiffness-schedule")]
    out: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// `--hand`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum HandArg {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

fn configs_arg(s: Option<&str>) -> Result<Vec<[f64; 3]>> {
    match s {
        Some(s) => parse_configs(s).map_err(|e| anyhow::anyhow!("--configs: {e}")),
        None => Ok(PAPER_CONFIGS.to_vec()),
    }
}

fn write_json<T: serde::Serialize>(out: &Path, file: &str, value: &T) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(file);
    std::fs::write(&path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

fn log_config(i: usize, total: usize, r: &ComplianceReport) {
    eprintln!(
        "  config {}/{total} K = {:?} N/m: EE compliance error {:.4} m, MAPE {:.3}, {} falls",
        i + 1,
        r.stiffness_cmd_n_per_m,
        r.ee_comp_err_m.mean,
        r.stiffness_mape,
        r.falls
    );
}

/// Runs `ceer eval compliance-range`.
pub fn range(args: RangeArgs) -> Result<()> {
    init_threads(args.controller.threads);
    let configs = configs_arg(args.configs.as_deref())?;
    let plan = plan(&args.controller)?;
    let proto = base_protocol(&args.controller)?;
    let mut env = plan.build_env(&compliance_env_config(&plan.train_env(), &proto))?;
    let mut ctrl = plan.controller(&env)?;
    eprintln!(
        "eval compliance-range: {} over {} configurations × {} trials",
        ctrl.name(),
        configs.len(),
        env.num_envs() - 1
    );
    let total = configs.len();
    let report = run_compliance_range(&mut env, ctrl.as_mut(), &proto, &configs, &mut |i, r| {
        log_config(i, total, r)
    })?;
    write_json(&args.out, "compliance_range.json", &report)?;
    for (axis, points) in [
        ("x", &report.fig4.x),
        ("y", &report.fig4.y),
        ("z", &report.fig4.z),
    ] {
        fig4_chart(&report.controller, axis, points)
            .save_png(&args.out.join(format!("fig4_{axis}.png")))?;
    }
    log_range(&report);
    eprintln!("  wrote {}", args.out.display());
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.digits$}"))
}

fn log_range(r: &RangeReport) {
    eprintln!(
        "  {} trials, {} falls, {} reversed: matrix error {}, EE compliance error {:.4} m, MAPE {}, \
         slope {}, R² {}",
        r.n_trials,
        r.falls,
        r.reversed_trials,
        opt(r.compliance_matrix_error, 3),
        r.ee_comp_err_m.mean,
        opt(r.stiffness_mape, 3),
        opt(r.trend.slope, 3),
        opt(r.trend.r2, 3)
    );
}

/// Fig. 4's panel for one axis: commanded K against the median and IQR of the measured K.
fn fig4_chart(controller: &str, axis: &str, points: &[Fig4Point]) -> LineChart {
    let mut c = LineChart::new(
        &format!(
            "Fig. 4 ({axis}): commanded vs measured stiffness, forces along ±{axis}, {controller}"
        ),
        &format!("commanded stiffness K_{axis} (N/m)"),
        "measured apparent stiffness (N/m)",
    );
    let series = |label: &str, f: fn(&Fig4Point) -> f64| Series {
        label: label.into(),
        points: points.iter().map(|p| (p.k_cmd_n_per_m, f(p))).collect(),
    };
    c.series = vec![
        series("median measured K", |p| p.median),
        series("25th percentile", |p| p.p25),
        series("75th percentile", |p| p.p75),
    ];
    c.dashed = vec![Series {
        label: "ideal y = x".into(),
        points: vec![(100.0, 100.0), (600.0, 600.0)],
    }];
    c
}

/// Runs `ceer eval workspace`.
pub fn workspace(args: WorkspaceArgs) -> Result<()> {
    init_threads(args.controller.threads);
    anyhow::ensure!(
        args.pose_step.is_finite() && args.pose_step >= 0.0,
        "--pose-step {}: need a distance ≥ 0 m",
        args.pose_step
    );
    let configs = configs_arg(args.configs.as_deref())?;
    let poses = workspace_poses(args.pose_step);
    let plan = plan(&args.controller)?;
    let proto = base_protocol(&args.controller)?;
    let mut env = plan.build_env(&compliance_env_config(&plan.train_env(), &proto))?;
    let mut ctrl = plan.controller(&env)?;
    eprintln!(
        "eval workspace: {} at {} poses × {} configurations × {} trials",
        ctrl.name(),
        poses.len(),
        configs.len(),
        env.num_envs() - 1
    );
    let total = configs.len();
    let report = run_workspace(
        &mut env,
        ctrl.as_mut(),
        &proto,
        &configs,
        &poses,
        &mut |p, i, r| {
            eprint!("  pose {p}: ");
            log_config(i, total, r)
        },
    )?;
    write_json(&args.out, "workspace.json", &report)?;
    workspace_chart(&report).save_png(&args.out.join("workspace.png"))?;
    let c = &report.component_err_mm;
    let w = &report.max_pose_component_err_mm;
    eprintln!(
        "  {} trials, {} falls: component errors x {:.1} / y {:.1} / z {:.1} mm, worst {:.1} mm \
         ({} at pose {:?} m)",
        report.n_trials, report.falls, c.x, c.y, c.z, w.value, w.component, w.pose_offset_m
    );
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    Ok(())
}

/// The per-pose, hand-averaged component errors.
fn workspace_chart(r: &WorkspaceReport) -> LineChart {
    let mut c = LineChart::new(
        &format!(
            "Workspace: mean |Δp − Δx*| per pose and component, {}",
            r.controller
        ),
        "pose (0 centre, 1 +x, 2 −x, 3 +y, 4 −y, 5 +z, 6 −z; index)",
        "mean component error (mm)",
    );
    let series = |label: &str, f: fn(&ceer_env::ee_suite::Xyz) -> f64| Series {
        label: label.into(),
        points: r
            .poses
            .iter()
            .enumerate()
            .map(|(i, p)| (i as f64, f(&p.err_mm)))
            .collect(),
    };
    c.series = vec![
        series("x component", |e| e.x),
        series("y component", |e| e.y),
        series("z component", |e| e.z),
    ];
    c
}

/// Runs `ceer eval stiffness-schedule`.
pub fn schedule(args: ScheduleArgs) -> Result<()> {
    init_threads(args.controller.threads);
    let push_n = parse_vec3(&args.push, "--push").map_err(|e| anyhow::anyhow!("{e}"))?;
    let schedule =
        parse_schedule(&args.schedule).map_err(|e| anyhow::anyhow!("--schedule: {e}"))?;
    let last = schedule.last().map_or(0.0, |e| e.t_s);
    let cfg = ScheduleConfig {
        push_n,
        hand: match args.hand {
            HandArg::Left => 0,
            HandArg::Right => 1,
        },
        schedule,
        end_s: args.end.unwrap_or(last + 2.0),
        settle_s: args.settle,
        ramp_s: args.ramp,
        measure_s: args.measure,
        ee_center_m: args.controller.centre(),
        hand_orientation: args.controller.orientation(),
    };
    let plan = plan(&args.controller)?;
    let proto = base_protocol(&args.controller)?;
    let mut env_cfg = compliance_env_config(&plan.train_env(), &proto);
    env_cfg.num_envs = 2;
    let mut env = plan.build_env(&env_cfg)?;
    let mut ctrl = plan.controller(&env)?;
    eprintln!(
        "eval stiffness-schedule: {}, push {:?} N on the {:?} hand, {} segments",
        ctrl.name(),
        cfg.push_n,
        args.hand,
        cfg.schedule.len()
    );
    let mut recorder = match &args.record {
        Some(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            let options = RecordOptions {
                ground_height: Some(env.g1.cfg.physics.ground_offset),
                ..RecordOptions::default()
            };
            Some(Recorder::create_with(path, env.g1.model(), options)?)
        }
        None => None,
    };
    let (report, trace) =
        run_stiffness_schedule(
            &mut env,
            ctrl.as_mut(),
            &cfg,
            &mut |t, env| match recorder.as_mut() {
                Some(r) => record(r, t, env),
                None => Ok(()),
            },
        )?;
    let frames = match recorder.as_mut() {
        Some(r) => Some(r.finish().context("finishing the recording")?),
        None => None,
    };
    write_json(&args.out, "stiffness_schedule.json", &report)?;
    for (file, chart) in schedule_charts(&report.controller, &trace) {
        chart.save_png(&args.out.join(file))?;
    }
    for s in &report.segments {
        eprintln!(
            "  {:.1}–{:.1} s, K {:?} N/m: displacement {:.4} m along the push, F/K {:.4} m ({:+.0} %)",
            s.t0_s,
            s.t1_s,
            s.k_cmd_n_per_m,
            s.displacement_m,
            s.target_m,
            100.0 * s.relative_error
        );
    }
    eprintln!("  {} falls; wrote {}", report.falls, args.out.display());
    if let (Some(path), Some(frames)) = (&args.record, frames) {
        eprintln!("  recorded {frames} frames to {}", path.display());
    }
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        if let (Some(path), Some(frames)) = (&args.record, frames) {
            value["recording"] = serde_json::json!({ "path": path, "frames": frames });
        }
        println!("{}", serde_json::to_string(&value)?);
    }
    Ok(())
}

/// One frame of the pushed env with its sent hand targets (world frame) as markers.
fn record(r: &mut Recorder, t_s: f64, env: &HierEnv) -> Result<(), String> {
    let v = env.g1.view(0);
    let rot = v.heading_rot();
    let base = v.base_pos_world();
    let nominal = env.g1.nominal_command(0).hand_pos;
    let offsets = env.last_offsets(0);
    let markers: Vec<CommandMarker> = ["left", "right"]
        .iter()
        .enumerate()
        .map(|(h, name)| {
            let target: [f64; 3] = std::array::from_fn(|d| nominal[h][d] + offsets[h][d]);
            let w = mat_vec(&rot, target);
            CommandMarker::new(
                format!("{name}_hand_target"),
                std::array::from_fn(|d| base[d] + w[d]),
            )
        })
        .collect();
    r.record_step(
        t_s,
        env.g1.model(),
        &env.g1.state,
        &env.g1.data,
        0,
        &markers,
    )
    .map(|_| ())
    .map_err(|e| e.to_string())
}

/// The time plots: displacement vs target, K, force.
fn schedule_charts(controller: &str, trace: &[ScheduleSample]) -> Vec<(&'static str, LineChart)> {
    let pts = |f: &dyn Fn(&ScheduleSample) -> f64| -> Vec<(f64, f64)> {
        trace.iter().map(|s| (s.t_s, f(s))).collect()
    };
    let mut disp = LineChart::new(
        &format!("Stiffness schedule: hand displacement along the push, {controller}"),
        "time from push onset (s)",
        "displacement along the push (mm)",
    );
    disp.series = vec![Series {
        label: "measured (pushed − baseline env)".into(),
        points: pts(&|s| 1e3 * s.displacement_m),
    }];
    disp.dashed = vec![Series {
        label: "target F/K".into(),
        points: pts(&|s| 1e3 * s.target_m),
    }];
    let mut k = LineChart::new(
        "Stiffness schedule: commanded stiffness",
        "time from push onset (s)",
        "commanded stiffness (N/m)",
    );
    k.series = ["K_x", "K_y", "K_z"]
        .iter()
        .enumerate()
        .map(|(d, name)| Series {
            label: (*name).into(),
            points: pts(&|s| s.k_n_per_m[d]),
        })
        .collect();
    let mut f = LineChart::new(
        "Stiffness schedule: applied force",
        "time from push onset (s)",
        "force along the push (N)",
    );
    f.series = vec![Series {
        label: "applied force magnitude".into(),
        points: pts(&|s| s.force_along_push_n),
    }];
    vec![
        ("schedule_displacement.png", disp),
        ("schedule_stiffness.png", k),
        ("schedule_force.png", f),
    ]
}
