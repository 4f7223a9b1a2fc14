//! Batched articulated-body simulator.
