//! wgpu compute backend of the ceer-sim batched simulator.
//!
//! The CPU backend ([`ceer_sim::batch`]) is the reference; every kernel in `shaders/` mirrors one
//! of its stages, one GPU thread per environment, reading the same struct-of-arrays buffers
//! (`buf[row * stride + env]`). [`GpuContext`] finds an adapter (or says which backends it tried),
//! [`GpuSim`] uploads the model once and runs the stages, [`parity`] compares the two backends on
//! random G1 states and stepped horizons (with `ceer_sim::reference`'s `f64` evaluation as the
//! rounding floor), [`bench`] measures kernel and step throughput, and
//! [`GpuBackend`] puts the step behind `ceer_sim::StepBackend` for the environment layer.

pub mod backend;
pub mod bench;
pub mod context;
pub mod parity;
pub mod sim;

pub use backend::GpuBackend;
pub use context::{GpuContext, GpuError};
pub use sim::{BodyPoses, ContactPoints, GpuSim, Stage, StepKernel};
