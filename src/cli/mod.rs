//! One module per top-level command.

pub mod backbone;
pub mod backend;
pub mod cartpole;
pub mod config;
pub mod eval;
pub mod export;
pub mod plot;
pub mod sim;
pub mod stage1;
pub mod train;
