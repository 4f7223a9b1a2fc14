//! The EE metrics (spec §4.2) on synthetic springs and hand-computed numbers: the compliance-matrix
//! fit and its error, MAPE, the global trend fit and the workspace per-component errors.

// Index loops mirror the equations they check.
#![allow(clippy::needless_range_loop)]

use ceer_env::ee_metrics::{
    ForceDisplacement, MetricError, StiffnessPair, WorkspaceSample, compliance_matrix_error,
    fit_compliance_matrix, stiffness_mape, trend_fit, workspace_errors,
};

/// Forces along ±x/±y/±z at two magnitudes plus zero-force rows: the protocol's design.
fn design() -> Vec<[f64; 3]> {
    let mut f = Vec::new();
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            for m in [10.0, 30.0] {
                let mut v = [0.0; 3];
                v[axis] = sign * m;
                f.push(v);
            }
        }
    }
    f.extend([[0.0; 3]; 12]);
    f
}

fn spring(c: [[f64; 3]; 3], b: [f64; 3]) -> Vec<ForceDisplacement> {
    design()
        .into_iter()
        .map(|f| ForceDisplacement {
            force_n: f,
            displacement_m: std::array::from_fn(|r| {
                b[r] + (0..3).map(|k| c[r][k] * f[k]).sum::<f64>()
            }),
        })
        .collect()
}

#[test]
fn ideal_spring_fits_exactly() {
    let k = [150.0, 300.0, 500.0];
    let c = [
        [1.0 / 150.0, 0.0, 0.0],
        [0.0, 1.0 / 300.0, 0.0],
        [0.0, 0.0, 1.0 / 500.0],
    ];
    let fit = fit_compliance_matrix(&spring(c, [0.0; 3])).unwrap();
    assert!(compliance_matrix_error(&fit.matrix_m_per_n, k).unwrap() < 1e-12);
    assert!(fit.offset_m.iter().all(|b| b.abs() < 1e-14));
}

/// A spring twice as stiff as commanded, with a bias and an x→z coupling of 1e-3 m/N:
/// `Ĉ − C* = diag(−1/400, −1/400, −1/400) + 1e-3 e_z e_xᵀ` at K = 200; so the error is
/// `sqrt(3/400² + 1e-6) / sqrt(3/200²)`.
#[test]
fn stiffer_coupled_spring_has_the_hand_computed_error() {
    let mut c = [[0.0; 3]; 3];
    for (d, row) in c.iter_mut().enumerate() {
        row[d] = 1.0 / 400.0;
    }
    c[2][0] = 1e-3;
    let b = [0.01, -0.02, 0.005];
    let fit = fit_compliance_matrix(&spring(c, b)).unwrap();
    for d in 0..3 {
        assert!((fit.offset_m[d] - b[d]).abs() < 1e-12);
    }
    assert!((fit.matrix_m_per_n[2][0] - 1e-3).abs() < 1e-12);
    let want = (3.0 / 400.0f64.powi(2) + 1e-6).sqrt() / (3.0 / 200.0f64.powi(2)).sqrt();
    let got = compliance_matrix_error(&fit.matrix_m_per_n, [200.0; 3]).unwrap();
    assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    // Without the coupling exactly one half.
    c[2][0] = 0.0;
    let fit = fit_compliance_matrix(&spring(c, b)).unwrap();
    let got = compliance_matrix_error(&fit.matrix_m_per_n, [200.0; 3]).unwrap();
    assert!((got - 0.5).abs() < 1e-9);
}

#[test]
fn degenerate_inputs_are_errors() {
    let only_x: Vec<ForceDisplacement> = (0..8)
        .map(|i| ForceDisplacement {
            force_n: [i as f64, 0.0, 0.0],
            displacement_m: [0.0; 3],
        })
        .collect();
    assert_eq!(fit_compliance_matrix(&only_x), Err(MetricError::Singular));
    assert!(matches!(
        fit_compliance_matrix(&only_x[..3]),
        Err(MetricError::TooFewSamples { .. })
    ));
    assert!(compliance_matrix_error(&[[0.0; 3]; 3], [0.0, 1.0, 1.0]).is_err());
    assert_eq!(stiffness_mape(&[]), None);
}

fn pairs(v: &[(f64, f64)]) -> Vec<StiffnessPair> {
    v.iter()
        .map(|&(k_cmd_n_per_m, k_hat_n_per_m)| StiffnessPair {
            k_cmd_n_per_m,
            k_hat_n_per_m,
        })
        .collect()
}

#[test]
fn ideal_stiffness_gives_mape_zero_slope_one_r2_one() {
    let p = pairs(&[
        (100.0, 100.0),
        (200.0, 200.0),
        (600.0, 600.0),
        (150.0, 150.0),
    ]);
    assert_eq!(stiffness_mape(&p), Some(0.0));
    let t = trend_fit(&p);
    assert!((t.slope.unwrap() - 1.0).abs() < 1e-12);
    assert!(t.intercept.unwrap().abs() < 1e-9);
    assert!((t.r2.unwrap() - 1.0).abs() < 1e-12);
    assert_eq!(t.n, 4);
}

/// K = 100, 200, 300 measured as 120, 180, 330: means 200 and 210, S_xy = 21000,
/// S_xx = 20000 → α = 1.05, β = 0; residuals 15, −30, 15 → SS_res = 1350,
/// SS_tot = 23400 → R² = 1 − 1350/23400; MAPE = (0.2 + 0.1 + 0.1)/3.
#[test]
fn known_errors_by_hand() {
    let p = pairs(&[(100.0, 120.0), (200.0, 180.0), (300.0, 330.0)]);
    assert!((stiffness_mape(&p).unwrap() - 0.4 / 3.0).abs() < 1e-12);
    let t = trend_fit(&p);
    assert!((t.slope.unwrap() - 1.05).abs() < 1e-12);
    assert!(t.intercept.unwrap().abs() < 1e-9);
    assert!((t.r2.unwrap() - (1.0 - 1350.0 / 23400.0)).abs() < 1e-12);
    // One commanded value: no slope.
    assert_eq!(
        trend_fit(&pairs(&[(200.0, 190.0), (200.0, 230.0)])).slope,
        None
    );
}

/// Two poses; pose 1's z error is 40 mm (left) and 20 mm (right) → 30 mm, the worst.
#[test]
fn workspace_errors_by_hand() {
    let s = |pose, hand, e: [f64; 3]| WorkspaceSample {
        pose,
        hand,
        abs_err_m: e,
    };
    let samples = [
        s(0, 0, [0.010, 0.0, 0.0]),
        s(0, 0, [0.030, 0.0, 0.0]),
        s(0, 1, [0.010, 0.002, 0.0]),
        s(1, 0, [0.0, 0.0, 0.040]),
        s(1, 1, [0.0, 0.0, 0.020]),
    ];
    let w = workspace_errors(&samples, 2).unwrap();
    // x: pose 0 = ½(20 + 10) = 15 mm, pose 1 = 0 → 7.5; y: ½(0 + 2)/2 = 0.5; z: 30/2 = 15.
    let want = [7.5, 0.5, 15.0];
    for c in 0..3 {
        assert!((w.component_err_mm[c] - want[c]).abs() < 1e-9, "{w:?}");
    }
    assert_eq!(w.max_pose_component_err_mm.pose, 1);
    assert_eq!(w.max_pose_component_err_mm.component, 2);
    assert!((w.max_pose_component_err_mm.value - 30.0).abs() < 1e-9);
    assert!(workspace_errors(&samples[..3], 2).is_err());
}
