//! GPU ↔ CPU parity of every GPU stage on random G1 states (one test, one process: the software
//! adapter compiles kernels slowly). Without an adapter the test says it was skipped and passes.

use ceer_gpu::{GpuContext, GpuError, parity};
use ceer_sim::BaseKind;

/// Kinematics: body positions (m) and rotation entries agree to this, relative to each
/// environment's largest value with a 1 m floor (measured on lavapipe: 0, bit-identical).
const TOL_KINEMATICS: f64 = 1e-6;
/// Forward dynamics: q̈ agrees to this, relative to each environment's largest |q̈| (floor
/// 1 rad/s²). Measured on lavapipe: 5.1e-6 floating, 4.7e-6 fixed; the CPU f32 path itself is
/// 1.5e-5 from f64 on the same states.
const TOL_FORWARD_DYNAMICS: f64 = 1e-4;

#[test]
fn gpu_stages_match_cpu_f32() {
    let ctx = match GpuContext::new() {
        Ok(ctx) => ctx,
        Err(GpuError::NoAdapter { tried, reason }) => {
            println!("skipped: no GPU adapter (tried: {tried}): {reason}");
            return;
        }
        Err(e) => panic!("GPU context failed: {e}"),
    };
    println!("adapter: {}", ctx.describe());
    for base in [BaseKind::Floating, BaseKind::Fixed] {
        let model = ceer_sim::g1::load(base).unwrap();
        // 333: not a multiple of the workgroup or lane width.
        let report = parity::run(&ctx, &model, 333, 11).unwrap();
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
                _ => TOL_FORWARD_DYNAMICS,
            };
            assert!(
                s.max_rel_diff <= tol,
                "{base:?} {}: max_rel_diff {} > {tol}",
                s.stage,
                s.max_rel_diff
            );
        }
    }
}
