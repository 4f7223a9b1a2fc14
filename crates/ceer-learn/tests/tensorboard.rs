//! TensorBoard event files: byte-identical to tensorboardX's for the same events.

use ceer_learn::IterationMetrics;
use ceer_learn::tensorboard::{Scalar, crc32c, encode, history_scalars};

/// The events of `scripts/gen_tfevents_fixture.py`.
fn reference_scalars() -> Vec<Scalar> {
    [
        (1, "train/mean_return", -1234.5, 1_700_000_001.5),
        (1, "loss/value", 0.125, 1_700_000_001.5),
        (2, "train/mean_return", -987.25, 1_700_000_003.0),
        (2, "loss/value", 3.0e-7, 1_700_000_003.0),
        (300, "policy/learning_rate", 1.0e-3, 1_700_001_000.0),
    ]
    .into_iter()
    .map(|(step, tag, value, wall_time)| Scalar {
        step,
        tag: tag.to_string(),
        value,
        wall_time,
    })
    .collect()
}

#[test]
fn crc32c_matches_the_standard_check_value() {
    // RFC 3720 / iSCSI check value of "123456789".
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(b""), 0);
}

#[test]
fn event_file_equals_tensorboardx_bytes() {
    let want = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tfevents_reference.bin"
    ))
    .expect("fixture");
    let got = encode(1_700_000_000.0, &reference_scalars());
    assert_eq!(got.len(), want.len());
    assert_eq!(got, want);
}

#[test]
fn history_scalars_cover_every_iteration_and_end_at_the_given_time() {
    let row = |i: usize| IterationMetrics {
        iteration: i,
        env_steps: 100 * i as u64,
        mean_return: (i > 1).then_some(-10.0 * i as f64),
        mean_episode_length: None,
        episodes_ended: 0,
        episode_return_sum: 0.0,
        surrogate_loss: 0.1,
        value_loss: 0.2,
        entropy: 1.0,
        kl: 0.01,
        learning_rate: 1e-3,
        action_std: 1.0,
        skipped_updates: 0,
        iteration_s: 2.0,
        steps_per_s: 50.0,
        reward_term_sums: Vec::new(),
        ..Default::default()
    };
    let s = history_scalars(&[row(1), row(2), row(3)], 1000.0);
    let returns: Vec<_> = s.iter().filter(|x| x.tag == "train/mean_return").collect();
    assert_eq!(returns.len(), 2, "missing means are skipped");
    assert_eq!(returns[1].step, 3);
    assert_eq!(returns[1].value, -30.0);
    assert_eq!(s.last().unwrap().wall_time, 1000.0);
    assert_eq!(s.first().unwrap().wall_time, 996.0);
}
