//! Observation, reward and termination terms: small functions of one environment's
//! [`EnvView`], selected and weighted by typed configs.

use ceer_sim::batch::{Data, State};
use ceer_sim::model::Model;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::commands::{Command, Interface};
use crate::geometry::{
    mat_t_vec, mat_vec, mat3, quat_angle, quat_of_mat3, quat_to_mat, yaw_rotation,
};
use crate::reach::{ARM_DOF, ArmQ};

/// A read-only view of one environment after a policy step (body poses already computed by
/// `batch::kinematics`).
#[derive(Clone, Copy)]
pub struct EnvView<'a> {
    /// The model.
    pub model: &'a Model,
    /// Batched state.
    pub state: &'a State,
    /// Batched data (poses, contact forces, wrench buffers).
    pub data: &'a Data,
    /// Environment index.
    pub env: usize,
}

impl<'a> EnvView<'a> {
    fn s(&self, buf: &[f32], c: usize) -> f64 {
        buf[c * self.state.stride + self.env] as f64
    }
    /// Base position in the world (m).
    pub fn base_pos_world(&self) -> [f64; 3] {
        std::array::from_fn(|c| self.s(&self.state.base_pos, c))
    }
    /// Base orientation (w, x, y, z).
    pub fn base_quat(&self) -> [f64; 4] {
        std::array::from_fn(|c| self.s(&self.state.base_quat, c))
    }
    /// Base rotation matrix (body → world).
    pub fn base_rot(&self) -> [[f64; 3]; 3] {
        quat_to_mat(self.base_quat())
    }
    /// Base angular velocity in the base frame (rad/s).
    pub fn base_ang_vel_body(&self) -> [f64; 3] {
        std::array::from_fn(|c| self.s(&self.state.base_ang_vel_body, c))
    }
    /// Base linear velocity in the base frame (m/s).
    pub fn base_lin_vel_body(&self) -> [f64; 3] {
        std::array::from_fn(|c| self.s(&self.state.base_lin_vel_body, c))
    }
    /// Gravity direction in the base frame (unit).
    pub fn projected_gravity(&self) -> [f64; 3] {
        mat_t_vec(&self.base_rot(), [0.0, 0.0, -1.0])
    }
    /// Tilt of the base from upright: the angle between its z axis and the world's (rad).
    pub fn tilt_rad(&self) -> f64 {
        (-self.projected_gravity()[2]).clamp(-1.0, 1.0).acos()
    }
    /// Heading (yaw of the base x axis) (rad).
    pub fn heading(&self) -> f64 {
        let r = self.base_rot();
        r[1][0].atan2(r[0][0])
    }
    /// Rotation of the heading frame (yaw only), heading → world.
    pub fn heading_rot(&self) -> [[f64; 3]; 3] {
        yaw_rotation(self.heading())
    }
    /// A world vector expressed in the heading frame.
    pub fn world_to_heading(&self, v: [f64; 3]) -> [f64; 3] {
        mat_t_vec(&self.heading_rot(), v)
    }
    /// Body `b`'s rotation (body → world).
    pub fn body_rot(&self, b: usize) -> [[f64; 3]; 3] {
        std::array::from_fn(|r| {
            std::array::from_fn(|c| self.s(&self.data.body_rot_world, b * 9 + r * 3 + c))
        })
    }
    /// Body `b`'s origin in the world.
    pub fn body_pos(&self, b: usize) -> [f64; 3] {
        std::array::from_fn(|c| self.s(&self.data.body_pos_world, b * 3 + c))
    }
    /// World position of a frame's origin.
    pub fn frame_pos_world(&self, frame: usize) -> [f64; 3] {
        let f = &self.model.frames[frame];
        let p = mat3(&self.body_rot(f.body)) * DVec3::from(f.pose.pos);
        (DVec3::from(self.body_pos(f.body)) + p).to_array()
    }
    /// A frame's position in the heading frame, relative to the pelvis.
    pub fn frame_pos_heading(&self, frame: usize) -> [f64; 3] {
        let rel = DVec3::from(self.frame_pos_world(frame)) - DVec3::from(self.base_pos_world());
        self.world_to_heading(rel.to_array())
    }
    /// A frame's orientation in the heading frame (w, x, y, z).
    pub fn frame_quat_heading(&self, frame: usize) -> [f64; 4] {
        let f = &self.model.frames[frame];
        let r_world = mat3(&self.body_rot(f.body)) * mat3(&f.pose.rot);
        quat_of_mat3(&(mat3(&self.heading_rot()).transpose() * r_world))
    }
    /// Joint position `j`.
    pub fn q(&self, j: usize) -> f64 {
        self.s(&self.state.q, j)
    }
    /// Joint velocity `j`.
    pub fn qd(&self, j: usize) -> f64 {
        self.s(&self.state.qd, j)
    }
}

/// Observation terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObsTerm {
    /// Base angular velocity, base frame (3).
    BaseAngVel,
    /// Gravity direction in the base frame (3).
    ProjectedGravity,
    /// Joint positions relative to the default pose (n_joints).
    JointPos,
    /// Joint velocities (n_joints).
    JointVel,
    /// The previous policy action (n_joints).
    PrevActions,
    /// The EE–root command (22 for 3-kp, 28 for 5-kp).
    Command,
    /// Privileged: base linear velocity, base frame (3).
    BaseLinVel,
    /// Privileged: the external force on each perturbable link in the heading frame (3 per link).
    ExternalForces,
    /// Privileged: friction coefficient (1).
    Friction,
    /// Privileged: payload mass and its offset (4).
    Payload,
    /// Privileged: whether each foot touches the ground (2).
    FootContacts,
    /// Privileged: hand positions in the heading frame (6).
    HandPos,
    /// The gait clock (3): `[sin 2πφ, cos 2πφ, 1]` while a velocity command is active,
    /// `[0, 0, 0]` while standing; φ ∈ [0, 1) advances by `policy_dt / gait.period_s` per step
    /// and restarts at 0 whenever the robot is commanded to stand. Derived from the command and
    /// time alone, so a deployed controller computes it the same way.
    GaitPhase,
    /// Privileged: the arm reference of reachable hand targets minus the default pose (14,
    /// left arm then right, [`crate::reach::ARM_JOINTS`]); zeros without one.
    ArmReference,
    /// The arm feed-forward (`env.arm_feedforward`: the IK solution of the sent hand command)
    /// minus the default pose (14, left arm then right); zeros without feed-forward. Deployable:
    /// the robot runs the same IK on its command. With it the policy sees each arm joint's
    /// deflection from its feed-forward target, which an external force causes.
    ArmFeedforward,
    /// Privileged: the root position reference minus the pelvis position, heading frame, xy
    /// (2, m; see `RewardConfig::root_pos`). Odometry a real G1 does not have.
    RootPosError,
    /// Privileged: the heading reference minus the robot's heading, wrapped to (−π, π] (1, rad;
    /// see `CommandConfig::heading_leash_rad`); 0 without a heading reference.
    RootHeadingError,
}

/// The arm reference of an environment with reachable hand targets.
#[derive(Clone, Copy, Debug)]
pub struct ArmReference<'a> {
    /// Model indices of the arm joints.
    pub joints: &'a [[usize; ARM_DOF]; 2],
    /// Reference joint positions (rad).
    pub q: ArmQ,
}

/// Per-env extra inputs the terms need that are not in the simulator's buffers.
pub struct TermInputs<'a> {
    /// The current command.
    pub command: &'a Command,
    /// The interface.
    pub interface: Interface,
    /// Default joint positions.
    pub default_q: &'a [f64],
    /// The raw action last sent to this env (a_k after step k; what the policy choosing a_{k+1}
    /// sees as its previous action).
    pub prev_action: &'a [f32],
    /// The raw action sent before that (a_{k−1}; for the action-rate penalty).
    pub prev_prev_action: &'a [f32],
    /// The gait clock of this env.
    pub gait: GaitClock,
    /// The gait settings.
    pub gait_cfg: &'a GaitConfig,
    /// World height of the foot frames when standing on flat ground (m).
    pub foot_z_stand: f64,
    /// Frame indices of the hands (EE points).
    pub hand_frames: [usize; 2],
    /// Frame indices of the feet.
    pub foot_frames: [usize; 2],
    /// Bodies whose external force is observed (privileged).
    pub perturbed_bodies: &'a [usize],
    /// Friction of this env.
    pub friction: f64,
    /// Payload (mass, offset xyz) of this env.
    pub payload: [f64; 4],
    /// Horizontal speed² of each foot over the last policy step (m/s)², by finite differences.
    pub foot_speed_sq: [f64; 2],
    /// Per foot, the time it was in the air before touching down in this policy step (s), or
    /// `None` if it did not touch down now ([`RewardConfig::feet_air_time`]).
    pub touchdown_air_s: [Option<f64>; 2],
    /// Contact candidates of each foot (indices into `data.candidates`).
    pub foot_candidates: [&'a [usize]; 2],
    /// The arm reference (reachable hand targets only).
    pub arm_reference: Option<ArmReference<'a>>,
    /// Model indices of the waist joints.
    pub waist_joints: &'a [usize],
    /// The arm feed-forward minus the default arm pose (arm feed-forward only).
    pub arm_feedforward_offset: Option<ArmQ>,
    /// Model indices of each leg's reference joints ([`LEG_REFERENCE_JOINTS`]; left, right).
    pub leg_joints: &'a [[usize; 6]; 2],
    /// Hip-to-ankle distance at the default pose (m): the lever of the stride sweep.
    pub leg_length_m: f64,
    /// The root position reference (world xy, m): the integral of the commanded planar
    /// velocity, leashed to the robot ([`advance_root_reference`]).
    pub root_ref_xy: [f64; 2],
    /// The heading reference (world yaw, rad; [`advance_heading_reference`]), `None` without one.
    pub root_ref_heading: Option<f64>,
}

/// The gait clock of one environment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GaitClock {
    /// Whether a velocity command is active (|v| or |ω_z| above [`GaitConfig::command_threshold`]).
    pub walking: bool,
    /// Phase φ ∈ [0, 1).
    pub phase: f64,
}

/// The periodic gait that walking commands are rewarded to follow (left foot at phase offset 0,
/// right at 0.5; a foot is in stance while its phase is below `stance_fraction`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaitConfig {
    /// Gait cycle period (s).
    pub period_s: f64,
    /// Fraction of the cycle each foot is in stance.
    pub stance_fraction: f64,
    /// Swing-foot clearance target above the standing foot height (m).
    pub swing_height_m: f64,
    /// A command is "walking" when |v_xy| (m/s) or |ω_z| (rad/s) exceeds this.
    pub command_threshold: f64,
    /// Peak hip-pitch flexion A (rad) of the swing-leg reference of [`RewardConfig::leg_gait_ref`]:
    /// hip −A, knee +2A, ankle −A at mid-swing, which lifts the foot with its sole level.
    pub swing_joint_amplitude: f64,
    /// Whether the clock also runs under standing commands (the robot marches in place), as in
    /// legged_gym-style humanoid recipes: stepping is then the basic skill every command
    /// trains, instead of a separate one that only walking commands ask for.
    #[serde(default)]
    pub step_in_place: bool,
    /// Whether the leg reference also sweeps the feet with the commanded velocity
    /// ([`GaitClock::leg_reference`]): forward/back (hip and ankle pitch), sideways (hip and
    /// ankle roll) and about z (hip yaw), by the distance the pelvis covers during a stance.
    pub velocity_sweep: bool,
}

/// The joints of a leg's gait reference, in the order of [`GaitClock::leg_reference`]: the
/// names after `left_` / `right_`.
pub const LEG_REFERENCE_JOINTS: [&str; 6] = [
    "hip_pitch_joint",
    "knee_joint",
    "ankle_pitch_joint",
    "hip_roll_joint",
    "ankle_roll_joint",
    "hip_yaw_joint",
];

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            period_s: 0.8,
            stance_fraction: 0.55,
            swing_height_m: 0.08,
            command_threshold: 0.05,
            swing_joint_amplitude: 0.3,
            velocity_sweep: false,
            step_in_place: false,
        }
    }
}

impl GaitClock {
    /// Advances the clock by `dt` under `command`: restarts at 0 while standing.
    pub fn advance(&mut self, cfg: &GaitConfig, command: &Command, dt: f64) {
        let speed = command.lin_vel[0].hypot(command.lin_vel[1]);
        self.walking = cfg.step_in_place
            || speed > cfg.command_threshold
            || command.yaw_rate.abs() > cfg.command_threshold;
        self.phase = if self.walking {
            (self.phase + dt / cfg.period_s).fract()
        } else {
            0.0
        };
    }

    /// Whether foot `f` (0 left, 1 right) should be in stance now.
    pub fn stance(&self, cfg: &GaitConfig, f: usize) -> bool {
        !self.walking || (self.phase + 0.5 * f as f64).fract() < cfg.stance_fraction
    }

    /// Swing bump of foot `f`: sin(π s) over its swing progress s ∈ [0, 1), 0 in stance and
    /// while standing.
    pub fn swing_bump(&self, cfg: &GaitConfig, f: usize) -> f64 {
        if self.stance(cfg, f) {
            return 0.0;
        }
        let phase = (self.phase + 0.5 * f as f64).fract();
        let s = (phase - cfg.stance_fraction) / (1.0 - cfg.stance_fraction);
        (std::f64::consts::PI * s).sin()
    }

    /// Reference offsets from the default pose of foot `f`'s hip pitch, knee and ankle pitch
    /// (rad): a flexion of the swing leg that keeps the sole parallel to the pelvis
    /// (−A, +2A, −A sum to 0), zero in stance.
    pub fn leg_reference_offsets(&self, cfg: &GaitConfig, f: usize) -> [f64; 3] {
        let a = cfg.swing_joint_amplitude * self.swing_bump(cfg, f);
        [-a, 2.0 * a, -a]
    }

    /// Sweep shape of foot `f` ∈ [−1, 1]: +1 → −1 linearly over the stance (the planted foot
    /// moves back under a pelvis that moves forward), −1 → +1 over the swing along
    /// (1 − cos πw)/2, so it is continuous; 0 while standing.
    pub fn sweep(&self, cfg: &GaitConfig, f: usize) -> f64 {
        if !self.walking {
            return 0.0;
        }
        let phase = (self.phase + 0.5 * f as f64).fract();
        if phase < cfg.stance_fraction {
            1.0 - 2.0 * phase / cfg.stance_fraction
        } else {
            let w = (phase - cfg.stance_fraction) / (1.0 - cfg.stance_fraction);
            -1.0 + (1.0 - (std::f64::consts::PI * w).cos())
        }
    }

    /// Reference offsets from the default pose of foot `f`'s [`LEG_REFERENCE_JOINTS`] (rad):
    /// the swing flexion of [`Self::leg_reference_offsets`], plus with `velocity_sweep` the
    /// feet placed by the command: during a stance of `stance_fraction · period_s` the pelvis
    /// covers `v · stance_fraction · period_s`, so each foot sweeps ±half of that relative to
    /// its hip (`D · sweep`), set by the hip (pitch −asin(x/ℓ), roll asin(y/ℓ), as a rotation
    /// of a vertical leg of length ℓ) with the ankle turning back by as much so the sole stays
    /// level, and the hip yaw sweeping ±ω · stance_fraction · period_s / 2.
    pub fn leg_reference(
        &self,
        cfg: &GaitConfig,
        f: usize,
        command: &Command,
        leg_length_m: f64,
    ) -> [f64; 6] {
        let [hip, knee, ankle] = self.leg_reference_offsets(cfg, f);
        let mut out = [hip, knee, ankle, 0.0, 0.0, 0.0];
        if !cfg.velocity_sweep || !self.walking {
            return out;
        }
        let stance_s = cfg.stance_fraction * cfg.period_s;
        let s = self.sweep(cfg, f);
        let lever = |d: f64| (d / leg_length_m).clamp(-0.9, 0.9).asin();
        let pitch = -lever(0.5 * command.lin_vel[0] * stance_s * s);
        let roll = lever(0.5 * command.lin_vel[1] * stance_s * s);
        out[0] += pitch;
        out[2] -= pitch;
        out[3] += roll;
        out[4] -= roll;
        out[5] = 0.5 * command.yaw_rate * stance_s * s;
        out
    }
}

impl ObsTerm {
    /// Width of the term.
    pub fn dim(self, model: &Model, interface: Interface, n_perturbed: usize) -> usize {
        let nj = model.n_joints();
        match self {
            ObsTerm::BaseAngVel | ObsTerm::ProjectedGravity | ObsTerm::BaseLinVel => 3,
            ObsTerm::JointPos | ObsTerm::JointVel | ObsTerm::PrevActions => nj,
            ObsTerm::Command => Command::obs_len(interface),
            ObsTerm::ExternalForces => 3 * n_perturbed,
            ObsTerm::Friction => 1,
            ObsTerm::GaitPhase => 3,
            ObsTerm::Payload => 4,
            ObsTerm::FootContacts => 2,
            ObsTerm::HandPos => 6,
            ObsTerm::ArmReference | ObsTerm::ArmFeedforward => 2 * ARM_DOF,
            ObsTerm::RootPosError => 2,
            ObsTerm::RootHeadingError => 1,
        }
    }

    /// Writes the term's values.
    pub fn write(self, v: &EnvView<'_>, t: &TermInputs<'_>, out: &mut [f32]) {
        let put3 = |out: &mut [f32], x: [f64; 3]| {
            out[..3].iter_mut().zip(x).for_each(|(o, x)| *o = x as f32)
        };
        match self {
            ObsTerm::BaseAngVel => put3(out, v.base_ang_vel_body()),
            ObsTerm::ProjectedGravity => put3(out, v.projected_gravity()),
            ObsTerm::BaseLinVel => put3(out, v.base_lin_vel_body()),
            ObsTerm::JointPos => {
                for (j, o) in out.iter_mut().enumerate().take(t.default_q.len()) {
                    *o = (v.q(j) - t.default_q[j]) as f32;
                }
            }
            ObsTerm::JointVel => {
                for (j, o) in out.iter_mut().enumerate().take(t.default_q.len()) {
                    *o = v.qd(j) as f32;
                }
            }
            ObsTerm::PrevActions => out[..t.prev_action.len()].copy_from_slice(t.prev_action),
            ObsTerm::GaitPhase => {
                let (sin, cos) = (std::f64::consts::TAU * t.gait.phase).sin_cos();
                let on = if t.gait.walking { 1.0 } else { 0.0 };
                out[..3].copy_from_slice(&[(on * sin) as f32, (on * cos) as f32, on as f32]);
            }
            ObsTerm::Command => t.command.write_obs(t.interface, out),
            ObsTerm::ExternalForces => {
                for (i, &b) in t.perturbed_bodies.iter().enumerate() {
                    let f = v.data.external_wrench(v.env, b)[0].map(|x| x as f64);
                    put3(&mut out[3 * i..], v.world_to_heading(f));
                }
            }
            ObsTerm::Friction => out[0] = t.friction as f32,
            ObsTerm::Payload => out[..4]
                .iter_mut()
                .zip(t.payload)
                .for_each(|(o, x)| *o = x as f32),
            ObsTerm::FootContacts => {
                for f in 0..2 {
                    out[f] = if foot_in_contact(v, t.foot_candidates[f]) {
                        1.0
                    } else {
                        0.0
                    };
                }
            }
            ObsTerm::HandPos => {
                for h in 0..2 {
                    put3(&mut out[3 * h..], v.frame_pos_heading(t.hand_frames[h]));
                }
            }
            ObsTerm::ArmReference => {
                out[..2 * ARM_DOF].fill(0.0);
                if let Some(r) = &t.arm_reference {
                    for h in 0..2 {
                        for k in 0..ARM_DOF {
                            let j = r.joints[h][k];
                            out[h * ARM_DOF + k] = (r.q[h][k] - t.default_q[j]) as f32;
                        }
                    }
                }
            }
            ObsTerm::RootPosError => {
                let e = root_error_heading(v, t.root_ref_xy);
                out[0] = e[0] as f32;
                out[1] = e[1] as f32;
            }
            ObsTerm::RootHeadingError => {
                out[0] = t
                    .root_ref_heading
                    .map_or(0.0, |r| wrap_angle(r - v.heading()) as f32);
            }
            ObsTerm::ArmFeedforward => {
                out[..2 * ARM_DOF].fill(0.0);
                if let Some(offset) = &t.arm_feedforward_offset {
                    for h in 0..2 {
                        for k in 0..ARM_DOF {
                            out[h * ARM_DOF + k] = offset[h][k] as f32;
                        }
                    }
                }
            }
        }
    }
}

/// Whether any of a foot's contact candidates carries a normal force.
pub fn foot_in_contact(v: &EnvView<'_>, candidates: &[usize]) -> bool {
    let s = v.state.stride;
    candidates
        .iter()
        .any(|&c| v.data.contact_normal_force[c * s + v.env] > 1.0)
}

/// Reward weights and kernel widths (a term with weight 0 is skipped).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// exp(−‖Δp_hand‖² / σ²), averaged over hands.
    pub hand_pos: f64,
    /// σ of the hand position kernel (m).
    pub hand_pos_sigma: f64,
    /// A second, narrow hand position kernel exp(−‖Δp_hand‖² / σ_fine²): the wide one gives a
    /// gradient from far away, this one rewards the last centimetres.
    pub hand_pos_fine: f64,
    /// σ_fine (m).
    pub hand_pos_fine_sigma: f64,
    /// exp(−angle² / σ²), averaged over hands.
    pub hand_ori: f64,
    /// σ of the hand orientation kernel (rad).
    pub hand_ori_sigma: f64,
    /// exp(−‖Δv_xy‖² / σ²) of the root planar velocity (heading frame).
    pub root_lin_vel: f64,
    /// σ (m/s).
    pub root_lin_vel_sigma: f64,
    /// exp(−Δω_z² / σ²).
    pub yaw_rate: f64,
    /// σ (rad/s).
    pub yaw_rate_sigma: f64,
    /// exp(−Δh² / σ²) of the root height.
    pub height: f64,
    /// σ (m).
    pub height_sigma: f64,
    /// exp(−‖Δp_foot‖² / σ²) (5-kp).
    pub foot_pos: f64,
    /// σ (m).
    pub foot_pos_sigma: f64,
    /// −‖a_t − a_{t−1}‖².
    pub action_rate: f64,
    /// −‖τ‖² (N·m)².
    pub torques: f64,
    /// −Σ max(0, |q − mid| − 0.95·half range) (rad).
    pub joint_limits: f64,
    /// −Σ over feet in contact of their horizontal speed² (m/s)².
    pub foot_slip: f64,
    /// Constant reward for being alive.
    pub alive: f64,
    /// Per foot, 1/2 when its contact state matches the gait clock (both feet down when standing).
    pub gait_contact: f64,
    /// −Σ over swing feet (walking, not in contact) of (z − z_stand − clearance)² (m²).
    pub swing_height: f64,
    /// −v_z² of the base (m/s)².
    pub lin_vel_z: f64,
    /// −‖ω_xy‖² of the base (rad/s)².
    pub ang_vel_xy: f64,
    /// −‖g_xy‖² of the projected gravity (tilt).
    pub orientation: f64,
    /// −‖q̇‖² (rad/s)².
    pub joint_vel: f64,
    /// Penalty on termination (not on time-out).
    pub termination: f64,
    /// Per touchdown while walking, `min(t_air, 2 t*) − t*` with t* =
    /// `feet_air_time_target_s` (the legged_gym / official CEER2 feet-air-time term, saturated):
    /// a foot that skims the ground makes many short "steps", each costing about t*, and a real
    /// swing of t* or longer pays. The official backbone weights it 10.
    pub feet_air_time: f64,
    /// t* of [`Self::feet_air_time`] (s).
    pub feet_air_time_target_s: f64,
    /// While walking, mean over the feet of exp(−(z_f − z_ref,f)² / σ²), with z_ref the
    /// standing foot height plus `gait.swing_height_m` × the clock's swing bump (0 in stance):
    /// a foot height reference from the gait clock. Unlike `swing_height` (which only sees feet
    /// already off the ground) it pays nothing for a foot that stays down through its swing, so
    /// a skating gait cannot collect it.
    pub foot_height_ref: f64,
    /// σ of [`Self::foot_height_ref`] (m).
    pub foot_height_ref_sigma: f64,
    /// mean_j exp(−(q_j − q_ref,j)² / σ²) over the 14 arm joints, towards the arm reference of
    /// reachable hand targets (0 without one).
    pub arm_joint_pos: f64,
    /// σ of the arm joint kernel (rad).
    pub arm_joint_pos_sigma: f64,
    /// mean_j exp(−(q_j − q_default,j)² / σ²) over the waist joints (yaw, roll, pitch): the hand
    /// targets live in the pelvis heading frame with the torso upright on it, so a bent waist
    /// moves every hand away from its target.
    pub waist_joint_pos: f64,
    /// σ of the waist joint kernel (rad).
    pub waist_joint_pos_sigma: f64,
    /// mean_j exp(−(q_j − q_ref,j)² / σ²) over the six sagittal leg joints (all twelve
    /// [`LEG_REFERENCE_JOINTS`] with `gait.velocity_sweep`), towards the default pose plus the
    /// gait clock's reference ([`GaitClock::leg_reference`]): a
    /// stepping prior in joint space, as Humanoid-Gym's reference-joint reward, that gives
    /// walking commands a gradient before any step has succeeded.
    pub leg_gait_ref: f64,
    /// σ of the leg reference kernel (rad).
    pub leg_gait_ref_sigma: f64,
    /// exp(−‖p_ref − p_root‖² / σ²) of the pelvis's planar position against the root position
    /// reference: the commanded velocity integrated in the robot's heading frame, kept within
    /// `commands.root_leash_m` of the robot. The velocity kernel pays standing still a constant
    /// share under a walking command; against a moving reference the error grows each second
    /// the robot stays behind, as in the official backbone's root position tracking.
    pub root_pos: f64,
    /// σ of the root position kernel (m).
    pub root_pos_sigma: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            hand_pos: 1.0,
            hand_pos_sigma: 0.1,
            hand_pos_fine: 0.0,
            hand_pos_fine_sigma: 0.07,
            hand_ori: 0.5,
            hand_ori_sigma: 0.5,
            root_lin_vel: 1.0,
            root_lin_vel_sigma: 0.25,
            yaw_rate: 0.5,
            yaw_rate_sigma: 0.5,
            height: 0.5,
            height_sigma: 0.05,
            foot_pos: 0.0,
            foot_pos_sigma: 0.1,
            action_rate: -0.01,
            torques: -1e-5,
            joint_limits: -1.0,
            foot_slip: -0.1,
            alive: 0.5,
            gait_contact: 0.0,
            swing_height: 0.0,
            lin_vel_z: 0.0,
            ang_vel_xy: 0.0,
            orientation: 0.0,
            joint_vel: 0.0,
            termination: -10.0,
            feet_air_time: 0.0,
            feet_air_time_target_s: 0.3,
            foot_height_ref: 0.0,
            foot_height_ref_sigma: 0.03,
            arm_joint_pos: 0.0,
            arm_joint_pos_sigma: 0.3,
            waist_joint_pos: 0.0,
            waist_joint_pos_sigma: 0.2,
            leg_gait_ref: 0.0,
            leg_gait_ref_sigma: 0.3,
            root_pos: 0.0,
            root_pos_sigma: 0.3,
        }
    }
}

/// Reward terms of one environment, in the same order as [`REWARD_NAMES`].
pub const REWARD_NAMES: [&str; N_REWARD_TERMS] = [
    "hand_pos",
    "hand_pos_fine",
    "hand_ori",
    "root_lin_vel",
    "yaw_rate",
    "height",
    "foot_pos",
    "action_rate",
    "torques",
    "joint_limits",
    "foot_slip",
    "alive",
    "gait_contact",
    "swing_height",
    "lin_vel_z",
    "ang_vel_xy",
    "orientation",
    "joint_vel",
    "arm_joint_pos",
    "waist_joint_pos",
    "leg_gait_ref",
    "root_pos",
    "feet_air_time",
    "foot_height_ref",
];

/// Number of reward terms.
pub const N_REWARD_TERMS: usize = 24;

/// Names of [`crate::env::Episode::foot_loaded_fraction`] in the training metrics: the share of
/// the episode's policy steps in which the left and the right foot carried load (a gait that
/// steps unloads each foot for part of its cycle; one that slides keeps both at 1). Logged
/// under these names as they are, not as rewards.
pub const EPISODE_STAT_NAMES: [&str; 2] = ["stat/left_foot_loaded", "stat/right_foot_loaded"];

/// The per-episode reward sums an ended [`crate::env::Episode`] reports: the terms of
/// [`REWARD_NAMES`] (each × the policy dt, as in the reward), then `termination` (the termination
/// penalty, and the whole reward of a step whose reward was not finite). They add up to the
/// episode's return.
pub const EPISODE_REWARD_NAMES: [&str; REWARD_NAMES.len() + 1] = {
    let mut out = ["termination"; REWARD_NAMES.len() + 1];
    let mut i = 0;
    while i < REWARD_NAMES.len() {
        out[i] = REWARD_NAMES[i];
        i += 1;
    }
    out
};

/// Adds one policy step to the per-episode sums laid out as [`EPISODE_REWARD_NAMES`]: each of
/// `terms` × `dt` (skipped when `None`, a step whose reward was not finite), and
/// `termination_reward` (what the step adds beyond the terms: the penalty of a fall, or the
/// replacement reward of a non-finite step).
pub fn add_episode_terms(
    sums: &mut [f64; EPISODE_REWARD_NAMES.len()],
    terms: Option<&[f64; REWARD_NAMES.len()]>,
    dt: f64,
    termination_reward: f64,
) {
    if let Some(terms) = terms {
        for (sum, t) in sums.iter_mut().zip(terms) {
            *sum += t * dt;
        }
    }
    sums[REWARD_NAMES.len()] += termination_reward;
}

fn kernel(err_sq: f64, sigma: f64) -> f64 {
    (-err_sq / (sigma * sigma)).exp()
}

fn dist_sq(a: [f64; 3], b: [f64; 3]) -> f64 {
    DVec3::from(a).distance_squared(DVec3::from(b))
}

/// The weighted reward terms of one environment (multiply by dt outside if desired).
pub fn reward_terms(
    cfg: &RewardConfig,
    v: &EnvView<'_>,
    t: &TermInputs<'_>,
    torques: &[f32],
) -> [f64; N_REWARD_TERMS] {
    let c = t.command;
    let mut hand_pos = 0.0;
    let mut hand_pos_fine = 0.0;
    let mut hand_ori = 0.0;
    for h in 0..2 {
        let err_sq = dist_sq(v.frame_pos_heading(t.hand_frames[h]), c.hand_pos[h]);
        hand_pos += 0.5 * kernel(err_sq, cfg.hand_pos_sigma);
        hand_pos_fine += 0.5 * kernel(err_sq, cfg.hand_pos_fine_sigma);
        let angle = quat_angle(v.frame_quat_heading(t.hand_frames[h]), c.hand_quat[h]);
        hand_ori += 0.5 * kernel(angle * angle, cfg.hand_ori_sigma);
    }
    let r = v.base_rot();
    let lin_world = mat_vec(&r, v.base_lin_vel_body());
    let lin_heading = v.world_to_heading(lin_world);
    let vel_err = (lin_heading[0] - c.lin_vel[0]).powi(2) + (lin_heading[1] - c.lin_vel[1]).powi(2);
    let yaw_rate = mat_vec(&r, v.base_ang_vel_body())[2];
    let height = v.base_pos_world()[2];
    let mut foot_pos = 0.0;
    if t.interface == Interface::Kp5 {
        for f in 0..2 {
            foot_pos += 0.5
                * kernel(
                    dist_sq(v.frame_pos_heading(t.foot_frames[f]), c.foot_pos[f]),
                    cfg.foot_pos_sigma,
                );
        }
    }
    let action_rate: f64 = t
        .prev_action
        .iter()
        .zip(t.prev_prev_action)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    let torque_sq: f64 = torques.iter().map(|x| (*x as f64).powi(2)).sum();
    let limits: f64 = v
        .model
        .joints
        .iter()
        .enumerate()
        .filter(|(_, j)| j.lower.is_finite())
        .map(|(i, j)| {
            let mid = 0.5 * (j.lower + j.upper);
            let half = 0.5 * (j.upper - j.lower);
            ((v.q(i) - mid).abs() - 0.95 * half).max(0.0)
        })
        .sum();
    let mut slip = 0.0;
    let mut gait = 0.0;
    let mut swing = 0.0;
    for f in 0..2 {
        let contact = foot_in_contact(v, t.foot_candidates[f]);
        if contact {
            slip += t.foot_speed_sq[f];
        }
        if contact == t.gait.stance(t.gait_cfg, f) {
            gait += 0.5;
        }
        if t.gait.walking && !contact {
            let z = v.frame_pos_world(t.foot_frames[f])[2];
            swing += (z - t.foot_z_stand - t.gait_cfg.swing_height_m).powi(2);
        }
    }
    let ang_body = v.base_ang_vel_body();
    let g = v.projected_gravity();
    let joint_vel_sq: f64 = (0..v.model.n_joints()).map(|j| v.qd(j).powi(2)).sum();
    let waist = t
        .waist_joints
        .iter()
        .map(|&j| kernel((v.q(j) - t.default_q[j]).powi(2), cfg.waist_joint_pos_sigma))
        .sum::<f64>()
        / t.waist_joints.len().max(1) as f64;
    // One kernel per joint, averaged: a kernel of the summed error is flat (no gradient) as soon
    // as a few joints are far from the reference, which is where an untrained arm starts.
    let arm_joint_pos = t.arm_reference.as_ref().map_or(0.0, |r| {
        (0..2)
            .flat_map(|h| (0..ARM_DOF).map(move |k| (h, k)))
            .map(|(h, k)| {
                kernel(
                    (v.q(r.joints[h][k]) - r.q[h][k]).powi(2),
                    cfg.arm_joint_pos_sigma,
                )
            })
            .sum::<f64>()
            / (2 * ARM_DOF) as f64
    });
    let n_ref = if t.gait_cfg.velocity_sweep { 6 } else { 3 };
    let leg_gait_ref = (0..2)
        .flat_map(|f| {
            let offsets = t.gait.leg_reference(t.gait_cfg, f, c, t.leg_length_m);
            (0..n_ref).map(move |k| (t.leg_joints[f][k], offsets[k]))
        })
        .map(|(j, offset)| {
            kernel(
                (v.q(j) - t.default_q[j] - offset).powi(2),
                cfg.leg_gait_ref_sigma,
            )
        })
        .sum::<f64>()
        / (2 * n_ref) as f64;
    [
        cfg.hand_pos * hand_pos,
        cfg.hand_pos_fine * hand_pos_fine,
        cfg.hand_ori * hand_ori,
        cfg.root_lin_vel * kernel(vel_err, cfg.root_lin_vel_sigma),
        cfg.yaw_rate * kernel((yaw_rate - c.yaw_rate).powi(2), cfg.yaw_rate_sigma),
        cfg.height * kernel((height - c.height).powi(2), cfg.height_sigma),
        cfg.foot_pos * foot_pos,
        cfg.action_rate * action_rate,
        cfg.torques * torque_sq,
        cfg.joint_limits * limits,
        cfg.foot_slip * slip,
        cfg.alive,
        cfg.gait_contact * gait,
        cfg.swing_height * swing,
        cfg.lin_vel_z * lin_world[2].powi(2),
        cfg.ang_vel_xy * (ang_body[0].powi(2) + ang_body[1].powi(2)),
        cfg.orientation * (g[0].powi(2) + g[1].powi(2)),
        cfg.joint_vel * joint_vel_sq,
        cfg.arm_joint_pos * arm_joint_pos,
        cfg.waist_joint_pos * waist,
        cfg.leg_gait_ref * leg_gait_ref,
        cfg.root_pos * kernel(root_error_sq(v, t.root_ref_xy), cfg.root_pos_sigma),
        cfg.feet_air_time * feet_air_time(cfg, t),
        cfg.foot_height_ref * foot_height_ref(cfg, v, t),
    ]
}

/// Σ over feet touching down now of `min(t_air, 2 t*) − t*`, 0 while standing
/// ([`RewardConfig::feet_air_time`]).
fn feet_air_time(cfg: &RewardConfig, t: &TermInputs<'_>) -> f64 {
    if !t.gait.walking {
        return 0.0;
    }
    let target = cfg.feet_air_time_target_s;
    t.touchdown_air_s
        .iter()
        .flatten()
        .map(|air| air.min(2.0 * target) - target)
        .sum()
}

/// Mean over the feet of exp(−(z_f − z_ref,f)² / σ²) while walking, 0 while standing
/// ([`RewardConfig::foot_height_ref`]).
fn foot_height_ref(cfg: &RewardConfig, v: &EnvView<'_>, t: &TermInputs<'_>) -> f64 {
    if !t.gait.walking {
        return 0.0;
    }
    (0..2)
        .map(|f| {
            let z = v.frame_pos_world(t.foot_frames[f])[2];
            let z_ref =
                t.foot_z_stand + t.gait_cfg.swing_height_m * t.gait.swing_bump(t.gait_cfg, f);
            0.5 * kernel((z - z_ref).powi(2), cfg.foot_height_ref_sigma)
        })
        .sum()
}

/// ‖p_ref − p_root‖² in the plane (m²).
pub fn root_error_sq(v: &EnvView<'_>, root_ref_xy: [f64; 2]) -> f64 {
    let p = v.base_pos_world();
    (root_ref_xy[0] - p[0]).powi(2) + (root_ref_xy[1] - p[1]).powi(2)
}

/// p_ref − p_root in the heading frame, xy (m).
pub fn root_error_heading(v: &EnvView<'_>, root_ref_xy: [f64; 2]) -> [f64; 2] {
    let p = v.base_pos_world();
    let d = v.world_to_heading([root_ref_xy[0] - p[0], root_ref_xy[1] - p[1], 0.0]);
    [d[0], d[1]]
}

/// `angle` wrapped to (−π, π] (rad).
pub fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}

/// Advances a heading reference (world yaw, rad) by one policy step of `dt` at the commanded
/// `yaw_rate` (rad/s), then pulls it back to within `leash_rad` of the robot's `heading` (so a
/// robot that fell behind its turn is not chasing a heading it can never reach). The result is
/// wrapped to (−π, π].
pub fn advance_heading_reference(
    reference: f64,
    heading: f64,
    yaw_rate: f64,
    dt: f64,
    leash_rad: f64,
) -> f64 {
    let error = wrap_angle(reference + yaw_rate * dt - heading);
    wrap_angle(heading + error.clamp(-leash_rad, leash_rad))
}

/// Advances a root position reference by one policy step of `dt`: it moves by the commanded
/// planar velocity `lin_vel_heading` (heading frame) turned into the world by `heading` (rad:
/// the robot's, or the heading reference's), then is pulled back to within `leash_m` of the pelvis at `pos_xy`
/// (so a robot that fell far behind is not chasing a point it can never reach).
pub fn advance_root_reference(
    root_ref_xy: [f64; 2],
    pos_xy: [f64; 2],
    heading: f64,
    lin_vel_heading: [f64; 2],
    dt: f64,
    leash_m: f64,
) -> [f64; 2] {
    let (s, c) = heading.sin_cos();
    let v = lin_vel_heading;
    let moved = [
        root_ref_xy[0] + (c * v[0] - s * v[1]) * dt,
        root_ref_xy[1] + (s * v[0] + c * v[1]) * dt,
    ];
    let d = [moved[0] - pos_xy[0], moved[1] - pos_xy[1]];
    let dist = d[0].hypot(d[1]);
    if dist > leash_m && dist > 0.0 {
        let k = leash_m / dist;
        [pos_xy[0] + d[0] * k, pos_xy[1] + d[1] * k]
    } else {
        moved
    }
}

/// Termination thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TerminationConfig {
    /// Fall when the pelvis is below this height (m).
    pub min_height: f64,
    /// Fall when the base tilts more than this from upright (rad).
    pub max_tilt: f64,
    /// Episode length (s) before a time-out.
    pub episode_s: f64,
    /// Tracking termination (0 = off): the episode ends when the mean hand position error
    /// (heading frame) has stayed above this (m) for longer than `hand_error_grace_s`. The
    /// official CEER2 backbone terminates on its tracking error the same way: a hand that
    /// yields to a push loses the rest of the episode, which makes resisting worth learning.
    /// Training only: evaluations count falls, so they switch it off.
    pub hand_error_m: f64,
    /// How long (s) the hand error may stay above `hand_error_m` before the episode ends.
    pub hand_error_grace_s: f64,
    /// Root tracking termination (0 = off): the episode ends when the pelvis is farther than
    /// this (m) from the root position reference (`RewardConfig::root_pos`), i.e. when it has
    /// not followed a walking command. Training only, like `hand_error_m`.
    pub root_error_m: f64,
}

impl Default for TerminationConfig {
    fn default() -> Self {
        Self {
            min_height: 0.45,
            max_tilt: 1.0,
            episode_s: 20.0,
            hand_error_m: 0.0,
            hand_error_grace_s: 0.5,
            root_error_m: 0.0,
        }
    }
}

/// Mean over both hands of the hand position error to the command (heading frame, m).
pub fn mean_hand_error_m(v: &EnvView<'_>, hand_frames: [usize; 2], command: &Command) -> f64 {
    (0..2)
        .map(|h| dist_sq(v.frame_pos_heading(hand_frames[h]), command.hand_pos[h]).sqrt())
        .sum::<f64>()
        / 2.0
}

/// Whether the environment has fallen (height or tilt) or its state is not finite.
pub fn terminated(cfg: &TerminationConfig, v: &EnvView<'_>) -> bool {
    let tilt = v.tilt_rad();
    let h = v.base_pos_world()[2];
    v.data.nonfinite[v.env] || !h.is_finite() || h < cfg.min_height || tilt > cfg.max_tilt
}
