//! One module per top-level command.

pub mod sim;
pub mod train;
