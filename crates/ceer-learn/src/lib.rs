//! PPO and teacher–student distillation in Burn (issue 5).
//!
//! An environment crate implements [`VecEnv`]; a training program builds a [`TrainConfig`]
//! (TOML-loadable), a [`Runner`] over the environment, calls [`Runner::learn`], writes
//! checkpoints with [`Runner::save_checkpoint`] and continues one with [`Runner::resume`].
//! The backend is a run-time choice (`runner.device = "ndarray"`, or `"flex"` with the `flex`
//! feature).

pub mod bench;
pub mod checkpoint;
pub mod collective;
pub mod config;
pub mod deterministic;
pub mod device;
pub mod distill;
pub mod error;
pub mod fused;
pub mod logging;
pub mod normalizer;
pub mod policy;
pub mod ppo;
pub mod random;
pub mod runner;
pub mod storage;
pub mod symmetry;
pub mod tasks;
pub mod tensorboard;
pub mod update_common;
pub mod vec_env;

pub use config::{
    LrSchedule, PolicyConfig, PpoConfig, RunnerConfig, StdKind, TrainConfig, UpdateEngine,
};
pub use deterministic::DeterministicPolicy;
pub use error::{LearnError, Result};
pub use runner::{IterationMetrics, Runner};
pub use vec_env::{EpisodeInfo, Observations, StepResult, VecEnv};
