//! `ceer train …`: PPO benchmark tasks and the paper's training stages.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use ceer_learn::bench::{BenchSpec, bench_update};
use ceer_learn::device::{init_threads, tune_allocator};
use ceer_learn::logging::{Curve, Progress, plot_curves, write_metrics};
use ceer_learn::tasks::pendulum::{PendulumObs, PendulumVecEnv, anchor_config};
use ceer_learn::{Runner, TrainConfig, UpdateEngine, VecEnv};
use clap::{Args, Subcommand};

/// Arguments of `ceer train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(subcommand)]
    task: TrainTask,
}

#[derive(Subcommand, Debug)]
enum TrainTask {
    /// PPO on gymnasium's Pendulum-v1 (exact port).
    Pendulum(PendulumArgs),
    /// PPO balancing the project simulator's cart-pole (`assets/cartpole`).
    Cartpole(super::cartpole::CartPoleArgs),
    /// Time one PPO update (epochs × minibatches) on random data.
    BenchUpdate(BenchArgs),
    /// Stage 1: the stiff low-level whole-body tracker (teacher PPO → student distillation →
    /// student PPO fine-tuning).
    Stage1(super::stage1::Stage1Args),
    /// Stage 2: one EE compliance expert on the frozen backbone (teacher PPO → force head +
    /// distilled student).
    Stage2(super::stage2::Stage2Args),
}

/// Arguments of `ceer train pendulum`.
#[derive(Args, Debug)]
struct PendulumArgs {
    /// Environment steps to train for (rounded up to whole iterations).
    #[arg(long, default_value_t = 1_000_000)]
    steps: u64,
    /// Seed (network init, sampling, resets).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object with the results on stdout (logs stay on stderr).
    #[arg(long)]
    json: bool,
    /// TOML config (`[ppo]`, `[policy]`, `[runner]`); default: the rsl_rl anchor setup.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output folder (checkpoint, metrics.csv, curve.png); default `runs/pendulum-seed{S}`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue from `OUT/checkpoint.ckpt`.
    #[arg(long)]
    resume: bool,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Backend (`ndarray`, or `flex` if compiled in); overrides the config.
    #[arg(long)]
    device: Option<String>,
    /// Overrides of the PPO config (`ppo.…`, `policy.…`, `runner.…`), after `--config`.
    #[command(flatten)]
    overrides: super::config::Overrides,
}

/// Arguments of `ceer train bench-update`.
#[derive(Args, Debug)]
struct BenchArgs {
    /// Hidden widths, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "512,256,128")]
    hidden: Vec<usize>,
    /// Observation width.
    #[arg(long, default_value_t = 96)]
    obs: usize,
    /// Action width.
    #[arg(long, default_value_t = 29)]
    actions: usize,
    /// Environments.
    #[arg(long, default_value_t = 4096)]
    envs: usize,
    /// Steps per environment.
    #[arg(long, default_value_t = 24)]
    steps: usize,
    /// CPU threads (0: every core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Timed updates after one warm-up.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Backend of the burn engine.
    #[arg(long, default_value = "ndarray")]
    device: String,
    /// Update implementation: `fused` (hand-fused CPU kernels) or `burn` (autodiff).
    #[arg(long, default_value = "fused", value_parser = parse_engine)]
    engine: UpdateEngine,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_engine(s: &str) -> Result<UpdateEngine, String> {
    match s {
        "fused" => Ok(UpdateEngine::Fused),
        "burn" => Ok(UpdateEngine::Burn),
        other => Err(format!(
            "unknown engine `{other}` (expected `fused` or `burn`)"
        )),
    }
}

/// Runs `ceer train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    match args.task {
        TrainTask::Pendulum(a) => pendulum(a),
        TrainTask::BenchUpdate(a) => bench(a),
        TrainTask::Cartpole(a) => super::cartpole::run(a),
        TrainTask::Stage1(a) => super::stage1::run(a),
        TrainTask::Stage2(a) => super::stage2::run(a),
    }
}

fn pendulum_config(a: &PendulumArgs) -> anyhow::Result<Option<TrainConfig>> {
    let Some(path) = &a.config else {
        return Ok(None);
    };
    Ok(Some(TrainConfig::from_toml_file(path)?))
}

fn pendulum(a: PendulumArgs) -> anyhow::Result<()> {
    init_threads(a.threads);
    tune_allocator();
    let file_cfg = pendulum_config(&a)?;
    let mut cfg = file_cfg.clone().unwrap_or_else(|| anchor_config(a.seed));
    cfg.runner.seed = a.seed;
    if let Some(d) = &a.device {
        cfg.runner.device = d.clone();
    }
    let cfg = super::config::with_overrides(cfg, &a.overrides.set)?;
    cfg.validate()?;
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| format!("runs/pendulum-seed{}", a.seed).into());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let ckpt = out.join("checkpoint.ckpt");
    let env = PendulumVecEnv::new(cfg.runner.num_envs, cfg.runner.seed, PendulumObs::Full);
    let mut runner = if a.resume {
        let explicit = (file_cfg.is_some() || a.device.is_some() || !a.overrides.set.is_empty())
            .then(|| cfg.clone());
        Runner::resume_with_config(env, explicit, &ckpt)
            .with_context(|| format!("resuming from {}", ckpt.display()))?
    } else {
        Runner::new(env, cfg.clone())?
    };
    std::fs::write(out.join("config.toml"), runner.cfg.to_toml_string())?;
    let per_iter = runner.steps_per_iteration();
    let total_iters = a.steps.div_ceil(per_iter) as usize;
    let todo = total_iters.saturating_sub(runner.iteration);
    eprintln!(
        "pendulum seed {}: {} iterations × {} steps → {}, starting at iteration {}",
        a.seed,
        total_iters,
        per_iter,
        out.display(),
        runner.iteration
    );
    let bar = Progress::new(total_iters as u64, runner.iteration as u64, false);
    let save_every = runner.cfg.runner.save_interval;
    let start = Instant::now();
    runner.learn(todo, |r, m| {
        bar.update(m);
        if save_every > 0 && m.iteration.is_multiple_of(save_every) {
            r.save_checkpoint(&ckpt)?;
            write_metrics(&out.join("metrics.csv"), &out, &r.history)?;
        }
        Ok(())
    })?;
    let wall = start.elapsed().as_secs_f64();
    bar.finish();
    finish_pendulum(&runner, &out, &ckpt, wall, todo as u64 * per_iter, a.json)
}

fn finish_pendulum(
    runner: &Runner<PendulumVecEnv>,
    out: &Path,
    ckpt: &Path,
    wall: f64,
    steps_run: u64,
    json: bool,
) -> anyhow::Result<()> {
    runner.save_checkpoint(ckpt)?;
    write_metrics(&out.join("metrics.csv"), out, &runner.history)?;
    let seed = runner.cfg.runner.seed;
    let curve = Curve::from_history(&format!("pendulum, seed {seed}"), &runner.history);
    plot_curves(
        &out.join("curve.png"),
        &format!("Pendulum swing-up, PPO seed {seed}: mean episode return"),
        &[curve],
        Some(("target −200", -200.0)),
    )?;
    let episodes = runner.cfg.runner.eval_episodes;
    let mut eval_env = PendulumVecEnv::new(episodes, 10_000 + seed, PendulumObs::Full);
    let returns = runner.evaluate(
        &mut eval_env,
        10 * ceer_learn::tasks::pendulum::MAX_EPISODE_STEPS,
    )?;
    let eval_mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
    let last10 = runner.train_return_after(0.9);
    eprintln!(
        "done: eval mean return {eval_mean:.1} over {} episodes, train last-10% {:?}, {wall:.1} s",
        returns.len(),
        last10
    );
    if json {
        let obj = serde_json::json!({
            "task": "pendulum",
            "seed": seed,
            "final_mean_return": eval_mean,
            "eval_returns": returns,
            "eval_episodes": eval_env.num_envs(),
            "train_last10_return": last10,
            "env_steps": runner.env_steps,
            "iterations": runner.iteration,
            "wall_clock_s": wall,
            "steps_per_s": steps_run as f64 / wall.max(1e-9),
            "out_dir": out,
            "device": runner.cfg.runner.device,
            "engine": runner.cfg.ppo.engine,
        });
        println!("{obj}");
    }
    Ok(())
}

fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let threads = init_threads(a.threads);
    let tuned = tune_allocator();
    let spec = BenchSpec {
        hidden: a.hidden,
        obs_dim: a.obs,
        action_dim: a.actions,
        num_envs: a.envs,
        num_steps: a.steps,
        repeats: a.repeats.max(1),
        device: a.device,
        engine: a.engine,
    };
    let r = bench_update(&spec)?;
    eprintln!(
        "bench-update {:?} ({:?}) obs {} act {} batch {}×{}: median {:.3} s/update → {:.0} samples/s, {:.1} GFLOP/s = {:.0} % of a {}² GEMM's {:.1} GFLOP/s ({} threads)",
        spec.hidden,
        spec.engine,
        spec.obs_dim,
        spec.action_dim,
        spec.num_envs,
        spec.num_steps,
        r.median_update_s,
        r.samples_per_s,
        r.gflops,
        100.0 * r.gemm_fraction,
        r.gemm_reference_n,
        r.gemm_reference_gflops,
        threads
    );
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        v["threads"] = threads.into();
        v["allocator_tuned"] = tuned.into();
        println!("{v}");
    }
    Ok(())
}
