//! End to end: the three Stage-1 phases run, resume, and the resulting student goes through the
//! backbone evaluation with the documented JSON keys. Tiny sizes: this checks the plumbing, not
//! the learning (the learning run is in `experiments/stage1/`).

use std::process::Command;

fn ceer(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(args)
        .output()
        .expect("ceer runs");
    assert!(
        out.status.success(),
        "ceer {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `train stage1` on 16 environments, one thread, into `out`.
fn tiny_stage1(out: &str) -> [&str; 8] {
    [
        "train",
        "stage1",
        "--num-envs",
        "16",
        "--threads",
        "1",
        "--out",
        out,
    ]
}

#[test]
fn stage1_phases_resume_and_evaluate() {
    let dir = std::env::temp_dir().join(format!("ceer-stage1-test-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let base = tiny_stage1(out);
    ceer(&[&base[..], &["--iterations", "1"]].concat());
    for file in [
        "teacher.ckpt",
        "student.policy",
        // The default distils a normalised student: its statistics go with its parameters.
        "student.norm.json",
        "finetune.ckpt",
        "finetune.policy",
        "teacher_metrics.csv",
    ] {
        assert!(dir.join(file).exists(), "{file} missing");
    }
    // Resume the teacher for one more iteration: the metrics gain exactly one row.
    ceer(
        &[
            &base[..],
            &["--phase", "teacher", "--resume", "--iterations", "2"],
        ]
        .concat(),
    );
    let csv = std::fs::read_to_string(dir.join("teacher_metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2, "header + 2 iterations:\n{csv}");
    let policy = dir.join("finetune.policy");
    let eval = ceer(&[
        "eval",
        "backbone",
        "--checkpoint",
        policy.to_str().unwrap(),
        "--out",
        out,
        "--episodes",
        "4",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("one JSON object");
    for key in [
        "nominal_ee_err_mean_m",
        "apparent_stiffness_median_n_per_m",
        "apparent_stiffness_p95_n_per_m",
        "apparent_stiffness_median_right_signed_n_per_m",
        "reversed_trials",
        "trials_below_5mm",
        "falls",
        "survival_upright_fraction",
        "tracking_hand_err_m",
        "tracking_velocity_err_mps",
        "tracking_yaw_rate_err_radps",
        "tracking_height_err_m",
        "seed",
        "interface",
        "kp",
        "kd",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    let report: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("student_report.json")).expect("student_report.json"),
    )
    .unwrap();
    check_counts(&v, &report);
    let _ = std::fs::remove_dir_all(dir);
}

/// The summary's counts and headline median equal what the report's own trials give.
fn check_counts(v: &serde_json::Value, report: &serde_json::Value) {
    let trials = report["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 60);
    let flag = |t: &serde_json::Value, k: &str| t[k].as_bool().unwrap();
    let along = |t: &serde_json::Value| t["displacement_along_force_m"].as_f64().unwrap();
    let standing: Vec<&serde_json::Value> = trials.iter().filter(|t| !flag(t, "fell")).collect();
    let fell = trials.len() - standing.len() + usize::from(flag(report, "baseline_fell"));
    assert_eq!(v["falls"].as_u64().unwrap() as usize, fell);
    let reversed = standing.iter().filter(|t| along(t) < 0.0).count();
    assert_eq!(v["reversed_trials"].as_u64().unwrap() as usize, reversed);
    for t in &standing {
        assert_eq!(flag(t, "reversed"), along(t) < 0.0);
    }
    let below = standing.iter().filter(|t| along(t).abs() < 0.005).count();
    assert_eq!(v["trials_below_5mm"].as_u64().unwrap() as usize, below);
    let mut k: Vec<f64> = standing
        .iter()
        .map(|t| t["magnitude_n"].as_f64().unwrap() / along(t).abs())
        .collect();
    k.sort_by(f64::total_cmp);
    if let Some(median) = median(&k) {
        let got = v["apparent_stiffness_median_n_per_m"].as_f64().unwrap();
        assert!(
            (got - median).abs() <= 1e-9 * median.abs(),
            "{got} vs {median}"
        );
    }
}

fn median(sorted: &[f64]) -> Option<f64> {
    let n = sorted.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(sorted[n / 2]),
        _ => Some(0.5 * (sorted[n / 2 - 1] + sorted[n / 2])),
    }
}

/// A teacher trained blind to the push force (`env.obs.zeroed`), then given zero weights on
/// the force features (`checkpoint zero-inputs`) and shown the force on a fixed scale
/// (`force_obs_std_n`): the resumed run's normalisers hold the force features at mean 0 and
/// the fixed deviation, every other feature at its running statistics.
#[test]
fn a_blind_teacher_is_shown_the_force_on_a_fixed_scale() {
    let dir = std::env::temp_dir().join(format!("ceer-stage1-sighted-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let base = [&tiny_stage1(out)[..], &["--phase", "teacher"]].concat();
    ceer(
        &[
            &base[..],
            &[
                "--iterations",
                "1",
                "--set",
                "env.obs.zeroed=[\"external_forces\"]",
            ],
        ]
        .concat(),
    );
    let ckpt = dir.join("teacher.ckpt");
    let zeroed = ceer(&[
        "checkpoint",
        "zero-inputs",
        ckpt.to_str().unwrap(),
        ckpt.to_str().unwrap(),
    ]);
    let message = String::from_utf8_lossy(&zeroed.stderr);
    assert!(message.contains("ExternalForces"), "{message}");
    ceer(
        &[
            &base[..],
            &[
                "--iterations",
                "2",
                "--resume",
                "--set",
                "force_obs_std_n=10.0",
            ],
        ]
        .concat(),
    );
    let sections = ceer_learn::checkpoint::read_sections(&ckpt).unwrap();
    let header = ceer_learn::checkpoint::read_header(&sections, &ckpt).unwrap();
    let cfg: ceer_stages::stage1::Stage1Config = ceer_stages::config::load(None, &[]).unwrap();
    let force = ceer_stages::stage1::privileged_term_indices(
        &cfg,
        ceer_env::terms::ObsTerm::ExternalForces,
    )
    .unwrap();
    for norm in [header.obs_norm.unwrap(), header.critic_norm.unwrap()] {
        let var = norm.variance();
        for &j in &force {
            assert_eq!(norm.mean[j], 0.0);
            assert!(
                (var[j] - 100.0).abs() < 1e-9,
                "feature {j}: variance {}",
                var[j]
            );
        }
        let other = (0..norm.dim()).find(|j| !force.contains(j) && var[*j] > 0.0);
        assert!(
            other.is_some(),
            "the other features keep running statistics"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `teacher_hidden` fades a privileged term out of the teacher's actor: after iterations 1–3
/// with the fade starting at iteration 1 over 2 iterations, the checkpoint's actor normaliser
/// holds gain 0.5 (the third iteration's) on the base velocity's features and 1 elsewhere, and
/// the critic's normaliser keeps every feature.
#[test]
fn the_teachers_actor_is_weaned_off_a_hidden_term() {
    let dir = std::env::temp_dir().join(format!("ceer-stage1-hidden-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let set = [
        "--set",
        "teacher_hidden=[{terms=[\"base_lin_vel\"], start_iteration=1, fade_iterations=2}]",
    ];
    let base = [&tiny_stage1(out)[..], &["--phase", "teacher"], &set[..]].concat();
    ceer(&[&base[..], &["--iterations", "3"]].concat());
    let ckpt = dir.join("teacher.ckpt");
    let sections = ceer_learn::checkpoint::read_sections(&ckpt).unwrap();
    let header = ceer_learn::checkpoint::read_header(&sections, &ckpt).unwrap();
    let cfg: ceer_stages::stage1::Stage1Config = ceer_stages::config::load(None, &[]).unwrap();
    let hidden =
        ceer_stages::stage1::privileged_term_indices(&cfg, ceer_env::terms::ObsTerm::BaseLinVel)
            .unwrap();
    assert_eq!(hidden.len(), 3);
    let actor = header.obs_norm.unwrap();
    for j in 0..actor.dim() {
        let expect = if hidden.contains(&j) { 0.5 } else { 1.0 };
        assert_eq!(actor.gain_of(j), expect, "actor feature {j}");
    }
    assert!(header.critic_norm.unwrap().gain.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
