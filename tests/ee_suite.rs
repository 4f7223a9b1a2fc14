//! End to end: the EE evaluation commands (`eval compliance`, `compliance-range`, `workspace`,
//! `stiffness-schedule`) on the committed backbone with the `oracle-force` controller (no trained
//! expert needed), at tiny sizes (one force magnitude, one or two configurations, short
//! schedules): the documented JSON paths exist and hold consistent values, the figures and the
//! recording are written, and `moe` without experts names what is missing and how to train it.

use std::process::{Command, Output};

use serde_json::Value;

fn ceer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(args)
        .output()
        .expect("ceer runs")
}

fn ok_json(args: &[&str]) -> Value {
    let out = ceer(args);
    assert!(
        out.status.success(),
        "ceer {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

fn num(v: &Value, path: &str) -> f64 {
    v.pointer(path)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{path} is not a number in {v}"))
}

fn png(path: &std::path::Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 5000,
        "{}",
        path.display()
    );
}

#[test]
fn ee_suite_commands_run_on_the_oracle_and_report_their_fields() {
    let dir = std::env::temp_dir().join(format!("ceer-ee-suite-test-{}", std::process::id()));
    let sub = |s: &str| dir.join(s).to_str().unwrap().to_string();
    let common = [
        "--controller",
        "oracle-force",
        "--magnitudes",
        "30",
        "--threads",
        "1",
    ];

    // One configuration through `eval compliance`.
    let out = sub("compliance");
    let c = ok_json(
        &[
            &[
                "eval",
                "compliance",
                "--stiffness",
                "200",
                "200",
                "200",
                "--json",
                "--out",
            ],
            &[out.as_str()][..],
            &common,
        ]
        .concat(),
    );
    assert_eq!(c["n_trials"], 12);
    assert_eq!(
        c["stiffness_cmd_n_per_m"],
        serde_json::json!([200.0, 200.0, 200.0])
    );
    assert!(num(&c, "/ee_comp_err_m/mean") >= 0.0);

    // Two configurations: 24 trials, per-configuration results, Fig. 4.
    let out = sub("range");
    let r = ok_json(
        &[
            &[
                "eval",
                "compliance-range",
                "--configs",
                "200,200,200;600,600,100",
                "--json",
            ],
            &["--out", out.as_str()][..],
            &common,
        ]
        .concat(),
    );
    assert_eq!(r["n_trials"], 24);
    assert_eq!(r["n_configs"], 2);
    let configs = r["configs"].as_array().unwrap();
    assert_eq!(configs.len(), 2);
    assert_eq!(
        configs[1]["stiffness_cmd_n_per_m"],
        serde_json::json!([600.0, 600.0, 100.0])
    );
    assert!(num(&r, "/compliance_matrix_error") >= 0.0);
    let e = num(&r, "/ee_comp_err_m/mean");
    assert!(e.is_finite() && e >= 0.0);
    assert_eq!(
        num(&r, "/ee_comp_err_m/n"),
        48.0,
        "both hands of every trial"
    );
    assert!(num(&r, "/stiffness_mape") >= 0.0);
    assert!(num(&r, "/trend/slope").is_finite());
    assert!(num(&r, "/trend/r2") <= 1.0 + 1e-12);
    let falls = num(&r, "/falls");
    assert!((0.0..=26.0).contains(&falls));
    assert!(num(&r, "/reversed_trials") <= 24.0);
    // The global values pool the configurations' trials.
    let per: f64 = configs
        .iter()
        .map(|c| c["n_trials"].as_f64().unwrap())
        .sum();
    assert_eq!(per, 24.0);
    for axis in ["x", "y", "z"] {
        png(&dir.join("range").join(format!("fig4_{axis}.png")));
    }
    assert!(dir.join("range/compliance_range.json").exists());

    // Workspace: 7 poses × 1 configuration × 12 trials.
    let out = sub("workspace");
    let w = ok_json(
        &[
            &[
                "eval",
                "workspace",
                "--configs",
                "200,200,200",
                "--json",
                "--out",
            ],
            &[out.as_str()][..],
            &common,
        ]
        .concat(),
    );
    assert_eq!(w["n_trials"], 84);
    assert_eq!(w["n_poses"], 7);
    let worst = num(&w, "/max_pose_component_err_mm/value");
    for c in ["x", "y", "z"] {
        let v = num(&w, &format!("/component_err_mm/{c}"));
        assert!(v >= 0.0 && v <= worst + 1e-9, "{c}: {v} vs worst {worst}");
    }
    png(&dir.join("workspace/workspace.png"));

    // A short schedule: K_z 600 → 100 under a −z push; the targets are F/K exactly.
    let out = sub("schedule");
    let mcap = sub("schedule/run.mcap");
    let s = ok_json(&[
        "eval",
        "stiffness-schedule",
        "--push",
        "0,0,-20",
        "--schedule",
        "0:600,600,600;1:600,600,100",
        "--end",
        "2",
        "--settle",
        "0.5",
        "--ramp",
        "0.2",
        "--json",
        "--record",
        mcap.as_str(),
        "--out",
        out.as_str(),
        "--controller",
        "oracle-force",
        "--threads",
        "1",
    ]);
    let segs = s["segments"].as_array().unwrap();
    assert_eq!(segs.len(), 2);
    assert_eq!(segs[0]["t0_s"], 0.0);
    assert_eq!(segs[0]["t1_s"], 1.0);
    assert_eq!(segs[1]["t1_s"], 2.0);
    assert_eq!(
        segs[1]["k_cmd_n_per_m"],
        serde_json::json!([600.0, 600.0, 100.0])
    );
    assert!((num(&s, "/segments/0/target_m") - 20.0 / 600.0).abs() < 1e-12);
    assert!((num(&s, "/segments/1/target_m") - 0.2).abs() < 1e-12);
    assert!(num(&s, "/segments/1/displacement_m").is_finite());
    assert!(num(&s, "/falls") <= 2.0);
    assert!(num(&s, "/recording/frames") > 100.0);
    assert!(std::fs::metadata(&mcap).unwrap().len() > 1000);
    for f in ["displacement", "stiffness", "force"] {
        png(&dir.join(format!("schedule/schedule_{f}.png")));
    }

    // The mixture without trained experts: one error naming the files and the training command.
    let empty = sub("no-experts");
    std::fs::create_dir_all(&empty).unwrap();
    let bad = ceer(&[
        "eval",
        "compliance-range",
        "--controller",
        "moe",
        "--experts",
        empty.as_str(),
        "--out",
        empty.as_str(),
    ]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("x100/student.policy"), "{err}");
    assert!(err.contains("ceer train stage2 --expert z400"), "{err}");
    // A bad configuration list is an error that says why.
    let bad = ceer(&[
        "eval",
        "compliance-range",
        "--controller",
        "oracle-force",
        "--configs",
        "200,200",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("three finite numbers"));
    std::fs::remove_dir_all(&dir).ok();
}
