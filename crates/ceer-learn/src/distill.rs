//! Teacher–student distillation (DAgger): the student acts in its own rollouts from its own
//! (e.g. history) observations, and regresses the teacher's mean action computed from the
//! privileged (critic) observations; optional auxiliary heads regress privileged targets
//! (the paper's force-estimation head). The student's [`ActorCritic`] has an asymmetric critic
//! on the privileged observations, ready for PPO fine-tuning with [`Runner::from_model`].
//!
//! [`Runner::from_model`]: crate::runner::Runner::from_model

use std::collections::VecDeque;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{bytes_f32, f32_bytes};
use crate::collective::Distributed;
use crate::config::PolicyConfig;
use crate::config::UpdateEngine;
use crate::deterministic::DeterministicPolicy;
use crate::device::train_device;
use crate::error::{LearnError, Result};
use crate::fused::mlp::{Activations, BackwardScratch};
use crate::fused::{
    Adam, DenseMlp, adam_from_bytes, adam_to_bytes, mlp_from_burn,
    update::{clip_grad_norm as clip_grad_norm_host, gather_rows},
    write_mlp,
};
use crate::normalizer::RunningNorm;
use crate::policy::GaussianActor;
use crate::policy::{ActorCritic, Mlp, to_tensor, to_vec};
use crate::ppo::clip_grad_norm;
use crate::random::{permutation, rng_from_seed};
use crate::vec_env::{Observations, VecEnv};
use burn::module::{ModuleVisitor, Param};

/// Distillation hyperparameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistillConfig {
    /// Rollout length per environment and iteration.
    pub num_steps_per_env: usize,
    /// Passes over each rollout.
    pub num_learning_epochs: usize,
    /// Minibatches per epoch.
    pub num_mini_batches: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f32,
    /// Indices into the critic (privileged) observation that the auxiliary head predicts;
    /// empty = no auxiliary head.
    pub aux_target_indices: Vec<usize>,
    /// Hidden widths of the auxiliary head (input: the student observation).
    pub aux_hidden: Vec<usize>,
    /// Weight of the auxiliary loss.
    pub aux_loss_coef: f32,
    /// Clamp the teacher's action labels to `[-c, c]` (e.g. the environment's action bounds,
    /// so the student does not spend capacity on saturated regions); `None` = raw means.
    pub label_clip: Option<f32>,
    /// Seed of network init and minibatch order.
    pub seed: u64,
    /// Backend name.
    pub device: String,
    /// Train on the last this many rollouts together (DAgger's dataset aggregation, as a
    /// sliding window); 1 = the latest rollout only. Aggregation keeps the student from
    /// forgetting states its current policy stops visiting, which otherwise makes its return
    /// oscillate from iteration to iteration.
    pub aggregate_rollouts: usize,
    /// DAgger's β: the share of environment steps that execute the teacher's action instead of
    /// the student's, at the first iteration (each env and step draws independently). Early
    /// rollouts of an untrained student are mostly falls, so its dataset starts far from the
    /// states the teacher keeps it in; β = 1 first labels the teacher's own states.
    pub teacher_action_share: f64,
    /// Iterations over which β decays linearly to 0 (0: β is 0 from the start, plain DAgger on
    /// the student's own rollouts).
    pub teacher_action_decay_iterations: usize,
    /// Iterations at the start during which β stays at `teacher_action_share` before its
    /// decay begins: the student is cloned on the teacher's own states until it fits them,
    /// instead of taking over while its error is still large.
    pub teacher_action_hold_iterations: usize,
    /// The least β ever falls to (0: plain DAgger once the decay ends). A floor keeps a share
    /// of the teacher's recoveries in the data, so the student keeps seeing how the teacher
    /// leaves the states its own errors lead to.
    pub teacher_action_share_floor: f64,
    /// Which implementation runs the supervised steps: `fused` (the hand-written CPU MLP
    /// forward, backward and Adam of [`crate::fused`], several times faster on CPU) or `burn`
    /// (autodiff on `device`). A data-parallel run always uses burn. The two compute the same
    /// function up to f32 rounding; the burn student stays the model of record.
    pub engine: UpdateEngine,
    /// Normalise the student's observations with running statistics (updated on every
    /// rollout, saved with the student) instead of feeding them raw. Raw, features of very
    /// different scales share the first layer: the projected gravity's tilt components (std
    /// about 0.03) beside joint velocities (std about 2 rad/s).
    pub normalize_student: bool,
}

impl Default for DistillConfig {
    fn default() -> Self {
        Self {
            num_steps_per_env: 24,
            num_learning_epochs: 5,
            num_mini_batches: 4,
            learning_rate: 1e-3,
            max_grad_norm: 1.0,
            aux_target_indices: Vec::new(),
            aux_hidden: vec![64, 64],
            aux_loss_coef: 1.0,
            label_clip: None,
            seed: 0,
            device: "ndarray".into(),
            aggregate_rollouts: 1,
            teacher_action_share: 0.0,
            teacher_action_decay_iterations: 0,
            teacher_action_hold_iterations: 0,
            teacher_action_share_floor: 0.0,
            engine: UpdateEngine::Fused,
            normalize_student: false,
        }
    }
}

impl DistillConfig {
    /// β at `iteration`: the share of steps that execute the teacher's action. It holds at
    /// `teacher_action_share` for the hold iterations, falls linearly over the decay
    /// iterations, and never drops below the floor (nor rises above the share).
    pub fn teacher_share_at(&self, iteration: usize) -> f64 {
        let share = self.teacher_action_share;
        let floor = self.teacher_action_share_floor.min(share);
        let n = self.teacher_action_decay_iterations;
        let decaying = iteration.saturating_sub(self.teacher_action_hold_iterations);
        let scheduled = if iteration < self.teacher_action_hold_iterations {
            share
        } else if n == 0 {
            0.0
        } else {
            share * (1.0 - decaying as f64 / n as f64).max(0.0)
        };
        scheduled.max(floor)
    }
}

/// The student: a policy on its own observations (with an asymmetric critic for later PPO)
/// and an optional auxiliary head.
#[derive(Module, Debug)]
pub struct Student {
    /// Actor (student obs) and critic (privileged obs).
    pub policy: ActorCritic,
    /// Auxiliary head, student obs → privileged targets.
    pub aux: Option<Mlp>,
}

/// Losses of one distillation iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistillMetrics {
    /// Iterations completed.
    pub iteration: usize,
    /// Mean squared error student vs teacher action (mean over minibatches).
    pub action_loss: f64,
    /// Mean squared error of the auxiliary head (0 without one).
    pub aux_loss: f64,
    /// Mean return of the episodes (student acting) that ended in this iteration.
    pub mean_return: Option<f64>,
    /// β of this iteration's rollout (the share of steps that ran the teacher's action).
    pub teacher_share: f64,
    /// Share of this iteration's ended episodes that ended in a terminal state (a fall or any
    /// other termination, e.g. a lost root or hand; not a time-out); `None` if nothing ended.
    pub fall_fraction: Option<f64>,
    /// Mean length (policy steps) of the episodes that ended in this iteration.
    pub mean_episode_length: Option<f64>,
    /// This iteration's ended episodes counted by the environment's end cause
    /// ([`crate::vec_env::EpisodeInfo::end`]; `""` where it does not say), first-seen order.
    /// Divided by `env_steps`, a rate that, unlike the shares, does not depend on how old the
    /// episodes are (the first thousand steps of a run hold no time-outs at all).
    pub episode_ends: Vec<(String, usize)>,
    /// Environment steps of this iteration's rollout (this process's environments).
    pub env_steps: usize,
    /// Minibatch steps skipped because their loss or gradient was not finite (the weights and
    /// the optimiser were left untouched for them).
    pub skipped_updates: u32,
}

/// DAgger distillation of a teacher into a student over a [`VecEnv`] whose `obs` are the
/// student's and whose `critic_obs` are the teacher's (privileged) observations.
pub struct Distiller<E: VecEnv> {
    /// Environments.
    pub env: E,
    /// Teacher (inference copy), acting on critic observations.
    pub teacher: ActorCritic,
    /// Teacher's observation normaliser, if it was trained with one.
    pub teacher_norm: Option<RunningNorm>,
    /// The student's observation normaliser (`normalize_student`); part of the deployed
    /// student, which sees `normalize(obs)`.
    pub student_norm: Option<RunningNorm>,
    /// The student being trained (autodiff device).
    pub student: Student,
    /// Hyperparameters.
    pub cfg: DistillConfig,
    optim: ModuleOptimizer,
    rng: ChaCha8Rng,
    obs: Observations,
    device: Device,
    iteration: usize,
    window: VecDeque<Rollout>,
    /// Set when this distiller is one rank of a data-parallel run ([`Distiller::set_distributed`]).
    pub dist: Option<Distributed>,
    /// The fused engine's copy of the trained networks and its Adam state (`engine = fused`).
    fused: Option<FusedStudent>,
}

/// Host copies of the student's actor mean network and auxiliary head, their Adam state (actor
/// tensors first, then the head's) and the buffers of one minibatch step.
struct FusedStudent {
    actor: DenseMlp,
    aux: Option<DenseMlp>,
    adam: Adam,
    actor_grads: DenseMlp,
    aux_grads: Option<DenseMlp>,
    obs: Vec<f32>,
    labels: Vec<f32>,
    targets: Vec<f32>,
    actor_acts: Activations,
    aux_acts: Activations,
    d_actor: Vec<f32>,
    d_aux: Vec<f32>,
    scratch: BackwardScratch,
}

impl FusedStudent {
    /// The host copy of `student`, with fresh Adam state.
    fn new(student: &Student) -> Self {
        let actor = mlp_from_burn(&student.policy.actor.mlp);
        let aux = student.aux.as_ref().map(mlp_from_burn);
        let adam = Adam::new(1e-8, &Self::lengths(&actor, aux.as_ref()));
        Self {
            actor_grads: DenseMlp::zeros(&actor.dims),
            aux_grads: aux.as_ref().map(|a| DenseMlp::zeros(&a.dims)),
            actor,
            aux,
            adam,
            obs: Vec::new(),
            labels: Vec::new(),
            targets: Vec::new(),
            actor_acts: Activations::default(),
            aux_acts: Activations::default(),
            d_actor: Vec::new(),
            d_aux: Vec::new(),
            scratch: BackwardScratch::default(),
        }
    }

    /// Lengths of the trained tensors in Adam order.
    fn lengths(actor: &DenseMlp, aux: Option<&DenseMlp>) -> Vec<usize> {
        actor
            .tensors()
            .into_iter()
            .chain(aux.map(|a| a.tensors()).unwrap_or_default())
            .map(<[f32]>::len)
            .collect()
    }

    /// `student` with the host weights written back.
    fn write_back(&self, student: Student) -> Student {
        let Student { policy, aux } = student;
        let ActorCritic { actor, critic } = policy;
        let GaussianActor { mlp, log_std } = actor;
        Student {
            policy: ActorCritic {
                actor: GaussianActor {
                    mlp: write_mlp(&self.actor, mlp),
                    log_std,
                },
                critic,
            },
            aux: match (aux, &self.aux) {
                (Some(burn), Some(host)) => Some(write_mlp(host, burn)),
                (other, _) => other,
            },
        }
    }

    /// One supervised minibatch step on rows `idx` of `roll` (the burn path's loss: mean
    /// squared action error + `aux_coef` × mean squared head error, global-norm clip, Adam);
    /// `None`, with nothing changed, when the loss or the gradient is not finite.
    fn step(
        &mut self,
        roll: &Rollout,
        idx: &[usize],
        dims: (usize, usize, usize),
        cfg: &DistillConfig,
    ) -> Option<(f64, f64)> {
        let (o, a, na) = dims;
        let b = idx.len();
        gather_rows(&mut self.obs, &roll.obs, o, idx);
        gather_rows(&mut self.labels, &roll.labels, a, idx);
        gather_rows(&mut self.targets, &roll.targets, na, idx);
        self.actor.forward(&self.obs, b, &mut self.actor_acts);
        let action_val = squared_error_grad(
            self.actor_acts.output(),
            &self.labels,
            1.0,
            &mut self.d_actor,
        );
        let mut aux_val = 0.0;
        if let Some(aux) = &self.aux {
            aux.forward(&self.obs, b, &mut self.aux_acts);
            aux_val = squared_error_grad(
                self.aux_acts.output(),
                &self.targets,
                cfg.aux_loss_coef,
                &mut self.d_aux,
            );
        }
        if !(action_val.is_finite() && aux_val.is_finite()) {
            return None;
        }
        let (actor_acts, scratch) = (&self.actor_acts, &mut self.scratch);
        self.actor.backward(
            &self.obs,
            actor_acts,
            &mut self.d_actor,
            scratch,
            &mut self.actor_grads,
        );
        if let (Some(aux), Some(grads)) = (&self.aux, &mut self.aux_grads) {
            aux.backward(&self.obs, &self.aux_acts, &mut self.d_aux, scratch, grads);
        }
        let mut grads: Vec<&mut [f32]> = self.actor_grads.tensors_mut();
        if let Some(g) = &mut self.aux_grads {
            grads.extend(g.tensors_mut());
        }
        let norm = clip_grad_norm_host(&mut grads, cfg.max_grad_norm);
        if !norm.is_finite() {
            return None;
        }
        let mut params: Vec<&mut [f32]> = self.actor.tensors_mut();
        if let Some(h) = &mut self.aux {
            params.extend(h.tensors_mut());
        }
        for (k, (p, g)) in params.into_iter().zip(grads).enumerate() {
            self.adam.step_tensor(k, cfg.learning_rate, p, g);
        }
        Some((action_val, aux_val))
    }
}

/// The mean squared error of `pred` against `target` (as burn computes it, in f32), and into
/// `grad` its gradient scaled by `coef`: `coef · 2 (pred − target) / n`.
fn squared_error_grad(pred: &[f32], target: &[f32], coef: f32, grad: &mut Vec<f32>) -> f64 {
    let n = pred.len().max(1) as f32;
    grad.clear();
    let mut sum = 0.0f64;
    for (p, t) in pred.iter().zip(target) {
        let d = p - t;
        sum += (d * d) as f64;
        grad.push(coef * 2.0 * d / n);
    }
    sum / n as f64
}

/// What a rollout's ended episodes showed.
struct RolloutStats {
    mean_return: Option<f64>,
    mean_episode_length: Option<f64>,
    teacher_share: f64,
    fall_fraction: Option<f64>,
    episode_ends: Vec<(String, usize)>,
    env_steps: usize,
}

#[derive(Default)]
struct Rollout {
    obs: Vec<f32>,
    labels: Vec<f32>,
    targets: Vec<f32>,
    rows: usize,
}

/// The rollouts of the window as one dataset.
fn concat(window: &VecDeque<Rollout>) -> Rollout {
    let mut all = Rollout::default();
    for r in window {
        all.obs.extend_from_slice(&r.obs);
        all.labels.extend_from_slice(&r.labels);
        all.targets.extend_from_slice(&r.targets);
        all.rows += r.rows;
    }
    all
}

impl<E: VecEnv> Distiller<E> {
    /// Sets up distillation; `teacher` must take `env.critic_obs_dim()` inputs.
    pub fn new(
        mut env: E,
        teacher: &ActorCritic,
        teacher_norm: Option<RunningNorm>,
        student_cfg: &PolicyConfig,
        cfg: DistillConfig,
    ) -> Result<Self> {
        let shape = teacher.shape();
        if shape.actor[0] != env.critic_obs_dim()
            || *shape.actor.last().unwrap() != env.action_dim()
        {
            return Err(LearnError::Env(format!(
                "teacher {:?} does not take critic obs {} → actions {}",
                shape.actor,
                env.critic_obs_dim(),
                env.action_dim()
            )));
        }
        let device = train_device(&cfg.device)?;
        let mut rng = rng_from_seed(cfg.seed, 11);
        let (o, c, a) = (env.obs_dim(), env.critic_obs_dim(), env.action_dim());
        let policy = ActorCritic::new(student_cfg, o, c, a, &mut rng, &device);
        let na = cfg.aux_target_indices.len();
        let aux = (na > 0).then(|| Mlp::new(o, &cfg.aux_hidden, na, &mut rng, &device));
        let obs = env.reset();
        // Spread the environments over the episode so each rollout covers every phase.
        env.randomize_episode_progress();
        let student = Student { policy, aux };
        let fused = (cfg.engine == UpdateEngine::Fused).then(|| FusedStudent::new(&student));
        let student_norm = cfg.normalize_student.then(|| RunningNorm::new(o));
        Ok(Self {
            obs,
            env,
            teacher: teacher.valid(),
            teacher_norm,
            student_norm,
            fused,
            student,
            optim: AdamConfig::new().with_epsilon(1e-8).init(),
            cfg,
            rng,
            device,
            iteration: 0,
            window: VecDeque::new(),
            dist: None,
        })
    }

    /// Makes this distiller one rank of a data-parallel run: its environments must be the
    /// global environments `dist.envs` (their random streams keyed by the global index). Every
    /// rank then draws the teacher-share coins and the minibatch permutation of the whole
    /// global dataset (window × steps × global environments), takes the rows it holds, and
    /// all-reduces each minibatch's gradient and losses (f64, summed, divided by the global
    /// minibatch size) before the same clip and Adam step on every rank, so N ranks train the
    /// student of one process with all the environments, to reduction-order rounding.
    pub fn set_distributed(&mut self, dist: Distributed) -> Result<()> {
        if self.env.num_envs() != dist.envs.len() {
            return Err(LearnError::Env(format!(
                "rank {} steps environments {:?}, its environment has {}",
                dist.collective.rank(),
                dist.envs,
                self.env.num_envs()
            )));
        }
        // The data-parallel step all-reduces burn gradients; the host copy was never stepped
        // apart from the burn student, so dropping it loses nothing.
        if let Some(f) = self.fused.take() {
            self.student = f.write_back(self.student.clone());
        }
        self.dist = Some(dist);
        Ok(())
    }

    /// `(first, local, global)` environments: this rank's slice of the global batch.
    fn env_layout(&self) -> (usize, usize, usize) {
        let n = self.env.num_envs();
        self.dist
            .as_ref()
            .map_or((0, n, n), |d| (d.envs.start, n, d.global_envs))
    }

    /// The local row of global dataset row `i` (window-major, then step, then global env), or
    /// `None` when another rank holds it. With one process, `Some(i)`.
    fn local_row(&self, i: usize) -> Option<usize> {
        let (first, local, global) = self.env_layout();
        let steps = self.cfg.num_steps_per_env;
        let (w, r) = (i / (steps * global), i % (steps * global));
        let (t, g) = (r / global, r % global);
        (first..first + local)
            .contains(&g)
            .then(|| w * steps * local + t * local + (g - first))
    }

    /// One iteration: a student rollout labelled by the teacher, then supervised epochs. A
    /// failed environment step ([`VecEnv::try_step`]) ends it with [`LearnError::EnvStep`]
    /// before any update.
    pub fn iterate(&mut self) -> Result<DistillMetrics> {
        let (latest, stats) = self.collect()?;
        self.window.push_back(latest);
        while self.window.len() > self.cfg.aggregate_rollouts.max(1) {
            self.window.pop_front();
        }
        let mut roll = concat(&self.window);
        // The window holds raw observations; all of it is normalised with today's statistics.
        if let Some(n) = &self.student_norm {
            n.normalize(&mut roll.obs);
        }
        let (mut al, mut xl, mut k, mut skipped) = (0.0, 0.0, 0.0, 0u32);
        let (_, local, global) = self.env_layout();
        let rows = roll.rows / local * global;
        let mb = rows / self.cfg.num_mini_batches;
        for _ in 0..self.cfg.num_learning_epochs {
            let perm = permutation(&mut self.rng, rows);
            for chunk in perm.chunks_exact(mb) {
                let dims = (
                    self.env.obs_dim(),
                    self.env.action_dim(),
                    self.cfg.aux_target_indices.len(),
                );
                let step = if self.dist.is_some() {
                    let mine: Vec<usize> =
                        chunk.iter().filter_map(|&i| self.local_row(i)).collect();
                    self.step_distributed(&roll, &mine, chunk.len())?
                } else if let Some(f) = &mut self.fused {
                    f.step(&roll, chunk, dims, &self.cfg)
                } else {
                    self.step(&roll, chunk)
                };
                let Some((a, x)) = step else {
                    skipped += 1;
                    continue;
                };
                al += a;
                xl += x;
                k += 1.0;
            }
        }
        if let Some(f) = &self.fused {
            self.student = f.write_back(self.student.clone());
        }
        self.iteration += 1;
        if let Some(d) = &self.dist
            && d.check_every > 0
            && self.iteration.is_multiple_of(d.check_every)
        {
            let mut values = ParamValues(Vec::new());
            self.student.visit(&mut values);
            let refs: Vec<&[f32]> = values.0.iter().map(Vec::as_slice).collect();
            d.check_agreement(crate::collective::checksum(&refs), self.iteration)?;
        }
        let k = f64::max(k, 1.0);
        Ok(DistillMetrics {
            iteration: self.iteration,
            action_loss: al / k,
            aux_loss: xl / k,
            skipped_updates: skipped,
            mean_return: stats.mean_return,
            teacher_share: stats.teacher_share,
            fall_fraction: stats.fall_fraction,
            mean_episode_length: stats.mean_episode_length,
            episode_ends: stats.episode_ends,
            env_steps: stats.env_steps,
        })
    }

    fn collect(&mut self) -> Result<(Rollout, RolloutStats)> {
        // Both networks' widths were checked against the env in `new` (the student is built
        // from them), so `act` cannot fail on shapes.
        const FITS: &str = "network widths checked against the environment in Distiller::new";
        let mut student =
            DeterministicPolicy::new(&self.student.policy.valid(), self.student_norm.clone())
                .expect(FITS);
        let mut teacher =
            DeterministicPolicy::new(&self.teacher, self.teacher_norm.clone()).expect(FITS);
        let c = self.env.critic_obs_dim();
        let idx = &self.cfg.aux_target_indices;
        let mut r = Rollout {
            obs: Vec::new(),
            labels: Vec::new(),
            targets: Vec::new(),
            rows: 0,
        };
        let (mut ended, mut sum, mut fell) = (0usize, 0.0, 0usize);
        let (mut length_sum, mut ends) = (0usize, Vec::new());
        let beta = self.cfg.teacher_share_at(self.iteration);
        let a_dim = self.env.action_dim();
        let (first, local, global) = self.env_layout();
        for _ in 0..self.cfg.num_steps_per_env {
            let teacher_act = teacher.act(&self.obs.critic_obs).expect(FITS);
            let mut labels = teacher_act.clone();
            if let Some(clip) = self.cfg.label_clip {
                labels.iter_mut().for_each(|l| *l = l.clamp(-clip, clip));
            }
            let mut act = student.act(&self.obs.obs).expect(FITS);
            if beta > 0.0 {
                // One coin per global environment, in order, so the coins of an environment do
                // not depend on how the batch is split over ranks.
                let coins: Vec<f64> = (0..global).map(|_| self.rng.random::<f64>()).collect();
                let mine = &coins[first..first + local];
                for ((a, t), &coin) in act
                    .chunks_mut(a_dim)
                    .zip(teacher_act.chunks(a_dim))
                    .zip(mine)
                {
                    if coin < beta {
                        a.copy_from_slice(t);
                    }
                }
            }
            r.obs.extend_from_slice(&self.obs.obs);
            r.labels.extend_from_slice(&labels);
            for row in self.obs.critic_obs.chunks(c) {
                r.targets.extend(idx.iter().map(|&i| row[i]));
            }
            r.rows += self.env.num_envs();
            let step = self
                .env
                .try_step(&act)
                .map_err(|message| LearnError::EnvStep {
                    iteration: self.iteration + 1,
                    message,
                })?;
            ended += step.episodes.len();
            sum += step.episodes.iter().map(|e| e.ret).sum::<f64>();
            for e in &step.episodes {
                length_sum += e.length;
                crate::vec_env::count_episode_end(&mut ends, e.end);
            }
            fell += step.terminated.iter().filter(|t| **t).count();
            self.obs = step.obs;
        }
        if let Some(n) = &mut self.student_norm {
            match &self.dist {
                Some(d) => n.update_distributed(&r.obs, d)?,
                None => n.update(&r.obs),
            }
        }
        let stats = RolloutStats {
            mean_return: (ended > 0).then(|| sum / ended as f64),
            mean_episode_length: (ended > 0).then(|| length_sum as f64 / ended as f64),
            teacher_share: beta,
            fall_fraction: (ended > 0).then(|| fell as f64 / ended as f64),
            episode_ends: ends,
            env_steps: r.rows,
        };
        Ok((r, stats))
    }

    /// One supervised minibatch step; `None` (and no change to the student or the optimiser)
    /// when its loss or gradient is not finite, e.g. a NaN observation from a diverged env.
    fn step(&mut self, roll: &Rollout, idx: &[usize]) -> Option<(f64, f64)> {
        let dev = &self.device;
        let rows = |src: &[f32], w: usize| -> Tensor<2> {
            let mut v = Vec::with_capacity(idx.len() * w);
            for &i in idx {
                v.extend_from_slice(&src[i * w..(i + 1) * w]);
            }
            to_tensor(&v, idx.len(), w, dev)
        };
        let (o, a, na) = (
            self.env.obs_dim(),
            self.env.action_dim(),
            self.cfg.aux_target_indices.len(),
        );
        let obs = rows(&roll.obs, o);
        let pred = self.student.policy.actor.mean(obs.clone());
        let action_loss = (pred - rows(&roll.labels, a)).square().mean();
        let mut loss = action_loss.clone();
        let mut aux_val = 0.0;
        if let Some(aux) = &self.student.aux {
            let aux_loss = (aux.forward(obs) - rows(&roll.targets, na)).square().mean();
            aux_val = aux_loss.clone().into_scalar::<f32>() as f64;
            loss = loss + aux_loss.mul_scalar(self.cfg.aux_loss_coef);
        }
        let action_val = action_loss.into_scalar::<f32>() as f64;
        if !(action_val.is_finite() && aux_val.is_finite()) {
            return None;
        }
        let mut grads = GradientsParams::from_grads(loss.backward(), &self.student);
        let norm = clip_grad_norm(&mut grads, &self.student, self.cfg.max_grad_norm);
        if !norm.is_finite() {
            return None;
        }
        let student = self.student.clone();
        self.student = self.optim.step(self.cfg.learning_rate, student, grads);
        Some((action_val, aux_val))
    }

    /// [`Self::step`] as one rank of a data-parallel run: `idx` are this rank's rows of a
    /// global minibatch of `global_rows`. Each rank's loss is its rows' squared error over the
    /// global minibatch's element count, so the ranks' gradients sum to the minibatch's; the
    /// sum, its losses and a finiteness flag are all-reduced before the clip and the Adam step.
    fn step_distributed(
        &mut self,
        roll: &Rollout,
        idx: &[usize],
        global_rows: usize,
    ) -> Result<Option<(f64, f64)>> {
        let dev = self.device.clone();
        let (o, a, na) = (
            self.env.obs_dim(),
            self.env.action_dim(),
            self.cfg.aux_target_indices.len(),
        );
        let mut flat = flatten_grads(None, &self.student);
        let (mut action_val, mut aux_val) = (0.0, 0.0);
        if !idx.is_empty() {
            let rows = |src: &[f32], w: usize| -> Tensor<2> {
                let mut v = Vec::with_capacity(idx.len() * w);
                for &i in idx {
                    v.extend_from_slice(&src[i * w..(i + 1) * w]);
                }
                to_tensor(&v, idx.len(), w, &dev)
            };
            let obs = rows(&roll.obs, o);
            let pred = self.student.policy.actor.mean(obs.clone());
            let action_loss = (pred - rows(&roll.labels, a))
                .square()
                .sum()
                .div_scalar((global_rows * a) as f32);
            let mut loss = action_loss.clone();
            if let Some(aux) = &self.student.aux {
                let aux_loss = (aux.forward(obs) - rows(&roll.targets, na))
                    .square()
                    .sum()
                    .div_scalar((global_rows * na.max(1)) as f32);
                aux_val = aux_loss.clone().into_scalar::<f32>() as f64;
                loss = loss + aux_loss.mul_scalar(self.cfg.aux_loss_coef);
            }
            action_val = action_loss.into_scalar::<f32>() as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &self.student);
            flat = flatten_grads(Some(&grads), &self.student);
        }
        let (mut buf, present) = flat;
        let n = buf.len();
        buf.extend_from_slice(&present);
        let finite =
            action_val.is_finite() && aux_val.is_finite() && buf.iter().all(|x| x.is_finite());
        buf.extend([action_val, aux_val, f64::from(u8::from(!finite))]);
        let dist = self
            .dist
            .as_ref()
            .expect("step_distributed on a distributed distiller");
        dist.sum(&mut buf, "the distillation gradient")?;
        let tail = buf.len() - 3;
        if buf[tail + 2] > 0.0 {
            return Ok(None);
        }
        let (values, present) = buf[..tail].split_at(n);
        let mut grads = GradUnflatten::into_grads(&self.student, values, present, &dev);
        let norm = clip_grad_norm(&mut grads, &self.student, self.cfg.max_grad_norm);
        if !norm.is_finite() {
            return Ok(None);
        }
        let student = self.student.clone();
        self.student = self.optim.step(self.cfg.learning_rate, student, grads);
        Ok(Some((buf[tail], buf[tail + 1])))
    }

    /// Mean squared error of the auxiliary head on a fresh student rollout of `steps` steps
    /// (`None` without a head); does not train. A failed environment step is an error.
    pub fn aux_error(&mut self, steps: usize) -> Result<Option<f64>> {
        let Some(aux) = self.student.aux.as_ref().map(|a| a.valid()) else {
            return Ok(None);
        };
        let saved = self.cfg.num_steps_per_env;
        self.cfg.num_steps_per_env = steps;
        let collected = self.collect();
        self.cfg.num_steps_per_env = saved;
        let (mut roll, _) = collected?;
        if let Some(n) = &self.student_norm {
            n.normalize(&mut roll.obs);
        }
        let dev = self.device.clone().inner();
        let na = self.cfg.aux_target_indices.len();
        let pred = to_vec(aux.forward(to_tensor(&roll.obs, roll.rows, self.env.obs_dim(), &dev)));
        let se: f64 = pred
            .iter()
            .zip(&roll.targets)
            .map(|(p, t)| ((p - t) as f64).powi(2))
            .sum();
        Ok(Some(se / (roll.rows * na) as f64))
    }
}

/// The small part of a distillation checkpoint, as JSON.
#[derive(Serialize, Deserialize)]
struct DistillHeader {
    iteration: usize,
    rng: ChaCha8Rng,
    window_rows: Vec<usize>,
    /// The student's normaliser (absent in checkpoints written before it existed, or without
    /// `normalize_student`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    student_norm: Option<RunningNorm>,
}

impl<E: VecEnv> Distiller<E> {
    /// Iterations completed.
    pub fn iteration(&self) -> usize {
        self.iteration
    }

    /// The whole distillation state as checkpoint bytes ([`crate::checkpoint::Sections`]): the
    /// student (actor, critic, force head), the optimiser, the minibatch RNG, the aggregation
    /// window, the current observations and the environments' state, so that
    /// [`Distiller::restore`] continues exactly.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>> {
        let err = |e: String| LearnError::Record(e);
        // A data-parallel rank's window, observations and environments are its slice only:
        // its checkpoint (written by rank 0) leaves them out, and a resumed run restarts them.
        let local = self.dist.is_none();
        let header = DistillHeader {
            iteration: self.iteration,
            rng: self.rng.clone(),
            window_rows: if local {
                self.window.iter().map(|r| r.rows).collect()
            } else {
                Vec::new()
            },
            student_norm: self.student_norm.clone(),
        };
        let student = self
            .student
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| err(e.to_string()))?;
        let optim = self.optim.into_bytes().map_err(|e| err(e.to_string()))?;
        let mut s = vec![
            (
                "distill_header".to_string(),
                serde_json::to_vec(&header).map_err(|e| err(e.to_string()))?,
            ),
            ("student".to_string(), student.to_vec()),
            ("optim".to_string(), optim.to_vec()),
        ];
        if let Some(f) = &self.fused {
            s.push(("fused_adam".to_string(), adam_to_bytes(&f.adam)));
        }
        if local {
            s.push(("obs".to_string(), f32_bytes(&self.obs.obs)));
            s.push(("critic_obs".to_string(), f32_bytes(&self.obs.critic_obs)));
            for (k, r) in self.window.iter().enumerate() {
                s.push((format!("window{k}_obs"), f32_bytes(&r.obs)));
                s.push((format!("window{k}_labels"), f32_bytes(&r.labels)));
                s.push((format!("window{k}_targets"), f32_bytes(&r.targets)));
            }
            if let Some(env) = self.env.save_state() {
                s.push(("env".to_string(), env));
            }
        }
        Ok(crate::checkpoint::Sections(s).encode())
    }

    /// Restores [`Distiller::checkpoint_bytes`] read from `path` (for messages) into this
    /// distiller, built with the same networks and environments.
    pub fn restore(&mut self, bytes: &[u8], path: &std::path::Path) -> Result<()> {
        use crate::checkpoint::Sections;
        let corrupt = |m: String| LearnError::CorruptCheckpoint {
            path: path.to_path_buf(),
            message: m,
        };
        let sections = Sections::decode(bytes, path)?;
        let section = |n: &str| {
            sections
                .get(n)
                .ok_or_else(|| corrupt(format!("missing section `{n}`")))
        };
        let header: DistillHeader = serde_json::from_slice(section("distill_header")?)
            .map_err(|e| corrupt(format!("bad header: {e}")))?;
        let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(
            section("student")?.to_vec(),
        ))
        .map_err(|e| corrupt(e.to_string()))?;
        let student = self.student.clone().try_load_record(record).map_err(|e| {
            LearnError::ShapeMismatch {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        let optim = AdamConfig::new()
            .with_epsilon(1e-8)
            .init()
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(
                section("optim")?.to_vec(),
            ))
            .map_err(|e| corrupt(e.to_string()))?;
        // A data-parallel rank, or a checkpoint written by one (no observations), keeps its
        // fresh environments and starts an empty window.
        let local = self.dist.is_none() && sections.get("obs").is_some();
        let window_rows = if local { &header.window_rows[..] } else { &[] };
        let mut window = VecDeque::new();
        for (k, &rows) in window_rows.iter().enumerate() {
            window.push_back(Rollout {
                obs: bytes_f32(section(&format!("window{k}_obs"))?),
                labels: bytes_f32(section(&format!("window{k}_labels"))?),
                targets: bytes_f32(section(&format!("window{k}_targets"))?),
                rows,
            });
        }
        if local {
            let obs = Observations {
                obs: bytes_f32(section("obs")?),
                critic_obs: bytes_f32(section("critic_obs")?),
            };
            if obs.obs.len() != self.obs.obs.len()
                || obs.critic_obs.len() != self.obs.critic_obs.len()
            {
                return Err(corrupt(
                    "its observations do not fit these environments".into(),
                ));
            }
            if let Some(env) = sections.get("env") {
                self.env.load_state(env).map_err(LearnError::Env)?;
            }
            self.obs = obs;
        }
        // The fused engine continues from its own Adam state. A checkpoint without one was
        // written by the burn engine: past iteration 0 the run continues on burn, whose state
        // the checkpoint holds, so that it resumes exactly.
        self.fused = match (self.cfg.engine, &self.dist, sections.get("fused_adam")) {
            (UpdateEngine::Fused, None, Some(bytes)) => {
                let mut host = FusedStudent::new(&student);
                let lengths = FusedStudent::lengths(&host.actor, host.aux.as_ref());
                host.adam = adam_from_bytes(bytes, &lengths).map_err(|e| corrupt(e.to_string()))?;
                Some(host)
            }
            (UpdateEngine::Fused, None, None) if header.iteration == 0 => {
                Some(FusedStudent::new(&student))
            }
            _ => None,
        };
        // The trained student goes with the normaliser it was trained with: a checkpoint past
        // iteration 0 without one continues raw whatever the config says.
        if header.iteration > 0 || header.student_norm.is_some() {
            self.student_norm = header.student_norm;
        }
        self.student = student;
        self.optim = optim;
        self.rng = header.rng;
        self.iteration = header.iteration;
        self.window = window;
        Ok(())
    }
}

/// A module's gradients as one flat f64 vector in visiting order (zeros where a parameter has
/// none), with a per-parameter presence flag, for the all-reduce.
struct GradFlatten<'a> {
    grads: Option<&'a GradientsParams>,
    values: Vec<f64>,
    present: Vec<f64>,
}

/// `module`'s gradients in `grads` (zeros for every parameter without `grads`: a rank with no
/// rows in a minibatch) as `(values, presence flags)`.
fn flatten_grads<M: Module>(grads: Option<&GradientsParams>, module: &M) -> (Vec<f64>, Vec<f64>) {
    let mut f = GradFlatten {
        grads,
        values: Vec::new(),
        present: Vec::new(),
    };
    module.visit(&mut f);
    (f.values, f.present)
}

impl ModuleVisitor for GradFlatten<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let n: usize = param.val().dims().iter().product();
        match self.grads.and_then(|g| g.get::<D>(param.id)) {
            Some(g) => {
                self.values.extend(to_vec(g).into_iter().map(f64::from));
                self.present.push(1.0);
            }
            None => {
                self.values.extend(std::iter::repeat_n(0.0, n));
                self.present.push(0.0);
            }
        }
    }
}

/// The inverse of [`GradFlatten`]: registers the (all-reduced) flat gradient of every parameter
/// that had one on some rank.
struct GradUnflatten<'a> {
    values: &'a [f64],
    present: &'a [f64],
    at: usize,
    k: usize,
    device: &'a Device,
    grads: GradientsParams,
}

impl GradUnflatten<'_> {
    fn into_grads<M: Module>(
        module: &M,
        values: &[f64],
        present: &[f64],
        device: &Device,
    ) -> GradientsParams {
        let mut u = GradUnflatten {
            values,
            present,
            at: 0,
            k: 0,
            device,
            grads: GradientsParams::new(),
        };
        module.visit(&mut u);
        u.grads
    }
}

impl ModuleVisitor for GradUnflatten<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let dims = param.val().dims();
        let n: usize = dims.iter().product();
        let values = &self.values[self.at..self.at + n];
        self.at += n;
        let present = self.present[self.k] > 0.0;
        self.k += 1;
        if present {
            let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
            let t = Tensor::<D>::from_data(burn::tensor::TensorData::new(v, dims), self.device);
            self.grads.register(param.id, t);
        }
    }
}

/// Every float parameter's values in visiting order (the ranks' weight checksum).
struct ParamValues(Vec<Vec<f32>>);

impl ModuleVisitor for ParamValues {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(to_vec(param.val()));
    }
}

#[cfg(test)]
mod tests {
    use super::DistillConfig;

    /// β starts at the configured share and falls linearly to 0 over the decay iterations.
    #[test]
    fn teacher_share_decays_linearly_to_zero() {
        let cfg = DistillConfig {
            teacher_action_share: 0.8,
            teacher_action_decay_iterations: 10,
            ..DistillConfig::default()
        };
        let shares: Vec<f64> = [0, 5, 10, 50].map(|i| cfg.teacher_share_at(i)).to_vec();
        assert_eq!(shares, vec![0.8, 0.4, 0.0, 0.0]);
        assert_eq!(DistillConfig::default().teacher_share_at(0), 0.0);
    }

    /// A hold keeps β at the share before the decay starts; a floor bounds it from below.
    #[test]
    fn teacher_share_holds_then_decays_to_its_floor() {
        let cfg = DistillConfig {
            teacher_action_share: 1.0,
            teacher_action_hold_iterations: 20,
            teacher_action_decay_iterations: 10,
            teacher_action_share_floor: 0.25,
            ..DistillConfig::default()
        };
        let shares: Vec<f64> = [0, 19, 20, 25, 28, 30, 500]
            .map(|i| cfg.teacher_share_at(i))
            .to_vec();
        assert_eq!(shares, vec![1.0, 1.0, 1.0, 0.5, 0.25, 0.25, 0.25]);
        let unheld = DistillConfig {
            teacher_action_hold_iterations: 0,
            teacher_action_share_floor: 0.0,
            ..cfg
        };
        assert_eq!(unheld.teacher_share_at(5), 0.5);
    }
}
