//! `ceer eval backbone`: the paper's low-level backbone characterisation — the 60-trial stiffness
//! protocol on a trained Stage-1 student (floating base), with the PD-only controller beside it.
//!
//! The learned policy enters the protocol through [`PolicyController`], which rebuilds the
//! student's observation (the same terms, history and normaliser as in training) from the
//! protocol's simulator state and its nominal EE–root command.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::{Tensor, TensorData};
use ceer_env::commands::{Command, Interface};
use ceer_env::protocol::{
    ControlInput, Controller, ControllerError, PdController, ProtocolConfig, StiffnessReport,
    run_g1_stiffness_protocol,
};
use ceer_env::terms::{EnvView, TermInputs, mat_to_quat};
use ceer_learn::Runner;
use ceer_learn::normalizer::RunningNorm;
use ceer_learn::policy::ActorCritic;
use ceer_sim::batch::Data;
use ceer_sim::g1;
use ceer_sim::model::{BaseKind, Model};
use clap::Args;

use super::stage1::{Stage1Config, load_stage1_config, student_env};

/// Arguments of `ceer eval backbone`.
#[derive(Args, Debug)]
pub struct BackboneArgs {
    /// Student: a fine-tuning checkpoint (`*.ckpt`) or distilled parameters (`*.policy`);
    /// default: the committed 3-kp student `experiments/stage1/run/student.policy` (found in the
    /// repository `ceer` was built from, from any working directory).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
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
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// A trained student driving the protocol's environments.
pub struct PolicyController {
    name: String,
    policy: ActorCritic,
    norm: Option<RunningNorm>,
    cfg: Stage1Config,
    default_q: Vec<f64>,
    gains: Vec<(f64, f64)>,
    frame_dim: usize,
    history: Vec<f32>,
    prev_action: Vec<f32>,
    n_envs: usize,
}

impl PolicyController {
    fn frame_dim(&self, model: &Model) -> usize {
        self.cfg
            .env
            .obs
            .actor
            .iter()
            .map(|t| t.dim(model, self.cfg.env.commands.interface, 0))
            .sum()
    }
}

fn to_command(c: &ceer_env::protocol::EeRootCommand) -> Command {
    Command {
        lin_vel: c.root_lin_vel_xy,
        yaw_rate: c.root_yaw_rate,
        height: c.root_height_m,
        hand_pos: [c.hands.left.pos_root, c.hands.right.pos_root],
        hand_quat: [
            mat_to_quat(&c.hands.left.rot_root),
            mat_to_quat(&c.hands.right.rot_root),
        ],
        foot_pos: [[0.0; 3]; 2],
    }
}

impl Controller for PolicyController {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn default_pose(&self, model: &Model) -> Vec<f64> {
        g1::stand_pose(model)
    }
    fn reset(
        &mut self,
        model: &Model,
        data: &mut Data,
        n_envs: usize,
    ) -> Result<(), ControllerError> {
        self.n_envs = n_envs;
        self.frame_dim = self.frame_dim(model);
        let nj = model.n_joints();
        self.history = vec![0.0; n_envs * self.frame_dim * self.cfg.student_history];
        self.prev_action = vec![0.0; n_envs * nj];
        for e in 0..n_envs {
            for j in 0..nj {
                let i = j * data.stride + e;
                data.q_target[i] = self.default_q[j] as f32;
                data.kp[i] = self.gains[j].0 as f32;
                data.kd[i] = self.gains[j].1 as f32;
            }
        }
        Ok(())
    }
    fn act(&mut self, input: &ControlInput<'_>, data: &mut Data) -> Result<(), ControllerError> {
        let model = input.model;
        let nj = model.n_joints();
        let (fd, h, n) = (self.frame_dim, self.cfg.student_history, input.n_envs);
        let mut frame = vec![0.0f32; fd];
        let mut obs = vec![0.0f32; n * fd * h];
        for e in 0..n {
            let command = to_command(&input.commands[e]);
            let view = EnvView {
                model,
                state: input.state,
                data,
                env: e,
            };
            let t = TermInputs {
                command: &command,
                interface: Interface::Kp3,
                default_q: &self.default_q,
                prev_action: &self.prev_action[e * nj..(e + 1) * nj],
                prev_prev_action: &self.prev_action[e * nj..(e + 1) * nj],
                hand_frames: [0; 2],
                foot_frames: [0; 2],
                perturbed_bodies: &[],
                friction: 1.0,
                payload: [0.0; 4],
                foot_speed_sq: [0.0; 2],
                foot_candidates: [&[], &[]],
            };
            let mut k = 0;
            for term in &self.cfg.env.obs.actor {
                let d = term.dim(model, Interface::Kp3, 0);
                term.write(&view, &t, &mut frame[k..k + d]);
                k += d;
            }
            let hist = &mut self.history[e * h * fd..(e + 1) * h * fd];
            if input.policy_step == 0 {
                // Training fills a fresh history with the first frame.
                for s in 0..h {
                    hist[s * fd..(s + 1) * fd].copy_from_slice(&frame);
                }
            } else {
                hist.copy_within(fd.., 0);
                hist[(h - 1) * fd..].copy_from_slice(&frame);
            }
            obs[e * fd * h..(e + 1) * fd * h].copy_from_slice(hist);
        }
        if let Some(norm) = &self.norm {
            for row in obs.chunks_mut(fd * h) {
                norm.normalize(row);
            }
        }
        let device = self.policy.devices()[0].clone();
        let x = Tensor::<2>::from_data(TensorData::new(obs, [n, fd * h]), &device);
        let actions: Vec<f32> = self
            .policy
            .actor
            .mean(x)
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| ControllerError {
                controller: self.name.clone(),
                message: format!("policy output: {e:?}"),
            })?;
        let scale = self.cfg.env.action_scale;
        for e in 0..n {
            for j in 0..nj {
                let a = actions[e * nj + j];
                self.prev_action[e * nj + j] = a;
                let joint = &model.joints[j];
                let target = (self.default_q[j] + scale * a as f64).clamp(joint.lower, joint.upper);
                data.q_target[j * data.stride + e] = target as f32;
            }
        }
        Ok(())
    }
}

/// Loads a student: a fine-tuning checkpoint (`*.ckpt`, with its normaliser) or a distilled
/// student's parameters (`student.policy`, raw observations).
fn load_controller(checkpoint: &Path, cfg: Stage1Config) -> Result<PolicyController> {
    let mut small = cfg.clone();
    small.env.num_envs = cfg.finetune.runner.num_envs;
    let env = student_env(&small)?;
    let (policy, norm) = if checkpoint.extension().is_some_and(|e| e == "policy") {
        (
            super::stage1::load_policy(&cfg, &env, checkpoint)?.valid(),
            None,
        )
    } else {
        let runner = Runner::resume_with_config(env, Some(cfg.finetune.clone()), checkpoint)
            .with_context(|| format!("loading {}", checkpoint.display()))?;
        (runner.ppo.model.valid(), runner.obs_norm.clone())
    };
    let model = g1::load(BaseKind::Floating)?;
    let gains = g1::stand_gains(&model)
        .iter()
        .map(|(p, d)| (p * cfg.env.gain_scale, d * cfg.env.gain_scale))
        .collect();
    Ok(PolicyController {
        name: format!("student:{}", checkpoint.display()),
        policy,
        norm,
        default_q: g1::stand_pose(&model),
        gains,
        frame_dim: 0,
        history: Vec::new(),
        prev_action: Vec::new(),
        n_envs: 0,
        cfg,
    })
}

/// Fraction of `n` 20-s episodes (random standing and walking commands, no pushes, no
/// randomisation) the student finishes without falling, and the count of falls.
fn survival(cfg: &Stage1Config, ctl: &PolicyController, n: usize) -> Result<(f64, usize)> {
    let mut c = cfg.clone();
    c.env.num_envs = n;
    c.env.perturb = false;
    c.env.randomize = ceer_env::randomize::RandomizeConfig::none();
    c.env.seed = 12_345;
    c.env.commands.walk_probability = 0.5;
    let mut env = student_env(&c)?;
    let mut obs = ceer_learn::VecEnv::reset(&mut env).obs;
    let steps = (c.env.terminations.episode_s / (c.env.physics.dt * c.env.decimation as f64))
        .round() as usize;
    let mut fell = vec![false; n];
    let mut done = vec![false; n];
    let device = ctl.policy.devices()[0].clone();
    let dim = ceer_learn::VecEnv::obs_dim(&env);
    for _ in 0..steps {
        if let Some(norm) = &ctl.norm {
            for row in obs.chunks_mut(dim) {
                norm.normalize(row);
            }
        }
        let x = Tensor::<2>::from_data(TensorData::new(obs, [n, dim]), &device);
        let actions: Vec<f32> = ctl
            .policy
            .actor
            .mean(x)
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("policy output: {e:?}"))?;
        let out = ceer_learn::VecEnv::step(&mut env, &actions);
        for e in 0..n {
            if !done[e] && (out.terminated[e] || out.truncated[e]) {
                done[e] = true;
                fell[e] = out.terminated[e];
            }
        }
        obs = out.obs.obs;
    }
    let falls = fell.iter().filter(|f| **f).count();
    Ok((1.0 - falls as f64 / n as f64, falls))
}

fn summary(r: &StiffnessReport) -> serde_json::Value {
    serde_json::json!({
        "controller": r.controller,
        "nominal_ee_err_mean_m": r.nominal_error.perturbed.mean,
        "nominal_ee_err_std_m": r.nominal_error.perturbed.std,
        "apparent_stiffness_median_n_per_m": r.overall.apparent_median,
        "apparent_stiffness_p95_n_per_m": r.overall.apparent_p95,
        "per_axis": r.per_axis,
        "falls": r.falls,
    })
}

/// Runs `ceer eval backbone`.
pub fn run(args: BackboneArgs) -> Result<()> {
    const DEFAULT_STUDENT: &str = "experiments/stage1/run/student.policy";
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
    let cfg = load_stage1_config(&config_path, &args.overrides.set)?;
    let mut student = load_controller(&checkpoint, cfg)?;
    if args.checkpoint.is_none() {
        // Reports name the committed student the same way wherever the repository lies.
        student.name = format!("student:{DEFAULT_STUDENT}");
    }
    let protocol = ProtocolConfig::default();
    let learned = run_g1_stiffness_protocol(&mut student, BaseKind::Floating, &protocol)?;
    let model = g1::load(BaseKind::Floating)?;
    let mut pd = PdController::g1_stand(&model);
    let pd_report = run_g1_stiffness_protocol(&mut pd, BaseKind::Floating, &protocol)?;
    let episodes = 100;
    let (upright, survival_falls) = survival(&student.cfg, &student, episodes)?;
    eprintln!(
        "student: {:.1} % of {episodes} 20-s episodes with random standing/walking commands stay up ({survival_falls} falls)",
        100.0 * upright
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut student_summary = summary(&learned);
    student_summary["random_command_episodes"] = episodes.into();
    student_summary["random_command_upright_fraction"] = upright.into();
    let both =
        serde_json::json!({ "student": student_summary.clone(), "pd_only": summary(&pd_report) });
    std::fs::write(
        args.out.join("backbone.json"),
        serde_json::to_string_pretty(&both)?,
    )?;
    std::fs::write(
        args.out.join("student_report.json"),
        serde_json::to_string_pretty(&learned)?,
    )?;
    std::fs::write(
        args.out.join("pd_report.json"),
        serde_json::to_string_pretty(&pd_report)?,
    )?;
    // Per-axis distributions (P5–P95 bar, IQR box, median) per hand: student and PD-only.
    ceer_env::protocol::plot_stiffness(&learned, &args.out.join("stiffness_student.png"))?;
    ceer_env::protocol::plot_stiffness(&pd_report, &args.out.join("stiffness_pd_only.png"))?;
    for (name, r) in [("student", &learned), ("pd-only", &pd_report)] {
        eprintln!(
            "{name}: nominal EE error {:.4} ± {:.4} m, apparent stiffness median {:.0} N/m, P95 {:.0} N/m, falls {}",
            r.nominal_error.perturbed.mean,
            r.nominal_error.perturbed.std,
            r.overall.apparent_median,
            r.overall.apparent_p95,
            r.falls
        );
    }
    if args.json {
        let mut s = student_summary;
        s["pd_only"] = summary(&pd_report);
        println!("{s}");
    }
    Ok(())
}
