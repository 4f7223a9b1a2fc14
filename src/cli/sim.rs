//! `ceer sim …`: simulator tools (forward dynamics on given states, benchmarks).

use std::path::PathBuf;

use anyhow::{Context, Result};
use ceer_sim::batch::{self, Data, State};
use ceer_sim::fd_json::{self, FdInput, Precision};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::{Scenario, setup_stand, swing_targets};
use ceer_sim::step::StepConfig;
use ceer_sim::urdf::{LoadOptions, load_urdf_file, parse_armature_toml};
use ceer_sim::{BaseKind, Model, bench, g1};

use ceer_stages::backend::{PhysicsBackend, install_env_backend};
use clap::{Args, Subcommand, ValueEnum};

/// Arguments of `ceer sim`.
#[derive(Args, Debug)]
pub struct SimArgs {
    #[command(subcommand)]
    command: SimCommand,
}

/// Which robot to load.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// A URDF file instead of the built-in G1.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Armature side file (`[armature] joint = kg·m²`) for `--model`.
    #[arg(long, requires = "model")]
    armature: Option<PathBuf>,
    /// Weld the root link to the world instead of a floating base.
    #[arg(long)]
    fixed_base: bool,
}

impl ModelArgs {
    /// Loads the chosen model.
    pub fn load(&self) -> Result<Model> {
        let base = if self.fixed_base {
            BaseKind::Fixed
        } else {
            BaseKind::Floating
        };
        let Some(path) = &self.model else {
            return g1::load(base).context("loading the built-in G1");
        };
        let armature = match &self.armature {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                parse_armature_toml(&text).with_context(|| format!("in {}", p.display()))?
            }
            None => Default::default(),
        };
        load_urdf_file(path, &LoadOptions { base, armature })
            .with_context(|| format!("loading {}", path.display()))
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PrecisionArg {
    F64,
    F32,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
enum Stage {
    ForwardDynamics,
    Step,
    /// The environment layer (observations, rewards, commands, perturbations) vs the bare simulator.
    Env,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
enum ScenarioArg {
    Stand,
    Swing,
}

impl ScenarioArg {
    fn scenario(self) -> Scenario {
        match self {
            ScenarioArg::Stand => Scenario::Stand,
            ScenarioArg::Swing => Scenario::Swing,
        }
    }
}

/// Physics settings shared by stepping commands.
#[derive(Args, Debug, Clone)]
pub struct StepArgs {
    /// Physics time step (s).
    #[arg(long, default_value_t = 0.005)]
    dt: f64,
    /// Step settings as TOML (`ceer_sim::step::StepConfig` fields); `--dt` overrides its dt.
    #[arg(long)]
    physics: Option<PathBuf>,
}

impl StepArgs {
    fn config(&self) -> Result<StepConfig> {
        let mut cfg = match &self.physics {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
            }
            None => StepConfig::default(),
        };
        cfg.dt = self.dt;
        anyhow::ensure!(
            cfg.dt > 0.0 && cfg.dt.is_finite(),
            "--dt must be a positive number of seconds"
        );
        Ok(cfg)
    }
}

#[derive(Subcommand, Debug)]
enum SimCommand {
    /// Forward dynamics of given states (JSON in, JSON out).
    ForwardDynamics {
        /// Input JSON (see `ceer_sim::fd_json::FdInput`).
        #[arg(long)]
        input: PathBuf,
        /// Output JSON.
        #[arg(long)]
        output: PathBuf,
        /// Arithmetic: f64 (validation path) or f32 (the simulator's).
        #[arg(long, value_enum, default_value = "f64")]
        precision: PrecisionArg,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Throughput of a batched stage.
    Bench {
        /// Stage to time.
        #[arg(long, value_enum, default_value = "forward-dynamics")]
        stage: Stage,
        /// Number of environments.
        #[arg(long, default_value_t = 4096)]
        envs: usize,
        /// Worker threads (0: every core).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Seconds to run.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Scenario for `--stage step`.
        #[arg(long, value_enum, default_value = "swing")]
        scenario: ScenarioArg,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: ModelArgs,
        #[command(flatten)]
        physics: StepArgs,
        /// Backend: the CPU batch path or the wgpu kernels (every stage; `env` runs the whole
        /// environment layer with its physics substeps on the chosen backend).
        #[arg(long, value_enum, default_value = "cpu")]
        backend: PhysicsBackend,
    },
    /// Runs the same random G1 states on the CPU and the GPU backend and reports the largest
    /// relative difference per stage.
    Parity {
        /// Backend compared with the CPU reference.
        #[arg(long, value_enum, default_value = "wgpu")]
        backend: PhysicsBackend,
        /// Number of environments.
        #[arg(long, default_value_t = 1024)]
        envs: usize,
        /// Seed of the random states.
        #[arg(long, default_value_t = 11)]
        seed: u64,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Runs a scenario and writes environment 0's trajectory (CSV, one row per policy step).
    Rollout {
        /// Scenario to run.
        #[arg(long, value_enum, default_value = "stand")]
        scenario: ScenarioArg,
        /// Simulated seconds.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Number of environments simulated (only environment 0 is written).
        #[arg(long, default_value_t = 1)]
        envs: usize,
        /// A push on a link: force in N along world x from 1 s to 2 s.
        #[arg(long, default_value_t = 0.0)]
        push_n: f64,
        /// The pushed link.
        #[arg(long, default_value = "torso_link")]
        push_link: String,
        /// Output CSV file.
        #[arg(long, default_value = "rollout.csv")]
        output: PathBuf,
        /// Also record environment 0 as an mcap file (Foxglove schemas) at the policy rate.
        #[arg(long)]
        record: Option<PathBuf>,
        #[command(flatten)]
        physics: StepArgs,
        /// Backend: the CPU batch path or the wgpu kernels (4 substeps per submit, state read
        /// back once per policy step).
        #[arg(long, value_enum, default_value = "cpu")]
        backend: PhysicsBackend,
    },
}

/// Runs `ceer sim`.
pub fn run(args: SimArgs) -> Result<()> {
    match args.command {
        SimCommand::ForwardDynamics {
            input,
            output,
            precision,
            model,
        } => forward_dynamics(&input, &output, precision, &model),
        SimCommand::Bench {
            stage,
            envs,
            threads,
            seconds,
            scenario,
            json,
            model,
            physics,
            backend,
        } => {
            anyhow::ensure!(envs > 0, "--envs must be positive");
            let threads = ceer_learn::device::resolve_threads(threads);
            let model = model.load()?;
            let (line, value) = match stage {
                Stage::ForwardDynamics if matches!(backend, PhysicsBackend::Wgpu) => {
                    gpu_bench_forward_dynamics(&model, envs, seconds)?
                }
                Stage::Step if matches!(backend, PhysicsBackend::Wgpu) => {
                    anyhow::ensure!(
                        model.base == BaseKind::Floating,
                        "--stage step needs the floating-base G1"
                    );
                    gpu_bench_step(
                        &model,
                        &physics.config()?,
                        scenario.scenario(),
                        envs,
                        seconds,
                    )?
                }
                Stage::ForwardDynamics => {
                    let r = bench::forward_dynamics(&model, envs, threads, seconds);
                    let line = format!(
                        "forward dynamics: {} envs, {} threads: {:.0} env evaluations/s ({:.3} µs per env)",
                        r.envs, r.threads, r.per_env_per_s, r.us_per_env
                    );
                    (line, serde_json::to_value(&r)?)
                }
                Stage::Env => {
                    let r = ceer_env::bench::env_step_on(envs, threads, seconds, |env| {
                        install_env_backend(env, backend)
                    })?;
                    let line = format!(
                        "env ({backend:?}): {} envs, {} threads: {:.0} env policy steps/s, bare simulator {:.0} ({:.1} %)",
                        r.envs,
                        r.threads,
                        r.env_steps_per_s,
                        r.bare_sim_policy_steps_per_s,
                        100.0 * r.ratio
                    );
                    (line, serde_json::to_value(&r)?)
                }
                Stage::Step => {
                    anyhow::ensure!(
                        model.base == BaseKind::Floating,
                        "--stage step needs the floating-base G1"
                    );
                    let r = bench::step(
                        &model,
                        &physics.config()?,
                        scenario.scenario(),
                        envs,
                        threads,
                        seconds,
                    );
                    let line = format!(
                        "step ({}): {} envs, {} threads, dt {}: {:.0} env-steps/s ({:.0} per thread), {:.1} active contacts, {} B/env",
                        r.scenario,
                        r.envs,
                        r.threads,
                        r.dt,
                        r.per_env_per_s,
                        r.per_env_per_s_per_thread,
                        r.mean_active_contacts,
                        r.bytes_per_env
                    );
                    (line, serde_json::to_value(&r)?)
                }
            };
            if json {
                println!("{value}");
            } else {
                println!("{line}");
            }
            Ok(())
        }
        SimCommand::Parity {
            backend,
            envs,
            seed,
            json,
            model,
        } => {
            anyhow::ensure!(
                matches!(backend, PhysicsBackend::Wgpu),
                "sim parity compares the wgpu backend with the CPU (--backend wgpu)"
            );
            parity(&model.load()?, envs, seed, json)
        }
        SimCommand::Rollout {
            scenario,
            seconds,
            envs,
            push_n,
            push_link,
            output,
            record,
            physics,
            backend,
        } => {
            let opts = RolloutOptions {
                scenario: scenario.scenario(),
                seconds,
                envs,
                push_n,
                push_link,
                backend,
            };
            rollout(&opts, &output, record.as_deref(), &physics.config()?)
        }
    }
}

fn forward_dynamics(
    input: &PathBuf,
    output: &std::path::Path,
    precision: PrecisionArg,
    model: &ModelArgs,
) -> Result<()> {
    let model = model.load()?;
    let text =
        std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let parsed: FdInput =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", input.display()))?;
    let precision = match precision {
        PrecisionArg::F64 => Precision::F64,
        PrecisionArg::F32 => Precision::F32,
    };
    let out = fd_json::run(&model, &parsed, precision)
        .with_context(|| format!("in {}", input.display()))?;
    let json = serde_json::to_string_pretty(&out)?;
    write_atomically(output, json.as_bytes())
}

/// Writes a file atomically (temporary sibling, fsync, rename; shared with the checkpoints).
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    ceer_learn::checkpoint::write_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// What `sim rollout` runs.
struct RolloutOptions {
    scenario: Scenario,
    seconds: f64,
    envs: usize,
    push_n: f64,
    push_link: String,
    backend: PhysicsBackend,
}

/// Physics steps per policy step of the wgpu rollout (one upload, one submit, one read-back).
const GPU_SUBSTEPS: usize = 4;

/// `batch::step` on the CPU, or the wgpu simulator holding the state on the device.
enum Stepper {
    Cpu,
    Gpu(Box<ceer_gpu::GpuSim>),
}

impl Stepper {
    /// Advances `n` physics steps with the inputs in `data` (the GPU in one submit).
    fn step(
        &self,
        model: &Model,
        cfg: &StepConfig,
        state: &mut State,
        data: &mut Data,
        n: usize,
    ) -> Result<()> {
        match self {
            Stepper::Cpu => {
                for _ in 0..n {
                    batch::step(model, cfg, state, data);
                }
            }
            Stepper::Gpu(sim) => sim.step(state, data, n)?,
        }
        Ok(())
    }
}

fn rollout(
    opts: &RolloutOptions,
    output: &std::path::Path,
    record: Option<&std::path::Path>,
    cfg: &StepConfig,
) -> Result<()> {
    use std::fmt::Write as _;
    let RolloutOptions {
        scenario,
        seconds,
        envs,
        push_n,
        ref push_link,
        backend,
    } = *opts;
    anyhow::ensure!(envs > 0, "--envs must be positive");
    let model = g1::load(BaseKind::Floating)?;
    let frame = model
        .frame_index(push_link)
        .with_context(|| format!("unknown link '{push_link}' for --push-link"))?;
    let (push_body, push_point) = (
        model.frames[frame].body,
        model.frames[frame].pose.pos.map(|x| x as f32),
    );
    let mut state = State::new(&model, envs);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    let mut rng = SplitMix64::new(0);
    let s = state.stride;
    let mut csv =
        String::from("t,base_x,base_y,base_z,quat_w,quat_x,quat_y,quat_z,contact_fz,push_n");
    for name in model.joint_names() {
        write!(csv, ",{name}")?;
    }
    csv.push('\n');
    let steps = (seconds / cfg.dt).round() as usize;
    let mut recorder = match record {
        Some(path) => Some(
            ceer_env::record::Recorder::create(path, &model)
                .with_context(|| format!("creating {}", path.display()))?,
        ),
        None => None,
    };
    let push_at = |k: usize| {
        if (1.0..2.0).contains(&(k as f64 * cfg.dt)) {
            push_n as f32
        } else {
            0.0
        }
    };
    // The CPU steps one physics step at a time; the GPU one policy step (4 substeps) per call,
    // split only where the push switches on or off inside it, so both see the same inputs.
    let (stepper, chunk) = match backend {
        PhysicsBackend::Cpu => (Stepper::Cpu, 1),
        PhysicsBackend::Wgpu => {
            let ctx = ceer_gpu::GpuContext::new()?;
            let sim = ceer_gpu::GpuSim::new(&ctx, &model, envs)?;
            sim.set_step_config(cfg)?;
            sim.upload_state(&state)?;
            eprintln!("wgpu backend: {}", ctx.describe());
            (Stepper::Gpu(Box::new(sim)), GPU_SUBSTEPS)
        }
    };
    let mut k = 0;
    while k < steps {
        let t = k as f64 * cfg.dt;
        let push = push_at(k);
        let mut n = 1;
        while n < chunk && k + n < steps && (k + n) % 4 != 0 && push_at(k + n) == push {
            n += 1;
        }
        for e in 0..envs {
            data.set_external_force(e, push_body, [push, 0.0, 0.0], push_point);
        }
        if scenario == Scenario::Swing && k % 4 == 0 {
            swing_targets(&model, &mut data, envs, &mut rng);
        }
        stepper.step(&model, cfg, &mut state, &mut data, n)?;
        k += n;
        anyhow::ensure!(
            !data.nonfinite[0],
            "environment 0 became non-finite at t = {:.3} s",
            (k - 1) as f64 * cfg.dt
        );
        let t = t + (n - 1) as f64 * cfg.dt;
        if (k - 1) % 4 == 3 {
            let fz: f32 = (0..data.candidates.len())
                .map(|c| data.contact_normal_force[c * s])
                .sum();
            write!(csv, "{:.4}", t + cfg.dt)?;
            for buf in [&state.base_pos[..], &state.base_quat[..]] {
                for c in 0..buf.len() / s {
                    write!(csv, ",{:.6}", buf[c * s])?;
                }
            }
            write!(csv, ",{fz:.3},{push}")?;
            for j in 0..model.n_joints() {
                write!(csv, ",{:.6}", state.q[j * s])?;
            }
            csv.push('\n');
            if let Some(rec) = recorder.as_mut() {
                rec.write_frame(t + cfg.dt, &model, &state, &data, 0, &[])?;
            }
        }
    }
    if let Some(mut rec) = recorder {
        rec.finish()?;
        eprintln!(
            "recorded environment 0 to {}",
            record.map(|p| p.display().to_string()).unwrap_or_default()
        );
    }
    write_atomically(output, csv.as_bytes())?;
    eprintln!("wrote {} rows to {}", steps / 4, output.display());
    Ok(())
}

fn gpu_bench_step(
    model: &Model,
    cfg: &StepConfig,
    scenario: Scenario,
    envs: usize,
    seconds: f64,
) -> Result<(String, serde_json::Value)> {
    let ctx = ceer_gpu::GpuContext::new()?;
    let r = ceer_gpu::bench::step(&ctx, model, cfg, scenario, envs, GPU_SUBSTEPS, 100, seconds)?;
    let line = format!(
        "step ({}, wgpu, {}): {} envs, {} substeps per policy step, dt {}: {:.0} env-steps/s ({:.0} policy steps/s; step kernel alone {:.0} env-steps/s), {:.1} active contacts, {} B/env",
        r.scenario,
        ctx.adapter_name(),
        r.envs,
        r.substeps,
        r.dt,
        r.per_env_per_s,
        r.policy_steps_per_s,
        r.kernel_per_env_per_s,
        r.mean_active_contacts,
        r.bytes_per_env
    );
    let value = serde_json::json!({
        "scenario": r.scenario,
        "backend": "wgpu",
        "adapter": ctx.adapter_name(),
        "envs": r.envs,
        "substeps": r.substeps,
        "dt": r.dt,
        "iterations": r.iterations * r.substeps,
        "policy_iterations": r.iterations,
        "seconds": r.seconds,
        "per_env_per_s": r.per_env_per_s,
        "policy_steps_per_s": r.policy_steps_per_s,
        "kernel_per_env_per_s": r.kernel_per_env_per_s,
        "mean_active_contacts": r.mean_active_contacts,
        "nonfinite_envs": r.nonfinite_envs,
        "bytes_per_env": r.bytes_per_env,
    });
    Ok((line, value))
}

fn gpu_bench_forward_dynamics(
    model: &Model,
    envs: usize,
    seconds: f64,
) -> Result<(String, serde_json::Value)> {
    let ctx = ceer_gpu::GpuContext::new()?;
    let r = ceer_gpu::bench::run(&ctx, model, ceer_gpu::Stage::ForwardDynamics, envs, seconds)?;
    let line = format!(
        "forward dynamics (wgpu, {}): {} envs: {:.0} env evaluations/s ({:.3} µs per env)",
        ctx.adapter_name(),
        r.envs,
        r.per_env_per_s,
        1e6 / r.per_env_per_s
    );
    let value = serde_json::json!({
        "stage": "forward-dynamics",
        "backend": "wgpu",
        "adapter": ctx.adapter_name(),
        "envs": r.envs,
        "iterations": r.iterations,
        "seconds": r.seconds,
        "per_env_per_s": r.per_env_per_s,
        "us_per_env": 1e6 / r.per_env_per_s,
    });
    Ok((line, value))
}

fn parity(model: &Model, envs: usize, seed: u64, json: bool) -> Result<()> {
    let ctx = ceer_gpu::GpuContext::new()?;
    let report = ceer_gpu::parity::run(&ctx, model, envs, seed)?;
    if json {
        let stages: Vec<_> = report
            .stages
            .iter()
            .map(|s| {
                serde_json::json!({
                    "stage": s.stage,
                    "tolerance": ceer_gpu::parity::tolerance(&s.stage),
                    "max_rel_diff": s.max_rel_diff,
                    "max_rel_diff_elementwise": s.max_rel_diff_elementwise,
                    "max_abs_diff": s.max_abs_diff,
                    "max_abs_value": s.max_abs_value,
                    "cpu_f32_vs_f64": s.cpu_f32_vs_f64,
                    "count": s.count,
                })
            })
            .collect();
        let horizons: Vec<_> = report
            .horizons
            .iter()
            .map(|h| {
                serde_json::json!({
                    "steps": h.steps,
                    "tolerance": ceer_gpu::parity::tolerance("step"),
                    "max_rel_diff": h.max_rel_diff,
                    "groups": h.groups.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
                    "cpu_f32_vs_f64": h.cpu_f32_vs_f64,
                    "cpu_f32_vs_perturbed": h.cpu_f32_vs_perturbed,
                    "max_rel_diff_all_envs": h.max_rel_diff_all_envs,
                    "rounding_sensitive_envs": h.rounding_sensitive_envs,
                    "nonfinite_cpu": h.nonfinite_cpu,
                    "nonfinite_gpu": h.nonfinite_gpu,
                })
            })
            .collect();
        let value = serde_json::json!({
            "max_rel_diff": report.max_rel_diff(),
            "passes": report.passes(),
            "adapter": report.adapter,
            "backend": report.backend,
            "envs": report.n_envs,
            "seed": report.seed,
            "stages": stages,
            "horizons": horizons,
        });
        println!("{value}");
    } else {
        println!("adapter: {} ({})", report.adapter, report.backend);
        for s in &report.stages {
            println!(
                "{:<17} max_rel_diff {:.3e} (element-wise {:.3e}, max abs {:.3e})",
                s.stage, s.max_rel_diff, s.max_rel_diff_elementwise, s.max_abs_diff
            );
        }
        for h in &report.horizons {
            println!(
                "step x{:<11} max_rel_diff {:.3e} (cpu f32 vs f64 {:.3e}; all envs {:.3e}, {} rounding-sensitive)",
                h.steps,
                h.max_rel_diff,
                h.cpu_f32_vs_f64.unwrap_or(f64::NAN),
                h.max_rel_diff_all_envs,
                h.rounding_sensitive_envs
            );
        }
        println!("max_rel_diff {:.3e}", report.max_rel_diff());
    }
    anyhow::ensure!(
        report.passes(),
        "GPU/CPU parity outside the tolerances (ceer_gpu::parity::tolerance)"
    );
    Ok(())
}
