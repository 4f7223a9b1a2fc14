//! The deployed Stage-2 networks and their loaders: an expert is its force head F̂ (HL
//! observation → force estimate) and a student actor on the HL observation with F̂'s estimate
//! appended ([`DeployedExpert`]); [`ExpertController`] drives one through the evaluation
//! protocols.

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use ceer_env::hier::HierStep;
use ceer_env::hier_eval::{HlAction, HlController};
use ceer_env::policy::PolicyError;
use ceer_learn::DeterministicPolicy;
use ceer_learn::checkpoint::write_atomic;
use ceer_learn::device::train_device;
use ceer_learn::fused::mlp_from_burn;
use ceer_learn::policy::{ActorCritic, Mlp};
use ceer_learn::random::rng_from_seed;

use crate::adapter::with_estimate;
use crate::config::load;
use crate::stage2::Stage2Config;

/// The deployed expert: the force head F̂ on the HL observation, and the student actor on the HL
/// observation with F̂'s estimate appended.
pub struct DeployedExpert {
    /// F̂: HL observation → `[F_L, F_R]/30 N`.
    pub force_head: DeterministicPolicy,
    /// The student's mean action.
    pub actor: DeterministicPolicy,
}

impl DeployedExpert {
    /// `(actions, force estimate /30 N)` for HL observations `[n, obs_dim]`.
    pub fn act(&mut self, obs: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        let est = self.force_head.act(obs)?;
        let n = obs.len() / self.force_head.obs_dim();
        let actions = self.actor.act(&with_estimate(obs, &est, n))?;
        Ok((actions, est))
    }
}

/// Saves a burn module's parameters atomically.
pub fn save_module<M: Module>(module: &M, path: &Path) -> Result<()> {
    let bytes = module
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serialising {}: {e:?}", path.display()))?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// Loads parameters saved by [`save_module`] into `template`.
pub fn load_module<M: Module>(template: M, path: &Path, what: &str) -> Result<M> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow::anyhow!("{} is not a parameter file: {e:?}", path.display()))?;
    template
        .try_load_record(record)
        .map_err(|e| anyhow::anyhow!("{} does not fit the {what}: {e}", path.display()))
}

/// The force head of `cfg` (HL obs → 6, or 10 for a root policy) with the parameters in `path`.
pub fn load_force_head(cfg: &Stage2Config, obs_dim: usize, path: &Path) -> Result<Mlp> {
    let device = train_device(&cfg.force_head.device)?;
    let mut rng = rng_from_seed(0, 0);
    let template = Mlp::new(
        obs_dim,
        &cfg.force_head.aux_hidden,
        cfg.hier.force_dim(),
        &mut rng,
        &device,
    );
    load_module(template, path, "force head")
}

/// The student of `cfg` (HL obs + estimate → HL action, critic on the teacher view) from `path`.
pub fn load_student_policy(
    cfg: &Stage2Config,
    obs_dim: usize,
    critic_dim: usize,
    path: &Path,
) -> Result<ActorCritic> {
    let device = train_device(&cfg.distill.device)?;
    let mut rng = rng_from_seed(0, 0);
    let template = ActorCritic::new(
        &cfg.student,
        obs_dim + cfg.hier.force_dim(),
        critic_dim,
        cfg.hier.action_dim(),
        &mut rng,
        &device,
    );
    load_module(template, path, "student network")
}

/// The deployed expert in `dir` (`force_head.bpk`, `student.policy`, `config.toml`).
pub fn load_deployed(dir: &Path, obs_dim: usize, critic_dim: usize) -> Result<DeployedExpert> {
    let cfg_path = dir.join("config.toml");
    anyhow::ensure!(
        cfg_path.exists(),
        "no Stage-2 config.toml in {} (the folder `ceer train stage2 --out` wrote)",
        dir.display()
    );
    let cfg: Stage2Config = load(Some(&cfg_path), &[])?;
    for f in ["force_head.bpk", "student.policy"] {
        anyhow::ensure!(
            dir.join(f).exists(),
            "no {f} in {} (run `ceer train stage2 --phase student` first)",
            dir.display()
        );
    }
    let head = load_force_head(&cfg, obs_dim, &dir.join("force_head.bpk"))?;
    let student = load_student_policy(&cfg, obs_dim, critic_dim, &dir.join("student.policy"))?;
    Ok(DeployedExpert {
        force_head: DeterministicPolicy::from_mlp(mlp_from_burn(&head.valid()), None)?,
        actor: DeterministicPolicy::new(&student.valid(), None)?,
    })
}

/// A deployed expert (EE or root) as a protocol controller (its raw actions, its force
/// estimate).
pub struct ExpertController {
    name: String,
    expert: DeployedExpert,
}

impl ExpertController {
    /// `expert` under `name` in reports.
    pub fn new(name: String, expert: DeployedExpert) -> Self {
        Self { name, expert }
    }
}

impl HlController for ExpertController {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn act(&mut self, step: &HierStep) -> Result<HlAction, PolicyError> {
        let (actions, est) = self.expert.act(&step.obs).map_err(|e| PolicyError {
            policy: self.name.clone(),
            message: e.to_string(),
        })?;
        Ok(HlAction {
            actions,
            offsets_m: None,
            force_estimate: Some(est),
        })
    }
}
