//! Quick forward-dynamics throughput check without building the CLI:
//! `cargo run --release -p ceer-sim --example bench_fd -- ENVS THREADS SECONDS`.

fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().expect("number"))
        .collect();
    let envs = args.first().copied().unwrap_or(4096.0) as usize;
    let threads = args.get(1).copied().unwrap_or(1.0) as usize;
    let seconds = args.get(2).copied().unwrap_or(3.0);
    let model = ceer_sim::g1::load(ceer_sim::BaseKind::Floating).expect("G1");
    let r = ceer_sim::bench::forward_dynamics(&model, envs, threads, seconds);
    println!("{}", serde_json::to_string(&r).unwrap());
}
