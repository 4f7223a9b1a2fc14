//! `ceer train stage2`: one EE compliance expert or root policy on the frozen Stage-1 backbone
//! (paper III-D; `shared/design/stage2-spec.md` §1–2), in two resumable phases:
//!
//! 1. **teacher** — PPO (the existing [`Runner`], fused update engine) on [`HierEnv`]; actor and
//!    critic see the deployable HL observation, the privileged observation and the true force
//!    input (EE experts: `[F_L, F_R]/30 N`; root policies: the 10-D net force / 30 N + body
//!    label, [`ceer_env::root::force_head_target`]);
//! 2. **student** — the spec's documented fallback for the latent student (§1.7): first a force
//!    head F̂ trained supervised on the deployable HL observation (the auxiliary head of a DAgger
//!    [`Distiller`] run whose student sees the HL observation alone), then DAgger distillation of
//!    the teacher into a student whose input is the HL observation plus F̂'s estimate (a fixed,
//!    stop-gradient input). The deployed expert is F̂ + that student ([`DeployedExpert`]).
//!
//! Files under `--out` (default `runs/stage2/<expert>`): `config.toml`, `teacher.ckpt`,
//! `teacher_metrics.csv` (+ TensorBoard, `teacher_curve.png`), `force_head.bpk`,
//! `force_head_metrics.csv` (with `force_head_rmse_n`), `force_head.ckpt`, `student.policy`,
//! `student_metrics.csv`, `student.ckpt`, `student_progress.json` (what `--resume` continues
//! from: the two `.ckpt` hold the whole distillation state, so a resumed distillation keeps its
//! optimiser, data window and random streams; the hierarchy's environments restart). Every file
//! is written atomically.
//!
//! The config has one source of defaults, `experiments/stage2/default.toml` (compiled in); the
//! backbone's own `config.toml` (beside its checkpoint) defines the G1 environment the LL was
//! trained in, which the hierarchy reuses with its observation history.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use ceer_env::env::G1Env;
use ceer_env::hier::{HierConfig, HierEnv, HierStep, hier_env_config};
use ceer_env::policy::{FnPolicy, PolicyInput};
use ceer_learn::checkpoint::write_atomic;
use ceer_learn::config::PolicyConfig;
use ceer_learn::device::{init_threads, train_device, tune_allocator};
use ceer_learn::distill::{DistillConfig, Distiller};
use ceer_learn::fused::mlp_from_burn;
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::policy::{ActorCritic, Mlp};
use ceer_learn::random::rng_from_seed;
use ceer_learn::{
    DeterministicPolicy, EpisodeInfo, Observations, Runner, StepResult, TrainConfig, VecEnv,
};
use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

use super::backend::{BackendArg, install};
use super::config::{Layered, Overrides, committed_file, load, to_toml};
use super::stage1::{Stage1Config, load_stage1_config};

/// Which phase(s) to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Phase {
    /// Teacher PPO with the true force and privileged observations.
    Teacher,
    /// Force head, then distillation into the deployable student.
    Student,
    /// Both in order.
    All,
}

/// Arguments of `ceer train stage2`.
#[derive(Args, Debug)]
pub struct Stage2Args {
    /// EE expert (iso600, x100 x200 x400 y100 y200 y400 z100 z200 z400, fixed200) or root
    /// policy (resist, b60, b200, resist-yaw, b60-yaw, b200-yaw); shorthand for
    /// `--set hier.expert=NAME`.
    #[arg(long)]
    expert: String,
    /// Phase to run.
    #[arg(long, value_enum, default_value = "all")]
    phase: Phase,
    /// The frozen Stage-1 student (`*.policy` or `*.ckpt`, its `config.toml` beside it); default
    /// the config's `backbone` (the committed `experiments/stage1/run/student.policy`).
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// Output folder (default `runs/stage2/<expert>`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the phase(s) from the files in `--out`.
    #[arg(long)]
    resume: bool,
    /// Number of environments (shorthand for `--set num_envs=N`).
    #[arg(long)]
    num_envs: Option<usize>,
    /// Iterations of every phase (teacher, force head, student).
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed of the environments, networks and minibatch order of every phase.
    #[arg(long)]
    seed: Option<u64>,
    /// TOML merged over the built-in default (`experiments/stage2/default.toml`).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    overrides: Overrides,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// Iterations of each phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Iterations {
    /// Teacher PPO iterations.
    pub teacher: usize,
    /// Force-head (DAgger with auxiliary head) iterations.
    pub force_head: usize,
    /// Student distillation iterations.
    pub student: usize,
}

/// The whole Stage-2 configuration; its defaults are `experiments/stage2/default.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage2Config {
    /// Number of environments.
    pub num_envs: usize,
    /// Seed of the environments.
    pub seed: u64,
    /// The frozen backbone (relative to the repository or the working directory, or absolute).
    pub backbone: String,
    /// The hierarchy: expert, rewards, forces, observations.
    pub hier: HierConfig,
    /// Teacher PPO.
    pub teacher: TrainConfig,
    /// Student network (both the force-head run's and the deployed student's).
    pub student: PolicyConfig,
    /// The force-head run (its `aux_hidden` is the force head's; targets are filled in).
    pub force_head: DistillConfig,
    /// Distillation of the deployed student.
    pub distill: DistillConfig,
    /// Iterations per phase.
    pub iterations: Stage2Iterations,
    /// Physics backend.
    pub backend: BackendArg,
}

/// The committed default config, compiled in.
pub const DEFAULT_TOML: &str = include_str!("../../experiments/stage2/default.toml");

impl Layered for Stage2Config {
    const NAME: &'static str = "stage2";
    const DERIVED: &'static [(&'static str, &'static str)] =
        &[("teacher.runner.num_envs", "num_envs")];

    fn default_toml() -> Result<String> {
        Ok(DEFAULT_TOML.to_string())
    }

    fn derive(&mut self) {
        self.teacher.runner.num_envs = self.num_envs;
    }

    fn validate(&self) -> Result<()> {
        self.hier
            .validate()
            .map_err(|e| anyhow::anyhow!("invalid config: hier: {e}"))?;
        self.teacher
            .check()
            .map_err(|e| anyhow::anyhow!("invalid config: {}", e.under("teacher")))?;
        self.student
            .check()
            .map_err(|e| anyhow::anyhow!("invalid config: {}", e.under("student")))?;
        for (name, d) in [("force_head", &self.force_head), ("distill", &self.distill)] {
            d.check()
                .map_err(|e| anyhow::anyhow!("invalid config: {}", e.under(name)))?;
            anyhow::ensure!(
                self.num_envs * d.num_steps_per_env >= d.num_mini_batches,
                "invalid config: {name}.num_mini_batches = {} exceeds the batch of {} samples",
                d.num_mini_batches,
                self.num_envs * d.num_steps_per_env
            );
        }
        anyhow::ensure!(self.num_envs >= 1, "invalid config: num_envs must be ≥ 1");
        Ok(())
    }
}

/// The frozen backbone: its Stage-1 config and its deterministic mean action.
pub(crate) struct Backbone {
    /// Where it was loaded from.
    pub path: PathBuf,
    /// The Stage-1 config it was trained with.
    pub cfg: Stage1Config,
    /// Its mean action (raw proprioceptive history in).
    pub policy: DeterministicPolicy,
}

/// The backbone file: `path` if given, else the config's (a committed file if relative).
pub(crate) fn backbone_path(arg: Option<&Path>, configured: &str) -> Result<PathBuf> {
    if let Some(p) = arg {
        anyhow::ensure!(
            p.exists(),
            "missing backbone checkpoint {} (train one with `ceer train stage1`)",
            p.display()
        );
        return Ok(p.to_path_buf());
    }
    let p = Path::new(configured);
    if p.is_absolute() || p.exists() {
        anyhow::ensure!(p.exists(), "missing backbone checkpoint {}", p.display());
        return Ok(p.to_path_buf());
    }
    committed_file(configured, "--backbone").context("missing backbone checkpoint")
}

/// Loads the backbone at `path` with the `config.toml` beside it.
pub(crate) fn load_backbone(path: &Path) -> Result<Backbone> {
    let config = path.parent().unwrap_or(Path::new(".")).join("config.toml");
    anyhow::ensure!(
        config.exists(),
        "the backbone {} has no Stage-1 config.toml beside it ({})",
        path.display(),
        config.display()
    );
    let cfg = load_stage1_config(&config, &[])?;
    let policy = super::backbone::load_student(path, &cfg)
        .with_context(|| format!("loading the backbone {}", path.display()))?;
    Ok(Backbone {
        path: path.to_path_buf(),
        cfg,
        policy,
    })
}

/// A hierarchy of `num_envs` environments over the backbone's training env.
pub(crate) fn build_hier(
    backbone: &Backbone,
    hier: &HierConfig,
    num_envs: usize,
    seed: u64,
    backend: BackendArg,
) -> Result<HierEnv> {
    let mut train = backbone.cfg.env.clone();
    train.obs.history = backbone.cfg.student_history;
    train.num_envs = num_envs;
    train.seed = seed;
    build_hier_from(backbone, hier, hier_env_config(&train, hier), backend)
}

/// A hierarchy over the given `G1Env` settings (already through [`hier_env_config`]).
pub(crate) fn build_hier_from(
    backbone: &Backbone,
    hier: &HierConfig,
    env_cfg: ceer_env::env::EnvConfig,
    backend: BackendArg,
) -> Result<HierEnv> {
    let mut g1 = G1Env::new(env_cfg).context("building the G1 environments")?;
    install(&mut g1, backend).context("choosing the physics backend")?;
    anyhow::ensure!(
        g1.obs_dim() == backbone.policy.obs_dim(),
        "the backbone {} takes {} observation values, its environment gives {}",
        backbone.path.display(),
        backbone.policy.obs_dim(),
        g1.obs_dim()
    );
    let mut ll = backbone.policy.clone();
    let ll = Box::new(FnPolicy {
        name: format!("backbone:{}", backbone.path.display()),
        input: PolicyInput::Actor,
        f: move |obs: &[f32]| ll.act(obs).map_err(|e| e.to_string()),
    });
    HierEnv::new(hier.clone(), g1, ll).context("building the hierarchy")
}

/// What the trainer's actor sees.
pub(crate) enum HlView {
    /// HL observation + privileged observation + true force (actor and critic).
    Teacher,
    /// The deployable HL observation, with the force head's estimate appended if there is one
    /// (the critic keeps the teacher's view).
    Student(Option<DeterministicPolicy>),
}

/// [`HierEnv`] seen through `ceer_learn::VecEnv`.
pub(crate) struct HierVecEnv {
    /// The hierarchy.
    pub env: HierEnv,
    view: HlView,
}

/// Per row: the HL observation, the privileged observation and the force input.
pub(crate) fn teacher_obs(out: &HierStep, n: usize) -> Vec<f32> {
    let (o, p, f) = (
        out.obs.len() / n,
        out.privileged.len() / n,
        out.force.len() / n,
    );
    let mut v = Vec::with_capacity(n * (o + p + f));
    for e in 0..n {
        v.extend_from_slice(&out.obs[e * o..(e + 1) * o]);
        v.extend_from_slice(&out.privileged[e * p..(e + 1) * p]);
        v.extend_from_slice(&out.force[e * f..(e + 1) * f]);
    }
    v
}

/// Per row: the HL observation followed by `extra` (`[n, k]`).
pub(crate) fn with_estimate(obs: &[f32], extra: &[f32], n: usize) -> Vec<f32> {
    let (o, k) = (obs.len() / n, extra.len() / n);
    let mut v = Vec::with_capacity(n * (o + k));
    for e in 0..n {
        v.extend_from_slice(&obs[e * o..(e + 1) * o]);
        v.extend_from_slice(&extra[e * k..(e + 1) * k]);
    }
    v
}

impl HierVecEnv {
    /// The adapter with actor view `view`.
    pub(crate) fn new(env: HierEnv, view: HlView) -> Self {
        Self { env, view }
    }

    fn observations(&mut self) -> Observations {
        let n = self.env.num_envs();
        let out = self.env.last();
        let critic = teacher_obs(out, n);
        let obs = match &mut self.view {
            HlView::Teacher => critic.clone(),
            HlView::Student(None) => out.obs.clone(),
            HlView::Student(Some(head)) => {
                let est = head
                    .act(&out.obs)
                    .expect("the force head's width was checked against the HL observation");
                with_estimate(&out.obs, &est, n)
            }
        };
        Observations {
            obs,
            critic_obs: critic,
        }
    }

    /// Index range of the true force inside the teacher (critic) observation.
    pub(crate) fn force_indices(&self) -> Vec<usize> {
        let start = self.env.obs_dim() + self.env.privileged_dim();
        (start..start + self.env.force_dim()).collect()
    }
}

impl VecEnv for HierVecEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn obs_dim(&self) -> usize {
        match &self.view {
            HlView::Teacher => self.critic_obs_dim(),
            HlView::Student(None) => self.env.obs_dim(),
            HlView::Student(Some(_)) => self.env.obs_dim() + self.env.force_dim(),
        }
    }
    fn critic_obs_dim(&self) -> usize {
        self.env.obs_dim() + self.env.privileged_dim() + self.env.force_dim()
    }
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    fn reset(&mut self) -> Observations {
        self.env.reset();
        self.observations()
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        self.try_step(actions)
            .unwrap_or_else(|e| panic!("stage 2 hierarchy step failed: {e}"))
    }
    fn try_step(&mut self, actions: &[f32]) -> Result<StepResult, String> {
        self.env.step(actions).map_err(|e| e.to_string())?;
        let obs = self.observations();
        let out = self.env.last();
        Ok(StepResult {
            obs,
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
                    end: e.end.name(),
                    reward_terms: e.reward_terms.clone(),
                })
                .collect(),
        })
    }
    fn reward_term_names(&self) -> Vec<String> {
        self.env
            .reward_names()
            .iter()
            .map(|n| n.to_string())
            .collect()
    }
}

/// The deployed expert: the force head F̂ on the HL observation, and the student actor on the HL
/// observation with F̂'s estimate appended.
pub(crate) struct DeployedExpert {
    /// F̂: HL observation → `[F_L, F_R]/30 N`.
    pub force_head: DeterministicPolicy,
    /// The student's mean action.
    pub actor: DeterministicPolicy,
}

impl DeployedExpert {
    /// `(actions, force estimate /30 N)` for HL observations `[n, obs_dim]`.
    pub(crate) fn act(&mut self, obs: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let est = self.force_head.act(obs)?;
        let n = obs.len() / self.force_head.obs_dim();
        let actions = self.actor.act(&with_estimate(obs, &est, n))?;
        Ok((actions, est))
    }
}

/// Saves a burn module's parameters atomically.
fn save_module<M: Module>(module: &M, path: &Path) -> Result<()> {
    let bytes = module
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serialising {}: {e:?}", path.display()))?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// Loads parameters saved by [`save_module`] into `template`.
fn load_module<M: Module>(template: M, path: &Path, what: &str) -> Result<M> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{} is not a parameter file: {e:?}", path.display()))?;
    template
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("{} does not fit the {what}: {e}", path.display()))
}

/// The force head of `cfg` (HL obs → 6, or 10 for a root policy) with the parameters in `path`.
pub(crate) fn load_force_head(cfg: &Stage2Config, obs_dim: usize, path: &Path) -> Result<Mlp> {
    let device = train_device(&cfg.force_head.device)?;
    let mut rng = rng_from_seed(0, 0);
    let template = Mlp::new(
        obs_dim,
        &cfg.force_head.aux_hidden,
        cfg.hier.force_dim(),
        &mut rng,
        &device,
    );
    load_module(template, path, "force head")
}

/// The student of `cfg` (HL obs + estimate → HL action, critic on the teacher view) from `path`.
pub(crate) fn load_student_policy(
    cfg: &Stage2Config,
    obs_dim: usize,
    critic_dim: usize,
    path: &Path,
) -> Result<ActorCritic> {
    let device = train_device(&cfg.distill.device)?;
    let mut rng = rng_from_seed(0, 0);
    let template = ActorCritic::new(
        &cfg.student,
        obs_dim + cfg.hier.force_dim(),
        critic_dim,
        cfg.hier.action_dim(),
        &mut rng,
        &device,
    );
    load_module(template, path, "student network")
}

/// The deployed expert in `dir` (`force_head.bpk`, `student.policy`, `config.toml`).
pub(crate) fn load_deployed(
    dir: &Path,
    obs_dim: usize,
    critic_dim: usize,
) -> Result<DeployedExpert> {
    let cfg_path = dir.join("config.toml");
    anyhow::ensure!(
        cfg_path.exists(),
        "no Stage-2 config.toml in {} (the folder `ceer train stage2 --out` wrote)",
        dir.display()
    );
    let cfg: Stage2Config = load(Some(&cfg_path), &[])?;
    for f in ["force_head.bpk", "student.policy"] {
        anyhow::ensure!(
            dir.join(f).exists(),
            "no {f} in {} (run `ceer train stage2 --phase student` first)",
            dir.display()
        );
    }
    let head = load_force_head(&cfg, obs_dim, &dir.join("force_head.bpk"))?;
    let student = load_student_policy(&cfg, obs_dim, critic_dim, &dir.join("student.policy"))?;
    Ok(DeployedExpert {
        force_head: DeterministicPolicy::from_mlp(mlp_from_burn(&head.valid()), None)?,
        actor: DeterministicPolicy::new(&student.valid(), None)?,
    })
}

/// Restores a distillation checkpoint (`force_head.ckpt`, `student.ckpt`): the student, its
/// optimiser, the aggregation window and the random streams continue where they stopped (the
/// hierarchy's environments restart: they have no snapshot).
fn restore_distiller<E: ceer_learn::VecEnv>(d: &mut Distiller<E>, ckpt: &Path) -> Result<()> {
    let bytes = std::fs::read(ckpt).with_context(|| format!("reading {}", ckpt.display()))?;
    d.restore(&bytes, ckpt)?;
    Ok(())
}

/// Progress of the student phase (what `--resume` continues).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct StudentProgress {
    force_head: usize,
    student: usize,
}

/// The shorthand flags as `--set` overrides, before the explicit ones.
fn flag_overrides(args: &Stage2Args) -> Vec<String> {
    let mut sets = vec![format!("hier.expert=\"{}\"", args.expert)];
    if let Some(n) = args.num_envs {
        sets.push(format!("num_envs={n}"));
    }
    if let Some(seed) = args.seed {
        for key in [
            "seed",
            "teacher.runner.seed",
            "force_head.seed",
            "distill.seed",
        ] {
            sets.push(format!("{key}={seed}"));
        }
    }
    if let Some(it) = args.iterations {
        for phase in ["teacher", "force_head", "student"] {
            sets.push(format!("iterations.{phase}={it}"));
        }
    }
    if let Some(b) = &args.backbone {
        sets.push(format!("backbone=\"{}\"", b.display()));
    }
    sets.extend(args.overrides.set.iter().cloned());
    sets
}

/// Runs `ceer train stage2`.
pub fn run(args: Stage2Args) -> Result<()> {
    init_threads(args.threads);
    tune_allocator();
    super::interrupt::install();
    if !ceer_env::root::is_root_policy(&args.expert) {
        ceer_env::compliance::ExpertSpec::named(&args.expert).map_err(|e| {
            anyhow::anyhow!(
                "--expert: {e}, or a root policy: {}",
                ceer_env::root::ROOT_POLICY_NAMES.join(", ")
            )
        })?;
    }
    let cfg: Stage2Config = load(args.config.as_deref(), &flag_overrides(&args))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/stage2").join(&cfg.hier.expert));
    if args.resume {
        anyhow::ensure!(
            out.join("teacher.ckpt").exists(),
            "--resume: no teacher.ckpt in {} to resume (drop --resume to start afresh)",
            out.display()
        );
    }
    let backbone = load_backbone(&backbone_path(args.backbone.as_deref(), &cfg.backbone)?)?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&out.join("config.toml"), to_toml(&cfg)?.as_bytes())?;
    let run = Stage2Run {
        cfg: &cfg,
        backbone: &backbone,
        out: &out,
        resume: args.resume,
    };
    if matches!(args.phase, Phase::Teacher | Phase::All) {
        run.teacher()?;
    }
    if matches!(args.phase, Phase::Student | Phase::All) {
        run.student()?;
    }
    Ok(())
}

/// One `train stage2` invocation.
struct Stage2Run<'a> {
    cfg: &'a Stage2Config,
    backbone: &'a Backbone,
    out: &'a Path,
    resume: bool,
}

impl Stage2Run<'_> {
    fn env(&self, view: HlView, seed_offset: u64) -> Result<HierVecEnv> {
        let c = self.cfg;
        let hier = build_hier(
            self.backbone,
            &c.hier,
            c.num_envs,
            c.seed.wrapping_add(seed_offset),
            c.backend,
        )?;
        Ok(HierVecEnv::new(hier, view))
    }

    fn teacher_runner(&self, resume: bool) -> Result<Runner<HierVecEnv>> {
        let env = self.env(HlView::Teacher, 0)?;
        let ckpt = self.out.join("teacher.ckpt");
        Ok(if resume {
            Runner::resume_with_config(env, Some(self.cfg.teacher.clone()), &ckpt)
                .with_context(|| format!("resuming {}", ckpt.display()))?
        } else {
            Runner::new(env, self.cfg.teacher.clone())?
        })
    }

    fn teacher(&self) -> Result<()> {
        let ckpt = self.out.join("teacher.ckpt");
        let mut runner = self.teacher_runner(self.resume && ckpt.exists())?;
        let total = self.cfg.iterations.teacher;
        let left = total.saturating_sub(runner.iteration);
        eprintln!(
            "stage2 {} teacher: {} iterations done, {left} to go, {} envs, HL obs {} + privileged {} + force {}",
            self.cfg.hier.expert,
            runner.iteration,
            runner.env.num_envs(),
            runner.env.env.obs_dim(),
            runner.env.env.privileged_dim(),
            runner.env.env.force_dim()
        );
        let progress = Progress::new(total as u64, runner.iteration as u64, false);
        let start = Instant::now();
        let every = runner.cfg.runner.save_interval.max(1);
        let metrics = self.out.join("teacher_metrics.csv");
        let tb = self.out.join("tensorboard").join("teacher");
        for _ in 0..left {
            let m = runner.iterate()?;
            let logging_start = Instant::now();
            progress.update(&m);
            let stats = runner.env.env.stats();
            eprintln!(
                "stage2 teacher it {}: {} env steps, {:.0} env steps/s, return {}, episode length {}, kl {:.4}, std {:.3}, hand targets outside the box {:.2} %",
                m.iteration,
                m.env_steps,
                m.steps_per_s,
                m.mean_return.map_or("-".into(), |r| format!("{r:.3}")),
                m.mean_episode_length
                    .map_or("-".into(), |l| format!("{l:.1}")),
                m.kl,
                m.action_std,
                100.0 * stats.hand_targets_outside_box as f64 / stats.hand_targets.max(1) as f64
            );
            let interrupted = super::interrupt::requested();
            if interrupted || runner.iteration.is_multiple_of(every) {
                runner.save_checkpoint(&ckpt)?;
                runner.add_logging_time(logging_start.elapsed().as_secs_f64());
                write_metrics(&metrics, &tb, &runner.history)?;
            }
            if interrupted {
                progress.finish();
                return Err(super::interrupt::stopped(
                    "stage2 teacher",
                    runner.iteration,
                    &ckpt,
                ));
            }
        }
        progress.finish();
        runner.save_checkpoint(&ckpt)?;
        write_metrics(&metrics, &tb, &runner.history)?;
        plot_curves(
            &self.out.join("teacher_curve.png"),
            &format!(
                "Stage 2 {} teacher: mean episode return",
                self.cfg.hier.expert
            ),
            &[Curve::from_history("teacher", &runner.history)],
            None,
        )?;
        eprintln!(
            "stage2 teacher: {} env steps, {:.1} s this session, checkpoint {}",
            runner.env_steps,
            start.elapsed().as_secs_f64(),
            ckpt.display()
        );
        Ok(())
    }

    fn progress(&self) -> StudentProgress {
        let path = self.out.join("student_progress.json");
        if !self.resume {
            return StudentProgress::default();
        }
        std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    fn save_progress(&self, p: &StudentProgress) -> Result<()> {
        write_atomic(
            &self.out.join("student_progress.json"),
            serde_json::to_string(p)?.as_bytes(),
        )?;
        Ok(())
    }

    fn student(&self) -> Result<()> {
        let ckpt = self.out.join("teacher.ckpt");
        anyhow::ensure!(
            ckpt.exists(),
            "no teacher checkpoint at {} (run --phase teacher first)",
            ckpt.display()
        );
        let teacher = self.teacher_runner(true)?;
        let mut progress = self.progress();
        let head = self.force_head(&teacher, &mut progress)?;
        self.distill(&teacher, head, &mut progress)
    }

    /// The force head: the auxiliary head of a DAgger run whose student sees the HL observation.
    fn force_head(
        &self,
        teacher: &Runner<HierVecEnv>,
        progress: &mut StudentProgress,
    ) -> Result<Mlp> {
        let c = self.cfg;
        let env = self.env(HlView::Student(None), 1)?;
        let obs_dim = env.obs_dim();
        let mut dcfg = c.force_head.clone();
        dcfg.aux_target_indices = env.force_indices();
        let path = self.out.join("force_head.bpk");
        let mut d = Distiller::new(
            env,
            &teacher.ppo.model,
            teacher.obs_norm.clone(),
            &c.student,
            dcfg,
        )?;
        let ckpt = self.out.join("force_head.ckpt");
        if self.resume && ckpt.exists() && progress.force_head > 0 {
            // The whole distillation state (head, optimiser, data window, random streams).
            restore_distiller(&mut d, &ckpt)?;
            progress.force_head = d.iteration();
        } else if self.resume && path.exists() && progress.force_head > 0 {
            // A head saved before distillation checkpoints existed: its weights only.
            d.student.aux = Some(load_force_head(c, obs_dim, &path)?);
        } else {
            progress.force_head = 0;
        }
        let mut csv = read_or_header(
            &self.out.join("force_head_metrics.csv"),
            "iteration,action_mse,force_mse,force_head_rmse_n,mean_return,skipped_updates\n",
            self.resume && progress.force_head > 0,
        );
        while progress.force_head < c.iterations.force_head {
            let start = Instant::now();
            let m = d.iterate()?;
            progress.force_head += 1;
            let rmse = m.aux_loss.sqrt() * ceer_env::hier::FORCE_OBS_SCALE_N;
            let ret = m.mean_return.map_or(String::new(), |r| format!("{r:.4}"));
            let steps = c.num_envs * c.force_head.num_steps_per_env;
            eprintln!(
                "stage2 force head it {}: force rmse {rmse:.2} N, action mse {:.4}, return {ret}, {:.0} env steps/s",
                progress.force_head,
                m.action_loss,
                steps as f64 / start.elapsed().as_secs_f64()
            );
            csv.push_str(&format!(
                "{},{},{},{rmse},{ret},{}\n",
                progress.force_head, m.action_loss, m.aux_loss, m.skipped_updates
            ));
            let aux = d
                .student
                .aux
                .as_ref()
                .expect("the force-head run has an auxiliary head");
            save_module(aux, &self.out.join("force_head.bpk"))?;
            write_atomic(&ckpt, &d.checkpoint_bytes()?)?;
            write_atomic(&self.out.join("force_head_metrics.csv"), csv.as_bytes())?;
            self.save_progress(progress)?;
        }
        match d.student.aux.take() {
            Some(head) => {
                save_module(&head, &path)?;
                Ok(head)
            }
            None => unreachable!("the force-head run has an auxiliary head"),
        }
    }

    /// DAgger into the student on the HL observation + the (fixed) force head's estimate.
    fn distill(
        &self,
        teacher: &Runner<HierVecEnv>,
        head: Mlp,
        progress: &mut StudentProgress,
    ) -> Result<()> {
        let c = self.cfg;
        let estimator = DeterministicPolicy::from_mlp(mlp_from_burn(&head.valid()), None)?;
        let env = self.env(HlView::Student(Some(estimator)), 2)?;
        let (obs_dim, critic_dim) = (env.env.obs_dim(), env.critic_obs_dim());
        let path = self.out.join("student.policy");
        let mut d = Distiller::new(
            env,
            &teacher.ppo.model,
            teacher.obs_norm.clone(),
            &c.student,
            c.distill.clone(),
        )?;
        let ckpt = self.out.join("student.ckpt");
        if self.resume && ckpt.exists() && progress.student > 0 {
            restore_distiller(&mut d, &ckpt)?;
            progress.student = d.iteration();
        } else if self.resume && path.exists() && progress.student > 0 {
            // A student saved before distillation checkpoints existed: its weights only.
            d.student.policy = load_student_policy(c, obs_dim, critic_dim, &path)?;
        } else {
            progress.student = 0;
        }
        let mut csv = read_or_header(
            &self.out.join("student_metrics.csv"),
            "iteration,action_mse,mean_return,skipped_updates\n",
            self.resume && progress.student > 0,
        );
        while progress.student < c.iterations.student {
            let m = d.iterate()?;
            progress.student += 1;
            let ret = m.mean_return.map_or(String::new(), |r| format!("{r:.4}"));
            eprintln!(
                "stage2 student it {}: action mse {:.5}, return {ret}",
                progress.student, m.action_loss
            );
            csv.push_str(&format!(
                "{},{},{ret},{}\n",
                progress.student, m.action_loss, m.skipped_updates
            ));
            save_module(&d.student.policy, &path)?;
            write_atomic(&ckpt, &d.checkpoint_bytes()?)?;
            write_atomic(&self.out.join("student_metrics.csv"), csv.as_bytes())?;
            self.save_progress(progress)?;
        }
        save_module(&d.student.policy, &path)?;
        eprintln!(
            "stage2 student: deployed expert = {} + {}",
            self.out.join("force_head.bpk").display(),
            path.display()
        );
        Ok(())
    }
}

/// The CSV so far when continuing (`keep`), else just its header.
fn read_or_header(path: &Path, header: &str, keep: bool) -> String {
    if keep && let Ok(text) = std::fs::read_to_string(path) {
        return text;
    }
    header.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tiny run: teacher (1 PPO iteration), force head and student (DAgger); the deployed
    /// expert loaded from the files is exactly F̂ + the distilled actor in memory, and the student
    /// moved towards the teacher's labels it was trained on.
    #[test]
    fn deployed_expert_is_force_head_plus_distilled_actor() {
        let dir = std::env::temp_dir().join(format!("ceer-stage2-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let sets = [
            "num_envs=8",
            "iterations.teacher=1",
            "iterations.force_head=2",
            "iterations.student=3",
        ]
        .map(String::from);
        let cfg: Stage2Config = load(None, &sets).unwrap();
        let backbone = load_backbone(&backbone_path(None, &cfg.backbone).unwrap()).unwrap();
        write_atomic(&dir.join("config.toml"), to_toml(&cfg).unwrap().as_bytes()).unwrap();
        let run = Stage2Run {
            cfg: &cfg,
            backbone: &backbone,
            out: &dir,
            resume: false,
        };
        run.teacher().unwrap();
        run.student().unwrap();
        let csv = std::fs::read_to_string(dir.join("student_metrics.csv")).unwrap();
        let mse: Vec<f64> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
            .collect();
        assert_eq!(mse.len(), 3);
        assert!(mse[2] < mse[0], "the student learns its labels: {mse:?}");

        let mut env = run.env(HlView::Student(None), 5).unwrap();
        let (o, c) = (env.env.obs_dim(), env.critic_obs_dim());
        let obs = env.reset().obs;
        let mut deployed = load_deployed(&dir, o, c).unwrap();
        let (actions, est) = deployed.act(&obs).unwrap();
        // The same networks, composed by hand from the saved files.
        let head = load_force_head(&cfg, o, &dir.join("force_head.bpk")).unwrap();
        let mut head = DeterministicPolicy::from_mlp(mlp_from_burn(&head.valid()), None).unwrap();
        let student = load_student_policy(&cfg, o, c, &dir.join("student.policy")).unwrap();
        let mut actor = DeterministicPolicy::new(&student.valid(), None).unwrap();
        let est2 = head.act(&obs).unwrap();
        assert_eq!(est, est2);
        assert_eq!(actions, actor.act(&with_estimate(&obs, &est2, 8)).unwrap());
        assert_eq!(actions.len(), 8 * 6);
        assert!(actions.iter().all(|a| a.is_finite()));
        std::fs::remove_dir_all(&dir).ok();
    }
}
