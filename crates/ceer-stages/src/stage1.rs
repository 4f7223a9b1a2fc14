//! Stage 1 (`ceer train stage1`): the stiff low-level whole-body tracker over the EE–root command interface,
//! trained in three resumable phases as in the paper (after GentleHumanoid):
//!
//! 1. **teacher** — PPO whose actor and critic both see the privileged observation (true external
//!    forces, base velocity, friction, payload, contacts) under the force curriculum;
//! 2. **student** — DAgger distillation of the teacher into a policy on the proprioceptive history,
//!    with an auxiliary head that estimates the external forces;
//! 3. **finetune** — PPO on the student with the privileged (asymmetric) critic.
//!
//! Each phase writes its checkpoint under the output folder (`teacher.ckpt`, `student.bpk`,
//! `finetune.ckpt`), a metrics CSV and a curve, and a resumed run continues a phase from its file.
//!
//! The config has one source of defaults: `experiments/stage1/default.toml`, embedded at build
//! time; `--config`, the shorthand flags (`--num-envs`, …) and `--set` merge over it (see
//! [`crate::config`]), and the run records the result as `config.toml`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Tensor, TensorData};
use ceer_env::env::{EnvConfig, EpisodeEnd, G1Env};
use ceer_env::terms::ObsTerm;
use ceer_learn::checkpoint::{write_atomic, write_rotating};
use ceer_learn::collective::{Collective, Distributed, env_slice};
use ceer_learn::config::PolicyConfig;
use ceer_learn::device::train_device;
use ceer_learn::distill::{DistillConfig, Distiller};
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::normalizer::RunningNorm;
use ceer_learn::policy::ActorCritic;
use ceer_learn::random::rng_from_seed;
use ceer_learn::runner::PinnedFeatures;
use ceer_learn::{DeterministicPolicy, Runner, TrainConfig, VecEnv};
use serde::{Deserialize, Serialize};

use crate::adapter::{ActorView, G1VecEnv};
use crate::backend::{PhysicsBackend, install};
use crate::config::{Layered, load, to_toml};

/// Which phase(s) to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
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

/// Iterations of each phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Iterations {
    /// Teacher PPO iterations.
    pub teacher: usize,
    /// Distillation iterations.
    pub student: usize,
    /// Fine-tuning iterations.
    pub finetune: usize,
}

/// The whole Stage-1 configuration; its defaults are `experiments/stage1/default.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// First teacher iteration with the training pushes on (when `env.perturb`); before it the
    /// teacher learns without them. Walking emerges on the deployed gains only without pushes
    /// (issue 12's probes N–Q never stepped), and a walker then learns to take them.
    pub push_start_iteration: usize,
    /// Adaptive force curriculum for the teacher, in place of the linear one: the scale starts at
    /// `curriculum_start` and, after each iteration with the pushes on, rises by
    /// `curriculum_step` when the mean episode length is at least `curriculum_raise_at` of the
    /// episode's maximum, and falls by it below `curriculum_lower_at` (the scale is part of the
    /// environments' state, so an exact resume keeps it).
    pub curriculum_adaptive: bool,
    /// See `curriculum_adaptive`.
    pub curriculum_step: f64,
    /// See `curriculum_adaptive`.
    pub curriculum_raise_at: f64,
    /// See `curriculum_adaptive`.
    pub curriculum_lower_at: f64,
    /// Fine-tuning iterations that train only the (fresh) critic before the actor moves.
    pub critic_warmup_iterations: usize,
    /// Action noise σ at the start of fine-tuning.
    pub finetune_noise_std: f64,
    /// Physics backend of the environments (`cpu` or `wgpu`).
    pub backend: PhysicsBackend,
    /// Numbered checkpoint copies (`teacher-000350.ckpt`, …) kept beside each PPO phase's
    /// checkpoint, newest first; 0 keeps only the latest.
    pub keep_checkpoints: usize,
    /// With a value > 0: the privileged external-force features (teacher actor and critic,
    /// fine-tuning critic) are normalised as mean 0 and this standard deviation (N) instead of
    /// by their running statistics. They are zero in every push-free step (phase 1, the rest
    /// between pushes, the `zero_force_prob` episodes), so a running estimate starts near zero
    /// and drifts all run long (issue 12, session 14); a fixed physical scale does not.
    pub force_obs_std_n: f64,
    /// Privileged inputs the teacher's actor is weaned off (its critic keeps them), in groups
    /// with their own schedules; absent in configs written before it existed.
    #[serde(default)]
    pub teacher_hidden: Vec<TeacherHidden>,
}

/// A group of privileged terms faded out of the teacher's actor, so that its student (which cannot
/// measure them) can imitate it: the actor normaliser's gain on their features falls linearly
/// from 1 at teacher iteration `start_iteration` to 0 at `start_iteration + fade_iterations`
/// and stays 0 ([`ceer_learn::normalizer::RunningNorm::set_gain`]). The gain lives in the
/// checkpoint's normaliser, so evaluation, distillation and export see the same teacher. Why
/// (issue 12, session 15): a teacher that leans on the base's linear velocity falls in every
/// episode without it, and no student with 5 or 15 frames of proprioception recovers it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherHidden {
    /// Terms of the privileged observation (`env.obs.critic`) to fade out.
    pub terms: Vec<ObsTerm>,
    /// Teacher iteration at which the fade starts.
    pub start_iteration: usize,
    /// Iterations from gain 1 to gain 0 (0: hidden at once).
    pub fade_iterations: usize,
}

impl TeacherHidden {
    /// The actor's gain on the hidden features after `iteration` completed teacher iterations.
    pub fn gain(&self, iteration: usize) -> f64 {
        if iteration < self.start_iteration {
            return 1.0;
        }
        if self.fade_iterations == 0 {
            return 0.0;
        }
        let done = (iteration - self.start_iteration) as f64;
        (1.0 - done / self.fade_iterations as f64).clamp(0.0, 1.0)
    }
}

/// The committed default config, compiled in.
pub const DEFAULT_TOML: &str = include_str!("../../../experiments/stage1/default.toml");

impl Layered for Stage1Config {
    const NAME: &'static str = "stage1";
    const DERIVED: &'static [(&'static str, &'static str)] = &[
        ("teacher.runner.num_envs", "env.num_envs"),
        ("finetune.runner.num_envs", "env.num_envs"),
        ("finetune.policy", "student"),
    ];

    fn default_toml() -> Result<String> {
        Ok(DEFAULT_TOML.to_string())
    }

    /// The trainers run on `env.num_envs` environments, and fine-tuning trains the student's
    /// network. The distilled student learned on raw observations (the distiller normalises
    /// only the teacher's inputs); a fresh normaliser in fine-tuning would shift every input it
    /// knows, so fine-tuning never normalises.
    fn derive(&mut self) {
        self.teacher.runner.num_envs = self.env.num_envs;
        self.finetune.runner.num_envs = self.env.num_envs;
        self.finetune.policy = self.student.clone();
        self.finetune.policy.obs_normalization = false;
    }

    fn validate(&self) -> Result<()> {
        self.check()
            .map_err(|e| anyhow::anyhow!("invalid config: {e}"))
    }
}

impl Stage1Config {
    /// Checks every value against its range, naming the dotted key.
    fn check(&self) -> std::result::Result<(), ceer_learn::config::FieldError> {
        use ceer_learn::config::{FieldError, require};
        self.env
            .validate()
            .map_err(|e| FieldError::new(format!("env.{}", e.key), e.message))?;
        require(
            self.student_history >= 1,
            "student_history",
            format!("must be ≥ 1, got {}", self.student_history),
        )?;
        self.teacher.check().map_err(|e| e.under("teacher"))?;
        self.student.check().map_err(|e| e.under("student"))?;
        self.distill.check().map_err(|e| e.under("distill"))?;
        let batch = self.env.num_envs * self.distill.num_steps_per_env;
        require(
            batch >= self.distill.num_mini_batches,
            "distill.num_mini_batches",
            format!(
                "{} minibatches exceed the batch of {batch} samples (env.num_envs × \
                 distill.num_steps_per_env)",
                self.distill.num_mini_batches
            ),
        )?;
        self.finetune.check().map_err(|e| e.under("finetune"))?;
        for (i, group) in self.teacher_hidden.iter().enumerate() {
            for term in &group.terms {
                require(
                    self.env.obs.critic.contains(term),
                    &format!("teacher_hidden[{i}].terms"),
                    format!("{term:?} is not in the privileged observation (env.obs.critic)"),
                )?;
            }
        }
        require(
            (0.0..=1.0).contains(&self.curriculum_start),
            "curriculum_start",
            format!("must be in [0, 1], got {}", self.curriculum_start),
        )?;
        require(
            (0.0..=1.0).contains(&self.curriculum_step),
            "curriculum_step",
            format!("must be in [0, 1], got {}", self.curriculum_step),
        )?;
        require(
            (0.0..=1.0).contains(&self.curriculum_lower_at)
                && self.curriculum_lower_at <= self.curriculum_raise_at
                && self.curriculum_raise_at <= 1.0,
            "curriculum_raise_at",
            format!(
                "needs 0 ≤ curriculum_lower_at ({}) ≤ curriculum_raise_at ({}) ≤ 1",
                self.curriculum_lower_at, self.curriculum_raise_at
            ),
        )?;
        require(
            self.finetune_noise_std > 0.0 && self.finetune_noise_std.is_finite(),
            "finetune_noise_std",
            format!("must be > 0, got {}", self.finetune_noise_std),
        )
    }
}

/// The config of a finished run (`path`, its `config.toml`) with `sets` merged over it.
pub fn load_stage1_config(path: &Path, sets: &[String]) -> Result<Stage1Config> {
    load(Some(path), sets)
}

/// The student's environments (proprioceptive actor observation) for `cfg`.
pub fn student_env(cfg: &Stage1Config) -> Result<G1VecEnv> {
    make_env(cfg, ActorView::Proprioceptive, 2)
}

/// The teacher's environments (privileged actor observation) for `cfg`.
pub fn teacher_env(cfg: &Stage1Config) -> Result<G1VecEnv> {
    make_env(cfg, ActorView::Privileged, 0)
}

fn make_env(cfg: &Stage1Config, view: ActorView, seed_offset: u64) -> Result<G1VecEnv> {
    let mut env_cfg = cfg.env.clone();
    env_cfg.seed = env_cfg.seed.wrapping_add(seed_offset);
    if view == ActorView::Proprioceptive {
        env_cfg.obs.history = cfg.student_history;
    }
    let mut env = G1Env::new(env_cfg).context("building the G1 environments")?;
    install(&mut env, cfg.backend).context("choosing the physics backend")?;
    Ok(G1VecEnv::new(env, view))
}

/// Loads a student as a deterministic policy: a fine-tuning checkpoint (`*.ckpt`, with its
/// normaliser) or a distilled student's parameters (`student.policy`, with the normaliser of
/// `student.norm.json` beside it when it was distilled with `distill.normalize_student`, raw
/// observations otherwise).
pub fn load_student(checkpoint: &Path, cfg: &Stage1Config) -> Result<DeterministicPolicy> {
    let mut small = cfg.clone();
    small.env.num_envs = cfg.finetune.runner.num_envs;
    let env = student_env(&small)?;
    let (model, norm) = if checkpoint.extension().is_some_and(|e| e == "policy") {
        (
            load_policy(cfg, &env, checkpoint)?,
            load_student_norm(checkpoint)?,
        )
    } else {
        let runner = Runner::resume_with_config(env, Some(cfg.finetune.clone()), checkpoint)
            .with_context(|| format!("loading {}", checkpoint.display()))?;
        (runner.ppo.model.clone(), runner.obs_norm.clone())
    };
    DeterministicPolicy::new(&model, norm)
        .with_context(|| format!("the student in {}", checkpoint.display()))
}

/// The evaluated policy's environment settings (its proprioceptive history) from the Stage-1
/// config, without the training-only tracking termination (evaluations count falls).
pub fn policy_env_config(cfg: &Stage1Config, history: usize) -> EnvConfig {
    let mut env = cfg.env.clone();
    env.obs.history = history;
    env.terminations.hand_error_m = 0.0;
    env.terminations.root_error_m = 0.0;
    env
}

/// How one `train stage1` invocation runs: which phases, where, and whether it continues or
/// replaces an earlier run.
#[derive(Clone, Debug)]
pub struct Stage1Run {
    /// Phase(s) to run.
    pub phase: Phase,
    /// Output folder.
    pub out: PathBuf,
    /// Continue the phase(s) from the checkpoints in `out` (an error if there are none).
    pub resume: bool,
    /// Replace an earlier run's outputs in `out`.
    pub overwrite: bool,
}

/// Runs the Stage-1 pipeline `args.phase` of `cfg` (the caller has set up threads and the
/// interrupt handler: [`crate::interrupt::install`]).
pub fn run(cfg: &Stage1Config, args: &Stage1Run) -> Result<()> {
    let phases: &[Phase] = match args.phase {
        Phase::All => &[Phase::Teacher, Phase::Student, Phase::Finetune],
        Phase::Teacher => &[Phase::Teacher],
        Phase::Student => &[Phase::Student],
        Phase::Finetune => &[Phase::Finetune],
    };
    if args.resume {
        check_resume(cfg, &args.out, phases)?;
    } else if !args.overwrite {
        check_no_outputs(&args.out, phases)?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    write_run_config(&args.out.join("config.toml"), &to_toml(cfg)?, args)?;
    for phase in phases {
        match phase {
            Phase::Teacher => teacher(cfg, args)?,
            Phase::Student => student(cfg, args)?,
            Phase::Finetune => finetune(cfg, args)?,
            Phase::All => unreachable!(),
        }
    }
    Ok(())
}

/// The files a phase writes (besides `config.toml` and TensorBoard logs).
fn phase_outputs(phase: Phase) -> &'static [&'static str] {
    match phase {
        Phase::Teacher => &["teacher.ckpt", "teacher_metrics.csv"],
        Phase::Student => &["student.policy", "student.ckpt", "student_metrics.csv"],
        Phase::Finetune | Phase::All => {
            &["finetune.ckpt", "finetune.policy", "finetune_metrics.csv"]
        }
    }
}

/// Without `--resume` or `--overwrite`: the phases about to run must not find an earlier run's
/// outputs in `out` (a fresh run would silently replace them).
fn check_no_outputs(out: &Path, phases: &[Phase]) -> Result<()> {
    let found: Vec<String> = phases
        .iter()
        .flat_map(|p| phase_outputs(*p))
        .map(|f| out.join(f))
        .filter(|p| p.exists())
        .map(|p| p.display().to_string())
        .collect();
    anyhow::ensure!(
        found.is_empty(),
        "{} already holds an earlier run's output ({}): pass --resume to continue that run, \
         --overwrite to replace it, or choose another --out",
        out.display(),
        found.join(", ")
    );
    Ok(())
}

/// Writes the run's effective config. An existing `config.toml` with the same text is left as it
/// is; a different one (a resumed run with changed settings, or the next phase run with its own)
/// is kept as `config.before-N.toml`, unless `--overwrite` replaces it, so that the settings
/// every part of a run was trained with survive.
fn write_run_config(path: &Path, text: &str, args: &Stage1Run) -> Result<()> {
    match std::fs::read_to_string(path) {
        Ok(old) if old == text => return Ok(()),
        Ok(_) if !args.overwrite => {
            let archive = (1..)
                .map(|n| path.with_file_name(format!("config.before-{n}.toml")))
                .find(|p| !p.exists())
                .expect("an unused name");
            std::fs::rename(path, &archive)
                .with_context(|| format!("keeping {} as {}", path.display(), archive.display()))?;
            eprintln!(
                "stage1: the config differs from {}; the old one is kept as {}",
                path.display(),
                archive.display()
            );
        }
        _ => {}
    }
    Ok(write_atomic(path, text.as_bytes())?)
}

/// The file a phase resumes from.
fn resume_file(phase: Phase) -> &'static str {
    match phase {
        Phase::Teacher => "teacher.ckpt",
        Phase::Student => "student.policy",
        Phase::Finetune | Phase::All => "finetune.ckpt",
    }
}

/// Before anything is written: `--resume` needs the checkpoints of the phases it continues (for
/// `--phase all`, those of the phases run so far: a non-empty prefix of teacher, student,
/// finetune), and a PPO checkpoint must hold as many environments as this run has.
fn check_resume(cfg: &Stage1Config, out: &Path, phases: &[Phase]) -> Result<()> {
    let present: Vec<bool> = phases
        .iter()
        .map(|p| out.join(resume_file(*p)).exists())
        .collect();
    let prefix = present.iter().take_while(|p| **p).count();
    let files: Vec<&str> = phases.iter().map(|p| resume_file(*p)).collect();
    if prefix == 0 || present[prefix..].iter().any(|p| *p) {
        anyhow::bail!(
            "--resume: {} in {} (phases resume in order; drop --resume to start afresh)",
            if prefix == 0 {
                format!("no checkpoint ({}) to resume", files.join(", "))
            } else {
                format!("{} is missing", files[prefix])
            },
            out.display()
        );
    }
    for phase in &phases[..prefix] {
        if *phase == Phase::Student {
            continue;
        }
        let path = out.join(resume_file(*phase));
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let sections = ceer_learn::checkpoint::Sections::decode(&bytes, &path)?;
        let saved = ceer_learn::checkpoint::read_header(&sections, &path)?
            .config
            .runner
            .num_envs;
        anyhow::ensure!(
            saved == cfg.env.num_envs,
            "--resume: {} was trained with {saved} environments, this run has {} \
             (env.num_envs; resume with --num-envs {saved})",
            path.display(),
            cfg.env.num_envs
        );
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
    pin_force_features(&mut runner, cfg, name == "teacher");
    let ckpt = out.join(format!("{name}.ckpt"));
    let left = iterations.saturating_sub(runner.iteration);
    // In a data-parallel run rank 0 alone logs and writes.
    let writer = runner
        .dist
        .as_ref()
        .is_none_or(|d| d.collective.rank() == 0);
    if writer {
        eprintln!(
            "stage1 {name}: {} iterations done, {left} to go, {} envs",
            runner.iteration,
            runner.steps_per_iteration() as usize / runner.cfg.ppo.num_steps_per_env
        );
    }
    let progress = Progress::new(iterations as u64, runner.iteration as u64, !writer);
    let start = Instant::now();
    let save_every = runner.cfg.runner.save_interval.max(1);
    let curriculum = (
        cfg.curriculum_start,
        cfg.curriculum_iterations,
        name == "teacher",
    );
    let hidden = if name == "teacher" {
        hidden_indices(cfg, &runner.env.env)?
    } else {
        Vec::new()
    };
    for (group, indices) in cfg.teacher_hidden.iter().zip(&hidden) {
        if writer {
            eprintln!(
                "stage1 teacher: actor gain on {:?} ({} features) {:.3} now, 0 from iteration {}",
                group.terms,
                indices.len(),
                group.gain(runner.iteration),
                group.start_iteration + group.fade_iterations
            );
        }
    }
    for _ in 0..left {
        fade_hidden_inputs(&mut runner, &hidden, &cfg.teacher_hidden);
        if curriculum.2 {
            runner.env.env.cfg.perturb =
                cfg.env.perturb && runner.iteration >= cfg.push_start_iteration;
            if !cfg.curriculum_adaptive {
                let frac = (runner.iteration as f64 / curriculum.1.max(1) as f64).min(1.0);
                runner
                    .env
                    .env
                    .set_curriculum_scale(curriculum.0 + (1.0 - curriculum.0) * frac);
            }
        }
        if name == "finetune" {
            runner.ppo.actor_frozen = runner.iteration < cfg.critic_warmup_iterations;
        }
        if let Some(d) = &runner.dist {
            hang_if_injected(d.collective.rank(), runner.iteration + 1);
        }
        let m = runner.iterate()?;
        if curriculum.2 && cfg.curriculum_adaptive && runner.env.env.cfg.perturb {
            adapt_force_scale(&mut runner.env.env, cfg, m.mean_episode_length);
        }
        let logging_start = Instant::now();
        progress.update(&m);
        if writer && runner.iteration.is_multiple_of(10) {
            // A plain log line too: the progress bar is hidden when stderr is not a terminal.
            let pushes = if runner.env.env.cfg.perturb {
                format!(
                    ", force scale {:.2}",
                    runner.env.env.perturbations.curriculum_scale()
                )
            } else {
                String::new()
            };
            let collective = if runner.dist.is_some() {
                format!(", all-reduce {:.2} s", m.collective_s)
            } else {
                String::new()
            };
            eprintln!(
                "stage1 {name} it {}: {} env steps, {:.0} steps/s (env {:.2} s, inference {:.2} s, update {:.2} s{collective}), return {}, episode length {}, kl {:.4}, lr {:.2e}, std {:.3}{pushes}",
                m.iteration,
                m.env_steps,
                m.steps_per_s,
                m.env_s,
                m.inference_s,
                m.update_s,
                m.mean_return.map_or("-".into(), |r| format!("{r:.3}")),
                m.mean_episode_length
                    .map_or("-".into(), |l| format!("{l:.1}")),
                m.kl,
                m.learning_rate,
                m.action_std
            );
        }
        let interrupted = interrupted_anywhere(runner.dist.as_ref())?;
        if writer && (interrupted || runner.iteration.is_multiple_of(save_every)) {
            runner.save_checkpoint_keeping(&ckpt, cfg.keep_checkpoints)?;
            runner.add_logging_time(logging_start.elapsed().as_secs_f64());
            write_metrics(
                &out.join(format!("{name}_metrics.csv")),
                &out.join("tensorboard").join(name),
                &runner.history,
            )?;
        }
        if interrupted {
            progress.finish();
            return Err(crate::interrupt::stopped(
                &format!("stage1 {name}"),
                runner.iteration,
                &ckpt,
            ));
        }
    }
    progress.finish();
    if !writer {
        return Ok(());
    }
    runner.save_checkpoint_keeping(&ckpt, cfg.keep_checkpoints)?;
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

/// Fault injection for the data-parallel fault tests (`tests/mpi_ranks.rs`): with
/// `CEER_FAULT_HANG=RANK:ITERATION`, that rank stops answering before that iteration, as a
/// hung process would; with `CEER_FAULT_EXIT=RANK:ITERATION` it exits (status 3) there, as a
/// crashed one would.
pub(crate) fn hang_if_injected(rank: usize, iteration: usize) {
    let parse = |name: &str| {
        std::env::var(name).ok().and_then(|spec| {
            let (r, i) = spec.split_once(':')?;
            Some((r.parse::<usize>().ok()?, i.parse::<usize>().ok()?))
        })
    };
    if parse("CEER_FAULT_EXIT") == Some((rank, iteration)) {
        eprintln!("rank {rank}: CEER_FAULT_EXIT: exiting before iteration {iteration}");
        std::process::exit(3);
    }
    if parse("CEER_FAULT_HANG") == Some((rank, iteration)) {
        eprintln!("rank {rank}: CEER_FAULT_HANG: hanging before iteration {iteration}");
        loop {
            std::thread::sleep(std::time::Duration::from_secs(3600));
        }
    }
}

/// Whether an interrupt was requested in this process or, in a data-parallel run, in any rank
/// (so that every rank stops after the same iteration).
pub(crate) fn interrupted_anywhere(dist: Option<&Distributed>) -> Result<bool> {
    let here = crate::interrupt::requested();
    let Some(d) = dist else {
        return Ok(here);
    };
    let mut flag = [f64::from(u8::from(here))];
    d.sum(&mut flag, "the interrupt flag")?;
    Ok(flag[0] > 0.0)
}

/// One step of the adaptive force curriculum ([`Stage1Config::curriculum_adaptive`]) from the
/// iteration's mean episode length (policy steps; none: no episode ended, no change).
pub fn adapt_force_scale(env: &mut G1Env, cfg: &Stage1Config, mean_episode_length: Option<f64>) {
    let Some(length) = mean_episode_length else {
        return;
    };
    let max_steps = env.cfg.terminations.episode_s / env.policy_dt();
    let share = length / max_steps;
    let scale = env.perturbations.curriculum_scale();
    if share >= cfg.curriculum_raise_at {
        env.set_curriculum_scale(scale + cfg.curriculum_step);
    } else if share < cfg.curriculum_lower_at {
        env.set_curriculum_scale(scale - cfg.curriculum_step);
    }
}

/// One phase (teacher, student or finetune) as one rank of a data-parallel run (`mpirun -np N
/// ceer train stage1 --phase P …`, issue 20): this rank steps its slice of the `env.num_envs` global
/// environments (keyed by their global indices), every minibatch's gradient is summed over the
/// ranks, rank 0 alone writes the config, checkpoints and metrics, and every `check_every`
/// iterations the ranks compare a checksum of their weights. A resumed run (under any number
/// of ranks) restarts its environments from a reset.
pub fn run_distributed(
    cfg: &Stage1Config,
    args: &Stage1Run,
    collective: Box<dyn Collective>,
    check_every: usize,
) -> Result<()> {
    anyhow::ensure!(
        matches!(
            args.phase,
            Phase::Teacher | Phase::Student | Phase::Finetune
        ),
        "a data-parallel run trains one phase at a time (--phase teacher, student, then finetune)"
    );
    anyhow::ensure!(
        !cfg.curriculum_adaptive,
        "curriculum_adaptive reads the episode lengths of one process; a data-parallel run \
         needs the scheduled curriculum"
    );
    let (rank, size) = (collective.rank(), collective.size());
    let global = cfg.env.num_envs;
    anyhow::ensure!(
        global >= size,
        "env.num_envs = {global} is fewer than the {size} ranks"
    );
    let slice = env_slice(global, rank, size);
    if args.phase == Phase::Student {
        return student_distributed(cfg, args, collective, check_every);
    }
    if args.phase == Phase::Finetune {
        if rank == 0 {
            eprintln!(
                "stage1 finetune: data-parallel over {size} ranks, {global} environments \
                 (rank 0: {slice:?})"
            );
        }
        let dist = Distributed::new(collective, global, check_every);
        return finetune_on(cfg, args, Some(dist));
    }
    if rank == 0 {
        let phases = [Phase::Teacher];
        if args.resume {
            check_resume(cfg, &args.out, &phases)?;
        } else if !args.overwrite {
            check_no_outputs(&args.out, &phases)?;
        }
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        write_run_config(&args.out.join("config.toml"), &to_toml(cfg)?, args)?;
        eprintln!(
            "stage1 teacher: data-parallel over {size} ranks, {global} environments \
             (rank 0: {slice:?})"
        );
    }
    let mut local = cfg.clone();
    local.env.num_envs = slice.len();
    local.env.first_env = slice.start;
    local.teacher.runner.num_envs = slice.len();
    let env = make_env(&local, ActorView::Privileged, 0)?;
    let dist = Distributed::new(collective, global, check_every);
    let ckpt = args.out.join("teacher.ckpt");
    let runner = if args.resume && ckpt.exists() {
        Runner::resume_distributed(env, local.teacher.clone(), &ckpt, dist)?
    } else {
        let mut runner = Runner::new(env, local.teacher.clone())?;
        runner.set_distributed(dist)?;
        runner
    };
    ppo_phase("teacher", runner, cfg.iterations.teacher, &args.out, &local)
}

fn teacher(cfg: &Stage1Config, args: &Stage1Run) -> Result<()> {
    let mut env = make_env(cfg, ActorView::Privileged, 0)?;
    if cfg.curriculum_adaptive {
        // The starting scale; a resumed run's environment state (if it has one) replaces it.
        env.env.set_curriculum_scale(cfg.curriculum_start);
    }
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
    let mut runner = Runner::resume_with_config(env, Some(cfg.teacher.clone()), &ckpt)?;
    pin_force_features(&mut runner, cfg, true);
    Ok(runner)
}

/// Pins the normalisation of the critic's (and with `actor`, the privileged actor's)
/// external-force features to `cfg.force_obs_std_n`, when it is set.
/// Sets the teacher actor's gain on each `teacher_hidden` group's features (`indices`, one
/// list per group) for its next iteration (a no-op without groups, so a normaliser stays
/// gain-free).
fn fade_hidden_inputs(
    runner: &mut Runner<G1VecEnv>,
    indices: &[Vec<usize>],
    groups: &[TeacherHidden],
) {
    let iteration = runner.iteration;
    if let Some(norm) = runner.obs_norm.as_mut() {
        for (group, idx) in groups.iter().zip(indices) {
            norm.set_gain(idx, group.gain(iteration));
        }
    }
}

/// Indices of each `teacher_hidden` group's terms in the privileged observation (the teacher's
/// actor input), or an error naming a term that is not there.
fn hidden_indices(cfg: &Stage1Config, env: &G1Env) -> Result<Vec<Vec<usize>>> {
    let mut out = Vec::new();
    for (i, group) in cfg.teacher_hidden.iter().enumerate() {
        let mut idx = Vec::new();
        for &term in &group.terms {
            idx.extend(term_indices(cfg, env, term).ok_or_else(|| {
                anyhow::anyhow!(
                    "teacher_hidden[{i}].terms: {term:?} is not in the privileged observation (env.obs.critic)"
                )
            })?);
        }
        out.push(idx);
    }
    Ok(out)
}

fn pin_force_features(runner: &mut Runner<G1VecEnv>, cfg: &Stage1Config, actor: bool) {
    if cfg.force_obs_std_n <= 0.0 {
        return;
    }
    let critic = force_indices(cfg, &runner.env.env);
    runner.pinned = PinnedFeatures {
        actor: if actor { critic.clone() } else { Vec::new() },
        critic,
        std: cfg.force_obs_std_n,
    };
}

/// Indices of observation term `term` inside the privileged observation of `cfg` (the
/// teacher's actor and the critics see it), or an error naming the term if it is absent.
pub fn privileged_term_indices(cfg: &Stage1Config, term: ObsTerm) -> Result<Vec<usize>> {
    let mut small = cfg.clone();
    small.env.num_envs = 1;
    let env = G1Env::new(small.env.clone()).context("building the G1 environment")?;
    if let Some(indices) = term_indices(cfg, &env, term) {
        return Ok(indices);
    }
    anyhow::bail!("observation term {term:?} is not in the privileged observation (env.obs.critic)")
}

/// Indices of the privileged `ExternalForces` term inside the critic observation (the force
/// estimation head's targets); empty without it.
fn force_indices(cfg: &Stage1Config, env: &G1Env) -> Vec<usize> {
    term_indices(cfg, env, ObsTerm::ExternalForces).unwrap_or_default()
}

/// Indices of `term` inside the privileged (critic) observation of `cfg` on `env`'s model.
fn term_indices(cfg: &Stage1Config, env: &G1Env, term: ObsTerm) -> Option<Vec<usize>> {
    let n_pert = env.perturbed_bodies().len();
    let mut start = 0;
    for t in &cfg.env.obs.critic {
        let d = t.dim(&env.model, cfg.env.commands.interface, n_pert);
        if *t == term {
            return Some((start..start + d).collect());
        }
        start += d;
    }
    None
}

/// Saves an actor-critic's parameters atomically.
/// The file beside a student's parameters (`student.policy`) that holds its observation
/// normaliser (`student.norm.json`).
pub fn student_norm_path(policy: &Path) -> PathBuf {
    policy.with_extension("norm.json")
}

/// The normaliser saved beside the student parameters `policy`, if there is one.
pub fn load_student_norm(policy: &Path) -> Result<Option<RunningNorm>> {
    let path = student_norm_path(policy);
    if !path.exists() {
        return Ok(None);
    }
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let norm: RunningNorm = serde_json::from_slice(&bytes)
        .with_context(|| format!("{} is not a student normaliser", path.display()))?;
    Ok(Some(norm))
}

/// Writes (or, without one, removes) the normaliser beside the student parameters `policy`,
/// so that a folder never pairs a student with another run's statistics.
fn save_student_norm(norm: Option<&RunningNorm>, policy: &Path) -> Result<()> {
    let path = student_norm_path(policy);
    match norm {
        Some(n) => write_atomic(&path, &serde_json::to_vec(n)?)?,
        None if path.exists() => std::fs::remove_file(&path)
            .with_context(|| format!("removing the stale {}", path.display()))?,
        None => {}
    }
    Ok(())
}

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
pub fn load_policy(cfg: &Stage1Config, env: &G1VecEnv, path: &Path) -> Result<ActorCritic> {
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

/// The student phase as one rank of a data-parallel run: this rank's slice of the
/// environments, the teacher read from its checkpoint, every minibatch all-reduced
/// ([`Distiller::set_distributed`]); rank 0 alone writes.
fn student_distributed(
    cfg: &Stage1Config,
    args: &Stage1Run,
    collective: Box<dyn Collective>,
    check_every: usize,
) -> Result<()> {
    let (rank, size) = (collective.rank(), collective.size());
    let global = cfg.env.num_envs;
    let slice = env_slice(global, rank, size);
    let ckpt = args.out.join("teacher.ckpt");
    anyhow::ensure!(
        ckpt.exists(),
        "no teacher checkpoint at {} (run --phase teacher first)",
        ckpt.display()
    );
    let sections = ceer_learn::checkpoint::read_sections(&ckpt)?;
    let device = ceer_learn::device::train_device(&cfg.distill.device)?;
    let teacher = ceer_learn::checkpoint::model_from_checkpoint(&sections, &ckpt, &device)?;
    let teacher_norm = ceer_learn::checkpoint::read_header(&sections, &ckpt)?.obs_norm;
    if rank == 0 {
        eprintln!(
            "stage1 student: data-parallel over {size} ranks, {global} environments \
             (rank 0: {slice:?})"
        );
    }
    let mut local = cfg.clone();
    local.env.num_envs = slice.len();
    local.env.first_env = slice.start;
    let env = make_env(&local, ActorView::Proprioceptive, 1)?;
    let dist = Distributed::new(collective, global, check_every);
    student_on(cfg, args, env, &teacher, teacher_norm, Some(dist))
}

fn student(cfg: &Stage1Config, args: &Stage1Run) -> Result<()> {
    let teacher = load_teacher(cfg, &args.out)?;
    let env = make_env(cfg, ActorView::Proprioceptive, 1)?;
    student_on(
        cfg,
        args,
        env,
        &teacher.ppo.model,
        teacher.obs_norm.clone(),
        None,
    )
}

/// The student phase on `env` (all environments, or one rank's slice with `dist`).
fn student_on(
    cfg: &Stage1Config,
    args: &Stage1Run,
    env: G1VecEnv,
    teacher: &ceer_learn::policy::ActorCritic,
    teacher_norm: Option<ceer_learn::normalizer::RunningNorm>,
    dist: Option<Distributed>,
) -> Result<()> {
    let mut dcfg = cfg.distill.clone();
    dcfg.aux_target_indices = force_indices(cfg, &env.env);
    let path = args.out.join("student.policy");
    let ckpt = args.out.join("student.ckpt");
    let weights_only = if args.resume && path.exists() && !ckpt.exists() {
        Some(load_policy(cfg, &env, &path)?)
    } else {
        None
    };
    let mut distiller = Distiller::new(env, teacher, teacher_norm, &cfg.student, dcfg)?;
    if let Some(d) = dist {
        distiller.set_distributed(d)?;
    }
    // In a data-parallel run rank 0 alone logs and writes.
    let writer = distiller
        .dist
        .as_ref()
        .is_none_or(|d| d.collective.rank() == 0);
    let header = student_csv_header();
    let header = header.as_str();
    let mut csv = String::from(header);
    if args.resume && ckpt.exists() {
        // The whole distillation state: the run continues exactly.
        let bytes = std::fs::read(&ckpt).with_context(|| format!("reading {}", ckpt.display()))?;
        distiller.restore(&bytes, &ckpt)?;
        csv = metrics_rows_up_to(
            &args.out.join("student_metrics.csv"),
            header,
            distiller.iteration(),
        );
    } else if let Some(policy) = weights_only {
        // A student saved before distillation checkpoints existed: its weights only (the
        // optimiser and the data window restart).
        distiller.student.policy = policy;
    }
    let steps_per_iteration = cfg.distill.num_steps_per_env * cfg.env.num_envs;
    let save = |d: &Distiller<G1VecEnv>, csv: &str| -> Result<()> {
        save_policy(&d.student.policy, &path)?;
        save_student_norm(d.student_norm.as_ref(), &path)?;
        write_rotating(
            &ckpt,
            d.iteration(),
            &d.checkpoint_bytes()?,
            cfg.keep_checkpoints,
        )?;
        write_atomic(&args.out.join("student_metrics.csv"), csv.as_bytes())?;
        Ok(())
    };
    while distiller.iteration() < cfg.iterations.student {
        let t0 = Instant::now();
        if let Some(d) = &distiller.dist {
            hang_if_injected(d.collective.rank(), distiller.iteration() + 1);
        }
        let m = distiller.iterate()?;
        let secs = t0.elapsed().as_secs_f64();
        let ret = m.mean_return.map_or(String::new(), |r| format!("{r:.4}"));
        let falls = m.fall_fraction.map_or(String::new(), |f| format!("{f:.3}"));
        let length = m
            .mean_episode_length
            .map_or(String::new(), |l| format!("{l:.1}"));
        if writer {
            eprintln!(
                "stage1 student {}: action mse {:.5}, force-head mse {:.5}, return {ret}, length {length}, terminated {falls} of ended episodes, falls {:.3} / root lost {:.3} per 1000 env steps, teacher share {:.2}, {:.0} steps/s",
                m.iteration,
                m.action_loss,
                m.aux_loss,
                ends_per_kstep(&m, EpisodeEnd::Fall),
                ends_per_kstep(&m, EpisodeEnd::RootLost),
                m.teacher_share,
                steps_per_iteration as f64 / secs
            );
        }
        let rate_fields: Vec<String> = EpisodeEnd::ALL
            .iter()
            .map(|end| format!("{:.4}", ends_per_kstep(&m, *end)))
            .collect();
        csv.push_str(&format!(
            "{},{},{},{},{ret},{},{falls},{},{secs:.3},{:.1},{length},{}\n",
            m.iteration,
            m.iteration * steps_per_iteration,
            m.action_loss,
            m.aux_loss,
            m.teacher_share,
            m.skipped_updates,
            steps_per_iteration as f64 / secs,
            rate_fields.join(",")
        ));
        let interrupted = interrupted_anywhere(distiller.dist.as_ref())?;
        if writer && (interrupted || m.iteration.is_multiple_of(10)) {
            save(&distiller, &csv)?;
        }
        if interrupted {
            return Err(crate::interrupt::stopped(
                "stage1 student",
                m.iteration,
                &ckpt,
            ));
        }
    }
    if writer {
        save(&distiller, &csv)?;
        eprintln!("stage1 student: saved {}", path.display());
    }
    Ok(())
}

/// The student metrics CSV's header (with its newline): the losses and shares, then the mean
/// length of the ended episodes and, per end cause of [`EpisodeEnd::ALL`], the episodes that
/// ended by it per 1000 environment steps (`ends_per_kstep/<cause>`).
fn student_csv_header() -> String {
    let mut header = String::from(
        "iteration,env_steps,action_mse,aux_mse,mean_return,teacher_share,fall_fraction,skipped_updates,iteration_s,steps_per_s,mean_episode_length",
    );
    for end in EpisodeEnd::ALL {
        header.push_str(",ends_per_kstep/");
        header.push_str(end.name());
    }
    header.push('\n');
    header
}

/// Episodes of `m`'s rollout that ended by `end`, per 1000 environment steps: a rate that,
/// unlike the share of ended episodes, does not depend on the episodes' age.
fn ends_per_kstep(m: &ceer_learn::distill::DistillMetrics, end: EpisodeEnd) -> f64 {
    let n = m
        .episode_ends
        .iter()
        .find(|(name, _)| name == end.name())
        .map_or(0, |(_, n)| *n);
    1000.0 * n as f64 / m.env_steps.max(1) as f64
}

/// The header and the first `iterations` rows of a metrics CSV written by an earlier part of
/// this run (rows past the checkpoint's iteration are dropped: they will be recomputed).
fn metrics_rows_up_to(path: &Path, header: &str, iterations: usize) -> String {
    let mut out = String::from(header);
    if let Ok(text) = std::fs::read_to_string(path) {
        for line in text.lines().skip(1).take(iterations) {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}

fn finetune(cfg: &Stage1Config, args: &Stage1Run) -> Result<()> {
    finetune_on(cfg, args, None)
}

/// The fine-tuning phase (PPO from the distilled student) on all environments, or as one rank
/// of a data-parallel run with `dist` (its slice of the environments; rank 0 writes).
fn finetune_on(cfg: &Stage1Config, args: &Stage1Run, dist: Option<Distributed>) -> Result<()> {
    let mut local = cfg.clone();
    if let Some(d) = &dist {
        local.env.num_envs = d.envs.len();
        local.env.first_env = d.envs.start;
        local.finetune.runner.num_envs = d.envs.len();
    }
    let env = make_env(&local, ActorView::Proprioceptive, 2)?;
    let ckpt = args.out.join("finetune.ckpt");
    let mut dist = dist;
    let runner = if args.resume && ckpt.exists() {
        match dist.take() {
            Some(d) => Runner::resume_distributed(env, local.finetune.clone(), &ckpt, d)?,
            None => Runner::resume_with_config(env, Some(cfg.finetune.clone()), &ckpt)?,
        }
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
        let mut runner = Runner::from_model(env, local.finetune.clone(), policy)?;
        // A normalised student keeps its normaliser (which goes on adapting, as PPO's does).
        if let Some(norm) = load_student_norm(&path)? {
            runner.obs_norm = Some(norm);
        }
        if let Some(d) = dist.take() {
            runner.set_distributed(d)?;
        }
        runner
    };
    ppo_phase(
        "finetune",
        runner,
        cfg.iterations.finetune,
        &args.out,
        &local,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ceer_sim::backend::{BackendError, StepBackend};
    use ceer_sim::batch::{Data, State};
    use ceer_sim::model::Model;
    use ceer_sim::step::StepConfig;

    /// A physics backend that has lost its device.
    struct LostDevice;

    impl StepBackend for LostDevice {
        fn name(&self) -> String {
            "lost device".into()
        }
        fn step(
            &mut self,
            _: &Model,
            _: &StepConfig,
            _: &mut State,
            _: &mut Data,
            _: usize,
        ) -> std::result::Result<(), BackendError> {
            Err(BackendError {
                backend: "wgpu".into(),
                message: "device lost".into(),
            })
        }
    }

    /// The adaptive force curriculum raises the scale after long episodes, lowers it after short
    /// ones, leaves it in between, and keeps it in [0, 1].
    #[test]
    fn the_adaptive_curriculum_follows_the_episode_length() {
        let cfg: Stage1Config = load(None, &["env.num_envs=2".to_string()]).unwrap();
        let mut env = G1Env::new(cfg.env.clone()).unwrap();
        let max = cfg.env.terminations.episode_s / env.policy_dt();
        let scale = |e: &G1Env| e.perturbations.curriculum_scale();
        env.set_curriculum_scale(0.5);
        adapt_force_scale(&mut env, &cfg, Some(cfg.curriculum_raise_at * max));
        assert!((scale(&env) - (0.5 + cfg.curriculum_step)).abs() < 1e-12);
        let mid = 0.5 * (cfg.curriculum_raise_at + cfg.curriculum_lower_at) * max;
        adapt_force_scale(&mut env, &cfg, Some(mid));
        adapt_force_scale(&mut env, &cfg, None);
        assert!((scale(&env) - (0.5 + cfg.curriculum_step)).abs() < 1e-12);
        adapt_force_scale(&mut env, &cfg, Some(0.99 * cfg.curriculum_lower_at * max));
        assert!((scale(&env) - 0.5).abs() < 1e-12);
        env.set_curriculum_scale(1.0);
        adapt_force_scale(&mut env, &cfg, Some(max));
        assert_eq!(scale(&env), 1.0);
        env.set_curriculum_scale(0.0);
        adapt_force_scale(&mut env, &cfg, Some(0.0));
        assert_eq!(scale(&env), 0.0);
    }

    /// The task's mirror covers the whole actor observation of both views (the teacher's
    /// privileged frame, the student's stacked history) and the action, and is an involution.
    #[test]
    fn both_views_have_an_involutive_mirror_of_their_width() {
        let env_cfg = EnvConfig {
            num_envs: 2,
            ..EnvConfig::default()
        };
        let mut student_cfg = env_cfg.clone();
        student_cfg.obs.history = 5;
        for (cfg, view) in [
            (env_cfg, ActorView::Privileged),
            (student_cfg, ActorView::Proprioceptive),
        ] {
            let env = G1VecEnv::new(G1Env::new(cfg).unwrap(), view);
            let m = env.mirror().unwrap();
            m.check(env.obs_dim(), env.action_dim()).unwrap();
            for map in [&m.obs, &m.action] {
                for (i, (&s, &g)) in map.src.iter().zip(&map.sign).enumerate() {
                    assert_eq!(map.src[s], i, "{view:?}");
                    assert_eq!(g * map.sign[s], 1.0, "{view:?}");
                }
            }
        }
    }

    /// A backend failure inside a training step reaches the trainer as an error naming the
    /// backend and the iteration (issue 11, point 5), not a panic.
    #[test]
    fn a_lost_physics_device_is_a_training_error() {
        let env_cfg = EnvConfig {
            num_envs: 2,
            ..EnvConfig::default()
        };
        let mut env = G1Env::new(env_cfg).unwrap();
        env.set_backend(Box::new(LostDevice));
        let mut vec_env = G1VecEnv::new(env, ActorView::Privileged);
        let actions = vec![0.0; vec_env.num_envs() * vec_env.action_dim()];
        let err = vec_env.try_step(&actions).unwrap_err();
        assert!(
            err.contains("wgpu physics backend failed: device lost"),
            "{err}"
        );

        let mut train = ceer_learn::TrainConfig::default();
        train.runner.num_envs = 2;
        train.ppo.num_steps_per_env = 4;
        let mut runner = Runner::new(vec_env, train).unwrap();
        let err = runner.iterate().unwrap_err().to_string();
        assert!(
            err.contains("iteration 1") && err.contains("device lost"),
            "{err}"
        );
        assert!(runner.history.is_empty());
    }
}
