//! Plots the `mean_return` column of several metrics CSVs into one PNG.
//!
//! `cargo run --release -p ceer-learn --example plot_curves -- OUT.png A.csv B.csv …`

use std::path::Path;

use ceer_learn::logging::{Curve, plot_curves};

fn curve(path: &str) -> Curve {
    let text = std::fs::read_to_string(path).expect("readable CSV");
    let points = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f[1].parse().ok()?, f[2].parse().ok()?))
        })
        .collect();
    Curve {
        name: path.into(),
        points,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let curves: Vec<Curve> = args[1..].iter().map(|p| curve(p)).collect();
    plot_curves(Path::new(&args[0]), &curves, Some(-200.0), 100_000.0).expect("plot written");
}
