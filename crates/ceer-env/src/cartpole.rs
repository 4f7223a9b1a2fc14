//! Cart-pole balance in the project's own simulator (`assets/cartpole/cartpole.urdf`, fixed base):
//! the PPO sanity task with real rigid-body dynamics, joint limits and the batched stepping.
//!
//! Action: one value in `[-1, 1]` scaled to the cart force (N) on the slider. Observation:
//! `[x, ẋ, sin θ, cos θ, θ̇]` with θ = 0 upright. Reward +1 per policy step while the pole is
//! within `fail_angle` of upright and the cart within `fail_x` of the centre (Gym's CartPole
//! rule); the episode is truncated after `episode_steps`.

use ceer_sim::batch::{self, Data, State};
use ceer_sim::model::{BaseKind, Model};
use ceer_sim::rng::SplitMix64;
use ceer_sim::step::StepConfig;
use ceer_sim::urdf::{LoadOptions, load_urdf_str};
use serde::{Deserialize, Serialize};

use crate::env::{EnvError, EnvStep, Episode, EpisodeEnd};

/// The cart-pole description, compiled in.
pub const CARTPOLE_URDF: &str = include_str!("../../../assets/cartpole/cartpole.urdf");

/// Cart-pole settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CartPoleConfig {
    /// Number of environments.
    pub num_envs: usize,
    /// Seed of the initial-state draws.
    pub seed: u64,
    /// Policy steps per episode (time-out).
    pub episode_steps: usize,
    /// Physics substeps per policy step.
    pub decimation: usize,
    /// Physics time step (s).
    pub dt: f64,
    /// Cart force at action 1 (N).
    pub max_force: f64,
    /// Pole angle beyond which the episode fails (rad).
    pub fail_angle: f64,
    /// Cart position beyond which the episode fails (m).
    pub fail_x: f64,
    /// Half-width of the uniform initial-state noise on every coordinate.
    pub init_noise: f64,
}

impl Default for CartPoleConfig {
    fn default() -> Self {
        Self {
            num_envs: 64,
            seed: 0,
            episode_steps: 500,
            decimation: 4,
            dt: 0.005,
            max_force: 10.0,
            fail_angle: 0.2095,
            fail_x: 2.4,
            init_noise: 0.05,
        }
    }
}

/// A batch of cart-poles.
pub struct CartPoleEnv {
    /// Settings.
    pub cfg: CartPoleConfig,
    /// The model (fixed base).
    pub model: Model,
    /// Simulator state.
    pub state: State,
    /// Simulator data.
    pub data: Data,
    physics: StepConfig,
    steps: Vec<usize>,
    returns: Vec<f64>,
    rngs: Vec<SplitMix64>,
    out: EnvStep,
}

/// Observation width.
pub const OBS_DIM: usize = 5;

impl CartPoleEnv {
    /// Builds the batch.
    pub fn new(cfg: CartPoleConfig) -> Result<Self, EnvError> {
        if cfg.num_envs == 0 || cfg.decimation == 0 {
            return Err(EnvError::Invalid(
                "num_envs and decimation must be ≥ 1".into(),
            ));
        }
        let model = load_urdf_str(
            CARTPOLE_URDF,
            &LoadOptions {
                base: BaseKind::Fixed,
                ..Default::default()
            },
        )?;
        let state = State::new(&model, cfg.num_envs);
        let data = Data::new(&model, &state);
        let n = cfg.num_envs;
        let physics = StepConfig {
            dt: cfg.dt,
            ground_offset: -100.0,
            ..StepConfig::default()
        };
        let rngs = (0..n)
            .map(|e| SplitMix64::new(cfg.seed ^ (e as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)))
            .collect();
        Ok(Self {
            out: EnvStep {
                obs: vec![0.0; n * OBS_DIM],
                critic_obs: vec![0.0; n * OBS_DIM],
                rewards: vec![0.0; n],
                terminated: vec![false; n],
                truncated: vec![false; n],
                episodes: Vec::new(),
            },
            steps: vec![0; n],
            returns: vec![0.0; n],
            rngs,
            physics,
            cfg,
            model,
            state,
            data,
        })
    }

    fn reset_env(&mut self, e: usize) {
        let noise = self.cfg.init_noise;
        let rng = &mut self.rngs[e];
        let s = self.state.stride;
        for j in 0..2 {
            self.state.q[j * s + e] = rng.range(-noise, noise) as f32;
            self.state.qd[j * s + e] = rng.range(-noise, noise) as f32;
        }
        self.data.tau[e] = 0.0;
        self.data.nonfinite[e] = false;
        self.steps[e] = 0;
        self.returns[e] = 0.0;
    }

    fn write_obs(&mut self) {
        let s = self.state.stride;
        for e in 0..self.cfg.num_envs {
            let (x, theta) = (self.state.q[e], self.state.q[s + e]);
            let (xd, thetad) = (self.state.qd[e], self.state.qd[s + e]);
            let o = &mut self.out.obs[e * OBS_DIM..(e + 1) * OBS_DIM];
            o.copy_from_slice(&[x, xd, theta.sin(), theta.cos(), thetad]);
        }
        self.out.critic_obs.copy_from_slice(&self.out.obs);
    }

    /// Resets every environment.
    pub fn reset(&mut self) -> &EnvStep {
        for e in 0..self.cfg.num_envs {
            self.reset_env(e);
        }
        self.write_obs();
        &self.out
    }

    /// Pole angle of environment `e` (rad, 0 upright).
    pub fn pole_angle(&self, e: usize) -> f32 {
        self.state.q[self.state.stride + e]
    }

    /// Puts every environment at a uniformly random step of its episode (decorrelates time-outs).
    pub fn randomize_episode_progress(&mut self) {
        for e in 0..self.cfg.num_envs {
            let k = (self.rngs[e].next_u64() % self.cfg.episode_steps as u64) as usize;
            self.steps[e] = k;
        }
    }

    /// Applies forces `actions[e] · max_force` and advances one policy step.
    pub fn step(&mut self, actions: &[f32]) -> &EnvStep {
        let n = self.cfg.num_envs;
        assert_eq!(actions.len(), n, "one action per environment");
        for (e, a) in actions.iter().enumerate() {
            let a = if a.is_finite() {
                a.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            self.data.tau[e] = a * self.cfg.max_force as f32;
        }
        for _ in 0..self.cfg.decimation {
            batch::step(&self.model, &self.physics, &mut self.state, &mut self.data);
        }
        self.out.episodes.clear();
        let s = self.state.stride;
        for e in 0..n {
            let (x, theta) = (self.state.q[e] as f64, self.state.q[s + e] as f64);
            let fell = self.data.nonfinite[e]
                || !theta.is_finite()
                || theta.abs() > self.cfg.fail_angle
                || x.abs() > self.cfg.fail_x;
            self.steps[e] += 1;
            let r = if fell { 0.0 } else { 1.0 };
            self.returns[e] += r;
            let timeout = !fell && self.steps[e] >= self.cfg.episode_steps;
            self.out.rewards[e] = r as f32;
            self.out.terminated[e] = fell;
            self.out.truncated[e] = timeout;
            if fell || timeout {
                self.out.episodes.push(Episode {
                    foot_loaded_fraction: None,
                    env: e,
                    ret: self.returns[e],
                    length: self.steps[e],
                    fell,
                    end: if !fell {
                        EpisodeEnd::TimeOut
                    } else if self.data.nonfinite[e] {
                        EpisodeEnd::NonFinite
                    } else {
                        EpisodeEnd::Fall
                    },
                    reward_terms: Vec::new(),
                });
                self.reset_env(e);
            }
        }
        self.write_obs();
        &self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With no force the pole falls from near upright (the task is not trivial), the episode
    /// ends as a termination, and the environment resets itself.
    #[test]
    fn unforced_pole_falls_and_resets() {
        let mut env = CartPoleEnv::new(CartPoleConfig {
            num_envs: 4,
            ..CartPoleConfig::default()
        })
        .unwrap();
        env.reset();
        let mut ended = 0;
        for _ in 0..400 {
            let out = env.step(&[0.0; 4]);
            ended += out.episodes.iter().filter(|e| e.fell).count();
        }
        assert!(
            ended >= 4,
            "every pole should fall at least once, got {ended}"
        );
    }
}
