//! The task adapters: each environment seen through `ceer_learn::VecEnv`, so that the trainer
//! and the environments stay independent of each other (`ceer-env` never sees `ceer-learn`).
//!
//! - [`G1VecEnv`]: Stage 1's `G1Env`, its actor on the privileged observation (teacher) or the
//!   proprioceptive history (student); the critic always privileged.
//! - [`HierVecEnv`]: Stage 2's hierarchy (`HierEnv`, the frozen backbone inside), its actor on the
//!   teacher view (HL observation + privileged + true force) or the deployable HL observation with
//!   the force head's estimate appended.

use ceer_env::env::{EnvStep, G1Env};
use ceer_env::hier::{HierEnv, HierStep};
use ceer_env::mirror::{action_mirror, obs_mirror};
use ceer_env::terms::{EPISODE_REWARD_NAMES, EPISODE_STAT_NAMES};
use ceer_learn::symmetry::{Mirror, SignedMap};
use ceer_learn::{DeterministicPolicy, EpisodeInfo, Observations, StepResult, VecEnv};

/// Which observation the adapter hands the trainer as the actor's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActorView {
    /// The privileged (critic) observation: the teacher.
    Privileged,
    /// The proprioceptive history: the student.
    Proprioceptive,
}

/// `G1Env` seen through `ceer_learn::VecEnv`.
pub struct G1VecEnv {
    /// The environments.
    pub env: G1Env,
    view: ActorView,
}

impl G1VecEnv {
    /// `env` with the actor observation of `view`.
    pub fn new(env: G1Env, view: ActorView) -> Self {
        Self { env, view }
    }

    /// Which observation the actor sees.
    pub fn view(&self) -> ActorView {
        self.view
    }
}

/// The trainer's view of one environment step: `obs` as the actor observation, the privileged
/// observation for the critic, and the rest unchanged (shared by every task adapter).
pub fn step_result(out: &EnvStep, obs: &[f32]) -> StepResult {
    StepResult {
        obs: Observations {
            obs: obs.to_vec(),
            critic_obs: out.critic_obs.clone(),
        },
        rewards: out.rewards.clone(),
        terminated: out.terminated.clone(),
        truncated: out.truncated.clone(),
        episodes: out
            .episodes
            .iter()
            .map(|e| EpisodeInfo {
                env: e.env,
                ret: e.ret,
                length: e.length,
                end: e.end.name(),
                // The reward sums, then the per-episode statistics (`EPISODE_STAT_NAMES`).
                reward_terms: e
                    .reward_terms
                    .iter()
                    .copied()
                    .chain(e.foot_loaded_fraction.into_iter().flatten())
                    .collect(),
            })
            .collect(),
    }
}

/// The actor observation of `view` in an environment step.
fn actor_obs(view: ActorView, out: &EnvStep) -> &[f32] {
    match view {
        ActorView::Privileged => &out.critic_obs,
        ActorView::Proprioceptive => &out.obs,
    }
}

impl VecEnv for G1VecEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn obs_dim(&self) -> usize {
        match self.view {
            ActorView::Privileged => self.env.critic_obs_dim(),
            ActorView::Proprioceptive => self.env.obs_dim(),
        }
    }
    fn critic_obs_dim(&self) -> usize {
        self.env.critic_obs_dim()
    }
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    fn reset(&mut self) -> Observations {
        let view = self.view;
        let out = self.env.reset();
        Observations {
            obs: actor_obs(view, out).to_vec(),
            critic_obs: out.critic_obs.clone(),
        }
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        self.try_step(actions)
            .unwrap_or_else(|e| panic!("stage 1 step failed: {e}"))
    }
    fn try_step(&mut self, actions: &[f32]) -> Result<StepResult, String> {
        let view = self.view;
        let out = self.env.try_step(actions).map_err(|e| e.to_string())?;
        Ok(step_result(out, actor_obs(view, out)))
    }
    fn reward_term_names(&self) -> Vec<String> {
        EPISODE_REWARD_NAMES
            .iter()
            .chain(&EPISODE_STAT_NAMES)
            .map(|n| n.to_string())
            .collect()
    }
    fn save_state(&self) -> Option<Vec<u8>> {
        Some(self.env.save_state())
    }
    /// The sagittal-plane mirror of the actor's observation (the privileged frame for the
    /// teacher, the stacked proprioceptive history for the student) and of the joint actions.
    fn mirror(&self) -> Result<Mirror, String> {
        let cfg = self.env.config();
        let (terms, history) = match self.view {
            ActorView::Privileged => (&cfg.obs.critic, 1),
            ActorView::Proprioceptive => (&cfg.obs.actor, cfg.obs.history),
        };
        let model = self.env.model();
        let obs = obs_mirror(
            terms,
            history,
            model,
            cfg.commands.interface,
            self.env.perturbed_bodies(),
        )
        .map_err(|e| e.to_string())?;
        let action = action_mirror(model).map_err(|e| e.to_string())?;
        Ok(Mirror {
            obs: SignedMap {
                src: obs.src,
                sign: obs.sign,
            },
            action: SignedMap {
                src: action.src,
                sign: action.sign,
            },
        })
    }
    /// A snapshot taken under other env settings (a run resumed with a changed config) is not
    /// loaded: the environments restart, and the run says so.
    fn load_state(&mut self, state: &[u8]) -> std::result::Result<(), String> {
        match self.env.load_state(state) {
            Ok(true) => Ok(()),
            Ok(false) => {
                eprintln!(
                    "stage1: the env settings differ from the checkpoint's (or another version \
                     wrote its environment state), so the environments restart (weights, \
                     optimiser and normaliser resume; the run is not an exact continuation)"
                );
                Ok(())
            }
            Err(e) => Err(e.to_string()),
        }
    }
}

/// What the trainer's actor sees.
pub enum HlView {
    /// HL observation + privileged observation + true force (actor and critic).
    Teacher,
    /// The deployable HL observation, with the force head's estimate appended if there is one
    /// (the critic keeps the teacher's view).
    Student(Option<DeterministicPolicy>),
}

/// [`HierEnv`] seen through `ceer_learn::VecEnv`.
pub struct HierVecEnv {
    /// The hierarchy.
    pub env: HierEnv,
    view: HlView,
}

/// Per row: the HL observation, the privileged observation and the force input.
pub fn teacher_obs(out: &HierStep, n: usize) -> Vec<f32> {
    let (o, p, f) = (
        out.obs.len() / n,
        out.privileged.len() / n,
        out.force.len() / n,
    );
    let mut v = Vec::with_capacity(n * (o + p + f));
    for e in 0..n {
        v.extend_from_slice(&out.obs[e * o..(e + 1) * o]);
        v.extend_from_slice(&out.privileged[e * p..(e + 1) * p]);
        v.extend_from_slice(&out.force[e * f..(e + 1) * f]);
    }
    v
}

/// Per row: the HL observation followed by `extra` (`[n, k]`).
pub fn with_estimate(obs: &[f32], extra: &[f32], n: usize) -> Vec<f32> {
    let (o, k) = (obs.len() / n, extra.len() / n);
    let mut v = Vec::with_capacity(n * (o + k));
    for e in 0..n {
        v.extend_from_slice(&obs[e * o..(e + 1) * o]);
        v.extend_from_slice(&extra[e * k..(e + 1) * k]);
    }
    v
}

impl HierVecEnv {
    /// The adapter with actor view `view`.
    pub fn new(env: HierEnv, view: HlView) -> Self {
        Self { env, view }
    }

    fn observations(&mut self) -> Observations {
        let n = self.env.num_envs();
        let out = self.env.last();
        let critic = teacher_obs(out, n);
        let obs = match &mut self.view {
            HlView::Teacher => critic.clone(),
            HlView::Student(None) => out.obs.clone(),
            HlView::Student(Some(head)) => {
                let est = head
                    .act(&out.obs)
                    .expect("the force head's width was checked against the HL observation");
                with_estimate(&out.obs, &est, n)
            }
        };
        Observations {
            obs,
            critic_obs: critic,
        }
    }

    /// Index range of the true force inside the teacher (critic) observation.
    pub fn force_indices(&self) -> Vec<usize> {
        let start = self.env.obs_dim() + self.env.privileged_dim();
        (start..start + self.env.force_dim()).collect()
    }
}

impl VecEnv for HierVecEnv {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }
    fn obs_dim(&self) -> usize {
        match &self.view {
            HlView::Teacher => self.critic_obs_dim(),
            HlView::Student(None) => self.env.obs_dim(),
            HlView::Student(Some(_)) => self.env.obs_dim() + self.env.force_dim(),
        }
    }
    fn critic_obs_dim(&self) -> usize {
        self.env.obs_dim() + self.env.privileged_dim() + self.env.force_dim()
    }
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    fn reset(&mut self) -> Observations {
        self.env.reset();
        self.observations()
    }
    fn step(&mut self, actions: &[f32]) -> StepResult {
        self.try_step(actions)
            .unwrap_or_else(|e| panic!("stage 2 hierarchy step failed: {e}"))
    }
    fn try_step(&mut self, actions: &[f32]) -> Result<StepResult, String> {
        self.env.step(actions).map_err(|e| e.to_string())?;
        let obs = self.observations();
        let out = self.env.last();
        Ok(StepResult {
            obs,
            rewards: out.rewards.clone(),
            terminated: out.terminated.clone(),
            truncated: out.truncated.clone(),
            episodes: out
                .episodes
                .iter()
                .map(|e| EpisodeInfo {
                    env: e.env,
                    ret: e.ret,
                    length: e.length,
                    end: e.end.name(),
                    reward_terms: e.reward_terms.clone(),
                })
                .collect(),
        })
    }
    fn reward_term_names(&self) -> Vec<String> {
        self.env
            .reward_names()
            .iter()
            .map(|n| n.to_string())
            .collect()
    }
}
