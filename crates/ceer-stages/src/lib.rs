//! The paper's pipelines below the command line: the task adapters between the environments and
//! the trainer ([`adapter`]), Stage 1 ([`stage1`]: teacher PPO, distillation, fine-tuning) and
//! Stage 2 ([`stage2`]: one expert or root policy on the frozen backbone), the deployed Stage-2
//! networks and their controllers ([`controller`]), the layered TOML configs ([`config`]), the
//! physics-backend choice ([`backend`]) and graceful interrupts ([`interrupt`]).
//!
//! Data flows one way: the CLI parses arguments into a config and calls a pipeline here; the
//! pipeline drives `ceer-learn`'s trainer on `ceer-env`'s environments through an adapter; the
//! environments step `ceer-sim` (or `ceer-gpu`) physics. Errors are `anyhow` chains: this crate
//! orchestrates files, configs and runs, and every error it returns ends at a user.

pub mod adapter;
pub mod backend;
pub mod config;
pub mod controller;
pub mod interrupt;
pub mod stage1;
pub mod stage2;
