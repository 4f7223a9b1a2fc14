//! Throughput of the environment layer against the bare simulator (`ceer sim bench --stage env`).

use std::time::Instant;

use ceer_sim::BackendError;
use serde::Serialize;

use crate::env::{EnvConfig, G1Env};

/// Environment-layer throughput next to the bare simulator's on the same batch.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchResult {
    /// Number of environments.
    pub envs: usize,
    /// Worker threads.
    pub threads: usize,
    /// Policy steps per second summed over environments, full `G1Env::step` (actions, commands,
    /// perturbations, 4 physics substeps, kinematics, observations, rewards, resets).
    pub env_steps_per_s: f64,
    /// Policy steps per second of the bare simulator (the backend's 4 substeps) on the same
    /// states.
    pub bare_sim_policy_steps_per_s: f64,
    /// `env_steps_per_s / bare_sim_policy_steps_per_s`.
    pub ratio: f64,
    /// Actor / critic observation widths.
    pub obs_dims: [usize; 2],
}

fn time_loop(seconds: f64, mut f: impl FnMut()) -> (usize, f64) {
    f();
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed().as_secs_f64() < seconds || n == 0 {
        f();
        n += 1;
    }
    (n, start.elapsed().as_secs_f64())
}

/// Times `G1Env::step` with zero actions and the bare simulator, about `seconds` each, on the
/// CPU backend.
pub fn env_step(
    envs: usize,
    threads: usize,
    seconds: f64,
) -> Result<EnvBenchResult, crate::env::EnvError> {
    env_step_on(envs, threads, seconds, |_| Ok(()))
}

/// [`env_step`] with `configure` choosing the physics backend of the freshly built environment
/// (e.g. [`G1Env::set_backend`] with the wgpu backend); the bare-simulator loop runs the same
/// backend.
pub fn env_step_on(
    envs: usize,
    threads: usize,
    seconds: f64,
    configure: impl FnOnce(&mut G1Env) -> Result<(), BackendError> + Send,
) -> Result<EnvBenchResult, crate::env::EnvError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let mut env = G1Env::new(EnvConfig {
            num_envs: envs,
            ..EnvConfig::default()
        })?;
        configure(&mut env)?;
        env.reset();
        let zeros = vec![0.0; envs * env.action_dim()];
        let mut failure = None;
        let (n_env, t_env) = time_loop(seconds, || {
            if let Err(e) = env.try_step(&zeros) {
                failure.get_or_insert(e);
            }
        });
        let (n_bare, t_bare) = time_loop(seconds, || {
            if let Err(e) = env.step_physics() {
                failure.get_or_insert(e);
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let env_rate = (n_env * envs) as f64 / t_env;
        let bare_rate = (n_bare * envs) as f64 / t_bare;
        Ok(EnvBenchResult {
            envs,
            threads,
            env_steps_per_s: env_rate,
            bare_sim_policy_steps_per_s: bare_rate,
            ratio: env_rate / bare_rate,
            obs_dims: [env.obs_dim(), env.critic_obs_dim()],
        })
    })
}
