//! Preallocated rollout storage `[T, N, …]` and GAE with time-out bootstrapping.

/// One environment step of all `N` environments, as the runner hands it to the storage.
pub struct Transition<'a> {
    /// Actor observations `[N, obs_dim]` (already normalised).
    pub obs: &'a [f32],
    /// Critic observations `[N, critic_obs_dim]` (already normalised).
    pub critic_obs: &'a [f32],
    /// Sampled actions `[N, action_dim]`.
    pub actions: &'a [f32],
    /// Policy means `[N, action_dim]`.
    pub action_mean: &'a [f32],
    /// Log-probabilities of `actions` `[N]`.
    pub log_prob: &'a [f32],
    /// Critic values `V(s_t)` `[N]`.
    pub values: &'a [f32],
    /// Rewards `[N]`.
    pub rewards: &'a [f32],
    /// Terminated flags `[N]`.
    pub terminated: &'a [bool],
    /// Truncated (time-out) flags `[N]`.
    pub truncated: &'a [bool],
}

/// Rollout buffers, row-major `[T, N, dim]`, allocated once.
#[derive(Debug, Clone)]
pub struct RolloutStorage {
    /// Steps per environment `T`.
    pub num_steps: usize,
    /// Environments `N`.
    pub num_envs: usize,
    /// Actor observation width.
    pub obs_dim: usize,
    /// Critic observation width.
    pub critic_obs_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// `[T, N, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[T, N, critic_obs_dim]`.
    pub critic_obs: Vec<f32>,
    /// `[T, N, action_dim]`.
    pub actions: Vec<f32>,
    /// `[T, N, action_dim]`.
    pub action_mean: Vec<f32>,
    /// `[T, N]`.
    pub log_prob: Vec<f32>,
    /// `[T, N]`.
    pub values: Vec<f32>,
    /// `[T, N]`, including the γ·V time-out bootstrap.
    pub rewards: Vec<f32>,
    /// `[T, N]`, 1 where the episode ended (terminated or truncated).
    pub dones: Vec<f32>,
    /// `[T, N]`, GAE returns (targets of the critic).
    pub returns: Vec<f32>,
    /// `[T, N]`, GAE advantages (normalised if configured).
    pub advantages: Vec<f32>,
    /// Action log-std of the policy that collected the rollout `[action_dim]`.
    pub log_std: Vec<f32>,
    step: usize,
}

impl RolloutStorage {
    /// Allocates storage for `num_steps × num_envs` transitions.
    pub fn new(
        num_steps: usize,
        num_envs: usize,
        obs_dim: usize,
        critic_obs_dim: usize,
        action_dim: usize,
    ) -> Self {
        let tn = num_steps * num_envs;
        Self {
            num_steps,
            num_envs,
            obs_dim,
            critic_obs_dim,
            action_dim,
            obs: vec![0.0; tn * obs_dim],
            critic_obs: vec![0.0; tn * critic_obs_dim],
            actions: vec![0.0; tn * action_dim],
            action_mean: vec![0.0; tn * action_dim],
            log_prob: vec![0.0; tn],
            values: vec![0.0; tn],
            rewards: vec![0.0; tn],
            dones: vec![0.0; tn],
            returns: vec![0.0; tn],
            advantages: vec![0.0; tn],
            log_std: vec![0.0; action_dim],
            step: 0,
        }
    }

    /// Total transitions `T·N`.
    pub fn len(&self) -> usize {
        self.num_steps * self.num_envs
    }

    /// True when the storage holds no transitions at all (zero-sized).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True when all `T` steps have been written.
    pub fn is_full(&self) -> bool {
        self.step == self.num_steps
    }

    /// Starts a new rollout.
    pub fn clear(&mut self) {
        self.step = 0;
    }

    /// Writes one step. Time-outs are bootstrapped as rsl_rl does: `r += γ·V(s_t)`.
    pub fn add(&mut self, t: &Transition<'_>, gamma: f32) {
        assert!(self.step < self.num_steps, "rollout storage overflow");
        let n = self.num_envs;
        let s = self.step;
        copy_row(&mut self.obs, t.obs, s);
        copy_row(&mut self.critic_obs, t.critic_obs, s);
        copy_row(&mut self.actions, t.actions, s);
        copy_row(&mut self.action_mean, t.action_mean, s);
        copy_row(&mut self.log_prob, t.log_prob, s);
        copy_row(&mut self.values, t.values, s);
        for e in 0..n {
            let i = s * n + e;
            let timeout = t.truncated[e] && !t.terminated[e];
            let bootstrap = if timeout { gamma * t.values[e] } else { 0.0 };
            self.rewards[i] = t.rewards[e] + bootstrap;
            self.dones[i] = if t.terminated[e] || t.truncated[e] {
                1.0
            } else {
                0.0
            };
        }
        self.step += 1;
    }

    /// Computes GAE returns/advantages from `last_values = V(s_T)` `[N]`.
    pub fn compute_returns(&mut self, last_values: &[f32], gamma: f32, lam: f32, normalize: bool) {
        gae(
            &self.rewards,
            &self.values,
            &self.dones,
            last_values,
            gamma,
            lam,
            &mut self.advantages,
            &mut self.returns,
        );
        if normalize {
            normalize_in_place(&mut self.advantages);
        }
    }
}

fn copy_row(dst: &mut [f32], src: &[f32], step: usize) {
    let w = src.len();
    dst[step * w..(step + 1) * w].copy_from_slice(src);
}

/// Generalised advantage estimation over `[T, N]` buffers (rsl_rl's recursion).
///
/// `δ_t = r_t + γ(1−d_t)V_{t+1} − V_t`, `A_t = δ_t + γλ(1−d_t)A_{t+1}`, `R_t = A_t + V_t`,
/// with `V_T = last_values`.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[f32],
    last_values: &[f32],
    gamma: f32,
    lam: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let n = last_values.len();
    let t_len = rewards.len() / n;
    for (e, &last) in last_values.iter().enumerate() {
        let mut adv = 0.0f32;
        for t in (0..t_len).rev() {
            let i = t * n + e;
            let next_v = if t + 1 == t_len { last } else { values[i + n] };
            let not_done = 1.0 - dones[i];
            let delta = rewards[i] + not_done * gamma * next_v - values[i];
            adv = delta + not_done * gamma * lam * adv;
            advantages[i] = adv;
            returns[i] = adv + values[i];
        }
    }
}

/// `(x − mean) / (std + 1e-8)` with the unbiased std, as `torch.std`.
pub fn normalize_in_place(x: &mut [f32]) {
    let n = x.len() as f64;
    if n < 2.0 {
        return;
    }
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let denom = var.sqrt() + 1e-8;
    x.iter_mut()
        .for_each(|v| *v = ((*v as f64 - mean) / denom) as f32);
}
