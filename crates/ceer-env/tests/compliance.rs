//! Stage-2 compliance targets, rewards and the analytical mixture, against the paper's formulas
//! and the worked values of the spec (`shared/design/stage2-spec.md` §1, §3).

#![allow(clippy::needless_range_loop)]

use ceer_env::compliance::{
    ComplianceError, EE_EXPERT_NAMES, ExpertSpec, compliance_target, decode_offset,
    ee_tracking_error, force_limit_penalty, margin_force_cap, residual_smoothness, tracking_reward,
};
use ceer_env::mixture::{
    ANCHORS_N_PER_M, DIRECTIONAL_NAMES, ExpertOffsets, OUTPUT_LIMIT_M, compose_offsets,
    encode_for_expert, gate_weights,
};
use ceer_sim::rng::SplitMix64;

#[test]
fn expert_table_matches_the_spec() {
    let z100 = ExpertSpec::named("z100").unwrap();
    assert_eq!(z100.stiffness_n_per_m, [600.0, 600.0, 100.0]);
    assert_eq!(z100.residual_limit_m, [0.15, 0.15, 0.35]);
    assert_eq!(z100.max_offset_m, [0.05, 0.05, 0.35]);
    assert_eq!(z100.force_limit_n, [30.0, 30.0, 15.0]);
    let y400 = ExpertSpec::named("y400").unwrap();
    assert_eq!(y400.stiffness_n_per_m, [600.0, 400.0, 600.0]);
    assert_eq!(y400.residual_limit_m, [0.15; 3]);
    assert_eq!(y400.max_offset_m, [0.05, 0.25, 0.05]);
    assert_eq!(
        ExpertSpec::named("iso600").unwrap().stiffness_n_per_m,
        [600.0; 3]
    );
    assert_eq!(
        ExpertSpec::named("fixed200").unwrap().stiffness_n_per_m,
        [200.0; 3]
    );
    for name in EE_EXPERT_NAMES {
        ExpertSpec::named(name).unwrap();
    }
    let e = ExpertSpec::named("w100").unwrap_err();
    assert!(matches!(e, ComplianceError::UnknownExpert(_)));
    assert!(e.to_string().contains("z400"), "{e}");
}

#[test]
fn target_is_nominal_plus_force_over_stiffness_clamped() {
    let x = compliance_target(
        [0.2, 0.25, 0.1],
        [6.0, -3.0, -30.0],
        [600.0, 600.0, 100.0],
        [0.05, 0.05, 0.35],
    );
    let want = [0.2 + 0.01, 0.25 - 0.005, 0.1 - 0.30];
    for d in 0..3 {
        assert!(
            (x[d] - want[d]).abs() < 1e-12,
            "axis {d}: {} vs {}",
            x[d],
            want[d]
        );
    }
    // 30 N on a 600 N/m axis with a 0.05 m clamp: 0.05, not 0.05 + …
    let x = compliance_target([0.0; 3], [60.0, 0.0, 0.0], [600.0; 3], [0.05; 3]);
    assert_eq!(x[0], 0.05);
}

#[test]
fn tracking_reward_by_hand() {
    // Both hands 0.1 m off: e = ½(0.1 + 0.1) = 0.1 m; 5·exp(−0.1/0.1) = 5/e.
    let x = [[0.1, 0.0, 0.0], [0.0, 0.0, 0.1]];
    let e = ee_tracking_error(x, [[0.0; 3]; 2]);
    assert!((e - 0.1).abs() < 1e-15);
    assert!((5.0 * tracking_reward(e, 0.1) - 5.0 / std::f64::consts::E).abs() < 1e-12);
}

#[test]
fn force_limit_penalty_formula() {
    // Left hand, z: F = −40 N, K = 100 N/m, commanded Δz = −0.1 m relieves 10 N; rem = 30 N;
    // limit 15 N → (30 − 15)/15 = 1 on one of six entries → −1/6.
    let mut offset = [[0.0; 3]; 2];
    let mut force = [[0.0; 3]; 2];
    offset[0][2] = -0.1;
    force[0][2] = -40.0;
    let p = force_limit_penalty(offset, force, [600.0, 600.0, 100.0], [30.0, 30.0, 15.0]);
    assert!((p + 1.0 / 6.0).abs() < 1e-12, "{p}");
    // Moving with the force far enough relieves it all; moving against it relieves nothing.
    offset[0][2] = -0.4;
    assert_eq!(
        force_limit_penalty(offset, force, [600.0, 600.0, 100.0], [30.0, 30.0, 15.0]),
        0.0
    );
    offset[0][2] = 0.4;
    let p = force_limit_penalty(offset, force, [600.0, 600.0, 100.0], [30.0, 30.0, 15.0]);
    assert!((p + (40.0 - 15.0) / 15.0 / 6.0).abs() < 1e-12, "{p}");
}

#[test]
fn residual_smoothness_by_hand() {
    let p = residual_smoothness(&[1.0, 0.0], &[0.5, 0.0], &[0.0, 1.0], [0.02, 0.2, 0.1]);
    // ‖a‖² = 1, ‖a − a1‖² = 0.25, ‖a − 2a1 + a2‖² = 0 + 1 = 1.
    assert!((p + (0.02 + 0.2 * 0.25 + 0.1)).abs() < 1e-12);
}

#[test]
fn decoded_offsets_never_exceed_the_limit() {
    let mut rng = SplitMix64::new(1);
    let s = [0.15, 0.15, 0.35];
    for _ in 0..10_000 {
        let a = [
            rng.range(-50.0, 50.0),
            rng.range(-3.0, 3.0),
            rng.range(-1e6, 1e6),
        ];
        let dx = decode_offset(a, s);
        for d in 0..3 {
            assert!(dx[d].abs() <= s[d], "axis {d}: {}", dx[d]);
        }
    }
}

#[test]
fn margin_cap_keeps_the_target_inside_the_box() {
    let mut rng = SplitMix64::new(2);
    let (lo, hi) = ([0.0, -0.02, -0.2], [0.5, 0.48, 0.35]);
    let x_nom = [0.17, 0.25, 0.08];
    let k = [600.0, 600.0, 100.0];
    for _ in 0..2_000 {
        let v = [
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let dir = v.map(|x| x / n);
        let cap = margin_force_cap(x_nom, dir, k, lo, hi, 0.95).min(1e3);
        let x = compliance_target(x_nom, dir.map(|d| d * cap), k, [1e3; 3]);
        for d in 0..3 {
            let (c, half) = (0.5 * (lo[d] + hi[d]), 0.5 * (hi[d] - lo[d]) * 0.95);
            assert!(
                x[d] >= c - half - 1e-9 && x[d] <= c + half + 1e-9,
                "axis {d}: {}",
                x[d]
            );
        }
    }
}

#[test]
fn gate_weights_match_the_worked_values() {
    let check = |k: f64, want: [f64; 4]| {
        let w = gate_weights(k).unwrap();
        for i in 0..4 {
            assert!((w[i] - want[i]).abs() < 1e-4, "K = {k}: {w:?} vs {want:?}");
        }
    };
    check(150.0, [1.0 / 3.0, 2.0 / 3.0, 0.0, 0.0]);
    check(250.0, [0.0, 0.6, 0.4, 0.0]);
    check(300.0, [0.0, 1.0 / 3.0, 2.0 / 3.0, 0.0]);
    check(450.0, [0.0, 0.0, 2.0 / 3.0, 1.0 / 3.0]);
    check(500.0, [0.0, 0.0, 0.4, 0.6]);
    check(550.0, [0.0, 0.0, 0.1818, 0.8182]);
    // One-hot at the anchors, clamped outside, always summing to 1.
    for (i, &a) in ANCHORS_N_PER_M.iter().enumerate() {
        let w = gate_weights(a).unwrap();
        assert_eq!(w[i], 1.0, "anchor {a}: {w:?}");
    }
    assert_eq!(gate_weights(50.0).unwrap(), [1.0, 0.0, 0.0, 0.0]);
    assert_eq!(gate_weights(900.0).unwrap(), [0.0, 0.0, 0.0, 1.0]);
    let mut rng = SplitMix64::new(4);
    for _ in 0..1000 {
        let w = gate_weights(rng.range(100.0, 600.0)).unwrap();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(w.iter().all(|x| *x >= -1e-15));
    }
    assert!(gate_weights(0.0).is_err() && gate_weights(f64::NAN).is_err());
}

/// Experts that each output exactly `F/k` along every axis (their own anchor k) make the
/// mixture output exactly `F/K` for any K in [100, 600]³ — linearity in compliance.
#[test]
fn ideal_experts_make_the_mixture_exact() {
    let mut rng = SplitMix64::new(7);
    for _ in 0..500 {
        let f: [[f64; 3]; 2] =
            std::array::from_fn(|_| std::array::from_fn(|_| rng.range(-30.0, 30.0)));
        let k: [[f64; 3]; 2] =
            std::array::from_fn(|_| std::array::from_fn(|_| rng.range(100.0, 600.0)));
        let ideal = |stiff: [f64; 3]| -> [[f64; 3]; 2] {
            std::array::from_fn(|h| std::array::from_fn(|d| f[h][d] / stiff[d]))
        };
        let experts = ExpertOffsets {
            iso600: ideal([600.0; 3]),
            directional: std::array::from_fn(|d| {
                std::array::from_fn(|i| {
                    let mut stiff = [600.0; 3];
                    stiff[d] = ANCHORS_N_PER_M[i];
                    ideal(stiff)
                })
            }),
        };
        let dx = compose_offsets(k, &experts).unwrap();
        for h in 0..2 {
            for d in 0..3 {
                let want = (f[h][d] / k[h][d]).clamp(-OUTPUT_LIMIT_M, OUTPUT_LIMIT_M);
                assert!((dx[h][d] - want).abs() < 1e-12, "{} vs {want}", dx[h][d]);
            }
        }
    }
}

#[test]
fn anchor_stiffness_reproduces_the_anchor_experts() {
    // Distinct offsets per expert, so a wrong pick shows.
    let experts = ExpertOffsets {
        iso600: [[0.01, 0.02, 0.03], [0.04, 0.05, 0.06]],
        directional: std::array::from_fn(|d| {
            std::array::from_fn(|i| {
                std::array::from_fn(|h| {
                    std::array::from_fn(|c| 0.1 + 0.01 * (d * 18 + i * 6 + h * 3 + c) as f64)
                })
            })
        }),
    };
    let dx = compose_offsets([[200.0, 600.0, 600.0]; 2], &experts).unwrap();
    for h in 0..2 {
        assert_eq!(dx[h][0], experts.directional[0][1][h][0], "x from x200");
        assert_eq!(dx[h][1], experts.iso600[h][1], "y from iso600");
        assert_eq!(dx[h][2], experts.iso600[h][2], "z from iso600");
    }
    assert_eq!(DIRECTIONAL_NAMES[0][1], "x200");
    // Each expert's previous action in its own units decodes back to the composed offset.
    let s = [0.15, 0.15, 0.35];
    let a = encode_for_expert([0.1, -0.05, 0.3], s);
    let back = decode_offset(a, s);
    for (b, want) in back.iter().zip([0.1, -0.05, 0.3]) {
        assert!((b - want).abs() < 1e-12);
    }
}
