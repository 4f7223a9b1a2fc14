//! The training scheduler of external-force perturbations: random pushes on chosen links with
//! ramp-up / hold / ramp-down / rest phases, and the phase helpers the Stage-2 force schedules
//! share. The evaluation protocol's trials and force profile live with the protocol
//! ([`crate::protocol::eval_trials`], [`crate::protocol::EvalTiming`]).
//!
//! # Training scheduler
//! Every environment has `active_links_per_env` independent *slots*. A slot cycles through four
//! phases whose lengths (policy steps) are drawn per cycle from the configured inclusive ranges:
//!
//! | phase      | force during the phase's `k`-th step (0-based, `n` steps long) |
//! |------------|-----------------------------------------------------------------|
//! | ramp-up    | `(k + 1) / n · F` (full force on the last ramp step)             |
//! | hold       | `F`                                                              |
//! | ramp-down  | `(1 − (k + 1) / n) · F` (zero on the last ramp step)             |
//! | rest       | `0`                                                              |
//!
//! At the start of each cycle the slot draws a link (uniformly among the configured links that no
//! other slot of the environment holds), a direction uniform on the unit sphere (world frame,
//! fixed for the cycle), and a magnitude `U(0, max_force_n)`, replaced by zero with probability
//! `zero_force_prob`. The applied force is `curriculum_scale · profile · magnitude · direction`;
//! the curriculum scale is read at every step, so changing it takes effect at once. The force acts
//! at the link frame's origin (for an end-effector frame such as `left_hand_ee`, the hand point).
//! New schedulers start every slot in a rest phase of random length, so environments are not in
//! step with each other.
//!
//! Each environment has its own ChaCha8 stream (`seed`, stream = environment index), so the forces
//! of an environment depend only on the seed, its index and its own resets, never on the number of
//! threads or on other environments. The whole scheduler is serde-serialisable for resume.

use ceer_sim::Model;
use ceer_sim::batch::Data;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Errors of the perturbation layer.
#[derive(Debug, thiserror::Error)]
pub enum PerturbationError {
    /// A configured link/frame name is not in the model.
    #[error("perturbation link `{0}` is not a frame of the model")]
    UnknownLink(String),
    /// Two configured links are attached to the same body (their forces would overwrite).
    #[error("perturbation links `{0}` and `{1}` are on the same body")]
    SameBody(String, String),
    /// A configuration value is out of range.
    #[error("invalid perturbation config: {0}")]
    InvalidConfig(String),
}

/// An inclusive range of policy steps `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepRange {
    /// Shortest duration (policy steps).
    pub min: u32,
    /// Longest duration (policy steps).
    pub max: u32,
}

impl StepRange {
    /// `[min, max]`.
    pub const fn new(min: u32, max: u32) -> Self {
        Self { min, max }
    }

    /// Checks `least ≤ min ≤ max`; the error names the setting `key`.
    pub fn check(self, key: &str, least: u32) -> Result<(), String> {
        if self.min > self.max || self.min < least {
            return Err(format!(
                "{key} = [{}, {}] (need {least} ≤ min ≤ max)",
                self.min, self.max
            ));
        }
        Ok(())
    }
}

/// Configuration of the training perturbation scheduler (all durations in policy steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingPerturbationConfig {
    /// Frames (URDF link names) that can be pushed; the force acts at the frame origin.
    pub links: Vec<String>,
    /// Largest force magnitude (N); the paper's ablation uses 30, 40, 50 and 60.
    pub max_force_n: f64,
    /// Probability that a cycle carries no force at all.
    pub zero_force_prob: f64,
    /// Ramp-up duration range.
    pub ramp_up_steps: StepRange,
    /// Hold duration range.
    pub hold_steps: StepRange,
    /// Ramp-down duration range.
    pub ramp_down_steps: StepRange,
    /// Rest duration range (also the initial phase of a new or reset environment).
    pub rest_steps: StepRange,
    /// Number of links pushed at the same time per environment.
    pub active_links_per_env: usize,
    /// Initial curriculum scale in `[0, 1]` multiplying every force.
    pub curriculum_scale: f64,
}

impl Default for TrainingPerturbationConfig {
    fn default() -> Self {
        Self {
            links: [
                "torso_link",
                "left_shoulder_roll_link",
                "right_shoulder_roll_link",
                "left_elbow_link",
                "right_elbow_link",
                "left_hand_ee",
                "right_hand_ee",
            ]
            .map(String::from)
            .to_vec(),
            max_force_n: 30.0,
            zero_force_prob: 0.1,
            ramp_up_steps: StepRange::new(25, 100),
            hold_steps: StepRange::new(20, 200),
            ramp_down_steps: StepRange::new(25, 100),
            rest_steps: StepRange::new(20, 200),
            active_links_per_env: 1,
            curriculum_scale: 1.0,
        }
    }
}

impl TrainingPerturbationConfig {
    /// Checks ranges and probabilities.
    pub fn validate(&self) -> Result<(), PerturbationError> {
        let bad = |m: String| Err(PerturbationError::InvalidConfig(m));
        if !(self.max_force_n >= 0.0 && self.max_force_n.is_finite()) {
            return bad(format!("max_force_n = {} must be ≥ 0", self.max_force_n));
        }
        if !(0.0..=1.0).contains(&self.zero_force_prob) {
            return bad(format!(
                "zero_force_prob = {} not in [0, 1]",
                self.zero_force_prob
            ));
        }
        if !(0.0..=1.0).contains(&self.curriculum_scale) {
            return bad(format!(
                "curriculum_scale = {} not in [0, 1]",
                self.curriculum_scale
            ));
        }
        if self.active_links_per_env > self.links.len() {
            return bad(format!(
                "active_links_per_env = {} exceeds the {} links",
                self.active_links_per_env,
                self.links.len()
            ));
        }
        for (name, r, min) in [
            ("ramp_up_steps", self.ramp_up_steps, 1),
            ("hold_steps", self.hold_steps, 0),
            ("ramp_down_steps", self.ramp_down_steps, 1),
            ("rest_steps", self.rest_steps, 0),
        ] {
            if let Err(m) = r.check(name, min) {
                return bad(m);
            }
        }
        Ok(())
    }
}

/// Phase of a perturbation cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Linear ramp from zero to the cycle's force.
    RampUp,
    /// Constant force.
    Hold,
    /// Linear ramp back to zero.
    RampDown,
    /// No force.
    Rest,
}

impl Phase {
    /// The phase after this one.
    pub fn next(self) -> Phase {
        match self {
            Phase::RampUp => Phase::Hold,
            Phase::Hold => Phase::RampDown,
            Phase::RampDown => Phase::Rest,
            Phase::Rest => Phase::RampUp,
        }
    }
}

/// Profile value (fraction of the cycle's force) in step `k` (0-based) of a phase `len` steps long.
pub fn phase_scale(phase: Phase, k: u32, len: u32) -> f64 {
    let ramp = || f64::from(k + 1) / f64::from(len.max(1));
    match phase {
        Phase::RampUp => ramp(),
        Phase::Hold => 1.0,
        Phase::RampDown => 1.0 - ramp(),
        Phase::Rest => 0.0,
    }
}

/// Moves a cycle's clock one policy step on: `step_in_phase` grows, and finished phases give way
/// to the next (zero-length phases are skipped). Returns `true` when the rest has ended and the
/// caller must draw a new cycle (which starts in the ramp-up at step 0); the shared phase logic
/// of every force schedule (this module's, [`crate::ee_force`], [`crate::root`]).
pub fn advance_phase(phase: &mut Phase, step_in_phase: &mut u32, lengths: &[u32; 4]) -> bool {
    *step_in_phase += 1;
    while *step_in_phase >= lengths[*phase as usize] {
        let next = phase.next();
        if next == Phase::RampUp {
            return true;
        }
        *phase = next;
        *step_in_phase = 0;
    }
    false
}

/// Profile value in step `k` of a cycle with phase lengths `[ramp_up, hold, ramp_down, rest]`
/// (zero past the cycle's end): the pure-function form of the scheduler's profile.
pub fn cycle_scale(lengths: [u32; 4], k: u32) -> f64 {
    let mut start = 0;
    let mut phase = Phase::RampUp;
    for len in lengths {
        if k < start + len {
            return phase_scale(phase, k - start, len);
        }
        start += len;
        phase = phase.next();
    }
    0.0
}

/// A link that can be pushed, resolved in the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinkTarget {
    /// Frame name.
    pub name: String,
    /// Body the frame is attached to.
    pub body: usize,
    /// Frame origin in the body frame (m): the application point.
    pub point_body: [f32; 3],
}

impl LinkTarget {
    /// Resolves frame `name` in `model`.
    pub fn resolve(model: &Model, name: &str) -> Result<Self, PerturbationError> {
        let f = model
            .frame_index(name)
            .map(|i| &model.frames[i])
            .ok_or_else(|| PerturbationError::UnknownLink(name.into()))?;
        Ok(Self {
            name: name.into(),
            body: f.body,
            point_body: f.pose.pos.map(|x| x as f32),
        })
    }
}

/// One slot's current cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Slot {
    /// Index into the scheduler's links.
    pub link: usize,
    /// Unit force direction, world frame.
    pub dir_world: [f64; 3],
    /// Force magnitude of this cycle (N), before the curriculum scale.
    pub magnitude_n: f64,
    /// Current phase.
    pub phase: Phase,
    /// Steps already spent in the phase.
    pub step_in_phase: u32,
    /// Lengths of this cycle's phases `[ramp_up, hold, ramp_down, rest]`.
    pub lengths: [u32; 4],
}

impl Slot {
    fn phase_len(&self) -> u32 {
        self.lengths[self.phase as usize]
    }
}

/// The training perturbation scheduler of `n_envs` environments (serialisable for resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerturbationScheduler {
    cfg: TrainingPerturbationConfig,
    n_envs: usize,
    targets: Vec<LinkTarget>,
    /// `[env * active_links_per_env + slot]`.
    slots: Vec<Slot>,
    rngs: Vec<ChaCha8Rng>,
    curriculum_scale: f64,
    /// `[env * n_links + link]`, the forces of the last [`Self::advance`] (N, world frame).
    forces_world: Vec<[f32; 3]>,
}

/// The dynamic state of a [`PerturbationScheduler`]: its slots, random streams, curriculum scale
/// and last forces (the settings come from the environment's config).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SchedulerSnapshot {
    slots: Vec<Slot>,
    rngs: Vec<ChaCha8Rng>,
    curriculum_scale: f64,
    forces_world: Vec<[f32; 3]>,
}

impl PerturbationScheduler {
    /// The scheduler's dynamic state.
    pub fn snapshot(&self) -> SchedulerSnapshot {
        SchedulerSnapshot {
            slots: self.slots.clone(),
            rngs: self.rngs.clone(),
            curriculum_scale: self.curriculum_scale,
            forces_world: self.forces_world.clone(),
        }
    }

    /// Restores a [`SchedulerSnapshot`] taken from a scheduler of the same shape.
    pub fn restore(&mut self, s: SchedulerSnapshot) -> Result<(), String> {
        self.check_fits(&s)?;
        self.slots = s.slots;
        self.rngs = s.rngs;
        self.curriculum_scale = s.curriculum_scale;
        self.forces_world = s.forces_world;
        Ok(())
    }

    /// Whether a [`SchedulerSnapshot`] fits this scheduler (what [`Self::restore`] checks
    /// before it changes anything).
    pub fn check_fits(&self, s: &SchedulerSnapshot) -> Result<(), String> {
        if s.slots.len() != self.slots.len()
            || s.rngs.len() != self.rngs.len()
            || s.forces_world.len() != self.forces_world.len()
        {
            return Err("the perturbation snapshot does not fit this scheduler".into());
        }
        Ok(())
    }

    /// A scheduler for `n_envs` environments of `model`, every slot starting in a random rest.
    pub fn new(
        model: &Model,
        cfg: &TrainingPerturbationConfig,
        n_envs: usize,
        seed: u64,
    ) -> Result<Self, PerturbationError> {
        Self::new_at(model, cfg, n_envs, seed, 0)
    }

    /// [`PerturbationScheduler::new`] for environments `first_env..first_env + n_envs` of a
    /// larger batch (each environment's stream is keyed by its global index).
    pub fn new_at(
        model: &Model,
        cfg: &TrainingPerturbationConfig,
        n_envs: usize,
        seed: u64,
        first_env: usize,
    ) -> Result<Self, PerturbationError> {
        cfg.validate()?;
        let targets = resolve_targets(model, &cfg.links)?;
        let rngs = (first_env..first_env + n_envs)
            .map(|env| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream(env as u64);
                rng
            })
            .collect();
        let k = cfg.active_links_per_env;
        let mut s = Self {
            cfg: cfg.clone(),
            n_envs,
            slots: Vec::with_capacity(n_envs * k),
            rngs,
            curriculum_scale: cfg.curriculum_scale,
            forces_world: vec![[0.0; 3]; n_envs * targets.len()],
            targets,
        };
        for env in 0..n_envs {
            for _ in 0..k {
                let slot = s.initial_slot(env);
                s.slots.push(slot);
            }
        }
        Ok(s)
    }

    /// Number of environments.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// The resolved links, in configuration order.
    pub fn links(&self) -> &[LinkTarget] {
        &self.targets
    }

    /// The configuration.
    pub fn config(&self) -> &TrainingPerturbationConfig {
        &self.cfg
    }

    /// The slots of environment `env`.
    pub fn slots(&self, env: usize) -> &[Slot] {
        let k = self.cfg.active_links_per_env;
        &self.slots[env * k..(env + 1) * k]
    }

    /// The current curriculum scale.
    pub fn curriculum_scale(&self) -> f64 {
        self.curriculum_scale
    }

    /// Sets the curriculum scale (clamped to `[0, 1]`); used from the next [`Self::advance`].
    pub fn set_curriculum_scale(&mut self, scale: f64) {
        self.curriculum_scale = scale.clamp(0.0, 1.0);
    }

    /// Forces of the last [`Self::advance`], world frame (N), `[env * n_links + link]`.
    pub fn forces_world(&self) -> &[[f32; 3]] {
        &self.forces_world
    }

    /// The force on link `link` of environment `env` from the last [`Self::advance`] (N, world).
    pub fn force_world(&self, env: usize, link: usize) -> [f32; 3] {
        self.forces_world[env * self.targets.len() + link]
    }

    /// One policy step: computes every slot's force for this step, writes every configured link's
    /// force of every environment into `data` (zero for links not pushed), then advances the
    /// phases. Returns the forces, `[env * n_links + link]` (N, world frame).
    pub fn advance(&mut self, data: &mut Data) -> &[[f32; 3]] {
        self.forces_world.fill([0.0; 3]);
        let n_links = self.targets.len();
        let k = self.cfg.active_links_per_env;
        for env in 0..self.n_envs {
            for s in env * k..(env + 1) * k {
                let force = self.slot_force(&self.slots[s]);
                let out = &mut self.forces_world[env * n_links + self.slots[s].link];
                *out = std::array::from_fn(|c| out[c] + force[c]);
                self.step_slot(env, s);
            }
            for (l, t) in self.targets.iter().enumerate() {
                data.set_external_force(
                    env,
                    t.body,
                    self.forces_world[env * n_links + l],
                    t.point_body,
                );
            }
        }
        &self.forces_world
    }

    /// Restarts the given environments (after an episode reset): each slot begins a fresh random
    /// rest and their forces are zeroed in `data`.
    pub fn reset_envs(&mut self, envs: &[usize], data: &mut Data) {
        let n_links = self.targets.len();
        let k = self.cfg.active_links_per_env;
        for &env in envs {
            for s in env * k..(env + 1) * k {
                self.slots[s].link = usize::MAX;
            }
            for s in env * k..(env + 1) * k {
                self.slots[s] = self.initial_slot(env);
            }
            for (l, t) in self.targets.iter().enumerate() {
                self.forces_world[env * n_links + l] = [0.0; 3];
                data.set_external_force(env, t.body, [0.0; 3], t.point_body);
            }
        }
    }

    fn slot_force(&self, slot: &Slot) -> [f32; 3] {
        let scale = phase_scale(slot.phase, slot.step_in_phase, slot.phase_len());
        let f = self.curriculum_scale * scale * slot.magnitude_n;
        slot.dir_world.map(|d| (d * f) as f32)
    }

    /// Moves slot `s` of `env` one step on, drawing a new cycle when it re-enters the ramp-up.
    fn step_slot(&mut self, env: usize, s: usize) {
        let slot = &mut self.slots[s];
        if advance_phase(&mut slot.phase, &mut slot.step_in_phase, &slot.lengths) {
            self.slots[s] = self.new_cycle(env, s);
        }
    }

    /// A slot in a random rest (its link is re-drawn when the first cycle starts).
    fn initial_slot(&mut self, env: usize) -> Slot {
        let link = self.free_link(env, usize::MAX);
        let rest = draw(&mut self.rngs[env], self.cfg.rest_steps);
        Slot {
            link,
            dir_world: [0.0; 3],
            magnitude_n: 0.0,
            phase: Phase::Rest,
            step_in_phase: 0,
            lengths: [0, 0, 0, rest.max(1)],
        }
    }

    /// A new cycle for slot `s` of `env`: link, direction, magnitude and phase lengths.
    fn new_cycle(&mut self, env: usize, s: usize) -> Slot {
        let link = self.free_link(env, s);
        let cfg = &self.cfg;
        let rng = &mut self.rngs[env];
        let dir_world = unit_sphere(rng);
        let zero = rng.random::<f64>() < cfg.zero_force_prob;
        let magnitude_n = rng.random::<f64>() * cfg.max_force_n;
        let lengths = [
            draw(rng, cfg.ramp_up_steps),
            draw(rng, cfg.hold_steps),
            draw(rng, cfg.ramp_down_steps),
            draw(rng, cfg.rest_steps),
        ];
        Slot {
            link,
            dir_world,
            magnitude_n: if zero { 0.0 } else { magnitude_n },
            phase: Phase::RampUp,
            step_in_phase: 0,
            lengths,
        }
    }

    /// A link uniformly among those no other slot of `env` holds (`own` = the asking slot).
    fn free_link(&mut self, env: usize, own: usize) -> usize {
        let k = self.cfg.active_links_per_env;
        let taken: Vec<usize> = (env * k..(env + 1) * k)
            .filter(|&s| s != own && s < self.slots.len())
            .map(|s| self.slots[s].link)
            .collect();
        let free: Vec<usize> = (0..self.targets.len())
            .filter(|l| !taken.contains(l))
            .collect();
        free[self.rngs[env].random_range(0..free.len())]
    }
}

fn resolve_targets(model: &Model, links: &[String]) -> Result<Vec<LinkTarget>, PerturbationError> {
    let targets: Vec<LinkTarget> = links
        .iter()
        .map(|n| LinkTarget::resolve(model, n))
        .collect::<Result<_, _>>()?;
    for (i, a) in targets.iter().enumerate() {
        if let Some(b) = targets[..i].iter().find(|b| b.body == a.body) {
            return Err(PerturbationError::SameBody(b.name.clone(), a.name.clone()));
        }
    }
    Ok(targets)
}

fn draw(rng: &mut ChaCha8Rng, r: StepRange) -> u32 {
    rng.random_range(r.min..=r.max)
}

/// A direction uniform on the unit sphere (Archimedes: uniform z and azimuth).
pub fn unit_sphere(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let z = 2.0 * rng.random::<f64>() - 1.0;
    let phi = std::f64::consts::TAU * rng.random::<f64>();
    let r = (1.0 - z * z).max(0.0).sqrt();
    [r * phi.cos(), r * phi.sin(), z]
}
