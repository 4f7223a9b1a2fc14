//! Checkpoints: model, Adam state, normalisers, RNG, iteration, environment state and config in
//! one checksummed file, written atomically (temp file in the same folder + fsync + rename).
//!
//! Layout: `b"CEERCKP1"`, `u32` section count, sections (`u32` name length, name, `u64` data
//! length, data), then the FNV-1a-64 hash of everything before it. All integers little-endian.

use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{TrainConfig, UpdateEngine};
use crate::error::{LearnError, Result};
use crate::fused::{FusedPpo, adam_from_bytes, adam_to_bytes, host_from_burn};
use crate::normalizer::RunningNorm;
use crate::policy::NetShape;
use crate::ppo::adam;
use crate::runner::{IterationMetrics, Runner};
use crate::vec_env::VecEnv;

const MAGIC: &[u8; 8] = b"CEERCKP1";

/// Name of the section that holds the environments' state ([`VecEnv::save_state`]).
pub const ENV_SECTION: &str = "env";

/// The JSON header of a checkpoint (everything but tensors and raw observations).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointHeader {
    /// Configuration of the run.
    pub config: TrainConfig,
    /// Network widths.
    pub shape: NetShape,
    /// Iterations completed.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Current learning rate.
    pub learning_rate: f64,
    /// Sampling / minibatch RNG.
    pub rng: ChaCha8Rng,
    /// Actor observation normaliser.
    pub obs_norm: Option<RunningNorm>,
    /// Critic observation normaliser.
    pub critic_norm: Option<RunningNorm>,
    /// Return window.
    pub recent: VecDeque<(f64, usize)>,
    /// Metrics of every completed iteration.
    pub history: Vec<IterationMetrics>,
}

/// Named binary sections of a checkpoint file.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Sections(pub Vec<(String, Vec<u8>)>);

impl Sections {
    /// The data of section `name`.
    pub fn get(&self, name: &str) -> Option<&[u8]> {
        self.0
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, d)| d.as_slice())
    }

    /// The data of section `name`, or the error that names the checkpoint at `path` and the
    /// missing section.
    pub fn require(&self, name: &str, path: &Path) -> Result<&[u8]> {
        self.get(name).ok_or_else(|| LearnError::CorruptCheckpoint {
            path: path.to_path_buf(),
            message: format!("missing section `{name}`"),
        })
    }

    /// Serialises with the trailing checksum.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&(self.0.len() as u32).to_le_bytes());
        for (name, data) in &self.0 {
            out.extend_from_slice(&(name.len() as u32).to_le_bytes());
            out.extend_from_slice(name.as_bytes());
            out.extend_from_slice(&(data.len() as u64).to_le_bytes());
            out.extend_from_slice(data);
        }
        let h = fnv1a(&out);
        out.extend_from_slice(&h.to_le_bytes());
        out
    }

    /// Parses and verifies bytes written by [`Sections::encode`]; `path` is for messages.
    pub fn decode(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |m: String| LearnError::CorruptCheckpoint {
            path: path.to_path_buf(),
            message: m,
        };
        if bytes.len() < MAGIC.len() + 12 || &bytes[..8] != MAGIC {
            return Err(bad(format!(
                "not a ceer checkpoint or truncated ({} bytes, bad header)",
                bytes.len()
            )));
        }
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        let mut r = Cursor { b: body, pos: 8 };
        let count = r
            .u32()
            .ok_or_else(|| bad("truncated section table".into()))?;
        let mut sections = Vec::new();
        for _ in 0..count {
            let section = r.section().ok_or_else(|| {
                bad(format!(
                    "truncated: file ends inside section {}",
                    sections.len()
                ))
            })?;
            sections.push(section);
        }
        let stored = u64::from_le_bytes(tail.try_into().expect("8 bytes"));
        if stored != fnv1a(body) {
            return Err(bad("checksum mismatch (file corrupt or truncated)".into()));
        }
        if r.pos != body.len() {
            return Err(bad("trailing bytes after the last section".into()));
        }
        Ok(Self(sections))
    }
}

struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize) -> Option<&[u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.b.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn section(&mut self) -> Option<(String, Vec<u8>)> {
        let nl = self.u32()? as usize;
        let name = String::from_utf8(self.take(nl)?.to_vec()).ok()?;
        let dl = usize::try_from(self.u64()?).ok()?;
        Some((name, self.take(dl)?.to_vec()))
    }
}

/// FNV-1a, 64 bit.
pub fn fnv1a(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Writes `bytes` to `path` atomically: temp file in the same folder, fsync, rename, fsync dir.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp: PathBuf = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        LearnError::io(path, e)
    })
}

/// The numbered copy of checkpoint `path` at `iteration`: `teacher.ckpt` → `teacher-000350.ckpt`.
pub fn numbered_path(path: &Path, iteration: usize) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let name = match path.extension() {
        Some(ext) => format!("{stem}-{iteration:06}.{}", ext.to_string_lossy()),
        None => format!("{stem}-{iteration:06}"),
    };
    path.with_file_name(name)
}

/// The numbered copies of checkpoint `path` in its folder, oldest first.
pub fn numbered_copies(path: &Path) -> Vec<PathBuf> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    let prefix = format!("{stem}-");
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let name = entry.file_name().to_string_lossy().into_owned();
            let digits = name.strip_prefix(&prefix)?.strip_suffix(ext.as_str())?;
            (digits.len() == 6 && digits.bytes().all(|b| b.is_ascii_digit())).then(|| entry.path())
        })
        .collect();
    out.sort();
    out
}

/// Writes checkpoint `bytes` to `path` atomically and keeps the newest `keep` numbered copies
/// beside it ([`numbered_path`]; older ones are deleted), so that a checkpoint spoilt by a bad
/// iteration can be rolled back. The copy is written first, then `path`, each atomically and
/// as a file of its own: a hard link would save the second write, but then copying another
/// checkpoint over `path` (`cp other.ckpt teacher.ckpt`) would silently overwrite the numbered
/// copy too. With `keep` = 0 only `path` is written.
pub fn write_rotating(path: &Path, iteration: usize, bytes: &[u8], keep: usize) -> Result<()> {
    if keep == 0 {
        return write_atomic(path, bytes);
    }
    let copy = numbered_path(path, iteration);
    write_atomic(&copy, bytes)?;
    write_atomic(path, bytes)?;
    let copies = numbered_copies(path);
    for old in &copies[..copies.len().saturating_sub(keep)] {
        std::fs::remove_file(old).map_err(|e| LearnError::io(old, e))?;
    }
    Ok(())
}

/// Little-endian bytes of an f32 buffer (a checkpoint section).
pub(crate) fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// The f32 buffer of a section written by [`f32_bytes`].
pub(crate) fn bytes_f32(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

fn record_err(e: impl std::fmt::Display) -> LearnError {
    LearnError::Record(e.to_string())
}

impl<E: VecEnv> Runner<E> {
    /// The checkpoint of the current state, as file bytes.
    ///
    /// A rank of a data-parallel run writes the run's state without its environments (their
    /// state and current observations cover this rank's slice only) and with the global
    /// environment count: any number of ranks, or one process, can resume from it, the
    /// environments restarting from a reset.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>> {
        let mut config = self.cfg.clone();
        if let Some(d) = &self.dist {
            config.runner.num_envs = d.global_envs;
        }
        let header = CheckpointHeader {
            config,
            shape: self.ppo.model.shape(),
            iteration: self.iteration,
            env_steps: self.env_steps,
            learning_rate: self.ppo.learning_rate,
            rng: self.rng.clone(),
            obs_norm: self.obs_norm.clone(),
            critic_norm: self.critic_norm.clone(),
            recent: self.recent.clone(),
            history: self.history.clone(),
        };
        let model = self
            .ppo
            .model
            .clone()
            .into_record()
            .into_bytes()
            .map_err(record_err)?;
        let optim = self.ppo.optim.into_bytes().map_err(record_err)?;
        let mut s = vec![
            (
                "header".to_string(),
                serde_json::to_vec(&header).map_err(record_err)?,
            ),
            ("model".to_string(), model.to_vec()),
            ("optim".to_string(), optim.to_vec()),
        ];
        if self.dist.is_none() {
            s.push(("obs".to_string(), f32_bytes(&self.obs.obs)));
            s.push(("critic_obs".to_string(), f32_bytes(&self.obs.critic_obs)));
        }
        if let Some(fused) = &self.ppo.fused {
            s.push(("fused_adam".to_string(), adam_to_bytes(&fused.adam)));
        }
        if let (None, Some(env)) = (&self.dist, self.env.save_state()) {
            s.push((ENV_SECTION.to_string(), env));
        }
        Ok(Sections(s).encode())
    }

    /// Writes a checkpoint atomically to `path`.
    pub fn save_checkpoint(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.checkpoint_bytes()?)
    }

    /// Writes a checkpoint atomically to `path` and keeps the newest `keep` numbered copies
    /// beside it ([`write_rotating`]).
    pub fn save_checkpoint_keeping(&self, path: &Path, keep: usize) -> Result<()> {
        write_rotating(path, self.iteration, &self.checkpoint_bytes()?, keep)
    }

    /// Rebuilds a runner from a checkpoint (its own config), continuing exactly where it stopped.
    pub fn resume(env: E, path: &Path) -> Result<Self> {
        Self::resume_with_config(env, None, path)
    }

    /// Like [`Runner::resume`], but with `cfg` (if given) instead of the checkpoint's config; a
    /// network shape that differs from the checkpoint's is an error.
    pub fn resume_with_config(env: E, cfg: Option<TrainConfig>, path: &Path) -> Result<Self> {
        let sections = read_sections(path)?;
        let header = read_header(&sections, path)?;
        let cfg = cfg.unwrap_or_else(|| header.config.clone());
        let mut runner = Runner::new(env, cfg)?;
        runner.restore(header, &sections, path)?;
        Ok(runner)
    }

    /// [`Runner::resume_with_config`] as one rank of a data-parallel run: the environments
    /// (this rank's slice) start from a reset, everything else is the checkpoint's.
    pub fn resume_distributed(
        env: E,
        cfg: TrainConfig,
        path: &Path,
        dist: crate::collective::Distributed,
    ) -> Result<Self> {
        let sections = read_sections(path)?;
        let header = read_header(&sections, path)?;
        let mut runner = Runner::new(env, cfg)?;
        runner.set_distributed(dist)?;
        runner.restore(header, &sections, path)?;
        Ok(runner)
    }

    /// Loads the state of a decoded checkpoint into this runner (shapes must match).
    pub fn restore(
        &mut self,
        header: CheckpointHeader,
        sections: &Sections,
        path: &Path,
    ) -> Result<()> {
        let mine = self.ppo.model.shape();
        if header.shape != mine {
            return Err(LearnError::ShapeMismatch {
                path: path.to_path_buf(),
                message: format!("checkpoint {:?}, this run {:?}", header.shape, mine),
            });
        }
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(
            sections.require("model", path)?.to_vec(),
        ))
        .map_err(record_err)?;
        self.ppo.model = self
            .ppo
            .model
            .clone()
            .try_load_record(record)
            .map_err(|e| LearnError::ShapeMismatch {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let optim_bytes = Bytes::from_bytes_vec(sections.require("optim", path)?.to_vec());
        self.ppo.optim = adam(&self.cfg.ppo)
            .from_bytes(optim_bytes)
            .map_err(record_err)?;
        self.restore_fused(sections, header.iteration, path)?;
        // A data-parallel rank keeps its fresh environments; a checkpoint without them (written
        // by such a run) restarts the environments from their reset.
        let local = self.dist.is_none();
        if let (true, Some(obs), Some(cobs)) =
            (local, sections.get("obs"), sections.get("critic_obs"))
        {
            self.obs.obs = bytes_f32(obs);
            self.obs.critic_obs = bytes_f32(cobs);
            if let Some(env) = sections.get(ENV_SECTION) {
                self.env.load_state(env).map_err(LearnError::Env)?;
            }
        }
        self.ppo.learning_rate = header.learning_rate;
        self.iteration = header.iteration;
        self.env_steps = header.env_steps;
        self.rng = header.rng;
        self.obs_norm = header.obs_norm;
        self.critic_norm = header.critic_norm;
        self.recent = header.recent;
        self.history = header.history;
        Ok(())
    }
}

impl<E: VecEnv> Runner<E> {
    /// Restores the fused engine's Adam state. A checkpoint past iteration 0 without it was
    /// written by the burn engine (or before the fused one existed): the run then continues on
    /// the burn engine, whose optimiser state the checkpoint holds, so that it resumes exactly.
    fn restore_fused(&mut self, sections: &Sections, iteration: usize, path: &Path) -> Result<()> {
        match sections.get("fused_adam") {
            Some(bytes) => {
                let host = host_from_burn(&self.ppo.model);
                let lengths: Vec<usize> = host.tensors().iter().map(|t| t.len()).collect();
                let adam = adam_from_bytes(bytes, &lengths).map_err(|e| {
                    LearnError::CorruptCheckpoint {
                        path: path.to_path_buf(),
                        message: e.to_string(),
                    }
                })?;
                let mut fused = FusedPpo::new(host, adam.epsilon);
                fused.adam = adam;
                self.ppo.fused = Some(fused);
            }
            None => {
                self.ppo.fused = None;
                if iteration > 0 && self.ppo.cfg.engine == UpdateEngine::Fused {
                    self.ppo.cfg.engine = UpdateEngine::Burn;
                    self.cfg.ppo.engine = UpdateEngine::Burn;
                }
            }
        }
        Ok(())
    }
}

/// Reads and verifies the checkpoint file at `path`.
pub fn read_sections(path: &Path) -> Result<Sections> {
    let bytes = std::fs::read(path).map_err(|e| LearnError::io(path, e))?;
    Sections::decode(&bytes, path)
}

/// What a checkpoint file holds: its progress and each section's size.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckpointSummary {
    /// Iterations completed.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Seed of the run.
    pub seed: u64,
    /// Environments.
    pub num_envs: usize,
    /// `(name, bytes)` of every section, in file order.
    pub sections: Vec<(String, usize)>,
    /// Whether the environments' state is stored (an exact resume).
    pub has_environment_state: bool,
}

/// Summarises the checkpoint file at `path`.
pub fn summarize(path: &Path) -> Result<CheckpointSummary> {
    let sections = read_sections(path)?;
    let header = read_header(&sections, path)?;
    Ok(CheckpointSummary {
        iteration: header.iteration,
        env_steps: header.env_steps,
        seed: header.config.runner.seed,
        num_envs: header.config.runner.num_envs,
        sections: sections
            .0
            .iter()
            .map(|(n, d)| (n.clone(), d.len()))
            .collect(),
        has_environment_state: sections.get(ENV_SECTION).is_some(),
    })
}

/// Writes (atomically) a copy of checkpoint `src` without its environment state, the bulk of a
/// checkpoint of many environments: small enough to commit, and a run resumed from it keeps
/// its weights, optimiser, normalisers and history but restarts its environments. Returns the
/// sizes in bytes of `src` and of the copy.
pub fn write_without_environment(src: &Path, dst: &Path) -> Result<(usize, usize)> {
    let bytes = std::fs::read(src).map_err(|e| LearnError::io(src, e))?;
    let mut sections = Sections::decode(&bytes, src)?;
    read_header(&sections, src)?;
    sections.0.retain(|(name, _)| name != ENV_SECTION);
    let slim = sections.encode();
    write_atomic(dst, &slim)?;
    Ok((bytes.len(), slim.len()))
}

/// Parses the JSON header section.
pub fn read_header(sections: &Sections, path: &Path) -> Result<CheckpointHeader> {
    let raw = sections.require("header", path)?;
    serde_json::from_slice(raw).map_err(|e| LearnError::CorruptCheckpoint {
        path: path.to_path_buf(),
        message: format!("bad header: {e}"),
    })
}

/// The actor-critic a decoded checkpoint holds (its networks, built from the header's policy
/// config and shape, on `device`).
pub fn model_from_checkpoint(
    sections: &Sections,
    path: &Path,
    device: &burn::tensor::Device,
) -> Result<crate::policy::ActorCritic> {
    let header = read_header(sections, path)?;
    let s = &header.shape;
    let template = crate::policy::ActorCritic::new(
        &header.config.policy,
        s.actor[0],
        s.critic[0],
        *s.actor.last().unwrap_or(&0),
        &mut crate::random::rng_from_seed(0, 0),
        device,
    );
    let bytes = sections.require("model", path)?;
    let record =
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec())).map_err(record_err)?;
    template
        .try_load_record(record)
        .map_err(|e| LearnError::ShapeMismatch {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
}

/// Writes (atomically) a copy of checkpoint `src` whose actor and critic ignore chosen inputs:
/// the first-layer weights from actor inputs `actor_inputs` and critic inputs `critic_inputs`
/// (indices into the observation) are set to zero, and so are their fused-Adam moments. The
/// networks' output no longer depends on those inputs, and their gradients start from zero.
///
/// Why: a teacher trained with an input zeroed (`env.obs.zeroed`) never received a gradient on
/// its weights from that input, which are still at their random initial values; before it is
/// shown the input, zeroing them makes the switch a no-op at first, so that whatever use of the
/// input follows is learned. Returns how many weights were zeroed.
pub fn zero_input_weights(
    src: &Path,
    dst: &Path,
    actor_inputs: &[usize],
    critic_inputs: &[usize],
) -> Result<usize> {
    let bytes = std::fs::read(src).map_err(|e| LearnError::io(src, e))?;
    let mut sections = Sections::decode(&bytes, src)?;
    let model = model_from_checkpoint(&sections, src, &Default::default())?;
    let mut host = host_from_burn(&model);
    let actor_rows = host.actor.dims[0];
    let critic_rows = host.critic.dims[0];
    for (inputs, rows, what) in [
        (actor_inputs, actor_rows, "actor"),
        (critic_inputs, critic_rows, "critic"),
    ] {
        if let Some(&bad) = inputs.iter().find(|&&i| i >= rows) {
            return Err(LearnError::ShapeMismatch {
                path: src.to_path_buf(),
                message: format!("{what} input {bad} out of range: the {what} has {rows} inputs"),
            });
        }
    }
    let actor_width = host.actor.dims[1];
    let critic_width = host.critic.dims[1];
    let zero_rows = |w: &mut [f32], rows: &[usize], width: usize| {
        for &i in rows {
            w[i * width..(i + 1) * width].fill(0.0);
        }
    };
    zero_rows(&mut host.actor.weights[0], actor_inputs, actor_width);
    zero_rows(&mut host.critic.weights[0], critic_inputs, critic_width);
    let critic_first = host.num_actor_tensors();
    let model = crate::fused::write_to_burn(&host, model);
    let model_bytes = model.into_record().into_bytes().map_err(record_err)?;
    set_section(&mut sections, "model", model_bytes.to_vec());
    if let Some(adam_bytes) = sections.get("fused_adam") {
        let lengths: Vec<usize> = host.tensors().iter().map(|t| t.len()).collect();
        let mut adam =
            adam_from_bytes(adam_bytes, &lengths).map_err(|e| LearnError::CorruptCheckpoint {
                path: src.to_path_buf(),
                message: e.to_string(),
            })?;
        for (tensor, rows, width) in [
            (0, actor_inputs, actor_width),
            (critic_first, critic_inputs, critic_width),
        ] {
            let m = &mut adam.moments[tensor];
            zero_rows(&mut m.moment_1, rows, width);
            zero_rows(&mut m.moment_2, rows, width);
        }
        set_section(&mut sections, "fused_adam", adam_to_bytes(&adam));
    }
    write_atomic(dst, &sections.encode())?;
    Ok((actor_inputs.len() * actor_width) + (critic_inputs.len() * critic_width))
}

fn set_section(sections: &mut Sections, name: &str, bytes: Vec<u8>) {
    match sections.0.iter_mut().find(|(n, _)| n == name) {
        Some((_, b)) => *b = bytes,
        None => sections.0.push((name.to_string(), bytes)),
    }
}

#[cfg(test)]
mod rotating_tests {
    use super::*;

    /// The newest `keep` numbered copies survive; copying other bytes over the main file (as a
    /// user replacing a checkpoint would) leaves the numbered copy of the same iteration intact.
    #[test]
    fn numbered_copies_rotate_and_are_independent_of_the_main_file() {
        let dir = std::env::temp_dir().join(format!("ceer-rotating-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("teacher.ckpt");
        for it in [50, 100, 150, 200] {
            write_rotating(&path, it, format!("it {it}").as_bytes(), 3).unwrap();
        }
        let copies = numbered_copies(&path);
        assert_eq!(copies.len(), 3, "{copies:?}");
        assert!(!numbered_path(&path, 50).exists());
        std::fs::write(&path, b"something else").unwrap();
        assert_eq!(std::fs::read(numbered_path(&path, 200)).unwrap(), b"it 200");
        std::fs::remove_dir_all(&dir).ok();
    }
}
