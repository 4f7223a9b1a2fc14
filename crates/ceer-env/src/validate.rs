//! Range checks of every environment and protocol config field, run when a config is loaded and
//! when an environment is built. Each check names the offending dotted key relative to the
//! config it was called on (`physics.dt`, `randomize.friction`), so that a caller nesting the
//! config under its own key can prefix it ([`FieldError::under`]).

use ceer_sim::step::StepConfig;

use crate::commands::{CommandConfig, HandTargets, Range3};
use crate::env::{EnvConfig, ObsConfig};
use crate::perturbation::{StepRange, TrainingPerturbationConfig};
use crate::protocol::{EvalPerturbationConfig, ProtocolConfig};
use crate::randomize::RandomizeConfig;
use crate::terms::{GaitConfig, ObsTerm, RewardConfig, TerminationConfig};

/// A config value outside its allowed range, named by its dotted key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct FieldError {
    /// Dotted key of the value, relative to the config that was checked.
    pub key: String,
    /// What is wrong with it (the rule and the value).
    pub message: String,
}

impl FieldError {
    /// The same error seen from a config that holds this one under `prefix`.
    pub fn under(mut self, prefix: &str) -> Self {
        self.key = format!("{prefix}.{}", self.key);
        self
    }
}

/// Result of a check.
pub type Check = Result<(), FieldError>;

fn require(ok: bool, key: &str, message: impl Into<String>) -> Check {
    if ok {
        Ok(())
    } else {
        Err(FieldError {
            key: key.to_string(),
            message: message.into(),
        })
    }
}

fn positive(key: &str, value: f64) -> Check {
    require(
        value > 0.0 && value.is_finite(),
        key,
        format!("must be > 0 and finite, got {value}"),
    )
}

fn non_negative(key: &str, value: f64) -> Check {
    require(
        value >= 0.0 && value.is_finite(),
        key,
        format!("must be ≥ 0 and finite, got {value}"),
    )
}

fn finite(key: &str, value: f64) -> Check {
    require(
        value.is_finite(),
        key,
        format!("must be finite, got {value}"),
    )
}

fn at_least_one(key: &str, value: usize) -> Check {
    require(value >= 1, key, format!("must be ≥ 1, got {value}"))
}

fn unit_interval(key: &str, value: f64) -> Check {
    require(
        (0.0..=1.0).contains(&value),
        key,
        format!("must be in [0, 1], got {value}"),
    )
}

/// A range `[lo, hi]` with `lo ≤ hi`, both finite and at least `min`.
fn range(key: &str, r: [f64; 2], min: f64) -> Check {
    require(
        r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= min,
        key,
        format!("must be [lo, hi] with {min} ≤ lo ≤ hi, got {r:?}"),
    )
}

/// A finite range `[lo, hi]` with `lo ≤ hi`.
fn any_range(key: &str, r: [f64; 2]) -> Check {
    range(key, r, f64::NEG_INFINITY)
}

fn box3(key: &str, b: &Range3) -> Check {
    require(
        (0..3).all(|c| b.lo[c].is_finite() && b.hi[c].is_finite() && b.lo[c] <= b.hi[c]),
        key,
        format!(
            "needs lo ≤ hi on every axis, got lo {:?}, hi {:?}",
            b.lo, b.hi
        ),
    )
}

fn steps(key: &str, r: StepRange, min: u32) -> Check {
    require(
        r.min >= min && r.min <= r.max,
        key,
        format!("needs {min} ≤ min ≤ max, got min {}, max {}", r.min, r.max),
    )
}

/// Checks the physics settings; keys are relative to the `StepConfig` table.
pub fn check_physics(p: &StepConfig) -> Check {
    positive("dt", p.dt)?;
    positive("contact_stiffness", p.contact_stiffness)?;
    non_negative("contact_damping", p.contact_damping)?;
    positive("friction_regularization", p.friction_regularization)?;
    at_least_one("solver_iterations", p.solver_iterations)?;
    let norm = p.ground_normal.iter().map(|c| c * c).sum::<f64>().sqrt();
    require(
        (norm - 1.0).abs() < 1e-6,
        "ground_normal",
        format!(
            "must be a unit vector, got {:?} (norm {norm})",
            p.ground_normal
        ),
    )?;
    finite("ground_offset", p.ground_offset)
}

impl EnvConfig {
    /// Checks every field's range (keys relative to `[env]`).
    pub fn validate(&self) -> Check {
        at_least_one("num_envs", self.num_envs)?;
        check_physics(&self.physics).map_err(|e| e.under("physics"))?;
        at_least_one("decimation", self.decimation)?;
        positive("action_scale", self.action_scale)?;
        require(
            self.action_filter > 0.0 && self.action_filter <= 1.0,
            "action_filter",
            format!("must be in (0, 1], got {}", self.action_filter),
        )?;
        positive("gain_scale", self.gain_scale)?;
        positive("arm_action_scale", self.arm_action_scale)?;
        self.gait.validate().map_err(|e| e.under("gait"))?;
        require(
            self.randomize.action_delay[1] <= self.decimation,
            "randomize.action_delay",
            format!(
                "is in physics substeps and must be at most decimation = {}, got {:?}",
                self.decimation, self.randomize.action_delay
            ),
        )?;
        self.commands.validate().map_err(|e| e.under("commands"))?;
        let reachable = self.commands.hand_targets == HandTargets::Reachable;
        require(
            reachable || self.rewards.arm_joint_pos == 0.0,
            "rewards.arm_joint_pos",
            "needs an arm reference: set commands.hand_targets = \"reachable\" or the weight to 0",
        )?;
        require(
            reachable
                || !self
                    .obs
                    .actor
                    .iter()
                    .chain(&self.obs.critic)
                    .any(|t| *t == ObsTerm::ArmReference),
            "obs",
            "the arm_reference term needs commands.hand_targets = \"reachable\"",
        )?;
        require(
            self.obs.privileged_actor_diagnostic
                || !self.obs.actor.contains(&ObsTerm::ArmReference),
            "obs.actor",
            "arm_reference is privileged (a real G1 does not measure it): it belongs in obs.critic",
        )?;
        require(
            self.arm_feedforward
                || !self
                    .obs
                    .actor
                    .iter()
                    .chain(&self.obs.critic)
                    .any(|t| *t == ObsTerm::ArmFeedforward),
            "obs",
            "the arm_feedforward term needs env.arm_feedforward = true",
        )?;
        require(
            self.arm_feedforward || !self.arm_gravity_comp,
            "arm_gravity_comp",
            "the arm gravity compensation offsets the arm feed-forward: it needs env.arm_feedforward = true",
        )?;
        require(
            self.obs.privileged_actor_diagnostic
                || !self.obs.actor.contains(&ObsTerm::RootPosError),
            "obs.actor",
            "root_pos_error is privileged (a real G1 has no odometry for it): it belongs in obs.critic",
        )?;
        require(
            self.obs.privileged_actor_diagnostic
                || !self.obs.actor.contains(&ObsTerm::RootHeadingError),
            "obs.actor",
            "root_heading_error is privileged (a real G1 has no odometry for it): it belongs in obs.critic",
        )?;
        require(
            self.terminations.root_error_m == 0.0
                || self.terminations.root_error_m < self.commands.root_leash_m,
            "terminations.root_error_m",
            format!(
                "must be below commands.root_leash_m ({} m), which bounds the root error, got {}",
                self.commands.root_leash_m, self.terminations.root_error_m
            ),
        )?;
        self.obs.validate().map_err(|e| e.under("obs"))?;
        self.rewards.validate().map_err(|e| e.under("rewards"))?;
        self.terminations
            .validate()
            .map_err(|e| e.under("terminations"))?;
        self.randomize
            .validate()
            .map_err(|e| e.under("randomize"))?;
        require(
            !self.perturb || !self.perturbation.links.is_empty(),
            "perturbation.links",
            "needs at least one link while perturb = true",
        )?;
        self.perturbation
            .check()
            .map_err(|e| e.under("perturbation"))
    }
}

impl CommandConfig {
    /// Checks every field's range (keys relative to `[commands]`).
    pub fn validate(&self) -> Check {
        range("resample_s", self.resample_s, f64::MIN_POSITIVE)?;
        unit_interval("walk_probability", self.walk_probability)?;
        for v in self.max_lin_vel {
            non_negative("max_lin_vel", v)?;
        }
        non_negative("max_yaw_rate", self.max_yaw_rate)?;
        range("height", self.height, f64::MIN_POSITIVE)?;
        box3("left_hand_box", &self.left_hand_box)?;
        non_negative("max_hand_rotation", self.max_hand_rotation)?;
        for v in self.hand_speed {
            non_negative("hand_speed", v)?;
        }
        positive("root_leash_m", self.root_leash_m)?;
        non_negative("heading_leash_rad", self.heading_leash_rad)?;
        box3("left_foot_box", &self.left_foot_box)
    }
}

impl ObsConfig {
    /// Checks every field's range (keys relative to `[obs]`).
    pub fn validate(&self) -> Check {
        require(!self.actor.is_empty(), "actor", "needs at least one term")?;
        require(!self.critic.is_empty(), "critic", "needs at least one term")?;
        at_least_one("history", self.history)?;
        for (term, scale) in &self.noise {
            require(
                *scale >= 0.0 && scale.is_finite(),
                "noise",
                format!("the scale of {term:?} must be ≥ 0 and finite, got {scale}"),
            )?;
        }
        Ok(())
    }
}

impl RewardConfig {
    /// Checks every field's range (keys relative to `[rewards]`): finite weights, positive
    /// kernel widths.
    pub fn validate(&self) -> Check {
        for (key, sigma) in [
            ("hand_pos_sigma", self.hand_pos_sigma),
            ("hand_pos_fine_sigma", self.hand_pos_fine_sigma),
            ("hand_ori_sigma", self.hand_ori_sigma),
            ("root_lin_vel_sigma", self.root_lin_vel_sigma),
            ("yaw_rate_sigma", self.yaw_rate_sigma),
            ("height_sigma", self.height_sigma),
            ("foot_pos_sigma", self.foot_pos_sigma),
            ("arm_joint_pos_sigma", self.arm_joint_pos_sigma),
            ("waist_joint_pos_sigma", self.waist_joint_pos_sigma),
            ("leg_gait_ref_sigma", self.leg_gait_ref_sigma),
            ("root_pos_sigma", self.root_pos_sigma),
            ("foot_height_ref_sigma", self.foot_height_ref_sigma),
            ("feet_air_time_target_s", self.feet_air_time_target_s),
        ] {
            positive(key, sigma)?;
        }
        for (key, weight) in [
            ("hand_pos", self.hand_pos),
            ("hand_pos_fine", self.hand_pos_fine),
            ("hand_ori", self.hand_ori),
            ("root_lin_vel", self.root_lin_vel),
            ("yaw_rate", self.yaw_rate),
            ("height", self.height),
            ("foot_pos", self.foot_pos),
            ("action_rate", self.action_rate),
            ("torques", self.torques),
            ("joint_limits", self.joint_limits),
            ("foot_slip", self.foot_slip),
            ("alive", self.alive),
            ("gait_contact", self.gait_contact),
            ("swing_height", self.swing_height),
            ("lin_vel_z", self.lin_vel_z),
            ("ang_vel_xy", self.ang_vel_xy),
            ("orientation", self.orientation),
            ("joint_vel", self.joint_vel),
            ("termination", self.termination),
            ("arm_joint_pos", self.arm_joint_pos),
            ("waist_joint_pos", self.waist_joint_pos),
            ("leg_gait_ref", self.leg_gait_ref),
            ("root_pos", self.root_pos),
            ("feet_air_time", self.feet_air_time),
            ("foot_height_ref", self.foot_height_ref),
        ] {
            finite(key, weight)?;
        }
        Ok(())
    }
}

impl TerminationConfig {
    /// Checks every field's range (keys relative to `[terminations]`).
    pub fn validate(&self) -> Check {
        non_negative("min_height", self.min_height)?;
        require(
            self.max_tilt > 0.0 && self.max_tilt <= std::f64::consts::PI,
            "max_tilt",
            format!("must be in (0, π] rad, got {}", self.max_tilt),
        )?;
        non_negative("hand_error_m", self.hand_error_m)?;
        non_negative("hand_error_grace_s", self.hand_error_grace_s)?;
        non_negative("root_error_m", self.root_error_m)?;
        positive("episode_s", self.episode_s)
    }
}

impl RandomizeConfig {
    /// Checks every range (keys relative to `[randomize]`): `lo ≤ hi`, friction ≥ 0, scales > 0.
    pub fn validate(&self) -> Check {
        range("friction", self.friction, 0.0)?;
        any_range("payload_mass", self.payload_mass)?;
        any_range("payload_offset", self.payload_offset)?;
        range("kp_scale", self.kp_scale, f64::MIN_POSITIVE)?;
        range("kd_scale", self.kd_scale, f64::MIN_POSITIVE)?;
        range("armature_scale", self.armature_scale, f64::MIN_POSITIVE)?;
        any_range("joint_offset", self.joint_offset)?;
        let d = self.action_delay;
        require(
            d[0] <= d[1],
            "action_delay",
            format!("must be [lo, hi] with lo ≤ hi, got {d:?}"),
        )?;
        let a = self.action_filter;
        require(
            0.0 < a[0] && a[0] <= a[1] && a[1] <= 1.0,
            "action_filter",
            format!("must be [lo, hi] with 0 < lo ≤ hi ≤ 1, got {a:?}"),
        )?;
        require(
            (0.0..0.5).contains(&self.action_filter_jitter),
            "action_filter_jitter",
            format!("must be in [0, 0.5), got {}", self.action_filter_jitter),
        )?;
        any_range("com_shift", self.com_shift)?;
        require(
            self.com_shift.iter().all(|v| v.abs() <= 0.2),
            "com_shift",
            format!(
                "must stay within ±0.2 m (a centre of mass outside the body), got {:?}",
                self.com_shift
            ),
        )
    }
}

impl GaitConfig {
    /// Checks every field's range (keys relative to `[gait]`).
    pub fn validate(&self) -> Check {
        positive("period_s", self.period_s)?;
        require(
            self.stance_fraction > 0.0 && self.stance_fraction < 1.0,
            "stance_fraction",
            format!("must be in (0, 1), got {}", self.stance_fraction),
        )?;
        non_negative("swing_height_m", self.swing_height_m)?;
        non_negative("swing_joint_amplitude", self.swing_joint_amplitude)?;
        non_negative("command_threshold", self.command_threshold)
    }
}

impl TrainingPerturbationConfig {
    /// Checks every field's range (keys relative to `[perturbation]`).
    pub fn check(&self) -> Check {
        non_negative("max_force_n", self.max_force_n)?;
        unit_interval("zero_force_prob", self.zero_force_prob)?;
        steps("ramp_up_steps", self.ramp_up_steps, 1)?;
        steps("hold_steps", self.hold_steps, 0)?;
        steps("ramp_down_steps", self.ramp_down_steps, 1)?;
        steps("rest_steps", self.rest_steps, 0)?;
        require(
            self.active_links_per_env <= self.links.len(),
            "active_links_per_env",
            format!(
                "{} exceeds the {} links",
                self.active_links_per_env,
                self.links.len()
            ),
        )?;
        unit_interval("curriculum_scale", self.curriculum_scale)
    }
}

impl EvalPerturbationConfig {
    /// Checks every field's range (keys relative to `[perturbation]` of the protocol).
    pub fn validate(&self) -> Check {
        require(
            !self.magnitudes_n.is_empty()
                && self.magnitudes_n.iter().all(|m| *m > 0.0 && m.is_finite()),
            "magnitudes_n",
            format!(
                "needs at least one force, each > 0 N, got {:?}",
                self.magnitudes_n
            ),
        )?;
        positive("settle_s", self.settle_s)?;
        positive("ramp_s", self.ramp_s)?;
        positive("hold_s", self.hold_s)?;
        positive("measure_s", self.measure_s)?;
        require(
            self.measure_s <= self.hold_s && self.measure_s <= self.settle_s,
            "measure_s",
            format!(
                "{} s exceeds hold_s = {} s or settle_s = {} s",
                self.measure_s, self.hold_s, self.settle_s
            ),
        )
    }
}

impl ProtocolConfig {
    /// Checks every field's range (keys relative to the protocol config).
    pub fn validate(&self) -> Check {
        self.perturbation
            .validate()
            .map_err(|e| e.under("perturbation"))?;
        at_least_one("policy_decimation", self.policy_decimation)?;
        check_physics(&self.step).map_err(|e| e.under("step"))?;
        finite(
            "fixed_base_ground_offset_m",
            self.fixed_base_ground_offset_m,
        )?;
        finite("fall_height_m", self.fall_height_m)?;
        require(
            self.fall_tilt_deg > 0.0 && self.fall_tilt_deg <= 180.0,
            "fall_tilt_deg",
            format!("must be in (0, 180] degrees, got {}", self.fall_tilt_deg),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_errors_name_the_key() {
        assert_eq!(EnvConfig::default().validate(), Ok(()));
        assert_eq!(ProtocolConfig::default().validate(), Ok(()));
        let mut cfg = EnvConfig::default();
        cfg.physics.dt = 0.0;
        assert_eq!(cfg.validate().unwrap_err().key, "physics.dt");
        let mut cfg = EnvConfig::default();
        cfg.randomize.friction = [1.2, 0.4];
        assert_eq!(cfg.validate().unwrap_err().key, "randomize.friction");
        let mut cfg = ProtocolConfig::default();
        cfg.perturbation.magnitudes_n.clear();
        assert_eq!(cfg.validate().unwrap_err().key, "perturbation.magnitudes_n");
    }

    /// An actor that reads odometry is refused unless the configuration says it is a
    /// diagnostic.
    #[test]
    fn privileged_actor_terms_need_the_diagnostic_flag() {
        let mut cfg = EnvConfig::default();
        cfg.obs.actor.push(ObsTerm::RootPosError);
        cfg.obs.critic.push(ObsTerm::RootPosError);
        let err = cfg.validate().unwrap_err();
        assert_eq!(err.key, "obs.actor");
        assert!(err.message.contains("root_pos_error"), "{}", err.message);
        cfg.obs.privileged_actor_diagnostic = true;
        assert_eq!(cfg.validate(), Ok(()));
    }
}
