//! Batched G1 environments on top of `ceer-sim`: the paper's EE–root command interface, observation
//! and reward terms, resets and domain randomisation, force-perturbation schedules, the stiffness
//! evaluation protocol, and mcap recordings.
//!
//! One file per concern: [`geometry`] (the 3-D math on glam, and its one convention),
//! [`commands`] (3-kp / 5-kp command generators), [`terms`] (observation, reward and termination
//! terms), [`randomize`] (per-reset domain randomisation), [`env`] (the
//! batched `G1Env`), [`perturbation`] (training force scheduler), [`protocol`] (apparent-stiffness
//! evaluation of any controller, and of a policy through a `G1Env`: trials, force profile, runs,
//! report), [`policy`] (the policy interface evaluation drives), [`tracking`]
//! (command-tracking and survival evaluation through a `G1Env`), [`record`] (mcap with Foxglove
//! schemas); Stage 2: [`hier`] (the frozen backbone with an HL residual on the hand command),
//! [`hier_eval`] (the EE compliance protocol), [`moe`] (the analytical mixture and the
//! oracle-force baseline), [`ee_metrics`] (compliance matrix, MAPE, trend, workspace errors),
//! [`ee_suite`] (compliance range, workspace, stiffness schedule).

// Index loops mirror the equations they implement.
#![allow(clippy::needless_range_loop)]

pub mod bench;
pub mod cartpole;
pub mod commands;
pub mod compliance;
pub mod ee_force;
pub mod ee_metrics;
pub mod ee_suite;
pub mod env;
pub mod geometry;
pub mod hier;
pub mod hier_eval;
pub mod mirror;
pub mod mixture;
pub mod moe;
pub mod perturbation;
pub mod policy;
pub mod protocol;
pub mod randomize;
pub mod reach;
pub mod record;
pub mod residual;
pub mod root;
pub mod root_eval;
pub mod terms;
pub mod tracking;
pub mod validate;
