//! The stiffness protocol on the fixed-base, PD-only G1: the measured apparent stiffness per hand
//! and axis matches the analytic `1 / (J K_p⁻¹ Jᵀ)_dd` within 10 %, with `J` the hand point's
//! geometric Jacobian (joint axes × lever arms, computed here independently of the library's
//! finite differences) at the baseline environment's equilibrium configuration. Also checks the
//! report's shape, JSON keys and files.

#![allow(clippy::needless_range_loop)]

use std::sync::OnceLock;

use ceer_env::protocol::{
    Axis, Hand, PdController, ProtocolConfig, StiffnessReport, pd_analytic_stiffness, percentile,
    run_stiffness_protocol,
};
use ceer_sim::dynamics::{BaseState, Workspace, kinematics};
use ceer_sim::model::JointKind;
use ceer_sim::spatial::{Sv, V3};
use ceer_sim::{BaseKind, Model, g1};

fn fixed_model() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| g1::load(BaseKind::Fixed).unwrap())
}

/// One protocol run shared by the tests of this file.
fn fixed_report() -> &'static StiffnessReport {
    static R: OnceLock<StiffnessReport> = OnceLock::new();
    R.get_or_init(|| {
        let model = fixed_model();
        let mut pd = PdController::g1_stand(model);
        run_stiffness_protocol(&mut pd, model, &ProtocolConfig::default()).unwrap()
    })
}

/// Geometric Jacobian of `frame`'s origin in the root frame (base at the identity): column `j` is
/// `a_j × (p − o_j)` for a revolute ancestor joint with world axis `a_j` through `o_j`.
fn geometric_jacobian(model: &Model, q: &[f64], frame: &str) -> Vec<[f64; 3]> {
    let f = &model.frames[model.frame_index(frame).unwrap()];
    let mut ws = Workspace::<f64>::new(model);
    let base = BaseState {
        pos: V3::zero(),
        quat: [1.0, 0.0, 0.0, 0.0],
        twist: Sv::zero(),
    };
    kinematics(model, &mut ws, &base, q);
    let o = f.pose.pos;
    let p = ws.x_world[f.body].apply_point(V3::new(o[0], o[1], o[2]));
    let mut ancestors = vec![false; model.n_bodies()];
    let mut b = Some(f.body);
    while let Some(i) = b {
        ancestors[i] = true;
        b = model.bodies[i].parent;
    }
    (0..model.n_joints())
        .map(|j| {
            let body = j + 1;
            if !ancestors[body] {
                return [0.0; 3];
            }
            assert_eq!(model.joints[j].kind, JointKind::Revolute);
            let x = &ws.x_world[body];
            let ax = model.joints[j].axis;
            let a = x.rot.mul_vec(V3::new(ax[0], ax[1], ax[2]));
            let c = a.cross(p.sub(x.pos));
            [c.x, c.y, c.z]
        })
        .collect()
}

/// `1 / (J K_p⁻¹ Jᵀ)_dd` per axis.
fn analytic(model: &Model, q: &[f64], kp: &[f64], frame: &str) -> [f64; 3] {
    let jac = geometric_jacobian(model, q, frame);
    std::array::from_fn(|d| {
        1.0 / jac
            .iter()
            .zip(kp)
            .map(|(col, k)| col[d] * col[d] / k)
            .sum::<f64>()
    })
}

fn joint_vec(model: &Model, map: &std::collections::BTreeMap<String, f64>) -> Vec<f64> {
    model.joint_names().iter().map(|n| map[n]).collect()
}

#[test]
fn fixed_base_pd_apparent_stiffness_matches_analytic_within_10_percent() {
    let model = fixed_model();
    let report = fixed_report();
    let q_eq = joint_vec(model, &report.baseline_joint_pos);
    let kp = joint_vec(model, &report.kp);
    assert_eq!(report.falls, 0);
    for hand in Hand::ALL {
        let k_ref = analytic(model, &q_eq, &kp, hand.frame_name());
        let k_lib = pd_analytic_stiffness(model, &q_eq, &kp, report.ee.get(hand));
        for axis in Axis::ALL {
            let a = axis as usize;
            let s = report.per_axis.get(hand).get(axis);
            let err = (s.apparent_median - k_ref[a]).abs() / k_ref[a];
            eprintln!(
                "{} {}: analytic {:8.1} N/m, protocol median {:8.1} (P5 {:8.1}, P95 {:8.1}), \
                 error {:5.2} %, max displacement {:.4} m",
                hand.name(),
                axis.name(),
                k_ref[a],
                s.apparent_median,
                s.apparent_p5,
                s.apparent_p95,
                100.0 * err,
                s.max_displacement_m
            );
            assert_eq!(s.n_trials, 10);
            assert!(err < 0.10, "{} {}: {err}", hand.name(), axis.name());
            assert!((k_lib[a] - k_ref[a]).abs() < 1e-5 * k_ref[a]);
            assert_eq!(s.analytic_pd, Some(k_lib[a]));
            assert!(s.apparent_p5 <= s.apparent_median && s.apparent_median <= s.apparent_p95);
        }
    }
}

#[test]
fn fixed_base_report_is_complete() {
    let model = fixed_model();
    let report = fixed_report();
    assert_eq!((report.n_envs, report.baseline_env), (61, 60));
    assert_eq!(report.trials.len(), 60);
    assert_eq!(report.base, "fixed");
    assert_eq!(report.controller, "pd");
    // Every trial yields along its force.
    for t in &report.trials {
        assert!(!t.fell);
        assert!(t.displacement_along_force_m > 0.0, "{t:?}");
    }
    // The baseline sags a little under gravity from the stand pose's EE positions.
    for hand in Hand::ALL {
        let e = report.nominal_error.baseline_env.get(hand);
        assert!(*e > 0.0 && *e < 0.05, "{}: {e}", hand.name());
    }
    assert_eq!(report.nominal_error.pre_ramp.n, 122);
    assert_eq!(report.nominal_error.perturbed.n, 60);
    let json: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
    for hand in ["left", "right"] {
        for axis in ["x", "y", "z"] {
            for key in ["apparent_median", "apparent_p5", "apparent_p95"] {
                assert!(
                    json["per_axis"][hand][axis][key].is_f64(),
                    "{hand}.{axis}.{key}"
                );
            }
        }
        assert!(json["ee"][hand]["link"].is_string());
        assert_eq!(json["ee"][hand]["offset"].as_array().unwrap().len(), 3);
    }
    assert_eq!(json["ee"]["left"]["link"], "left_wrist_yaw_link");
    assert_eq!(json["pose"]["left_elbow_joint"], 0.9);
    assert_eq!(json["kp"]["left_elbow_joint"], 200.0);
    assert_eq!(json["kp"]["waist_yaw_joint"], 500.0);
    assert_eq!(json["pose"].as_object().unwrap().len(), model.n_joints());

    let dir = std::env::temp_dir().join(format!("ceer-env-stiffness-{}", std::process::id()));
    let files = report.write_outputs(&dir).unwrap();
    let png = std::fs::read(&files.plot).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let trials = std::fs::read_to_string(&files.trials_csv).unwrap();
    assert_eq!(trials.lines().count(), 61);
    let per_axis = std::fs::read_to_string(&files.per_axis_csv).unwrap();
    assert_eq!(per_axis.lines().count(), 7);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn percentiles_interpolate_linearly() {
    let v: Vec<f64> = (1..=10).map(f64::from).collect();
    assert_eq!(percentile(&v, 50.0), 5.5);
    assert!((percentile(&v, 5.0) - 1.45).abs() < 1e-12);
    assert!((percentile(&v, 95.0) - 9.55).abs() < 1e-12);
    assert_eq!(percentile(&v, 100.0), 10.0);
    assert!(percentile(&[], 50.0).is_nan());
}

#[test]
fn halved_and_anisotropic_gains_still_match_analytic() {
    let model = fixed_model();
    let mut pd = PdController::g1_stand(model);
    // Softer arms, stiffer waist: the Cartesian stiffness changes shape, the match must hold.
    for (j, joint) in model.joints.iter().enumerate() {
        if joint.name.starts_with("waist") {
            pd.kp[j] *= 2.0;
        } else {
            pd.kp[j] *= 0.5;
        }
    }
    let report = run_stiffness_protocol(&mut pd, model, &ProtocolConfig::default()).unwrap();
    let q_eq = joint_vec(model, &report.baseline_joint_pos);
    let kp = joint_vec(model, &report.kp);
    assert_eq!(kp, pd.kp);
    for hand in Hand::ALL {
        let k_ref = analytic(model, &q_eq, &kp, hand.frame_name());
        for axis in Axis::ALL {
            let s = report.per_axis.get(hand).get(axis);
            let err = (s.apparent_median - k_ref[axis as usize]).abs() / k_ref[axis as usize];
            eprintln!(
                "soft arms {} {}: analytic {:8.1}, protocol {:8.1}, error {:5.2} %",
                hand.name(),
                axis.name(),
                k_ref[axis as usize],
                s.apparent_median,
                100.0 * err
            );
            assert!(err < 0.10, "{} {}: {err}", hand.name(), axis.name());
        }
    }
}

/// The free-base PD-only G1 has no balance controller: strong forward pushes on one hand may
/// topple it. Fallen trials are reported and left out of the statistics; the unperturbed baseline
/// and the lateral and vertical pushes keep it standing.
#[test]
fn floating_base_pd_reports_falls_and_excludes_them() {
    let model = g1::load(BaseKind::Floating).unwrap();
    let mut pd = PdController::g1_stand(&model);
    let report = run_stiffness_protocol(&mut pd, &model, &ProtocolConfig::default()).unwrap();
    assert_eq!(report.base, "floating");
    let fallen: Vec<_> = report.trials.iter().filter(|t| t.fell).collect();
    assert_eq!(report.falls, fallen.len(), "the baseline stands");
    assert!(fallen.iter().all(|t| t.trial.axis == Axis::X), "{fallen:?}");
    for hand in Hand::ALL {
        for axis in Axis::ALL {
            let s = report.per_axis.get(hand).get(axis);
            let fell = fallen
                .iter()
                .filter(|t| t.trial.hand == hand && t.trial.axis == axis)
                .count();
            assert_eq!(s.analytic_pd, None);
            assert_eq!(s.n_trials, 10 - fell);
            assert!(s.apparent_median.is_finite() && s.apparent_median > 0.0);
            eprintln!(
                "floating {} {}: median {:8.1} (P5 {:8.1}, P95 {:8.1}) N/m, {fell} fell",
                hand.name(),
                axis.name(),
                s.apparent_median,
                s.apparent_p5,
                s.apparent_p95
            );
        }
    }
    assert_eq!(report.nominal_error.perturbed.n, 60 - fallen.len());
}

/// Without gravity the equilibrium is the stand pose itself and the only remaining difference
/// to the linear analytic value is the geometric nonlinearity over the 5–30 N trials; the few-
/// percent excess stiffness with gravity is the hanging arms' gravitational restoring stiffness.
#[test]
fn zero_gravity_matches_analytic_closely() {
    let mut model = g1::load(BaseKind::Fixed).unwrap();
    model.set_gravity([0.0; 3]);
    let mut pd = PdController::g1_stand(&model);
    let report = run_stiffness_protocol(&mut pd, &model, &ProtocolConfig::default()).unwrap();
    let q_eq = joint_vec(&model, &report.baseline_joint_pos);
    for (a, b) in q_eq.iter().zip(&pd.pose) {
        assert!((a - b).abs() < 1e-4, "baseline at the stand pose");
    }
    for hand in Hand::ALL {
        let k_ref = analytic(&model, &pd.pose, &pd.kp, hand.frame_name());
        for axis in Axis::ALL {
            let s = report.per_axis.get(hand).get(axis);
            let err = (s.apparent_median - k_ref[axis as usize]).abs() / k_ref[axis as usize];
            eprintln!(
                "zero gravity {} {}: analytic {:8.1}, protocol {:8.1}, error {:5.2} %",
                hand.name(),
                axis.name(),
                k_ref[axis as usize],
                s.apparent_median,
                100.0 * err
            );
            assert!(err < 0.005, "{} {}: {err}", hand.name(), axis.name());
        }
    }
}
