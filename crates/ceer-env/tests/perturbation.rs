//! The perturbation scheduler's force profile (ramp / hold timing to the step, magnitude bounds,
//! zero-force probability, curriculum scale, one link at a time, determinism and resume) and the
//! evaluation protocol's trials and force profile.

#![allow(clippy::needless_range_loop)]

use ceer_env::perturbation::{
    PerturbationError, PerturbationScheduler, Phase, StepRange, TrainingPerturbationConfig,
    cycle_scale, phase_scale,
};
use ceer_env::protocol::{
    Axis, EvalPerturbationConfig, EvalTiming, Hand, eval_trials, force_scale_at,
};
use ceer_sim::batch::{Data, State};
use ceer_sim::{BaseKind, Model, g1};

fn model() -> Model {
    g1::load(BaseKind::Floating).unwrap()
}

fn norm(f: [f32; 3]) -> f64 {
    f.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt()
}

/// A config with fixed phase lengths `[ramp_up, hold, ramp_down, rest]`.
fn fixed_lengths(l: [u32; 4]) -> TrainingPerturbationConfig {
    TrainingPerturbationConfig {
        ramp_up_steps: StepRange::new(l[0], l[0]),
        hold_steps: StepRange::new(l[1], l[1]),
        ramp_down_steps: StepRange::new(l[2], l[2]),
        rest_steps: StepRange::new(l[3], l[3]),
        zero_force_prob: 0.0,
        ..Default::default()
    }
}

/// Total force magnitude of `env` over all links, per step, for `steps` steps.
fn magnitudes(
    s: &mut PerturbationScheduler,
    data: &mut Data,
    env: usize,
    steps: usize,
) -> Vec<f64> {
    let n_links = s.links().len();
    (0..steps)
        .map(|_| {
            let f = s.advance(data);
            (0..n_links).map(|l| norm(f[env * n_links + l])).sum()
        })
        .collect()
}

fn batch(model: &Model, n: usize) -> Data {
    Data::new(model, &State::new(model, n))
}

#[test]
fn phase_and_cycle_profiles_are_exact_to_the_step() {
    let expected = [
        1.0 / 3.0,
        2.0 / 3.0,
        1.0,
        1.0,
        1.0,
        0.75,
        0.5,
        0.25,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (k, e) in expected.iter().enumerate() {
        let v = cycle_scale([3, 2, 4, 5], k as u32);
        assert!((v - e).abs() < 1e-12, "step {k}: {v} vs {e}");
    }
    assert_eq!(cycle_scale([3, 2, 4, 5], 14), 0.0);
    assert_eq!(phase_scale(Phase::RampUp, 24, 25), 1.0);
    assert_eq!(phase_scale(Phase::RampDown, 24, 25), 0.0);
    assert_eq!(Phase::Rest.next(), Phase::RampUp);
}

#[test]
fn scheduler_follows_the_profile_and_writes_data() {
    let model = model();
    let lengths = [4, 3, 2, 5];
    let cfg = fixed_lengths(lengths);
    let mut s = PerturbationScheduler::new(&model, &cfg, 4, 11).unwrap();
    let mut data = batch(&model, 4);
    // Initial rest of 5 steps, then two full cycles of 14 steps.
    let m = magnitudes(&mut s, &mut data, 2, 5 + 2 * 14);
    assert!(m[..5].iter().all(|&x| x == 0.0), "initial rest: {m:?}");
    for cycle in 0..2 {
        let c = &m[5 + 14 * cycle..5 + 14 * (cycle + 1)];
        let full = c[4]; // first hold step
        assert!(full > 0.0 && full <= 30.0 + 1e-4);
        for (k, v) in c.iter().enumerate() {
            let e = cycle_scale(lengths, k as u32) * full;
            assert!(
                (v - e).abs() < 1e-4 * full.max(1.0),
                "cycle {cycle} step {k}: {v} vs {e}"
            );
        }
    }
    // The forces of the last step are in `data`, on the slot's link body at the frame origin.
    s.advance(&mut data);
    let slot = s.slots(1)[0].clone();
    let link = &s.links()[slot.link];
    let [force, point, _] = data.external_wrench(1, link.body);
    assert_eq!(force, s.force_world(1, slot.link));
    assert_eq!(point, link.point_body);
}

#[test]
fn magnitudes_are_bounded_and_scaled_by_the_curriculum() {
    let model = model();
    let cfg = TrainingPerturbationConfig {
        max_force_n: 40.0,
        zero_force_prob: 0.0,
        ramp_up_steps: StepRange::new(1, 3),
        hold_steps: StepRange::new(1, 3),
        ramp_down_steps: StepRange::new(1, 3),
        rest_steps: StepRange::new(0, 2),
        ..Default::default()
    };
    let n = 256;
    let mut s = PerturbationScheduler::new(&model, &cfg, n, 5).unwrap();
    let mut data = batch(&model, n);
    let mut cycle_magnitudes = Vec::new();
    let mut max_seen: f64 = 0.0;
    for step in 0..200 {
        if step == 100 {
            s.set_curriculum_scale(0.5);
        }
        let bound = 40.0 * s.curriculum_scale() + 1e-4;
        let f = s.advance(&mut data).to_vec();
        for v in &f {
            let m = norm(*v);
            assert!(m <= bound, "step {step}: {m} > {bound}");
            if step < 100 {
                max_seen = max_seen.max(m);
            }
        }
        for env in 0..n {
            let slot = &s.slots(env)[0];
            if slot.phase == Phase::RampUp && slot.step_in_phase == 0 {
                cycle_magnitudes.push(slot.magnitude_n);
            }
        }
    }
    assert!(max_seen > 38.0, "the maximum is reached: {max_seen}");
    let mean = cycle_magnitudes.iter().sum::<f64>() / cycle_magnitudes.len() as f64;
    assert!(cycle_magnitudes.len() > 5000);
    assert!((mean - 20.0).abs() < 1.0, "U(0, 40) mean {mean}");
    s.set_curriculum_scale(3.0);
    assert_eq!(s.curriculum_scale(), 1.0);
}

#[test]
fn zero_force_probability_is_respected() {
    let model = model();
    let cfg = TrainingPerturbationConfig {
        zero_force_prob: 0.3,
        ..fixed_lengths([1, 1, 1, 1])
    };
    let n = 512;
    let mut s = PerturbationScheduler::new(&model, &cfg, n, 9).unwrap();
    let mut data = batch(&model, n);
    let (mut zero, mut total) = (0usize, 0usize);
    for _ in 0..100 {
        s.advance(&mut data);
        for env in 0..n {
            let slot = &s.slots(env)[0];
            if slot.phase == Phase::RampUp && slot.step_in_phase == 0 {
                total += 1;
                zero += usize::from(slot.magnitude_n == 0.0);
            }
        }
    }
    let p = zero as f64 / total as f64;
    assert!(total > 10_000);
    assert!(
        (p - 0.3).abs() < 0.02,
        "zero fraction {p} over {total} cycles"
    );
}

#[test]
fn one_link_at_a_time_or_as_configured_and_directions_are_isotropic() {
    let model = model();
    for k in [1, 2] {
        let cfg = TrainingPerturbationConfig {
            active_links_per_env: k,
            ..fixed_lengths([2, 2, 2, 1])
        };
        let n = 64;
        let mut s = PerturbationScheduler::new(&model, &cfg, n, 3).unwrap();
        let mut data = batch(&model, n);
        let n_links = s.links().len();
        let mut dir_sum = [0.0f64; 3];
        for _ in 0..300 {
            let f = s.advance(&mut data).to_vec();
            for env in 0..n {
                let active = (0..n_links)
                    .filter(|l| norm(f[env * n_links + l]) > 0.0)
                    .count();
                assert!(active <= k, "{active} links pushed with k = {k}");
                let links: Vec<usize> = s.slots(env).iter().map(|sl| sl.link).collect();
                assert!(k == 1 || links[0] != links[1], "slots share a link");
                for sl in s.slots(env) {
                    dir_sum = std::array::from_fn(|c| dir_sum[c] + sl.dir_world[c]);
                }
            }
        }
        let samples = (300 * n * k) as f64;
        for d in dir_sum {
            assert!((d / samples).abs() < 0.05, "mean direction {dir_sum:?}");
        }
    }
}

#[test]
fn deterministic_by_seed_per_env_and_across_resume() {
    let model = model();
    let cfg = TrainingPerturbationConfig::default();
    let run = |n: usize, seed: u64, steps: usize| {
        let mut s = PerturbationScheduler::new(&model, &cfg, n, seed).unwrap();
        let mut data = batch(&model, n);
        (0..steps)
            .map(|_| s.advance(&mut data).to_vec())
            .collect::<Vec<_>>()
    };
    let a = run(8, 42, 400);
    assert_eq!(a, run(8, 42, 400));
    assert_ne!(a, run(8, 43, 400));
    // An environment's forces do not depend on the batch size.
    let small = run(3, 42, 400);
    let n_links = cfg.links.len();
    for (fa, fs) in a.iter().zip(&small) {
        assert_eq!(&fa[..3 * n_links], &fs[..]);
    }
    // Serialise mid-run, restore, continue: the same forces.
    let mut s = PerturbationScheduler::new(&model, &cfg, 8, 42).unwrap();
    let mut data = batch(&model, 8);
    for _ in 0..150 {
        s.advance(&mut data);
    }
    let json = serde_json::to_string(&s).unwrap();
    let mut restored: PerturbationScheduler = serde_json::from_str(&json).unwrap();
    assert_eq!(restored, s);
    for (step, expected) in a.iter().enumerate().skip(150) {
        assert_eq!(
            &restored.advance(&mut data).to_vec(),
            expected,
            "step {step}"
        );
    }
}

#[test]
fn reset_envs_restarts_only_those_envs_at_rest() {
    let model = model();
    let cfg = fixed_lengths([3, 50, 3, 1]);
    let mut s = PerturbationScheduler::new(&model, &cfg, 4, 1).unwrap();
    let mut data = batch(&model, 4);
    for _ in 0..10 {
        s.advance(&mut data);
    }
    let before = s.slots(0).to_vec();
    s.reset_envs(&[1, 3], &mut data);
    assert_eq!(s.slots(0), &before[..]);
    for env in [1, 3] {
        assert_eq!(s.slots(env)[0].phase, Phase::Rest);
        for l in s.links() {
            assert_eq!(data.external_wrench(env, l.body)[0], [0.0; 3]);
        }
    }
    assert!(norm(data.external_wrench(0, s.links()[before[0].link].body)[0]) > 0.0);
}

#[test]
fn bad_configs_are_rejected() {
    let model = model();
    let bad_link = TrainingPerturbationConfig {
        links: vec!["no_such_link".into()],
        ..Default::default()
    };
    assert!(matches!(
        PerturbationScheduler::new(&model, &bad_link, 1, 0),
        Err(PerturbationError::UnknownLink(_))
    ));
    let same_body = TrainingPerturbationConfig {
        links: vec!["left_wrist_yaw_link".into(), "left_hand_ee".into()],
        ..Default::default()
    };
    assert!(matches!(
        PerturbationScheduler::new(&model, &same_body, 1, 0),
        Err(PerturbationError::SameBody(..))
    ));
    for cfg in [
        TrainingPerturbationConfig {
            zero_force_prob: 1.5,
            ..Default::default()
        },
        TrainingPerturbationConfig {
            ramp_up_steps: StepRange::new(0, 10),
            ..Default::default()
        },
        TrainingPerturbationConfig {
            hold_steps: StepRange::new(10, 5),
            ..Default::default()
        },
        TrainingPerturbationConfig {
            active_links_per_env: 8,
            ..Default::default()
        },
    ] {
        assert!(cfg.validate().is_err(), "{cfg:?}");
    }
    let toml: TrainingPerturbationConfig =
        toml::from_str("max_force_n = 60.0\n[hold_steps]\nmin = 5\nmax = 6\n").unwrap();
    assert_eq!(toml.max_force_n, 60.0);
    assert_eq!(toml.hold_steps, StepRange::new(5, 6));
    assert_eq!(toml.rest_steps, StepRange::new(20, 200));
}

#[test]
fn eval_trials_cover_hands_axes_signs_magnitudes() {
    let m = EvalPerturbationConfig::default().magnitudes_n;
    assert_eq!(m, vec![5.0, 10.0, 15.0, 20.0, 30.0]);
    let trials = eval_trials(&m);
    assert_eq!(trials.len(), 60);
    for hand in Hand::ALL {
        for axis in Axis::ALL {
            for sign in [1.0, -1.0] {
                let n = trials
                    .iter()
                    .filter(|t| t.hand == hand && t.axis == axis && t.sign == sign)
                    .count();
                assert_eq!(n, 5);
            }
        }
    }
    let t = trials[5 + 5 * 2]; // left, y, −, 5 N
    assert_eq!((t.hand, t.axis, t.sign), (Hand::Left, Axis::Y, -1.0));
    assert_eq!(t.force_root(), [0.0, -5.0, 0.0]);
}

#[test]
fn eval_force_profile_ramps_and_holds_to_the_step() {
    let dt = 0.005;
    let t = EvalTiming::new(&EvalPerturbationConfig::default(), dt).unwrap();
    assert_eq!(
        (t.settle_steps, t.ramp_steps, t.hold_steps, t.measure_steps),
        (200, 100, 400, 100)
    );
    assert_eq!(t.total_steps(), 700);
    assert_eq!(t.force_scale(0), 0.0);
    assert_eq!(t.force_scale(199), 0.0);
    assert!((t.force_scale(200) - 0.01).abs() < 1e-12);
    assert!((t.force_scale(249) - 0.5).abs() < 1e-12);
    assert!((t.force_scale(298) - 0.99).abs() < 1e-12);
    assert_eq!(t.force_scale(299), 1.0);
    assert!((300..700).all(|k| t.force_scale(k) == 1.0));
    assert_eq!(t.force_scale(700), 0.0);
    // 2.5 s of force exposure: 100 ramp + 400 hold steps.
    assert_eq!((0..800).filter(|&k| t.force_scale(k) > 0.0).count(), 500);
    // The measurement window is the last 0.5 s of the hold; the pre-ramp window the last 0.5 s
    // before the ramp.
    let measured: Vec<usize> = (0..800).filter(|&k| t.is_measured(k)).collect();
    assert_eq!((measured[0], measured.len()), (600, 100));
    let pre: Vec<usize> = (0..800).filter(|&k| t.is_pre_ramp(k)).collect();
    assert_eq!((pre[0], pre.len()), (100, 100));
    // The per-step profile is the time profile at the end of each step.
    for k in 0..800 {
        let time = (k as f64 + 1.0) * dt - 1.0;
        let e = force_scale_at(time, 0.5, 2.0);
        assert!((t.force_scale(k) - e).abs() < 1e-9, "step {k}: {}", e);
    }
    assert_eq!(force_scale_at(-0.1, 0.5, 2.0), 0.0);
    assert_eq!(force_scale_at(0.25, 0.5, 2.0), 0.5);
    assert_eq!(force_scale_at(2.5, 0.5, 2.0), 1.0);
    assert_eq!(force_scale_at(2.51, 0.5, 2.0), 0.0);
    let bad = EvalPerturbationConfig {
        ramp_s: 0.5012,
        ..Default::default()
    };
    assert!(EvalTiming::new(&bad, dt).is_err());
}
