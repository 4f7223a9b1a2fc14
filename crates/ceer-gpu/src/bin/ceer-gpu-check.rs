//! `ceer-gpu-check [--seconds S] [--parity-envs N] [--settle STEPS] [ENVS...]`: the device check of the GPU
//! backend. Prints the adapter, the GPU/CPU parity of every GPU stage and of 1/5/20-step
//! horizons, a table of kernel throughput per stage, and a table of physics step throughput
//! (policy step = 4 substeps) for each environment count (default 4096 16384 65536). Exits
//! non-zero when no adapter exists or parity exceeds `ceer_gpu::parity::tolerance`. Needs only
//! this crate (no burn), so a GPU machine builds it in a minute or two.

use std::process::ExitCode;

use ceer_gpu::{GpuContext, Stage, bench, parity};
use ceer_sim::BaseKind;
use ceer_sim::scenario::Scenario;
use ceer_sim::step::StepConfig;

fn main() -> ExitCode {
    let mut seconds = 2.0;
    let mut parity_envs = 1024;
    let mut settle = 100;
    let mut envs = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--seconds" {
            seconds = args.next().and_then(|s| s.parse().ok()).unwrap_or(seconds);
        } else if a == "--settle" {
            settle = args.next().and_then(|s| s.parse().ok()).unwrap_or(settle);
        } else if a == "--parity-envs" {
            parity_envs = args
                .next()
                .and_then(|s| s.parse().ok())
                .unwrap_or(parity_envs);
        } else if let Ok(n) = a.parse::<usize>() {
            envs.push(n);
        } else {
            eprintln!(
                "usage: ceer-gpu-check [--seconds S] [--parity-envs N] [--settle STEPS] [ENVS...]"
            );
            return ExitCode::from(2);
        }
    }
    if envs.is_empty() {
        envs = vec![4096, 16384, 65536];
    }
    let ctx = match GpuContext::new() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(1);
        }
    };
    println!("adapter: {}", ctx.describe());
    let model = ceer_sim::g1::load(BaseKind::Floating).expect("built-in G1");
    println!(
        "scratch: {} floats per env; storage binding limit {} MiB",
        ceer_gpu::sim::scratch_slots(&model),
        ctx.limits.max_storage_buffer_binding_size >> 20
    );
    let mut ok = true;
    match parity::run(&ctx, &model, parity_envs, 11) {
        Ok(r) => {
            for s in &r.stages {
                println!(
                    "parity {:<17} max_rel_diff {:.3e} (element-wise {:.3e}; cpu f32 vs f64 {}; tolerance {:.0e})",
                    s.stage,
                    s.max_rel_diff,
                    s.max_rel_diff_elementwise,
                    s.cpu_f32_vs_f64
                        .map_or("-".to_string(), |v| format!("{v:.3e}")),
                    parity::tolerance(&s.stage)
                );
            }
            for h in &r.horizons {
                println!(
                    "parity step x{:<3}           max_rel_diff {:.3e} (cpu f32 vs f64 {}, vs perturbed {}; all envs {:.3e}, {} rounding-sensitive; non-finite cpu {} gpu {}; tolerance {:.0e})",
                    h.steps,
                    h.max_rel_diff,
                    h.cpu_f32_vs_f64
                        .map_or("-".to_string(), |v| format!("{v:.3e}")),
                    h.cpu_f32_vs_perturbed
                        .map_or("-".to_string(), |v| format!("{v:.3e}")),
                    h.max_rel_diff_all_envs,
                    h.rounding_sensitive_envs,
                    h.nonfinite_cpu,
                    h.nonfinite_gpu,
                    parity::tolerance("step")
                );
            }
            println!(
                "parity max_rel_diff {:.3e} ({} envs, {} dispatch chunk(s))",
                r.max_rel_diff(),
                r.n_envs,
                r.n_chunks
            );
            ok &= r.passes();
        }
        Err(e) => {
            eprintln!("parity failed: {e}");
            ok = false;
        }
    }
    println!();
    println!("| stage | envs | env evaluations/s | µs per env | dispatches |");
    println!("|---|---:|---:|---:|---:|");
    for stage in [Stage::Kinematics, Stage::ForwardDynamics] {
        for &n in &envs {
            match bench::run(&ctx, &model, stage, n, seconds) {
                Ok(b) => println!(
                    "| {} | {} | {:.0} | {:.4} | {} |",
                    stage.name(),
                    n,
                    b.per_env_per_s,
                    1e6 / b.per_env_per_s,
                    b.iterations
                ),
                Err(e) => println!("| {} | {} | error: {e} | | |", stage.name(), n),
            }
        }
    }
    println!();
    println!(
        "physics step (swing scenario, dt 0.005, policy step = 4 substeps in one submit; end to end = host targets + upload + substeps + read-back per policy step)"
    );
    println!(
        "| envs | physics env-steps/s (end to end) | policy env-steps/s (end to end) | physics env-steps/s (kernel only) | µs per env-step (kernel) | kernel only, split step | policy steps timed | active contacts |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|");
    let cfg = StepConfig::default();
    for &n in &envs {
        match bench::step(&ctx, &model, &cfg, Scenario::Swing, n, 4, settle, seconds) {
            Ok(b) => {
                println!(
                    "| {} | {:.0} | {:.0} | {:.0} | {:.4} | {:.0} | {} | {:.1} |",
                    n,
                    b.per_env_per_s,
                    b.policy_steps_per_s,
                    b.kernel_per_env_per_s,
                    1e6 / b.kernel_per_env_per_s,
                    b.kernel_split_per_env_per_s,
                    b.iterations,
                    b.mean_active_contacts
                );
                ok &= b.nonfinite_envs == 0;
            }
            Err(e) => println!("| {n} | error: {e} | | | | | | |"),
        }
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
