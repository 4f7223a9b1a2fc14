//! End to end: `train stage2` runs both phases on the committed backbone, resumes each, and the
//! expert goes through `eval compliance` with the documented JSON keys. Tiny sizes: this checks
//! the plumbing, not the learning.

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

fn rows(path: &std::path::Path) -> usize {
    std::fs::read_to_string(path).unwrap().lines().count() - 1
}

#[test]
fn stage2_trains_resumes_and_evaluates() {
    let dir = std::env::temp_dir().join(format!("ceer-stage2-test-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let base = [
        "train",
        "stage2",
        "--expert",
        "z100",
        "--num-envs",
        "8",
        "--threads",
        "1",
        "--out",
        out,
    ];
    ceer(&[&base[..], &["--iterations", "2"]].concat());
    for file in [
        "config.toml",
        "teacher.ckpt",
        "teacher_metrics.csv",
        "force_head.bpk",
        "force_head_metrics.csv",
        "force_head.ckpt",
        "student.policy",
        "student_metrics.csv",
        "student.ckpt",
    ] {
        assert!(dir.join(file).exists(), "{file} missing");
    }
    assert_eq!(rows(&dir.join("teacher_metrics.csv")), 2);
    // Resume: each phase continues from its files and gains exactly one row.
    ceer(&[&base[..], &["--resume", "--iterations", "3"]].concat());
    assert_eq!(rows(&dir.join("teacher_metrics.csv")), 3);
    assert_eq!(rows(&dir.join("force_head_metrics.csv")), 3);
    assert_eq!(rows(&dir.join("student_metrics.csv")), 3);
    let csv = std::fs::read_to_string(dir.join("force_head_metrics.csv")).unwrap();
    assert!(csv.starts_with("iteration,action_mse,force_mse,force_head_rmse_n"));
    let eval = ceer(&[
        "eval",
        "compliance",
        "--controller",
        "expert:z100",
        "--stiffness",
        "600",
        "600",
        "100",
        "--checkpoint",
        out,
        "--threads",
        "1",
        "--out",
        dir.join("eval").to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("one JSON object");
    assert_eq!(v["n_trials"], 60);
    for key in [
        "/falls",
        "/reversed_trials",
        "/ee_comp_err_m/mean",
        "/ee_comp_err_m/std",
        "/nominal_ee_err_m/mean",
        "/stiffness_mape",
        "/force_head_rmse_n",
        "/apparent_stiffness_n_per_m/mean",
        "/apparent_stiffness_n_per_m/std",
        "/apparent_stiffness_n_per_m/per_axis/x/median",
        "/apparent_stiffness_n_per_m/per_axis/y/p25",
        "/apparent_stiffness_n_per_m/per_axis/z/p75",
        "/apparent_stiffness_n_per_m/per_axis/z/p95",
    ] {
        assert!(v.pointer(key).is_some_and(|x| x.is_number()), "{key}: {v}");
    }
    assert_eq!(
        v["stiffness_cmd_n_per_m"],
        serde_json::json!([600.0, 600.0, 100.0])
    );
    // A bad expert name is an error that names the valid ones.
    let bad = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(["train", "stage2", "--expert", "w100", "--out", out])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("z100"));
    std::fs::remove_dir_all(&dir).ok();
}

/// `train stage2 --expert all` trains the fourteen policies one after another, each in its own
/// folder; run again, it resumes every one from its checkpoint and changes nothing (all done).
#[test]
fn expert_all_trains_every_policy_and_resumes_them() {
    let dir = std::env::temp_dir().join(format!("ceer-stage2-all-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    let args = [
        "train",
        "stage2",
        "--expert",
        "all",
        "--iterations",
        "1",
        "--num-envs",
        "8",
        "--threads",
        "1",
        "--out",
        out,
    ];
    ceer(&args);
    let names = [
        "iso600", "x100", "x200", "x400", "y100", "y200", "y400", "z100", "z200", "z400",
        "fixed200", "resist", "b60", "b200",
    ];
    let students: Vec<Vec<u8>> = names
        .iter()
        .map(|n| std::fs::read(dir.join(n).join("student.policy")).expect("a deployed student"))
        .collect();
    let again = ceer(&args);
    let log = String::from_utf8_lossy(&again.stderr);
    assert_eq!(log.matches("(resuming)").count(), names.len(), "{log}");
    for (n, before) in names.iter().zip(&students) {
        let after = std::fs::read(dir.join(n).join("student.policy")).unwrap();
        assert_eq!(&after, before, "{n} was retrained");
    }
    std::fs::remove_dir_all(&dir).ok();
}
