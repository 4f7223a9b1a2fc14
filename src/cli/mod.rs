//! One module per top-level command.

pub mod backbone;
pub mod cartpole;
pub mod checkpoint;
pub mod compliance;
pub mod config;
pub mod ee_suite;
pub mod eval;
pub mod export;
pub mod hl_controllers;
pub mod mpi;
pub mod plot;
pub mod root;
pub mod sim;
pub mod stage1;
pub mod stage2;
pub mod train;
