//! The running normaliser against a two-pass mean/variance over all data.

use ceer_learn::normalizer::RunningNorm;
use ceer_learn::random::{rng_from_seed, standard_normal};

#[test]
fn running_moments_equal_two_pass_moments() {
    let mut rng = rng_from_seed(5, 0);
    let d = 3;
    let mut norm = RunningNorm::new(d);
    let mut all: Vec<f32> = Vec::new();
    for batch in [7usize, 1, 64, 13] {
        let rows: Vec<f32> = (0..batch * d)
            .map(|i| {
                (10.0 * (i % d) as f64 + (1.0 + i as f64 % 3.0) * standard_normal(&mut rng)) as f32
            })
            .collect();
        norm.update(&rows);
        all.extend_from_slice(&rows);
    }
    let n = (all.len() / d) as f64;
    for j in 0..d {
        let col: Vec<f64> = all.chunks(d).map(|r| r[j] as f64).collect();
        let mean = col.iter().sum::<f64>() / n;
        let var = col.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        assert!((norm.mean[j] - mean).abs() < 1e-9, "mean {j}");
        assert!((norm.variance()[j] - var).abs() < 1e-9, "var {j}");
    }
    assert_eq!(norm.count, n);
    let mut x = all[..d].to_vec();
    norm.normalize(&mut x);
    for j in 0..d {
        let expect = (all[j] as f64 - norm.mean[j]) / (norm.variance()[j].sqrt() + norm.eps);
        assert!((x[j] as f64 - expect).abs() < 1e-5);
    }
}

#[test]
fn fresh_normaliser_is_identity() {
    let norm = RunningNorm::new(2);
    let mut x = vec![1.5, -2.0];
    norm.normalize(&mut x);
    assert_eq!(x, vec![1.5, -2.0]);
}

/// Pinned features normalise as `x / (std + eps)` whatever the data, and the others keep
/// their running statistics.
#[test]
fn pinned_features_use_the_fixed_scale() {
    let mut norm = RunningNorm::new(2);
    let rows: Vec<f32> = (0..100)
        .flat_map(|i| [i as f32, 0.001 * i as f32])
        .collect();
    norm.update(&rows);
    let unpinned = norm.clone();
    norm.pin(&[1], 10.0);
    let mut x = vec![50.0f32, 20.0];
    norm.normalize(&mut x);
    assert!(
        (x[1] as f64 - 20.0 / (10.0 + norm.eps)).abs() < 1e-6,
        "{x:?}"
    );
    let mut y = vec![50.0f32, 20.0];
    unpinned.normalize(&mut y);
    assert_eq!(x[0], y[0]);
    assert!(
        y[1] > 100.0,
        "the running scale of a near-constant feature blows it up: {y:?}"
    );
}

/// A gain scales a feature after normalising, 0 hides it (exactly 0 whatever the input), and
/// a normaliser serialised before gains existed reads back with all gains 1.
#[test]
fn gains_scale_and_hide_features() {
    let mut norm = RunningNorm::new(3);
    let rows: Vec<f32> = (0..50)
        .flat_map(|i| [i as f32, -0.5 * i as f32, (i % 7) as f32])
        .collect();
    norm.update(&rows);
    let plain = norm.clone();
    norm.set_gain(&[1], 0.5);
    norm.set_gain(&[2], 0.0);
    let mut x = vec![3.0f32, 4.0, 1e6];
    let mut y = x.clone();
    norm.normalize(&mut x);
    plain.normalize(&mut y);
    assert_eq!(x[0], y[0]);
    assert!(((x[1] - 0.5 * y[1]) as f64).abs() < 1e-6, "{x:?} {y:?}");
    assert_eq!(x[2], 0.0);
    norm.set_gain(&[1, 2], 1.0);
    assert!(norm.gain.is_empty(), "all-one gains are stored as none");
    let old_json = serde_json::json!({"count": 2.0, "mean": [1.0], "m2": [2.0], "eps": 0.01});
    let old: RunningNorm = serde_json::from_value(old_json).unwrap();
    assert_eq!(old.gain_of(0), 1.0);
}
