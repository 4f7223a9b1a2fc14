//! Coulomb friction on the articulated G1: loaded feet stick under loads below what friction can
//! hold, and slide under one above it. The stand (stiff stand gains, no controller) is pushed
//! at the pelvis; the check is the feet's planar drift.

use ceer_sim::batch::{self, Data, State};
use ceer_sim::scenario::setup_stand;
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, g1};

/// Drift speed (m/s) of the left and right foot over `seconds` after a 1 s settle, for each
/// env's load: `(force_world, torque_world)` on the pelvis.
fn foot_drift(mu: f32, loads: &[([f32; 3], [f32; 3])], seconds: f64) -> Vec<[f64; 2]> {
    let model = g1::load(BaseKind::Floating).unwrap();
    let body = |n: &str| model.bodies.iter().position(|b| b.name == n).unwrap();
    let (pelvis, feet) = (
        body("pelvis"),
        [body("left_ankle_roll_link"), body("right_ankle_roll_link")],
    );
    let cfg = StepConfig::default();
    let n = loads.len();
    let mut state = State::new(&model, n);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    data.friction[..n].fill(mu);
    let s = state.stride;
    let foot_xy = |data: &Data, e: usize| -> [[f64; 2]; 2] {
        feet.map(|b| std::array::from_fn(|c| data.body_pos_world[(b * 3 + c) * s + e] as f64))
    };
    for _ in 0..(1.0 / cfg.dt) as usize {
        batch::step(&model, &cfg, &mut state, &mut data);
    }
    batch::kinematics(&model, &state, &mut data);
    let start: Vec<_> = (0..n).map(|e| foot_xy(&data, e)).collect();
    for (e, (force, torque)) in loads.iter().enumerate() {
        data.set_external_force(e, pelvis, *force, [0.0; 3]);
        data.set_external_torque(e, pelvis, *torque);
    }
    for _ in 0..(seconds / cfg.dt) as usize {
        batch::step(&model, &cfg, &mut state, &mut data);
        assert!(!data.nonfinite[..n].iter().any(|b| *b));
    }
    batch::kinematics(&model, &state, &mut data);
    (0..n)
        .map(|e| {
            let end = foot_xy(&data, e);
            std::array::from_fn(|f| {
                let d = [end[f][0] - start[e][f][0], end[f][1] - start[e][f][1]];
                d[0].hypot(d[1]) / seconds
            })
        })
        .collect()
}

/// μ = 1, the 35 kg G1 (≈ 340 N on the feet): 10 N along x or y, or 8 N·m about z, are far below
/// what friction holds (≥ 340 N, and a friction torque of order μ N × the foot's half-length
/// ≈ 30 N·m). Bound: 1 mm/s (measured 0.08 mm/s unloaded, 0.16–0.22 mm/s pushed, 0.1 mm/s
/// twisted: the settling of the soft contacts plus the regularisation's creep).
#[test]
fn loaded_feet_stick_below_the_friction_limit() {
    let loads = [
        ([0.0, 0.0, 0.0], [0.0; 3]),
        ([-10.0, 0.0, 0.0], [0.0; 3]),
        ([0.0, 10.0, 0.0], [0.0; 3]),
        ([0.0; 3], [0.0, 0.0, 8.0]),
    ];
    for (k, drift) in foot_drift(1.0, &loads, 2.0).iter().enumerate() {
        eprintln!(
            "load {k}: foot drift {:.2e} / {:.2e} m/s",
            drift[0], drift[1]
        );
        assert!(
            drift[0] < 1e-3 && drift[1] < 1e-3,
            "load {k}: feet slid {drift:?} m/s"
        );
    }
}

/// μ = 0.3: a 15 N·m twist exceeds the feet's friction torque and spins the stand on the ground
/// (measured 0.36 / 0.42 m/s foot drift), while the same twist at μ = 1 holds.
#[test]
fn feet_slide_above_the_friction_limit() {
    let twist = [([0.0; 3], [0.0, 0.0, 15.0])];
    let slid = foot_drift(0.3, &twist, 2.0)[0];
    let held = foot_drift(1.0, &twist, 2.0)[0];
    eprintln!("15 N·m: μ 0.3 drift {slid:?} m/s, μ 1 drift {held:?} m/s");
    assert!(slid[0] > 0.05 && slid[1] > 0.05, "μ 0.3: {slid:?}");
    assert!(held[0] < 1e-3 && held[1] < 1e-3, "μ 1: {held:?}");
}
