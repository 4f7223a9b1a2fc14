//! The Stage-2 EE force schedule (spec §1.6; [C] `hl/force/net_pull_ee.yaml`): one hand at a
//! time, a direction uniform on the sphere in the **heading frame**, `|F| ~ U(min, max)` N, no
//! force with probability `zero_force_prob`, and the ramp-up / hold / ramp-down / rest profile of
//! the Stage-1 scheduler ([`crate::perturbation::phase_scale`], the same default phase lengths).
//!
//! Margin-aware sampling (the 100 N/m experts): the magnitude is capped by
//! [`margin_force_cap`] so that `x_nom + F/K` stays inside the hand box shrunk by `scale`; a cap
//! below `min_force_n` redraws the direction, up to `max_direction_draws` times (the last draw
//! keeps its cap, which may be below the minimum).
//!
//! Each environment has its own ChaCha8 stream (seed, stream = env index), so its forces depend
//! only on the seed, its index and its own resets.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::commands::Range3;
use crate::compliance::margin_force_cap;
use crate::perturbation::{Phase, StepRange, advance_phase, phase_scale, unit_sphere};

/// Settings of the EE force schedule (durations in policy steps, forces in N).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EeForceConfig {
    /// Smallest force magnitude of a cycle that carries force (N).
    pub min_force_n: f64,
    /// Largest force magnitude (N).
    pub max_force_n: f64,
    /// Probability that a cycle carries no force.
    pub zero_force_prob: f64,
    /// Ramp-up duration range.
    pub ramp_up_steps: StepRange,
    /// Hold duration range.
    pub hold_steps: StepRange,
    /// Ramp-down duration range.
    pub ramp_down_steps: StepRange,
    /// Rest duration range (also the first phase after a reset).
    pub rest_steps: StepRange,
    /// Margin-aware sampling: `auto` = on for experts with a 100 N/m axis.
    pub margin: MarginMode,
    /// The hand box is shrunk about its centre by this factor for the margin cap.
    pub margin_scale: f64,
    /// Direction draws before the margin cap is accepted below `min_force_n`.
    pub max_direction_draws: usize,
}

impl Default for EeForceConfig {
    fn default() -> Self {
        Self {
            min_force_n: 5.0,
            max_force_n: 30.0,
            zero_force_prob: 0.1,
            ramp_up_steps: StepRange::new(25, 100),
            hold_steps: StepRange::new(20, 200),
            ramp_down_steps: StepRange::new(25, 100),
            rest_steps: StepRange::new(20, 200),
            margin: MarginMode::Auto,
            margin_scale: 0.95,
            max_direction_draws: 32,
        }
    }
}

/// When the margin-aware magnitude cap is used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarginMode {
    /// For experts whose softest axis is 100 N/m or less.
    Auto,
    /// Always.
    On,
    /// Never.
    Off,
}

/// Errors of the force schedule's settings.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("invalid hier.forces: {0}")]
pub struct EeForceError(pub String);

impl EeForceConfig {
    /// Checks ranges and probabilities.
    pub fn validate(&self) -> Result<(), EeForceError> {
        let bad = |m: String| Err(EeForceError(m));
        if !(0.0 <= self.min_force_n
            && self.min_force_n <= self.max_force_n
            && self.max_force_n.is_finite())
        {
            return bad(format!(
                "need 0 ≤ min_force_n ({}) ≤ max_force_n ({})",
                self.min_force_n, self.max_force_n
            ));
        }
        if !(0.0..=1.0).contains(&self.zero_force_prob) {
            return bad(format!(
                "zero_force_prob = {} not in [0, 1]",
                self.zero_force_prob
            ));
        }
        if !(self.margin_scale > 0.0 && self.margin_scale <= 1.0) {
            return bad(format!(
                "margin_scale = {} not in (0, 1]",
                self.margin_scale
            ));
        }
        for (name, r, min) in [
            ("ramp_up_steps", self.ramp_up_steps, 1),
            ("hold_steps", self.hold_steps, 0),
            ("ramp_down_steps", self.ramp_down_steps, 1),
            ("rest_steps", self.rest_steps, 1),
        ] {
            if let Err(m) = r.check(name, min) {
                return bad(m);
            }
        }
        Ok(())
    }
}

/// The margin cap's inputs: the target stiffness and both hands' boxes (heading frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MarginSampling {
    /// Target stiffness per axis (N/m).
    pub stiffness_n_per_m: [f64; 3],
    /// Hand boxes `[left, right]` (the right is the left mirrored in y).
    pub hand_box: [Range3; 2],
}

/// The right hand's box: the left's mirrored in y.
pub fn mirrored_hand_boxes(left: Range3) -> [Range3; 2] {
    let right = Range3 {
        lo: [left.lo[0], -left.hi[1], left.lo[2]],
        hi: [left.hi[0], -left.lo[1], left.hi[2]],
    };
    [left, right]
}

/// One environment's current force cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EeForceCycle {
    /// Pushed hand (0 = left, 1 = right).
    pub hand: usize,
    /// Unit direction in the heading frame.
    pub dir_heading: [f64; 3],
    /// Magnitude of the cycle (N; 0 for a zero-force cycle).
    pub magnitude_n: f64,
    /// Current phase.
    pub phase: Phase,
    /// Steps already spent in the phase.
    pub step_in_phase: u32,
    /// Phase lengths `[ramp_up, hold, ramp_down, rest]`.
    pub lengths: [u32; 4],
}

impl EeForceCycle {
    /// The force of the current step on each hand (N, heading frame; the other hand zero).
    pub fn force_heading(&self) -> [[f64; 3]; 2] {
        let len = self.lengths[self.phase as usize];
        let f = phase_scale(self.phase, self.step_in_phase, len) * self.magnitude_n;
        let mut out = [[0.0; 3]; 2];
        out[self.hand] = self.dir_heading.map(|d| d * f);
        out
    }
}

/// The schedule of `n_envs` environments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EeForceSchedule {
    cfg: EeForceConfig,
    margin: Option<MarginSampling>,
    cycles: Vec<EeForceCycle>,
    rngs: Vec<ChaCha8Rng>,
}

impl EeForceSchedule {
    /// A schedule whose environments all start in a random rest; `margin` enables the cap.
    pub fn new(
        cfg: &EeForceConfig,
        margin: Option<MarginSampling>,
        n_envs: usize,
        seed: u64,
    ) -> Result<Self, EeForceError> {
        Self::new_at(cfg, margin, n_envs, seed, 0)
    }

    /// [`Self::new`] for the environments `first_env .. first_env + n_envs` of a larger batch
    /// (one rank's slice of a data-parallel run): environment `e` here draws the stream of
    /// global environment `first_env + e`, so the forces do not depend on how the batch is split.
    pub fn new_at(
        cfg: &EeForceConfig,
        margin: Option<MarginSampling>,
        n_envs: usize,
        seed: u64,
        first_env: usize,
    ) -> Result<Self, EeForceError> {
        cfg.validate()?;
        let rngs = (0..n_envs)
            .map(|e| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0EE0_F0C3);
                rng.set_stream((first_env + e) as u64);
                rng
            })
            .collect();
        let mut s = Self {
            cfg: cfg.clone(),
            margin,
            cycles: Vec::with_capacity(n_envs),
            rngs,
        };
        for e in 0..n_envs {
            let c = s.rest_cycle(e);
            s.cycles.push(c);
        }
        Ok(s)
    }

    /// The configuration.
    pub fn config(&self) -> &EeForceConfig {
        &self.cfg
    }

    /// Whether margin-aware sampling is on.
    pub fn margin(&self) -> Option<&MarginSampling> {
        self.margin.as_ref()
    }

    /// Environment `e`'s current cycle.
    pub fn cycle(&self, e: usize) -> &EeForceCycle {
        &self.cycles[e]
    }

    /// Restarts environment `e` in a random rest (after an episode reset).
    pub fn reset_env(&mut self, e: usize) {
        self.cycles[e] = self.rest_cycle(e);
    }

    /// The force of this step on env `e`'s hands (N, heading frame), then one step on; a new
    /// cycle starts (sampled about the nominal hand positions `x_nom_heading`) when the rest ends.
    pub fn advance(&mut self, e: usize, x_nom_heading: [[f64; 3]; 2]) -> [[f64; 3]; 2] {
        let force = self.cycles[e].force_heading();
        let c = &mut self.cycles[e];
        if advance_phase(&mut c.phase, &mut c.step_in_phase, &c.lengths) {
            self.cycles[e] = self.new_cycle(e, x_nom_heading);
        }
        force
    }

    fn rest_cycle(&mut self, e: usize) -> EeForceCycle {
        let rest = draw(&mut self.rngs[e], self.cfg.rest_steps).max(1);
        EeForceCycle {
            hand: 0,
            dir_heading: [0.0; 3],
            magnitude_n: 0.0,
            phase: Phase::Rest,
            step_in_phase: 0,
            lengths: [0, 0, 0, rest],
        }
    }

    /// A new cycle: hand, direction, magnitude (capped by the margin) and phase lengths.
    pub fn new_cycle(&mut self, e: usize, x_nom_heading: [[f64; 3]; 2]) -> EeForceCycle {
        let cfg = &self.cfg;
        let rng = &mut self.rngs[e];
        let hand = usize::from(rng.random::<bool>());
        let zero = rng.random::<f64>() < cfg.zero_force_prob;
        let mut magnitude_n =
            cfg.min_force_n + rng.random::<f64>() * (cfg.max_force_n - cfg.min_force_n);
        let mut dir_heading = unit_sphere(rng);
        if let Some(m) = &self.margin {
            let b = &m.hand_box[hand];
            let cap_of = |d: [f64; 3]| {
                margin_force_cap(
                    x_nom_heading[hand],
                    d,
                    m.stiffness_n_per_m,
                    b.lo,
                    b.hi,
                    cfg.margin_scale,
                )
            };
            let mut cap = cap_of(dir_heading);
            let mut draws = 1;
            while cap < cfg.min_force_n && draws < cfg.max_direction_draws {
                dir_heading = unit_sphere(rng);
                cap = cap_of(dir_heading);
                draws += 1;
            }
            magnitude_n = magnitude_n.min(cap);
        }
        let lengths = [
            draw(rng, cfg.ramp_up_steps),
            draw(rng, cfg.hold_steps),
            draw(rng, cfg.ramp_down_steps),
            draw(rng, cfg.rest_steps),
        ];
        EeForceCycle {
            hand,
            dir_heading,
            magnitude_n: if zero { 0.0 } else { magnitude_n },
            phase: Phase::RampUp,
            step_in_phase: 0,
            lengths,
        }
    }
}

/// A duration uniform in the inclusive range `r` (policy steps).
pub fn draw(rng: &mut ChaCha8Rng, r: StepRange) -> u32 {
    rng.random_range(r.min..=r.max)
}
