//! Stage 2 (`ceer train stage2`): one EE compliance expert or root policy on the frozen Stage-1 backbone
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
use ceer_env::env::G1Env;
use ceer_env::hier::{HierConfig, HierEnv, hier_env_config};
use ceer_env::policy::{FnPolicy, PolicyInput};
use ceer_learn::checkpoint::write_atomic;
use ceer_learn::collective::{Collective, Distributed, env_slice};
use ceer_learn::config::PolicyConfig;
use ceer_learn::distill::{DistillConfig, Distiller};
use ceer_learn::fused::mlp_from_burn;
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::policy::Mlp;
use ceer_learn::{DeterministicPolicy, Runner, TrainConfig, VecEnv};
use serde::{Deserialize, Serialize};

use crate::adapter::{HierVecEnv, HlView};
use crate::backend::{PhysicsBackend, install};
use crate::config::{Layered, committed_file, to_toml};
use crate::controller::{load_force_head, load_student_policy, save_module};
use crate::stage1::{Stage1Config, load_stage1_config};

/// Which phase(s) to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Phase {
    /// Teacher PPO with the true force and privileged observations.
    Teacher,
    /// Force head, then distillation into the deployable student.
    Student,
    /// Both in order.
    All,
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
    pub backend: PhysicsBackend,
}

/// The committed default config, compiled in.
pub const DEFAULT_TOML: &str = include_str!("../../../experiments/stage2/default.toml");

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
pub struct Backbone {
    /// Where it was loaded from.
    pub path: PathBuf,
    /// The Stage-1 config it was trained with.
    pub cfg: Stage1Config,
    /// Its mean action (raw proprioceptive history in).
    pub policy: DeterministicPolicy,
}

/// The backbone file: `path` if given, else the config's (a committed file if relative).
pub fn backbone_path(arg: Option<&Path>, configured: &str) -> Result<PathBuf> {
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
pub fn load_backbone(path: &Path) -> Result<Backbone> {
    let config = path.parent().unwrap_or(Path::new(".")).join("config.toml");
    anyhow::ensure!(
        config.exists(),
        "the backbone {} has no Stage-1 config.toml beside it ({})",
        path.display(),
        config.display()
    );
    let cfg = load_stage1_config(&config, &[])?;
    let policy = crate::stage1::load_student(path, &cfg)
        .with_context(|| format!("loading the backbone {}", path.display()))?;
    Ok(Backbone {
        path: path.to_path_buf(),
        cfg,
        policy,
    })
}

/// A hierarchy of `num_envs` environments over the backbone's training env.
pub fn build_hier(
    backbone: &Backbone,
    hier: &HierConfig,
    num_envs: usize,
    seed: u64,
    backend: PhysicsBackend,
) -> Result<HierEnv> {
    build_hier_slice(backbone, hier, 0..num_envs, seed, backend)
}

/// The environments `envs` of a larger hierarchy (one rank's slice of a data-parallel run):
/// every per-environment stream (commands, pushes, randomisation, the Stage-2 forces, the
/// observation noise) is keyed by the global index, so the slices of N ranks together are the
/// environments of one process.
pub fn build_hier_slice(
    backbone: &Backbone,
    hier: &HierConfig,
    envs: std::ops::Range<usize>,
    seed: u64,
    backend: PhysicsBackend,
) -> Result<HierEnv> {
    let mut train = backbone.cfg.env.clone();
    train.obs.history = backbone.cfg.student_history;
    train.num_envs = envs.len();
    train.first_env = envs.start;
    train.seed = seed;
    build_hier_from(backbone, hier, hier_env_config(&train, hier), backend)
}

/// A hierarchy over the given `G1Env` settings (already through [`hier_env_config`]).
pub fn build_hier_from(
    backbone: &Backbone,
    hier: &HierConfig,
    env_cfg: ceer_env::env::EnvConfig,
    backend: PhysicsBackend,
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

/// How one `train stage2` invocation runs.
#[derive(Clone, Debug)]
pub struct Stage2Options {
    /// Phase(s) to run.
    pub phase: Phase,
    /// Output folder.
    pub out: PathBuf,
    /// Continue the phase(s) from the files in `out`.
    pub resume: bool,
}

/// Runs the Stage-2 pipeline of `cfg` (expert `cfg.hier.expert` on the backbone `cfg.backbone`);
/// the caller has set up threads and the interrupt handler ([`crate::interrupt::install`]).
pub fn run(cfg: &Stage2Config, opts: &Stage2Options) -> Result<()> {
    let out = &opts.out;
    if opts.resume {
        anyhow::ensure!(
            out.join("teacher.ckpt").exists(),
            "--resume: no teacher.ckpt in {} to resume (drop --resume to start afresh)",
            out.display()
        );
    }
    let backbone = load_backbone(&backbone_path(None, &cfg.backbone)?)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_atomic(&out.join("config.toml"), to_toml(cfg)?.as_bytes())?;
    let run = Stage2Run::one_process(cfg, &backbone, out, opts.resume);
    if matches!(opts.phase, Phase::Teacher | Phase::All) {
        run.teacher()?;
    }
    if matches!(opts.phase, Phase::Student | Phase::All) {
        run.student()?;
    }
    Ok(())
}

/// The Stage-2 teacher or student phase of `cfg` as one rank of a data-parallel run (issue 20;
/// `mpirun -np N ceer train stage2 --phase teacher|student …`): this rank steps its slice of the `num_envs` global
/// hierarchy environments ([`build_hier_slice`]), and the PPO update all-reduces every
/// minibatch's gradient as in the Stage-1 teacher ([`crate::stage1::run_distributed`]).
/// Rank 0 alone writes; `--resume` continues under any number of ranks, or in one process.
pub fn run_distributed(
    cfg: &Stage2Config,
    opts: &Stage2Options,
    collective: Box<dyn Collective>,
    check_every: usize,
) -> Result<()> {
    anyhow::ensure!(
        matches!(opts.phase, Phase::Teacher | Phase::Student),
        "a data-parallel Stage-2 run trains one phase at a time (--phase teacher, then --phase \
         student)"
    );
    let (rank, size) = (collective.rank(), collective.size());
    let global = cfg.num_envs;
    anyhow::ensure!(
        global >= size,
        "num_envs = {global} is fewer than the {size} ranks"
    );
    let out = &opts.out;
    let ckpt = out.join("teacher.ckpt");
    if opts.resume || opts.phase == Phase::Student {
        anyhow::ensure!(
            ckpt.exists(),
            "no teacher.ckpt in {} (train the teacher first, or drop --resume to start afresh)",
            out.display()
        );
    }
    let backbone = load_backbone(&backbone_path(None, &cfg.backbone)?)?;
    let slice = env_slice(global, rank, size);
    if rank == 0 {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_atomic(&out.join("config.toml"), to_toml(cfg)?.as_bytes())?;
    }
    if opts.phase == Phase::Student {
        if rank == 0 {
            eprintln!(
                "stage2 student: data-parallel over {size} ranks, {global} environments \
                 (rank 0: {slice:?})"
            );
        }
        let run = Stage2Run {
            cfg,
            backbone: &backbone,
            out,
            resume: opts.resume,
            envs: slice,
            rank,
            dist: std::cell::RefCell::new(Some(Distributed::new(collective, global, check_every))),
        };
        return run.student();
    }
    if rank == 0 {
        eprintln!(
            "stage2 teacher: data-parallel over {size} ranks, {global} environments \
             (rank 0: {slice:?})"
        );
    }
    let hier = build_hier_slice(&backbone, &cfg.hier, slice.clone(), cfg.seed, cfg.backend)?;
    let env = HierVecEnv::new(hier, HlView::Teacher);
    let mut teacher = cfg.teacher.clone();
    teacher.runner.num_envs = slice.len();
    let dist = Distributed::new(collective, global, check_every);
    let runner = if opts.resume {
        Runner::resume_distributed(env, teacher, &ckpt, dist)
            .with_context(|| format!("resuming {}", ckpt.display()))?
    } else {
        let mut runner = Runner::new(env, teacher)?;
        runner.set_distributed(dist)?;
        runner
    };
    let run = Stage2Run {
        cfg,
        backbone: &backbone,
        out,
        resume: opts.resume,
        envs: 0..global,
        rank,
        dist: std::cell::RefCell::new(None),
    };
    run.teacher_loop(runner)
}

/// The teacher a Stage-2 student learns from: its networks and observation normaliser.
struct Teacher {
    model: ceer_learn::policy::ActorCritic,
    norm: Option<ceer_learn::normalizer::RunningNorm>,
}

/// One `train stage2` invocation.
struct Stage2Run<'a> {
    cfg: &'a Stage2Config,
    backbone: &'a Backbone,
    out: &'a Path,
    resume: bool,
    /// The global environments this process steps (all of them, or one rank's slice).
    envs: std::ops::Range<usize>,
    /// This process's rank in a data-parallel run (0 in one process): rank 0 alone writes.
    rank: usize,
    /// A data-parallel run's collectives, lent to each distillation phase in turn.
    dist: std::cell::RefCell<Option<Distributed>>,
}

impl<'a> Stage2Run<'a> {
    /// A run of every environment in this process.
    fn one_process(
        cfg: &'a Stage2Config,
        backbone: &'a Backbone,
        out: &'a Path,
        resume: bool,
    ) -> Self {
        Stage2Run {
            cfg,
            backbone,
            out,
            resume,
            envs: 0..cfg.num_envs,
            rank: 0,
            dist: std::cell::RefCell::new(None),
        }
    }

    fn env(&self, view: HlView, seed_offset: u64) -> Result<HierVecEnv> {
        let c = self.cfg;
        let hier = build_hier_slice(
            self.backbone,
            &c.hier,
            self.envs.clone(),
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
        let runner = self.teacher_runner(self.resume && ckpt.exists())?;
        self.teacher_loop(runner)
    }

    /// The teacher's PPO iterations on `runner` (one process, or one rank of a data-parallel
    /// run: then rank 0 alone logs and writes, and every rank stops after the same iteration).
    fn teacher_loop(&self, mut runner: Runner<HierVecEnv>) -> Result<()> {
        let ckpt = self.out.join("teacher.ckpt");
        let writer = runner
            .dist
            .as_ref()
            .is_none_or(|d| d.collective.rank() == 0);
        let total = self.cfg.iterations.teacher;
        let left = total.saturating_sub(runner.iteration);
        if writer {
            eprintln!(
                "stage2 {} teacher: {} iterations done, {left} to go, {} envs, HL obs {} + privileged {} + force {}",
                self.cfg.hier.expert,
                runner.iteration,
                runner.env.num_envs(),
                runner.env.env.obs_dim(),
                runner.env.env.privileged_dim(),
                runner.env.env.force_dim()
            );
        }
        let progress = Progress::new(total as u64, runner.iteration as u64, !writer);
        let start = Instant::now();
        let every = runner.cfg.runner.save_interval.max(1);
        let metrics = self.out.join("teacher_metrics.csv");
        let tb = self.out.join("tensorboard").join("teacher");
        for _ in 0..left {
            if let Some(d) = &runner.dist {
                crate::stage1::hang_if_injected(d.collective.rank(), runner.iteration + 1);
            }
            let m = runner.iterate()?;
            let logging_start = Instant::now();
            progress.update(&m);
            let stats = runner.env.env.stats();
            if writer {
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
                    100.0 * stats.hand_targets_outside_box as f64
                        / stats.hand_targets.max(1) as f64
                );
            }
            let interrupted = crate::stage1::interrupted_anywhere(runner.dist.as_ref())?;
            if writer && (interrupted || runner.iteration.is_multiple_of(every)) {
                runner.save_checkpoint(&ckpt)?;
                runner.add_logging_time(logging_start.elapsed().as_secs_f64());
                write_metrics(&metrics, &tb, &runner.history)?;
            }
            if interrupted {
                progress.finish();
                return Err(crate::interrupt::stopped(
                    "stage2 teacher",
                    runner.iteration,
                    &ckpt,
                ));
            }
        }
        progress.finish();
        if !writer {
            return Ok(());
        }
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
        // The teacher's networks and normaliser, read from its checkpoint (no environments).
        let sections = ceer_learn::checkpoint::read_sections(&ckpt)?;
        let device = ceer_learn::device::train_device(&self.cfg.teacher.runner.device)?;
        let teacher = Teacher {
            model: ceer_learn::checkpoint::model_from_checkpoint(&sections, &ckpt, &device)?,
            norm: ceer_learn::checkpoint::read_header(&sections, &ckpt)?.obs_norm,
        };
        let mut progress = self.progress();
        let head = self.force_head(&teacher, &mut progress)?;
        self.distill(&teacher, head, &mut progress)
    }

    /// A distiller of `env` from `teacher`, made one rank of the data-parallel run if this is one.
    fn distiller(
        &self,
        env: HierVecEnv,
        teacher: &Teacher,
        cfg: DistillConfig,
    ) -> Result<Distiller<HierVecEnv>> {
        let mut d = Distiller::new(
            env,
            &teacher.model,
            teacher.norm.clone(),
            &self.cfg.student,
            cfg,
        )?;
        if let Some(dist) = self.dist.borrow_mut().take() {
            d.set_distributed(dist)?;
        }
        Ok(d)
    }

    /// Takes the collectives back from a finished distiller, for the next phase.
    fn reclaim(&self, d: &mut Distiller<HierVecEnv>) {
        *self.dist.borrow_mut() = d.dist.take();
    }

    /// Whether this process writes the run's files (one process, or rank 0).
    fn writer(&self) -> bool {
        self.rank == 0
    }

    /// The force head: the auxiliary head of a DAgger run whose student sees the HL observation.
    fn force_head(&self, teacher: &Teacher, progress: &mut StudentProgress) -> Result<Mlp> {
        let c = self.cfg;
        let env = self.env(HlView::Student(None), 1)?;
        let obs_dim = env.obs_dim();
        let mut dcfg = c.force_head.clone();
        dcfg.aux_target_indices = env.force_indices();
        let path = self.out.join("force_head.bpk");
        let mut d = self.distiller(env, teacher, dcfg)?;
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
            if !self.writer() {
                continue;
            }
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
        self.reclaim(&mut d);
        match d.student.aux.take() {
            Some(head) => {
                if self.writer() {
                    save_module(&head, &path)?;
                }
                Ok(head)
            }
            None => unreachable!("the force-head run has an auxiliary head"),
        }
    }

    /// DAgger into the student on the HL observation + the (fixed) force head's estimate.
    fn distill(&self, teacher: &Teacher, head: Mlp, progress: &mut StudentProgress) -> Result<()> {
        let c = self.cfg;
        let estimator = DeterministicPolicy::from_mlp(mlp_from_burn(&head.valid()), None)?;
        let env = self.env(HlView::Student(Some(estimator)), 2)?;
        let (obs_dim, critic_dim) = (env.env.obs_dim(), env.critic_obs_dim());
        let path = self.out.join("student.policy");
        let mut d = self.distiller(env, teacher, c.distill.clone())?;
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
            if !self.writer() {
                continue;
            }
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
        self.reclaim(&mut d);
        if !self.writer() {
            return Ok(());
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
    use crate::adapter::with_estimate;
    use crate::config::load;
    use crate::controller::load_deployed;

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
        let run = Stage2Run::one_process(&cfg, &backbone, &dir, false);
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
