//! The paper's EE–root command interface and smooth random command generators.
//!
//! **3-kp**: the root's planar velocity `(vx, vy)` and yaw rate in the heading frame, its height
//! above the ground, and both hands' positions and orientations in the root's heading frame (origin
//! at the pelvis, z up, x along the pelvis heading). **5-kp** adds both feet's positions in the
//! same frame. The heading frame (yaw only) rather than the full pelvis frame keeps hand targets
//! independent of small pelvis tilts, as in the EE–root interface of CEER / GentleHumanoid.
//!
//! Generators draw a new goal per environment every `resample_s` seconds and move the current
//! command towards it at bounded speed, so trajectories are smooth; standing and walking modes
//! are drawn per resample.

use std::sync::Arc;

use ceer_sim::rng::SplitMix64;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::geometry::{quat_from_axis_angle, quat_mul, quat_to_mat, rotate_towards};
use crate::reach::{ArmQ, ArmWorkspace, step_towards};

/// How hand goals are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum HandTargets {
    /// Positions uniform in the box, orientations a random rotation of at most
    /// `max_hand_rotation` from the default; the target moves in a straight line at
    /// `hand_speed`. Part of the box is out of the arm's reach.
    #[default]
    Box,
    /// Arm configurations whose hand lies in the box ([`crate::reach`]): every target is
    /// reachable; the arm reference moves in joint space at `hand_speed[1]` rad/s.
    Reachable,
}

/// Which keypoints are commanded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Interface {
    /// Root + two hands.
    #[default]
    #[serde(rename = "3kp")]
    Kp3,
    /// Root + two hands + two feet.
    #[serde(rename = "5kp")]
    Kp5,
}

/// An axis-aligned box `[lo, hi]` per axis (m).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Range3 {
    /// Lower corner.
    pub lo: [f64; 3],
    /// Upper corner.
    pub hi: [f64; 3],
}

/// Command generator settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommandConfig {
    /// 3-kp or 5-kp.
    pub interface: Interface,
    /// Range of the time between goal draws (s).
    pub resample_s: [f64; 2],
    /// Probability that a draw is a walking command (else standing: zero velocity).
    pub walk_probability: f64,
    /// Largest commanded planar speed per axis when walking (m/s).
    pub max_lin_vel: [f64; 2],
    /// Largest commanded yaw rate when walking (rad/s).
    pub max_yaw_rate: f64,
    /// Range of the commanded root height (m).
    pub height: [f64; 2],
    /// Left-hand target box in the heading frame (m); the right hand's is its mirror in y.
    pub left_hand_box: Range3,
    /// Largest rotation of a hand target away from its nominal orientation (rad).
    pub max_hand_rotation: f64,
    /// Largest speed of a hand target (m/s) and of its rotation (rad/s).
    pub hand_speed: [f64; 2],
    /// Left-foot target box (5-kp) in the heading frame (m); the right foot's mirrors it.
    pub left_foot_box: Range3,
    /// How hand goals are drawn (`box` or `reachable`).
    pub hand_targets: HandTargets,
    /// The root position reference (`rewards.root_pos`) stays within this distance of the
    /// pelvis (m).
    pub root_leash_m: f64,
    /// 0 (off): the root position reference advances in the robot's own heading frame, so a
    /// robot that turns against its yaw command turns its reference with it. Above 0: a heading
    /// reference integrates the yaw command, is held within this angle of the robot's heading
    /// (rad), and the root position reference advances in its frame instead, so that turning
    /// the wrong way moves the pelvis away from the reference (the official backbone tracks its
    /// motion's root heading the same way).
    #[serde(default)]
    pub heading_leash_rad: f64,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            interface: Interface::Kp3,
            resample_s: [2.0, 5.0],
            walk_probability: 0.3,
            max_lin_vel: [0.5, 0.3],
            max_yaw_rate: 0.5,
            height: [0.72, 0.80],
            // Box widths 0.5 / 0.5 / 0.55 m, so that smooth trajectories inside span ≥ 0.4 m per axis
            // between P5 and P95, as the paper's motion corpus does.
            left_hand_box: Range3 {
                lo: [0.0, -0.02, -0.20],
                hi: [0.50, 0.48, 0.35],
            },
            max_hand_rotation: 0.6,
            hand_speed: [0.5, 1.5],
            left_foot_box: Range3 {
                lo: [-0.10, 0.08, -0.80],
                hi: [0.15, 0.20, -0.70],
            },
            hand_targets: HandTargets::Box,
            root_leash_m: 0.5,
            heading_leash_rad: 0.0,
        }
    }
}

/// The commanded targets of one environment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Planar root velocity in the heading frame (m/s).
    pub lin_vel: [f64; 2],
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Root height above the ground (m).
    pub height: f64,
    /// Hand positions in the heading frame (left, right) (m).
    pub hand_pos: [[f64; 3]; 2],
    /// Hand orientations in the heading frame (w, x, y, z).
    pub hand_quat: [[f64; 4]; 2],
    /// Foot positions in the heading frame (5-kp only) (m).
    pub foot_pos: [[f64; 3]; 2],
}

impl Command {
    /// Number of observation values of a command for `interface`.
    pub fn obs_len(interface: Interface) -> usize {
        4 + 2 * (3 + 6) + if interface == Interface::Kp5 { 6 } else { 0 }
    }

    /// Writes the command as observation values: velocities, yaw rate, height, hand positions,
    /// hand orientations as the first two columns of their rotation matrices (a continuous 6-D
    /// representation), and the feet for 5-kp.
    pub fn write_obs(&self, interface: Interface, out: &mut [f32]) {
        let mut k = 0;
        let mut push = |v: f64| {
            out[k] = v as f32;
            k += 1;
        };
        push(self.lin_vel[0]);
        push(self.lin_vel[1]);
        push(self.yaw_rate);
        push(self.height);
        for h in 0..2 {
            self.hand_pos[h].iter().for_each(|v| push(*v));
        }
        for h in 0..2 {
            let r = quat_to_mat(self.hand_quat[h]);
            for col in 0..2 {
                (0..3).for_each(|row| push(r[row][col]));
            }
        }
        if interface == Interface::Kp5 {
            for f in 0..2 {
                self.foot_pos[f].iter().for_each(|v| push(*v));
            }
        }
    }
}

/// The nominal (default-pose) targets the generators centre on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Nominal {
    /// Hand orientations at the default pose, heading frame.
    pub hand_quat: [[f64; 4]; 2],
    /// Hand positions at the default pose, heading frame.
    pub hand_pos: [[f64; 3]; 2],
    /// Foot positions at the default pose, heading frame.
    pub foot_pos: [[f64; 3]; 2],
    /// Root height at the default pose.
    pub height: f64,
}

impl Nominal {
    /// The standing command at the default pose.
    pub fn command(&self) -> Command {
        Command {
            lin_vel: [0.0; 2],
            yaw_rate: 0.0,
            height: self.height,
            hand_pos: self.hand_pos,
            hand_quat: self.hand_quat,
            foot_pos: self.foot_pos,
        }
    }
}

/// Per-environment generator state (serialisable for resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandState {
    /// The current command.
    pub current: Command,
    /// The goal it moves towards.
    pub goal: Command,
    /// Seconds until the next draw.
    pub until_resample: f64,
    /// This environment's random stream.
    pub rng_state: u64,
    /// Reachable hand targets: the arm reference the current hand command is the pose of.
    #[serde(default)]
    pub arm_q: ArmQ,
    /// Reachable hand targets: the arm configuration of the goal.
    #[serde(default)]
    pub arm_q_goal: ArmQ,
}

/// Smooth random commands for a batch of environments.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandGenerator {
    /// Settings.
    pub cfg: CommandConfig,
    /// Default-pose targets.
    pub nominal: Nominal,
    /// One state per environment.
    pub envs: Vec<CommandState>,
    /// Fixed commands, one per environment, that replace the generators while set
    /// ([`CommandGenerator::freeze`]; evaluation).
    #[serde(default)]
    pub frozen: Option<Vec<Command>>,
    /// The arms' reachable goals (`hand_targets = "reachable"`; rebuilt by the environment, not
    /// serialised).
    #[serde(skip)]
    pub workspace: Option<Arc<ArmWorkspace>>,
}

/// The dynamic state of a [`CommandGenerator`]: each environment's generator and the frozen
/// commands (the settings and the workspace come from the environment's config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandSnapshot {
    envs: Vec<CommandState>,
    frozen: Option<Vec<Command>>,
}

impl CommandGenerator {
    /// The generators' dynamic state.
    pub fn snapshot(&self) -> CommandSnapshot {
        CommandSnapshot {
            envs: self.envs.clone(),
            frozen: self.frozen.clone(),
        }
    }

    /// Restores a [`CommandSnapshot`] of as many environments.
    pub fn restore(&mut self, s: CommandSnapshot) -> Result<(), String> {
        self.check_fits(&s)?;
        self.envs = s.envs;
        self.frozen = s.frozen;
        Ok(())
    }

    /// Whether a [`CommandSnapshot`] fits this generator (what [`Self::restore`] checks
    /// before it changes anything).
    pub fn check_fits(&self, s: &CommandSnapshot) -> Result<(), String> {
        if s.envs.len() != self.envs.len() {
            return Err(format!(
                "the command snapshot holds {} environments, this generator {}",
                s.envs.len(),
                self.envs.len()
            ));
        }
        Ok(())
    }
}

fn draw_in(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    rng.range(lo, hi)
}

impl CommandGenerator {
    /// A generator for `n_envs` environments, all starting at the nominal standing command.
    pub fn new(cfg: CommandConfig, nominal: Nominal, n_envs: usize, seed: u64) -> Self {
        Self::new_at(cfg, nominal, n_envs, seed, 0)
    }

    /// [`CommandGenerator::new`] for environments `first_env..first_env + n_envs` of a larger
    /// batch (each environment's stream is keyed by its global index).
    pub fn new_at(
        cfg: CommandConfig,
        nominal: Nominal,
        n_envs: usize,
        seed: u64,
        first_env: usize,
    ) -> Self {
        let envs = (first_env..first_env + n_envs)
            .map(|e| CommandState {
                current: nominal.command(),
                goal: nominal.command(),
                until_resample: 0.0,
                rng_state: seed ^ (0x5851_F42D_4C95_7F2D_u64.wrapping_mul(e as u64 + 1)),
                arm_q: ArmQ::default(),
                arm_q_goal: ArmQ::default(),
            })
            .collect();
        Self {
            cfg,
            nominal,
            envs,
            frozen: None,
            workspace: None,
        }
    }

    /// Draws hand goals from `workspace` from now on (every arm reference restarts at the
    /// default pose).
    pub fn set_workspace(&mut self, workspace: Arc<ArmWorkspace>) {
        for s in &mut self.envs {
            s.arm_q = workspace.default;
            s.arm_q_goal = workspace.default;
        }
        self.workspace = Some(workspace);
    }

    /// Whether the current hand commands are the forward kinematics of the arm references
    /// (reachable targets, not frozen): the environment then writes them with
    /// [`CommandGenerator::set_hand_pose`] after each update.
    pub fn hands_from_arm_reference(&self) -> bool {
        self.workspace.is_some() && self.frozen.is_none()
    }

    /// The arm reference of environment `e` (the default pose's arms without a workspace).
    pub fn arm_reference(&self, e: usize) -> ArmQ {
        self.envs[e].arm_q
    }

    /// Writes hand `h`'s current command pose of environment `e` (heading frame).
    pub fn set_hand_pose(&mut self, e: usize, h: usize, pos: [f64; 3], quat: [f64; 4]) {
        self.envs[e].current.hand_pos[h] = pos;
        self.envs[e].current.hand_quat[h] = quat;
    }

    /// Holds environment `e`'s command at `commands[e]` from now on (`Some`: resets and updates
    /// keep it, no random draws) or returns to the random generators (`None`; each environment
    /// then draws a new goal at its next update). An error when the count is not one per
    /// environment.
    pub fn freeze(&mut self, commands: Option<Vec<Command>>) -> Result<(), String> {
        if let Some(c) = &commands {
            if c.len() != self.envs.len() {
                return Err(format!(
                    "{} commands for {} environments",
                    c.len(),
                    self.envs.len()
                ));
            }
            for (s, c) in self.envs.iter_mut().zip(c) {
                s.current = *c;
                s.goal = *c;
                // A frozen command has no arm reference of its own: the default pose's.
                if let Some(w) = &self.workspace {
                    s.arm_q = w.default;
                    s.arm_q_goal = w.default;
                }
            }
        } else {
            self.envs.iter_mut().for_each(|s| s.until_resample = 0.0);
        }
        self.frozen = commands;
        Ok(())
    }

    /// Restarts environment `e` at the nominal command (on reset); the next update draws a goal.
    /// A frozen environment restarts at its frozen command.
    pub fn reset(&mut self, e: usize) {
        let start = match &self.frozen {
            Some(c) => c[e],
            None => self.nominal.command(),
        };
        let s = &mut self.envs[e];
        s.current = start;
        s.goal = start;
        s.until_resample = 0.0;
        if let Some(w) = &self.workspace {
            s.arm_q = w.default;
            s.arm_q_goal = w.default;
        }
    }

    /// Draws a new goal for environment `e`, with its arm configurations when the hands are
    /// drawn from a workspace.
    fn draw_goal(
        cfg: &CommandConfig,
        nominal: &Nominal,
        workspace: Option<&ArmWorkspace>,
        rng: &mut SplitMix64,
    ) -> (Command, Option<ArmQ>) {
        let walking = rng.uniform() < cfg.walk_probability;
        let (lin_vel, yaw_rate) = if walking {
            (
                [
                    draw_in(rng, -cfg.max_lin_vel[0], cfg.max_lin_vel[0]),
                    draw_in(rng, -cfg.max_lin_vel[1], cfg.max_lin_vel[1]),
                ],
                draw_in(rng, -cfg.max_yaw_rate, cfg.max_yaw_rate),
            )
        } else {
            ([0.0; 2], 0.0)
        };
        let b = &cfg.left_hand_box;
        let mut hand_pos = [[0.0; 3]; 2];
        let mut hand_quat = nominal.hand_quat;
        for (h, sign) in [1.0, -1.0].into_iter().enumerate() {
            let p: [f64; 3] = std::array::from_fn(|k| draw_in(rng, b.lo[k], b.hi[k]));
            hand_pos[h] = [p[0], sign * p[1], p[2]];
            let axis = random_unit(rng);
            let angle = draw_in(rng, 0.0, cfg.max_hand_rotation);
            hand_quat[h] = quat_mul(quat_from_axis_angle(axis, angle), nominal.hand_quat[h]);
        }
        let arm_goal = workspace.map(|w| {
            let mut q = ArmQ::default();
            for h in 0..2 {
                let pose = w.draw(h, rng);
                hand_pos[h] = pose.pos;
                hand_quat[h] = pose.quat;
                q[h] = pose.q;
            }
            q
        });
        let f = &cfg.left_foot_box;
        let mut foot_pos = nominal.foot_pos;
        if cfg.interface == Interface::Kp5 {
            for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
                let p: [f64; 3] = std::array::from_fn(|k| draw_in(rng, f.lo[k], f.hi[k]));
                foot_pos[i] = [p[0], sign * p[1], p[2]];
            }
        }
        let command = Command {
            lin_vel,
            yaw_rate,
            height: draw_in(rng, cfg.height[0], cfg.height[1]),
            hand_pos,
            hand_quat,
            foot_pos,
        };
        (command, arm_goal)
    }

    /// Advances every environment's command by `dt` seconds.
    pub fn update(&mut self, dt: f64) {
        if self.frozen.is_some() {
            return;
        }
        let (cfg, nominal) = (&self.cfg, &self.nominal);
        let workspace = self.workspace.as_deref();
        for s in &mut self.envs {
            s.until_resample -= dt;
            if s.until_resample <= 0.0 {
                let mut rng = SplitMix64::new(s.rng_state);
                let (goal, arm_goal) = Self::draw_goal(cfg, nominal, workspace, &mut rng);
                s.goal = goal;
                if let Some(q) = arm_goal {
                    s.arm_q_goal = q;
                }
                s.until_resample = draw_in(&mut rng, cfg.resample_s[0], cfg.resample_s[1]);
                s.rng_state = rng.next_u64();
                // Velocities and height are commanded directly; hands and feet move smoothly.
                s.current.lin_vel = s.goal.lin_vel;
                s.current.yaw_rate = s.goal.yaw_rate;
                s.current.height = s.goal.height;
            }
            let max_step = cfg.hand_speed[0] * dt;
            for h in 0..2 {
                s.current.foot_pos[h] =
                    move_towards(s.current.foot_pos[h], s.goal.foot_pos[h], max_step);
                if workspace.is_some() {
                    // The hand pose follows from the arm reference (the env's forward kinematics).
                    step_towards(&mut s.arm_q[h], &s.arm_q_goal[h], cfg.hand_speed[1] * dt);
                    continue;
                }
                s.current.hand_pos[h] =
                    move_towards(s.current.hand_pos[h], s.goal.hand_pos[h], max_step);
                s.current.hand_quat[h] = rotate_towards(
                    s.current.hand_quat[h],
                    s.goal.hand_quat[h],
                    cfg.hand_speed[1] * dt,
                );
            }
        }
    }

    /// The current command of environment `e`.
    pub fn command(&self, e: usize) -> &Command {
        &self.envs[e].current
    }
}

/// A direction uniform on the unit sphere (rejection sampling in the unit ball).
fn random_unit(rng: &mut SplitMix64) -> [f64; 3] {
    loop {
        let v = DVec3::from(std::array::from_fn(|_| rng.range(-1.0, 1.0)));
        let n = v.length();
        if n > 1e-3 && n <= 1.0 {
            return (v / n).to_array();
        }
    }
}

/// The point from `a` towards `b` at most `max_step` (m) away: `b` itself when it is that close.
fn move_towards(a: [f64; 3], b: [f64; 3], max_step: f64) -> [f64; 3] {
    let (a, b) = (DVec3::from(a), DVec3::from(b));
    let d = b - a;
    let n = d.length();
    if n <= max_step {
        return b.to_array();
    }
    (a + d * max_step / n).to_array()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nominal() -> Nominal {
        Nominal {
            hand_quat: [[1.0, 0.0, 0.0, 0.0]; 2],
            hand_pos: [[0.2, 0.2, 0.0], [0.2, -0.2, 0.0]],
            foot_pos: [[0.0, 0.12, -0.75], [0.0, -0.12, -0.75]],
            height: 0.78,
        }
    }

    fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * p).round() as usize]
    }

    /// The generated hand trajectories cover the workspace: P5–P95 widths ≥ 0.4 m per axis, as
    /// the paper's motion corpus.
    #[test]
    fn hand_commands_cover_the_workspace_smoothly() {
        let mut g = CommandGenerator::new(CommandConfig::default(), nominal(), 64, 3);
        let dt = 0.02;
        let mut samples = [vec![], vec![], vec![]];
        let mut max_jump: f64 = 0.0;
        for _ in 0..3000 {
            let before: Vec<[f64; 3]> = g.envs.iter().map(|s| s.current.hand_pos[0]).collect();
            g.update(dt);
            for (e, s) in g.envs.iter().enumerate() {
                let p = s.current.hand_pos[0];
                let d = (0..3)
                    .map(|k| (p[k] - before[e][k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                max_jump = max_jump.max(d);
                (0..3).for_each(|k| samples[k].push(p[k]));
            }
        }
        for (k, s) in samples.into_iter().enumerate() {
            let width = percentile(s.clone(), 0.95) - percentile(s, 0.05);
            assert!(width >= 0.4, "axis {k}: P5–P95 width {width}");
        }
        // Smooth: never faster than the configured hand speed.
        assert!(max_jump <= 0.5 * dt + 1e-12, "{max_jump}");
    }

    #[test]
    fn commands_are_deterministic_and_reset_to_nominal() {
        let mut a = CommandGenerator::new(CommandConfig::default(), nominal(), 4, 9);
        let mut b = a.clone();
        for _ in 0..500 {
            a.update(0.02);
            b.update(0.02);
        }
        assert_eq!(a, b);
        a.reset(2);
        assert_eq!(*a.command(2), nominal().command());
    }

    #[test]
    fn command_observation_has_the_documented_width() {
        let c = nominal().command();
        for iface in [Interface::Kp3, Interface::Kp5] {
            let mut out = vec![f32::NAN; Command::obs_len(iface)];
            c.write_obs(iface, &mut out);
            assert!(out.iter().all(|v| v.is_finite()));
        }
        assert_eq!(Command::obs_len(Interface::Kp3), 22);
        assert_eq!(Command::obs_len(Interface::Kp5), 28);
    }
}
