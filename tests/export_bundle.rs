//! `ceer export` through the built binary (issue 16): the committed student exports from any
//! working directory and its bundle verifies (exact forward and replay, ONNX within bounds,
//! Unitree joint order); tiny trained Stage-2 policies export with it (force head + student per
//! policy, the `moe` and `root_modes` sections) and verify; Stage-2 folders that do not exist
//! fail with "not trained yet", incomplete ones name the missing file.

use std::path::Path;
use std::process::{Command, Output};

/// `ceer args` run in `cwd`.
fn ceer_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceer"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("ceer runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The committed student, exported from a folder outside the repository, verifies.
#[test]
fn committed_student_bundle_verifies() {
    let tmp = tempfile_dir();
    let out = tmp.join("bundle");
    let out_s = out.to_str().unwrap();
    let exported = ceer_in(&tmp, &["export", "bundle", "--out", out_s, "--json"]);
    assert!(
        exported.status.success(),
        "export failed:\n{}",
        stderr(&exported)
    );
    let summary: serde_json::Value = serde_json::from_slice(&exported.stdout).unwrap();
    eprintln!("bundle: {summary}");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["format"], "ceer-bundle/1");
    assert_eq!(
        m["networks"]["backbone"]["source"],
        "experiments/stage1/run/student.policy"
    );
    assert_eq!(m["networks"]["backbone"]["input_dim"], 575);
    assert_eq!(m["networks"]["backbone"]["observation"]["history"], 5);
    let verified = ceer_in(&tmp, &["export", "verify", "--bundle", out_s, "--json"]);
    assert!(
        verified.status.success(),
        "verify failed:\n{}",
        stderr(&verified)
    );
    let r: serde_json::Value = serde_json::from_slice(&verified.stdout).unwrap();
    eprintln!("verify: {r}");
    assert_eq!(r["networks_checked"], 1);
    assert_eq!(r["max_abs_err"].as_f64(), Some(0.0));
    assert!(r["onnx_max_abs_err"].as_f64().unwrap() <= 1e-4);
    assert_eq!(r["closed_loop_max_err"].as_f64(), Some(0.0));
    assert_eq!(r["joint_order_matches_unitree"], true);
    std::fs::remove_dir_all(&tmp).ok();
}

/// A walker trained with the IK arm feed-forward exports with the feed-forward in its manifest,
/// and the IK rebuilt from the manifest alone (`ceer-export`'s own solver) reproduces the
/// training environment's feed-forward over the closed-loop trace; a manifest with one chain
/// figure moved by 1 cm fails verification on that check.
#[test]
fn walker_with_arm_feedforward_bundle_verifies_from_the_manifest() {
    let tmp = tempfile_dir();
    let out = tmp.join("bundle-walker");
    let out_s = out.to_str().unwrap();
    let student = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/experiments/stage1/walk2/U_student/student.policy"
    );
    let exported = ceer_in(
        &tmp,
        &["export", "bundle", "--out", out_s, "--backbone", student],
    );
    assert!(exported.status.success(), "{}", stderr(&exported));
    let manifest_path = out.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest_path).unwrap()).unwrap();
    let ff = &m["control"]["arm_feedforward"];
    assert_eq!(ff["joints"][0].as_array().unwrap().len(), 7);
    assert_eq!(ff["joints"][1][0], "right_shoulder_pitch_joint");
    assert_eq!(ff["solver"]["iterations_per_update"], 2);
    let verify = || {
        let r = ceer_in(&tmp, &["export", "verify", "--bundle", out_s, "--json"]);
        let report: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        (r.status.success(), report)
    };
    let (ok, r) = verify();
    eprintln!("verify: {r}");
    assert!(ok, "{r}");
    let err = r["arm_ik_max_err_rad"]
        .as_f64()
        .expect("a feed-forward check");
    assert!(err <= 1e-8, "{err}");
    assert_eq!(r["closed_loop_max_err"].as_f64(), Some(0.0));
    // The elbow's origin 1 cm off: the manifest no longer describes the trained feed-forward.
    let links = m["control"]["arm_feedforward"]["chains"][0]["links"]
        .as_array_mut()
        .unwrap();
    let elbow = links
        .iter_mut()
        .find(|l| l["joint"] == "left_elbow_joint")
        .unwrap();
    let x = elbow["origin_pos"][0].as_f64().unwrap();
    elbow["origin_pos"][0] = serde_json::json!(x + 0.01);
    std::fs::write(&manifest_path, serde_json::to_vec(&m).unwrap()).unwrap();
    let (ok, r) = verify();
    assert!(!ok);
    assert!(r["arm_ik_max_err_rad"].as_f64().unwrap() > 1e-3, "{r}");
    std::fs::remove_dir_all(&tmp).ok();
}

/// A backbone config with the arm gravity compensation exports its rule and figures (kp, gravity,
/// each link's mass and centre of mass), and `verify` recomputes the offsets from the manifest
/// alone along the trace (they are part of `arm_ik_max_err_rad`); a hand link 0.1 kg heavier in
/// the manifest fails that check.
#[test]
fn arm_gravity_compensation_bundle_verifies_from_the_manifest() {
    let tmp = tempfile_dir();
    let out = tmp.join("bundle-gravity");
    let out_s = out.to_str().unwrap();
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/experiments/stage1/walk2/U_student"
    );
    let config = std::fs::read_to_string(format!("{dir}/config.toml"))
        .unwrap()
        .replacen(
            "arm_feedforward = true",
            "arm_feedforward = true\narm_gravity_comp = true",
            1,
        );
    let config_path = tmp.join("gravity.toml");
    std::fs::write(&config_path, config).unwrap();
    let student = format!("{dir}/student.policy");
    let exported = ceer_in(
        &tmp,
        &[
            "export",
            "bundle",
            "--out",
            out_s,
            "--backbone",
            &student,
            "--config",
            config_path.to_str().unwrap(),
        ],
    );
    assert!(exported.status.success(), "{}", stderr(&exported));
    let manifest_path = out.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest_path).unwrap()).unwrap();
    let g = &m["control"]["arm_feedforward"]["gravity_compensation"];
    assert_eq!(g["gravity_mps2"][2].as_f64(), Some(-9.81));
    assert!(
        (g["kp"][0][0].as_f64().unwrap() - 14.2506).abs() < 1e-3,
        "{g}"
    );
    let verify = || {
        let r = ceer_in(&tmp, &["export", "verify", "--bundle", out_s, "--json"]);
        let report: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
        (r.status.success(), report)
    };
    let (ok, r) = verify();
    assert!(ok, "{r}");
    let err = r["arm_ik_max_err_rad"].as_f64().unwrap();
    assert!(err <= 1e-8, "{err}");
    let links = m["control"]["arm_feedforward"]["chains"][0]["links"]
        .as_array_mut()
        .unwrap();
    let hand = links.last_mut().unwrap();
    let mass = hand["mass_kg"].as_f64().unwrap();
    assert!(mass > 0.1, "{hand}");
    hand["mass_kg"] = serde_json::json!(mass + 0.1);
    std::fs::write(&manifest_path, serde_json::to_vec(&m).unwrap()).unwrap();
    let (ok, r) = verify();
    assert!(!ok);
    assert!(r["arm_ik_max_err_rad"].as_f64().unwrap() > 1e-3, "{r}");
    std::fs::remove_dir_all(&tmp).ok();
}

/// `--experts` / `--root` naming a missing folder: exit 1, "not trained yet", nothing written.
#[test]
fn missing_stage2_folders_are_not_trained_yet() {
    let tmp = tempfile_dir();
    let out = tmp.join("bundle");
    for flag in ["--experts", "--root"] {
        let r = ceer_in(
            &tmp,
            &[
                "export",
                "bundle",
                "--out",
                out.to_str().unwrap(),
                flag,
                "no/such/dir",
            ],
        );
        assert_eq!(r.status.code(), Some(1));
        let e = stderr(&r);
        assert!(e.contains(flag) && e.contains("not trained yet"), "{e}");
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(&tmp).ok();
}

/// A Stage-2 folder without its networks: the error names the missing files, nothing is written.
#[test]
fn incomplete_stage2_folder_names_the_missing_file() {
    let tmp = tempfile_dir();
    let (experts, out) = (tmp.join("experts"), tmp.join("bundle"));
    std::fs::create_dir_all(experts.join("z100")).unwrap();
    std::fs::write(experts.join("z100/config.toml"), "num_envs = 4\n").unwrap();
    let r = ceer_in(
        &tmp,
        &[
            "export",
            "bundle",
            "--out",
            out.to_str().unwrap(),
            "--experts",
            experts.to_str().unwrap(),
        ],
    );
    assert_eq!(r.status.code(), Some(1));
    let e = stderr(&r);
    assert!(
        e.contains("z100") && e.contains("force_head.bpk") && e.contains("student.policy"),
        "{e}"
    );
    assert!(!out.exists());
    // A folder with none of the policies' sub-folders says which names it looks for.
    std::fs::remove_dir_all(experts.join("z100")).unwrap();
    let r = ceer_in(
        &tmp,
        &[
            "export",
            "bundle",
            "--out",
            out.to_str().unwrap(),
            "--root",
            experts.to_str().unwrap(),
        ],
    );
    assert_eq!(r.status.code(), Some(1));
    let e = stderr(&r);
    assert!(e.contains("--root") && e.contains("b60-yaw"), "{e}");
    std::fs::remove_dir_all(&tmp).ok();
}

/// `ceer train stage2` of `policy` into `out` (4 envs, 1 iteration per phase).
fn train_tiny(tmp: &Path, policy: &str, out: &Path) {
    let r = ceer_in(
        tmp,
        &[
            "train",
            "stage2",
            "--expert",
            policy,
            "--num-envs",
            "4",
            "--iterations",
            "1",
            "--threads",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(r.status.success(), "train {policy}:\n{}", stderr(&r));
}

/// Tiny trained Stage-2 policies (the EE expert z100, the root policy b60) export with the
/// committed backbone: each as its force head and student, every network verified (project
/// forward, safetensors, ONNX; each student's estimate input equal to its force head's output),
/// and the `moe` section holds the mixture's numbers (anchors 100/200/400/600 N/m, weights linear
/// in C = 1/K, iso600 as the 600 anchor of every axis).
#[test]
fn trained_stage2_policies_export_and_verify() {
    let tmp = tempfile_dir();
    let (experts, root) = (tmp.join("experts"), tmp.join("root"));
    train_tiny(&tmp, "z100", &experts.join("z100"));
    train_tiny(&tmp, "b60", &root.join("b60"));
    let out = tmp.join("bundle-stage2");
    let out_s = out.to_str().unwrap();
    let exported = ceer_in(
        &tmp,
        &[
            "export",
            "bundle",
            "--out",
            out_s,
            "--experts",
            experts.to_str().unwrap(),
            "--root",
            root.to_str().unwrap(),
            "--trace-steps",
            "40",
            "--json",
        ],
    );
    assert!(exported.status.success(), "{}", stderr(&exported));
    let summary: serde_json::Value = serde_json::from_slice(&exported.stdout).unwrap();
    assert_eq!(
        summary["networks"],
        serde_json::json!([
            "backbone",
            "ee/z100/force_head",
            "ee/z100",
            "root/b60/force_head",
            "root/b60"
        ])
    );
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["format"], "ceer-bundle/1");
    let (z, head) = (
        &m["networks"]["ee/z100"],
        &m["networks"]["ee/z100/force_head"],
    );
    assert_eq!(head["input_dim"], 296);
    assert_eq!(z["input_dim"], 302);
    assert_eq!(z["output_dim"], 6);
    assert_eq!(m["networks"]["root/b60/force_head"]["input_dim"], 284);
    assert_eq!(m["networks"]["root/b60"]["input_dim"], 284 + 10);
    assert_eq!(m["networks"]["root/b60"]["output_dim"], 2);
    let terms = z["observation"]["terms"].as_array().unwrap();
    assert_eq!(terms.last().unwrap()["from_network"], "ee/z100/force_head");
    assert_eq!(z["stage2"]["force_scale_n"], 30.0);
    assert_eq!(z["source"], experts.join("z100").display().to_string());
    let moe = &m["moe"];
    let anchors: Vec<f64> = serde_json::from_value(moe["anchors_n_per_m"].clone()).unwrap();
    assert_eq!(anchors, [100.0, 200.0, 400.0, 600.0]);
    assert_eq!(
        moe["axis_experts"]["z"],
        serde_json::json!(["z100", "z200", "z400", "iso600"])
    );
    assert_eq!(
        moe["limits"]["z100"]["stiffness_n_per_m"],
        serde_json::json!([600.0, 600.0, 100.0])
    );
    assert_eq!(moe["networks"], serde_json::json!({"z100": "ee/z100"}));
    // K = 300 N/m lies between the 200 and 400 anchors: w_200 = (1/300 − 1/400) / (1/200 − 1/400).
    let w = ceer_env::mixture::gate_weights(300.0).unwrap();
    assert!(
        (w[1] - 1.0 / 3.0).abs() < 1e-12 && (w[2] - 2.0 / 3.0).abs() < 1e-12,
        "{w:?}"
    );
    let c: f64 = w.iter().zip(&anchors).map(|(w, k)| w / k).sum();
    assert!((c - 1.0 / 300.0).abs() < 1e-15);
    assert_eq!(m["root_modes"]["modes"]["b60"]["damping_ns_per_m"], 60.0);
    assert_eq!(m["root_modes"]["modes"]["b60"]["network"], "root/b60");
    assert!(
        m["not_included"]["moe"]
            .as_str()
            .unwrap()
            .contains("iso600")
    );
    let verified = ceer_in(&tmp, &["export", "verify", "--bundle", out_s, "--json"]);
    assert!(
        verified.status.success(),
        "verify failed:\n{}",
        stderr(&verified)
    );
    let r: serde_json::Value = serde_json::from_slice(&verified.stdout).unwrap();
    eprintln!("verify: {r}");
    assert_eq!(r["networks_checked"], 5);
    assert!(r["max_abs_err"].as_f64().unwrap() <= 1e-5);
    assert!(r["onnx_max_abs_err"].as_f64().unwrap() <= 1e-4);
    assert_eq!(r["stage2_input_max_err"].as_f64(), Some(0.0));
    assert_eq!(r["stage2_sections_match"], true);
    assert_eq!(r["closed_loop_max_err"].as_f64(), Some(0.0));
    std::fs::remove_dir_all(&tmp).ok();
}

/// A fresh folder under the system temp dir.
fn tempfile_dir() -> std::path::PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "ceer-export-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Evaluation from the bundle equals evaluation from the checkpoint it was exported from: every
/// figure of `eval backbone --json` (protocol, tracking, survival, fixed cases) is the same, only
/// the controller's name differs.
#[test]
fn evaluation_from_the_bundle_equals_evaluation_from_the_checkpoint() {
    let tmp = tempfile_dir();
    let bundle = tmp.join("bundle-eval");
    let bundle_s = bundle.to_str().unwrap();
    let exported = ceer_in(&tmp, &["export", "bundle", "--out", bundle_s]);
    assert!(exported.status.success(), "{}", stderr(&exported));
    let eval = |extra: &[&str], out: &str| -> serde_json::Value {
        let out = tmp.join(out);
        let args = [
            &["eval", "backbone", "--episodes", "1", "--json", "--out"][..],
            &[out.to_str().unwrap()],
            extra,
        ]
        .concat();
        let run = ceer_in(&tmp, &args);
        assert!(run.status.success(), "{args:?}:\n{}", stderr(&run));
        serde_json::from_slice(&run.stdout).unwrap()
    };
    let from_checkpoint = eval(&[], "eval-checkpoint");
    let from_bundle = eval(&["--bundle", bundle_s], "eval-bundle");
    let (a, b) = (
        from_checkpoint.as_object().unwrap(),
        from_bundle.as_object().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (key, value) in a {
        if key != "controller" {
            assert_eq!(Some(value), b.get(key), "{key}");
        }
    }
    assert!(b["controller"].as_str().unwrap().starts_with("bundle:"));
}
