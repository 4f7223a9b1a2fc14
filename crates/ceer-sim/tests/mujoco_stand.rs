//! Cross-check against MuJoCo 4.0.1 on the standing scenario (`scripts/mujoco_stand.py`, committed
//! fixture `tests/fixtures/g1_stand_mujoco.json`): steady-state base height and per-foot vertical
//! force within 1 % (measured gap ≤ 0.2 %: a 5× regression fails).

#![allow(clippy::needless_range_loop)]

use ceer_sim::batch::{self, Data, State};
use ceer_sim::scenario::setup_stand;
use ceer_sim::step::StepConfig;
use ceer_sim::{BaseKind, g1};

#[derive(serde::Deserialize)]
struct Row {
    timestep: f64,
    base_height: f64,
    left_foot_fz: f64,
    right_foot_fz: f64,
}

#[derive(serde::Deserialize)]
struct Fixture {
    results: Vec<Row>,
}

/// Runs our stand for 20 s at `dt`, returns (height, left Fz, right Fz) averaged over the last 2 s.
fn our_stand(dt: f64) -> (f64, f64, f64) {
    let model = g1::load(BaseKind::Floating).unwrap();
    let cfg = StepConfig {
        dt,
        ..StepConfig::default()
    };
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    let left = model
        .bodies
        .iter()
        .position(|b| b.name == "left_ankle_roll_link")
        .unwrap();
    let right = model
        .bodies
        .iter()
        .position(|b| b.name == "right_ankle_roll_link")
        .unwrap();
    let steps = (20.0 / dt) as usize;
    let window = (2.0 / dt) as usize;
    let s = state.stride;
    let (mut h, mut fl, mut fr) = (0.0, 0.0, 0.0);
    for k in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        assert!(!data.nonfinite[0]);
        if k >= steps - window {
            h += state.base_pos[2 * s] as f64;
            for (c, cand) in data.candidates.iter().enumerate() {
                let f = data.contact_normal_force[c * s] as f64;
                if cand.body == left {
                    fl += f;
                } else if cand.body == right {
                    fr += f;
                }
            }
        }
    }
    let n = window as f64;
    (h / n, fl / n, fr / n)
}

/// Relative tolerance: the measured gaps are at most 0.2 % (both time steps).
const TOL: f64 = 0.01;

#[test]
fn standing_height_and_foot_forces_match_mujoco() {
    let path = format!(
        "{}/../../tests/fixtures/g1_stand_mujoco.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let fixture: Fixture = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let reference = fixture
        .results
        .iter()
        .find(|r| r.timestep == 0.002)
        .expect("dt 0.002 row");
    for dt in [0.005, 0.002] {
        let (h, fl, fr) = our_stand(dt);
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        eprintln!(
            "dt {dt}: height {h:.5} vs MuJoCo {:.5} ({:.2e}); left Fz {fl:.2} vs {:.2} ({:.2e}); right Fz {fr:.2} vs {:.2} ({:.2e})",
            reference.base_height,
            rel(h, reference.base_height),
            reference.left_foot_fz,
            rel(fl, reference.left_foot_fz),
            reference.right_foot_fz,
            rel(fr, reference.right_foot_fz)
        );
        assert!(rel(h, reference.base_height) < TOL, "height");
        assert!(rel(fl, reference.left_foot_fz) < TOL, "left foot Fz");
        assert!(rel(fr, reference.right_foot_fz) < TOL, "right foot Fz");
    }
}
