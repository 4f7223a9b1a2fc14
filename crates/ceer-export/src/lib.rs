//! Deployable bundles (issue 16): every trained network (the backbone, and each Stage-2 policy's
//! force head and student, [`stage2`]) as a safetensors file and an ONNX file
//! (opset 17, normaliser folded in), `manifest.json` with the whole observation / action contract
//! read off the training environment, and `reference_io.json` with reference samples and a
//! closed-loop trace; [`verify::verify_bundle`] checks a bundle against all of it.
//!
//! Layering: this crate sits on `ceer-learn` (the policy and its forward pass) and `ceer-env`
//! (the environment the contract is read from); the CLI's `ceer export` only loads checkpoints
//! and calls [`bundle::export_bundle`] / [`verify::verify_bundle`]. `docs/bundle.md` defines the
//! format.

pub mod bundle;
pub mod error;
pub mod ik;
pub mod manifest;
pub mod onnx;
pub mod reference;
pub mod safetensors;
pub mod stage2;
pub mod verify;
pub mod vocab;

pub use bundle::{
    BundleSpec, BundleSummary, NetworkSpec, export_bundle, export_bundle_with_stage2,
};
pub use error::{ExportError, Result};
pub use verify::{VerifyReport, verify_bundle};
