//! Built-in benchmark tasks with known answers.

pub mod pendulum;
