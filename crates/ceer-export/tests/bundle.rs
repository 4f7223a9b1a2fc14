//! The bundle: manifest contents, safetensors and ONNX files, verification and its failures.

mod common;

use std::path::Path;

use ceer_env::commands::{Command, Interface};
use ceer_export::manifest::{Manifest, UNITREE_G1_29DOF_MOTOR_ORDER};
use ceer_export::onnx::{OnnxNet, fold_normalizer, policy_to_onnx};
use ceer_export::safetensors::{SafeTensors, Tensor, network_tensors, policy_from_tensors};
use ceer_export::verify_bundle;
use ceer_export::vocab::command_fields;
use ceer_learn::DeterministicPolicy;

fn manifest(dir: &Path) -> Manifest {
    serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap()
}

/// The manifest names Unitree's motor order, 29 gains and scales, the observation terms of the
/// env config in order with widths that add up to the network input, and the 3-kp command.
#[test]
fn manifest_fields_and_joint_order() {
    let dir = common::TempDir::new();
    common::export_random(dir.path());
    let m = manifest(dir.path());
    assert_eq!(m.format, "ceer-bundle/1");
    assert_eq!(
        m.robot.joint_names,
        UNITREE_G1_29DOF_MOTOR_ORDER.map(String::from)
    );
    assert_eq!(m.robot.urdf_sha256.len(), 64);
    let c = &m.control;
    for v in [
        &c.default_joint_pos,
        &c.kp,
        &c.kd,
        &c.effort_limit,
        &c.action_scale,
    ] {
        assert_eq!(v.len(), 29);
    }
    assert!((c.policy_dt - 0.02).abs() < 1e-12 && (c.physics_dt - 0.005).abs() < 1e-12);
    assert!(
        c.q_target_rule
            .contains("default_joint_pos + action_scale * a_f")
    );
    let net = &m.networks["backbone"];
    let obs = &net.observation;
    let names: Vec<&str> = obs.terms.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "base_ang_vel",
            "projected_gravity",
            "joint_pos_rel",
            "joint_vel",
            "prev_actions",
            "command"
        ]
    );
    let dims: Vec<usize> = obs.terms.iter().map(|t| t.dim).collect();
    assert_eq!(dims, [3, 3, 29, 29, 29, 22]);
    assert_eq!(obs.history, 2);
    assert_eq!(obs.history_order, "oldest_first");
    assert_eq!(obs.frame_dim * obs.history, net.input_dim);
    assert_eq!((net.input_dim, net.output_dim), (230, 29));
    assert_eq!(m.command.dim, 22);
    assert!(net.normalizer);
    assert!(m.files.contains_key("networks/backbone.onnx"));
}

/// Each command field's slice of `Command::write_obs` holds that field.
#[test]
fn command_layout_matches_write_obs() {
    let cmd = Command {
        lin_vel: [0.1, 0.2],
        yaw_rate: 0.3,
        height: 0.4,
        hand_pos: [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
        hand_quat: [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        foot_pos: [[7.0, 8.0, 9.0], [10.0, 11.0, 12.0]],
    };
    let mut out = vec![0.0f32; Command::obs_len(Interface::Kp5)];
    cmd.write_obs(Interface::Kp5, &mut out);
    let want: [(&str, Vec<f32>); 9] = [
        ("root_lin_vel_xy", vec![0.1, 0.2]),
        ("root_yaw_rate", vec![0.3]),
        ("root_height", vec![0.4]),
        ("left_hand_pos", vec![1.0, 2.0, 3.0]),
        ("right_hand_pos", vec![4.0, 5.0, 6.0]),
        ("left_hand_rot6d", vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        // 180° about z: columns (−1, 0, 0) and (0, −1, 0).
        ("right_hand_rot6d", vec![-1.0, 0.0, 0.0, 0.0, -1.0, 0.0]),
        ("left_foot_pos", vec![7.0, 8.0, 9.0]),
        ("right_foot_pos", vec![10.0, 11.0, 12.0]),
    ];
    let fields = command_fields(Interface::Kp5);
    assert_eq!(fields.len(), want.len());
    for (f, (name, v)) in fields.iter().zip(want) {
        assert_eq!(f.name, name);
        let got = &out[f.offset..f.offset + f.dim];
        assert!(
            got.iter().zip(&v).all(|(a, b)| (a - b).abs() < 1e-6),
            "{name}: {got:?} vs {v:?}"
        );
    }
    assert_eq!(command_fields(Interface::Kp3).len(), 7);
}

/// Tensors and the normaliser survive the file format bit for bit.
#[test]
fn safetensors_round_trip_is_bit_exact() {
    let cfg = common::env_config();
    let policy = common::random_policy(&cfg, 11);
    let st = network_tensors(&policy);
    let bytes = st.to_bytes();
    let path = Path::new("mem.safetensors");
    let back = SafeTensors::from_bytes(&bytes, path).unwrap();
    assert_eq!(back, st);
    assert_eq!(back.to_bytes(), bytes);
    let p2 = policy_from_tensors(&back, path).unwrap();
    assert_eq!(p2.mean, policy.mean);
    assert_eq!(p2.obs_norm, policy.obs_norm);
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!((8 + header_len) % 8, 0, "data starts 8-byte aligned");
}

/// The ONNX graph (read back by the crate's interpreter) computes the policy, normaliser
/// folded in, to 1e-5; the folded network without a normaliser equals the original.
#[test]
fn onnx_equals_project_forward() {
    let d = 96;
    let mlp = common::random_mlp(&[d, 64, 32, 29], 5);
    let norm = common::random_norm(d, 5);
    let mut policy = DeterministicPolicy::from_mlp(mlp.clone(), Some(norm.clone())).unwrap();
    let bytes = policy_to_onnx(&policy, "test", &[]);
    let net = OnnxNet::from_bytes(&bytes, Path::new("test.onnx")).unwrap();
    let obs = common::random_obs(&norm, 64, 9);
    let ours = policy.act(&obs).unwrap();
    let theirs = net.run(&obs, Path::new("test.onnx")).unwrap();
    let err = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    eprintln!("ONNX (interpreter) vs project forward, folded normaliser: {err:.3e}");
    assert!(err <= 1e-5, "{err}");
    assert_eq!(fold_normalizer(&mlp, None), mlp);
}

/// A fresh bundle verifies: exact forward and replay, ONNX within 1e-4, joints, digests.
#[test]
fn verify_passes_on_a_fresh_bundle() {
    let dir = common::TempDir::new();
    let summary = common::export_random(dir.path());
    let r = verify_bundle(dir.path()).unwrap();
    eprintln!("{r:?}, {} bytes", summary.total_bytes);
    assert_eq!(r.networks_checked, 1);
    assert_eq!(r.max_abs_err, 0.0);
    assert!(r.onnx_max_abs_err <= 1e-5, "{}", r.onnx_max_abs_err);
    assert_eq!(r.closed_loop_max_err, 0.0);
    assert_eq!(r.closed_loop_obs_max_err, 0.0);
    assert!(r.joint_order_matches_unitree && r.urdf_matches && r.files_match && r.passed);
}

fn error_of(dir: &Path) -> String {
    format!(
        "{}",
        verify_bundle(dir).expect_err("verification must fail")
    )
}

/// A missing file, a network of the wrong width and an edited file each fail, naming the file.
#[test]
fn corrupted_bundles_name_the_file() {
    let dir = common::TempDir::new();
    common::export_random(dir.path());
    let st_path = dir.path().join("networks/backbone.safetensors");
    let original = std::fs::read(&st_path).unwrap();

    // Wrong width: the first layer loses one input row.
    let mut st = SafeTensors::from_bytes(&original, &st_path).unwrap();
    let w = st.tensors["layers.0.weight"].clone();
    let (d, h) = (w.shape[0], w.shape[1]);
    let vals = w.to_f32().unwrap();
    st.tensors.insert(
        "layers.0.weight".into(),
        Tensor::f32(vec![d - 1, h], &vals[..(d - 1) * h]),
    );
    let mean = st.tensors["obs_norm.mean"].to_f64().unwrap();
    let m2 = st.tensors["obs_norm.m2"].to_f64().unwrap();
    st.tensors.insert(
        "obs_norm.mean".into(),
        Tensor::f64(vec![d - 1], &mean[..d - 1]),
    );
    st.tensors
        .insert("obs_norm.m2".into(), Tensor::f64(vec![d - 1], &m2[..d - 1]));
    std::fs::write(&st_path, st.to_bytes()).unwrap();
    let e = error_of(dir.path());
    assert!(
        e.contains("backbone.safetensors") && e.contains("229"),
        "{e}"
    );

    // A missing tensor.
    let mut st = SafeTensors::from_bytes(&original, &st_path).unwrap();
    st.tensors.remove("layers.1.bias");
    std::fs::write(&st_path, st.to_bytes()).unwrap();
    let e = error_of(dir.path());
    assert!(
        e.contains("backbone.safetensors") && e.contains("layers.1.bias"),
        "{e}"
    );

    // A truncated file.
    std::fs::write(&st_path, &original[..original.len() / 2]).unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("backbone.safetensors"), "{e}");
    std::fs::write(&st_path, &original).unwrap();

    // A missing ONNX file.
    let onnx = dir.path().join("networks/backbone.onnx");
    let onnx_bytes = std::fs::read(&onnx).unwrap();
    std::fs::remove_file(&onnx).unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("backbone.onnx"), "{e}");

    // A changed weight with the right shape: verification runs and fails.
    std::fs::write(&onnx, &onnx_bytes).unwrap();
    let mut st = SafeTensors::from_bytes(&original, &st_path).unwrap();
    let mut b = st.tensors["layers.2.bias"].to_f32().unwrap();
    b[0] += 0.5;
    st.tensors
        .insert("layers.2.bias".into(), Tensor::f32(vec![b.len()], &b));
    std::fs::write(&st_path, st.to_bytes()).unwrap();
    let r = verify_bundle(dir.path()).unwrap();
    assert!(!r.passed && !r.files_match && r.max_abs_err > 0.1, "{r:?}");
}
