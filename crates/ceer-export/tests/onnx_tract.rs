//! The ONNX files run by an independent runtime (tract): the graph of a random policy with a
//! folded normaliser, a freshly exported bundle, one with Stage-2 networks (force heads and
//! students), and (when `CEER_BUNDLE` names a folder) any bundle, each against the project's
//! forward pass. Needs `--features onnx-check`.

#![cfg(feature = "onnx-check")]

mod common;
mod stage2_common;

use std::path::Path;

use ceer_export::manifest::Manifest;
use ceer_export::onnx::policy_to_onnx;
use ceer_export::reference::ReferenceIo;
use ceer_learn::DeterministicPolicy;
use tract_onnx::prelude::*;

/// `action` of the ONNX model `bytes` on `obs` (`[n, d]`), run by tract.
fn tract_run(bytes: &[u8], obs: &[f32], d: usize) -> Vec<f32> {
    let n = obs.len() / d;
    let model = tract_onnx::onnx()
        .model_for_read(&mut std::io::Cursor::new(bytes))
        .expect("tract reads the model")
        .with_input_fact(0, InferenceFact::dt_shape(f32::datum_type(), tvec![n, d]))
        .unwrap()
        .into_optimized()
        .expect("tract optimises the model")
        .into_runnable()
        .unwrap();
    let input: Tensor = tract_ndarray::Array2::from_shape_vec((n, d), obs.to_vec())
        .unwrap()
        .into();
    let out = model
        .run(tvec![input.into()])
        .expect("tract runs the model");
    out[0]
        .to_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect()
}

fn max_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// tract's result equals the project's forward pass to 1e-5 on random inputs, normaliser folded.
#[test]
fn tract_equals_project_forward_with_folded_normalizer() {
    let d = 96;
    let mlp = common::random_mlp(&[d, 64, 32, 29], 5);
    let norm = common::random_norm(d, 5);
    let mut policy = DeterministicPolicy::from_mlp(mlp, Some(norm.clone())).unwrap();
    let obs = common::random_obs(&norm, 64, 9);
    let err = max_err(
        &policy.act(&obs).unwrap(),
        &tract_run(&policy_to_onnx(&policy, "t", &[]), &obs, d),
    );
    eprintln!("tract vs project forward, folded normaliser: {err:.3e}");
    assert!(err <= 1e-5, "{err}");
}

/// Every network of a bundle, on its reference inputs, against the training model's outputs.
fn check_bundle(dir: &Path) -> f32 {
    let m: Manifest =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    let refs: ReferenceIo =
        serde_json::from_slice(&std::fs::read(dir.join(&m.reference_io)).unwrap()).unwrap();
    let mut worst = 0.0f32;
    for (name, net) in &m.networks {
        let s = &refs.networks[name];
        let got = tract_run(
            &std::fs::read(dir.join(&net.onnx)).unwrap(),
            &s.inputs.concat(),
            net.input_dim,
        );
        let err = max_err(&got, &s.outputs.concat());
        eprintln!("tract: {} {name}: max abs err {err:.3e}", dir.display());
        worst = worst.max(err);
    }
    worst
}

/// A freshly exported bundle's ONNX runs in tract within 1e-4 of the training model.
#[test]
fn tract_runs_a_fresh_bundle() {
    let dir = common::TempDir::new();
    common::export_random(dir.path());
    let err = check_bundle(dir.path());
    assert!(err <= 1e-4, "{err}");
}

/// A fresh bundle with Stage-2 networks (random force heads and students of two EE experts and
/// a root policy): every network runs in tract within 1e-4 of the training model.
#[test]
fn tract_runs_a_fresh_stage2_bundle() {
    let dir = common::TempDir::new();
    stage2_common::export_stage2(dir.path());
    let err = check_bundle(dir.path());
    assert!(err <= 1e-4, "{err}");
}

/// `CEER_BUNDLE=DIR`: the same for an existing bundle (e.g. the committed student's).
#[test]
fn tract_runs_the_bundle_in_ceer_bundle() {
    let Some(dir) = std::env::var_os("CEER_BUNDLE") else {
        eprintln!("CEER_BUNDLE not set: skipped");
        return;
    };
    let err = check_bundle(Path::new(&dir));
    assert!(err <= 1e-4, "{err}");
}
