//! PPO and teacher–student distillation (see issue 5).
