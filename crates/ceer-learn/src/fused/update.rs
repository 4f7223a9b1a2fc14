//! The PPO update on host buffers: minibatch gather, loss and its analytic gradient, per-network
//! gradient-norm clipping and Adam — the same computation as [`crate::ppo::Ppo`]'s burn path.

use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::mlp::{Activations, BackwardScratch, DenseMlp};
use crate::collective::Distributed;
use crate::config::{LrSchedule, PpoConfig};
use crate::random::permutation;
use crate::storage::RolloutStorage;
use crate::symmetry::SymmetryTerm;
use crate::update_common::{HALF_LN_2PI, UpdateStats, adapt_learning_rate};

/// Actor mean network, log-std and critic on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostActorCritic {
    /// Mean network `[obs, hidden…, actions]`.
    pub actor: DenseMlp,
    /// Log-std, `[1]` (shared) or `[actions]`.
    pub log_std: Vec<f32>,
    /// Value network `[critic_obs, hidden…, 1]`.
    pub critic: DenseMlp,
}

impl HostActorCritic {
    /// Zeros of the same shape (a gradient buffer).
    pub fn zeros_like(&self) -> Self {
        Self {
            actor: DenseMlp::zeros(&self.actor.dims),
            log_std: vec![0.0; self.log_std.len()],
            critic: DenseMlp::zeros(&self.critic.dims),
        }
    }

    /// Parameter tensors in burn's visiting order: actor layers, log-std, critic layers.
    pub fn tensors(&self) -> Vec<&[f32]> {
        let mut t = self.actor.tensors();
        t.push(&self.log_std);
        t.extend(self.critic.tensors());
        t
    }

    /// Mutable tensors in the order of [`HostActorCritic::tensors`].
    pub fn tensors_mut(&mut self) -> Vec<&mut [f32]> {
        let mut t = self.actor.tensors_mut();
        t.push(&mut self.log_std);
        t.extend(self.critic.tensors_mut());
        t
    }

    /// Tensors of the actor (mean network and log-std): the first this many of `tensors()`.
    pub fn num_actor_tensors(&self) -> usize {
        2 * self.actor.num_layers() + 1
    }
}

/// Adam moments of one parameter tensor (burn's `AdaptiveMomentumState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdamMoments {
    /// Steps taken (0 = no state yet).
    pub time: u64,
    /// First moment.
    pub moment_1: Vec<f32>,
    /// Second moment.
    pub moment_2: Vec<f32>,
}

/// Adam with burn's update rule and PyTorch's defaults (β = 0.9, 0.999).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// ε of the denominator.
    pub epsilon: f32,
    /// One entry per parameter tensor, in [`HostActorCritic::tensors`] order.
    pub moments: Vec<AdamMoments>,
}

const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;

impl Adam {
    /// Fresh state for tensors of the given lengths.
    pub fn new(epsilon: f32, lengths: &[usize]) -> Self {
        Self {
            epsilon,
            moments: lengths
                .iter()
                .map(|&n| AdamMoments {
                    time: 0,
                    moment_1: vec![0.0; n],
                    moment_2: vec![0.0; n],
                })
                .collect(),
        }
    }

    /// One step on tensor `index`: burn's `AdaptiveMomentum` (bias corrections folded into the
    /// step size and ε, in `f32`), then `p ← p − lr · Δ`.
    pub fn step_tensor(&mut self, index: usize, lr: f64, param: &mut [f32], grad: &[f32]) {
        let st = &mut self.moments[index];
        st.time += 1;
        let time = st.time as i32;
        let bc2_sqrt = (1.0 - BETA_2.powi(time)).sqrt();
        let factor = bc2_sqrt / (1.0 - BETA_1.powi(time));
        let eps = self.epsilon * bc2_sqrt;
        let lr = lr as f32;
        for (((p, &g), m), v) in param
            .iter_mut()
            .zip(grad)
            .zip(st.moment_1.iter_mut())
            .zip(st.moment_2.iter_mut())
        {
            // From zero moments this equals burn's first step, `m = (1 − β₁) g`, exactly.
            *m = *m * BETA_1 + g * (1.0 - BETA_1);
            *v = *v * BETA_2 + g * g * (1.0 - BETA_2);
            *p -= lr * (*m * factor / (v.sqrt() + eps));
        }
    }
}

/// Preallocated buffers of one minibatch step.
#[derive(Debug, Default, Clone)]
struct Workspace {
    obs: Vec<f32>,
    critic_obs: Vec<f32>,
    actions: Vec<f32>,
    old_mean: Vec<f32>,
    old_log_prob: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    old_values: Vec<f32>,
    actor_acts: Activations,
    critic_acts: Activations,
    d_mean: Vec<f32>,
    d_value: Vec<f32>,
    scratch: BackwardScratch,
    /// The mirror loss's buffers: mirrored observations, their forward pass, the targets
    /// `M_a μ(o)`, the output gradient and the mirrored branch's actor gradient.
    mirror_obs: Vec<f32>,
    mirror_acts: Activations,
    mirror_target: Vec<f32>,
    d_mirror: Vec<f32>,
    mirror_grads: Option<DenseMlp>,
}

/// Activations of rollout inference, kept between calls so that nothing is reallocated.
#[derive(Debug, Default, Clone)]
pub struct InferenceBuffers {
    actor: Activations,
    critic: Activations,
}

/// The fused CPU learner: host copy of the networks, Adam state and buffers.
#[derive(Debug, Clone)]
pub struct FusedPpo {
    /// Current parameters.
    pub net: HostActorCritic,
    /// Gradients of the last minibatch.
    pub grads: HostActorCritic,
    /// Optimiser state.
    pub adam: Adam,
    /// The mirror loss of the next updates ([`crate::symmetry`]); none: plain PPO.
    pub symmetry: Option<SymmetryTerm>,
    ws: Workspace,
    shards: Vec<ShardState>,
}

/// Loss terms of one minibatch.
#[derive(Debug, Clone, Copy, Default)]
struct MinibatchStats {
    surrogate: f64,
    value: f64,
    entropy: f64,
    kl: f64,
    symmetry: f64,
}

impl MinibatchStats {
    /// These terms divided by `count` (a mean of summed minibatches), as the update reports them.
    fn mean(self, count: f64, learning_rate: f64) -> UpdateStats {
        UpdateStats {
            surrogate_loss: (self.surrogate / count) as f32,
            value_loss: (self.value / count) as f32,
            entropy: (self.entropy / count) as f32,
            kl: (self.kl / count) as f32,
            symmetry_loss: (self.symmetry / count) as f32,
            learning_rate,
            skipped_steps: 0,
        }
    }
}

impl FusedPpo {
    /// A learner for `net` with fresh Adam moments.
    pub fn new(net: HostActorCritic, adam_epsilon: f32) -> Self {
        let lengths: Vec<usize> = net.tensors().iter().map(|t| t.len()).collect();
        Self {
            grads: net.zeros_like(),
            adam: Adam::new(adam_epsilon, &lengths),
            net,
            symmetry: None,
            ws: Workspace::default(),
            shards: Vec::new(),
        }
    }

    /// `epochs × minibatches` steps over `storage`, drawing the minibatch order from `rng`
    /// exactly as the burn path does; `learning_rate` follows the adaptive schedule.
    pub fn update(
        &mut self,
        storage: &RolloutStorage,
        rng: &mut ChaCha8Rng,
        learning_rate: &mut f64,
        cfg: &PpoConfig,
        actor_frozen: bool,
    ) -> UpdateStats {
        match self.update_on(storage, rng, learning_rate, cfg, actor_frozen, None) {
            Ok(stats) => stats,
            Err(_) => unreachable!("one process has no collective to fail"),
        }
    }

    /// [`FusedPpo::update`] as one rank of a data-parallel run (`dist`, see
    /// [`crate::collective`]): the minibatches are those of the global batch (`storage` holds
    /// this rank's environments), each minibatch's gradient and loss terms are summed over the
    /// ranks, and every rank takes the same step.
    pub fn update_on(
        &mut self,
        storage: &RolloutStorage,
        rng: &mut ChaCha8Rng,
        learning_rate: &mut f64,
        cfg: &PpoConfig,
        actor_frozen: bool,
        dist: Option<&Distributed>,
    ) -> crate::Result<UpdateStats> {
        let n_local = storage.len();
        let n = dist.map_or(n_local, |d| n_local / d.envs.len() * d.global_envs);
        let mb = n / cfg.num_mini_batches;
        let mut sum = MinibatchStats::default();
        let mut count = 0.0f64;
        let mut skipped = 0u32;
        let mut local = Vec::new();
        for _ in 0..cfg.num_learning_epochs {
            let perm = permutation(rng, n);
            for chunk in perm.chunks_exact(mb) {
                let idx = match dist {
                    Some(d) => {
                        d.local_indices(chunk, &mut local);
                        &local[..]
                    }
                    None => chunk,
                };
                let step = self.step(storage, idx, learning_rate, cfg, actor_frozen, dist, mb)?;
                let Some(s) = step else {
                    skipped += 1;
                    continue;
                };
                sum.surrogate += s.surrogate;
                sum.value += s.value;
                sum.entropy += s.entropy;
                sum.kl += s.kl;
                sum.symmetry += s.symmetry;
                count += 1.0;
            }
        }
        Ok(UpdateStats {
            skipped_steps: skipped,
            ..sum.mean(count.max(1.0), *learning_rate)
        })
    }

    /// Actor means `[batch, A]` and critic values `[batch]` of the current parameters (rollout
    /// inference; the update's own buffers are left alone).
    pub fn infer(
        &mut self,
        obs: &[f32],
        critic_obs: &[f32],
        batch: usize,
        out: &mut InferenceBuffers,
    ) -> (Vec<f32>, Vec<f32>) {
        self.net.actor.forward(obs, batch, &mut out.actor);
        self.net.critic.forward(critic_obs, batch, &mut out.critic);
        (out.actor.output().to_vec(), out.critic.output().to_vec())
    }

    /// Critic values `[batch]` alone (the bootstrap value after a rollout).
    pub fn values(
        &mut self,
        critic_obs: &[f32],
        batch: usize,
        out: &mut InferenceBuffers,
    ) -> Vec<f32> {
        self.net.critic.forward(critic_obs, batch, &mut out.critic);
        out.critic.output().to_vec()
    }

    /// Gradients (before clipping) and loss terms of minibatch `idx` of `storage`, left in
    /// `self.grads`; nothing is updated. For tests and diagnostics.
    pub fn minibatch_gradients(
        &mut self,
        storage: &RolloutStorage,
        idx: &[usize],
        cfg: &PpoConfig,
        actor_frozen: bool,
    ) -> UpdateStats {
        self.sharded_gradients(storage, idx, cfg, actor_frozen)
            .mean(1.0, 0.0)
    }

    fn gather(&mut self, s: &RolloutStorage, idx: &[usize]) {
        gather_into(&mut self.ws, s, idx);
    }

    /// One minibatch step; `Ok(None)`: skipped (a non-finite loss or gradient). With `dist`,
    /// `global_batch` is the minibatch's size over all ranks.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        storage: &RolloutStorage,
        idx: &[usize],
        learning_rate: &mut f64,
        cfg: &PpoConfig,
        actor_frozen: bool,
        dist: Option<&Distributed>,
        global_batch: usize,
    ) -> crate::Result<Option<MinibatchStats>> {
        let local_batch = idx.len();
        let mut stats = if local_batch > 0 {
            self.sharded_gradients(storage, idx, cfg, actor_frozen)
        } else {
            // This rank holds none of the minibatch: it adds nothing to the sums.
            self.grads
                .tensors_mut()
                .into_iter()
                .for_each(|g| g.fill(0.0));
            MinibatchStats::default()
        };
        if let Some(d) = dist {
            self.reduce_minibatch(d, &mut stats, local_batch, global_batch)?;
        }
        Ok(self.apply(stats, learning_rate, cfg, actor_frozen))
    }

    /// Replaces this rank's minibatch means (gradients and loss terms over its `local_batch`
    /// samples) by the means over all ranks' `global_batch` samples: Σ_r b_r·g_r / Σ_r b_r,
    /// summed in f64 (one all-reduce).
    fn reduce_minibatch(
        &mut self,
        d: &Distributed,
        stats: &mut MinibatchStats,
        local_batch: usize,
        global_batch: usize,
    ) -> crate::Result<()> {
        let b = local_batch as f64;
        let mut buf = vec![
            stats.surrogate * b,
            stats.value * b,
            stats.entropy * b,
            stats.kl * b,
            stats.symmetry * b,
        ];
        for g in self.grads.tensors() {
            buf.extend(g.iter().map(|&x| x as f64 * b));
        }
        d.sum(&mut buf, "a minibatch's gradient")?;
        let inv = 1.0 / global_batch as f64;
        *stats = MinibatchStats {
            surrogate: buf[0] * inv,
            value: buf[1] * inv,
            entropy: buf[2] * inv,
            kl: buf[3] * inv,
            symmetry: buf[4] * inv,
        };
        let mut k = 5;
        for g in self.grads.tensors_mut() {
            for x in g.iter_mut() {
                *x = (buf[k] * inv) as f32;
                k += 1;
            }
        }
        Ok(())
    }

    /// Clips and applies the minibatch's gradient (Adam), adapting the learning rate; `None`
    /// when a loss term or gradient is not finite (nothing changes then).
    fn apply(
        &mut self,
        stats: MinibatchStats,
        learning_rate: &mut f64,
        cfg: &PpoConfig,
        actor_frozen: bool,
    ) -> Option<MinibatchStats> {
        let finite = [
            stats.surrogate,
            stats.value,
            stats.entropy,
            stats.kl,
            stats.symmetry,
        ]
        .iter()
        .all(|x| x.is_finite());
        if !finite {
            return None;
        }
        let n_actor = self.net.num_actor_tensors();
        let mut grads = self.grads.tensors_mut();
        let actor_norm = if actor_frozen {
            0.0
        } else {
            clip_grad_norm(&mut grads[..n_actor], cfg.max_grad_norm)
        };
        let critic_norm = clip_grad_norm(&mut grads[n_actor..], cfg.max_grad_norm);
        // A non-finite gradient leaves the weights, Adam's moments and the lr untouched.
        if !(actor_norm.is_finite() && critic_norm.is_finite()) {
            return None;
        }
        if cfg.schedule == LrSchedule::Adaptive && !actor_frozen {
            *learning_rate = adapt_learning_rate(*learning_rate, stats.kl, cfg);
        }
        let first = if actor_frozen { n_actor } else { 0 };
        for (i, (p, g)) in self
            .net
            .tensors_mut()
            .into_iter()
            .zip(grads)
            .enumerate()
            .skip(first)
        {
            self.adam.step_tensor(i, *learning_rate, p, g);
        }
        Some(stats)
    }

    /// Loss terms and the gradient of `surr + c_v·V_loss − c_e·H (+ L_sym)` (or `c_v·V_loss`
    /// alone with `actor_frozen`) for the gathered minibatch, into `self.grads`.
    fn gradients(
        &mut self,
        old_log_std: &[f32],
        cfg: &PpoConfig,
        actor_frozen: bool,
    ) -> MinibatchStats {
        let shard = Shard {
            net: &self.net,
            symmetry: self.symmetry.as_ref(),
            old_log_std,
            cfg,
            actor_frozen,
        };
        shard.gradients(&mut self.ws, &mut self.grads)
    }

    /// The minibatch `idx` of `storage` cut into shards of at most [`SHARD_ROWS`] samples, each
    /// gathered and differentiated on its own thread ([`Shard::gradients`]), then combined into
    /// `self.grads` as the sample-weighted mean Σ_k b_k·g_k / B (f64 sums, in shard order). The
    /// update's threads then work on whole shards instead of waiting in small GEMMs, and the
    /// result is the same on any thread count (one thread runs the same shards in turn).
    fn sharded_gradients(
        &mut self,
        storage: &RolloutStorage,
        idx: &[usize],
        cfg: &PpoConfig,
        actor_frozen: bool,
    ) -> MinibatchStats {
        let n_shards = idx.len().div_ceil(SHARD_ROWS).max(1);
        if n_shards == 1 {
            self.gather(storage, idx);
            return self.gradients(&storage.log_std, cfg, actor_frozen);
        }
        let rows = idx.len().div_ceil(n_shards);
        let shard = Shard {
            net: &self.net,
            symmetry: self.symmetry.as_ref(),
            old_log_std: &storage.log_std,
            cfg,
            actor_frozen,
        };
        let net = &self.net;
        self.shards.resize_with(n_shards, Default::default);
        let run = |(state, ids): (&mut ShardState, &[usize])| {
            gather_into(&mut state.ws, storage, ids);
            let grads = state.grads.get_or_insert_with(|| net.zeros_like());
            (ids.len(), shard.gradients(&mut state.ws, grads))
        };
        let parts: Vec<(usize, MinibatchStats)> = if rayon::current_num_threads() > 1 {
            self.shards
                .par_iter_mut()
                .zip(idx.par_chunks(rows))
                .map(run)
                .collect()
        } else {
            self.shards
                .iter_mut()
                .zip(idx.chunks(rows))
                .map(run)
                .collect()
        };
        let total = idx.len() as f64;
        let mut stats = MinibatchStats::default();
        for (b, p) in &parts {
            let w = *b as f64 / total;
            stats.surrogate += w * p.surrogate;
            stats.value += w * p.value;
            stats.entropy += w * p.entropy;
            stats.kl += w * p.kl;
            stats.symmetry += w * p.symmetry;
        }
        let weights: Vec<f64> = parts.iter().map(|(b, _)| *b as f64 / total).collect();
        let shard_grads: Vec<Vec<&[f32]>> = self.shards[..parts.len()]
            .iter()
            .map(|s| s.grads.as_ref().map(|g| g.tensors()).unwrap_or_default())
            .collect();
        for (t, out) in self.grads.tensors_mut().into_iter().enumerate() {
            for (i, o) in out.iter_mut().enumerate() {
                let sum: f64 = shard_grads
                    .iter()
                    .zip(&weights)
                    .map(|(g, w)| w * f64::from(g[t][i]))
                    .sum();
                *o = sum as f32;
            }
        }
        stats
    }
}

/// Samples per shard of a minibatch ([`FusedPpo::sharded_gradients`]).
pub const SHARD_ROWS: usize = 1024;

/// A shard's buffers: its gathered samples and activations, and its gradient.
#[derive(Debug, Default, Clone)]
struct ShardState {
    ws: Workspace,
    grads: Option<HostActorCritic>,
}

/// What every shard of a minibatch shares: the parameters and the loss settings.
struct Shard<'a> {
    net: &'a HostActorCritic,
    symmetry: Option<&'a SymmetryTerm>,
    old_log_std: &'a [f32],
    cfg: &'a PpoConfig,
    actor_frozen: bool,
}

impl Shard<'_> {
    /// Loss terms and the gradient (means over the samples gathered in `ws`) into `grads`.
    fn gradients(&self, ws: &mut Workspace, grads: &mut HostActorCritic) -> MinibatchStats {
        let (net, cfg, actor_frozen, old_log_std) =
            (self.net, self.cfg, self.actor_frozen, self.old_log_std);
        let batch = ws.old_log_prob.len();
        let a = net.actor.output_dim();
        net.actor.forward(&ws.obs, batch, &mut ws.actor_acts);
        net.critic
            .forward(&ws.critic_obs, batch, &mut ws.critic_acts);
        let log_std = expand(&net.log_std, a);
        let old_log_std = expand(old_log_std, a);
        ws.d_mean.resize(batch * a, 0.0);
        let mut d_log_std = vec![0.0f64; a];
        let (surrogate, kl) = actor_loss(
            &ActorBatch {
                mean: ws.actor_acts.output(),
                actions: &ws.actions,
                old_mean: &ws.old_mean,
                old_log_prob: &ws.old_log_prob,
                advantages: &ws.advantages,
                log_std: &log_std,
                old_log_std: &old_log_std,
                clip: cfg.clip_param,
            },
            &mut ws.d_mean,
            &mut d_log_std,
        );
        let n_std = net.log_std.len();
        let entropy = net
            .log_std
            .iter()
            .map(|&s| s as f64 + 0.5 + HALF_LN_2PI as f64)
            .sum::<f64>()
            * (a / n_std) as f64;
        ws.d_value.resize(batch, 0.0);
        let value = value_loss(
            ws.critic_acts.output(),
            &ws.old_values,
            &ws.returns,
            cfg,
            &mut ws.d_value,
        );
        net.critic.backward(
            &ws.critic_obs,
            &ws.critic_acts,
            &mut ws.d_value,
            &mut ws.scratch,
            &mut grads.critic,
        );
        if !actor_frozen {
            net.actor.backward(
                &ws.obs,
                &ws.actor_acts,
                &mut ws.d_mean,
                &mut ws.scratch,
                &mut grads.actor,
            );
            grads.log_std.fill(0.0);
            let ent_grad = -(cfg.entropy_coef as f64) * (a / n_std) as f64;
            for (j, d) in d_log_std.iter().enumerate() {
                grads.log_std[j % n_std] += *d as f32;
            }
            for g in &mut grads.log_std {
                *g += ent_grad as f32;
            }
        }
        let symmetry = if actor_frozen {
            0.0
        } else {
            self.add_mirror_loss(ws, grads, batch)
        };
        MinibatchStats {
            surrogate,
            value,
            entropy,
            kl,
            symmetry,
        }
    }

    /// With a [`SymmetryTerm`]: adds the gradient of `c · mean (μ(M_o o) − M_a μ(o))²` (target
    /// constant) to the actor's gradient, after the PPO gradient is in place; returns the loss
    /// (0 without the term). Uses the actor outputs of the minibatch's forward pass.
    fn add_mirror_loss(
        &self,
        ws: &mut Workspace,
        grads: &mut HostActorCritic,
        batch: usize,
    ) -> f64 {
        let Some(sym) = self.symmetry else {
            return 0.0;
        };
        let net = self.net;
        let a = net.actor.output_dim();
        sym.obs.apply_rows(&ws.obs, &mut ws.mirror_obs);
        sym.action
            .apply_rows(ws.actor_acts.output(), &mut ws.mirror_target);
        net.actor
            .forward(&ws.mirror_obs, batch, &mut ws.mirror_acts);
        let n = (batch * a) as f64;
        let k = 2.0 * sym.coef / n as f32;
        ws.d_mirror.resize(batch * a, 0.0);
        let mut loss = 0.0f64;
        for ((d, &m), &t) in ws
            .d_mirror
            .iter_mut()
            .zip(ws.mirror_acts.output())
            .zip(&ws.mirror_target)
        {
            let e = m - t;
            loss += f64::from(e * e);
            *d = k * e;
        }
        let mirror_grads = ws
            .mirror_grads
            .get_or_insert_with(|| DenseMlp::zeros(&net.actor.dims));
        net.actor.backward(
            &ws.mirror_obs,
            &ws.mirror_acts,
            &mut ws.d_mirror,
            &mut ws.scratch,
            mirror_grads,
        );
        for (g, m) in grads
            .actor
            .tensors_mut()
            .into_iter()
            .zip(mirror_grads.tensors())
        {
            g.iter_mut().zip(m).for_each(|(g, m)| *g += m);
        }
        f64::from(sym.coef) * loss / n
    }
}

/// Per-sample inputs of the actor loss (`[B, A]` row-major, or `[B]`; `log_std` per action).
struct ActorBatch<'a> {
    mean: &'a [f32],
    actions: &'a [f32],
    old_mean: &'a [f32],
    old_log_prob: &'a [f32],
    advantages: &'a [f32],
    log_std: &'a [f32],
    old_log_std: &'a [f32],
    clip: f32,
}

/// The clipped surrogate `mean_i max(−Aᵢρᵢ, −Aᵢ clip(ρᵢ))` and the mean KL(old ‖ new); writes
/// `∂surr/∂μ` into `d_mean` and adds `∂surr/∂log σ` (per action) into `d_log_std`.
fn actor_loss(b: &ActorBatch<'_>, d_mean: &mut [f32], d_log_std: &mut [f64]) -> (f64, f64) {
    let a = b.log_std.len();
    let batch = b.old_log_prob.len();
    let inv_std: Vec<f32> = b.log_std.iter().map(|&s| (-s).exp()).collect();
    let var: Vec<f32> = b.log_std.iter().map(|&s| (2.0 * s).exp()).collect();
    let old_var: Vec<f32> = b.old_log_std.iter().map(|&s| (2.0 * s).exp()).collect();
    let (lo, hi) = (1.0 - b.clip, 1.0 + b.clip);
    let (mut surr_sum, mut kl_sum) = (0.0f64, 0.0f64);
    let scale = 1.0 / batch as f32;
    for i in 0..batch {
        let row = i * a..(i + 1) * a;
        let (mu, act, old_mu) = (
            &b.mean[row.clone()],
            &b.actions[row.clone()],
            &b.old_mean[row.clone()],
        );
        let mut logp = 0.0f32;
        let mut kl = 0.0f32;
        for j in 0..a {
            let z = (act[j] - mu[j]) * inv_std[j];
            logp += -0.5 * z * z - b.log_std[j] - HALF_LN_2PI;
            let dm = old_mu[j] - mu[j];
            kl += (b.log_std[j] - b.old_log_std[j]) + (old_var[j] + dm * dm) / (2.0 * var[j]) - 0.5;
        }
        kl_sum += kl as f64;
        let adv = b.advantages[i];
        let ratio = (logp - b.old_log_prob[i]).exp();
        let s1 = -adv * ratio;
        let s2 = -adv * ratio.clamp(lo, hi);
        surr_sum += s1.max(s2) as f64;
        // d max(s1, s2) / dρ: the unclipped branch, or the clipped one (flat outside the range).
        let d_ratio = if s1 >= s2 || (ratio > lo && ratio < hi) {
            -adv
        } else {
            0.0
        };
        let d_logp = d_ratio * ratio * scale;
        let dm_row = &mut d_mean[row];
        for j in 0..a {
            let z = (act[j] - mu[j]) * inv_std[j];
            dm_row[j] = d_logp * z * inv_std[j];
            d_log_std[j] += (d_logp * (z * z - 1.0)) as f64;
        }
    }
    (surr_sum / batch as f64, kl_sum / batch as f64)
}

/// `mean((V − R)²)` or its clipped form, times nothing; writes `c_v · ∂loss/∂V` into `d_value`.
fn value_loss(
    values: &[f32],
    old_values: &[f32],
    returns: &[f32],
    cfg: &PpoConfig,
    d_value: &mut [f32],
) -> f64 {
    let batch = values.len();
    let eps = cfg.clip_param;
    let scale = cfg.value_loss_coef / batch as f32;
    let mut sum = 0.0f64;
    for i in 0..batch {
        let (v, r, vo) = (values[i], returns[i], old_values[i]);
        let d = v - r;
        let plain = d * d;
        let (loss, grad) = if cfg.use_clipped_value_loss {
            let dv = v - vo;
            let v_clip = vo + dv.clamp(-eps, eps);
            let c = (v_clip - r) * (v_clip - r);
            if plain >= c {
                (plain, 2.0 * d)
            } else if dv > -eps && dv < eps {
                (c, 2.0 * (v_clip - r))
            } else {
                (c, 0.0)
            }
        } else {
            (plain, 2.0 * d)
        };
        sum += loss as f64;
        d_value[i] = grad * scale;
    }
    sum / batch as f64
}

/// Scales the gradients in `grads` so that their joint L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`, ε = 1e-6); returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [&mut [f32]], max_norm: f32) -> f32 {
    let sq: f64 = grads
        .iter()
        .flat_map(|g| g.iter())
        .map(|&x| (x as f64) * (x as f64))
        .sum();
    let norm = sq.sqrt() as f32;
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        for g in grads.iter_mut() {
            g.iter_mut().for_each(|x| *x *= coef);
        }
    }
    norm
}

/// `[1]` (shared) or `[n]` log-std as one value per action.
fn expand(log_std: &[f32], n: usize) -> Vec<f32> {
    if log_std.len() == n {
        log_std.to_vec()
    } else {
        vec![log_std[0]; n]
    }
}

/// Gathers the samples `idx` of `s` into `ws` (the minibatch's rows, in order).
fn gather_into(ws: &mut Workspace, s: &RolloutStorage, idx: &[usize]) {
    gather_rows(&mut ws.obs, &s.obs, s.obs_dim, idx);
    gather_rows(&mut ws.critic_obs, &s.critic_obs, s.critic_obs_dim, idx);
    gather_rows(&mut ws.actions, &s.actions, s.action_dim, idx);
    gather_rows(&mut ws.old_mean, &s.action_mean, s.action_dim, idx);
    gather_rows(&mut ws.old_log_prob, &s.log_prob, 1, idx);
    gather_rows(&mut ws.advantages, &s.advantages, 1, idx);
    gather_rows(&mut ws.returns, &s.returns, 1, idx);
    gather_rows(&mut ws.old_values, &s.values, 1, idx);
}

/// Rows `idx` of the row-major `src` (`width` wide) into `dst`.
pub(crate) fn gather_rows(dst: &mut Vec<f32>, src: &[f32], width: usize, idx: &[usize]) {
    dst.clear();
    dst.reserve(idx.len() * width);
    for &i in idx {
        dst.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
}
