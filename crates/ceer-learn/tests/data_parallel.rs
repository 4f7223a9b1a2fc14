//! Data-parallel PPO (issue 20) with in-process ranks ([`ceer_learn::collective::threads`]):
//! two ranks that each step half of the environments train the same weights as one process
//! stepping all of them, up to the order of the floating-point sums; the ranks' weights are
//! bit-identical to each other; a rank whose weights differ is named.

use ceer_learn::collective::{Distributed, checksum, threads};
use ceer_learn::random::rng_from_seed;
use ceer_learn::tasks::pendulum::anchor_config;
use ceer_learn::{Observations, Runner, StepResult, TrainConfig, VecEnv};
use rand::Rng;

/// Point masses on a line, `x'' = a`, reward `−x² − 0.1 a²`: each environment's resets draw from
/// a stream keyed by its global index (`first + e`), so a slice of a batch holds the same
/// environments as the batch. Episodes of 24 steps (truncated).
struct PointMasses {
    first: usize,
    x: Vec<f64>,
    v: Vec<f64>,
    steps: Vec<usize>,
    episode: Vec<u64>,
    ret: Vec<f64>,
}

const DT: f64 = 0.05;
const EPISODE: usize = 24;

impl PointMasses {
    fn new(first: usize, n: usize) -> Self {
        let mut s = Self {
            first,
            x: vec![0.0; n],
            v: vec![0.0; n],
            steps: vec![0; n],
            episode: vec![0; n],
            ret: vec![0.0; n],
        };
        (0..n).for_each(|e| s.reset_env(e));
        s
    }

    fn reset_env(&mut self, e: usize) {
        let mut rng = rng_from_seed(1000 + (self.first + e) as u64, self.episode[e]);
        self.x[e] = rng.random_range(-1.0..1.0);
        self.v[e] = rng.random_range(-0.5..0.5);
        self.steps[e] = 0;
        self.ret[e] = 0.0;
        self.episode[e] += 1;
    }

    fn observations(&self) -> Observations {
        let obs: Vec<f32> = (0..self.x.len())
            .flat_map(|e| [self.x[e] as f32, self.v[e] as f32])
            .collect();
        Observations {
            critic_obs: obs.clone(),
            obs,
        }
    }
}

impl VecEnv for PointMasses {
    fn num_envs(&self) -> usize {
        self.x.len()
    }

    fn obs_dim(&self) -> usize {
        2
    }

    fn critic_obs_dim(&self) -> usize {
        2
    }

    fn action_dim(&self) -> usize {
        1
    }

    fn reset(&mut self) -> Observations {
        self.observations()
    }

    fn step(&mut self, actions: &[f32]) -> StepResult {
        let n = self.num_envs();
        let mut rewards = vec![0.0f32; n];
        let mut truncated = vec![false; n];
        let mut episodes = Vec::new();
        for e in 0..n {
            let a = (actions[e] as f64).clamp(-2.0, 2.0);
            self.v[e] += a * DT;
            self.x[e] += self.v[e] * DT;
            let r = -self.x[e].powi(2) - 0.1 * a * a;
            rewards[e] = r as f32;
            self.ret[e] += r;
            self.steps[e] += 1;
            if self.steps[e] == EPISODE {
                truncated[e] = true;
                episodes.push(ceer_learn::EpisodeInfo {
                    env: e,
                    ret: self.ret[e],
                    length: EPISODE,
                    end: "time_out",
                    reward_terms: Vec::new(),
                });
                self.reset_env(e);
            }
        }
        StepResult {
            obs: self.observations(),
            rewards,
            terminated: vec![false; n],
            truncated,
            episodes,
        }
    }
}

const ENVS: usize = 8;
const ITERATIONS: usize = 5;

fn config() -> TrainConfig {
    let mut cfg = anchor_config(7);
    cfg.runner.num_envs = ENVS;
    cfg.ppo.num_steps_per_env = 16;
    cfg.ppo.num_mini_batches = 4;
    cfg.ppo.num_learning_epochs = 3;
    cfg.ppo.engine = ceer_learn::UpdateEngine::Fused;
    cfg.policy.actor_hidden = vec![32, 32];
    cfg.policy.critic_hidden = vec![32, 32];
    cfg.policy.obs_normalization = true;
    cfg
}

fn weights(r: &Runner<PointMasses>) -> Vec<Vec<f32>> {
    let fused = r.ppo.fused.as_ref().expect("the fused engine ran");
    fused.net.tensors().iter().map(|t| t.to_vec()).collect()
}

/// Trains `size` in-process ranks for [`ITERATIONS`] iterations; returns each rank's weights.
fn train_ranks(size: usize, check_every: usize) -> Vec<Vec<Vec<f32>>> {
    let group = threads::group(size);
    std::thread::scope(|scope| {
        let handles: Vec<_> = group
            .into_iter()
            .map(|c| {
                scope.spawn(move || {
                    let d = Distributed::new(Box::new(c), ENVS, check_every);
                    let mut cfg = config();
                    cfg.runner.num_envs = d.envs.len();
                    let env = PointMasses::new(d.envs.start, d.envs.len());
                    let mut r = Runner::new(env, cfg).unwrap();
                    r.set_distributed(d).unwrap();
                    r.learn(ITERATIONS, |_, _| Ok(())).unwrap();
                    weights(&r)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// One process with all 8 environments against two ranks of 4 after 5 iterations (60 Adam
/// steps): the weights agree to reduction-order rounding, far below what training moved them.
#[test]
fn two_ranks_train_the_weights_of_one_process() {
    let single = {
        let mut r = Runner::new(PointMasses::new(0, ENVS), config()).unwrap();
        let before = {
            r.ppo.begin_rollout();
            weights(&r)
        };
        r.learn(ITERATIONS, |_, _| Ok(())).unwrap();
        let after = weights(&r);
        let moved = max_diff(&before, &after);
        assert!(moved > 1e-3, "training moved the weights by only {moved}");
        after
    };
    let ranks = train_ranks(2, 1);
    assert_eq!(
        max_diff(&ranks[0], &ranks[1]),
        0.0,
        "the ranks' weights differ from each other"
    );
    let diff = max_diff(&single, &ranks[0]);
    eprintln!("one process vs two ranks after {ITERATIONS} iterations: max |Δw| = {diff:.3e}");
    assert!(diff <= 1e-4, "max |Δw| = {diff}");
    // One rank of one is the one-process run bit for bit.
    let one = train_ranks(1, 1);
    assert_eq!(max_diff(&single, &one[0]), 0.0);
}

/// A rank whose weights differ from rank 0's is named by the checksum comparison.
#[test]
fn a_diverged_rank_is_named() {
    let group = threads::group(3);
    let results: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = group
            .into_iter()
            .map(|c| {
                scope.spawn(move || {
                    let rank = ceer_learn::collective::Collective::rank(&c);
                    let d = Distributed::new(Box::new(c), ENVS, 1);
                    let w = if rank == 2 { [1.0f32, 2.5] } else { [1.0, 2.0] };
                    d.check_agreement(checksum(&[&w[..]]), 4)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for r in &results {
        let e = r.as_ref().unwrap_err().to_string();
        assert!(
            e.contains("rank(s) [2]") && e.contains("iteration 4"),
            "{e}"
        );
    }
}
