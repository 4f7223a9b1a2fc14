//! PPO: the clipped-surrogate loss, the update over epochs × minibatches, adaptive-KL lr.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use crate::collective::Distributed;
use crate::config::{LrSchedule, PpoConfig, UpdateEngine};
use crate::fused::{FusedPpo, HostActorCritic, InferenceBuffers, host_from_burn, write_to_burn};
use crate::policy::{ActorCritic, to_tensor, to_tensor1, to_vec};
use crate::random::permutation;
use crate::storage::RolloutStorage;
use crate::symmetry::SymmetryTerm;

// Shared with the fused engine; re-exported where PPO users look for them.
pub use crate::update_common::{HALF_LN_2PI, UpdateStats, adapt_learning_rate};

/// Gaussian log-density of `actions` `[B, A]` under `N(mean, exp(log_std)²)`, summed over `A` → `[B]`.
pub fn gaussian_log_prob(actions: Tensor<2>, mean: Tensor<2>, log_std: Tensor<2>) -> Tensor<1> {
    let z = (actions - mean) * log_std.clone().neg().exp();
    (z.square().mul_scalar(-0.5) - log_std)
        .sub_scalar(HALF_LN_2PI)
        .sum_dim(1)
        .squeeze_dim::<1>(1)
}

/// Entropy of the diagonal Gaussian, `Σ_a (log σ_a + ½ + ½ln2π)`, for `action_dim` actions.
///
/// `log_std` is `[1]` (shared by all actions) or `[action_dim]`.
pub fn gaussian_entropy(log_std: Tensor<1>, action_dim: usize) -> Tensor<1> {
    let n = log_std.dims()[0];
    let per = log_std.add_scalar(0.5 + HALF_LN_2PI).sum();
    per.mul_scalar((action_dim / n) as f32)
}

/// Clipped surrogate loss `mean(max(−A·ρ, −A·clip(ρ, 1−ε, 1+ε)))`, `ρ = exp(logp − old_logp)`.
pub fn surrogate_loss(
    log_prob: Tensor<1>,
    old_log_prob: Tensor<1>,
    advantages: Tensor<1>,
    clip: f32,
) -> Tensor<1> {
    let ratio = (log_prob - old_log_prob).exp();
    let s1 = ratio.clone() * advantages.clone().neg();
    let s2 = ratio.clamp(1.0 - clip, 1.0 + clip) * advantages.neg();
    s1.max_pair(s2).mean()
}

/// Value loss: `mean((V − R)²)`, or with clipping `mean(max((V − R)², (V_old + clip(V − V_old, ±ε) − R)²))`.
pub fn value_loss(
    values: Tensor<1>,
    old_values: Tensor<1>,
    returns: Tensor<1>,
    clip: f32,
    clipped: bool,
) -> Tensor<1> {
    let plain = (values.clone() - returns.clone()).square();
    if !clipped {
        return plain.mean();
    }
    let v_clip = old_values.clone() + (values - old_values).clamp(-clip, clip);
    let c = (v_clip - returns).square();
    plain.max_pair(c).mean()
}

/// Mean KL(old ‖ new) of diagonal Gaussians, as rsl_rl computes it for the adaptive lr.
pub fn gaussian_kl(
    old_mean: Tensor<2>,
    old_log_std: Tensor<2>,
    mean: Tensor<2>,
    log_std: Tensor<2>,
) -> Tensor<1> {
    let var = log_std.clone().mul_scalar(2.0).exp();
    let old_var = old_log_std.clone().mul_scalar(2.0).exp();
    let num = old_var + (old_mean - mean).square();
    let kl = (log_std - old_log_std) + num / var.mul_scalar(2.0);
    kl.sub_scalar(0.5).sum_dim(1).mean()
}

/// One minibatch uploaded to the device.
struct Minibatch {
    obs: Tensor<2>,
    critic_obs: Tensor<2>,
    actions: Tensor<2>,
    old_mean: Tensor<2>,
    old_log_std: Tensor<2>,
    old_log_prob: Tensor<1>,
    advantages: Tensor<1>,
    returns: Tensor<1>,
    old_values: Tensor<1>,
}

/// The PPO learner: model, Adam state and current learning rate.
pub struct Ppo {
    /// Actor-critic (on the autodiff device).
    pub model: ActorCritic,
    /// Adam with its moment estimates.
    pub optim: ModuleOptimizer,
    /// Current learning rate.
    pub learning_rate: f64,
    /// Hyperparameters.
    pub cfg: PpoConfig,
    /// Training (autodiff) device.
    pub device: Device,
    /// When set, updates train the critic only (value warm-up before fine-tuning a policy that
    /// comes with a fresh critic); the actor and the learning rate stay as they are.
    pub actor_frozen: bool,
    /// State of the fused CPU engine (its Adam moments), once it has run.
    pub fused: Option<FusedPpo>,
    /// The mirror loss of the next update (set by the runner from the task's mirror and the
    /// observation normaliser); none: plain PPO.
    pub symmetry: Option<SymmetryTerm>,
    inference: InferenceBuffers,
}

impl Ppo {
    /// Wraps a model; `device` must be an autodiff device.
    pub fn new(model: ActorCritic, cfg: PpoConfig, device: Device) -> Self {
        Self {
            model,
            optim: adam(&cfg),
            learning_rate: cfg.learning_rate,
            cfg,
            device,
            actor_frozen: false,
            fused: None,
            symmetry: None,
            inference: InferenceBuffers::default(),
        }
    }

    /// Runs `epochs × minibatches` gradient steps on a full storage with returns computed, with
    /// the configured engine.
    pub fn update(&mut self, storage: &RolloutStorage, rng: &mut ChaCha8Rng) -> UpdateStats {
        match self.cfg.engine {
            UpdateEngine::Burn => self.update_burn(storage, rng),
            UpdateEngine::Fused => self.update_fused(storage, rng),
        }
    }

    /// The fused learner with its host weights refreshed from the burn model (which may have
    /// been replaced since: a resume, a model handed in for fine-tuning).
    fn sync_fused(&mut self) {
        let host = host_from_burn(&self.model);
        match self.fused.as_mut() {
            Some(f) if same_layout(&f.net, &host) => f.net = host,
            _ => self.fused = Some(FusedPpo::new(host, self.cfg.adam_epsilon)),
        }
    }

    /// Actor means `[n, A]` and values `[n]` of `n` (normalised) observations for a rollout:
    /// on the fused engine's host network when that engine trains (faster on CPU), else burn.
    /// Call [`Ppo::begin_rollout`] first.
    pub fn act(&mut self, obs: &[f32], critic_obs: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        match (&mut self.fused, self.cfg.engine) {
            (Some(f), UpdateEngine::Fused) => f.infer(obs, critic_obs, n, &mut self.inference),
            _ => {
                let model = self.model.valid();
                let dev = self.device.clone().inner();
                let mean = to_vec(model.actor.mean(to_tensor(obs, n, obs.len() / n, &dev)));
                let values =
                    to_vec(model.value(to_tensor(critic_obs, n, critic_obs.len() / n, &dev)));
                (mean, values)
            }
        }
    }

    /// Values `[n]` of critic observations (the bootstrap after a rollout), as [`Ppo::act`].
    pub fn values(&mut self, critic_obs: &[f32], n: usize) -> Vec<f32> {
        match (&mut self.fused, self.cfg.engine) {
            (Some(f), UpdateEngine::Fused) => f.values(critic_obs, n, &mut self.inference),
            _ => {
                let dev = self.device.clone().inner();
                let t = to_tensor(critic_obs, n, critic_obs.len() / n, &dev);
                to_vec(self.model.valid().value(t))
            }
        }
    }

    /// Prepares [`Ppo::act`] for a rollout with the current model.
    pub fn begin_rollout(&mut self) {
        if self.cfg.engine == UpdateEngine::Fused {
            self.sync_fused();
        }
    }

    /// [`Ppo::update`] as one rank of a data-parallel run ([`crate::collective`]): the fused
    /// engine only (the burn path has no gradient hook).
    pub fn update_distributed(
        &mut self,
        storage: &RolloutStorage,
        rng: &mut ChaCha8Rng,
        dist: &Distributed,
    ) -> crate::Result<UpdateStats> {
        if self.cfg.engine != UpdateEngine::Fused {
            return Err(crate::LearnError::InvalidConfig(
                "a data-parallel run needs ppo.engine = \"fused\"".into(),
            ));
        }
        self.update_fused_on(storage, rng, Some(dist))
    }

    /// The update on the fused CPU engine: weights in from the burn model, out again after.
    fn update_fused(&mut self, storage: &RolloutStorage, rng: &mut ChaCha8Rng) -> UpdateStats {
        match self.update_fused_on(storage, rng, None) {
            Ok(stats) => stats,
            Err(_) => unreachable!("one process has no collective to fail"),
        }
    }

    /// [`Ppo::update_fused`] as one rank of `dist`'s run, or alone.
    fn update_fused_on(
        &mut self,
        storage: &RolloutStorage,
        rng: &mut ChaCha8Rng,
        dist: Option<&Distributed>,
    ) -> crate::Result<UpdateStats> {
        self.sync_fused();
        let Some(fused) = self.fused.as_mut() else {
            unreachable!("sync_fused leaves a learner");
        };
        fused.symmetry = self.symmetry.clone();
        let stats = fused.update_on(
            storage,
            rng,
            &mut self.learning_rate,
            &self.cfg,
            self.actor_frozen,
            dist,
        )?;
        self.model = write_to_burn(&fused.net, self.model.clone());
        Ok(stats)
    }

    /// The update with burn autodiff on the model's device.
    pub fn update_burn(&mut self, storage: &RolloutStorage, rng: &mut ChaCha8Rng) -> UpdateStats {
        let n = storage.len();
        let mb = n / self.cfg.num_mini_batches;
        let mut sum = UpdateStats::default();
        let mut count = 0.0f32;
        for _ in 0..self.cfg.num_learning_epochs {
            let perm = permutation(rng, n);
            for chunk in perm.chunks_exact(mb) {
                let batch = gather(storage, chunk, &self.device);
                let Some(s) = self.step(batch) else {
                    sum.skipped_steps += 1;
                    continue;
                };
                sum.surrogate_loss += s.surrogate_loss;
                sum.value_loss += s.value_loss;
                sum.entropy += s.entropy;
                sum.kl += s.kl;
                count += 1.0;
            }
        }
        let count = count.max(1.0);
        UpdateStats {
            surrogate_loss: sum.surrogate_loss / count,
            value_loss: sum.value_loss / count,
            entropy: sum.entropy / count,
            kl: sum.kl / count,
            symmetry_loss: 0.0,
            learning_rate: self.learning_rate,
            skipped_steps: sum.skipped_steps,
        }
    }

    /// One minibatch step; `None` (and no change at all) when its loss or gradient is not
    /// finite.
    fn step(&mut self, b: Minibatch) -> Option<UpdateStats> {
        let (loss, stats) = self.loss(b);
        if !stats.is_finite() {
            return None;
        }
        let cfg = &self.cfg;
        let mut grads = GradientsParams::from_grads(loss.backward(), &self.model);
        let actor_norm = clip_grad_norm(&mut grads, &self.model.actor, cfg.max_grad_norm);
        let critic_norm = clip_grad_norm(&mut grads, &self.model.critic, cfg.max_grad_norm);
        // A non-finite gradient leaves the weights, the optimiser and the lr untouched.
        if !(actor_norm.is_finite() && critic_norm.is_finite()) {
            return None;
        }
        if self.cfg.schedule == LrSchedule::Adaptive && !self.actor_frozen {
            self.learning_rate =
                adapt_learning_rate(self.learning_rate, stats.kl as f64, &self.cfg);
        }
        let model = self.model.clone();
        self.model = self.optim.step(self.learning_rate, model, grads);
        Some(UpdateStats {
            learning_rate: self.learning_rate,
            ..stats
        })
    }

    /// Gradients (before clipping) and loss terms of the minibatch `idx` of `storage`, by burn
    /// autodiff — the reference the fused engine is tested against.
    pub fn burn_gradients(
        &self,
        storage: &RolloutStorage,
        idx: &[usize],
    ) -> (HostActorCritic, UpdateStats) {
        let (loss, stats) = self.loss(gather(storage, idx, &self.device));
        let grads = GradientsParams::from_grads(loss.backward(), &self.model);
        let mut out = host_from_burn(&self.model);
        let mut read = GradReader {
            grads: &grads,
            out: Vec::new(),
        };
        self.model.visit(&mut read);
        for (dst, src) in out.tensors_mut().into_iter().zip(read.out) {
            match src {
                Some(g) => dst.copy_from_slice(&g),
                None => dst.fill(0.0),
            }
        }
        (out, stats)
    }

    /// The minibatch loss and its terms (the learning rate field is the current one).
    fn loss(&self, b: Minibatch) -> (Tensor<1>, UpdateStats) {
        let cfg = &self.cfg;
        let actor = &self.model.actor;
        let mean = actor.mean(b.obs);
        let log_std = actor.log_std_row();
        let kl: f32 = gaussian_kl(
            b.old_mean,
            b.old_log_std,
            mean.clone().detach(),
            log_std.clone().detach(),
        )
        .into_scalar();
        let logp = gaussian_log_prob(b.actions, mean.clone(), log_std);
        let surr = surrogate_loss(logp, b.old_log_prob, b.advantages, cfg.clip_param);
        let values = self.model.value(b.critic_obs);
        let vloss = value_loss(
            values,
            b.old_values,
            b.returns,
            cfg.clip_param,
            cfg.use_clipped_value_loss,
        );
        let ent = gaussian_entropy(actor.log_std.val(), mean.dims()[1]);
        let loss = if self.actor_frozen {
            vloss.clone().mul_scalar(cfg.value_loss_coef)
        } else {
            surr.clone() + vloss.clone().mul_scalar(cfg.value_loss_coef)
                - ent.clone().mul_scalar(cfg.entropy_coef)
        };
        let stats = UpdateStats {
            surrogate_loss: surr.into_scalar(),
            value_loss: vloss.into_scalar(),
            entropy: ent.into_scalar(),
            kl,
            symmetry_loss: 0.0,
            learning_rate: self.learning_rate,
            skipped_steps: 0,
        };
        (loss, stats)
    }
}

/// Whether two host networks have tensors of the same lengths (Adam state carries over).
fn same_layout(a: &HostActorCritic, b: &HostActorCritic) -> bool {
    let lengths = |n: &HostActorCritic| n.tensors().iter().map(|t| t.len()).collect::<Vec<_>>();
    lengths(a) == lengths(b)
}

/// Adam with PyTorch's ε (no burn-side clipping: [`clip_grad_norm`] does the global norm).
pub fn adam(cfg: &PpoConfig) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(cfg.adam_epsilon).init()
}

fn gather(s: &RolloutStorage, idx: &[usize], device: &Device) -> Minibatch {
    let rows = |src: &[f32], w: usize| -> Tensor<2> {
        let mut v = Vec::with_capacity(idx.len() * w);
        for &i in idx {
            v.extend_from_slice(&src[i * w..(i + 1) * w]);
        }
        to_tensor(&v, idx.len(), w, device)
    };
    let col = |src: &[f32]| -> Tensor<1> {
        let v: Vec<f32> = idx.iter().map(|&i| src[i]).collect();
        to_tensor1(&v, device)
    };
    let a = s.action_dim;
    Minibatch {
        obs: rows(&s.obs, s.obs_dim),
        critic_obs: rows(&s.critic_obs, s.critic_obs_dim),
        actions: rows(&s.actions, a),
        old_mean: rows(&s.action_mean, a),
        old_log_std: to_tensor(&s.log_std, 1, a, device),
        old_log_prob: col(&s.log_prob),
        advantages: col(&s.advantages),
        returns: col(&s.returns),
        old_values: col(&s.values),
    }
}

/// Scales the gradients of `module`'s parameters so that their global L2 norm is at most
/// `max_norm` (as `torch.nn.utils.clip_grad_norm_`); returns the norm before clipping.
pub fn clip_grad_norm<M: Module>(grads: &mut GradientsParams, module: &M, max_norm: f32) -> f32 {
    let mut sq = SquaredNorm {
        grads,
        parts: Vec::new(),
    };
    module.visit(&mut sq);
    if sq.parts.is_empty() {
        return 0.0;
    }
    let total: f32 = Tensor::cat(sq.parts, 0).sum().into_scalar();
    let norm = total.sqrt();
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        module.visit(&mut Scale { grads, coef });
    }
    norm
}

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    parts: Vec<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id) {
            self.parts.push(g.square().sum());
        }
    }
}

/// Reads every float parameter's gradient (if any) in visiting order.
struct GradReader<'a> {
    grads: &'a GradientsParams,
    out: Vec<Option<Vec<f32>>>,
}

impl ModuleVisitor for GradReader<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = self.grads.get::<D>(param.id).map(crate::policy::to_vec);
        self.out.push(g);
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    coef: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, g.mul_scalar(self.coef));
        }
    }
}
