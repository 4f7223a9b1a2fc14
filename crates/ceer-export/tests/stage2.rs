//! The Stage-2 part of a bundle: random force heads and students of two EE experts and a root
//! policy export and verify (every network, each student's input built from its force head);
//! the manifest's HL observation terms are checked against the hierarchy's own rows, and its
//! `moe` / `root_modes` sections against the mixture's definition; tampering is caught.

mod common;
mod stage2_common;

use std::path::Path;

use ceer_env::commands::Command;
use ceer_env::hier::{HierConfig, HierEnv};
use ceer_export::manifest::{Manifest, Observation, TERM_MAJOR};
use ceer_export::reference::ReferenceIo;
use ceer_export::verify_bundle;
use stage2_common::{POLICIES, env_config, export_stage2, hier_env, random_backbone};

/// A fresh, empty folder under the system temp dir, removed on drop.
struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("ceer-export-stage2-{tag}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).expect("temp dir");
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

fn read<T: serde::de::DeserializeOwned>(path: &Path) -> T {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// The exported bundle verifies: every network checked (the backbone, and each policy's force
/// head and student), errors in bounds, each student's estimate term equal to its force head's
/// output on the same rows.
#[test]
fn stage2_bundle_exports_and_verifies() {
    let dir = TempDir::new("verify");
    let summary = export_stage2(&dir.0);
    assert_eq!(summary.networks.len(), 1 + 2 * POLICIES.len());
    let m: Manifest = read(&dir.0.join("manifest.json"));
    for name in [
        "backbone",
        "ee/z100",
        "ee/z100/force_head",
        "ee/iso600",
        "root/b60-yaw",
        "root/b60-yaw/force_head",
    ] {
        assert!(m.networks.contains_key(name), "{name}");
    }
    let r = verify_bundle(&dir.0).unwrap();
    eprintln!("{r:?}");
    assert!(r.passed, "{r:?}");
    assert_eq!(r.networks_checked, 7);
    assert!(r.max_abs_err <= 1e-5, "{}", r.max_abs_err);
    assert!(r.onnx_max_abs_err <= 1e-4, "{}", r.onnx_max_abs_err);
    assert_eq!(r.stage2_input_max_err, Some(0.0));
    assert_eq!(r.stage2_sections_match, Some(true));
    // Widths: HL 296-like observation + 6 (EE) / 10 (root) estimate values.
    let (z, head) = (&m.networks["ee/z100"], &m.networks["ee/z100/force_head"]);
    assert_eq!(z.input_dim, head.input_dim + 6);
    assert_eq!((head.output_dim, z.output_dim), (6, 6));
    let root = &m.networks["root/b60-yaw"];
    assert_eq!(root.output_dim, 3);
    assert_eq!(m.networks["root/b60-yaw/force_head"].output_dim, 10);
    let est = z.observation.terms.last().unwrap();
    assert_eq!(est.name, "force_estimate");
    assert_eq!(est.from_network.as_deref(), Some("ee/z100/force_head"));
    let s2 = z.stage2.as_ref().unwrap();
    assert_eq!(s2.force_scale_n, 30.0);
    assert_eq!(
        s2.expert.as_ref().unwrap().stiffness_n_per_m,
        [600.0, 600.0, 100.0]
    );
    assert_eq!(
        s2.expert.as_ref().unwrap().residual_limit_m,
        [0.15, 0.15, 0.35]
    );
}

/// The `moe` section is the mixture of the paper: anchors 100/200/400/600 N/m, the d-axis
/// experts per axis with iso600 as the 600 anchor, and weights linear in C = 1/K.
#[test]
fn moe_and_root_sections_hold_the_mixture_and_the_modes() {
    let dir = TempDir::new("moe");
    export_stage2(&dir.0);
    let m: Manifest = read(&dir.0.join("manifest.json"));
    let moe = m.moe.as_ref().expect("a moe section");
    assert_eq!(moe.anchors_n_per_m, [100.0, 200.0, 400.0, 600.0]);
    assert_eq!(moe.k_range_n_per_m, [100.0, 600.0]);
    assert_eq!(moe.axis_experts["y"], ["y100", "y200", "y400", "iso600"]);
    assert_eq!(moe.limits.len(), 10);
    assert!((moe.output_limit_m - 0.34965).abs() < 1e-12);
    assert_eq!(moe.networks.len(), 2);
    assert_eq!(moe.missing.len(), 8);
    assert_eq!(moe.force_estimate, "ee/iso600/force_head");
    // C = 1/K interpolation from the manifest's anchors, against the mixture's own gate.
    for k in [100.0, 150.0, 200.0, 300.0, 450.0, 600.0] {
        let w = ceer_env::mixture::gate_weights(k).unwrap();
        let a = &moe.anchors_n_per_m;
        let compliance: f64 = w.iter().zip(a).map(|(w, a)| w / a).sum();
        assert!((compliance - 1.0 / k).abs() < 1e-15, "{k}: {w:?}");
        let hi = a.iter().position(|&x| k <= x).unwrap().max(1);
        let w_lo = (1.0 / k - 1.0 / a[hi]) / (1.0 / a[hi - 1] - 1.0 / a[hi]);
        assert!((w[hi - 1] - w_lo).abs() < 1e-12, "{k}: {w:?}");
    }
    let r = m.root_modes.as_ref().expect("a root_modes section");
    assert_eq!(r.modes.len(), 6);
    assert_eq!(r.modes["b60-yaw"].damping_ns_per_m, Some(60.0));
    assert_eq!(r.modes["b60-yaw"].action_dim, 3);
    assert_eq!(r.modes["b60-yaw"].network.as_deref(), Some("root/b60-yaw"));
    assert_eq!(r.modes["resist"].network, None);
    assert_eq!(r.bodies.len(), 7);
    assert_eq!((r.vel_residual_mps, r.yaw_residual_rps), (0.5, 0.5));
}

/// `values[offset .. offset + dim × history]` of the term `name`, as frames (oldest first).
fn frames<'a>(obs: &Observation, row: &'a [f32], name: &str) -> Vec<&'a [f32]> {
    let t = obs
        .terms
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no term {name}"));
    row[t.offset..t.offset + t.dim * t.history]
        .chunks(t.dim)
        .collect()
}

fn close(a: &[f32], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (*x as f64 - y).abs() <= tol)
}

/// The manifest's HL observation read against the hierarchy's own rows: after a reset and after
/// one step with a known action, every term holds what its vocabulary entry says.
#[test]
fn hl_observation_terms_mean_what_the_vocabulary_says() {
    let dir = TempDir::new("vocab");
    export_stage2(&dir.0);
    let m: Manifest = read(&dir.0.join("manifest.json"));
    let obs = &m.networks["ee/z100/force_head"].observation;
    assert_eq!(obs.stacking, TERM_MAJOR);
    let names: Vec<&str> = obs.terms.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "nominal_command",
            "base_ang_vel",
            "projected_gravity",
            "joint_pos_rel",
            "ll_prev_actions",
            "prev_ee_cmd_pos",
            "prev_hl_actions"
        ]
    );
    let noise: Vec<f64> = obs.terms.iter().map(|t| t.train_noise).collect();
    assert_eq!(noise, [0.0, 0.05, 0.01, 0.005, 0.0, 0.0, 0.0]);

    let cfg = env_config();
    let backbone = random_backbone(&cfg, 7);
    let hier = HierConfig::default();
    let quiet = HierConfig {
        obs: hier.obs.noise_free(),
        ..hier
    };
    let mut env: HierEnv = hier_env(&quiet, &backbone, &cfg, 5);
    assert_eq!(obs.frame_dim, env.obs_dim());
    let row = env.reset().obs.clone();
    let nominal = *env.g1.nominal_command(0);
    let mut cmd = vec![0.0f32; Command::obs_len(env.g1.config().commands.interface)];
    nominal.write_obs(env.g1.config().commands.interface, &mut cmd);
    assert_eq!(frames(obs, &row, "nominal_command")[0], &cmd[..]);
    let hands: Vec<f64> = nominal.hand_pos.iter().flatten().copied().collect();
    for f in frames(obs, &row, "prev_ee_cmd_pos") {
        assert!(close(f, &hands, 1e-6), "{f:?} vs {hands:?}");
    }
    for f in frames(obs, &row, "prev_hl_actions")
        .into_iter()
        .chain(frames(obs, &row, "ll_prev_actions"))
    {
        assert!(f.iter().all(|x| *x == 0.0), "zeros after a reset: {f:?}");
    }
    // One step with a known action (one entry beyond the ±10 clamp).
    let action = [0.5f32, -0.3, 20.0, 0.0, 0.2, -0.1];
    let limit = m.networks["ee/z100"]
        .stage2
        .as_ref()
        .unwrap()
        .expert
        .as_ref()
        .unwrap()
        .residual_limit_m;
    let before = env.g1.nominal_command(0).hand_pos;
    let row = env.step(&action).unwrap().obs.clone();
    let hl = frames(obs, &row, "prev_hl_actions");
    assert_eq!(
        *hl.last().unwrap(),
        &[0.5f32, -0.3, 10.0, 0.0, 0.2, -0.1][..]
    );
    assert!(
        hl[..hl.len() - 1]
            .iter()
            .all(|f| f.iter().all(|x| *x == 0.0))
    );
    let sent: Vec<f64> = (0..6)
        .map(|i| before[i / 3][i % 3] + (action[i].clamp(-10.0, 10.0) as f64).tanh() * limit[i % 3])
        .collect();
    let ee = frames(obs, &row, "prev_ee_cmd_pos");
    assert!(close(ee.last().unwrap(), &sent, 1e-6), "{ee:?} vs {sent:?}");
    let ll = frames(obs, &row, "ll_prev_actions");
    assert_eq!(*ll.last().unwrap(), env.g1.last_sent_actions());
    let view = env.g1.view(0);
    let q: Vec<f64> = (0..env.g1.action_dim())
        .map(|j| view.q(j) - env.g1.default_pose()[j])
        .collect();
    let jp = frames(obs, &row, "joint_pos_rel");
    assert!(close(jp.last().unwrap(), &q, 1e-6));
    assert!(close(
        frames(obs, &row, "base_ang_vel")[0],
        &view.base_ang_vel_body(),
        1e-6
    ));
    assert!(close(
        frames(obs, &row, "projected_gravity")[0],
        &view.projected_gravity(),
        1e-6
    ));
}

/// A student's reference input whose estimate no longer equals its force head's output, or a
/// moved MoE anchor, fails verification on that check.
#[test]
fn tampered_stage2_bundles_fail() {
    let dir = TempDir::new("tamper");
    export_stage2(&dir.0);
    let ref_path = dir.0.join("reference_io.json");
    let original = std::fs::read(&ref_path).unwrap();
    let mut refs: ReferenceIo = serde_json::from_slice(&original).unwrap();
    let s = refs.networks.get_mut("ee/z100").unwrap();
    let last = s.inputs[0].len() - 1;
    s.inputs[0][last] += 0.5;
    std::fs::write(&ref_path, serde_json::to_vec(&refs).unwrap()).unwrap();
    let r = verify_bundle(&dir.0).unwrap();
    assert!(!r.passed);
    assert!(r.stage2_input_max_err.unwrap() >= 0.5, "{r:?}");
    std::fs::write(&ref_path, &original).unwrap();

    let path = dir.0.join("manifest.json");
    let mut m: serde_json::Value = read(&path);
    m["moe"]["anchors_n_per_m"][1] = serde_json::json!(250.0);
    std::fs::write(&path, serde_json::to_vec(&m).unwrap()).unwrap();
    let r = verify_bundle(&dir.0).unwrap();
    assert!(!r.passed);
    assert_eq!(r.stage2_sections_match, Some(false));
}
