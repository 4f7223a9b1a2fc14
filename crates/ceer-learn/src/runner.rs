//! The on-policy training loop: rollouts → GAE → PPO update, plus evaluation.

use std::collections::VecDeque;

use burn::module::Module;
use burn::tensor::Device;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::collective::{Distributed, checksum};
use crate::config::TrainConfig;
use crate::deterministic::DeterministicPolicy;
use crate::device::train_device;
use crate::error::{LearnError, Result};
use crate::normalizer::RunningNorm;
use crate::policy::{ActorCritic, HALF_LN_2PI_F64};
use crate::ppo::Ppo;
use crate::random::{rng_from_seed, standard_normal};
use crate::storage::{RolloutStorage, Transition};
use crate::symmetry::{NormalizedMirror, SymmetryTerm};
use crate::vec_env::{EpisodeInfo, Observations, VecEnv};

/// Window of finished episodes behind `mean_return` (as rsl_rl's reward buffer).
pub const RETURN_WINDOW: usize = 100;

/// What one iteration logged.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iterations completed (1-based).
    pub iteration: usize,
    /// Environment steps so far (all envs).
    pub env_steps: u64,
    /// Mean return of the last [`RETURN_WINDOW`] finished episodes.
    pub mean_return: Option<f64>,
    /// Mean length of those episodes.
    pub mean_episode_length: Option<f64>,
    /// Episodes that ended in this iteration.
    pub episodes_ended: usize,
    /// Sum of the returns of those episodes.
    pub episode_return_sum: f64,
    /// Mean surrogate loss.
    pub surrogate_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Weighted mirror loss of the update (0 without one; absent from older checkpoints).
    #[serde(default)]
    pub symmetry_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean KL(old ‖ new).
    pub kl: f64,
    /// Learning rate after the update.
    pub learning_rate: f64,
    /// Mean action standard deviation.
    pub action_std: f64,
    /// Minibatch steps of this update skipped for a non-finite loss or gradient.
    #[serde(default)]
    pub skipped_updates: u32,
    /// Wall-clock seconds of this iteration (not deterministic).
    pub iteration_s: f64,
    /// Environment steps per second in this iteration (not deterministic).
    pub steps_per_s: f64,
    /// Seconds of this iteration spent stepping the environments (not deterministic).
    #[serde(default)]
    pub env_s: f64,
    /// Seconds spent in rollout inference: normalising observations, the actor and critic
    /// forward passes and sampling actions (not deterministic).
    #[serde(default)]
    pub inference_s: f64,
    /// Seconds spent computing returns and in the PPO update (not deterministic).
    #[serde(default)]
    pub update_s: f64,
    /// Seconds the caller spent after the iteration logging and checkpointing it (not
    /// deterministic; see [`Runner::add_logging_time`]).
    #[serde(default)]
    pub logging_s: f64,
    /// Seconds of this iteration spent in a data-parallel run's collective operations (the
    /// all-reduces of the normaliser, the advantages and every minibatch, waiting for the
    /// slowest rank included; 0 in one process; not deterministic).
    #[serde(default)]
    pub collective_s: f64,
    /// How many of the episodes that ended in this iteration ended by each cause
    /// ([`EpisodeInfo::end`]), in first-seen order; empty where the environment names none.
    #[serde(default)]
    pub episode_ends: Vec<(String, usize)>,
    /// Per reward term (the environment's [`VecEnv::reward_term_names`]), the sum over the
    /// episodes that ended in this iteration of the term's episode sum; empty for tasks without
    /// named terms (and in histories written before terms were logged).
    #[serde(default)]
    pub reward_term_sums: Vec<(String, f64)>,
}

impl IterationMetrics {
    /// A copy without the wall-clock fields, for exact comparisons.
    pub fn without_timing(&self) -> Self {
        Self {
            iteration_s: 0.0,
            steps_per_s: 0.0,
            env_s: 0.0,
            inference_s: 0.0,
            update_s: 0.0,
            logging_s: 0.0,
            collective_s: 0.0,
            ..self.clone()
        }
    }

    /// Mean per-episode sum of reward term `name` over the episodes that ended in this
    /// iteration (`None` when none ended or the term is not logged).
    pub fn reward_term_mean(&self, name: &str) -> Option<f64> {
        let (_, sum) = self.reward_term_sums.iter().find(|(n, _)| n == name)?;
        (self.episodes_ended > 0).then(|| sum / self.episodes_ended as f64)
    }

    /// The share of the episodes that ended in this iteration that ended by `cause` (`None`
    /// when none ended, or when no cause was recorded: an environment that names none, or a
    /// history written before causes were logged).
    pub fn episode_end_share(&self, cause: &str) -> Option<f64> {
        if self.episode_ends.is_empty() {
            return None;
        }
        let count = self
            .episode_ends
            .iter()
            .find(|(n, _)| n == cause)
            .map_or(0, |(_, c)| *c);
        (self.episodes_ended > 0).then(|| count as f64 / self.episodes_ended as f64)
    }
}

/// What a rollout's finished episodes add up to.
#[derive(Debug, Clone, Default, PartialEq)]
struct EpisodeTotals {
    ended: usize,
    return_sum: f64,
    /// Per reward term, the sum of its episode sums.
    term_sums: Vec<f64>,
    /// Episodes per end cause, in first-seen order.
    ends: Vec<(String, usize)>,
    /// Seconds in `VecEnv::step`.
    env_s: f64,
    /// Seconds in normalisation, forward passes and sampling.
    inference_s: f64,
}

impl EpisodeTotals {
    fn new(n_terms: usize) -> Self {
        Self {
            term_sums: vec![0.0; n_terms],
            ..Self::default()
        }
    }

    fn add(&mut self, episodes: &[EpisodeInfo]) {
        self.ended += episodes.len();
        for e in episodes {
            self.return_sum += e.ret;
            for (sum, v) in self.term_sums.iter_mut().zip(&e.reward_terms) {
                *sum += v;
            }
            if e.end.is_empty() {
                continue;
            }
            crate::vec_env::count_episode_end(&mut self.ends, e.end);
        }
    }
}

/// The PPO runner (one per training run).
pub struct Runner<E: VecEnv> {
    /// The environments.
    pub env: E,
    /// The full configuration.
    pub cfg: TrainConfig,
    /// Learner (model + optimiser).
    pub ppo: Ppo,
    /// Actor observation normaliser (if enabled).
    pub obs_norm: Option<RunningNorm>,
    /// Critic observation normaliser (if enabled).
    pub critic_norm: Option<RunningNorm>,
    /// Rollout buffers.
    pub storage: RolloutStorage,
    /// Sampling and minibatch RNG.
    pub rng: ChaCha8Rng,
    /// Iterations completed.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Current raw observations.
    pub obs: Observations,
    /// Last finished episodes `(return, length)`.
    pub recent: VecDeque<(f64, usize)>,
    /// One row per completed iteration.
    pub history: Vec<IterationMetrics>,
    /// This process's place in a data-parallel run ([`Runner::set_distributed`]); none: the
    /// run is this process alone.
    pub dist: Option<Distributed>,
    /// Observation features with a fixed normalisation ([`RunningNorm::pin`]); not part of
    /// the checkpoint (the caller sets them from its config after building or resuming).
    pub pinned: PinnedFeatures,
}

/// Features of the actor and critic observations normalised with mean 0 and a fixed standard
/// deviation instead of their running statistics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PinnedFeatures {
    /// Indices into the actor observation.
    pub actor: Vec<usize>,
    /// Indices into the critic observation.
    pub critic: Vec<usize>,
    /// Their standard deviation (in the observation's units).
    pub std: f64,
}

/// Checks that an environment has the widths the runner was built for.
pub fn check_env_dims(env: &dyn VecEnv, num_envs: usize) -> Result<()> {
    if env.num_envs() != num_envs {
        return Err(LearnError::Env(format!(
            "config has {num_envs} envs, environment has {}",
            env.num_envs()
        )));
    }
    Ok(())
}

impl<E: VecEnv> Runner<E> {
    /// A fresh run: networks initialised from `cfg.runner.seed`, environments reset.
    pub fn new(mut env: E, cfg: TrainConfig) -> Result<Self> {
        cfg.validate()?;
        check_env_dims(&env, cfg.runner.num_envs)?;
        let device = train_device(&cfg.runner.device)?;
        let mut rng = rng_from_seed(cfg.runner.seed, 0);
        let model = ActorCritic::new(
            &cfg.policy,
            env.obs_dim(),
            env.critic_obs_dim(),
            env.action_dim(),
            &mut rng,
            &device,
        );
        let obs = env.reset();
        if cfg.runner.init_at_random_ep_len {
            env.randomize_episode_progress();
        }
        let norm = |d: usize| cfg.policy.obs_normalization.then(|| RunningNorm::new(d));
        Ok(Self {
            obs_norm: norm(env.obs_dim()),
            critic_norm: norm(env.critic_obs_dim()),
            storage: RolloutStorage::new(
                cfg.ppo.num_steps_per_env,
                env.num_envs(),
                env.obs_dim(),
                env.critic_obs_dim(),
                env.action_dim(),
            ),
            ppo: Ppo::new(model, cfg.ppo.clone(), device),
            env,
            cfg,
            rng,
            iteration: 0,
            env_steps: 0,
            obs,
            recent: VecDeque::new(),
            history: Vec::new(),
            dist: None,
            pinned: PinnedFeatures::default(),
        })
    }

    /// Inference device (the training device without autodiff).
    pub fn inference_device(&self) -> Device {
        self.ppo.device.clone().inner()
    }

    /// Environment steps of one iteration (over all ranks of a data-parallel run).
    pub fn steps_per_iteration(&self) -> u64 {
        let envs = self
            .dist
            .as_ref()
            .map_or(self.env.num_envs(), |d| d.global_envs);
        (self.cfg.ppo.num_steps_per_env * envs) as u64
    }

    /// Makes this runner one rank of a data-parallel run: its environments must be the
    /// global environments `dist.envs` (their random streams keyed by the global index), and
    /// every rank must have been built from the same config and seed. Call before the first
    /// iteration.
    pub fn set_distributed(&mut self, dist: Distributed) -> Result<()> {
        if self.env.num_envs() != dist.envs.len() {
            return Err(LearnError::Env(format!(
                "rank {} steps environments {:?} ({} of {}), its environment has {}",
                dist.collective.rank(),
                dist.envs,
                dist.envs.len(),
                dist.global_envs,
                self.env.num_envs()
            )));
        }
        if self.cfg.ppo.engine != crate::config::UpdateEngine::Fused {
            return Err(LearnError::InvalidConfig(
                "a data-parallel run needs ppo.engine = \"fused\"".into(),
            ));
        }
        self.dist = Some(dist);
        Ok(())
    }

    /// Runs `iterations` iterations, calling `on_iter` after each (logging, checkpoints).
    pub fn learn(
        &mut self,
        iterations: usize,
        mut on_iter: impl FnMut(&Self, &IterationMetrics) -> Result<()>,
    ) -> Result<()> {
        for _ in 0..iterations {
            let m = self.iterate()?;
            let start = std::time::Instant::now();
            on_iter(self, &m)?;
            self.add_logging_time(start.elapsed().as_secs_f64());
        }
        Ok(())
    }

    /// One iteration: collect `T × N` transitions, compute returns, update. An environment
    /// step that fails ([`VecEnv::try_step`]) ends it with [`LearnError::EnvStep`], before the
    /// update: the model, optimiser and history stay as they were after the last iteration
    /// (the observation normaliser has seen the failed rollout's steps).
    pub fn iterate(&mut self) -> Result<IterationMetrics> {
        let start = std::time::Instant::now();
        let totals = self.collect_rollout()?;
        let update_start = std::time::Instant::now();
        self.compute_returns()?;
        self.ppo.symmetry = self.symmetry_term()?;
        let stats = match &self.dist {
            Some(d) => self
                .ppo
                .update_distributed(&self.storage, &mut self.rng, d)?,
            None => self.ppo.update(&self.storage, &mut self.rng),
        };
        if self.cfg.policy.max_std > 0.0 {
            self.ppo.model.actor.cap_std(self.cfg.policy.max_std);
        }
        self.check_ranks_agree()?;
        let update_s = update_start.elapsed().as_secs_f64();
        self.iteration += 1;
        self.env_steps += self.steps_per_iteration();
        let secs = start.elapsed().as_secs_f64();
        let log_std = self.ppo.model.actor.log_std_vec();
        let m = IterationMetrics {
            iteration: self.iteration,
            env_steps: self.env_steps,
            mean_return: mean(self.recent.iter().map(|r| r.0)),
            mean_episode_length: mean(self.recent.iter().map(|r| r.1 as f64)),
            episodes_ended: totals.ended,
            episode_return_sum: totals.return_sum,
            surrogate_loss: stats.surrogate_loss as f64,
            value_loss: stats.value_loss as f64,
            symmetry_loss: stats.symmetry_loss as f64,
            entropy: stats.entropy as f64,
            kl: stats.kl as f64,
            learning_rate: stats.learning_rate,
            skipped_updates: stats.skipped_steps,
            action_std: log_std.iter().map(|&l| (l as f64).exp()).sum::<f64>()
                / log_std.len() as f64,
            iteration_s: secs,
            steps_per_s: self.steps_per_iteration() as f64 / secs.max(1e-9),
            env_s: totals.env_s,
            inference_s: totals.inference_s,
            update_s,
            logging_s: 0.0,
            collective_s: self
                .dist
                .as_ref()
                .map_or(0.0, Distributed::take_collective_s),
            episode_ends: totals.ends,
            reward_term_sums: self
                .env
                .reward_term_names()
                .into_iter()
                .zip(totals.term_sums)
                .collect(),
        };
        self.history.push(m.clone());
        Ok(m)
    }

    /// The mirror loss of this update: the task's mirror in the observation normaliser's
    /// current coordinates, when `ppo.symmetry_coef > 0`.
    fn symmetry_term(&self) -> Result<Option<SymmetryTerm>> {
        let coef = self.cfg.ppo.symmetry_coef;
        if coef <= 0.0 {
            return Ok(None);
        }
        let mirror = self.env.mirror().map_err(|why| {
            LearnError::InvalidConfig(format!(
                "ppo.symmetry_coef > 0 needs the task's left–right mirror: {why}"
            ))
        })?;
        mirror
            .check(self.env.obs_dim(), self.env.action_dim())
            .map_err(LearnError::Env)?;
        Ok(Some(SymmetryTerm {
            obs: NormalizedMirror::new(&mirror.obs, self.obs_norm.as_ref()),
            action: mirror.action,
            coef,
        }))
    }

    /// Every `check_every` iterations of a data-parallel run, the ranks compare a checksum of
    /// their weights.
    fn check_ranks_agree(&self) -> Result<()> {
        let Some(d) = &self.dist else {
            return Ok(());
        };
        if d.check_every == 0 || !(self.iteration + 1).is_multiple_of(d.check_every) {
            return Ok(());
        }
        let fused = self.ppo.fused.as_ref().ok_or_else(|| {
            LearnError::Collective("the fused learner is missing after an update".into())
        })?;
        d.check_agreement(checksum(&fused.net.tensors()), self.iteration + 1)
    }

    fn normalized(&mut self, update: bool) -> Result<(Vec<f32>, Vec<f32>)> {
        let mut obs = self.obs.obs.clone();
        let mut cobs = self.obs.critic_obs.clone();
        for (norm, x, pinned) in [
            (&mut self.obs_norm, &mut obs, &self.pinned.actor),
            (&mut self.critic_norm, &mut cobs, &self.pinned.critic),
        ] {
            if let Some(n) = norm {
                if update {
                    match &self.dist {
                        Some(d) => n.update_distributed(x, d)?,
                        None => n.update(x),
                    }
                }
                n.pin(pinned, self.pinned.std);
                n.normalize(x);
            }
        }
        Ok((obs, cobs))
    }

    /// Samples this process's actions: with a data-parallel run every rank draws the noise of
    /// all global environments in order and keeps its own rows, so an environment's actions do
    /// not depend on the number of ranks (and the ranks' generators stay in step).
    fn sample(&mut self, mean: &[f32], log_std: &[f32], a: usize) -> (Vec<f32>, Vec<f32>) {
        let Some(d) = &self.dist else {
            return sample_actions(mean, log_std, a, &mut self.rng);
        };
        let before = d.envs.start * a;
        let after = (d.global_envs - d.envs.end) * a;
        (0..before).for_each(|_| {
            standard_normal(&mut self.rng);
        });
        let out = sample_actions(mean, log_std, a, &mut self.rng);
        (0..after).for_each(|_| {
            standard_normal(&mut self.rng);
        });
        out
    }

    fn collect_rollout(&mut self) -> Result<EpisodeTotals> {
        self.ppo.begin_rollout();
        let (n, a) = (self.env.num_envs(), self.env.action_dim());
        let log_std = self.ppo.model.actor.log_std_vec();
        self.storage.clear();
        self.storage.log_std.copy_from_slice(&log_std);
        let mut totals = EpisodeTotals::new(self.env.reward_term_names().len());
        for _ in 0..self.cfg.ppo.num_steps_per_env {
            let inference_start = std::time::Instant::now();
            let (obs, cobs) = self.normalized(true)?;
            let (mean, values) = self.ppo.act(&obs, &cobs, n);
            let (actions, log_prob) = self.sample(&mean, &log_std, a);
            let env_start = std::time::Instant::now();
            totals.inference_s += (env_start - inference_start).as_secs_f64();
            let step = self
                .env
                .try_step(&actions)
                .map_err(|message| LearnError::EnvStep {
                    iteration: self.iteration + 1,
                    message,
                })?;
            totals.env_s += env_start.elapsed().as_secs_f64();
            self.storage.add(
                &Transition {
                    obs: &obs,
                    critic_obs: &cobs,
                    actions: &actions,
                    action_mean: &mean,
                    log_prob: &log_prob,
                    values: &values,
                    rewards: &step.rewards,
                    terminated: &step.terminated,
                    truncated: &step.truncated,
                },
                self.cfg.ppo.gamma,
            );
            totals.add(&step.episodes);
            self.record_episodes(&step.episodes);
            self.obs = step.obs;
        }
        Ok(totals)
    }

    /// Bootstraps the rollout's returns and advantages from the critic's values of the
    /// current observations.
    fn compute_returns(&mut self) -> Result<()> {
        let (_, cobs) = self.normalized(false)?;
        let last = self.ppo.values(&cobs, self.env.num_envs());
        let p = &self.cfg.ppo;
        let Some(d) = &self.dist else {
            self.storage
                .compute_returns(&last, p.gamma, p.lam, p.normalize_advantage);
            return Ok(());
        };
        self.storage.compute_returns(&last, p.gamma, p.lam, false);
        if p.normalize_advantage {
            normalize_over_ranks(&mut self.storage.advantages, d)?;
        }
        Ok(())
    }

    /// Adds `secs` of the caller's logging and checkpointing to the last iteration's
    /// `logging_s` (outside its `iteration_s`, which times [`Runner::iterate`] alone).
    pub fn add_logging_time(&mut self, secs: f64) {
        if let Some(m) = self.history.last_mut() {
            m.logging_s += secs;
        }
    }

    fn record_episodes(&mut self, eps: &[EpisodeInfo]) {
        for e in eps {
            if self.recent.len() == RETURN_WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back((e.ret, e.length));
        }
    }

    /// Deterministic (mean-action) evaluation: the first episode of every environment of `env`.
    pub fn evaluate(&self, env: &mut dyn VecEnv, max_steps: usize) -> Result<Vec<f64>> {
        let mut policy = DeterministicPolicy::new(&self.ppo.model.valid(), self.obs_norm.clone())?;
        evaluate_policy(&mut policy, env, max_steps)
    }

    /// A run that starts from a given model (e.g. a distilled student) instead of a fresh one.
    pub fn from_model(env: E, cfg: TrainConfig, model: ActorCritic) -> Result<Self> {
        let mut r = Self::new(env, cfg)?;
        let (want, have) = (r.ppo.model.shape(), model.shape());
        if want != have {
            return Err(LearnError::Env(format!(
                "model shape {have:?} does not fit this environment/config {want:?}"
            )));
        }
        r.ppo.model = model.fork(&r.ppo.device).train();
        Ok(r)
    }

    /// Mean return of the episodes that ended in iterations after `fraction` of the run so far
    /// (e.g. 0.9 → the last 10 %).
    pub fn train_return_after(&self, fraction: f64) -> Option<f64> {
        let threshold = fraction * self.env_steps as f64;
        let rows = self
            .history
            .iter()
            .filter(|m| (m.env_steps - self.steps_per_iteration()) as f64 >= threshold);
        let (n, s) = rows.fold((0usize, 0.0), |(n, s), m| {
            (n + m.episodes_ended, s + m.episode_return_sum)
        });
        (n > 0).then(|| s / n as f64)
    }
}

/// Runs `policy`'s mean action on `env` until every environment has finished one episode (or
/// `max_steps`), returning those first-episode returns; an error when the policy does not fit
/// the environment's observations.
pub fn evaluate_policy(
    policy: &mut DeterministicPolicy,
    env: &mut dyn VecEnv,
    max_steps: usize,
) -> Result<Vec<f64>> {
    let n = env.num_envs();
    let mut returns: Vec<Option<f64>> = vec![None; n];
    let mut o = env.reset();
    for _ in 0..max_steps {
        let mean = policy.act(&o.obs)?;
        let step = env.try_step(&mean).map_err(|message| LearnError::EnvStep {
            iteration: 0,
            message,
        })?;
        for ep in &step.episodes {
            returns[ep.env].get_or_insert(ep.ret);
        }
        o = step.obs;
        if returns.iter().all(Option::is_some) {
            break;
        }
    }
    Ok(returns.into_iter().flatten().collect())
}

fn mean(it: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, s) = it.fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    (n > 0).then(|| s / n as f64)
}

/// Samples `a = μ + σ·ξ` per row and returns the actions with their Gaussian log-probabilities.
pub fn sample_actions(
    mean: &[f32],
    log_std: &[f32],
    action_dim: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<f32>, Vec<f32>) {
    let mut actions = Vec::with_capacity(mean.len());
    let mut logp = Vec::with_capacity(mean.len() / action_dim);
    for row in mean.chunks(action_dim) {
        let mut lp = 0.0f64;
        for (j, &mu) in row.iter().enumerate() {
            let xi = standard_normal(rng);
            let ls = log_std[j] as f64;
            let act = (mu as f64 + ls.exp() * xi) as f32;
            let z = (act as f64 - mu as f64) / ls.exp();
            lp += -0.5 * z * z - ls - HALF_LN_2PI_F64;
            actions.push(act);
        }
        logp.push(lp as f32);
    }
    (actions, logp)
}

/// [`crate::storage::normalize_in_place`] over the samples of every rank: the global mean and
/// unbiased std (two all-reduces).
fn normalize_over_ranks(x: &mut [f32], d: &Distributed) -> Result<()> {
    let mut sums = [x.len() as f64, x.iter().map(|&v| v as f64).sum::<f64>()];
    d.sum(&mut sums, "the advantages' mean")?;
    let (n, mean) = (sums[0], sums[1] / sums[0].max(1.0));
    let mut sq = [x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>()];
    d.sum(&mut sq, "the advantages' variance")?;
    let denom = (sq[0] / (n - 1.0).max(1.0)).sqrt() + 1e-8;
    x.iter_mut()
        .for_each(|v| *v = ((*v as f64 - mean) / denom) as f32);
    Ok(())
}
