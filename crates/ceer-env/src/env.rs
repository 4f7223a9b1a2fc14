//! `G1Env`: N batched G1 environments with the EE–root command interface.
//!
//! # Contract
//! - `num_envs()`, `obs_dim()` (actor: the configured terms, stacked over `history` policy steps,
//!   oldest first), `critic_obs_dim()` (privileged terms of the current step) and `action_dim()`
//!   (= number of joints) are fixed at construction.
//! - `reset()` resets every environment and returns the first observations.
//! - `step(actions)` takes `[num_envs, action_dim]` actions and maps them to joint targets
//!   (the *action map*): an exponential filter `ā_k = α a_k + (1 − α) ā_{k−1}` (α per episode),
//!   then `q* = clamp(q_default + offset + s_j · ā_k)` with the per-joint scales `s_j` of the
//!   actuation (`assets/g1/g1_29dof.pd.toml` for the deployed G1); the new targets reach the
//!   actuators `action_delay` physics substeps into the step (the earlier substeps still use the
//!   previous targets). It runs `decimation` physics substeps (4 × 5 ms = one 50 Hz policy step),
//!   advances commands, the gait clock and
//!   perturbations, and returns observations, rewards, `terminated` (falls, non-finite state: no
//!   bootstrapping) kept apart from `truncated` (time-outs), and the episodes that ended. Ended
//!   environments are reset in the same call (only they change) and their returned observations
//!   are those of their new first state, unless [`G1Env::set_auto_reset`] turned that off
//!   (evaluation).

use std::sync::Arc;

use ceer_sim::batch::{self, Data, DataSnapshot, State};
use ceer_sim::g1;
use ceer_sim::model::{BaseKind, Model};
use ceer_sim::rng::SplitMix64;
use ceer_sim::scenario::standing_base_height;
use ceer_sim::step::StepConfig;
use ceer_sim::{BackendError, CpuBackend, StepBackend};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::commands::{
    Command, CommandConfig, CommandGenerator, CommandSnapshot, HandTargets, Nominal,
};
use crate::perturbation::{PerturbationScheduler, SchedulerSnapshot, TrainingPerturbationConfig};
use crate::randomize::{EnvParams, RandomizeConfig, randomize_env};
use crate::reach::{ARM_DOF, ArmIk, ArmQ, ArmWorkspace, HandFk, ReachError, arm_joint_indices};
use crate::residual::CommandResidual;
use crate::terms::{
    ArmReference, EnvView, GaitClock, GaitConfig, LEG_REFERENCE_JOINTS, ObsTerm, RewardConfig,
    TermInputs, TerminationConfig, advance_heading_reference, advance_root_reference,
    mean_hand_error_m, reward_terms, root_error_sq, terminated,
};

/// Which PD gains and action scales drive the joints.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuationKind {
    /// The deployed G1's gains (kp = armature·ω², kd = 2ζ·armature·ω, ω = 2π·10 rad/s, ζ = 2)
    /// and per-joint action scales, from `assets/g1/g1_29dof.pd.toml`.
    #[default]
    Deployed,
    /// The project's first stand gains (`g1::stand_gains`), uniform action scale 1.
    Stand,
}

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
    /// Diagnostic ablation: these terms are written as zeros in the actor and critic frames
    /// (their width stays), so an evaluation can show what a trained policy does without them.
    /// Empty in training.
    pub zeroed: Vec<ObsTerm>,
    /// Diagnostic: lets `actor` hold the privileged terms a real G1 cannot measure
    /// (`root_pos_error`, `root_heading_error`, `arm_reference`), e.g. to distil a student on
    /// exactly the teacher's inputs and so tell a distillation fault from missing information.
    /// Never set in a deployable configuration.
    pub privileged_actor_diagnostic: bool,
    /// The critic frame's terms that are also noisy actor terms carry the actor's newest
    /// frame's noisy values instead of clean ones. A teacher acts on the critic observation:
    /// with this it learns to act on the measurements its student will see, and during
    /// distillation it labels the student's states from the very same noisy values.
    pub critic_noise: bool,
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
            zeroed: Vec::new(),
            privileged_actor_diagnostic: false,
            critic_noise: false,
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
    /// The global index of this batch's first environment: every per-environment random stream
    /// is keyed by `first_env + e`, so a data-parallel run's rank slices hold the same
    /// environments as one batch of all of them (0 outside such a run). Set by the run, never
    /// by a config file (not serialised).
    #[serde(skip)]
    pub first_env: usize,
    /// Physics settings.
    pub physics: StepConfig,
    /// Physics substeps per policy step.
    pub decimation: usize,
    /// PD gains and per-joint action scales.
    pub actuation: ActuationKind,
    /// Multiplier on the actuation's per-joint action scales (rad per unit action).
    pub action_scale: f64,
    /// Nominal action filter factor α (1 = none): `ā ← α a + (1 − α) ā_prev`; training draws it
    /// per episode from `randomize.action_filter`.
    pub action_filter: f64,
    /// Multiplier on the actuation's PD gains.
    pub gain_scale: f64,
    /// Arm feed-forward from the hand command: each arm joint's target becomes
    /// `q_ik + s·a` instead of `q_default + s·a`, where `q_ik` is the inverse kinematics of the
    /// sent hand poses ([`crate::reach::ArmIk`], warm-started each step). The policy then
    /// learns the corrections (gravity, balance, resisting force), not the whole inverse
    /// kinematics; `q_ik` is a function of the command alone, so a deployed controller computes
    /// it the same way.
    pub arm_feedforward: bool,
    /// Gravity compensation of the arm feed-forward (needs `arm_feedforward`): each arm joint's
    /// target gets `+ τ_g(q_ik) / kp_nominal`, the static torque that holds the arm at `q_ik`
    /// against gravity ([`ArmIk::gravity_torques`]: pelvis upright, waist at its default pose)
    /// over the joint's nominal kp. On the deployed G1's soft arm gains (kp 14.3 N·m/rad at the
    /// shoulders) an arm held forward sags by about 0.25 rad without it, which the policy would
    /// otherwise have to learn to cancel. Like `q_ik`, a function of the command alone.
    #[serde(default)]
    pub arm_gravity_comp: bool,
    /// Leg feed-forward from the gait clock: while a velocity command is active, each leg's hip
    /// pitch, knee and ankle pitch targets get the swing flexion of
    /// [`GaitClock::leg_reference_offsets`] (zero in stance and while standing), so the open-loop
    /// stepping rhythm comes with the action map and the policy learns to balance and steer it.
    /// A function of the command and time alone (the gait clock), so deployable.
    pub leg_feedforward: bool,
    /// Extra multiplier on the arm joints' action scales (with the feed-forward the policy's arm
    /// output is a correction, which needs less range than a whole arm posture).
    pub arm_action_scale: f64,
    /// The gait clock and its rewards.
    pub gait: GaitConfig,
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
            first_env: 0,
            physics: StepConfig::default(),
            decimation: 4,
            actuation: ActuationKind::Deployed,
            action_scale: 1.0,
            action_filter: 0.9,
            arm_feedforward: false,
            arm_gravity_comp: false,
            leg_feedforward: false,
            arm_action_scale: 1.0,
            gain_scale: 1.0,
            gait: GaitConfig::default(),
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
    /// Reachable hand targets could not be sampled.
    #[error("commands.hand_targets = \"reachable\": {0}")]
    Reach(#[from] ReachError),
}

/// Why an episode ended (the first that applies, in the order listed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// The state became non-finite.
    NonFinite,
    /// A fall: the pelvis too low or too tilted.
    Fall,
    /// The hand-tracking termination (`terminations.hand_error_m`).
    HandLost,
    /// The root-tracking termination (`terminations.root_error_m`).
    RootLost,
    /// The episode's time ran out.
    TimeOut,
}

impl EpisodeEnd {
    /// Every cause, in the order of precedence.
    pub const ALL: [EpisodeEnd; 5] = [
        Self::NonFinite,
        Self::Fall,
        Self::HandLost,
        Self::RootLost,
        Self::TimeOut,
    ];

    /// The cause's name in logs and metrics (`fall`, `root_lost`, …).
    pub fn name(self) -> &'static str {
        match self {
            Self::NonFinite => "non_finite",
            Self::Fall => "fall",
            Self::HandLost => "hand_lost",
            Self::RootLost => "root_lost",
            Self::TimeOut => "time_out",
        }
    }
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
    /// Why it ended.
    pub end: EpisodeEnd,
    /// Per-episode sum of each reward term, ordered as
    /// [`crate::terms::EPISODE_REWARD_NAMES`] (they add up to `ret`); empty for environments
    /// without named terms.
    pub reward_terms: Vec<f64>,
    /// Share of the episode's policy steps in which the left and the right foot carried load
    /// ([`crate::terms::EPISODE_STAT_NAMES`]); `None` where it is not tracked (cart-pole, the
    /// Stage-2 hierarchy).
    pub foot_loaded_fraction: Option<[f64; 2]>,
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

/// [`G1Env::save_state`]'s snapshot.
#[derive(Serialize, Deserialize)]
struct EnvSnapshot {
    config: EnvConfig,
    state: State,
    data: DataSnapshot,
    slots: Vec<EnvSlot>,
    filtered_action: Vec<f32>,
    last_action: Vec<f32>,
    last_last_action: Vec<f32>,
    residuals: Vec<CommandResidual>,
    sent_commands: Vec<Command>,
    target_pending: Vec<f32>,
    history: Vec<f32>,
    arm_ff_q: Option<Vec<ArmQ>>,
    commands: CommandSnapshot,
    perturbations: SchedulerSnapshot,
    auto_reset: bool,
}

/// Per-environment bookkeeping.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct EnvSlot {
    params: EnvParams,
    steps: usize,
    ret: f64,
    /// Per-episode reward-term sums, ordered as [`crate::terms::EPISODE_REWARD_NAMES`].
    term_sums: [f64; crate::terms::EPISODE_REWARD_NAMES.len()],
    rng: SplitMix64,
    foot_prev: [[f64; 3]; 2],
    gait: GaitClock,
    /// Consecutive policy steps with the mean hand error above `terminations.hand_error_m`.
    hand_error_steps: usize,
    /// The root position reference (world xy, m; `rewards.root_pos`).
    root_ref_xy: [f64; 2],
    /// The heading reference (world yaw, rad; `commands.heading_leash_rad`).
    #[serde(default)]
    root_ref_heading: f64,
    /// Per foot, the time since it last carried a normal force (s; `rewards.feet_air_time`).
    #[serde(default)]
    foot_air_s: [f64; 2],
    /// Per foot, the policy steps of this episode in which it carried load
    /// ([`crate::terms::EPISODE_STAT_NAMES`]).
    #[serde(default)]
    foot_loaded_steps: [usize; 2],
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
    action_scale: Vec<f64>,
    foot_z_stand: f64,
    hand_frames: [usize; 2],
    foot_frames: [usize; 2],
    foot_candidates: [Vec<usize>; 2],
    perturbed_bodies: Vec<usize>,
    slots: Vec<EnvSlot>,
    /// The filter's state ā_k per env, `[num_envs, nj]`.
    filtered_action: Vec<f32>,
    /// The raw action last sent, a_k, `[num_envs, nj]` (the `PrevActions` term).
    last_action: Vec<f32>,
    /// The raw action before it, a_{k−1} (the action-rate penalty).
    last_last_action: Vec<f32>,
    /// The high-level residual on each env's command (zero unless a Stage-2 policy sets it).
    residuals: Vec<CommandResidual>,
    /// The command each env's observation and rewards use: the generator's plus the residual.
    sent_commands: Vec<Command>,
    /// The new action's joint targets, in the simulator's layout `[nj * stride]`, until they
    /// reach the actuators after the env's delay.
    target_pending: Vec<f32>,
    /// Env-major scratch of the action map's new targets (`[num_envs, n_joints]`).
    target_scratch: Vec<f32>,
    /// Whether ended environments are reset inside `step` (training); off for evaluation.
    auto_reset: bool,
    history: Vec<f32>,
    frame_dim: usize,
    critic_dim: usize,
    out: EnvStep,
    /// Runs the physics substeps (the CPU unless [`G1Env::set_backend`] chose another).
    backend: Box<dyn StepBackend>,
    /// Reachable hand targets: the kinematics that turn arm references into hand commands.
    hand_fk: Option<HandFk>,
    /// Arm feed-forward: the IK and each env's current solution.
    arm_ff: Option<ArmFeedforward>,
    /// Model indices of the waist joints (the `waist_joint_pos` reward).
    waist_joints: Vec<usize>,
    /// The gait reference joints of each leg ([`LEG_REFERENCE_JOINTS`]; left, right).
    leg_joints: [[usize; 6]; 2],
    /// Hip-to-ankle distance at the default pose (m).
    leg_length_m: f64,
}

/// The arm feed-forward state ([`EnvConfig::arm_feedforward`]).
struct ArmFeedforward {
    ik: ArmIk,
    joints: [[usize; ARM_DOF]; 2],
    default: ArmQ,
    /// Each env's IK solution for its sent hand command.
    q: Vec<ArmQ>,
    /// Nominal kp of each arm joint (N·m/rad), when gravity compensation is on.
    gravity_kp: Option<ArmQ>,
    /// Each env's gravity-compensation offset `τ_g(q) / kp` (rad; zeros when off).
    gravity_dq: Vec<ArmQ>,
}

impl ArmFeedforward {
    /// Env `e`'s feed-forward arm targets: the IK solution plus the gravity offset (rad).
    fn targets(&self, e: usize) -> ArmQ {
        std::array::from_fn(|h| std::array::from_fn(|k| self.q[e][h][k] + self.gravity_dq[e][h][k]))
    }

    /// Recomputes env `e`'s gravity offset from its IK solution.
    fn update_gravity(&mut self, e: usize) {
        let Some(kp) = &self.gravity_kp else { return };
        for h in 0..2 {
            let tau = self.ik.gravity_torques(h, &self.q[e][h]);
            self.gravity_dq[e][h] = std::array::from_fn(|k| tau[k] / kp[h][k]);
        }
    }
}

/// The gait reference joints of each leg (left, right; [`LEG_REFERENCE_JOINTS`]).
fn leg_joint_indices(model: &Model) -> Result<[[usize; 6]; 2], EnvError> {
    let joint = |name: String| {
        model.joint_index(&name).ok_or(EnvError::Invalid(format!(
            "the model has no joint '{name}'"
        )))
    };
    let mut out = [[0; 6]; 2];
    for (f, side) in ["left", "right"].into_iter().enumerate() {
        for (k, part) in LEG_REFERENCE_JOINTS.into_iter().enumerate() {
            out[f][k] = joint(format!("{side}_{part}"))?;
        }
    }
    Ok(out)
}

fn frame(model: &Model, name: &str) -> Result<usize, EnvError> {
    model
        .frame_index(name)
        .ok_or_else(|| EnvError::UnknownLink(name.to_string()))
}

impl G1Env {
    /// Builds the batch with the built-in G1.
    pub fn new(cfg: EnvConfig) -> Result<Self, EnvError> {
        cfg.validate()
            .map_err(|e| EnvError::Invalid(e.to_string()))?;
        let mut model = g1::load(BaseKind::Floating)?;
        model.rebuild_params();
        let model = Arc::new(model);
        let state = State::new(&model, cfg.num_envs);
        let mut data = Data::new(&model, &state);
        let torso = frame(&model, "torso_link").map(|f| model.frames[f].body)?;
        data.payload_body = Some(torso);
        // The randomised centres of mass: the pelvis (the root body) and the torso.
        data.com_shift_bodies = [Some(0), Some(torso)];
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
        let scheduler = PerturbationScheduler::new_at(
            &model,
            &cfg.perturbation,
            cfg.num_envs,
            cfg.seed,
            cfg.first_env,
        )
        .map_err(|e| EnvError::Invalid(format!("perturbation: {e}")))?;
        let perturbed_bodies = scheduler.links().iter().map(|l| l.body).collect::<Vec<_>>();
        let default_q = g1::stand_pose(&model);
        let actuation = match cfg.actuation {
            ActuationKind::Deployed => g1::deployed_actuation(&model)?,
            ActuationKind::Stand => g1::stand_actuation(&model),
        };
        let gains: Vec<(f64, f64)> = actuation
            .kp
            .iter()
            .zip(&actuation.kd)
            .map(|(p, d)| (p * cfg.gain_scale, d * cfg.gain_scale))
            .collect();
        let waist_joints: Vec<usize> = ["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"]
            .iter()
            .filter_map(|name| model.joint_index(name))
            .collect();
        let arm_joints = arm_joint_indices(&model)?;
        let leg_joints = leg_joint_indices(&model)?;
        let leg_length_m = hip_to_ankle_m(&model, &default_q)?;
        let action_scale = actuation
            .action_scale
            .iter()
            .enumerate()
            .map(|(j, s)| {
                let arm = if arm_joints.iter().flatten().any(|&a| a == j) {
                    cfg.arm_action_scale
                } else {
                    1.0
                };
                s * cfg.action_scale * arm
            })
            .collect();
        let nominal = nominal_targets(&model, &default_q, hand_frames, foot_frames);
        let foot_z_stand = nominal.height + 0.5 * (nominal.foot_pos[0][2] + nominal.foot_pos[1][2]);
        let mut commands = CommandGenerator::new_at(
            cfg.commands.clone(),
            nominal,
            cfg.num_envs,
            cfg.seed,
            cfg.first_env,
        );
        let hand_fk = if cfg.commands.hand_targets == HandTargets::Reachable {
            let ws =
                ArmWorkspace::sample(&model, &default_q, hand_frames, &cfg.commands, cfg.seed)?;
            let fk = HandFk::new(&model, &default_q, hand_frames, ws.joints, cfg.num_envs);
            commands.set_workspace(Arc::new(ws));
            Some(fk)
        } else {
            None
        };
        let sent_commands = (0..cfg.num_envs).map(|e| *commands.command(e)).collect();
        let arm_ff = if cfg.arm_feedforward {
            let joints = arm_joints;
            let default: ArmQ = joints.map(|arm| arm.map(|j| default_q[j]));
            let gravity_kp = cfg
                .arm_gravity_comp
                .then(|| joints.map(|arm| arm.map(|j| gains[j].0)));
            let mut ff = ArmFeedforward {
                ik: ArmIk::new(&model, &default_q, hand_frames, joints),
                joints,
                default,
                q: vec![default; cfg.num_envs],
                gravity_kp,
                gravity_dq: vec![[[0.0; ARM_DOF]; 2]; cfg.num_envs],
            };
            for e in 0..cfg.num_envs {
                ff.update_gravity(e);
            }
            Some(ff)
        } else {
            None
        };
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
        let stride = data.stride;
        let slots = (0..n)
            .map(|e| EnvSlot {
                params: EnvParams {
                    friction: 1.0,
                    payload: [0.0; 4],
                    kp_scale: vec![1.0; nj],
                    kd_scale: vec![1.0; nj],
                    joint_offset: vec![0.0; nj],
                    action_delay: 0,
                    action_filter: None,
                    com_shift: [[0.0; 3]; ceer_sim::batch::MAX_COM_SHIFTS],
                },
                steps: 0,
                ret: 0.0,
                term_sums: [0.0; crate::terms::EPISODE_REWARD_NAMES.len()],
                rng: SplitMix64::new(
                    cfg.seed.wrapping_add(0x9E37_79B9)
                        ^ ((cfg.first_env + e) as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
                ),
                foot_prev: [[0.0; 3]; 2],
                foot_air_s: [0.0; 2],
                foot_loaded_steps: [0; 2],
                gait: GaitClock::default(),
                hand_error_steps: 0,
                root_ref_xy: [0.0; 2],
                root_ref_heading: 0.0,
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
            action_scale,
            foot_z_stand,
            hand_frames,
            foot_frames,
            foot_candidates,
            perturbed_bodies,
            slots,
            filtered_action: vec![0.0; n * nj],
            last_action: vec![0.0; n * nj],
            last_last_action: vec![0.0; n * nj],
            target_pending: vec![0.0; nj * stride],
            target_scratch: Vec::new(),
            residuals: vec![CommandResidual::default(); n],
            sent_commands,
            auto_reset: true,
            frame_dim,
            critic_dim,
            hand_fk,
            arm_ff,
            waist_joints,
            leg_joints,
            leg_length_m,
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
    /// Default joint positions (rad, model order): the initial pose and the zero action.
    pub fn default_pose(&self) -> &[f64] {
        &self.default_q
    }
    /// The robot model (joint names, limits, frames).
    pub fn model(&self) -> &Model {
        &self.model
    }
    /// The configuration the batch was built from.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }
    /// Nominal PD gains `(kp, kd)` per joint (N·m/rad, N·m·s/rad, model order), after
    /// `gain_scale` and before per-episode randomisation.
    pub fn gains(&self) -> &[(f64, f64)] {
        &self.gains
    }
    /// Joint-target offset per unit (filtered) action (rad, model order), after `action_scale`.
    pub fn action_scales(&self) -> &[f64] {
        &self.action_scale
    }
    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.model.n_joints()
    }
    /// Policy step (s).
    pub fn policy_dt(&self) -> f64 {
        self.cfg.physics.dt * self.cfg.decimation as f64
    }
    /// Every piece of this batch's state that a step reads and a fresh [`G1Env::new`] +
    /// [`G1Env::reset`] would not rebuild identically: simulator state and persistent data,
    /// per-env randomisation, counters and random streams, commands, perturbation schedules,
    /// action filters and buffers, observation history, and the arm IK's warm starts; with the
    /// env config it was taken under. JSON (floats round-trip exactly). With
    /// [`G1Env::load_state`] a run resumes exactly on the CPU backend.
    pub fn save_state(&self) -> Vec<u8> {
        // One copy of the buffers per checkpoint, small beside the serialisation itself.
        let snapshot = EnvSnapshot {
            config: self.cfg.clone(),
            state: self.state.clone(),
            data: self.data.snapshot(),
            slots: self.slots.clone(),
            filtered_action: self.filtered_action.clone(),
            last_action: self.last_action.clone(),
            last_last_action: self.last_last_action.clone(),
            residuals: self.residuals.clone(),
            sent_commands: self.sent_commands.clone(),
            target_pending: self.target_pending.clone(),
            history: self.history.clone(),
            arm_ff_q: self.arm_ff.as_ref().map(|ff| ff.q.clone()),
            commands: self.commands.snapshot(),
            perturbations: self.perturbations.snapshot(),
            auto_reset: self.auto_reset,
        };
        serde_json::to_vec(&snapshot).expect("the env state serialises")
    }

    /// Restores a [`G1Env::save_state`] snapshot. `Ok(false)` (nothing changed) when the
    /// snapshot was taken under a different env config: a run resumed with changed settings
    /// restarts its environments. An error when the bytes are not a snapshot or do not fit
    /// this batch (nothing changed either).
    pub fn load_state(&mut self, bytes: &[u8]) -> Result<bool, EnvError> {
        let bad = |m: String| EnvError::Invalid(format!("environment snapshot: {m}"));
        // A snapshot this version cannot decode was written by another version of the
        // environment (the checkpoint's checksum already ruled out corruption): like one of
        // other settings, it is not loaded and the environments restart.
        let Ok(s) = serde_json::from_slice::<EnvSnapshot>(bytes) else {
            return Ok(false);
        };
        if s.config != self.cfg {
            return Ok(false);
        }
        let fits = s.state.n_envs == self.state.n_envs
            && s.state.stride == self.state.stride
            && s.state.n_joints == self.state.n_joints
            && s.slots.len() == self.slots.len()
            && s.history.len() == self.history.len()
            && s.target_pending.len() == self.target_pending.len()
            && s.filtered_action.len() == self.filtered_action.len()
            && s.arm_ff_q.as_ref().map(Vec::len) == self.arm_ff.as_ref().map(|ff| ff.q.len());
        if !fits {
            return Err(bad("its shapes do not fit this batch".into()));
        }
        // Every part is checked before any is restored, so a snapshot that does not fit
        // changes nothing.
        self.data.check_fits(&s.data).map_err(bad)?;
        self.commands.check_fits(&s.commands).map_err(bad)?;
        self.perturbations
            .check_fits(&s.perturbations)
            .map_err(bad)?;
        self.data
            .restore(&s.data)
            .expect("the data snapshot was checked");
        self.commands
            .restore(s.commands)
            .expect("the command snapshot was checked");
        self.perturbations
            .restore(s.perturbations)
            .expect("the perturbation snapshot was checked");
        self.state = s.state;
        self.slots = s.slots;
        self.filtered_action = s.filtered_action;
        self.last_action = s.last_action;
        self.last_last_action = s.last_last_action;
        self.residuals = s.residuals;
        self.sent_commands = s.sent_commands;
        self.target_pending = s.target_pending;
        self.history = s.history;
        if let (Some(ff), Some(q)) = (self.arm_ff.as_mut(), s.arm_ff_q) {
            ff.q = q;
            for e in 0..ff.q.len() {
                ff.update_gravity(e);
            }
        }
        self.auto_reset = s.auto_reset;
        // Body poses are recomputed from the state, as after every step.
        batch::kinematics(&self.model, &self.state, &mut self.data);
        Ok(true)
    }

    /// Sets the force curriculum scale in `[0, 1]`.
    pub fn set_curriculum_scale(&mut self, scale: f64) {
        self.perturbations.set_curriculum_scale(scale);
    }
    /// Bodies whose external forces the privileged observation reports.
    pub fn perturbed_bodies(&self) -> &[usize] {
        &self.perturbed_bodies
    }

    /// The outputs of the last `step`, `reset` or `set_command_residuals`.
    pub fn last_step(&self) -> &EnvStep {
        &self.out
    }

    /// Frame indices of the hands' EE points `[left, right]`.
    pub fn hand_frames(&self) -> [usize; 2] {
        self.hand_frames
    }

    /// The arm feed-forward's IK and its arm joints (left, right), with
    /// [`EnvConfig::arm_feedforward`].
    pub fn arm_ik(&self) -> Option<(&ArmIk, [[usize; ARM_DOF]; 2])> {
        self.arm_ff.as_ref().map(|ff| (&ff.ik, ff.joints))
    }

    /// Env `e`'s arm feed-forward joint positions (the IK of its sent hand command, left then
    /// right), with [`EnvConfig::arm_feedforward`].
    pub fn arm_feedforward_q(&self, e: usize) -> Option<ArmQ> {
        self.arm_ff.as_ref().map(|ff| ff.q[e])
    }

    /// Env `e`'s arm gravity-compensation offsets `τ_g(q_ik) / kp` (rad, `[left, right]`), with
    /// [`EnvConfig::arm_feedforward`] and [`EnvConfig::arm_gravity_comp`].
    pub fn arm_gravity_offset(&self, e: usize) -> Option<ArmQ> {
        self.arm_ff
            .as_ref()
            .filter(|ff| ff.gravity_kp.is_some())
            .map(|ff| ff.gravity_dq[e])
    }

    /// Frame indices of the feet's sole points `[left, right]`.
    pub fn foot_frames(&self) -> [usize; 2] {
        self.foot_frames
    }

    /// Whether foot `f` (0 left, 1 right) of env `e` carries a normal force now.
    pub fn foot_in_contact(&self, e: usize, f: usize) -> bool {
        crate::terms::foot_in_contact(&self.view(e), &self.foot_candidates[f])
    }

    /// The gait clock's phase of env `e` (cycles, 0 while standing).
    pub fn gait_phase(&self, e: usize) -> f64 {
        self.slots[e].gait.phase
    }

    /// The heading reference of env `e` (world yaw, rad; `commands.heading_leash_rad`).
    pub fn heading_reference(&self, e: usize) -> f64 {
        self.slots[e].root_ref_heading
    }

    /// Resets the environments flagged in `done` (one flag per environment) after a step taken
    /// with automatic resets off, and rebuilds their observations (history filled with the new
    /// first frame, critic observation of the new state); the others keep theirs. This is the
    /// reset `step` itself does with automatic resets on, so a caller that first reads the
    /// terminal state (a Stage-2 wrapper computing its own rewards) gets the same observations.
    pub fn reset_ended(&mut self, done: &[bool]) -> Result<&EnvStep, EnvError> {
        if done.len() != self.num_envs() {
            return Err(EnvError::Invalid(format!(
                "{} reset flags for {} environments",
                done.len(),
                self.num_envs()
            )));
        }
        let ended: Vec<usize> = (0..done.len()).filter(|&e| done[e]).collect();
        if ended.is_empty() {
            return Ok(&self.out);
        }
        for &e in &ended {
            self.reset_env(e);
        }
        self.perturbations.reset_envs(&ended, &mut self.data);
        batch::kinematics(&self.model, &self.state, &mut self.data);
        self.init_feet_and_history(Some(done));
        let (fd, h, cd) = (self.frame_dim, self.cfg.obs.history, self.critic_dim);
        let mut critic = std::mem::take(&mut self.out.critic_obs);
        for &e in &ended {
            self.critic_frame(e, &mut critic[e * cd..(e + 1) * cd]);
            let rows = e * h * fd..(e + 1) * h * fd;
            self.out.obs[rows.clone()].copy_from_slice(&self.history[rows]);
        }
        self.out.critic_obs = critic;
        Ok(&self.out)
    }

    /// The generator's (nominal) command of env `e`.
    pub fn nominal_command(&self, e: usize) -> &Command {
        self.commands.command(e)
    }

    /// The command env `e`'s observation and rewards use: nominal plus the residual.
    pub fn sent_command(&self, e: usize) -> &Command {
        &self.sent_commands[e]
    }

    /// Sets each env's command residual for the coming step (a Stage-2 high-level action) and
    /// rebuilds the current observations with it: the newest frame of the actor history and
    /// the critic observation now show `nominal + residual`, so the policy acting next sees
    /// the command it will be tracking. A residual holds until it is set again or its env resets.
    pub fn set_command_residuals(
        &mut self,
        residuals: &[CommandResidual],
    ) -> Result<&EnvStep, EnvError> {
        if residuals.len() != self.num_envs() {
            return Err(EnvError::Invalid(format!(
                "{} command residuals for {} environments",
                residuals.len(),
                self.num_envs()
            )));
        }
        if let Some(e) = residuals.iter().position(|r| !r.is_finite()) {
            return Err(EnvError::Invalid(format!(
                "the command residual of environment {e} is not finite"
            )));
        }
        self.residuals.copy_from_slice(residuals);
        self.refresh_sent_commands();
        self.rebuild_newest_frame();
        Ok(&self.out)
    }

    /// Reachable hand targets: the hand commands are the poses of the current arm references.
    fn hands_from_arm_reference(&mut self) {
        let Some(fk) = self.hand_fk.as_mut() else {
            return;
        };
        if !self.commands.hands_from_arm_reference() {
            return;
        }
        let qs: Vec<_> = (0..self.cfg.num_envs)
            .map(|e| self.commands.arm_reference(e))
            .collect();
        for (e, pose) in fk.poses(&qs).into_iter().enumerate() {
            for (h, p) in pose.iter().enumerate() {
                self.commands.set_hand_pose(e, h, p.pos, p.quat);
            }
        }
    }

    fn refresh_sent_commands(&mut self) {
        for e in 0..self.num_envs() {
            self.sent_commands[e] = self.residuals[e].apply(self.commands.command(e));
        }
        self.update_arm_feedforward();
    }

    /// Arm feed-forward: the IK of every env's sent hand poses, from its last solution.
    fn update_arm_feedforward(&mut self) {
        let Some(ff) = self.arm_ff.as_mut() else {
            return;
        };
        let targets: Vec<[crate::reach::HandPose; 2]> = self
            .sent_commands
            .iter()
            .map(|c| std::array::from_fn(|h| (c.hand_pos[h], c.hand_quat[h])))
            .collect();
        ff.ik.solve(&targets, &mut ff.q);
        for e in 0..targets.len() {
            ff.update_gravity(e);
        }
    }

    /// Recomputes the newest history frame and the critic observation from the current state.
    fn rebuild_newest_frame(&mut self) {
        let (fd, h, cd) = (self.frame_dim, self.cfg.obs.history, self.critic_dim);
        let mut frames = vec![0.0f32; self.num_envs() * fd];
        let mut critic = std::mem::take(&mut self.out.critic_obs);
        {
            // Per-env work only (noise streams are per env), so threads do not change values.
            let this = &*self;
            frames
                .par_chunks_mut(fd)
                .zip(critic.par_chunks_mut(cd))
                .enumerate()
                .for_each(|(e, (f, c))| {
                    this.actor_frame(e, f);
                    this.critic_frame(e, c);
                    this.share_actor_noise(f, c);
                });
        }
        for (e, frame) in frames.chunks(fd).enumerate() {
            let newest = (e * h + h - 1) * fd;
            self.history[newest..newest + fd].copy_from_slice(frame);
        }
        self.out.critic_obs = critic;
        self.out.obs.copy_from_slice(&self.history);
    }

    /// A read-only view of env `e` for the observation, reward and termination terms.
    pub fn view(&self, e: usize) -> EnvView<'_> {
        EnvView {
            model: &self.model,
            state: &self.state,
            data: &self.data,
            env: e,
        }
    }

    /// Writes `term`'s values, or zeros for a term of `obs.zeroed`.
    fn write_term(&self, term: ObsTerm, v: &EnvView<'_>, t: &TermInputs<'_>, out: &mut [f32]) {
        if self.cfg.obs.zeroed.contains(&term) {
            out.fill(0.0);
        } else {
            term.write(v, t, out);
        }
    }

    /// With `obs.critic_noise`, copies the noisy actor terms of one env's newest actor frame
    /// into the same terms of its critic frame (a no-op otherwise).
    fn share_actor_noise(&self, actor: &[f32], critic: &mut [f32]) {
        if !self.cfg.obs.critic_noise {
            return;
        }
        let n_pert = self.perturbed_bodies.len();
        let iface = self.cfg.commands.interface;
        let offsets = |terms: &[ObsTerm]| -> Vec<(ObsTerm, usize, usize)> {
            let mut k = 0;
            terms
                .iter()
                .map(|t| {
                    let d = t.dim(&self.model, iface, n_pert);
                    k += d;
                    (*t, k - d, d)
                })
                .collect()
        };
        let actor_terms = offsets(&self.cfg.obs.actor);
        for (term, at, d) in offsets(&self.cfg.obs.critic) {
            let noisy = self.cfg.obs.noise.iter().any(|(n, _)| *n == term);
            if let Some((_, from, _)) = actor_terms.iter().find(|(t, _, _)| noisy && *t == term) {
                critic[at..at + d].copy_from_slice(&actor[*from..*from + d]);
            }
        }
    }

    /// The critic observation of env `e` (noise-free unless `obs.critic_noise`).
    fn critic_frame(&self, e: usize, out: &mut [f32]) {
        let v = self.view(e);
        let t = self.term_inputs(e, [0.0; 2]);
        let n_pert = self.perturbed_bodies.len();
        let mut k = 0;
        for term in &self.cfg.obs.critic {
            let d = term.dim(&self.model, self.cfg.commands.interface, n_pert);
            self.write_term(*term, &v, &t, &mut out[k..k + d]);
            k += d;
        }
    }

    /// Whether `step` resets the environments whose episode ended (default: on, as in
    /// training). Evaluation turns it off: an ended environment then keeps running from where it
    /// is, `terminated` / `truncated` still report the fall or time-out every step it holds, and
    /// the caller latches them.
    pub fn set_auto_reset(&mut self, on: bool) {
        self.auto_reset = on;
    }

    /// See [`G1Env::set_auto_reset`].
    pub fn auto_reset(&self) -> bool {
        self.auto_reset
    }

    /// Holds the command of every environment fixed (`Some`, one per environment: resets and
    /// updates keep it) or returns them to the random generators (`None`).
    pub fn freeze_commands(&mut self, commands: Option<Vec<Command>>) -> Result<(), EnvError> {
        self.commands
            .freeze(commands)
            .map_err(|e| EnvError::Invalid(format!("frozen commands: {e}")))?;
        self.refresh_sent_commands();
        Ok(())
    }

    /// Holds every environment's command at the nominal standing command (the default pose's
    /// hands, zero velocity, the default height).
    pub fn freeze_commands_at_nominal(&mut self) {
        let nominal = vec![self.commands.nominal.command(); self.num_envs()];
        self.commands
            .freeze(Some(nominal))
            .expect("one nominal command per environment");
        self.refresh_sent_commands();
    }

    /// The raw actions last sent to `step`, `[num_envs, action_dim]` (zeros after a reset): the
    /// `PrevActions` observation term.
    pub fn last_sent_actions(&self) -> &[f32] {
        &self.last_action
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
        slot.hand_error_steps = 0;
        // The base starts above the origin, facing +x (below).
        slot.root_ref_xy = [0.0; 2];
        slot.root_ref_heading = 0.0;
        slot.ret = 0.0;
        slot.term_sums = [0.0; crate::terms::EPISODE_REWARD_NAMES.len()];
        slot.foot_loaded_steps = [0; 2];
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
            &mut self.filtered_action,
            &mut self.last_action,
            &mut self.last_last_action,
        ] {
            buf[e * nj..(e + 1) * nj].fill(0.0);
        }
        for b in 0..model.n_bodies() {
            self.data.set_external_force(e, b, [0.0; 3], [0.0; 3]);
        }
        self.commands.reset(e);
        self.residuals[e] = CommandResidual::default();
        self.sent_commands[e] = *self.commands.command(e);
        if let Some(ff) = self.arm_ff.as_mut() {
            // The nominal command's IK is the default pose.
            ff.q[e] = ff.default;
            ff.update_gravity(e);
        }
        let slot = &mut self.slots[e];
        slot.gait = GaitClock::default();
        slot.gait
            .advance(&self.cfg.gait, &self.sent_commands[e], 0.0);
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
            self.slots[e].foot_air_s = [0.0; 2];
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
        self.term_inputs_with_touchdowns(e, foot_speed_sq, [None; 2])
    }

    fn term_inputs_with_touchdowns<'a>(
        &'a self,
        e: usize,
        foot_speed_sq: [f64; 2],
        touchdown_air_s: [Option<f64>; 2],
    ) -> TermInputs<'a> {
        let nj = self.model.n_joints();
        let p = &self.slots[e].params;
        TermInputs {
            command: &self.sent_commands[e],
            interface: self.cfg.commands.interface,
            default_q: &self.default_q,
            prev_action: &self.last_action[e * nj..(e + 1) * nj],
            prev_prev_action: &self.last_last_action[e * nj..(e + 1) * nj],
            gait: self.slots[e].gait,
            gait_cfg: &self.cfg.gait,
            foot_z_stand: self.foot_z_stand,
            hand_frames: self.hand_frames,
            foot_frames: self.foot_frames,
            perturbed_bodies: &self.perturbed_bodies,
            friction: p.friction,
            payload: p.payload,
            foot_speed_sq,
            touchdown_air_s,
            foot_candidates: [&self.foot_candidates[0], &self.foot_candidates[1]],
            waist_joints: &self.waist_joints,
            leg_joints: &self.leg_joints,
            leg_length_m: self.leg_length_m,
            root_ref_xy: self.slots[e].root_ref_xy,
            root_ref_heading: (self.cfg.commands.heading_leash_rad > 0.0)
                .then_some(self.slots[e].root_ref_heading),
            arm_feedforward_offset: self.arm_ff.as_ref().map(|ff| {
                std::array::from_fn(|h| std::array::from_fn(|k| ff.q[e][h][k] - ff.default[h][k]))
            }),
            arm_reference: self.commands.workspace.as_ref().map(|w| ArmReference {
                joints: &w.joints,
                q: self.commands.arm_reference(e),
            }),
        }
    }

    /// One actor observation frame of env `e` (with noise).
    fn actor_frame(&self, e: usize, out: &mut [f32]) {
        let v = self.view(e);
        let t = self.term_inputs(e, [0.0; 2]);
        let n_pert = self.perturbed_bodies.len();
        let iface = self.cfg.commands.interface;
        let mut k = 0;
        // Noise from a stream derived from (seed, env, step) keeps envs independent of threads.
        let mut rng = SplitMix64::new(
            self.cfg.seed
                ^ (((self.cfg.first_env + e) as u64) << 32)
                ^ (self.slots[e].steps as u64).wrapping_mul(0x2545_F491_4F6C_DD1D),
        );
        for term in &self.cfg.obs.actor {
            let d = term.dim(&self.model, iface, n_pert);
            self.write_term(*term, &v, &t, &mut out[k..k + d]);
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
                    this.critic_frame(e, c);
                    this.share_actor_noise(f, c);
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
        self.step_substeps_with_delay()?;
        batch::kinematics(&self.model, &self.state, &mut self.data);
        let dt = self.policy_dt();
        self.advance_root_references(dt);
        self.commands.update(dt);
        self.hands_from_arm_reference();
        self.refresh_sent_commands();
        for (e, slot) in self.slots.iter_mut().enumerate() {
            slot.gait
                .advance(&self.cfg.gait, &self.sent_commands[e], dt);
        }
        self.compute_rewards_and_dones();
        let done: Vec<bool> = (0..n)
            .map(|e| self.out.terminated[e] || self.out.truncated[e])
            .collect();
        if self.auto_reset && done.iter().any(|d| *d) {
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

    /// Moves each env's root position reference by the velocity command it acted on this step
    /// (and its heading reference by the yaw command, when there is one).
    fn advance_root_references(&mut self, dt: f64) {
        let leash = self.cfg.commands.root_leash_m;
        let heading_leash = self.cfg.commands.heading_leash_rad;
        for e in 0..self.slots.len() {
            let v = EnvView {
                model: &self.model,
                state: &self.state,
                data: &self.data,
                env: e,
            };
            let p = v.base_pos_world();
            let heading = v.heading();
            let slot = &mut self.slots[e];
            let command = &self.sent_commands[e];
            let frame_heading = if heading_leash > 0.0 {
                slot.root_ref_heading = advance_heading_reference(
                    slot.root_ref_heading,
                    heading,
                    command.yaw_rate,
                    dt,
                    heading_leash,
                );
                slot.root_ref_heading
            } else {
                heading
            };
            slot.root_ref_xy = advance_root_reference(
                slot.root_ref_xy,
                [p[0], p[1]],
                frame_heading,
                command.lin_vel,
                dt,
                leash,
            );
        }
    }

    /// The action map: records the raw action, filters it, and writes the joint targets it asks
    /// for into `target_pending` (they reach the actuators in [`Self::step_substeps_with_delay`]).
    fn apply_actions(&mut self, actions: &[f32]) {
        let nj = self.model.n_joints();
        let stride = self.data.stride;
        self.last_last_action.copy_from_slice(&self.last_action);
        // Per env in parallel (each env's filter draw comes from its own stream), into an
        // env-major buffer that is then scattered into the joint-major actuator layout.
        let mut targets = std::mem::take(&mut self.target_scratch);
        targets.resize(self.slots.len() * nj, 0.0);
        {
            let cfg = &self.cfg;
            let model = &self.model;
            let default_q = &self.default_q;
            let arm_ff = self.arm_ff.as_ref();
            let leg_joints = &self.leg_joints;
            let sent_commands = &self.sent_commands;
            let leg_length_m = self.leg_length_m;
            let action_scale = &self.action_scale;
            self.slots
                .par_iter_mut()
                .zip(self.last_action.par_chunks_mut(nj))
                .zip(self.filtered_action.par_chunks_mut(nj))
                .zip(targets.par_chunks_mut(nj))
                .enumerate()
                .for_each(|(e, (((slot, last), filtered), target))| {
                    let nominal = slot.params.action_filter.unwrap_or(cfg.action_filter);
                    let jitter = cfg.randomize.action_filter_jitter;
                    let alpha = if jitter > 0.0 {
                        (nominal + slot.rng.range(-jitter, jitter)).clamp(0.0, 1.0)
                    } else {
                        nominal
                    } as f32;
                    let mut base = default_q.clone();
                    if let Some(ff) = arm_ff {
                        let q_ff = ff.targets(e);
                        for h in 0..2 {
                            for k in 0..ARM_DOF {
                                base[ff.joints[h][k]] = q_ff[h][k];
                            }
                        }
                    }
                    if cfg.leg_feedforward {
                        // The clock the policy observed when it chose this action.
                        for (f, joints) in leg_joints.iter().enumerate() {
                            let offsets = slot.gait.leg_reference(
                                &cfg.gait,
                                f,
                                &sent_commands[e],
                                leg_length_m,
                            );
                            for (&j, d) in joints.iter().zip(offsets) {
                                base[j] += d;
                            }
                        }
                    }
                    let p = &slot.params;
                    for j in 0..nj {
                        let a = actions[e * nj + j];
                        let a = if a.is_finite() { a } else { 0.0 };
                        last[j] = a;
                        let f = alpha * a + (1.0 - alpha) * filtered[j];
                        filtered[j] = f;
                        let t = base[j] + p.joint_offset[j] + action_scale[j] * f as f64;
                        let joint = &model.joints[j];
                        target[j] = t.clamp(joint.lower, joint.upper) as f32;
                    }
                });
        }
        for (e, target) in targets.chunks(nj).enumerate() {
            for (j, t) in target.iter().enumerate() {
                self.target_pending[j * stride + e] = *t;
            }
        }
        self.target_scratch = targets;
    }

    /// Runs the policy step's `decimation` substeps, switching each env's actuators to its new
    /// targets `action_delay` substeps in (a delay equal to `decimation` switches them at the
    /// end, so they act from the next policy step on). Envs with equal delays share one backend
    /// call per segment, so without delays this is a single call.
    fn step_substeps_with_delay(&mut self) -> Result<(), EnvError> {
        let dec = self.cfg.decimation;
        let delays: Vec<usize> = self
            .slots
            .iter()
            .map(|s| s.params.action_delay.min(dec))
            .collect();
        let mut start = 0;
        while start < dec {
            self.switch_targets(&delays, start);
            let end = delays
                .iter()
                .copied()
                .filter(|&d| d > start)
                .min()
                .unwrap_or(dec)
                .min(dec);
            self.backend.step(
                &self.model,
                &self.cfg.physics,
                &mut self.state,
                &mut self.data,
                end - start,
            )?;
            start = end;
        }
        self.switch_targets(&delays, dec);
        Ok(())
    }

    /// Hands the pending targets of the envs whose delay is `substep` to the actuators.
    fn switch_targets(&mut self, delays: &[usize], substep: usize) {
        let stride = self.data.stride;
        for (e, _) in delays.iter().enumerate().filter(|(_, d)| **d == substep) {
            for j in 0..self.model.n_joints() {
                self.data.q_target[j * stride + e] = self.target_pending[j * stride + e];
            }
        }
    }

    /// The per-env reward, termination and episode bookkeeping of a policy step. The terms are
    /// computed for all envs in parallel from the immutable state ([`Self::step_outcome`]);
    /// the slot updates and the ended episodes follow in env order, so the result does not
    /// depend on the thread count.
    fn compute_rewards_and_dones(&mut self) {
        let n = self.num_envs();
        let dt = self.policy_dt();
        let episode_steps = (self.cfg.terminations.episode_s / dt).round() as usize;
        let outcomes: Vec<StepOutcome> = {
            let this = &*self;
            (0..n)
                .into_par_iter()
                .map(|e| this.step_outcome(e, dt))
                .collect()
        };
        self.out.episodes.clear();
        for (e, o) in outcomes.into_iter().enumerate() {
            let lost = hand_tracking_lost(
                &mut self.slots[e],
                &self.cfg.terminations,
                o.hand_error_m,
                dt,
            );
            let mut r = o.terms.iter().sum::<f64>() * dt;
            let ended = o.fell || lost || o.root_lost;
            if ended {
                r += self.cfg.rewards.termination;
            }
            let finite = r.is_finite();
            let termination = self.cfg.rewards.termination;
            let r = if finite { r } else { termination };
            let slot = &mut self.slots[e];
            let (step_terms, extra) = match (finite, ended) {
                (true, true) => (Some(&o.terms), termination),
                (true, false) => (Some(&o.terms), 0.0),
                (false, _) => (None, termination),
            };
            crate::terms::add_episode_terms(&mut slot.term_sums, step_terms, dt, extra);
            slot.foot_prev = o.feet;
            slot.foot_air_s = o.air_next;
            for (loaded, air) in slot.foot_loaded_steps.iter_mut().zip(o.air_next) {
                // In contact now: its air time restarts at 0.
                *loaded += usize::from(air == 0.0);
            }
            slot.steps += 1;
            slot.ret += r;
            let timeout = !ended && slot.steps >= episode_steps;
            self.out.rewards[e] = r as f32;
            self.out.terminated[e] = ended;
            self.out.truncated[e] = timeout;
            if ended || timeout {
                self.out.episodes.push(Episode {
                    env: e,
                    ret: slot.ret,
                    length: slot.steps,
                    fell: o.fell,
                    end: episode_end(self.data.nonfinite[e] || !finite, o.fell, lost, o.root_lost),
                    reward_terms: slot.term_sums.to_vec(),
                    foot_loaded_fraction: Some(
                        slot.foot_loaded_steps.map(|k| k as f64 / slot.steps as f64),
                    ),
                });
            }
        }
    }

    /// What env `e`'s policy step earned and whether it ended, read from the state alone.
    fn step_outcome(&self, e: usize, dt: f64) -> StepOutcome {
        let v = self.view(e);
        let feet = self.foot_frames.map(|f| v.frame_pos_world(f));
        let prev = self.slots[e].foot_prev;
        let speed_sq = std::array::from_fn(|f| {
            ((feet[f][0] - prev[f][0]).powi(2) + (feet[f][1] - prev[f][1]).powi(2)) / (dt * dt)
        });
        let torques = self.pd_torques(e);
        let fell = terminated(&self.cfg.terminations, &v);
        let hand_error_m = mean_hand_error_m(&v, self.hand_frames, &self.sent_commands[e]);
        let root_lost = self.cfg.terminations.root_error_m > 0.0
            && root_error_sq(&v, self.slots[e].root_ref_xy).sqrt()
                > self.cfg.terminations.root_error_m;
        let (touchdowns, air_next) = self.touchdowns(e, dt);
        let t = self.term_inputs_with_touchdowns(e, speed_sq, touchdowns);
        let terms = reward_terms(&self.cfg.rewards, &v, &t, &torques);
        StepOutcome {
            feet,
            terms,
            fell,
            hand_error_m,
            root_lost,
            air_next,
        }
    }

    /// Per foot of env `e` after a policy step of `dt`: its air time if it touched down in this
    /// step (in contact now, not before), and its air time from now on (0 in contact).
    fn touchdowns(&self, e: usize, dt: f64) -> ([Option<f64>; 2], [f64; 2]) {
        let air = self.slots[e].foot_air_s;
        let contact = [0, 1].map(|f| self.foot_in_contact(e, f));
        let touchdown = [0, 1].map(|f| (contact[f] && air[f] > 0.0).then_some(air[f]));
        let next = [0, 1].map(|f| if contact[f] { 0.0 } else { air[f] + dt });
        (touchdown, next)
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

/// The cause of an episode's end from the step's termination tests (a time-out when none fired).
fn episode_end(non_finite: bool, fell: bool, hand_lost: bool, root_lost: bool) -> EpisodeEnd {
    match (non_finite, fell, hand_lost, root_lost) {
        (true, ..) => EpisodeEnd::NonFinite,
        (_, true, ..) => EpisodeEnd::Fall,
        (_, _, true, _) => EpisodeEnd::HandLost,
        (.., true) => EpisodeEnd::RootLost,
        _ => EpisodeEnd::TimeOut,
    }
}

/// Advances a slot's tracking-termination counter by one policy step of `dt` with mean hand
/// error `err_m`; whether the hands have now been off their targets for longer than the grace
/// time (always false with the termination off).
fn hand_tracking_lost(slot: &mut EnvSlot, cfg: &TerminationConfig, err_m: f64, dt: f64) -> bool {
    if cfg.hand_error_m <= 0.0 {
        return false;
    }
    slot.hand_error_steps = if err_m > cfg.hand_error_m {
        slot.hand_error_steps + 1
    } else {
        0
    };
    slot.hand_error_steps as f64 * dt > cfg.hand_error_grace_s
}

/// One env's policy step as [`G1Env::step_outcome`] reads it from the state.
struct StepOutcome {
    /// Foot frame positions (world, m), the next step's slip reference.
    feet: [[f64; 3]; 2],
    /// Weighted reward terms (per second).
    terms: [f64; crate::terms::N_REWARD_TERMS],
    /// Fell (height, tilt) or non-finite.
    fell: bool,
    /// Mean hand position error (m), for the tracking termination.
    hand_error_m: f64,
    /// Farther from the root reference than the termination allows.
    root_lost: bool,
    /// Per-foot air time from now on (s).
    air_next: [f64; 2],
}

/// Reads `read` from the kinematics of one G1 at pose `q`, its base upright above the origin at
/// height `base_z_m`.
fn at_pose<R>(model: &Model, q: &[f64], base_z_m: f64, read: impl FnOnce(&EnvView<'_>) -> R) -> R {
    let mut state = State::new(model, 1);
    let mut data = Data::new(model, &state);
    state.base_pos[2 * state.stride] = base_z_m as f32;
    for (j, v) in q.iter().enumerate() {
        state.q[j * state.stride] = *v as f32;
    }
    batch::kinematics(model, &state, &mut data);
    read(&EnvView {
        model,
        state: &state,
        data: &data,
        env: 0,
    })
}

/// Distance from the left hip pitch joint to the left ankle pitch joint at pose `q` (m).
fn hip_to_ankle_m(model: &Model, q: &[f64]) -> Result<f64, EnvError> {
    let hip = frame(model, "left_hip_pitch_link")?;
    let ankle = frame(model, "left_ankle_pitch_link")?;
    // A distance within the leg: the base height does not matter.
    let (a, b) = at_pose(model, q, 0.0, |v| {
        (v.frame_pos_world(hip), v.frame_pos_world(ankle))
    });
    Ok(crate::geometry::dist(a, b))
}

/// The default-pose EE targets in the heading frame, from forward kinematics at `q`.
fn nominal_targets(model: &Model, q: &[f64], hands: [usize; 2], feet: [usize; 2]) -> Nominal {
    let z0 = standing_base_height(model, q);
    at_pose(model, q, z0, |v| Nominal {
        hand_quat: hands.map(|f| v.frame_quat_heading(f)),
        hand_pos: hands.map(|f| v.frame_pos_heading(f)),
        foot_pos: feet.map(|f| v.frame_pos_heading(f)),
        height: z0,
    })
}
