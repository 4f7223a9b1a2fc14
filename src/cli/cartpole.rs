//! `ceer train cartpole`: PPO balancing the project simulator's cart-pole.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use ceer_env::cartpole::{CartPoleConfig, CartPoleEnv, OBS_DIM};
use ceer_learn::device::{init_threads, tune_allocator};
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::{LrSchedule, Observations, Runner, StepResult, TrainConfig, VecEnv};
use clap::Args;

/// Arguments of `ceer train cartpole`.
#[derive(Args, Debug)]
pub struct CartPoleArgs {
    /// Environment steps to train for (rounded up to whole iterations).
    #[arg(long, default_value_t = 500_000)]
    steps: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON object with the results on stdout.
    #[arg(long)]
    json: bool,
    /// Output folder; default `runs/cartpole-seed{S}`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Overrides of the PPO config (`ppo.…`, `policy.…`, `runner.…`).
    #[command(flatten)]
    overrides: super::config::Overrides,
}

/// `CartPoleEnv` behind `ceer_learn::VecEnv`.
struct CartPoleVecEnv(CartPoleEnv);

impl VecEnv for CartPoleVecEnv {
    fn num_envs(&self) -> usize {
        self.0.cfg.num_envs
    }
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    fn critic_obs_dim(&self) -> usize {
        OBS_DIM
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn reset(&mut self) -> Observations {
        let out = self.0.reset();
        Observations {
            obs: out.obs.clone(),
            critic_obs: out.critic_obs.clone(),
        }
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        let out = self.0.step(actions);
        ceer_stages::adapter::step_result(out, &out.obs)
    }
    fn randomize_episode_progress(&mut self) {
        self.0.randomize_episode_progress();
    }
}

/// PPO settings for the balance task (small networks, rsl_rl-style adaptive lr).
fn config(seed: u64) -> TrainConfig {
    let mut cfg = TrainConfig::default();
    cfg.runner.num_envs = 64;
    cfg.runner.seed = seed;
    cfg.runner.save_interval = 20;
    cfg.ppo.num_steps_per_env = 32;
    cfg.ppo.schedule = LrSchedule::Adaptive;
    cfg.ppo.entropy_coef = 0.0;
    cfg.ppo.num_learning_epochs = 5;
    cfg.ppo.num_mini_batches = 4;
    cfg.policy.actor_hidden = vec![64, 64];
    cfg.policy.critic_hidden = vec![64, 64];
    cfg.policy.init_noise_std = 0.5;
    cfg
}

fn make_env(num_envs: usize, seed: u64) -> anyhow::Result<CartPoleVecEnv> {
    let cfg = CartPoleConfig {
        num_envs,
        seed,
        ..CartPoleConfig::default()
    };
    Ok(CartPoleVecEnv(
        CartPoleEnv::new(cfg).context("building the cart-poles")?,
    ))
}

/// Runs `ceer train cartpole`.
pub fn run(a: CartPoleArgs) -> anyhow::Result<()> {
    init_threads(a.threads);
    tune_allocator();
    let cfg = super::config::with_overrides(config(a.seed), &a.overrides.set)?;
    cfg.validate()?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| format!("runs/cartpole-seed{}", a.seed).into());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut runner = Runner::new(make_env(cfg.runner.num_envs, a.seed)?, cfg)?;
    std::fs::write(out.join("config.toml"), runner.cfg.to_toml_string())?;
    let per_iter = runner.steps_per_iteration();
    let iters = a.steps.div_ceil(per_iter) as usize;
    let bar = Progress::new(iters as u64, 0, false);
    let start = Instant::now();
    runner.learn(iters, |_, m| {
        bar.update(m);
        Ok(())
    })?;
    bar.finish();
    let wall = start.elapsed().as_secs_f64();
    runner.save_checkpoint(&out.join("checkpoint.ckpt"))?;
    write_metrics(&out.join("metrics.csv"), &out, &runner.history)?;
    plot_curves(
        &out.join("curve.png"),
        &format!("Cart-pole, PPO seed {}: mean episode return", a.seed),
        &[Curve::from_history(
            &format!("cart-pole, seed {}", a.seed),
            &runner.history,
        )],
        Some(("maximum 500 (balanced all episode)", 500.0)),
    )?;
    let episodes = 10;
    let mut eval_env = make_env(episodes, 10_000 + a.seed)?;
    let returns = runner.evaluate(&mut eval_env, 600)?;
    let full = returns.iter().filter(|r| **r >= 500.0).count();
    let mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
    eprintln!(
        "cartpole: eval mean return {mean:.1}, {full}/{} episodes balanced for all 500 steps, {wall:.1} s",
        returns.len()
    );
    if a.json {
        let obj = serde_json::json!({
            "task": "cartpole",
            "seed": a.seed,
            "final_mean_return": mean,
            "eval_returns": returns,
            "episodes_balanced_full_length": full,
            "episode_steps": 500,
            "env_steps": runner.env_steps,
            "wall_clock_s": wall,
            "out_dir": out,
        });
        println!("{obj}");
    }
    Ok(())
}
