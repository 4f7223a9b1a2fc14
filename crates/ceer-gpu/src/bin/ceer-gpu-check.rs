//! `ceer-gpu-check [--seconds S] [ENVS...]`: the device check of the GPU backend. Prints the
//! adapter, the GPU/CPU parity of every GPU stage on random G1 states, and a table of kernel
//! throughput per stage for each environment count (default 4096 16384 65536). Exits non-zero
//! when no adapter exists or parity exceeds 1e-4. Needs only this crate (no burn), so a GPU
//! machine builds it in a minute or two.

use std::process::ExitCode;

use ceer_gpu::{GpuContext, Stage, bench, parity};
use ceer_sim::BaseKind;

fn main() -> ExitCode {
    let mut seconds = 2.0;
    let mut envs = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--seconds" {
            seconds = args.next().and_then(|s| s.parse().ok()).unwrap_or(seconds);
        } else if let Ok(n) = a.parse::<usize>() {
            envs.push(n);
        } else {
            eprintln!("usage: ceer-gpu-check [--seconds S] [ENVS...]");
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
    let mut ok = true;
    match parity::run(&ctx, &model, 1024, 11) {
        Ok(r) => {
            for s in &r.stages {
                println!(
                    "parity {:<17} max_rel_diff {:.3e} (element-wise {:.3e}; cpu f32 vs f64 {})",
                    s.stage,
                    s.max_rel_diff,
                    s.max_rel_diff_elementwise,
                    s.cpu_f32_vs_f64
                        .map_or("-".to_string(), |v| format!("{v:.3e}"))
                );
            }
            ok &= r.max_rel_diff() <= 1e-4;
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
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
