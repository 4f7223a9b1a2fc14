//! `ceer train stage1`: the stiff low-level whole-body tracker over the EE–root command interface,
//! trained in three resumable phases as in the paper (after GentleHumanoid):
//!
//! 1. **teacher** — PPO whose actor and critic both see the privileged observation (true external
//!    forces, base velocity, friction, payload, contacts) under the force curriculum;
//! 2. **student** — DAgger distillation of the teacher into a policy on the proprioceptive history,
//!    with an auxiliary head that estimates the external forces;
//! 3. **finetune** — PPO on the student with the privileged (asymmetric) critic.
//!
//! Each phase writes its checkpoint under `--out` (`teacher.ckpt`, `student.bpk`,
//! `finetune.ckpt`), a metrics CSV and a curve, and `--resume` continues a phase from its file.

use super::backend::{BackendArg, install};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Tensor, TensorData};
use ceer_env::commands::Interface;
use ceer_env::env::{EnvConfig, EnvStep, G1Env};
use ceer_env::terms::{EPISODE_REWARD_NAMES, ObsTerm};
use ceer_learn::checkpoint::write_atomic;
use ceer_learn::config::PolicyConfig;
use ceer_learn::device::train_device;
use ceer_learn::device::{init_threads, tune_allocator};
use ceer_learn::distill::{DistillConfig, Distiller};
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::policy::ActorCritic;
use ceer_learn::random::rng_from_seed;
use ceer_learn::{EpisodeInfo, Observations, Runner, StepResult, TrainConfig, VecEnv};
use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

/// Which phase(s) to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Phase {
    /// Teacher PPO with privileged observations.
    Teacher,
    /// Distillation into the proprioceptive student.
    Student,
    /// PPO fine-tuning of the student with an asymmetric critic.
    Finetune,
    /// All three in order.
    All,
}

/// Keypoint interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum InterfaceArg {
    /// Root + two hands.
    #[value(name = "3kp")]
    Kp3,
    /// Root + hands + feet.
    #[value(name = "5kp")]
    Kp5,
}

/// Arguments of `ceer train stage1`.
#[derive(Args, Debug)]
pub struct Stage1Args {
    /// Phase to run (default: all three in order).
    #[arg(long, value_enum, default_value = "all")]
    phase: Phase,
    /// Stage-1 config (TOML: `[env]`, `[teacher]`, `[student]`, `[distill]`, `[finetune]`,
    /// `[iterations]`); default: `experiments/stage1/default.toml` if present, else built-in.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder.
    #[arg(long, default_value = "runs/stage1")]
    out: PathBuf,
    /// Continue the phase(s) from the checkpoints in `--out`.
    #[arg(long)]
    resume: bool,
    /// Number of environments (overrides the config).
    #[arg(long)]
    num_envs: Option<usize>,
    /// Command interface.
    #[arg(long, value_enum)]
    interface: Option<InterfaceArg>,
    /// Iterations per phase (overrides the config).
    #[arg(long)]
    iterations: Option<usize>,
    /// CPU threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Physics backend of the environments (overrides the config's `backend`).
    #[arg(long, value_enum)]
    backend: Option<BackendArg>,
}

/// Iterations of each phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Iterations {
    /// Teacher PPO iterations.
    pub teacher: usize,
    /// Distillation iterations.
    pub student: usize,
    /// Fine-tuning iterations.
    pub finetune: usize,
}

impl Default for Iterations {
    fn default() -> Self {
        Self {
            teacher: 200,
            student: 50,
            finetune: 50,
        }
    }
}

/// The whole Stage-1 configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Stage1Config {
    /// The environment (commands, rewards, perturbations, randomisation).
    pub env: EnvConfig,
    /// Student actor observation history (policy steps).
    pub student_history: usize,
    /// Teacher PPO.
    pub teacher: TrainConfig,
    /// Student network.
    pub student: PolicyConfig,
    /// Distillation.
    pub distill: DistillConfig,
    /// Fine-tuning PPO (its `policy` must match `student`).
    pub finetune: TrainConfig,
    /// Iterations per phase.
    pub iterations: Iterations,
    /// Force curriculum: the scale rises linearly from `curriculum_start` to 1 over the teacher's
    /// first `curriculum_iterations` iterations.
    pub curriculum_start: f64,
    /// See `curriculum_start`.
    pub curriculum_iterations: usize,
    /// Fine-tuning iterations that train only the (fresh) critic before the actor moves.
    pub critic_warmup_iterations: usize,
    /// Action noise σ at the start of fine-tuning.
    pub finetune_noise_std: f64,
    /// Physics backend of the environments (`cpu` or `wgpu`).
    pub backend: BackendArg,
}

impl Default for Stage1Config {
    fn default() -> Self {
        let env = EnvConfig {
            num_envs: 256,
            ..EnvConfig::default()
        };
        let mut teacher = TrainConfig::default();
        teacher.runner.num_envs = env.num_envs;
        teacher.policy.actor_hidden = vec![256, 128, 128];
        teacher.policy.critic_hidden = vec![256, 128, 128];
        teacher.ppo.entropy_coef = 0.005;
        // Raw G1 observations span rad/s, N and m: normalise them (running mean/var, saved).
        teacher.policy.obs_normalization = true;
        // Start near the PD stand: with std 1 (±0.25 rad of joint noise) every episode ends in a
        // fall within a second and the tracking terms never get a chance.
        teacher.policy.init_noise_std = 0.3;
        let mut finetune = teacher.clone();
        // Fixed small lr: the adaptive-KL rule collapses it with 29 actions at σ ≈ 0.3.
        finetune.ppo.learning_rate = 5e-5;
        finetune.ppo.schedule = ceer_learn::LrSchedule::Fixed;
        finetune.policy.init_noise_std = 0.3;
        Self {
            env,
            student_history: 5,
            student: teacher.policy.clone(),
            teacher,
            distill: DistillConfig {
                label_clip: Some(4.0),
                ..DistillConfig::default()
            },
            finetune,
            iterations: Iterations::default(),
            curriculum_start: 0.2,
            curriculum_iterations: 100,
            critic_warmup_iterations: 30,
            finetune_noise_std: 0.1,
            backend: BackendArg::Cpu,
        }
    }
}

/// Which observation the adapter hands the trainer as the actor's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ActorView {
    /// The privileged (critic) observation: the teacher.
    Privileged,
    /// The proprioceptive history: the student.
    Proprioceptive,
}

/// `G1Env` seen through `ceer_learn::VecEnv`.
pub(crate) struct G1VecEnv {
    env: G1Env,
    view: ActorView,
}

/// The trainer's view of one environment step: `obs` as the actor observation, the privileged
/// observation for the critic, and the rest unchanged (shared by every task adapter).
pub(crate) fn step_result(out: &EnvStep, obs: &[f32]) -> StepResult {
    StepResult {
        obs: Observations {
            obs: obs.to_vec(),
            critic_obs: out.critic_obs.clone(),
        },
        rewards: out.rewards.clone(),
        terminated: out.terminated.clone(),
        truncated: out.truncated.clone(),
        episodes: out
            .episodes
            .iter()
            .map(|e| EpisodeInfo {
                env: e.env,
                ret: e.ret,
                length: e.length,
                reward_terms: e.reward_terms.clone(),
            })
            .collect(),
    }
}

/// The actor observation of `view` in an environment step.
fn actor_obs(view: ActorView, out: &EnvStep) -> &[f32] {
    match view {
        ActorView::Privileged => &out.critic_obs,
        ActorView::Proprioceptive => &out.obs,
    }
}

impl VecEnv for G1VecEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn obs_dim(&self) -> usize {
        match self.view {
            ActorView::Privileged => self.env.critic_obs_dim(),
            ActorView::Proprioceptive => self.env.obs_dim(),
        }
    }
    fn critic_obs_dim(&self) -> usize {
        self.env.critic_obs_dim()
    }
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    fn reset(&mut self) -> Observations {
        let view = self.view;
        let out = self.env.reset();
        Observations {
            obs: actor_obs(view, out).to_vec(),
            critic_obs: out.critic_obs.clone(),
        }
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        let view = self.view;
        let out = self.env.step(actions);
        step_result(out, actor_obs(view, out))
    }
    fn reward_term_names(&self) -> Vec<String> {
        EPISODE_REWARD_NAMES.iter().map(|n| n.to_string()).collect()
    }
}

fn load_config(args: &Stage1Args) -> Result<Stage1Config> {
    let default_path = Path::new("experiments/stage1/default.toml");
    let path = args
        .config
        .clone()
        .or_else(|| default_path.exists().then(|| default_path.to_path_buf()));
    let mut cfg = match &path {
        Some(p) => read_stage1_config(p)?,
        None => Stage1Config::default(),
    };
    if let Some(n) = args.num_envs {
        cfg.env.num_envs = n;
    }
    if let Some(b) = args.backend {
        cfg.backend = b;
    }
    if let Some(i) = args.interface {
        cfg.env.commands.interface = match i {
            InterfaceArg::Kp3 => Interface::Kp3,
            InterfaceArg::Kp5 => Interface::Kp5,
        };
    }
    if let Some(it) = args.iterations {
        cfg.iterations = Iterations {
            teacher: it,
            student: it,
            finetune: it,
        };
    }
    cfg.teacher.runner.num_envs = cfg.env.num_envs;
    cfg.finetune.runner.num_envs = cfg.env.num_envs;
    cfg.finetune.policy = cfg.student.clone();
    // The distilled student learned on raw observations (the distiller normalises only the
    // teacher's inputs); a fresh normaliser in fine-tuning would shift every input it knows.
    cfg.finetune.policy.obs_normalization = false;
    Ok(cfg)
}

/// Reads a Stage-1 config file.
pub(crate) fn load_stage1_config(path: &Path) -> Result<Stage1Config> {
    let mut cfg = read_stage1_config(path)?;
    cfg.finetune.policy = cfg.student.clone();
    cfg.finetune.policy.obs_normalization = false;
    Ok(cfg)
}

fn read_stage1_config(path: &Path) -> Result<Stage1Config> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str::<Stage1Config>(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The student's environments (proprioceptive actor observation) for `cfg`.
pub(crate) fn student_env(cfg: &Stage1Config) -> Result<G1VecEnv> {
    make_env(cfg, ActorView::Proprioceptive, 2)
}

fn make_env(cfg: &Stage1Config, view: ActorView, seed_offset: u64) -> Result<G1VecEnv> {
    let mut env_cfg = cfg.env.clone();
    env_cfg.seed = env_cfg.seed.wrapping_add(seed_offset);
    if view == ActorView::Proprioceptive {
        env_cfg.obs.history = cfg.student_history;
    }
    let mut env = G1Env::new(env_cfg).context("building the G1 environments")?;
    install(&mut env, cfg.backend).context("choosing the physics backend")?;
    Ok(G1VecEnv { env, view })
}

/// Runs `ceer train stage1`.
pub fn run(args: Stage1Args) -> Result<()> {
    init_threads(args.threads);
    tune_allocator();
    let cfg = load_config(&args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    std::fs::write(args.out.join("config.toml"), toml::to_string(&cfg)?)?;
    let phases: &[Phase] = match args.phase {
        Phase::All => &[Phase::Teacher, Phase::Student, Phase::Finetune],
        Phase::Teacher => &[Phase::Teacher],
        Phase::Student => &[Phase::Student],
        Phase::Finetune => &[Phase::Finetune],
    };
    for phase in phases {
        match phase {
            Phase::Teacher => teacher(&cfg, &args)?,
            Phase::Student => student(&cfg, &args)?,
            Phase::Finetune => finetune(&cfg, &args)?,
            Phase::All => unreachable!(),
        }
    }
    Ok(())
}

fn ppo_phase(
    name: &str,
    mut runner: Runner<G1VecEnv>,
    iterations: usize,
    out: &Path,
    cfg: &Stage1Config,
) -> Result<()> {
    let ckpt = out.join(format!("{name}.ckpt"));
    let left = iterations.saturating_sub(runner.iteration);
    eprintln!(
        "stage1 {name}: {} iterations done, {left} to go, {} envs",
        runner.iteration,
        runner.env.num_envs()
    );
    let progress = Progress::new(iterations as u64, runner.iteration as u64, false);
    let start = Instant::now();
    let save_every = runner.cfg.runner.save_interval.max(1);
    let curriculum = (
        cfg.curriculum_start,
        cfg.curriculum_iterations,
        name == "teacher",
    );
    for _ in 0..left {
        if curriculum.2 {
            let frac = (runner.iteration as f64 / curriculum.1.max(1) as f64).min(1.0);
            runner
                .env
                .env
                .set_curriculum_scale(curriculum.0 + (1.0 - curriculum.0) * frac);
        }
        if name == "finetune" {
            runner.ppo.actor_frozen = runner.iteration < cfg.critic_warmup_iterations;
        }
        let m = runner.iterate();
        progress.update(&m);
        if runner.iteration.is_multiple_of(10) {
            // A plain log line too: the progress bar is hidden when stderr is not a terminal.
            eprintln!(
                "stage1 {name} it {}: {} env steps, {:.0} steps/s, return {}, episode length {}, kl {:.4}, lr {:.2e}, std {:.3}",
                m.iteration,
                m.env_steps,
                m.steps_per_s,
                m.mean_return.map_or("-".into(), |r| format!("{r:.3}")),
                m.mean_episode_length
                    .map_or("-".into(), |l| format!("{l:.1}")),
                m.kl,
                m.learning_rate,
                m.action_std
            );
        }
        if runner.iteration.is_multiple_of(save_every) {
            runner.save_checkpoint(&ckpt)?;
            write_metrics(
                &out.join(format!("{name}_metrics.csv")),
                &out.join("tensorboard").join(name),
                &runner.history,
            )?;
        }
    }
    progress.finish();
    runner.save_checkpoint(&ckpt)?;
    if name == "finetune" {
        // The deployable student alone (raw inputs, no normaliser), as `eval backbone` loads it.
        save_policy(&runner.ppo.model, &out.join("finetune.policy"))?;
    }
    write_metrics(
        &out.join(format!("{name}_metrics.csv")),
        &out.join("tensorboard").join(name),
        &runner.history,
    )?;
    let curve = Curve::from_history(name, &runner.history);
    plot_curves(
        &out.join(format!("{name}_curve.png")),
        &format!("Stage 1 {name} (G1 PPO): mean episode return"),
        &[curve],
        None,
    )?;
    eprintln!(
        "stage1 {name}: {} env steps in {:.1} s this session, checkpoint {}",
        runner.env_steps,
        start.elapsed().as_secs_f64(),
        ckpt.display()
    );
    Ok(())
}

fn teacher(cfg: &Stage1Config, args: &Stage1Args) -> Result<()> {
    let env = make_env(cfg, ActorView::Privileged, 0)?;
    let ckpt = args.out.join("teacher.ckpt");
    let runner = if args.resume && ckpt.exists() {
        Runner::resume_with_config(env, Some(cfg.teacher.clone()), &ckpt)?
    } else {
        Runner::new(env, cfg.teacher.clone())?
    };
    ppo_phase("teacher", runner, cfg.iterations.teacher, &args.out, cfg)
}

fn load_teacher(cfg: &Stage1Config, out: &Path) -> Result<Runner<G1VecEnv>> {
    let ckpt = out.join("teacher.ckpt");
    anyhow::ensure!(
        ckpt.exists(),
        "no teacher checkpoint at {} (run --phase teacher first)",
        ckpt.display()
    );
    let env = make_env(cfg, ActorView::Privileged, 0)?;
    Ok(Runner::resume_with_config(
        env,
        Some(cfg.teacher.clone()),
        &ckpt,
    )?)
}

/// Indices of the privileged `ExternalForces` term inside the critic observation (the force
/// estimation head's targets).
fn force_indices(cfg: &Stage1Config, env: &G1Env) -> Vec<usize> {
    let mut start = 0;
    for term in &cfg.env.obs.critic {
        let d = term.dim(
            &env.model,
            cfg.env.commands.interface,
            env.perturbed_bodies().len(),
        );
        if *term == ObsTerm::ExternalForces {
            return (start..start + d).collect();
        }
        start += d;
    }
    Vec::new()
}

/// Saves an actor-critic's parameters atomically.
fn save_policy(policy: &ActorCritic, path: &Path) -> Result<()> {
    let bytes = policy
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serialising the student: {e:?}"))?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// Loads an actor-critic of the student's shape for `env` from `path`.
pub(crate) fn load_policy(cfg: &Stage1Config, env: &G1VecEnv, path: &Path) -> Result<ActorCritic> {
    let device = train_device(&cfg.finetune.runner.device)?;
    let mut rng = rng_from_seed(0, 0);
    let template = ActorCritic::new(
        &cfg.student,
        env.obs_dim(),
        env.critic_obs_dim(),
        env.action_dim(),
        &mut rng,
        &device,
    );
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{} is not a policy file: {e:?}", path.display()))?;
    template
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("{} does not fit the student network: {e}", path.display()))
}

fn student(cfg: &Stage1Config, args: &Stage1Args) -> Result<()> {
    let teacher = load_teacher(cfg, &args.out)?;
    let env = make_env(cfg, ActorView::Proprioceptive, 1)?;
    let mut dcfg = cfg.distill.clone();
    dcfg.aux_target_indices = force_indices(cfg, &env.env);
    let path = args.out.join("student.policy");
    let resumed = if args.resume && path.exists() {
        Some(load_policy(cfg, &env, &path)?)
    } else {
        None
    };
    let mut distiller = Distiller::new(
        env,
        &teacher.ppo.model,
        teacher.obs_norm.clone(),
        &cfg.student,
        dcfg,
    )?;
    if let Some(policy) = resumed {
        // The optimiser state restarts; distillation is supervised, so this only costs a few steps.
        distiller.student.policy = policy;
    }
    let mut csv = String::from("iteration,action_mse,aux_mse,mean_return\n");
    for it in 0..cfg.iterations.student {
        let m = distiller.iterate();
        let ret = m.mean_return.map_or(String::new(), |r| format!("{r:.4}"));
        eprintln!(
            "stage1 student {it}: action mse {:.5}, force-head mse {:.5}, return {ret}",
            m.action_loss, m.aux_loss
        );
        csv.push_str(&format!(
            "{},{},{},{ret}\n",
            m.iteration, m.action_loss, m.aux_loss
        ));
        if (it + 1) % 10 == 0 {
            save_policy(&distiller.student.policy, &path)?;
        }
    }
    save_policy(&distiller.student.policy, &path)?;
    write_atomic(&args.out.join("student_metrics.csv"), csv.as_bytes())?;
    eprintln!("stage1 student: saved {}", path.display());
    Ok(())
}

fn finetune(cfg: &Stage1Config, args: &Stage1Args) -> Result<()> {
    let env = make_env(cfg, ActorView::Proprioceptive, 2)?;
    let ckpt = args.out.join("finetune.ckpt");
    let runner = if args.resume && ckpt.exists() {
        Runner::resume_with_config(env, Some(cfg.finetune.clone()), &ckpt)?
    } else {
        let path = args.out.join("student.policy");
        anyhow::ensure!(
            path.exists(),
            "no student at {} (run --phase student first)",
            path.display()
        );
        let mut policy = load_policy(cfg, &env, &path)?;
        // Distillation never trains the log-std; explore around the student with a small noise
        // (σ = 0.3 of the initial value lets the stochastic student fall where the mean does not).
        let n = policy.actor.log_std.val().dims()[0];
        let device = policy.actor.log_std.val().device();
        let log_std = vec![(cfg.finetune_noise_std as f32).ln(); n];
        policy.actor.log_std = burn::module::Param::from_tensor(Tensor::<1>::from_data(
            TensorData::new(log_std, [n]),
            &device,
        ));
        Runner::from_model(env, cfg.finetune.clone(), policy)?
    };
    ppo_phase("finetune", runner, cfg.iterations.finetune, &args.out, cfg)
}
