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

#[test]
fn stage1_phases_resume_and_evaluate() {
    let dir = std::env::temp_dir().join(format!("ceer-stage1-test-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let base = [
        "train",
        "stage1",
        "--num-envs",
        "16",
        "--threads",
        "1",
        "--out",
        out,
    ];
    ceer(&[&base[..], &["--iterations", "1"]].concat());
    for file in [
        "teacher.ckpt",
        "student.policy",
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
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("one JSON object");
    for key in [
        "nominal_ee_err_mean_m",
        "apparent_stiffness_median_n_per_m",
        "apparent_stiffness_p95_n_per_m",
        "falls",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert!(v["falls"].as_u64().unwrap() <= 61);
    let _ = std::fs::remove_dir_all(dir);
}
