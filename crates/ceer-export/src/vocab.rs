//! The bundle's observation vocabulary: one entry per `ceer_env::terms::ObsTerm` (an exhaustive
//! match, so a new term cannot reach a bundle undocumented), and the layout of the command term
//! read off `Command::write_obs` (a test writes a command and checks every field's slice).
//! `docs/bundle.md` defines each name in words.

use ceer_env::commands::{Command, Interface};
use ceer_env::terms::ObsTerm;
use serde::{Deserialize, Serialize};

/// What a deployer needs to build one observation term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermInfo {
    /// The bundle's name of the term (see `docs/bundle.md`).
    pub name: String,
    /// The environment config's name of the term (`env.obs.actor`).
    pub env_term: String,
    /// The frame its vectors are expressed in.
    pub frame: String,
    /// Units of its values.
    pub units: String,
    /// One-line definition.
    pub definition: String,
}

fn info(name: &str, env_term: ObsTerm, frame: &str, units: &str, definition: &str) -> TermInfo {
    let env_term = serde_json::to_value(env_term)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default();
    TermInfo {
        name: name.into(),
        env_term,
        frame: frame.into(),
        units: units.into(),
        definition: definition.into(),
    }
}

/// The vocabulary entry of `term`.
pub fn term_info(term: ObsTerm) -> TermInfo {
    use ObsTerm::*;
    match term {
        BaseAngVel => info(
            "base_ang_vel",
            term,
            "pelvis (base link, body-fixed)",
            "rad/s",
            "angular velocity of the pelvis relative to the world, in pelvis axes (x forward, y left, z up)",
        ),
        ProjectedGravity => info(
            "projected_gravity",
            term,
            "pelvis (base link, body-fixed)",
            "1 (unit vector)",
            "R_pelvis^T · (0, 0, −1): the gravity direction in pelvis axes; (0, 0, −1) when upright",
        ),
        JointPos => info(
            "joint_pos_rel",
            term,
            "joint space, robot.joint_names order",
            "rad",
            "q − control.default_joint_pos",
        ),
        JointVel => info(
            "joint_vel",
            term,
            "joint space, robot.joint_names order",
            "rad/s",
            "joint velocities q̇ (not relative to anything)",
        ),
        PrevActions => info(
            "prev_actions",
            term,
            "action space, robot.joint_names order",
            "1 (network output units)",
            "the raw network output sent at the previous policy step (before the action filter and \
             the joint-limit clamp; non-finite entries replaced by 0); zeros after a reset",
        ),
        Command => info(
            "command",
            term,
            "heading frame (see command.frames)",
            "see command.fields",
            "the EE–root command; layout in the manifest's `command`",
        ),
        GaitPhase => info(
            "gait_phase",
            term,
            "none",
            "1",
            "[sin 2πφ, cos 2πφ, 1] while walking is commanded, [0, 0, 0] while standing; φ advances \
             by policy_dt / gait period per step and restarts at 0 when standing",
        ),
        BaseLinVel => info(
            "base_lin_vel",
            term,
            "pelvis (base link, body-fixed)",
            "m/s",
            "privileged: pelvis linear velocity in pelvis axes",
        ),
        ExternalForces => info(
            "external_forces",
            term,
            "heading frame",
            "N",
            "privileged: the external force on each perturbed link",
        ),
        Friction => info(
            "friction",
            term,
            "none",
            "1",
            "privileged: friction coefficient",
        ),
        Payload => info(
            "payload",
            term,
            "torso link",
            "kg, m",
            "privileged: payload mass and its offset",
        ),
        FootContacts => info(
            "foot_contacts",
            term,
            "none",
            "1 (0 or 1)",
            "privileged: whether each foot carries a normal force > 1 N",
        ),
        HandPos => info(
            "hand_pos",
            term,
            "heading frame, origin at the pelvis",
            "m",
            "privileged: hand positions (left, right)",
        ),
        ArmReference => info(
            "arm_reference",
            term,
            "joint space (left arm, right arm)",
            "rad",
            "privileged: arm reference joint positions minus the default pose",
        ),
        ArmFeedforward => info(
            "arm_feedforward",
            term,
            "joint space (left arm, right arm)",
            "rad",
            "IK arm feed-forward of the hand command minus the default pose",
        ),
        RootPosError => info(
            "root_pos_error",
            term,
            "heading frame, xy",
            "m",
            "privileged: root position reference (the integrated velocity command) minus the pelvis position",
        ),
        RootHeadingError => info(
            "root_heading_error",
            term,
            "world yaw",
            "rad",
            "privileged: heading reference (the integrated yaw command) minus the robot's heading, wrapped to (-pi, pi]",
        ),
    }
}

/// One field of the command term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandField {
    /// Field name.
    pub name: String,
    /// First index within the command term.
    pub offset: usize,
    /// Number of values.
    pub dim: usize,
    /// Frame.
    pub frame: String,
    /// Units.
    pub units: String,
    /// Definition.
    pub definition: String,
}

fn field(
    name: &str,
    offset: usize,
    dim: usize,
    frame: &str,
    units: &str,
    def: &str,
) -> CommandField {
    CommandField {
        name: name.into(),
        offset,
        dim,
        frame: frame.into(),
        units: units.into(),
        definition: def.into(),
    }
}

/// The fields of the command term for `interface`, in the order `Command::write_obs` writes
/// them.
pub fn command_fields(interface: Interface) -> Vec<CommandField> {
    const H: &str =
        "heading frame: origin at the pelvis, z up, x along the pelvis heading (yaw only)";
    let rot = "first two columns of the rotation matrix heading ← hand (column-major: r00, r10, r20, r01, r11, r21)";
    let mut f = vec![
        field(
            "root_lin_vel_xy",
            0,
            2,
            H,
            "m/s",
            "commanded planar pelvis velocity (vx, vy)",
        ),
        field(
            "root_yaw_rate",
            2,
            1,
            "world z",
            "rad/s",
            "commanded yaw rate",
        ),
        field(
            "root_height",
            3,
            1,
            "world z above the ground",
            "m",
            "commanded pelvis height",
        ),
        field(
            "left_hand_pos",
            4,
            3,
            H,
            "m",
            "left hand EE point relative to the pelvis",
        ),
        field(
            "right_hand_pos",
            7,
            3,
            H,
            "m",
            "right hand EE point relative to the pelvis",
        ),
        field("left_hand_rot6d", 10, 6, H, "1", rot),
        field("right_hand_rot6d", 16, 6, H, "1", rot),
    ];
    if interface == Interface::Kp5 {
        f.push(field(
            "left_foot_pos",
            22,
            3,
            H,
            "m",
            "left foot EE point relative to the pelvis",
        ));
        f.push(field(
            "right_foot_pos",
            25,
            3,
            H,
            "m",
            "right foot EE point relative to the pelvis",
        ));
    }
    debug_assert_eq!(
        f.last().map(|x| x.offset + x.dim),
        Some(Command::obs_len(interface))
    );
    f
}

/// The terms of a Stage-2 network's input: the hierarchy's deployable HL observation
/// (`ceer_env::hier::HierEnv`, written in this order) and, for a student, its force head's
/// estimate. Each has its own history ([`crate::manifest::TERM_MAJOR`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HlTerm {
    /// The user's command, without any Stage-2 residual.
    NominalCommand,
    /// As the backbone's `base_ang_vel`.
    BaseAngVel,
    /// As the backbone's `projected_gravity`.
    ProjectedGravity,
    /// As the backbone's `joint_pos_rel`.
    JointPosRel,
    /// The backbone's previous raw actions (its `prev_actions`).
    LlPrevActions,
    /// The hand positions sent to the backbone at the previous step.
    PrevEeCmdPos,
    /// This network's previous raw actions.
    PrevHlActions,
    /// An EE expert's force head estimate `[F_L, F_R] / 30 N`.
    ForceEstimate,
    /// A root policy's force head estimate `[F_net / 30 N, one-hot(body)]`.
    RootForceEstimate,
}

fn hl_info(name: &str, env_term: &str, frame: &str, units: &str, definition: &str) -> TermInfo {
    TermInfo {
        name: name.into(),
        env_term: env_term.into(),
        frame: frame.into(),
        units: units.into(),
        definition: definition.into(),
    }
}

/// A backbone term's entry under the hierarchy's name for it.
fn shared(term: ObsTerm, env_term: &str) -> TermInfo {
    TermInfo {
        env_term: env_term.into(),
        ..term_info(term)
    }
}

/// The vocabulary entry of a Stage-2 input term (`env_term`: `hier:` and the part of
/// `HierEnv`'s observation, or `force_head:` for an estimate).
pub fn hl_term_info(term: HlTerm) -> TermInfo {
    use HlTerm::*;
    const HEADING: &str =
        "heading frame: origin at the pelvis, z up, x along the pelvis heading (yaw only)";
    match term {
        NominalCommand => hl_info(
            "nominal_command",
            "hier:command",
            "heading frame (see command.frames)",
            "see command.fields",
            "the command as the user sets it, in the manifest's `command` layout, without any \
             Stage-2 residual (the backbone's `command` term is this plus the residual of \
             stage2.apply)",
        ),
        BaseAngVel => shared(ObsTerm::BaseAngVel, "hier:base_ang_vel"),
        ProjectedGravity => shared(ObsTerm::ProjectedGravity, "hier:projected_gravity"),
        JointPosRel => shared(ObsTerm::JointPos, "hier:joint_pos"),
        LlPrevActions => hl_info(
            "ll_prev_actions",
            "hier:ll_prev_actions",
            "action space, robot.joint_names order",
            "1 (backbone output units)",
            "the backbone's raw output sent at the previous policy step, exactly the backbone's \
             `prev_actions` term (before the action filter and the joint-limit clamp; non-finite \
             entries replaced by 0); zeros after a reset",
        ),
        PrevEeCmdPos => hl_info(
            "prev_ee_cmd_pos",
            "hier:prev_ee_cmd_pos",
            HEADING,
            "m",
            "[left x, y, z, right x, y, z]: the hand EE positions relative to the pelvis sent to \
             the backbone at the previous policy step, i.e. that step's nominal hand positions \
             plus the hand offset Δx applied then (a root policy leaves the hands alone: the \
             nominal positions); after a reset the nominal command's hand positions",
        ),
        PrevHlActions => hl_info(
            "prev_hl_actions",
            "hier:prev_hl_actions",
            "this network's action space",
            "1 (network output units)",
            "this network's raw output at the previous policy step after the sanitisation of \
             stage2.apply (non-finite entries 0, clamped to ±10); zeros after a reset. In the \
             mixture each expert sees the composed offsets in its own units instead \
             (moe.history_rule)",
        ),
        ForceEstimate => hl_info(
            "force_estimate",
            "force_head:ee",
            HEADING,
            "1 (N / stage2.force_scale_n)",
            "[F_L x, y, z, F_R x, y, z] / 30 N: the external force on each hand EE point (the \
             force applied to the robot, positive along the heading axes) as the force head \
             `from_network` estimates it from this step's HL observation (the other terms of \
             this input, unchanged); trained on the true force of the previous policy step",
        ),
        RootForceEstimate => hl_info(
            "root_force_estimate",
            "force_head:root",
            "heading frame (force); none (one-hot)",
            "1 (N / stage2.force_scale_n; one-hot 0 or 1)",
            "[F_net x, y, z / 30 N, one-hot of the pushed body (7, root_modes.bodies order)]: the \
             net external force on the robot and the body it acts on, all zero while none acts, \
             as the force head `from_network` estimates it from this step's HL observation (the \
             other terms of this input, unchanged); trained on the previous policy step's force",
        ),
    }
}
