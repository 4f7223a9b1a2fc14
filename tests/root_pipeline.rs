//! End to end: `train stage2 --expert b60-yaw` runs both phases (2 iterations, 4 envs) on the
//! committed backbone, and `eval root` runs the 112 cases with the trained policy and with the
//! backbone alone, printing the stable summary keys. Tiny sizes: this checks the plumbing, not
//! the learning.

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

fn summary_keys(v: &serde_json::Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn root_policy_trains_and_root_eval_reports_112_cases() {
    let dir = std::env::temp_dir().join(format!("ceer-root-test-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    ceer(&[
        "train",
        "stage2",
        "--expert",
        "b60-yaw",
        "--num-envs",
        "4",
        "--iterations",
        "2",
        "--threads",
        "1",
        "--out",
        out,
    ]);
    for file in [
        "config.toml",
        "teacher.ckpt",
        "force_head.bpk",
        "student.policy",
    ] {
        assert!(dir.join(file).exists(), "{file} missing");
    }
    let want = [
        "apparent_b_median",
        "cases",
        "falls",
        "mode",
        "root_drift_m",
        "velocity_error_mps",
    ];
    let eval_dir = dir.join("eval");
    let eval = ceer(&[
        "eval",
        "root",
        "--mode",
        "b60-yaw",
        "--checkpoint",
        out,
        "--threads",
        "1",
        "--out",
        eval_dir.to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("one JSON object");
    assert_eq!(summary_keys(&v), want);
    assert_eq!(v["cases"], 112);
    assert_eq!(v["mode"], "b60-yaw");
    for f in [
        "root.json",
        "summary.json",
        "cases.csv",
        "root_velocity.png",
    ] {
        assert!(eval_dir.join(f).exists(), "{f} missing");
    }
    let csv = std::fs::read_to_string(eval_dir.join("cases.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 112 + 8,
        "header, 112 standing, 8 walking"
    );

    let ll = ceer(&[
        "eval",
        "root",
        "--mode",
        "ll-only",
        "--magnitudes",
        "10,30",
        "--no-walking",
        "--threads",
        "1",
        "--out",
        dir.join("ll").to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&ll.stdout).expect("one JSON object");
    assert_eq!(summary_keys(&v), want);
    assert_eq!(v["cases"], 56);
    assert!(
        v["root_drift_m"].as_f64().unwrap() > 0.0,
        "the pushes move the pelvis"
    );
    std::fs::remove_dir_all(&dir).ok();
}
