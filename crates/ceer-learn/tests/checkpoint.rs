//! Resume is bit-exact; truncated, corrupt and wrong-shape checkpoints are refused clearly.

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;
use ceer_learn::policy::{ActorCritic, to_vec};
use ceer_learn::tasks::pendulum::{PendulumObs, PendulumVecEnv, anchor_config};
use ceer_learn::{LearnError, Runner, TrainConfig, UpdateEngine};

fn small_config(seed: u64) -> TrainConfig {
    let mut c = anchor_config(seed);
    c.runner.num_envs = 8;
    c.ppo.num_steps_per_env = 16;
    c.ppo.num_learning_epochs = 2;
    c.ppo.num_mini_batches = 4;
    c.policy.actor_hidden = vec![16, 16];
    c.policy.critic_hidden = vec![16, 16];
    c.policy.obs_normalization = true; // exercise the normaliser's save/restore too
    c
}

fn env(c: &TrainConfig) -> PendulumVecEnv {
    PendulumVecEnv::new(c.runner.num_envs, c.runner.seed, PendulumObs::Full)
}

struct Collect(Vec<Vec<f32>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        self.0.push(to_vec(p.val()));
    }
}

fn params(m: &ActorCritic) -> Vec<Vec<u32>> {
    let mut c = Collect(Vec::new());
    m.visit(&mut c);
    c.0.iter()
        .map(|v| v.iter().map(|x| x.to_bits()).collect())
        .collect()
}

fn run(r: &mut Runner<PendulumVecEnv>, n: usize) {
    r.learn(n, |_, _| Ok(())).unwrap();
}

#[test]
fn resumed_run_equals_uninterrupted_run_bit_for_bit() {
    check_resume(UpdateEngine::Fused);
}

#[test]
fn resumed_burn_engine_run_equals_uninterrupted_run_bit_for_bit() {
    check_resume(UpdateEngine::Burn);
}

/// A checkpoint holding only burn optimiser state (written by the burn engine, or before the
/// fused engine existed) continues on the burn engine even when the new config asks for the
/// fused one, so the resumed run still equals the uninterrupted one.
#[test]
fn a_burn_checkpoint_resumes_on_the_burn_engine() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ck.ckpt");
    let mut cfg = small_config(12);
    cfg.ppo.engine = UpdateEngine::Burn;
    let mut full = Runner::new(env(&cfg), cfg.clone()).unwrap();
    run(&mut full, 4);
    let mut first = Runner::new(env(&cfg), cfg.clone()).unwrap();
    run(&mut first, 2);
    first.save_checkpoint(&ckpt).unwrap();
    let mut fused_cfg = cfg.clone();
    fused_cfg.ppo.engine = UpdateEngine::Fused;
    let mut resumed = Runner::resume_with_config(env(&cfg), Some(fused_cfg), &ckpt).unwrap();
    assert_eq!(resumed.ppo.cfg.engine, UpdateEngine::Burn);
    run(&mut resumed, 2);
    assert_eq!(params(&full.ppo.model), params(&resumed.ppo.model));
}

fn check_resume(engine: UpdateEngine) {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ck.ckpt");
    let mut cfg = small_config(11);
    cfg.ppo.engine = engine;
    let (k, m) = (3, 3);

    let mut full = Runner::new(env(&cfg), cfg.clone()).unwrap();
    run(&mut full, k + m);

    let mut first = Runner::new(env(&cfg), cfg.clone()).unwrap();
    run(&mut first, k);
    first.save_checkpoint(&ckpt).unwrap();
    drop(first);
    let mut resumed = Runner::resume(env(&cfg), &ckpt).unwrap();
    assert_eq!(resumed.iteration, k);
    run(&mut resumed, m);

    assert_eq!(params(&full.ppo.model), params(&resumed.ppo.model));
    assert_eq!(
        full.ppo.learning_rate.to_bits(),
        resumed.ppo.learning_rate.to_bits()
    );
    let strip = |r: &Runner<PendulumVecEnv>| -> Vec<_> {
        r.history.iter().map(|h| h.without_timing()).collect()
    };
    assert_eq!(strip(&full), strip(&resumed));
    assert_eq!(full.obs_norm, resumed.obs_norm);
    assert_eq!(full.env_steps, resumed.env_steps);
    // The optimiser state must have come back too: one more iteration still agrees.
    run(&mut full, 1);
    run(&mut resumed, 1);
    assert_eq!(params(&full.ppo.model), params(&resumed.ppo.model));
    // And the run really changed the parameters.
    let fresh = Runner::new(env(&cfg), cfg.clone()).unwrap();
    assert_ne!(params(&fresh.ppo.model), params(&full.ppo.model));
}

fn saved(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
    let cfg = small_config(3);
    let mut r = Runner::new(env(&cfg), cfg).unwrap();
    run(&mut r, 1);
    let p = dir.join("ck.ckpt");
    r.save_checkpoint(&p).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    (p, bytes)
}

fn resume_err(path: &Path, cfg: Option<TrainConfig>) -> LearnError {
    let c = cfg.clone().unwrap_or_else(|| small_config(3));
    match Runner::resume_with_config(env(&c), cfg, path) {
        Ok(_) => panic!("resume should fail"),
        Err(e) => e,
    }
}

#[test]
fn truncated_checkpoint_is_reported_as_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let (p, bytes) = saved(dir.path());
    for cut in [bytes.len() - 1, bytes.len() / 2, 10] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let e = resume_err(&p, None);
        assert!(matches!(e, LearnError::CorruptCheckpoint { .. }), "{e}");
        assert!(e.to_string().contains("corrupt checkpoint"), "{e}");
    }
}

#[test]
fn flipped_byte_is_reported_as_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let (p, mut bytes) = saved(dir.path());
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    std::fs::write(&p, &bytes).unwrap();
    let e = resume_err(&p, None);
    assert!(e.to_string().contains("checksum mismatch"), "{e}");
}

#[test]
fn different_network_shape_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _) = saved(dir.path());
    let mut other = small_config(3);
    other.policy.actor_hidden = vec![32, 16];
    let e = resume_err(&p, Some(other));
    assert!(matches!(e, LearnError::ShapeMismatch { .. }), "{e}");
    assert!(e.to_string().contains("different network shape"), "{e}");
}

#[test]
fn checkpoint_write_is_atomic_and_leaves_no_temp_files() {
    let dir = tempfile::tempdir().unwrap();
    let (p, _) = saved(dir.path());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![p.file_name().unwrap().to_owned()]);
}

/// `write_without_environment` drops the environment section and nothing else: every other
/// section is byte-equal, the summary says so, and a run resumed from the copy has the same
/// weights, optimiser step and history as one resumed from the full checkpoint.
#[test]
fn slim_copy_drops_only_the_environment_state() {
    use ceer_learn::checkpoint::{
        ENV_SECTION, read_sections, summarize, write_without_environment,
    };
    let dir = tempfile::tempdir().unwrap();
    let (full_path, full_bytes) = saved(dir.path());
    let slim_path = dir.path().join("slim.ckpt");
    let (before, after) = write_without_environment(&full_path, &slim_path).unwrap();
    assert_eq!(before, full_bytes.len());
    assert_eq!(after, std::fs::metadata(&slim_path).unwrap().len() as usize);
    let full = read_sections(&full_path).unwrap();
    let slim = read_sections(&slim_path).unwrap();
    assert!(
        full.get(ENV_SECTION).is_some(),
        "the pendulum saves its state"
    );
    assert!(slim.get(ENV_SECTION).is_none());
    let others: Vec<_> = full
        .0
        .iter()
        .filter(|(n, _)| n != ENV_SECTION)
        .cloned()
        .collect();
    assert_eq!(slim.0, others);
    assert!(summarize(&full_path).unwrap().has_environment_state);
    let s = summarize(&slim_path).unwrap();
    assert!(!s.has_environment_state);
    assert_eq!((s.iteration, s.num_envs), (1, 8));

    let cfg = small_config(3);
    let a = Runner::resume(env(&cfg), &full_path).unwrap();
    let b = Runner::resume(env(&cfg), &slim_path).unwrap();
    assert_eq!(params(&a.ppo.model), params(&b.ppo.model));
    assert_eq!(a.history, b.history);
    assert_eq!(a.obs_norm, b.obs_norm);
    // A file that is not a checkpoint is refused with its path, and nothing is written.
    let bad = dir.path().join("bad.ckpt");
    std::fs::write(&bad, b"not a checkpoint").unwrap();
    let out = dir.path().join("out.ckpt");
    let err = write_without_environment(&bad, &out)
        .unwrap_err()
        .to_string();
    assert!(err.contains("bad.ckpt"), "{err}");
    assert!(!out.exists());
}

/// `zero_input_weights` makes the actor and the critic independent of the chosen inputs (a
/// change of those inputs moves neither output) and leaves every other parameter, the
/// normaliser and the history bit-for-bit as they were; a resumed run trains on from it.
#[test]
fn zeroed_input_weights_make_both_networks_ignore_those_inputs() {
    use ceer_learn::checkpoint::zero_input_weights;
    use ceer_learn::fused::host_from_burn;
    use ceer_learn::fused::mlp::Activations;
    let dir = tempfile::tempdir().unwrap();
    let (full_path, _) = saved(dir.path());
    let out = dir.path().join("zeroed.ckpt");
    let zeroed = zero_input_weights(&full_path, &out, &[1], &[1]).unwrap();
    assert_eq!(zeroed, 2 * 16, "one input row of each 16-wide first layer");
    let cfg = small_config(3);
    let before = Runner::resume(env(&cfg), &full_path).unwrap();
    let mut after = Runner::resume(env(&cfg), &out).unwrap();
    let (b, a) = (
        host_from_burn(&before.ppo.model),
        host_from_burn(&after.ppo.model),
    );
    let outputs = |net: &ceer_learn::fused::DenseMlp, x: &[f32]| {
        let mut acts = Activations::default();
        net.forward(x, 1, &mut acts);
        acts.outputs.last().unwrap().clone()
    };
    for (old, new) in [(&b.actor, &a.actor), (&b.critic, &a.critic)] {
        let width = old.dims[1];
        for (l, (wo, wn)) in old.weights.iter().zip(&new.weights).enumerate() {
            for (k, (x, y)) in wo.iter().zip(wn).enumerate() {
                if l == 0 && k / width == 1 {
                    assert_eq!(*y, 0.0);
                } else {
                    assert_eq!(x.to_bits(), y.to_bits(), "layer {l} weight {k} changed");
                }
            }
        }
        assert_eq!(old.biases, new.biases);
        let base = outputs(new, &[0.3, -0.8, 1.5]);
        assert_eq!(outputs(new, &[0.3, 5.0, 1.5]), base, "input 1 still acts");
        assert_ne!(
            outputs(new, &[-0.9, -0.8, 1.5]),
            base,
            "input 0 no longer acts"
        );
        assert_ne!(
            outputs(old, &[0.3, 5.0, 1.5]),
            outputs(old, &[0.3, -0.8, 1.5])
        );
    }
    assert_eq!(before.obs_norm, after.obs_norm);
    assert_eq!(before.history, after.history);
    run(&mut after, 1);
    let err = zero_input_weights(&full_path, &out, &[3], &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("actor input 3 out of range"), "{err}");
}
