//! The paper's apparent-stiffness evaluation of any controller behind [`Controller`].
//!
//! # Protocol
//! One batch of `60 + 1` environments: one per trial of [`eval_trials`] (2 hands × 3 root-frame
//! axes × 2 signs × 5 magnitudes) and one **unperturbed baseline environment** (the last). All start
//! in the controller's default pose with the nominal EE–root command (both hands at the default
//! pose's positions in the root frame). The run is a settle period without force (1.0 s), the
//! linear ramp (0.5 s) and the hold (2.0 s) of [`EvalTiming`]; the trial force is fixed in the root
//! (pelvis) frame, re-expressed in the world at every physics step, and acts at the hand's EE point.
//! The controller runs at the policy rate (every `policy_decimation` physics steps), forces and
//! physics at `dt`.
//!
//! Measurements are averaged over the last 0.5 s of the hold. The displacement of trial `i` is
//! `Δp_i = p̄_i − p̄_baseline`, both the pushed hand's EE position in the root frame averaged over
//! the same window, `p̄_baseline` from the baseline environment. The baseline is a separate
//! environment rather than the same environment before the ramp so that whatever the unperturbed
//! controller does during the window (drift, sway, a policy's limit cycle) cancels; in a
//! deterministic simulation it is exactly the trial environment's unforced trajectory. The apparent
//! stiffness is `K_i = |F_i| / |d_iᵀ Δp_i|` (N/m), summarised per hand and axis over both signs and
//! all magnitudes (median, P5, P25, P75, P95, linear-interpolated percentiles). Trials whose
//! environment fell (free base: pelvis below `fall_height_m` or tilted more than `fall_tilt_deg`)
//! or diverged are reported but left out of the statistics.
//!
//! The **nominal EE error** is `|p − p_nominal|` in the root frame: for the perturbed hand of every
//! trial in the measurement window (the paper's metric), for the baseline environment, and over all
//! environments and both hands in the last 0.5 s before the ramp (unperturbed).
//!
//! For a controller that is a plain joint PD ([`Controller::static_joint_stiffness`]) on a fixed
//! base, the report also carries the analytic stiffness `1 / (J K_p⁻¹ Jᵀ)_dd` at the baseline's
//! equilibrium configuration ([`pd_analytic_stiffness`]).
//!
//! One file per idea: `trials` (hands, axes, the trials and their settings), `timing` (the force
//! profile and timeline), `controller` (the controller interface, the step observer and the PD
//! controller), `config` ([`ProtocolConfig`]), `frames` (EE points, root and heading frames),
//! `run` (a run of any controller on a batched simulation), `env_run` (a run of a policy through
//! a [`crate::env::G1Env`]), `samples` (window sums), `report` (per-trial results and the report),
//! `stats` (percentiles), `analytic` (the joint-PD reference), `output` (JSON and CSV files) and
//! `plot` (the stiffness chart).

use std::path::PathBuf;

use crate::perturbation::PerturbationError;

mod analytic;
mod config;
mod controller;
mod env_run;
mod frames;
mod output;
mod plot;
mod report;
mod run;
mod samples;
mod stats;
mod timing;
mod trials;

pub use analytic::{ee_jacobian_root, pd_analytic_stiffness};
pub use config::ProtocolConfig;
pub use controller::{
    ControlInput, Controller, EeRootCommand, HandCommand, PdController, StepObserver, StepView,
};
pub use env_run::{
    prepare_for_protocol, protocol_env_config, run_env_stiffness_protocol,
    run_env_stiffness_protocol_observed,
};
pub use frames::EePoint;
pub use output::OutputFiles;
pub use plot::{
    PAPER_REFERENCE_STIFFNESS_N_PER_M, plot_stiffness, stiffness_chart, stiffness_chart_title,
};
pub use report::{NominalError, StiffnessReport, TrialResult};
pub use run::{
    protocol_envs, run_g1_stiffness_protocol, run_stiffness_protocol,
    run_stiffness_protocol_observed, run_stiffness_protocol_on,
};
use stats::axis_stats;
pub use stats::{AxisStats, MeanStd, percentile};
pub use timing::{EvalTiming, force_scale_at};
pub use trials::{Axes, Axis, EvalPerturbationConfig, EvalTrial, Hand, Hands, eval_trials};

/// A controller failed.
#[derive(Debug, thiserror::Error)]
#[error("controller `{controller}`: {message}")]
pub struct ControllerError {
    /// Controller name.
    pub controller: String,
    /// What went wrong.
    pub message: String,
}

/// Errors of the evaluation protocol.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The robot model could not be loaded.
    #[error("loading the model: {0}")]
    Model(#[from] ceer_sim::ModelError),
    /// An end-effector frame is missing.
    #[error("end-effector frame `{0}` is not in the model")]
    UnknownFrame(String),
    /// Bad timing or magnitudes.
    #[error(transparent)]
    Perturbation(#[from] PerturbationError),
    /// Another configuration value is out of range.
    #[error("invalid protocol config: {0}")]
    InvalidConfig(String),
    /// The controller failed.
    #[error(transparent)]
    Controller(#[from] ControllerError),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] crate::policy::PolicyError),
    /// The environment failed (e.g. its physics backend).
    #[error(transparent)]
    Env(#[from] crate::env::EnvError),
    /// The physics backend failed (e.g. a lost GPU device).
    #[error(transparent)]
    Backend(#[from] ceer_sim::BackendError),
    /// A [`StepObserver`] failed.
    #[error("step observer: {0}")]
    Observer(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// A file could not be written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// JSON encoding failed.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The plot could not be drawn.
    #[error("plot {path}: {message}")]
    Plot {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
}
