//! Standing check: `cargo run --release -p ceer-sim --example stand -- SECONDS`.

use ceer_sim::batch::{self, Data, State};
use ceer_sim::scenario::setup_stand;
use ceer_sim::step::StepConfig;

fn main() {
    let secs: f64 = std::env::args().nth(1).map_or(5.0, |a| a.parse().unwrap());
    let model = ceer_sim::g1::load(ceer_sim::BaseKind::Floating).unwrap();
    let cfg = StepConfig::default();
    let mut state = State::new(&model, 1);
    let mut data = Data::new(&model, &state);
    setup_stand(&model, &mut state, &mut data);
    println!("candidates {}", data.candidates.len());
    let steps = (secs / cfg.dt) as usize;
    let s = state.stride;
    for k in 0..steps {
        batch::step(&model, &cfg, &mut state, &mut data);
        if k % 50 == 0 || k == steps - 1 {
            let fz: f32 = (0..data.candidates.len())
                .map(|c| data.contact_normal_force[c * s])
                .sum();
            println!(
                "t={:.2} pos=({:.4},{:.4},{:.4}) quat_w={:.5} fz={:.2} mg={:.2} nan={}",
                (k + 1) as f64 * cfg.dt,
                state.base_pos[0],
                state.base_pos[s],
                state.base_pos[2 * s],
                state.base_quat[0],
                fz,
                model.total_mass() * 9.81,
                data.nonfinite[0]
            );
        }
    }
}
