//! GPU ↔ CPU parity of every GPU stage on random G1 states (one test, one process: the software
//! adapter compiles kernels slowly). Without an adapter the test says it was skipped and passes.

use ceer_gpu::{GpuBackend, GpuContext, GpuError, GpuSim, StepKernel, parity};
use ceer_sim::BaseKind;
use ceer_sim::step::StepConfig;
use ceer_sim::{CpuBackend, StepBackend};

/// Kinematics: body positions (m) and rotation entries agree to this, relative to each
/// environment's largest value with a 1 m floor (measured on lavapipe: 0, bit-identical).
const TOL_KINEMATICS: f64 = 1e-6;
/// Forward dynamics: q̈ agrees to this, relative to each environment's largest |q̈| (floor
/// 1 rad/s²). Measured on lavapipe: 5.1e-6 floating, 4.7e-6 fixed; the CPU f32 path itself is
/// 1.5e-5 from f64 on the same states.
const TOL_FORWARD_DYNAMICS: f64 = 1e-4;
/// Contact stage: candidate points, penetration (m, floor 1 m) and point velocities (m/s, floor
/// 1 m/s) against an f64 evaluation of the same states. Measured on lavapipe: 3.0e-7.
const TOL_CONTACTS: f64 = 1e-5;
/// Contact forces after one step, relative to each environment's largest force (floor 1 N).
/// Measured on lavapipe: 2.6e-5 (133 envs), 2.0e-4 (9000 envs).
const TOL_CONTACT_FORCES: f64 = 1e-3;
/// Stepped horizons (1, 5, 20 steps): state groups relative to their scale (floor 1 unit), over
/// the environments that are not rounding sensitive (`ceer_gpu::parity` module docs). Measured
/// on lavapipe (133 envs): 2.7e-6, 1.5e-5, 1.6e-4, all envs well conditioned.
const TOL_HORIZON: f64 = 1e-3;

#[test]
fn gpu_stages_match_cpu_f32() {
    let Some(ctx) = GpuContext::new_or_skip().expect("GPU context") else {
        return;
    };
    println!("adapter: {}", ctx.describe());
    for base in [BaseKind::Floating, BaseKind::Fixed] {
        let model = ceer_sim::g1::load(base).unwrap();
        // 133: not a multiple of the workgroup or lane width.
        let report = parity::run(&ctx, &model, 133, 11).unwrap();
        for s in &report.stages {
            println!(
                "{base:?} {:<17} max_rel_diff {:.3e} (element-wise {:.3e})  max_abs_diff {:.3e}  (|cpu| up to {:.3e}, {} values; cpu f32 vs f64 {:?})",
                s.stage,
                s.max_rel_diff,
                s.max_rel_diff_elementwise,
                s.max_abs_diff,
                s.max_abs_value,
                s.count,
                s.cpu_f32_vs_f64
            );
            let tol = match s.stage.as_str() {
                "kinematics" => TOL_KINEMATICS,
                "contacts" => TOL_CONTACTS,
                "contact-forces" => TOL_CONTACT_FORCES,
                _ => TOL_FORWARD_DYNAMICS,
            };
            assert!(
                s.max_rel_diff <= tol,
                "{base:?} {}: max_rel_diff {} > {tol}",
                s.stage,
                s.max_rel_diff
            );
        }
        for h in &report.horizons {
            println!(
                "{base:?} step x{:<3} max_rel_diff {:.3e} (cpu f32 vs f64 {:?}, vs perturbed {:?}; all envs {:.3e}, {} rounding-sensitive; non-finite cpu {} gpu {}) {:?}",
                h.steps,
                h.max_rel_diff,
                h.cpu_f32_vs_f64,
                h.cpu_f32_vs_perturbed,
                h.max_rel_diff_all_envs,
                h.rounding_sensitive_envs,
                h.nonfinite_cpu,
                h.nonfinite_gpu,
                h.groups
            );
            assert_eq!((h.nonfinite_cpu, h.nonfinite_gpu), (0, 0));
            assert!(
                h.max_rel_diff <= TOL_HORIZON,
                "{base:?} {} steps: max_rel_diff {} > {TOL_HORIZON}",
                h.steps,
                h.max_rel_diff
            );
        }
        assert_eq!(report.horizons.len(), parity::HORIZONS.len());
    }
}

/// A policy step of four substeps in one submit is four one-substep calls, bit for bit, and the
/// split step kernel gives the fused one's result; bad inputs are errors, not panics.
#[test]
fn gpu_substeps_in_one_submit_equal_single_steps() {
    let Some(ctx) = GpuContext::new_or_skip().expect("GPU context") else {
        return;
    };
    let model = ceer_sim::g1::load(BaseKind::Floating).unwrap();
    let n = 37;
    let sim = GpuSim::new(&ctx, &model, n).unwrap();
    let (state0, mut data_a) = parity::stepped_states(&model, n, 5);
    let (_, mut data_b) = parity::stepped_states(&model, n, 5);
    let mut a = state0.clone();
    sim.upload_state(&state0).unwrap();
    sim.step(&mut a, &mut data_a, 4).unwrap();
    let mut b = state0.clone();
    sim.upload_state(&state0).unwrap();
    for _ in 0..4 {
        sim.step(&mut b, &mut data_b, 1).unwrap();
    }
    assert_eq!(a, b);
    assert_eq!(data_a.contact_normal_force, data_b.contact_normal_force);
    // The split step (two kernels per step) computes the same, bit for bit.
    let (_, mut data_c) = parity::stepped_states(&model, n, 5);
    let mut c = state0.clone();
    sim.set_step_kernel(StepKernel::Split);
    sim.upload_state(&state0).unwrap();
    sim.step(&mut c, &mut data_c, 4).unwrap();
    sim.set_step_kernel(StepKernel::Fused);
    assert_eq!(a, c);
    assert_eq!(data_a.contact_tangent_force, data_c.contact_tangent_force);
    assert!(a != state0, "the state moved");
    assert!(
        data_a.contact_normal_force.iter().any(|f| *f > 0.0),
        "feet in contact"
    );
    // Behind ceer_sim::StepBackend (host state authoritative): same as the CPU backend to
    // the horizon tolerance after a policy step.
    let mut gpu = GpuBackend::from_sim(sim, &model);
    let cfg = StepConfig::default();
    let (mut g, mut data_g) = parity::stepped_states(&model, n, 5);
    let (mut cpu_state, mut data_cpu) = parity::stepped_states(&model, n, 5);
    gpu.step(&model, &cfg, &mut g, &mut data_g, 4).unwrap();
    CpuBackend
        .step(&model, &cfg, &mut cpu_state, &mut data_cpu, 4)
        .unwrap();
    assert_eq!(g, a, "the backend uploads the host state");
    let (diff, _) = parity::state_diff(&g, &cpu_state);
    assert!(diff <= TOL_HORIZON, "GpuBackend vs CpuBackend: {diff}");
    println!(
        "{}: 4 substeps vs CpuBackend max_rel_diff {diff:.3e}",
        gpu.name()
    );
    data_a.payload_body = Some(model.n_bodies());
    assert!(matches!(
        gpu.sim().step(&mut a, &mut data_a, 1),
        Err(GpuError::Layout(_))
    ));
}
