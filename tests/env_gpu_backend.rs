//! The environment layer on the wgpu backend equals it on the CPU (within the f32 tolerance of the
//! simulator parity) for a short horizon. Without a GPU adapter the test says it was skipped.

use ceer_env::env::{EnvConfig, G1Env};
use ceer_gpu::{GpuBackend, GpuContext};

/// Short horizons of contact dynamics agree to ~1e-4 (see `crates/ceer-gpu/tests/parity.rs`);
/// observations mix positions, velocities and commands of similar scale.
const TOL: f32 = 1e-3;

#[test]
fn g1_env_steps_the_same_on_gpu_and_cpu() {
    let Some(ctx) = GpuContext::new_or_skip().expect("GPU context") else {
        return;
    };
    let cfg = EnvConfig {
        num_envs: 37,
        ..EnvConfig::default()
    };
    let mut cpu = G1Env::new(cfg.clone()).unwrap();
    let mut gpu = G1Env::new(cfg).unwrap();
    gpu.set_backend(Box::new(
        GpuBackend::new(&ctx, &gpu.model, gpu.num_envs()).unwrap(),
    ));
    println!("{} vs {}", cpu.backend_name(), gpu.backend_name());
    let a = cpu.reset().obs.clone();
    let b = gpu.reset().obs.clone();
    assert_eq!(a, b, "resets are host-side and identical");
    // Small, varied actions so that joints move and feet load differently per env.
    let actions: Vec<f32> = (0..cpu.num_envs() * cpu.action_dim())
        .map(|i| 0.2 * ((i * 37 % 101) as f32 / 101.0 - 0.5))
        .collect();
    let mut worst = 0.0f32;
    for _ in 0..5 {
        let c = cpu.try_step(&actions).unwrap().clone();
        let g = gpu.try_step(&actions).unwrap().clone();
        assert_eq!(c.terminated, g.terminated);
        let scale = c.obs.iter().fold(1.0f32, |m, x| m.max(x.abs()));
        for (x, y) in c.obs.iter().zip(&g.obs) {
            worst = worst.max((x - y).abs() / scale);
        }
    }
    println!("worst observation difference over 5 policy steps: {worst:.2e} (relative)");
    assert!(worst < TOL, "observations differ by {worst}");
}

/// The stiffness protocol steps through the same `StepBackend` as the environments, so it runs on
/// wgpu too: the 60 PD trials on the welded G1 (no contacts, so the two f32 paths stay close over
/// the 3.5 s run) give the same displacements on both backends.
#[test]
fn stiffness_protocol_runs_the_same_on_gpu_and_cpu() {
    use ceer_env::protocol::{
        PdController, ProtocolConfig, protocol_envs, run_stiffness_protocol_on,
    };
    use ceer_sim::{BaseKind, CpuBackend, g1};
    let Some(ctx) = GpuContext::new_or_skip().expect("GPU context") else {
        return;
    };
    let model = g1::load(BaseKind::Fixed).unwrap();
    let cfg = ProtocolConfig::default();
    let mut gpu = GpuBackend::new(&ctx, &model, protocol_envs(&cfg)).unwrap();
    let run = |backend: &mut dyn ceer_sim::StepBackend| {
        let mut pd = PdController::g1_stand(&model);
        run_stiffness_protocol_on(&mut pd, &model, &cfg, &mut (), backend).unwrap()
    };
    let cpu_report = run(&mut CpuBackend);
    let gpu_report = run(&mut gpu);
    let mut worst = 0.0f64;
    for (c, g) in cpu_report.trials.iter().zip(&gpu_report.trials) {
        for (x, y) in c.displacement_root_m.iter().zip(&g.displacement_root_m) {
            worst = worst.max((x - y).abs());
        }
    }
    let largest = cpu_report
        .trials
        .iter()
        .map(|t| t.displacement_along_force_m.abs())
        .fold(0.0, f64::max);
    println!("worst displacement difference {worst:.2e} m of displacements up to {largest:.3} m");
    assert!(largest > 0.01, "the trials move the hands");
    assert!(
        worst < 1e-4,
        "the backends' displacements differ by {worst} m"
    );
}
