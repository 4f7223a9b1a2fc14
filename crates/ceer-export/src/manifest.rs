//! `manifest.json`: the contract between a bundle's networks and the robot-side program, built
//! from the environment the networks were trained in (its model, actuation, config and
//! observation terms), never copied by hand.

use std::collections::BTreeMap;

use ceer_env::env::G1Env;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::vocab::{CommandField, command_fields, term_info};

/// The manifest's format tag.
pub const FORMAT: &str = "ceer-bundle/1";

/// Unitree's G1 29-DoF motor order 0–28 (`unitree_sdk2` `G1JointIndex`).
pub const UNITREE_G1_29DOF_MOTOR_ORDER: [&str; 29] = [
    "left_hip_pitch_joint",
    "left_hip_roll_joint",
    "left_hip_yaw_joint",
    "left_knee_joint",
    "left_ankle_pitch_joint",
    "left_ankle_roll_joint",
    "right_hip_pitch_joint",
    "right_hip_roll_joint",
    "right_hip_yaw_joint",
    "right_knee_joint",
    "right_ankle_pitch_joint",
    "right_ankle_roll_joint",
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
];

/// The joint-target rule of `control`.
pub const Q_TARGET_RULE: &str = "a_f = action_filter_alpha * action + (1 - action_filter_alpha) * a_f_prev (a_f_prev = 0 after a reset; non-finite action entries are 0); \
     q_target = clamp(default_joint_pos + action_scale * a_f, joint_lower, joint_upper)";

/// The PD rule of `control`.
pub const TORQUE_RULE: &str = "tau = clamp(kp * (q_target - q) - kd * qd, -effort_limit, effort_limit), evaluated implicitly at the end of every physics step (q and qd of the step's result, as a continuous PD loop); an explicit evaluation once per physics_dt = 5 ms is unstable on the ankles and wrists (h * kd / inertia up to 6.6 > 2): run it explicitly at >= 1 kHz (as motor drivers do) or implicitly (MuJoCo position actuators, implicitfast)";

/// The whole manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// The producer (`ceer <version>`).
    pub producer: String,
    /// The robot.
    pub robot: Robot,
    /// The action map and actuation.
    pub control: Control,
    /// The command term's layout.
    pub command: CommandLayout,
    /// The ranges the networks were trained on.
    pub trained_ranges: serde_json::Value,
    /// Networks by name (`backbone`; the Stage-2 policies `ee/iso600` …, `root/resist` …, each
    /// with its force head `ee/iso600/force_head` …).
    pub networks: BTreeMap<String, Network>,
    /// The compliance-space mixture of the EE experts, when the bundle holds any EE expert.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moe: Option<crate::stage2::Moe>,
    /// The root modes, when the bundle holds any root policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root_modes: Option<crate::stage2::RootModes>,
    /// Policies of the paper this bundle does not hold yet, and why.
    pub not_included: BTreeMap<String, String>,
    /// The reference inputs/outputs and closed-loop trace (`reference_io.json`).
    pub reference_io: String,
    /// SHA-256 and size of every other file of the bundle.
    pub files: BTreeMap<String, FileDigest>,
}

/// The robot's identity and joints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Robot {
    /// Robot name.
    pub name: String,
    /// SHA-256 of `assets/g1/g1_29dof.urdf` (the model the networks were trained on).
    pub urdf_sha256: String,
    /// Joints in action order (Unitree's motor order 0–28).
    pub joint_names: Vec<String>,
    /// Lower joint limits (rad).
    pub joint_lower: Vec<f64>,
    /// Upper joint limits (rad).
    pub joint_upper: Vec<f64>,
    /// Joint velocity limits (rad/s).
    pub velocity_limit: Vec<f64>,
}

/// The action map and the PD actuation, per joint in `robot.joint_names` order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Control {
    /// Policy period (s).
    pub policy_dt: f64,
    /// Physics (PD) period (s).
    pub physics_dt: f64,
    /// Physics steps per policy step.
    pub decimation: usize,
    /// Which gains the networks were trained with (`deployed`: `assets/g1/g1_29dof.pd.toml`;
    /// `stand`: the project's stand gains).
    pub actuation: String,
    /// Default joint positions (rad): the zero action's target.
    pub default_joint_pos: Vec<f64>,
    /// Proportional gains (N·m/rad).
    pub kp: Vec<f64>,
    /// Derivative gains (N·m·s/rad).
    pub kd: Vec<f64>,
    /// Torque limits (N·m).
    pub effort_limit: Vec<f64>,
    /// Joint-target offset per unit action (rad).
    pub action_scale: Vec<f64>,
    /// Nominal action filter factor α (1 = no filter).
    pub action_filter_alpha: f64,
    /// [`Q_TARGET_RULE`].
    pub q_target_rule: String,
    /// [`TORQUE_RULE`].
    pub torque_rule: String,
    /// The IK arm feed-forward, when the networks were trained with it (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_feedforward: Option<ArmFeedforward>,
}

/// The rule of [`ArmFeedforward`].
pub const ARM_FEEDFORWARD_RULE: &str = "for every arm joint j (arm_feedforward.joints), q_target uses q_ik[j] in place of default_joint_pos[j]: q_target[j] = clamp(q_ik[j] + action_scale[j] * a_f[j], joint_lower[j], joint_upper[j]); q_ik is the IK solution of the current hand command (arm_feedforward.solver), and the observation term `arm_feedforward` is q_ik - default_joint_pos over the same joints";

/// The arm feed-forward of the action map: the inverse kinematics of the hand command, which
/// the network's arm actions correct. A function of the command alone, so a robot-side program
/// rebuilds it from these figures (each arm's chain from the pelvis, upright at the heading
/// frame's origin, with the waist at its default pose).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArmFeedforward {
    /// [`ARM_FEEDFORWARD_RULE`].
    pub rule: String,
    /// The IK variables per arm (left, right), in solver order.
    pub joints: Vec<Vec<String>>,
    /// The hand (EE) frame each arm's chain ends in (left, right).
    pub hand_frames: Vec<String>,
    /// Each arm's chain (left, right).
    pub chains: Vec<IkChain>,
    /// The solver.
    pub solver: IkSolver,
    /// The gravity compensation added to `q_ik`, when the networks were trained with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gravity_compensation: Option<GravityCompensation>,
}

/// The rule of [`GravityCompensation`].
pub const GRAVITY_COMPENSATION_RULE: &str = "q_ik[j] in the arm feed-forward rule becomes q_ik[j] + tau_g[j] / kp[j]: for arm variable k of arm h, with the chain posed at q_ik (the links' frames T_i as in the IK), tau_g[k] = -a_k . sum over the links i at and after the link of variable k of (c_i - p_k) x (mass_kg_i * gravity_mps2), where a_k and p_k are the world axis and origin of variable k's joint and c_i = T_i * com_i is link i's centre of mass (links before the first arm variable, the waist, carry no arm variable); the offset is recomputed whenever q_ik is (after a reset, q_ik = default and the offset is tau_g(default) / kp)";

/// The arm feed-forward's gravity compensation: the static torque that holds each arm at its
/// IK solution against gravity, over the joint's nominal kp ([`GRAVITY_COMPENSATION_RULE`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GravityCompensation {
    /// [`GRAVITY_COMPENSATION_RULE`].
    pub rule: String,
    /// Gravity in the chain's root frame (m/s²; pelvis upright).
    pub gravity_mps2: [f64; 3],
    /// The kp each torque is divided by (N·m/rad), per arm (left, right) in solver order.
    pub kp: Vec<Vec<f64>>,
}

/// One arm's kinematic chain, from the pelvis outwards: `T = Π_i (origin_i · Rot(axis_i, θ_i))
/// · tip`, with θ_i the IK variable `variable_index` or the held `fixed_angle`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IkChain {
    /// The joints from the pelvis to the hand.
    pub links: Vec<IkLink>,
    /// The hand frame's translation on the last link (m).
    pub tip_pos: [f64; 3],
    /// The hand frame's rotation on the last link (row-major).
    pub tip_rot: [[f64; 3]; 3],
}

/// One joint of an [`IkChain`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IkLink {
    /// The URDF joint.
    pub joint: String,
    /// The joint origin's translation in its parent link (m).
    pub origin_pos: [f64; 3],
    /// The joint origin's rotation in its parent link (row-major).
    pub origin_rot: [[f64; 3]; 3],
    /// The rotation axis in the joint frame (unit).
    pub axis: [f64; 3],
    /// The index of this joint among the arm's IK variables, or null for a held joint.
    pub variable_index: Option<usize>,
    /// A held joint's angle (rad; 0 for a variable one).
    pub fixed_angle: f64,
    /// Mass of the link this joint moves, fixed links merged in (kg).
    #[serde(default)]
    pub mass_kg: f64,
    /// That link's centre of mass in its own frame (m).
    #[serde(default)]
    pub com: [f64; 3],
}

/// The arm IK's solver: damped least squares on the hand pose, warm-started.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IkSolver {
    /// `damped_least_squares`.
    pub method: String,
    /// Iterations per update.
    pub iterations_per_update: usize,
    /// λ (m) of `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`.
    pub damping_m: f64,
    /// w (m/rad): the weight of the orientation rows of `e` and `J`.
    pub orientation_weight_m_per_rad: f64,
    /// Each arm's variable limits (rad): lower (left, right).
    pub lower: Vec<Vec<f64>>,
    /// Each arm's variable limits (rad): upper (left, right).
    pub upper: Vec<Vec<f64>>,
    /// [`IK_ITERATION_RULE`].
    pub iteration: String,
    /// [`IK_SCHEDULE_RULE`].
    pub schedule: String,
}

/// How one IK iteration goes.
pub const IK_ITERATION_RULE: &str = "T_hand = chain(q) in the heading frame (pelvis upright at the origin); e = [p_target - p_hand, w * rotvec(R_target * R_hand^T)] (rotvec: axis * angle of the log map); J = [[z_k x (p_hand - o_k)], [w * z_k]] per variable k (z_k its world axis, o_k its origin, both after the links before it); dq = J^T (J J^T + damping_m^2 I_6)^-1 e; q = clamp(q + dq, lower, upper)";

/// When the IK runs.
pub const IK_SCHEDULE_RULE: &str = "after a reset q = the default pose's arm joints (the nominal hand command's IK); then every time the hand command is set (once per policy step, after the command update and before the observation is built; again when a Stage-2 residual shifts it) iterations_per_update iterations from the previous q towards the command's hand poses (heading frame, the `command` term's hand fields)";

/// The command term's layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandLayout {
    /// `3kp` or `5kp`.
    pub interface: String,
    /// Width of the command term.
    pub dim: usize,
    /// Frames used by the fields.
    pub frames: BTreeMap<String, String>,
    /// Fields in order.
    pub fields: Vec<CommandField>,
}

/// One network of the bundle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Network {
    /// The ONNX file (normaliser folded in).
    pub onnx: String,
    /// The safetensors file (layers and the normaliser's exact state).
    pub safetensors: String,
    /// Input width `D`.
    pub input_dim: usize,
    /// Output width `A`.
    pub output_dim: usize,
    /// Layer widths `[D, hidden…, A]`.
    pub dims: Vec<usize>,
    /// Activation.
    pub activation: String,
    /// Whether the network has an observation normaliser (folded into the ONNX, stored exactly
    /// in the safetensors file).
    pub normalizer: bool,
    /// How to build the input.
    pub observation: Observation,
    /// What the output is.
    pub output: String,
    /// The checkpoint it was exported from.
    pub source: String,
    /// A Stage-2 network: what it is part of and how its output is applied (absent for the
    /// backbone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage2: Option<crate::stage2::Stage2Network>,
}

/// [`Observation::stacking`] of the backbone: whole frames stacked.
pub const FRAME_MAJOR: &str = "frame_major";
/// [`Observation::stacking`] of the Stage-2 networks: each term's own history, one term after
/// the other.
pub const TERM_MAJOR: &str = "term_major";

fn frame_major() -> String {
    FRAME_MAJOR.into()
}

/// How a network's input is built.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// [`FRAME_MAJOR`] (`history` whole frames, oldest first) or [`TERM_MAJOR`] (one frame of
    /// the terms in order, each term its own `history` values oldest first; `history` is 1).
    #[serde(default = "frame_major")]
    pub stacking: String,
    /// Frames stacked (policy steps).
    pub history: usize,
    /// Order of the stacked frames.
    pub history_order: String,
    /// Width of one frame.
    pub frame_dim: usize,
    /// How frames and terms are laid out in the input.
    pub layout: String,
    /// Terms of one frame, in order.
    pub terms: Vec<ObsTermSpec>,
}

/// One observation term of a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsTermSpec {
    /// Vocabulary name (`docs/bundle.md`).
    pub name: String,
    /// The env config's name.
    pub env_term: String,
    /// Width.
    pub dim: usize,
    /// First index within a frame.
    pub offset: usize,
    /// Frames stacked: the observation's `history` ([`FRAME_MAJOR`]), or this term's own
    /// ([`TERM_MAJOR`]: the term then spans `dim × history` values from `offset`, oldest first).
    pub history: usize,
    /// Frame of its vectors.
    pub frame: String,
    /// Units.
    pub units: String,
    /// Multiplier applied before the network (1: none).
    pub scale: f64,
    /// Half-width of the uniform noise added in training (0: none); a deployment adds none.
    pub train_noise: f64,
    /// Definition.
    pub definition: String,
    /// The network whose output this term is, computed at the same step (the Stage-2 student's
    /// `force_estimate`: its force head); absent for a measured term.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_network: Option<String>,
}

impl ObsTermSpec {
    /// The term of vocabulary entry `info` at `offset` (width `dim`, `history` frames, trained
    /// with noise `train_noise`, unscaled), the output of `from_network` if it is one.
    pub fn from_info(
        info: crate::vocab::TermInfo,
        dim: usize,
        offset: usize,
        history: usize,
        train_noise: f64,
        from_network: Option<String>,
    ) -> Self {
        Self {
            name: info.name,
            env_term: info.env_term,
            dim,
            offset,
            history,
            frame: info.frame,
            units: info.units,
            scale: 1.0,
            train_noise,
            definition: info.definition,
            from_network,
        }
    }
}

/// Digest of one file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileDigest {
    /// SHA-256 (hex).
    pub sha256: String,
    /// Size (bytes).
    pub bytes: u64,
}

/// SHA-256 of `bytes` as hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Interface name as the config spells it.
fn name_of<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The robot section of `env`'s model.
pub fn robot(env: &G1Env) -> Robot {
    let joints = &env.model().joints;
    Robot {
        name: "unitree_g1_29dof".into(),
        urdf_sha256: sha256_hex(ceer_sim::g1::G1_URDF.as_bytes()),
        joint_names: joints.iter().map(|j| j.name.clone()).collect(),
        joint_lower: joints.iter().map(|j| j.lower).collect(),
        joint_upper: joints.iter().map(|j| j.upper).collect(),
        velocity_limit: joints.iter().map(|j| j.velocity).collect(),
    }
}

/// The control section of `env` (its nominal gains, scales and filter).
pub fn control(env: &G1Env) -> Control {
    let cfg = env.config();
    Control {
        policy_dt: env.policy_dt(),
        physics_dt: cfg.physics.dt,
        decimation: cfg.decimation,
        actuation: name_of(&cfg.actuation),
        default_joint_pos: env.default_pose().to_vec(),
        kp: env.gains().iter().map(|g| g.0).collect(),
        kd: env.gains().iter().map(|g| g.1).collect(),
        effort_limit: env.model().joints.iter().map(|j| j.effort).collect(),
        action_scale: env.action_scales().to_vec(),
        action_filter_alpha: cfg.action_filter,
        q_target_rule: Q_TARGET_RULE.into(),
        torque_rule: TORQUE_RULE.into(),
        arm_feedforward: arm_feedforward(env),
    }
}

/// The arm feed-forward section of `env`, when it has one.
pub fn arm_feedforward(env: &G1Env) -> Option<ArmFeedforward> {
    let (ik, joints) = env.arm_ik()?;
    let model = env.model();
    let name = |j: usize| model.joints[j].name.clone();
    let chains = (0..2)
        .map(|h| {
            let (links, tip) = ik.chain(h);
            IkChain {
                links: links
                    .iter()
                    .map(|l| IkLink {
                        joint: name(l.joint),
                        origin_pos: l.origin.pos,
                        origin_rot: l.origin.rot,
                        axis: l.axis,
                        variable_index: l.arm_index,
                        fixed_angle: l.fixed_angle,
                        mass_kg: l.mass,
                        com: l.com,
                    })
                    .collect(),
                tip_pos: tip.pos,
                tip_rot: tip.rot,
            }
        })
        .collect();
    let limits = |pick: fn((f64, f64)) -> f64| -> Vec<Vec<f64>> {
        (0..2)
            .map(|h| ik.limits(h).iter().map(|&l| pick(l)).collect())
            .collect()
    };
    Some(ArmFeedforward {
        rule: ARM_FEEDFORWARD_RULE.into(),
        joints: joints
            .iter()
            .map(|arm| arm.iter().map(|&j| name(j)).collect())
            .collect(),
        hand_frames: env
            .hand_frames()
            .iter()
            .map(|&f| model.frames[f].name.clone())
            .collect(),
        chains,
        solver: IkSolver {
            method: "damped_least_squares".into(),
            iterations_per_update: ik.iterations,
            damping_m: ik.damping,
            orientation_weight_m_per_rad: ik.orientation_weight,
            lower: limits(|l| l.0),
            upper: limits(|l| l.1),
            iteration: IK_ITERATION_RULE.into(),
            schedule: IK_SCHEDULE_RULE.into(),
        },
        gravity_compensation: env.config().arm_gravity_comp.then(|| GravityCompensation {
            rule: GRAVITY_COMPENSATION_RULE.into(),
            gravity_mps2: model.gravity,
            kp: joints
                .iter()
                .map(|arm| arm.iter().map(|&j| env.gains()[j].0).collect())
                .collect(),
        }),
    })
}

/// The command layout of `env`'s interface.
pub fn command(env: &G1Env) -> CommandLayout {
    let iface = env.config().commands.interface;
    let frames = [
        (
            "heading",
            "origin at the pelvis, z up (world), x along the pelvis x axis projected on the ground \
             (yaw of the pelvis only)",
        ),
        ("world z", "gravity-aligned vertical"),
    ];
    CommandLayout {
        interface: name_of(&iface),
        dim: ceer_env::commands::Command::obs_len(iface),
        frames: frames
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        fields: command_fields(iface),
    }
}

/// The ranges `env` trains on: commands, hand box, forces, randomisation, gait.
pub fn trained_ranges(env: &G1Env) -> serde_json::Value {
    let c = env.config();
    let cmd = &c.commands;
    let right_lo = [
        cmd.left_hand_box.lo[0],
        -cmd.left_hand_box.hi[1],
        cmd.left_hand_box.lo[2],
    ];
    let right_hi = [
        cmd.left_hand_box.hi[0],
        -cmd.left_hand_box.lo[1],
        cmd.left_hand_box.hi[2],
    ];
    serde_json::json!({
        "lin_vel_max_mps": cmd.max_lin_vel,
        "yaw_rate_max_radps": cmd.max_yaw_rate,
        "root_height_m": cmd.height,
        "left_hand_box_heading_m": cmd.left_hand_box,
        "right_hand_box_heading_m": {"lo": right_lo, "hi": right_hi},
        "hand_targets": cmd.hand_targets,
        "max_hand_rotation_rad": cmd.max_hand_rotation,
        "hand_speed_mps_radps": cmd.hand_speed,
        "left_foot_box_heading_m": cmd.left_foot_box,
        "walk_probability": cmd.walk_probability,
        "external_force": {
            "max_force_n": c.perturbation.max_force_n,
            "links": c.perturbation.links,
            "active_links_per_env": c.perturbation.active_links_per_env,
            "applied_in_training": c.perturb,
        },
        "randomization": c.randomize,
        "gait": c.gait,
    })
}

/// The observation of `env`'s actor, read off its config and term widths.
pub fn observation(env: &G1Env) -> Observation {
    let cfg = env.config();
    let (model, iface, n_pert) = (
        env.model(),
        cfg.commands.interface,
        env.perturbed_bodies().len(),
    );
    let history = cfg.obs.history;
    let mut offset = 0;
    let terms: Vec<ObsTermSpec> = cfg
        .obs
        .actor
        .iter()
        .map(|&t| {
            let dim = t.dim(model, iface, n_pert);
            let i = term_info(t);
            let noise = cfg
                .obs
                .noise
                .iter()
                .find(|(n, _)| *n == t)
                .map_or(0.0, |n| n.1);
            let spec = ObsTermSpec::from_info(i, dim, offset, history, noise, None);
            offset += dim;
            spec
        })
        .collect();
    Observation {
        stacking: FRAME_MAJOR.into(),
        history,
        history_order: "oldest_first".into(),
        frame_dim: offset,
        layout: format!(
            "obs = [frame(t-{}), …, frame(t-1), frame(t)]: {history} frames of frame_dim values, oldest \
             first, each frame the terms in order at offset; after a reset every slot holds the first frame",
            history.saturating_sub(1)
        ),
        terms,
    }
}
