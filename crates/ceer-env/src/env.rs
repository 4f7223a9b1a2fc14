//! `G1Env`: N batched G1 environments with the EE–root command interface.
//!
//! # Contract
//! - `num_envs()`, `obs_dim()` (actor: the configured terms, stacked over `history` policy steps,
//!   oldest first), `critic_obs_dim()` (privileged terms of the current step) and `action_dim()`
//!   (= number of joints) are fixed at construction.
//! - `reset()` resets every environment and returns the first observations.
//! - `step(actions)` takes `[num_envs, action_dim]` actions (joint targets relative to the default
//!   pose, in units of `action_scale` rad), applies the optional delay and low-pass filter, runs
//!   `decimation` physics substeps (4 × 5 ms = one 50 Hz policy step), advances commands and
//!   perturbations, and returns observations, rewards, `terminated` (falls, non-finite state: no
//!   bootstrapping) kept apart from `truncated` (time-outs), and the episodes that ended. Ended
//!   environments are reset in the same call (only they change) and their returned observations
//!   are those of their new first state.

use std::sync::Arc;

use ceer_sim::batch::{self, Data, State};
use ceer_sim::g1;
use ceer_sim::model::{BaseKind, Model};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::standing_base_height;
use ceer_sim::step::StepConfig;
use ceer_sim::{BackendError, CpuBackend, StepBackend};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::commands::{CommandConfig, CommandGenerator, Interface, Nominal};
use crate::perturbation::{PerturbationScheduler, TrainingPerturbationConfig};
use crate::randomize::{EnvParams, RandomizeConfig, randomize_env};
use crate::terms::{
    EnvView, ObsTerm, RewardConfig, TermInputs, TerminationConfig, reward_terms, terminated,
};

/// Observation configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObsConfig {
    /// Actor terms (proprioception + command).
    pub actor: Vec<ObsTerm>,
    /// Critic / teacher terms (may be privileged).
    pub critic: Vec<ObsTerm>,
    /// Number of policy steps stacked in the actor observation.
    pub history: usize,
    /// Uniform noise half-width per actor term, `(term, scale)`; others are noise-free.
    pub noise: Vec<(ObsTerm, f64)>,
}

impl Default for ObsConfig {
    fn default() -> Self {
        use ObsTerm::*;
        Self {
            actor: vec![
                BaseAngVel,
                ProjectedGravity,
                JointPos,
                JointVel,
                PrevActions,
                Command,
            ],
            critic: vec![
                BaseAngVel,
                ProjectedGravity,
                JointPos,
                JointVel,
                PrevActions,
                Command,
                BaseLinVel,
                ExternalForces,
                Friction,
                Payload,
                FootContacts,
                HandPos,
            ],
            history: 1,
            noise: vec![
                (BaseAngVel, 0.2),
                (ProjectedGravity, 0.05),
                (JointPos, 0.01),
                (JointVel, 1.5),
            ],
        }
    }
}

/// Everything that defines a G1 environment batch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Number of environments.
    pub num_envs: usize,
    /// Seed of every random stream.
    pub seed: u64,
    /// Physics settings.
    pub physics: StepConfig,
    /// Physics substeps per policy step.
    pub decimation: usize,
    /// Action → joint target scale (rad per unit action).
    pub action_scale: f64,
    /// Low-pass filter factor on actions (1 = none): `a ← α a + (1 − α) a_prev`.
    pub action_filter: f64,
    /// PD gains scale relative to the standing gains (`g1::stand_gains`).
    pub gain_scale: f64,
    /// Command generators.
    pub commands: CommandConfig,
    /// Observations.
    pub obs: ObsConfig,
    /// Rewards.
    pub rewards: RewardConfig,
    /// Terminations.
    pub terminations: TerminationConfig,
    /// Domain randomisation.
    pub randomize: RandomizeConfig,
    /// Apply the training force perturbations.
    pub perturb: bool,
    /// The training force scheduler (its links are also the privileged force observation's).
    pub perturbation: TrainingPerturbationConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 64,
            seed: 0,
            physics: StepConfig::default(),
            decimation: 4,
            action_scale: 0.25,
            action_filter: 1.0,
            gain_scale: 1.0,
            commands: CommandConfig::default(),
            obs: ObsConfig::default(),
            rewards: RewardConfig::default(),
            terminations: TerminationConfig::default(),
            randomize: RandomizeConfig::default(),
            perturb: true,
            perturbation: TrainingPerturbationConfig::default(),
        }
    }
}

/// Errors building an environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The robot model failed to load.
    #[error(transparent)]
    Model(#[from] ceer_sim::ModelError),
    /// A link or frame named in the config does not exist.
    #[error("unknown link '{0}' in the environment config")]
    UnknownLink(String),
    /// A config value is out of range.
    #[error("invalid environment config: {0}")]
    Invalid(String),
    /// The physics backend failed.
    #[error(transparent)]
    Backend(#[from] BackendError),
}

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Environment index.
    pub env: usize,
    /// Undiscounted return.
    pub ret: f64,
    /// Length in policy steps.
    pub length: usize,
    /// Whether it ended by a fall (else a time-out).
    pub fell: bool,
    /// Per-episode sum of each reward term, ordered as
    /// [`crate::terms::EPISODE_REWARD_NAMES`] (they add up to `ret`); empty for environments
    /// without named terms.
    pub reward_terms: Vec<f64>,
}

/// Outputs of one policy step, row-major `[num_envs, dim]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EnvStep {
    /// Actor observations.
    pub obs: Vec<f32>,
    /// Critic observations.
    pub critic_obs: Vec<f32>,
    /// Rewards (per policy step, already multiplied by the policy dt).
    pub rewards: Vec<f32>,
    /// Falls / non-finite states.
    pub terminated: Vec<bool>,
    /// Time-outs.
    pub truncated: Vec<bool>,
    /// Episodes that ended in this step.
    pub episodes: Vec<Episode>,
}

/// Per-environment bookkeeping.
#[derive(Clone, Debug)]
struct EnvSlot {
    params: EnvParams,
    steps: usize,
    ret: f64,
    /// Per-episode reward-term sums, ordered as [`crate::terms::EPISODE_REWARD_NAMES`].
    term_sums: [f64; crate::terms::EPISODE_REWARD_NAMES.len()],
    rng: SplitMix64,
    foot_prev: [[f64; 3]; 2],
}

/// N batched G1 environments.
pub struct G1Env {
    /// Settings.
    pub cfg: EnvConfig,
    /// The shared model.
    pub model: Arc<Model>,
    /// Simulator state.
    pub state: State,
    /// Simulator data.
    pub data: Data,
    /// Command generators.
    pub commands: CommandGenerator,
    /// Training force perturbations.
    pub perturbations: PerturbationScheduler,
    default_q: Vec<f64>,
    gains: Vec<(f64, f64)>,
    hand_frames: [usize; 2],
    foot_frames: [usize; 2],
    foot_candidates: [Vec<usize>; 2],
    perturbed_bodies: Vec<usize>,
    slots: Vec<EnvSlot>,
    /// Current action per env (after filter), `[num_envs, nj]`.
    action: Vec<f32>,
    prev_action: Vec<f32>,
    prev_prev_action: Vec<f32>,
    /// Delay line of past actions, `[max_delay + 1][num_envs * nj]`.
    delay_line: Vec<Vec<f32>>,
    history: Vec<f32>,
    frame_dim: usize,
    critic_dim: usize,
    out: EnvStep,
    /// Runs the physics substeps (the CPU unless [`G1Env::set_backend`] chose another).
    backend: Box<dyn StepBackend>,
}

fn frame(model: &Model, name: &str) -> Result<usize, EnvError> {
    model
        .frame_index(name)
        .ok_or_else(|| EnvError::UnknownLink(name.to_string()))
}

impl G1Env {
    /// Builds the batch with the built-in G1.
    pub fn new(cfg: EnvConfig) -> Result<Self, EnvError> {
        if cfg.num_envs == 0 || cfg.decimation == 0 || cfg.obs.history == 0 {
            return Err(EnvError::Invalid(
                "num_envs, decimation and obs.history must be ≥ 1".into(),
            ));
        }
        let mut model = g1::load(BaseKind::Floating)?;
        model.rebuild_params();
        let model = Arc::new(model);
        let state = State::new(&model, cfg.num_envs);
        let mut data = Data::new(&model, &state);
        data.payload_body = Some(frame(&model, "torso_link").map(|f| model.frames[f].body)?);
        let hand_frames = [
            frame(&model, g1::HAND_FRAMES[0])?,
            frame(&model, g1::HAND_FRAMES[1])?,
        ];
        let foot_frames = [
            frame(&model, g1::FOOT_FRAMES[0])?,
            frame(&model, g1::FOOT_FRAMES[1])?,
        ];
        let foot_candidates = foot_frames.map(|f| {
            let body = model.frames[f].body;
            data.candidates
                .iter()
                .enumerate()
                .filter(|(_, c)| c.body == body)
                .map(|(i, _)| i)
                .collect()
        });
        let scheduler =
            PerturbationScheduler::new(&model, &cfg.perturbation, cfg.num_envs, cfg.seed)
                .map_err(|e| EnvError::Invalid(format!("perturbation: {e}")))?;
        let perturbed_bodies = scheduler.links().iter().map(|l| l.body).collect::<Vec<_>>();
        let default_q = g1::stand_pose(&model);
        let gains = g1::stand_gains(&model)
            .iter()
            .map(|(p, d)| (p * cfg.gain_scale, d * cfg.gain_scale))
            .collect();
        let nominal = nominal_targets(&model, &default_q, hand_frames, foot_frames);
        let commands = CommandGenerator::new(cfg.commands.clone(), nominal, cfg.num_envs, cfg.seed);
        let n_pert = perturbed_bodies.len();
        let iface = cfg.commands.interface;
        let frame_dim: usize = cfg
            .obs
            .actor
            .iter()
            .map(|t| t.dim(&model, iface, n_pert))
            .sum();
        let critic_dim: usize = cfg
            .obs
            .critic
            .iter()
            .map(|t| t.dim(&model, iface, n_pert))
            .sum();
        let n = cfg.num_envs;
        let nj = model.n_joints();
        let max_delay = cfg.randomize.action_delay[1];
        let slots = (0..n)
            .map(|e| EnvSlot {
                params: EnvParams {
                    friction: 1.0,
                    payload: [0.0; 4],
                    kp_scale: vec![1.0; nj],
                    kd_scale: vec![1.0; nj],
                    joint_offset: vec![0.0; nj],
                    action_delay: 0,
                },
                steps: 0,
                ret: 0.0,
                term_sums: [0.0; crate::terms::EPISODE_REWARD_NAMES.len()],
                rng: SplitMix64::new(
                    cfg.seed.wrapping_add(0x9E37_79B9)
                        ^ (e as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
                ),
                foot_prev: [[0.0; 3]; 2],
            })
            .collect();
        Ok(Self {
            history: vec![0.0; n * frame_dim * cfg.obs.history],
            out: EnvStep {
                obs: vec![0.0; n * frame_dim * cfg.obs.history],
                critic_obs: vec![0.0; n * critic_dim],
                rewards: vec![0.0; n],
                terminated: vec![false; n],
                truncated: vec![false; n],
                episodes: Vec::new(),
            },
            cfg,
            state,
            data,
            commands,
            perturbations: scheduler,
            default_q,
            gains,
            hand_frames,
            foot_frames,
            foot_candidates,
            perturbed_bodies,
            slots,
            action: vec![0.0; n * nj],
            prev_action: vec![0.0; n * nj],
            prev_prev_action: vec![0.0; n * nj],
            delay_line: vec![vec![0.0; n * nj]; max_delay + 1],
            frame_dim,
            critic_dim,
            model,
            backend: Box::new(CpuBackend),
        })
    }

    /// Runs the physics substeps on `backend` from now on (e.g. the wgpu backend of `ceer-gpu`).
    pub fn set_backend(&mut self, backend: Box<dyn StepBackend>) {
        self.backend = backend;
    }

    /// Name of the physics backend.
    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    /// Only the physics of one policy step (`decimation` substeps on the backend, inputs as
    /// they are): the bare-simulator reference of the throughput benchmark.
    pub fn step_physics(&mut self) -> Result<(), EnvError> {
        self.backend.step(
            &self.model,
            &self.cfg.physics,
            &mut self.state,
            &mut self.data,
            self.cfg.decimation,
        )?;
        Ok(())
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.cfg.num_envs
    }
    /// Actor observation width.
    pub fn obs_dim(&self) -> usize {
        self.frame_dim * self.cfg.obs.history
    }
    /// Critic observation width.
    pub fn critic_obs_dim(&self) -> usize {
        self.critic_dim
    }
    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.model.n_joints()
    }
    /// Policy step (s).
    pub fn policy_dt(&self) -> f64 {
        self.cfg.physics.dt * self.cfg.decimation as f64
    }
    /// Sets the force curriculum scale in `[0, 1]`.
    pub fn set_curriculum_scale(&mut self, scale: f64) {
        self.perturbations.set_curriculum_scale(scale);
    }
    /// Bodies whose external forces the privileged observation reports.
    pub fn perturbed_bodies(&self) -> &[usize] {
        &self.perturbed_bodies
    }

    /// Resets every environment.
    pub fn reset(&mut self) -> &EnvStep {
        for e in 0..self.num_envs() {
            self.reset_env(e);
        }
        let all: Vec<usize> = (0..self.num_envs()).collect();
        self.perturbations.reset_envs(&all, &mut self.data);
        batch::kinematics(&self.model, &self.state, &mut self.data);
        self.init_feet_and_history(None);
        self.compute_observations();
        &self.out
    }

    /// Puts environment `e` back at the default pose with fresh randomisation and commands.
    fn reset_env(&mut self, e: usize) {
        let model = &self.model;
        let nj = model.n_joints();
        let slot = &mut self.slots[e];
        slot.params = randomize_env(&self.cfg.randomize, &mut slot.rng, &mut self.data, e, nj);
        slot.steps = 0;
        slot.ret = 0.0;
        slot.term_sums = [0.0; crate::terms::EPISODE_REWARD_NAMES.len()];
        let z0 = standing_base_height(model, &self.default_q);
        let st = &mut self.state;
        for c in 0..3 {
            let i = st.at(c, e);
            st.base_pos[i] = if c == 2 { z0 as f32 } else { 0.0 };
            st.base_lin_vel_body[i] = 0.0;
            st.base_ang_vel_body[i] = 0.0;
        }
        for c in 0..4 {
            let i = st.at(c, e);
            st.base_quat[i] = if c == 0 { 1.0 } else { 0.0 };
        }
        for j in 0..nj {
            let i = st.at(j, e);
            st.q[i] = self.default_q[j] as f32;
            st.qd[i] = 0.0;
            self.data.q_target[i] = (self.default_q[j] + slot.params.joint_offset[j]) as f32;
            self.data.kp[i] = (self.gains[j].0 * slot.params.kp_scale[j]) as f32;
            self.data.kd[i] = (self.gains[j].1 * slot.params.kd_scale[j]) as f32;
            self.data.tau[i] = 0.0;
        }
        self.data.nonfinite[e] = false;
        for buf in [
            &mut self.action,
            &mut self.prev_action,
            &mut self.prev_prev_action,
        ] {
            buf[e * nj..(e + 1) * nj].fill(0.0);
        }
        for line in &mut self.delay_line {
            line[e * nj..(e + 1) * nj].fill(0.0);
        }
        for b in 0..model.n_bodies() {
            self.data.set_external_force(e, b, [0.0; 3], [0.0; 3]);
        }
        self.commands.reset(e);
    }

    /// After resets: foot positions for slip, and a history filled with the first frame.
    fn init_feet_and_history(&mut self, only: Option<&[bool]>) {
        let n = self.num_envs();
        for e in 0..n {
            if only.is_some_and(|m| !m[e]) {
                continue;
            }
            let v = EnvView {
                model: &self.model,
                state: &self.state,
                data: &self.data,
                env: e,
            };
            self.slots[e].foot_prev = self.foot_frames.map(|f| v.frame_pos_world(f));
            let fd = self.frame_dim;
            let h = self.cfg.obs.history;
            let mut frame_buf = vec![0.0; fd];
            self.actor_frame(e, &mut frame_buf);
            for k in 0..h {
                self.history[(e * h + k) * fd..(e * h + k + 1) * fd].copy_from_slice(&frame_buf);
            }
        }
    }

    fn term_inputs<'a>(&'a self, e: usize, foot_speed_sq: [f64; 2]) -> TermInputs<'a> {
        let nj = self.model.n_joints();
        let p = &self.slots[e].params;
        TermInputs {
            command: self.commands.command(e),
            interface: self.cfg.commands.interface,
            default_q: &self.default_q,
            prev_action: &self.prev_action[e * nj..(e + 1) * nj],
            prev_prev_action: &self.prev_prev_action[e * nj..(e + 1) * nj],
            hand_frames: self.hand_frames,
            foot_frames: self.foot_frames,
            perturbed_bodies: &self.perturbed_bodies,
            friction: p.friction,
            payload: p.payload,
            foot_speed_sq,
            foot_candidates: [&self.foot_candidates[0], &self.foot_candidates[1]],
        }
    }

    /// One actor observation frame of env `e` (with noise).
    fn actor_frame(&self, e: usize, out: &mut [f32]) {
        let v = EnvView {
            model: &self.model,
            state: &self.state,
            data: &self.data,
            env: e,
        };
        let t = self.term_inputs(e, [0.0; 2]);
        let n_pert = self.perturbed_bodies.len();
        let iface = self.cfg.commands.interface;
        let mut k = 0;
        // Noise from a stream derived from (seed, env, step) keeps envs independent of threads.
        let mut rng = SplitMix64::new(
            self.cfg.seed
                ^ ((e as u64) << 32)
                ^ (self.slots[e].steps as u64).wrapping_mul(0x2545_F491_4F6C_DD1D),
        );
        for term in &self.cfg.obs.actor {
            let d = term.dim(&self.model, iface, n_pert);
            term.write(&v, &t, &mut out[k..k + d]);
            if let Some((_, scale)) = self.cfg.obs.noise.iter().find(|(n, _)| n == term) {
                for x in &mut out[k..k + d] {
                    *x += rng.range(-scale, *scale) as f32;
                }
            }
            k += d;
        }
    }

    fn compute_observations(&mut self) {
        let n = self.num_envs();
        let (fd, h, cd) = (self.frame_dim, self.cfg.obs.history, self.critic_dim);
        let mut frames = vec![0.0f32; n * fd];
        let mut critic = std::mem::take(&mut self.out.critic_obs);
        {
            let this = &*self;
            frames
                .par_chunks_mut(fd)
                .zip(critic.par_chunks_mut(cd))
                .enumerate()
                .for_each(|(e, (f, c))| {
                    this.actor_frame(e, f);
                    let v = EnvView {
                        model: &this.model,
                        state: &this.state,
                        data: &this.data,
                        env: e,
                    };
                    let t = this.term_inputs(e, [0.0; 2]);
                    let mut k = 0;
                    for term in &this.cfg.obs.critic {
                        let d = term.dim(
                            &this.model,
                            this.cfg.commands.interface,
                            this.perturbed_bodies.len(),
                        );
                        term.write(&v, &t, &mut c[k..k + d]);
                        k += d;
                    }
                });
        }
        self.out.critic_obs = critic;
        // Shift the history (oldest first) and append the new frame.
        for e in 0..n {
            let hist = &mut self.history[e * h * fd..(e + 1) * h * fd];
            hist.copy_within(fd.., 0);
            hist[(h - 1) * fd..].copy_from_slice(&frames[e * fd..(e + 1) * fd]);
        }
        self.out.obs.copy_from_slice(&self.history);
    }

    /// Applies actions and advances one policy step.
    ///
    /// # Panics
    /// If the physics backend fails (a lost GPU device); [`G1Env::try_step`] returns that error.
    pub fn step(&mut self, actions: &[f32]) -> &EnvStep {
        match self.try_step(actions) {
            Ok(_) => &self.out,
            Err(e) => panic!("{e}"),
        }
    }

    /// [`G1Env::step`], with a backend failure returned instead of a panic.
    pub fn try_step(&mut self, actions: &[f32]) -> Result<&EnvStep, EnvError> {
        let n = self.num_envs();
        let nj = self.model.n_joints();
        assert_eq!(
            actions.len(),
            n * nj,
            "actions must be [num_envs, n_joints]"
        );
        self.apply_actions(actions);
        if self.cfg.perturb {
            self.perturbations.advance(&mut self.data);
        }
        self.backend.step(
            &self.model,
            &self.cfg.physics,
            &mut self.state,
            &mut self.data,
            self.cfg.decimation,
        )?;
        batch::kinematics(&self.model, &self.state, &mut self.data);
        self.commands.update(self.policy_dt());
        self.compute_rewards_and_dones();
        let done: Vec<bool> = (0..n)
            .map(|e| self.out.terminated[e] || self.out.truncated[e])
            .collect();
        if done.iter().any(|d| *d) {
            let ended: Vec<usize> = (0..n).filter(|&e| done[e]).collect();
            for &e in &ended {
                self.reset_env(e);
            }
            self.perturbations.reset_envs(&ended, &mut self.data);
            batch::kinematics(&self.model, &self.state, &mut self.data);
            self.init_feet_and_history(Some(&done));
        }
        self.compute_observations();
        Ok(&self.out)
    }

    fn apply_actions(&mut self, actions: &[f32]) {
        let nj = self.model.n_joints();
        let alpha = self.cfg.action_filter as f32;
        self.prev_prev_action.copy_from_slice(&self.prev_action);
        self.prev_action.copy_from_slice(&self.action);
        for (i, a) in actions.iter().enumerate() {
            let a = if a.is_finite() { *a } else { 0.0 };
            self.action[i] = alpha * a + (1.0 - alpha) * self.prev_action[i];
        }
        // Delay line: slot 0 is the newest.
        self.delay_line.rotate_right(1);
        self.delay_line[0].copy_from_slice(&self.action);
        let scale = self.cfg.action_scale;
        for e in 0..self.num_envs() {
            let p = &self.slots[e].params;
            let delayed = &self.delay_line[p.action_delay.min(self.delay_line.len() - 1)];
            for j in 0..nj {
                let target =
                    self.default_q[j] + p.joint_offset[j] + scale * delayed[e * nj + j] as f64;
                let joint = &self.model.joints[j];
                self.data.q_target[j * self.data.stride + e] =
                    target.clamp(joint.lower, joint.upper) as f32;
            }
        }
    }

    fn compute_rewards_and_dones(&mut self) {
        let n = self.num_envs();
        let dt = self.policy_dt();
        let episode_steps = (self.cfg.terminations.episode_s / dt).round() as usize;
        self.out.episodes.clear();
        for e in 0..n {
            let v = EnvView {
                model: &self.model,
                state: &self.state,
                data: &self.data,
                env: e,
            };
            let feet = self.foot_frames.map(|f| v.frame_pos_world(f));
            let prev = self.slots[e].foot_prev;
            let speed_sq = std::array::from_fn(|f| {
                ((feet[f][0] - prev[f][0]).powi(2) + (feet[f][1] - prev[f][1]).powi(2)) / (dt * dt)
            });
            let torques = self.pd_torques(e);
            let fell = terminated(&self.cfg.terminations, &v);
            let t = self.term_inputs(e, speed_sq);
            let terms = reward_terms(&self.cfg.rewards, &v, &t, &torques);
            let mut r = terms.iter().sum::<f64>() * dt;
            if fell {
                r += self.cfg.rewards.termination;
            }
            let finite = r.is_finite();
            let termination = self.cfg.rewards.termination;
            let r = if finite { r } else { termination };
            let slot = &mut self.slots[e];
            let (step_terms, extra) = match (finite, fell) {
                (true, true) => (Some(&terms), termination),
                (true, false) => (Some(&terms), 0.0),
                (false, _) => (None, termination),
            };
            crate::terms::add_episode_terms(&mut slot.term_sums, step_terms, dt, extra);
            slot.foot_prev = feet;
            slot.steps += 1;
            slot.ret += r;
            let timeout = !fell && slot.steps >= episode_steps;
            self.out.rewards[e] = r as f32;
            self.out.terminated[e] = fell;
            self.out.truncated[e] = timeout;
            if fell || timeout {
                self.out.episodes.push(Episode {
                    env: e,
                    ret: slot.ret,
                    length: slot.steps,
                    fell,
                    reward_terms: slot.term_sums.to_vec(),
                });
            }
        }
    }

    /// The PD torques the actuators currently produce in env `e` (for the torque penalty).
    fn pd_torques(&self, e: usize) -> Vec<f32> {
        let s = self.state.stride;
        (0..self.model.n_joints())
            .map(|j| {
                let i = j * s + e;
                let tau = self.data.kp[i] * (self.data.q_target[i] - self.state.q[i])
                    - self.data.kd[i] * self.state.qd[i];
                let eff = self.model.joints[j].effort as f32;
                tau.clamp(-eff, eff)
            })
            .collect()
    }
}

/// The default-pose EE targets in the heading frame, from forward kinematics at `q`.
fn nominal_targets(model: &Model, q: &[f64], hands: [usize; 2], feet: [usize; 2]) -> Nominal {
    let mut state = State::new(model, 1);
    let mut data = Data::new(model, &state);
    let z0 = standing_base_height(model, q);
    state.base_pos[2 * state.stride] = z0 as f32;
    for (j, v) in q.iter().enumerate() {
        state.q[j * state.stride] = *v as f32;
    }
    batch::kinematics(model, &state, &mut data);
    let v = EnvView {
        model,
        state: &state,
        data: &data,
        env: 0,
    };
    Nominal {
        hand_quat: hands.map(|f| v.frame_quat_heading(f)),
        hand_pos: hands.map(|f| v.frame_pos_heading(f)),
        foot_pos: feet.map(|f| v.frame_pos_heading(f)),
        height: z0,
    }
}

/// Whether the 3-kp interface is in use (for callers that size networks).
pub fn is_3kp(cfg: &EnvConfig) -> bool {
    cfg.commands.interface == Interface::Kp3
}
