//! The interface between the trainer and a batch of environments.

/// A finished episode, reported by the step in which it ended.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeInfo {
    /// Index of the environment.
    pub env: usize,
    /// Undiscounted sum of rewards of the episode.
    pub ret: f64,
    /// Number of steps of the episode.
    pub length: usize,
    /// Why it ended (`time_out`, `fall`, …, the environment's own names; empty where the
    /// environment does not say).
    pub end: &'static str,
    /// The episode's sum of each reward term, in the order of [`VecEnv::reward_term_names`]
    /// (empty for an environment without named terms).
    pub reward_terms: Vec<f64>,
}

/// Adds one ended episode of cause `end` to per-cause counts kept in first-seen order.
pub(crate) fn count_episode_end(counts: &mut Vec<(String, usize)>, end: &str) {
    match counts.iter_mut().find(|(name, _)| name == end) {
        Some((_, n)) => *n += 1,
        None => counts.push((end.to_string(), 1)),
    }
}

/// Observations of all environments, row-major `[num_envs, dim]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observations {
    /// Policy (actor) observations `[num_envs, obs_dim]`.
    pub obs: Vec<f32>,
    /// Critic (possibly privileged) observations `[num_envs, critic_obs_dim]`.
    pub critic_obs: Vec<f32>,
}

/// What one batched step returns.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepResult {
    /// Observations after the step; for an environment whose episode ended, those of the
    /// first state of its next episode (environments reset themselves).
    pub obs: Observations,
    /// Rewards `[num_envs]`.
    pub rewards: Vec<f32>,
    /// True terminal states (no bootstrapping) `[num_envs]`.
    pub terminated: Vec<bool>,
    /// Time-outs (bootstrapped with γ·V) `[num_envs]`; never set where `terminated` is.
    pub truncated: Vec<bool>,
    /// Episodes that ended in this step.
    pub episodes: Vec<EpisodeInfo>,
}

/// A batch of `num_envs` environments stepped together (implemented by each task).
pub trait VecEnv {
    /// Number of parallel environments.
    fn num_envs(&self) -> usize;
    /// Actor observation width.
    fn obs_dim(&self) -> usize;
    /// Critic observation width (equal to `obs_dim` for a symmetric actor-critic).
    fn critic_obs_dim(&self) -> usize;
    /// Action width.
    fn action_dim(&self) -> usize;
    /// Resets every environment and returns the first observations.
    fn reset(&mut self) -> Observations;
    /// Applies `actions` (`[num_envs, action_dim]`, unclipped policy samples) and steps once.
    /// An environment whose step can fail (a GPU backend that loses its device) may panic here;
    /// the trainer calls [`VecEnv::try_step`].
    fn step(&mut self, actions: &[f32]) -> StepResult;
    /// [`VecEnv::step`], with a failure of the environment (e.g. its physics backend) returned
    /// as a message instead of a panic. The default never fails.
    fn try_step(&mut self, actions: &[f32]) -> Result<StepResult, String> {
        Ok(self.step(actions))
    }
    /// Serialised internal state (for bit-exact resume); `None` if unsupported.
    fn save_state(&self) -> Option<Vec<u8>> {
        None
    }
    /// Restores a state written by [`VecEnv::save_state`].
    fn load_state(&mut self, _state: &[u8]) -> Result<(), String> {
        Err("this environment cannot restore its state".into())
    }
    /// Puts every environment at a random point of its episode (rsl_rl's `init_at_random_ep_len`).
    fn randomize_episode_progress(&mut self) {}
    /// Names of the reward terms whose per-episode sums [`EpisodeInfo::reward_terms`] carries
    /// (logged as `reward/<term>`; a name with its own group, such as `stat/left_foot_loaded`,
    /// as it is); none by default.
    fn reward_term_names(&self) -> Vec<String> {
        Vec::new()
    }
    /// The task's left–right mirror of the actor observation and the action (for the mirror
    /// loss, `ppo.symmetry_coef`), or why there is none (the default).
    fn mirror(&self) -> Result<crate::symmetry::Mirror, String> {
        Err("this task defines no left–right mirror".into())
    }
}
