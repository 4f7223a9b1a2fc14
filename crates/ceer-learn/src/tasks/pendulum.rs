//! Gymnasium's `Pendulum-v1`, batched: same dynamics, observation, reward and 200-step limit.
//!
//! The state is kept in `f64` as gymnasium does; the `u`-terms are computed in `f32` exactly as
//! numpy 2 evaluates `3.0 * u` and `0.001 * u**2` for a `float32` action.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::random::{rng_from_seed, standard_normal};
use crate::vec_env::{EpisodeInfo, Observations, StepResult, VecEnv};

/// Maximum angular speed (rad/s).
pub const MAX_SPEED: f64 = 8.0;
/// Maximum torque (N·m).
pub const MAX_TORQUE: f32 = 2.0;
/// Integration step (s).
pub const DT: f64 = 0.05;
/// Gravity (m/s²).
pub const G: f64 = 10.0;
/// Episode length (steps) of gymnasium's `TimeLimit`.
pub const MAX_EPISODE_STEPS: usize = 200;

/// What the policy observes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PendulumObs {
    /// Gymnasium's `[cos θ, sin θ, θ̇]` (actor and critic alike).
    Full,
    /// The last `len` values of `[cos θ, sin θ]` (newest last) plus Gaussian noise of std
    /// `noise_std`; the critic still sees `[cos θ, sin θ, θ̇]`.
    History {
        /// Number of past steps.
        len: usize,
        /// Observation noise standard deviation.
        noise_std: f64,
    },
}

/// Wraps an angle to `[-π, π)` as gymnasium's `angle_normalize` (floored modulo).
pub fn angle_normalize(x: f64) -> f64 {
    use std::f64::consts::PI;
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// One gymnasium step of a single pendulum: returns `(θ', θ̇', reward)`.
pub fn pendulum_step(th: f64, thdot: f64, action: f32) -> (f64, f64, f64) {
    let u = action.clamp(-MAX_TORQUE, MAX_TORQUE);
    let u_cost = (0.001f32 * (u * u)) as f64;
    let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + u_cost;
    let accel = 3.0 * G / 2.0 * th.sin() + (3.0f32 * u) as f64;
    let new_thdot = (thdot + accel * DT).clamp(-MAX_SPEED, MAX_SPEED);
    let new_th = th + new_thdot * DT;
    (new_th, new_thdot, -cost)
}

/// Gymnasium's observation `[cos θ, sin θ, θ̇]` as `f32`.
pub fn pendulum_obs(th: f64, thdot: f64) -> [f32; 3] {
    [th.cos() as f32, th.sin() as f32, thdot as f32]
}

/// `num_envs` pendulums with auto-reset and per-env episode bookkeeping.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PendulumVecEnv {
    mode: PendulumObs,
    th: Vec<f64>,
    thdot: Vec<f64>,
    steps: Vec<usize>,
    ep_return: Vec<f64>,
    ep_len: Vec<usize>,
    history: Vec<f32>,
    rng: ChaCha8Rng,
}

impl PendulumVecEnv {
    /// Creates `num_envs` pendulums; resets draw θ ~ U[−π, π], θ̇ ~ U[−1, 1] from `seed`.
    pub fn new(num_envs: usize, seed: u64, mode: PendulumObs) -> Self {
        let hist = match mode {
            PendulumObs::Full => 0,
            PendulumObs::History { len, .. } => len * 2,
        };
        let mut env = Self {
            mode,
            th: vec![0.0; num_envs],
            thdot: vec![0.0; num_envs],
            steps: vec![0; num_envs],
            ep_return: vec![0.0; num_envs],
            ep_len: vec![0; num_envs],
            history: vec![0.0; num_envs * hist],
            rng: rng_from_seed(seed, 7),
        };
        env.reset();
        env
    }

    /// Sets the state of environment `e` (for replaying fixtures).
    pub fn set_state(&mut self, e: usize, th: f64, thdot: f64) {
        self.th[e] = th;
        self.thdot[e] = thdot;
        self.fill_history(e);
    }

    /// The `(θ, θ̇)` state of environment `e`.
    pub fn state(&self, e: usize) -> (f64, f64) {
        (self.th[e], self.thdot[e])
    }

    fn hist_len(&self) -> usize {
        match self.mode {
            PendulumObs::Full => 0,
            PendulumObs::History { len, .. } => len,
        }
    }

    fn noisy_cos_sin(&mut self, e: usize) -> [f32; 2] {
        let [c, s, _] = pendulum_obs(self.th[e], self.thdot[e]);
        match self.mode {
            PendulumObs::History { noise_std, .. } if noise_std > 0.0 => {
                let nc = noise_std * standard_normal(&mut self.rng);
                let ns = noise_std * standard_normal(&mut self.rng);
                [c + nc as f32, s + ns as f32]
            }
            _ => [c, s],
        }
    }

    fn fill_history(&mut self, e: usize) {
        let h = self.hist_len();
        for k in 0..h {
            let cs = self.noisy_cos_sin(e);
            self.history[(e * h + k) * 2..(e * h + k) * 2 + 2].copy_from_slice(&cs);
        }
    }

    fn push_history(&mut self, e: usize) {
        let h = self.hist_len();
        if h == 0 {
            return;
        }
        let row = &mut self.history[e * h * 2..(e + 1) * h * 2];
        row.copy_within(2.., 0);
        let cs = self.noisy_cos_sin(e);
        self.history[(e * h + h - 1) * 2..(e * h + h) * 2].copy_from_slice(&cs);
    }

    fn reset_env(&mut self, e: usize) {
        use std::f64::consts::PI;
        self.th[e] = self.rng.random_range(-PI..PI);
        self.thdot[e] = self.rng.random_range(-1.0..1.0);
        self.steps[e] = 0;
        self.ep_return[e] = 0.0;
        self.ep_len[e] = 0;
        self.fill_history(e);
    }

    fn observations(&self) -> Observations {
        let n = self.th.len();
        let mut critic = Vec::with_capacity(n * 3);
        for e in 0..n {
            critic.extend_from_slice(&pendulum_obs(self.th[e], self.thdot[e]));
        }
        let obs = match self.mode {
            PendulumObs::Full => critic.clone(),
            PendulumObs::History { .. } => self.history.clone(),
        };
        Observations {
            obs,
            critic_obs: critic,
        }
    }
}

impl VecEnv for PendulumVecEnv {
    fn num_envs(&self) -> usize {
        self.th.len()
    }

    fn obs_dim(&self) -> usize {
        match self.mode {
            PendulumObs::Full => 3,
            PendulumObs::History { len, .. } => 2 * len,
        }
    }

    fn critic_obs_dim(&self) -> usize {
        3
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn reset(&mut self) -> Observations {
        for e in 0..self.num_envs() {
            self.reset_env(e);
        }
        self.observations()
    }

    fn step(&mut self, actions: &[f32]) -> StepResult {
        let n = self.num_envs();
        assert_eq!(actions.len(), n, "one action per pendulum");
        let mut out = StepResult {
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            ..Default::default()
        };
        for (e, &action) in actions.iter().enumerate() {
            let (th, w, r) = pendulum_step(self.th[e], self.thdot[e], action);
            self.th[e] = th;
            self.thdot[e] = w;
            self.push_history(e);
            out.rewards[e] = r as f32;
            self.ep_return[e] += r;
            self.ep_len[e] += 1;
            self.steps[e] += 1;
            if self.steps[e] >= MAX_EPISODE_STEPS {
                out.truncated[e] = true;
                out.episodes.push(EpisodeInfo {
                    env: e,
                    ret: self.ep_return[e],
                    length: self.ep_len[e],
                    end: "time_out",
                    reward_terms: Vec::new(),
                });
                self.reset_env(e);
            }
        }
        out.obs = self.observations();
        out
    }

    fn save_state(&self) -> Option<Vec<u8>> {
        serde_json::to_vec(self).ok()
    }

    fn load_state(&mut self, state: &[u8]) -> Result<(), String> {
        let s: Self = serde_json::from_slice(state).map_err(|e| e.to_string())?;
        if s.th.len() != self.th.len() || s.mode != self.mode {
            return Err("saved pendulum state has another size or observation mode".into());
        }
        *self = s;
        Ok(())
    }

    fn randomize_episode_progress(&mut self) {
        for e in 0..self.num_envs() {
            self.steps[e] = self.rng.random_range(0..MAX_EPISODE_STEPS);
        }
    }
}

/// The rsl_rl Pendulum anchor setup (`shared/notes/ppo-anchor-rsl_rl.md`): 64 envs × 64 steps,
/// [64, 64] ELU, γ 0.98, λ 0.95, 10 epochs × 8 minibatches, adaptive lr 1e-3, no value clipping,
/// no entropy bonus, scalar std initialised to 1.
pub fn anchor_config(seed: u64) -> crate::config::TrainConfig {
    use crate::config::{PolicyConfig, PpoConfig, RunnerConfig, StdKind, TrainConfig};
    TrainConfig {
        ppo: PpoConfig {
            num_steps_per_env: 64,
            num_learning_epochs: 10,
            num_mini_batches: 8,
            gamma: 0.98,
            lam: 0.95,
            use_clipped_value_loss: false,
            entropy_coef: 0.0,
            ..PpoConfig::default()
        },
        policy: PolicyConfig {
            actor_hidden: vec![64, 64],
            critic_hidden: vec![64, 64],
            init_noise_std: 1.0,
            std_kind: StdKind::Scalar,
            obs_normalization: false,
            max_std: 0.0,
        },
        runner: RunnerConfig {
            num_envs: 64,
            seed,
            save_interval: 50,
            eval_episodes: 20,
            init_at_random_ep_len: true,
            device: "ndarray".into(),
        },
    }
}
