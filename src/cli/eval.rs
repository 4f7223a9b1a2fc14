//! `ceer eval …`: evaluation protocols (the Stage-2 EE suite is in [`super::compliance`] and
//! [`super::ee_suite`]). `ceer eval stiffness` runs the paper's apparent-stiffness
//! protocol (60 hand-force trials + 1 baseline as one batch) for a controller and writes
//! `report.json`, `trials.csv`, `per_axis.csv` and `stiffness.png`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use ceer_env::protocol::{
    Axis, EeRootCommand, Hand, PdController, ProtocolConfig, StepObserver, StepView,
    StiffnessReport, protocol_envs, run_stiffness_protocol_on,
};
use ceer_env::record::{CommandMarker, RecordOptions, Recorder};
use ceer_sim::{BaseKind, g1};
use ceer_stages::backend::{PhysicsBackend, step_backend};
use clap::{Args, Subcommand, ValueEnum};

/// Arguments of `ceer eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(subcommand)]
    command: EvalCommand,
}

#[derive(Subcommand, Debug)]
enum EvalCommand {
    /// Apparent stiffness per hand and root-frame axis under the paper's perturbation protocol.
    Stiffness(StiffnessArgs),
    /// The Stage-1 backbone characterisation: the protocol on the trained student, PD beside it.
    Backbone(super::backbone::BackboneArgs),
    /// The EE compliance protocol of a Stage-2 controller (60 trials at the EE centre, through
    /// the training hierarchy).
    Compliance(super::compliance::ComplianceArgs),
    /// The root-compliance evaluation of a root mode (112 cases: 7 bodies × ±x/±y world × 4
    /// magnitudes, plus the walking cases), through the training hierarchy.
    Root(super::root::RootArgs),
    /// Table IV / Fig. 4: the EE protocol over stiffness configurations (default the paper's 16).
    ComplianceRange(super::ee_suite::RangeArgs),
    /// The workspace study: the configurations at 7 poses, per-component errors (mm).
    Workspace(super::ee_suite::WorkspaceArgs),
    /// A constant push while K changes on a schedule (online stiffness change, no reset).
    StiffnessSchedule(super::ee_suite::ScheduleArgs),
}

/// Which controller to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ControllerArg {
    /// PD only ("zero action"): targets at the stand pose, stand gains.
    Pd,
}

/// Arguments of `ceer eval stiffness`.
#[derive(Args, Debug)]
struct StiffnessArgs {
    /// Controller to evaluate.
    #[arg(long, value_enum, default_value_t = ControllerArg::Pd)]
    controller: ControllerArg,
    /// Weld the pelvis to the world (no balance; the analytic PD stiffness is reported too).
    #[arg(long)]
    fixed_base: bool,
    /// Print one JSON object (the report plus the written files) on stdout; logs go to stderr.
    #[arg(long)]
    json: bool,
    /// Output folder; default `runs/eval-stiffness-{controller}` (`-fixed` appended with
    /// `--fixed-base`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Protocol settings as TOML (any subset of `ceer config show protocol`), merged over the
    /// built-in protocol.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: super::config::Overrides,
    /// Write an MCAP recording of one environment (Foxglove).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Physics backend (`wgpu`: the compute kernels of `crates/ceer-gpu`).
    #[arg(long, value_enum, default_value_t = PhysicsBackend::Cpu)]
    backend: PhysicsBackend,
    /// Environment to record (0–59 trials in hand/axis/sign/magnitude order, 60 the baseline);
    /// default: the left hand, +x, largest magnitude.
    #[arg(long, requires = "record")]
    record_env: Option<usize>,
}

/// Runs `ceer eval`.
pub fn run(args: EvalArgs) -> Result<()> {
    match args.command {
        EvalCommand::Stiffness(a) => stiffness(a),
        EvalCommand::Backbone(a) => super::backbone::run(a),
        EvalCommand::Compliance(a) => super::compliance::run(a),
        EvalCommand::Root(a) => super::root::run(a),
        EvalCommand::ComplianceRange(a) => super::ee_suite::range(a),
        EvalCommand::Workspace(a) => super::ee_suite::workspace(a),
        EvalCommand::StiffnessSchedule(a) => super::ee_suite::schedule(a),
    }
}

fn stiffness(args: StiffnessArgs) -> Result<()> {
    let cfg: ProtocolConfig = super::config::load(args.config.as_deref(), &args.overrides.set)?;
    let base = if args.fixed_base {
        BaseKind::Fixed
    } else {
        BaseKind::Floating
    };
    let model = g1::load(base).context("loading the built-in G1")?;
    let mut controller = match args.controller {
        ControllerArg::Pd => PdController::g1_stand(&model),
    };
    let name = match args.controller {
        ControllerArg::Pd => "pd",
    };
    let out = args.out.clone().unwrap_or_else(|| {
        let suffix = if args.fixed_base { "-fixed" } else { "" };
        PathBuf::from(format!("runs/eval-stiffness-{name}{suffix}"))
    });
    let n_trials = 12 * cfg.perturbation.magnitudes_n.len();
    let mut recording = match &args.record {
        Some(path) => Some(McapObserver::create(
            path,
            &model,
            &cfg,
            args.record_env
                .unwrap_or(cfg.perturbation.magnitudes_n.len() - 1),
            n_trials,
        )?),
        None => None,
    };
    eprintln!(
        "eval stiffness: controller {name}, {} base, {n_trials} trials + 1 baseline",
        if args.fixed_base { "fixed" } else { "floating" }
    );
    let start = std::time::Instant::now();
    let mut stepper = step_backend(args.backend, &model, protocol_envs(&cfg))
        .context("choosing the physics backend")?;
    let report = match recording.as_mut() {
        Some(r) => run_stiffness_protocol_on(&mut controller, &model, &cfg, r, stepper.as_mut()),
        None => run_stiffness_protocol_on(&mut controller, &model, &cfg, &mut (), stepper.as_mut()),
    }
    .context("running the stiffness protocol")?;
    eprintln!("  simulated in {:.2} s", start.elapsed().as_secs_f64());
    let recorded = recording.map(|r| r.finish()).transpose()?;
    let files = report
        .write_outputs(&out)
        .with_context(|| format!("writing outputs to {}", out.display()))?;
    log_summary(&report);
    eprintln!("  wrote {}", out.display());
    if let Some((path, frames)) = &recorded {
        eprintln!("  recorded {frames} frames to {}", path.display());
    }
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        value["files"] = serde_json::to_value(&files)?;
        if let Some((path, frames)) = recorded {
            value["recording"] = serde_json::json!({ "path": path, "frames": frames });
        }
        println!("{}", serde_json::to_string(&value)?);
    }
    Ok(())
}

/// Per-hand, per-axis table on stderr.
fn log_summary(report: &StiffnessReport) {
    eprintln!("  hand  axis  median     P5       P95      analytic  (N/m)");
    for hand in Hand::ALL {
        for axis in Axis::ALL {
            let s = report.per_axis.get(hand).get(axis);
            let analytic = s.analytic_pd.map_or("-".into(), |a| format!("{a:.1}"));
            eprintln!(
                "  {:5} {:5} {:9.1} {:9.1} {:9.1} {analytic:>9}",
                hand.name(),
                axis.name(),
                s.apparent_median,
                s.apparent_p5,
                s.apparent_p95
            );
        }
    }
    let o = &report.overall;
    let e = &report.nominal_error.perturbed;
    eprintln!(
        "  overall median {:.1} N/m, P95 {:.1} N/m; nominal EE error {:.4} ± {:.4} m; falls {}",
        o.apparent_median, o.apparent_p95, e.mean, e.std, report.falls
    );
}

/// Records one environment of the protocol run with hand-target markers.
struct McapObserver {
    recorder: Recorder,
    env: usize,
}

impl McapObserver {
    fn create(
        path: &std::path::Path,
        model: &ceer_sim::Model,
        cfg: &ProtocolConfig,
        env: usize,
        n_trials: usize,
    ) -> Result<Self> {
        anyhow::ensure!(
            env <= n_trials,
            "--record-env {env} is outside 0..={n_trials}"
        );
        let ground_height = match model.base {
            BaseKind::Fixed => None,
            BaseKind::Floating => Some(cfg.step.ground_offset),
        };
        let options = RecordOptions {
            every: cfg.policy_decimation,
            ground_height,
            ..Default::default()
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let recorder = Recorder::create_with(path, model, options)?;
        Ok(Self { recorder, env })
    }

    fn finish(mut self) -> Result<(PathBuf, u64)> {
        let frames = self.recorder.finish().context("finishing the recording")?;
        Ok((self.recorder.path().to_path_buf(), frames))
    }
}

impl StepObserver for McapObserver {
    fn after_step(
        &mut self,
        view: &StepView<'_>,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let markers = hand_markers(view, &view.commands[self.env], self.env);
        self.recorder.record_step(
            view.t_s, view.model, view.state, view.data, self.env, &markers,
        )?;
        Ok(())
    }
}

/// The nominal hand targets of `env` in the world frame.
fn hand_markers(view: &StepView<'_>, command: &EeRootCommand, env: usize) -> Vec<CommandMarker> {
    let s = view.state;
    let at = |buf: &[f32], c: usize| f64::from(buf[s.at(c, env)]);
    let rot = ceer_env::geometry::quat_to_mat(std::array::from_fn(|c| at(&s.base_quat, c)));
    Hand::ALL
        .iter()
        .map(|&hand| {
            let p = command.hands.get(hand).pos_root;
            let world: [f64; 3] = std::array::from_fn(|r| {
                at(&s.base_pos, r) + (0..3).map(|c| rot[r][c] * p[c]).sum::<f64>()
            });
            CommandMarker::new(format!("{}_hand_target", hand.name()), world)
        })
        .collect()
}
