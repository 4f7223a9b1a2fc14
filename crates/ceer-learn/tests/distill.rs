//! Teacher–student on Pendulum: the teacher sees [cos θ, sin θ, θ̇]; the student sees only
//! [cos θ, sin θ] over the last 3 steps (θ̇ must be inferred) and has an auxiliary head that
//! predicts θ̇. The student's return approaches the teacher's and the aux error drops; PPO
//! fine-tuning with the asymmetric critic then keeps it there.

use burn::module::Module;
use ceer_learn::DeterministicPolicy;
use ceer_learn::distill::{DistillConfig, Distiller};
use ceer_learn::policy::to_vec;
use ceer_learn::runner::evaluate_policy;
use ceer_learn::tasks::pendulum::{PendulumObs, PendulumVecEnv, anchor_config};
use ceer_learn::{PolicyConfig, Runner, StdKind, VecEnv};

const HISTORY: PendulumObs = PendulumObs::History {
    len: 3,
    noise_std: 0.0,
};

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

#[test]
fn student_with_history_approaches_teacher_and_aux_error_drops() {
    let cfg = anchor_config(21);
    let env = PendulumVecEnv::new(64, 21, PendulumObs::Full);
    let mut teacher = Runner::new(env, cfg.clone()).unwrap();
    teacher.learn(40, |_, _| Ok(())).unwrap();
    let teacher_ret = mean(
        &teacher
            .evaluate(&mut PendulumVecEnv::new(20, 5, PendulumObs::Full), 400)
            .unwrap(),
    );

    let student_cfg = PolicyConfig {
        actor_hidden: vec![128, 128],
        critic_hidden: vec![64, 64],
        std_kind: StdKind::Scalar,
        ..PolicyConfig::default()
    };
    let dcfg = DistillConfig {
        aux_target_indices: vec![2],
        label_clip: Some(2.0),
        max_grad_norm: 10.0,
        learning_rate: 3e-3,
        seed: 3,
        aggregate_rollouts: 8,
        ..DistillConfig::default()
    };
    let env = PendulumVecEnv::new(64, 22, HISTORY);
    let mut d = Distiller::new(env, &teacher.ppo.model, None, &student_cfg, dcfg).unwrap();
    let aux_before = d.aux_error(24).unwrap().unwrap();
    let losses: Vec<f64> = (0..100).map(|_| d.iterate().unwrap().action_loss).collect();
    let (first, last) = (mean(&losses[..5]), mean(&losses[90..]));
    let aux_after = d.aux_error(24).unwrap().unwrap();
    let mut student = DeterministicPolicy::new(&d.student.policy.valid(), None).unwrap();
    let mut eval = PendulumVecEnv::new(20, 5, HISTORY);
    let student_returns = evaluate_policy(&mut student, &mut eval, 400).unwrap();
    let student_ret = mean(&student_returns);
    let student_median = median(&student_returns);
    let mut sorted = student_returns.clone();
    sorted.sort_by(f64::total_cmp);
    eprintln!("student returns {sorted:.0?}");
    eprintln!(
        "teacher {teacher_ret:.1}, student {student_ret:.1} (median {student_median:.1}); action loss {:.4} → {:.4}; aux mse {aux_before:.3} → {aux_after:.3}",
        first, last
    );
    assert!(teacher_ret > -400.0, "teacher {teacher_ret}");
    // With dataset aggregation (8 rollouts) the student reaches the teacher within 100
    // iterations (measured −154 vs −142). Without it, the student trains on its latest rollout
    // only, forgets states it stops visiting, and its return oscillated between −150 and −480
    // from iteration to iteration and with the teacher's exact weights.
    assert!(
        student_ret > teacher_ret - 100.0,
        "student {student_ret} (median {student_median}) vs teacher {teacher_ret}"
    );
    assert!(
        aux_after < 0.1 * aux_before,
        "aux {aux_before} → {aux_after}"
    );
    assert!(last < 0.2 * first, "action loss {first} → {last}");

    // PPO fine-tuning of the student (actor on history, critic on the privileged state).
    let mut ft_cfg = cfg.clone();
    ft_cfg.policy = student_cfg;
    ft_cfg.ppo.learning_rate = 1e-4;
    let mut model = d.student.policy.clone();
    model.actor.log_std = teacher.ppo.model.actor.log_std.clone();
    let env = PendulumVecEnv::new(64, 23, HISTORY);
    let w0 = to_vec(model.actor.mlp.layers[0].weight.val());
    let mut ft = Runner::from_model(env, ft_cfg, model).unwrap();
    assert_eq!(to_vec(ft.ppo.model.actor.mlp.layers[0].weight.val()), w0);
    ft.learn(5, |_, _| Ok(())).unwrap();
    assert_ne!(to_vec(ft.ppo.model.actor.mlp.layers[0].weight.val()), w0);
    let ft_ret = mean(
        &ft.evaluate(&mut PendulumVecEnv::new(20, 5, HISTORY), 400)
            .unwrap(),
    );
    eprintln!("fine-tuned student {ft_ret:.3} (before: {student_ret:.3})");
    assert!(
        ft_ret > teacher_ret - 150.0,
        "fine-tuned {ft_ret} vs teacher {teacher_ret}"
    );
}

/// Pendulum whose student observation is NaN for the environments in `poison`: at reset only,
/// or after every step too (a diverged simulator's output, as far as the distiller can tell).
/// The teacher acts on the clean critic observation, so the pendulums themselves stay finite.
struct Poisoned {
    inner: PendulumVecEnv,
    poison: Vec<usize>,
    every_step: bool,
}

impl Poisoned {
    fn poison(&self, obs: &mut ceer_learn::vec_env::Observations) {
        let w = self.inner.obs_dim();
        for &e in &self.poison {
            obs.obs[e * w] = f32::NAN;
        }
    }
}

impl VecEnv for Poisoned {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn critic_obs_dim(&self) -> usize {
        self.inner.critic_obs_dim()
    }
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn reset(&mut self) -> ceer_learn::vec_env::Observations {
        let mut obs = self.inner.reset();
        self.poison(&mut obs);
        obs
    }
    fn step(&mut self, actions: &[f32]) -> ceer_learn::vec_env::StepResult {
        let mut r = self.inner.step(actions);
        if self.every_step {
            self.poison(&mut r.obs);
        }
        r
    }
}

/// A non-finite student observation poisons exactly the minibatches it lands in: those steps
/// are skipped and counted, the others train; with every sample poisoned the student's weights
/// do not move at all, and nothing non-finite ever reaches them.
#[test]
fn non_finite_distillation_steps_are_skipped() {
    use ceer_learn::fused::host_from_burn;
    let teacher_env = PendulumVecEnv::new(64, 1, PendulumObs::Full);
    let teacher = Runner::new(teacher_env, anchor_config(1)).unwrap();
    let student_cfg = PolicyConfig {
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..PolicyConfig::default()
    };
    // β = 1 in the first iteration: every step runs the teacher's action, so a poisoned
    // student observation never reaches the pendulum.
    let dcfg = DistillConfig {
        aggregate_rollouts: 1,
        num_learning_epochs: 5,
        num_mini_batches: 4,
        teacher_action_share: 1.0,
        teacher_action_decay_iterations: 10,
        seed: 2,
        ..DistillConfig::default()
    };
    let run = |poison: Vec<usize>, every_step: bool| {
        let env = Poisoned {
            inner: PendulumVecEnv::new(8, 3, HISTORY),
            poison,
            every_step,
        };
        assert_eq!(env.num_envs(), 8);
        let mut d =
            Distiller::new(env, &teacher.ppo.model, None, &student_cfg, dcfg.clone()).unwrap();
        let before = host_from_burn(&d.student.policy.valid());
        let m = d.iterate().unwrap();
        (before, host_from_burn(&d.student.policy.valid()), m)
    };
    let finite = |h: &ceer_learn::fused::HostActorCritic| {
        h.tensors().iter().all(|t| t.iter().all(|x| x.is_finite()))
    };
    let (before, after, clean) = run(vec![], false);
    assert_eq!(clean.skipped_updates, 0);
    assert!(
        before.tensors() != after.tensors(),
        "a clean iteration trains"
    );
    // One poisoned sample (env 5's first observation) lands in one minibatch per epoch: 5 of
    // the 5 × 4 steps are skipped, the other 15 train.
    let (_, after, one) = run(vec![5], false);
    assert_eq!(one.skipped_updates, 5, "{one:?}");
    assert!(one.action_loss.is_finite(), "{one:?}");
    assert!(
        finite(&after),
        "non-finite weights after a poisoned iteration"
    );
    let (before, after, all) = run((0..8).collect(), true);
    assert_eq!(all.skipped_updates, 20, "{all:?}");
    assert_eq!(before.tensors(), after.tensors(), "weights moved");
}

/// A pendulum batch whose step fails from its `fail_at`-th call on, as a GPU backend that
/// loses its device does.
struct FailingAt {
    inner: PendulumVecEnv,
    calls: usize,
    fail_at: usize,
}

impl VecEnv for FailingAt {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn critic_obs_dim(&self) -> usize {
        self.inner.critic_obs_dim()
    }
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn reset(&mut self) -> ceer_learn::vec_env::Observations {
        self.inner.reset()
    }
    fn step(&mut self, actions: &[f32]) -> ceer_learn::vec_env::StepResult {
        self.try_step(actions).expect("device lost")
    }
    fn try_step(&mut self, actions: &[f32]) -> Result<ceer_learn::vec_env::StepResult, String> {
        self.calls += 1;
        if self.calls >= self.fail_at {
            return Err("wgpu physics backend failed: device lost".into());
        }
        Ok(self.inner.step(actions))
    }
}

/// A failing environment step ends PPO and distillation iterations with an error that names
/// the iteration and the environment's message, never a panic, and before any update: the
/// weights and the history stay as the last complete iteration left them.
#[test]
fn a_failing_environment_step_is_an_error_not_a_panic() {
    use ceer_learn::LearnError;
    use ceer_learn::fused::host_from_burn;
    let mut cfg = anchor_config(4);
    cfg.runner.num_envs = 8;
    cfg.ppo.num_steps_per_env = 16;
    let env = FailingAt {
        inner: PendulumVecEnv::new(8, 4, PendulumObs::Full),
        calls: 0,
        fail_at: 16 + 5,
    };
    let mut runner = Runner::new(env, cfg).unwrap();
    runner.iterate().expect("the first rollout completes");
    let weights = host_from_burn(&runner.ppo.model.valid());
    match runner.iterate() {
        Err(LearnError::EnvStep { iteration, message }) => {
            assert_eq!(iteration, 2);
            assert!(message.contains("device lost"), "{message}");
        }
        other => panic!("expected an EnvStep error, got {other:?}"),
    }
    assert_eq!(runner.iteration, 1);
    assert_eq!(runner.history.len(), 1);
    assert_eq!(
        host_from_burn(&runner.ppo.model.valid()).tensors(),
        weights.tensors(),
        "no update after a failed rollout"
    );

    let student_cfg = PolicyConfig {
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..PolicyConfig::default()
    };
    let env = FailingAt {
        inner: PendulumVecEnv::new(8, 4, PendulumObs::Full),
        calls: 0,
        fail_at: 3,
    };
    let mut d = Distiller::new(
        env,
        &runner.ppo.model,
        None,
        &student_cfg,
        DistillConfig::default(),
    )
    .unwrap();
    let before = host_from_burn(&d.student.policy.valid());
    let err = d.iterate().unwrap_err();
    assert!(
        matches!(&err, LearnError::EnvStep { iteration: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("device lost"), "{err}");
    assert_eq!(
        before.tensors(),
        host_from_burn(&d.student.policy.valid()).tensors()
    );
    assert_eq!(d.iteration(), 0);
}

/// A Pendulum teacher after 2 PPO iterations and a small student network.
fn tiny_teacher_and_student() -> (Runner<PendulumVecEnv>, PolicyConfig) {
    let teacher_env = PendulumVecEnv::new(64, 1, PendulumObs::Full);
    let mut teacher = Runner::new(teacher_env, anchor_config(1)).unwrap();
    teacher.learn(2, |_, _| Ok(())).unwrap();
    let student_cfg = PolicyConfig {
        actor_hidden: vec![32, 16],
        critic_hidden: vec![16],
        ..PolicyConfig::default()
    };
    (teacher, student_cfg)
}

/// The fused engine computes burn's distillation step: from the same start, three iterations
/// (action and head losses, clip, Adam; the rollouts follow the student, so they depend on
/// the weights too) leave the actor and the head within f32 rounding of burn's, far closer to
/// each other than to where they started, with the same losses.
#[test]
fn fused_distillation_equals_burn_autodiff() {
    use ceer_learn::UpdateEngine;
    use ceer_learn::fused::mlp_from_burn;
    let (teacher, student_cfg) = tiny_teacher_and_student();
    let run = |engine: UpdateEngine| {
        let dcfg = DistillConfig {
            aux_target_indices: vec![2],
            aggregate_rollouts: 2,
            max_grad_norm: 0.5,
            label_clip: Some(2.0),
            seed: 4,
            engine,
            ..DistillConfig::default()
        };
        let env = PendulumVecEnv::new(16, 3, HISTORY);
        let mut d = Distiller::new(env, &teacher.ppo.model, None, &student_cfg, dcfg).unwrap();
        let start = mlp_from_burn(&d.student.policy.actor.mlp);
        let metrics: Vec<_> = (0..3).map(|_| d.iterate().unwrap()).collect();
        let actor = mlp_from_burn(&d.student.policy.actor.mlp);
        let aux = mlp_from_burn(d.student.aux.as_ref().unwrap());
        (start, actor, aux, metrics)
    };
    let (start, burn_actor, burn_aux, burn_m) = run(UpdateEngine::Burn);
    let (start_f, fused_actor, fused_aux, fused_m) = run(UpdateEngine::Fused);
    assert_eq!(start.weights, start_f.weights, "same initial student");
    let dist = |a: &ceer_learn::fused::DenseMlp, b: &ceer_learn::fused::DenseMlp| {
        a.tensors()
            .iter()
            .zip(b.tensors())
            .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| ((p - q) as f64).powi(2)))
            .sum::<f64>()
            .sqrt()
    };
    let moved = dist(&burn_actor, &start);
    let gap = dist(&burn_actor, &fused_actor);
    eprintln!(
        "actor moved {moved:.3e}, burn-fused gap {gap:.3e}; head gap {:.3e}",
        dist(&burn_aux, &fused_aux)
    );
    assert!(moved > 1e-2, "the student trained ({moved})");
    assert!(
        gap < 1e-3 * moved,
        "actor: gap {gap} against a move of {moved}"
    );
    let head_norm = dist(
        &burn_aux,
        &ceer_learn::fused::DenseMlp::zeros(&burn_aux.dims),
    );
    assert!(dist(&burn_aux, &fused_aux) < 1e-3 * head_norm);
    for (b, f) in burn_m.iter().zip(&fused_m) {
        assert!(
            (b.action_loss - f.action_loss).abs() <= 1e-4 * b.action_loss.max(1e-6),
            "{b:?} vs {f:?}"
        );
        assert!(
            (b.aux_loss - f.aux_loss).abs() <= 1e-4 * b.aux_loss.max(1e-6),
            "{b:?} vs {f:?}"
        );
        assert_eq!(b.skipped_updates, f.skipped_updates);
    }
}

/// A student distilled with `normalize_student` carries running statistics of every
/// observation it collected (count = iterations × steps × envs), acts through them, and a
/// checkpoint restores them so that the run continues exactly.
#[test]
fn a_normalised_student_resumes_exactly() {
    let (teacher, student_cfg) = tiny_teacher_and_student();
    let dcfg = DistillConfig {
        aggregate_rollouts: 2,
        num_steps_per_env: 8,
        teacher_action_share: 1.0,
        teacher_action_decay_iterations: 4,
        seed: 5,
        normalize_student: true,
        ..DistillConfig::default()
    };
    let make = || {
        let env = PendulumVecEnv::new(16, 3, HISTORY);
        Distiller::new(env, &teacher.ppo.model, None, &student_cfg, dcfg.clone()).unwrap()
    };
    let mut d = make();
    d.iterate().unwrap();
    let norm = d.student_norm.clone().expect("a student normaliser");
    assert_eq!(norm.count, (8 * 16) as f64);
    assert!(
        norm.variance().iter().all(|v| *v > 0.0),
        "statistics were gathered"
    );
    d.iterate().unwrap();
    let bytes = d.checkpoint_bytes().unwrap();
    let cont = d.iterate().unwrap();
    let mut resumed = make();
    resumed
        .restore(&bytes, std::path::Path::new("test.ckpt"))
        .unwrap();
    assert_eq!(
        resumed.student_norm.as_ref().unwrap().count,
        (2 * 8 * 16) as f64
    );
    let again = resumed.iterate().unwrap();
    assert_eq!(cont, again, "the resumed run continues exactly");
    assert_eq!(resumed.student_norm, d.student_norm);
    let w = |x: &Distiller<PendulumVecEnv>| {
        ceer_learn::fused::mlp_from_burn(&x.student.policy.actor.mlp).weights
    };
    assert_eq!(w(&resumed), w(&d));
}

/// The per-iteration episode statistics count every ended episode by its cause, with a
/// plausible length. Pendulum's episodes only time out, at 200 steps, and the distiller spreads
/// the environments' first episodes over that span: in 9 iterations of 24 steps (216 steps)
/// every one of the 16 environments ends once or twice, no episode is longer than 200 steps
/// or than the run so far, and none counts as a termination.
#[test]
fn episode_ends_are_counted_by_cause_with_their_lengths() {
    use ceer_learn::tasks::pendulum::MAX_EPISODE_STEPS;
    let teacher = Runner::new(
        PendulumVecEnv::new(64, 1, PendulumObs::Full),
        anchor_config(1),
    )
    .unwrap();
    let student_cfg = PolicyConfig {
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..PolicyConfig::default()
    };
    let dcfg = DistillConfig {
        num_steps_per_env: 24,
        seed: 4,
        ..DistillConfig::default()
    };
    let env = PendulumVecEnv::new(16, 9, HISTORY);
    let mut d = Distiller::new(env, &teacher.ppo.model, None, &student_cfg, dcfg).unwrap();
    let mut ended = 0;
    for iteration in 1..=9 {
        let m = d.iterate().unwrap();
        assert_eq!(m.env_steps, 16 * 24);
        let n: usize = m
            .episode_ends
            .iter()
            .map(|(end, n)| {
                assert_eq!(end, "time_out");
                *n
            })
            .sum();
        ended += n;
        match m.mean_episode_length {
            Some(length) => {
                assert!(n > 0);
                assert!(length >= 1.0 && length <= (MAX_EPISODE_STEPS.min(24 * iteration)) as f64);
                assert_eq!(
                    m.fall_fraction,
                    Some(0.0),
                    "a time-out is not a termination"
                );
            }
            None => assert_eq!(n, 0),
        }
    }
    assert!((16..=32).contains(&ended), "{ended} episodes ended");
}
