//! The committed backbone's protocol figures, pinned (issue 11, point 6): `ceer eval backbone`
//! on the committed 3-kp student must reproduce the 60-trial figures recorded in
//! `experiments/stage1/README.md` (session 4's re-evaluation through `G1Env`), so that a change
//! of observation meaning, action map or protocol can't pass silently. The tolerance (1 %) is
//! far inside what any such change moves: the student's figures and PD-only's differ by 40–80 %.

use std::process::Command;

fn eval_json() -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(["eval", "backbone", "--episodes", "1", "--json"])
        .args([
            "--out",
            std::env::temp_dir().join("ceer-pin").to_str().unwrap(),
        ])
        .output()
        .expect("ceer runs");
    assert!(
        out.status.success(),
        "eval backbone failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn close(report: &serde_json::Value, key: &str, pinned: f64) {
    let got = report[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {key}"));
    assert!(
        (got - pinned).abs() <= 0.01 * pinned.abs(),
        "{key}: {got} against the pinned {pinned}"
    );
}

#[test]
fn committed_backbone_reproduces_its_pinned_protocol_figures() {
    let r = eval_json();
    close(&r, "nominal_ee_err_mean_m", 0.031731);
    close(&r, "apparent_stiffness_median_n_per_m", 1515.75);
    close(&r, "apparent_stiffness_median_right_signed_n_per_m", 569.23);
    assert_eq!(r["reversed_trials"], 11);
    assert_eq!(r["right_signed_trials"], 49);
    assert_eq!(r["falls"], 0);
    let pd = &r["pd_only"];
    close(pd, "nominal_ee_err_mean_m", 0.017191);
    close(pd, "apparent_stiffness_median_n_per_m", 919.08);
    assert_eq!(pd["reversed_trials"], 0);
    assert_eq!(pd["falls"], 6);
}
