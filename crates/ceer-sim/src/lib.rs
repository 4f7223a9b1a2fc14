//! Batched articulated-body simulator for the Unitree G1 (and any URDF tree).
//!
//! Layers, in data-flow order: [`urdf`] reads a robot description into the static [`Model`];
//! [`dynamics`] holds the per-environment algorithms (kinematics, RNEA, CRBA + sparse `LᵀDL`,
//! forward dynamics), generic over the [`scalar::Real`] type so the same code runs in `f64` for
//! validation and on SIMD lane vectors of `f32` environments; [`batch`] holds the struct-of-arrays
//! [`State`] and [`Data`] of N environments and runs the algorithms over them with rayon.
//! [`reference`] evaluates the batched stages in `f64`, environment by environment, from the same
//! buffers: the reference the `f32` CPU batch and the GPU kernels (`ceer-gpu`) are compared with.

// Index loops mirror the algorithms' equations (Featherstone's notation), and the spatial types'
// by-value `add`/`sub`/`neg` are plain methods on purpose (no operator overloading on structs).
#![allow(clippy::needless_range_loop, clippy::should_implement_trait)]

pub mod backend;
pub mod batch;
pub mod bench;
pub mod dynamics;
pub mod fd_json;
pub mod g1;
pub mod mirror;
pub mod model;
pub mod reference;
pub mod rng;
pub mod scalar;
pub mod scenario;
pub mod spatial;
pub mod step;
pub mod urdf;

pub use backend::{BackendError, CpuBackend, StepBackend};
pub use batch::{Data, State};
pub use model::{BaseKind, Model};
pub use urdf::{LoadOptions, ModelError};
