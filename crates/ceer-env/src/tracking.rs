//! Command-tracking evaluation of a policy through a [`G1Env`]: random training commands (with
//! the training pushes and randomisation, or without them for the survival figure), and a few
//! fixed velocity commands.
//!
//! # Random commands ([`run_tracking`])
//! One environment per episode, all run for `episode_s` with the env's automatic resets off; a
//! fall (the env's termination) ends the episode's measurements. Errors are measured from
//! `settle_after_target_s` after each new command target until the next one (the target's
//! velocities and height are stepped, its hands move towards it at the generator's speed, and a
//! policy can't follow a step instantly), against the command the policy sees at that step:
//! - hand position error: `|p_hand − p_cmd|` in the heading frame, mean of both hands (m);
//! - base velocity error: `|v_xy − v_cmd|` of the pelvis velocity in the heading frame (m/s);
//! - yaw-rate error: `|ω_z − ω_cmd|` of the pelvis yaw rate in the world (rad/s);
//! - height error: `|z_pelvis − h_cmd|` (m).
//!
//! # Fixed commands ([`run_fixed_cases`])
//! Stand, 0.3 m/s forward, 0.2 m/s lateral and 0.5 rad/s yaw, one environment each, commands
//! held (hands and height nominal); the achieved heading-frame velocity and yaw rate are averaged
//! over the last `measure_s`, with each foot's loaded share and the mean squared action change
//! (a gait that slides its feet, or vibrates to move, shows in them).
//! [`run_fixed_cases_traced`] also returns every upright step ([`FixedCaseTrace`]: pose,
//! heading reference, velocities, gait phase, foot contacts, yaws and heights, joint positions
//! and actions), which `ceer eval backbone` writes as `fixed_cases_trace.csv`.

use ceer_sim::g1;
use serde::{Deserialize, Serialize};

use crate::commands::Command;
use crate::env::{EnvConfig, EnvError, G1Env};
use crate::geometry::{mat_vec, mat3};
use crate::policy::{EnvPolicy, PolicyError};
use crate::randomize::RandomizeConfig;
use crate::terms::EnvView;
use glam::DVec3;

/// Errors of the tracking evaluation.
#[derive(Debug, thiserror::Error)]
pub enum TrackingError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// A setting is out of range.
    #[error("invalid tracking config: {0}")]
    Invalid(String),
}

/// Settings of [`run_tracking`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingConfig {
    /// Episodes (= environments).
    pub episodes: usize,
    /// Episode length (s).
    pub episode_s: f64,
    /// Time after each new target before errors count (s).
    pub settle_after_target_s: f64,
    /// Seed of the environments (commands, pushes, randomisation).
    pub seed: u64,
    /// Keep the training pushes (at full curriculum scale) and randomisation.
    pub training_disturbances: bool,
    /// Probability that a drawn command walks (`None`: the training config's).
    pub walk_probability: Option<f64>,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            episodes: 100,
            episode_s: 20.0,
            settle_after_target_s: 1.0,
            seed: 12_345,
            training_disturbances: true,
            walk_probability: None,
        }
    }
}

/// What [`run_tracking`] measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackingReport {
    /// Settings of the run.
    pub config: TrackingConfig,
    /// Episodes that fell.
    pub falls: usize,
    /// Fraction of episodes that stayed up for the whole `episode_s`.
    pub upright_fraction: f64,
    /// Mean hand position error, heading frame (m).
    pub hand_pos_err_m: f64,
    /// Mean planar base velocity error, heading frame (m/s).
    pub base_vel_err_heading_mps: f64,
    /// Mean yaw-rate error (rad/s).
    pub yaw_rate_err_radps: f64,
    /// Mean pelvis height error (m).
    pub height_err_m: f64,
    /// Diagnostic: the hand position error in the pelvis frame (m): the heading-frame error
    /// without the part that the pelvis' tilt makes (the command's frame is the pelvis upright).
    #[serde(default)]
    pub hand_pos_err_pelvis_m: f64,
    /// Diagnostic, with the arm feed-forward: how far the IK solution's own hand positions are
    /// from the command (m), the part of the error the feed-forward leaves before any dynamics.
    #[serde(default)]
    pub arm_ik_err_m: Option<f64>,
    /// Diagnostic, with the arm feed-forward: RMS over the arm joints of `q − q_ik` (rad).
    #[serde(default)]
    pub arm_joint_err_rad: Option<f64>,
    /// Diagnostic: RMS over the three waist joints of `q − q_default` (rad). The IK (and the
    /// hand command's frame) hold the waist at its default pose, so the hands ride on its error.
    #[serde(default)]
    pub waist_joint_err_rad: f64,
    /// Policy steps (over all environments) the means are over.
    pub measured_steps: usize,
    /// What pushed each episode that fell, in the order they fell.
    #[serde(default)]
    pub fall_events: Vec<FallEvent>,
}

/// The push that preceded a fall in [`run_tracking`]: the largest training force on any link
/// over the last [`FALL_LOOKBACK_S`] before the fall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FallEvent {
    /// The episode (environment).
    pub env: usize,
    /// Time of the fall from the episode start (s).
    pub time_s: f64,
    /// Whether the command at the fall asked for a planar velocity or a yaw rate.
    pub walking: bool,
    /// Base tilt from upright at the fall (rad).
    pub tilt_rad: f64,
    /// Pelvis height at the fall (m).
    pub height_m: f64,
    /// The pushed link with the largest force in the look-back window (`None`: no push).
    pub link: Option<String>,
    /// That force's magnitude (N).
    pub peak_force_n: f64,
    /// That force in the heading frame of its step (N).
    pub peak_force_heading_n: [f64; 3],
    /// How long before the fall the peak was (s).
    pub peak_before_fall_s: f64,
}

/// How far back before a fall [`FallEvent`] looks for the push (s).
pub const FALL_LOOKBACK_S: f64 = 1.0;

/// The largest push on env `e` in one step: `(link, force in the heading frame, |F|)`.
type StepPush = Option<(usize, [f64; 3], f64)>;

fn largest_push(env: &G1Env, e: usize) -> StepPush {
    let view = env.view(e);
    (0..env.perturbations.links().len())
        .map(|l| {
            let f = env.perturbations.force_world(e, l).map(f64::from);
            (l, view.world_to_heading(f), DVec3::from(f).length())
        })
        .filter(|p| p.2 > 0.0)
        .max_by(|a, b| a.2.total_cmp(&b.2))
}

/// The [`FallEvent`] of env `e` falling at step `k` after the pushes `recent` (oldest first).
fn fall_event(
    env: &G1Env,
    e: usize,
    k: usize,
    recent: &std::collections::VecDeque<StepPush>,
) -> FallEvent {
    let dt = env.policy_dt();
    let view = env.view(e);
    let command = &env.commands.envs[e].current;
    let walking = command.lin_vel.iter().any(|v| *v != 0.0) || command.yaw_rate != 0.0;
    let peak = recent
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.map(|p| (i, p)))
        .max_by(|a, b| a.1.2.total_cmp(&b.1.2));
    let (link, peak_force_n, peak_force_heading_n, peak_before_fall_s) = match peak {
        Some((i, (l, f, m))) => (
            Some(env.perturbations.links()[l].name.clone()),
            m,
            f,
            (recent.len() - 1 - i) as f64 * dt,
        ),
        None => (None, 0.0, [0.0; 3], 0.0),
    };
    FallEvent {
        env: e,
        time_s: (k + 1) as f64 * dt,
        walking,
        tilt_rad: view.tilt_rad(),
        height_m: view.base_pos_world()[2],
        link,
        peak_force_n,
        peak_force_heading_n,
        peak_before_fall_s,
    }
}

/// The environment settings of [`run_tracking`] derived from a training config.
pub fn tracking_env_config(train: &EnvConfig, cfg: &TrackingConfig) -> EnvConfig {
    let mut env = train.clone();
    env.num_envs = cfg.episodes;
    env.seed = cfg.seed;
    if !cfg.training_disturbances {
        env.perturb = false;
        env.randomize = RandomizeConfig::none();
    }
    if let Some(p) = cfg.walk_probability {
        env.commands.walk_probability = p;
    }
    env
}

/// Tracking errors of one environment at one step.
#[derive(Clone, Copy, Debug, Default)]
struct Errors {
    hand_m: f64,
    vel_mps: f64,
    yaw_rate_radps: f64,
    height_m: f64,
    hand_pelvis_m: f64,
    ik_m: f64,
    arm_q_rad: f64,
    waist_rad: f64,
}

impl Errors {
    fn add(&mut self, o: Errors) {
        self.hand_m += o.hand_m;
        self.vel_mps += o.vel_mps;
        self.yaw_rate_radps += o.yaw_rate_radps;
        self.height_m += o.height_m;
        self.hand_pelvis_m += o.hand_pelvis_m;
        self.ik_m += o.ik_m;
        self.arm_q_rad += o.arm_q_rad;
        self.waist_rad += o.waist_rad;
    }
}

/// RMS over the waist joints of env `e`'s deviation from the default pose (rad).
fn waist_error(env: &G1Env, e: usize) -> f64 {
    let v = env.view(e);
    let joints: Vec<usize> = ["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"]
        .iter()
        .filter_map(|n| env.model.joint_index(n))
        .collect();
    let sq: f64 = joints
        .iter()
        .map(|&j| (v.q(j) - env.default_pose()[j]).powi(2))
        .sum();
    (sq / joints.len().max(1) as f64).sqrt()
}

/// The arm diagnostics of env `e` (pelvis-frame hand error, IK residual, arm joint error), the
/// last two zero without the arm feed-forward.
fn arm_diagnostics(env: &G1Env, e: usize, c: &Command, hand_frames: [usize; 2]) -> [f64; 3] {
    let v = env.view(e);
    let r = mat3(&v.base_rot());
    let dist = |a: DVec3, b: [f64; 3]| (a - DVec3::from(b)).length();
    let pelvis = hand_frames
        .iter()
        .zip(&c.hand_pos)
        .map(|(&f, target)| {
            let rel = DVec3::from(v.frame_pos_world(f)) - DVec3::from(v.base_pos_world());
            dist(r.transpose() * rel, *target)
        })
        .sum::<f64>()
        / 2.0;
    let (Some((ik, joints)), Some(q_ik)) = (env.arm_ik(), env.arm_feedforward_q(e)) else {
        return [pelvis, 0.0, 0.0];
    };
    let ik_err = (0..2)
        .map(|h| dist(DVec3::from(ik.hand_pose(h, &q_ik[h]).0), c.hand_pos[h]))
        .sum::<f64>()
        / 2.0;
    let sq: f64 = (0..2)
        .flat_map(|h| (0..joints[h].len()).map(move |k| (h, k)))
        .map(|(h, k)| (v.q(joints[h][k]) - q_ik[h][k]).powi(2))
        .sum();
    [pelvis, ik_err, (sq / 14.0).sqrt()]
}

/// Heading-frame planar velocity (m/s) and world yaw rate (rad/s) of the pelvis.
fn base_velocity(v: &EnvView<'_>) -> ([f64; 2], f64) {
    let r = v.base_rot();
    let lin = v.world_to_heading(mat_vec(&r, v.base_lin_vel_body()));
    ([lin[0], lin[1]], mat_vec(&r, v.base_ang_vel_body())[2])
}

fn errors(v: &EnvView<'_>, c: &Command, hand_frames: [usize; 2]) -> Errors {
    let hand_m = hand_frames
        .iter()
        .zip(&c.hand_pos)
        .map(|(&f, target)| {
            let p = v.frame_pos_heading(f);
            (0..3)
                .map(|k| (p[k] - target[k]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum::<f64>()
        / 2.0;
    let (lin, yaw_rate) = base_velocity(v);
    Errors {
        hand_m,
        vel_mps: (lin[0] - c.lin_vel[0]).hypot(lin[1] - c.lin_vel[1]),
        yaw_rate_radps: (yaw_rate - c.yaw_rate).abs(),
        height_m: (v.base_pos_world()[2] - c.height).abs(),
        ..Errors::default()
    }
}

fn hand_frames(env: &G1Env) -> Result<[usize; 2], TrackingError> {
    let f = |name: &str| {
        env.model
            .frame_index(name)
            .ok_or_else(|| TrackingError::Invalid(format!("no frame `{name}` in the model")))
    };
    Ok([f(g1::HAND_FRAMES[0])?, f(g1::HAND_FRAMES[1])?])
}

fn policy_steps(env: &G1Env, duration_s: f64, what: &str) -> Result<usize, TrackingError> {
    let steps = (duration_s / env.policy_dt()).round();
    if !(steps.is_finite() && steps >= 1.0) {
        return Err(TrackingError::Invalid(format!(
            "{what} = {duration_s} s is less than one policy step of {} s",
            env.policy_dt()
        )));
    }
    Ok(steps as usize)
}

/// Runs `policy` on `env` (built from [`tracking_env_config`]) with random commands and
/// measures the tracking errors (module docs). The env's automatic resets are turned off.
pub fn run_tracking(
    env: &mut G1Env,
    policy: &mut dyn EnvPolicy,
    cfg: &TrackingConfig,
) -> Result<TrackingReport, TrackingError> {
    let n = env.num_envs();
    if n != cfg.episodes {
        return Err(TrackingError::Invalid(format!(
            "{} episodes on {n} environments (one each)",
            cfg.episodes
        )));
    }
    let steps = policy_steps(env, cfg.episode_s, "episode_s")?;
    let hands = hand_frames(env)?;
    let dt = env.policy_dt();
    env.set_auto_reset(false);
    env.freeze_commands(None)?;
    env.set_curriculum_scale(1.0);
    let mut actions = policy.act(env.reset(), n)?;
    let mut fell = vec![false; n];
    let mut goals: Vec<Command> = (0..n).map(|e| env.commands.envs[e].goal).collect();
    let mut since_target_s = vec![0.0; n];
    let (mut sum, mut count) = (Errors::default(), 0usize);
    let lookback = (FALL_LOOKBACK_S / dt).round().max(1.0) as usize;
    let mut recent_pushes = vec![std::collections::VecDeque::with_capacity(lookback + 1); n];
    let mut fall_events = Vec::new();
    for k in 0..steps {
        let out = env.try_step(&actions)?;
        let terminated = out.terminated.clone();
        if k + 1 < steps {
            actions = policy.act(out, n)?;
        }
        for e in 0..n {
            if fell[e] {
                continue;
            }
            let recent = &mut recent_pushes[e];
            if recent.len() == lookback {
                recent.pop_front();
            }
            recent.push_back(largest_push(env, e));
            if terminated[e] {
                fell[e] = true;
                fall_events.push(fall_event(env, e, k, recent));
            }
        }
        for e in (0..n).filter(|&e| !fell[e]) {
            let state = &env.commands.envs[e];
            if state.goal != goals[e] {
                goals[e] = state.goal;
                since_target_s[e] = 0.0;
            }
            since_target_s[e] += dt;
            if since_target_s[e] > cfg.settle_after_target_s + 1e-9 {
                let v = env.view(e);
                let mut err = errors(&v, &state.current, hands);
                [err.hand_pelvis_m, err.ik_m, err.arm_q_rad] =
                    arm_diagnostics(env, e, &state.current, hands);
                err.waist_rad = waist_error(env, e);
                sum.add(err);
                count += 1;
            }
        }
    }
    let falls = fell.iter().filter(|f| **f).count();
    let mean = |x: f64| x / count as f64;
    Ok(TrackingReport {
        config: cfg.clone(),
        falls,
        upright_fraction: 1.0 - falls as f64 / n as f64,
        hand_pos_err_m: mean(sum.hand_m),
        base_vel_err_heading_mps: mean(sum.vel_mps),
        yaw_rate_err_radps: mean(sum.yaw_rate_radps),
        height_err_m: mean(sum.height_m),
        hand_pos_err_pelvis_m: mean(sum.hand_pelvis_m),
        arm_ik_err_m: env.arm_ik().map(|_| mean(sum.ik_m)),
        arm_joint_err_rad: env.arm_ik().map(|_| mean(sum.arm_q_rad)),
        waist_joint_err_rad: mean(sum.waist_rad),
        measured_steps: count,
        fall_events,
    })
}

/// One fixed velocity command.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FixedCase {
    /// Name (`stand`, `forward`, …).
    pub name: String,
    /// Commanded planar velocity, heading frame (m/s).
    pub lin_vel_mps: [f64; 2],
    /// Commanded yaw rate (rad/s).
    pub yaw_rate_radps: f64,
}

/// The four fixed cases: stand, 0.3 m/s forward, 0.2 m/s lateral, 0.5 rad/s yaw.
pub fn fixed_cases() -> Vec<FixedCase> {
    let case = |name: &str, lin_vel_mps: [f64; 2], yaw_rate_radps: f64| FixedCase {
        name: name.into(),
        lin_vel_mps,
        yaw_rate_radps,
    };
    vec![
        case("stand", [0.0, 0.0], 0.0),
        case("forward", [0.3, 0.0], 0.0),
        case("lateral", [0.0, 0.2], 0.0),
        case("yaw", [0.0, 0.0], 0.5),
    ]
}

/// What one fixed case achieved (window means).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FixedCaseResult {
    /// The case.
    #[serde(flatten)]
    pub case: FixedCase,
    /// Achieved planar velocity of the pelvis, heading frame (m/s).
    pub achieved_lin_vel_mps: [f64; 2],
    /// Achieved yaw rate (rad/s).
    pub achieved_yaw_rate_radps: f64,
    /// Whether the environment fell (its means are then over the last `measure_s` before the
    /// fall, or all of its upright time if shorter).
    pub fell: bool,
    /// Time upright (s): the whole duration unless it fell.
    pub upright_s: f64,
    /// Share of the window's steps in which each foot (left, right) carries load: a walking
    /// gait leaves each foot about the gait clock's swing share in the air, a foot that slides
    /// instead of stepping stays near 1.
    #[serde(default)]
    pub foot_load_fraction: [f64; 2],
    /// Mean over the window of Σ_j (a_j,t − a_j,t−1)² of the policy's actions: a smooth
    /// policy is near 0, one that vibrates to move is far above.
    #[serde(default)]
    pub action_change_sq: f64,
}

/// What one upright step of a fixed case contributes to its window means.
#[derive(Clone, Copy, Debug)]
struct FixedSample {
    lin: [f64; 2],
    yaw_rate: f64,
    load: [bool; 2],
    action_change_sq: f64,
}

/// Runs each of `cases` in one environment of `env` (`cases.len()` environments; build it
/// without pushes or randomisation) for `duration_s`, commands held at the nominal standing
/// command with the case's velocities, and averages the achieved velocities over the last
/// `measure_s`.
pub fn run_fixed_cases(
    env: &mut G1Env,
    policy: &mut dyn EnvPolicy,
    cases: &[FixedCase],
    duration_s: f64,
    measure_s: f64,
) -> Result<Vec<FixedCaseResult>, TrackingError> {
    run_fixed_cases_traced(env, policy, cases, duration_s, measure_s).map(|(r, _)| r)
}

/// Per-step record of [`run_fixed_cases_traced`]: one row per environment and policy step
/// while it is upright, the columns named in `columns`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FixedCaseTrace {
    /// Column names, with units.
    pub columns: Vec<String>,
    /// Rows (`columns.len()` values each).
    pub rows: Vec<Vec<f64>>,
}

impl FixedCaseTrace {
    /// The trace as CSV text (header line, one line per row).
    pub fn to_csv(&self) -> String {
        let mut out = self.columns.join(",");
        out.push('\n');
        for row in &self.rows {
            let cells: Vec<String> = row.iter().map(|x| format!("{x:.6}")).collect();
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }
}

/// The columns of a [`FixedCaseTrace`] for `env`'s joints.
fn trace_columns(env: &G1Env) -> Vec<String> {
    let mut columns: Vec<String> = [
        "case",
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        "heading_rad",
        "heading_ref_rad",
        "v_fwd_mps",
        "v_lat_mps",
        "yaw_rate_radps",
        "gait_phase",
        "contact_left",
        "contact_right",
        "foot_yaw_left_rad",
        "foot_yaw_right_rad",
        "foot_z_left_m",
        "foot_z_right_m",
    ]
    .map(String::from)
    .to_vec();
    let names: Vec<String> = env.model.joints.iter().map(|j| j.name.clone()).collect();
    columns.extend(names.iter().map(|n| format!("q/{n}")));
    columns.extend(names.iter().map(|n| format!("action/{n}")));
    columns
}

/// One trace row of env `e` at time `t_s`.
fn trace_row(env: &G1Env, case: usize, e: usize, t_s: f64) -> Vec<f64> {
    let v = env.view(e);
    let p = v.base_pos_world();
    let (lin, yaw_rate) = base_velocity(&v);
    let foot_yaw = |f: usize| {
        let r = v.body_rot(env.model.frames[env.foot_frames()[f]].body);
        r[1][0].atan2(r[0][0])
    };
    let flag = |b: bool| if b { 1.0 } else { 0.0 };
    let mut row = vec![
        case as f64,
        t_s,
        p[0],
        p[1],
        p[2],
        v.heading(),
        env.heading_reference(e),
        lin[0],
        lin[1],
        yaw_rate,
        env.gait_phase(e),
        flag(env.foot_in_contact(e, 0)),
        flag(env.foot_in_contact(e, 1)),
        foot_yaw(0),
        foot_yaw(1),
        v.frame_pos_world(env.foot_frames()[0])[2],
        v.frame_pos_world(env.foot_frames()[1])[2],
    ];
    let nj = env.model.n_joints();
    row.extend((0..nj).map(|j| v.q(j)));
    let na = env.action_dim();
    let actions = &env.last_sent_actions()[e * na..(e + 1) * na];
    row.extend((0..nj).map(|j| actions.get(j).map_or(0.0, |&a| a as f64)));
    row
}

/// [`run_fixed_cases`], also recording every upright step of every case ([`FixedCaseTrace`]):
/// pose, heading-frame velocity, gait phase, foot contacts and yaws, joint positions and actions.
pub fn run_fixed_cases_traced(
    env: &mut G1Env,
    policy: &mut dyn EnvPolicy,
    cases: &[FixedCase],
    duration_s: f64,
    measure_s: f64,
) -> Result<(Vec<FixedCaseResult>, FixedCaseTrace), TrackingError> {
    let n = env.num_envs();
    if n != cases.len() {
        return Err(TrackingError::Invalid(format!(
            "{} fixed cases on {n} environments (one each)",
            cases.len()
        )));
    }
    let steps = policy_steps(env, duration_s, "duration_s")?;
    let window = policy_steps(env, measure_s, "measure_s")?.min(steps);
    let commands = cases
        .iter()
        .map(|c| Command {
            lin_vel: c.lin_vel_mps,
            yaw_rate: c.yaw_rate_radps,
            ..env.commands.nominal.command()
        })
        .collect();
    env.set_auto_reset(false);
    env.freeze_commands(Some(commands))?;
    let mut actions = policy.act(env.reset(), n)?;
    let mut fell = vec![false; n];
    // Per env, the velocities of every upright step: the mean is over the last `window` of them.
    let mut upright: Vec<Vec<FixedSample>> = vec![Vec::new(); n];
    let na = env.action_dim();
    let mut prev_actions = env.last_sent_actions().to_vec();
    let mut trace = FixedCaseTrace {
        columns: trace_columns(env),
        rows: Vec::new(),
    };
    for k in 0..steps {
        let out = env.try_step(&actions)?;
        for (f, t) in fell.iter_mut().zip(&out.terminated) {
            *f |= *t;
        }
        if k + 1 < steps {
            actions = policy.act(out, n)?;
        }
        for e in (0..n).filter(|&e| !fell[e]) {
            let v = env.view(e);
            let (lin, yaw_rate) = base_velocity(&v);
            let sent = &env.last_sent_actions()[e * na..(e + 1) * na];
            let change: f64 = sent
                .iter()
                .zip(&prev_actions[e * na..(e + 1) * na])
                .map(|(a, b)| f64::from(a - b).powi(2))
                .sum();
            upright[e].push(FixedSample {
                lin,
                yaw_rate,
                load: [env.foot_in_contact(e, 0), env.foot_in_contact(e, 1)],
                action_change_sq: change,
            });
            trace
                .rows
                .push(trace_row(env, e, e, (k + 1) as f64 * env.policy_dt()));
        }
        prev_actions.copy_from_slice(env.last_sent_actions());
    }
    let dt = env.policy_dt();
    let results = cases
        .iter()
        .zip(upright)
        .zip(fell)
        .map(|((case, samples), fell)| {
            let last = &samples[samples.len().saturating_sub(window)..];
            let m = last.len().max(1) as f64;
            let mean = |f: &dyn Fn(&FixedSample) -> f64| last.iter().map(f).sum::<f64>() / m;
            let share = |b: bool| if b { 1.0 } else { 0.0 };
            FixedCaseResult {
                case: case.clone(),
                achieved_lin_vel_mps: [mean(&|x| x.lin[0]), mean(&|x| x.lin[1])],
                achieved_yaw_rate_radps: mean(&|x| x.yaw_rate),
                fell,
                foot_load_fraction: [mean(&|x| share(x.load[0])), mean(&|x| share(x.load[1]))],
                action_change_sq: mean(&|x| x.action_change_sq),
                upright_s: samples.len() as f64 * dt,
            }
        })
        .collect();
    Ok((results, trace))
}
