//! Per-term reward logging: the `reward/<term>` CSV columns and `Episode_Reward/<term>`
//! TensorBoard scalars hold each term's mean episode sum over the episodes that ended in the
//! iteration, and a written CSV reads back through `MetricsTable`.

use ceer_learn::IterationMetrics;
use ceer_learn::logging::{MetricsTable, csv_header, csv_row, reward_term_names, write_csv};
use ceer_learn::tensorboard::history_scalars;

fn row(i: usize, ended: usize, sums: &[(&str, f64)]) -> IterationMetrics {
    IterationMetrics {
        iteration: i,
        env_steps: 1000 * i as u64,
        mean_return: Some(1.0),
        mean_episode_length: Some(10.0),
        episodes_ended: ended,
        episode_return_sum: sums.iter().map(|s| s.1).sum(),
        surrogate_loss: 0.0,
        value_loss: 0.0,
        entropy: 0.0,
        kl: 0.0,
        learning_rate: 1e-3,
        action_std: 1.0,
        skipped_updates: 0,
        iteration_s: 1.0,
        steps_per_s: 1000.0,
        reward_term_sums: sums.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        ..Default::default()
    }
}

fn history() -> Vec<IterationMetrics> {
    vec![
        row(1, 4, &[("alive", 8.0), ("torques", -2.0)]),
        row(2, 0, &[("alive", 0.0), ("torques", 0.0)]),
        row(3, 2, &[("alive", 5.0), ("torques", -0.5)]),
    ]
}

#[test]
fn csv_has_one_column_per_term_with_the_mean_episode_sum() {
    let h = history();
    let terms = reward_term_names(&h);
    assert_eq!(terms, ["alive", "torques"]);
    let header = csv_header(&terms, &[]);
    assert!(header.ends_with(",logging_s,collective_s,reward/alive,reward/torques"));
    let r1 = csv_row(&h[0], &terms, &[]);
    assert!(r1.ends_with(",2,-0.5"), "{r1}");
    let r2 = csv_row(&h[1], &terms, &[]);
    assert!(
        r2.ends_with(",,"),
        "no episode ended: empty fields, got {r2}"
    );
    let r3 = csv_row(&h[2], &terms, &[]);
    assert!(r3.ends_with(",2.5,-0.25"), "{r3}");
}

#[test]
fn histories_without_terms_keep_the_fixed_columns() {
    let h = vec![row(1, 3, &[])];
    let terms = reward_term_names(&h);
    assert!(terms.is_empty());
    assert_eq!(csv_header(&terms, &[]), ceer_learn::logging::CSV_HEADER);
}

#[test]
fn tensorboard_has_an_episode_reward_scalar_per_term() {
    let s = history_scalars(&history(), 100.0);
    let alive: Vec<_> = s
        .iter()
        .filter(|x| x.tag == "Episode_Reward/alive")
        .collect();
    assert_eq!(alive.len(), 2, "iteration 2 ended no episode: no point");
    assert_eq!((alive[0].step, alive[0].value), (1, 2.0));
    assert_eq!((alive[1].step, alive[1].value), (3, 2.5));
}

#[test]
fn written_csv_reads_back_as_a_table() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("metrics.csv");
    write_csv(&path, &history()).expect("written");
    let t = MetricsTable::read(&path).expect("parsed");
    assert_eq!(t.rows.len(), 3);
    let pts = t.points("env_steps", "reward/torques").expect("columns");
    assert_eq!(pts, [(1000.0, -0.5), (3000.0, -0.25)]);
    let err = t
        .points("env_steps", "reward/nope")
        .unwrap_err()
        .to_string();
    assert!(err.contains("reward/nope"), "{err}");
}

#[test]
fn ragged_csv_is_an_error_naming_the_line() {
    let err = MetricsTable::parse("a,b\n1,2\n3\n", std::path::Path::new("m.csv"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("m.csv") && err.contains("line 3"), "{err}");
}

/// `n` environments whose episodes last 5, 6 or 7 steps (by env index) with two named terms:
/// `alive` = 1 per step and `effort` = −0.1·a².
struct TermsEnv {
    steps: Vec<usize>,
    sums: Vec<[f64; 2]>,
}

impl ceer_learn::VecEnv for TermsEnv {
    fn num_envs(&self) -> usize {
        self.steps.len()
    }
    fn obs_dim(&self) -> usize {
        1
    }
    fn critic_obs_dim(&self) -> usize {
        1
    }
    fn action_dim(&self) -> usize {
        1
    }
    fn reset(&mut self) -> ceer_learn::Observations {
        let n = self.num_envs();
        ceer_learn::Observations {
            obs: vec![0.0; n],
            critic_obs: vec![0.0; n],
        }
    }
    fn step(&mut self, actions: &[f32]) -> ceer_learn::StepResult {
        let n = self.num_envs();
        let mut out = ceer_learn::StepResult {
            obs: self.reset(),
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            episodes: Vec::new(),
        };
        for (e, &action) in actions.iter().enumerate().take(n) {
            let a = f64::from(action);
            let terms = [1.0, -0.1 * a * a];
            out.rewards[e] = (terms[0] + terms[1]) as f32;
            self.sums[e][0] += terms[0];
            self.sums[e][1] += terms[1];
            self.steps[e] += 1;
            if self.steps[e] == 5 + e % 3 {
                out.truncated[e] = true;
                out.episodes.push(ceer_learn::EpisodeInfo {
                    env: e,
                    ret: self.sums[e][0] + self.sums[e][1],
                    length: self.steps[e],
                    // Episodes of 5 steps are called falls, the others time-outs.
                    end: if self.steps[e] == 5 {
                        "fall"
                    } else {
                        "time_out"
                    },
                    reward_terms: self.sums[e].to_vec(),
                });
                self.steps[e] = 0;
                self.sums[e] = [0.0; 2];
            }
        }
        out
    }
    fn reward_term_names(&self) -> Vec<String> {
        vec!["alive".into(), "effort".into()]
    }
}

#[test]
fn the_runner_sums_each_term_over_the_episodes_that_ended() {
    let n = 8;
    let mut cfg = ceer_learn::TrainConfig::default();
    cfg.runner.num_envs = n;
    cfg.ppo.num_steps_per_env = 12;
    cfg.policy.actor_hidden = vec![8];
    cfg.policy.critic_hidden = vec![8];
    let env = TermsEnv {
        steps: vec![0; n],
        sums: vec![[0.0; 2]; n],
    };
    let mut runner = ceer_learn::Runner::new(env, cfg).expect("runner");
    let m = runner.iterate().unwrap();
    let names: Vec<&str> = m.reward_term_sums.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["alive", "effort"]);
    // Per env 12 steps: episodes of 5 (2 end), 6 (2 end) or 7 steps (1 ends).
    assert_eq!(m.episodes_ended, 3 * 2 + 3 * 2 + 2);
    let total: f64 = m.reward_term_sums.iter().map(|(_, s)| s).sum();
    assert!((total - m.episode_return_sum).abs() < 1e-9);
    // `alive` counts steps: its mean is the mean length of the ended episodes.
    let alive = m.reward_term_mean("alive").expect("episodes ended");
    assert!((alive - m.mean_episode_length.expect("window")).abs() < 1e-12);
    assert!(m.reward_term_mean("effort").expect("logged") < 0.0);
    // Envs 0, 3, 6 end two 5-step episodes each: 6 falls of the 14 ended.
    assert_eq!(
        m.episode_ends,
        [("fall".to_string(), 6), ("time_out".to_string(), 8)]
    );
    assert_eq!(m.episode_end_share("fall"), Some(6.0 / 14.0));
    assert_eq!(m.episode_end_share("root_lost"), Some(0.0));
    // A row without recorded causes (written before they were logged) has empty fields.
    let old_row = IterationMetrics {
        episode_ends: Vec::new(),
        ..m.clone()
    };
    assert_eq!(old_row.episode_end_share("fall"), None);
    // The timing columns are filled and within the iteration.
    assert!(m.env_s > 0.0 && m.inference_s > 0.0 && m.update_s > 0.0);
    assert!(m.env_s + m.inference_s + m.update_s <= m.iteration_s);
    let header = csv_header(
        &reward_term_names(std::slice::from_ref(&m)),
        &["fall".into()],
    );
    assert!(header.ends_with(",reward/effort,end/fall"), "{header}");
    let row = csv_row(
        &m,
        &reward_term_names(std::slice::from_ref(&m)),
        &["fall".into()],
    );
    assert!(row.ends_with(&format!(",{}", 6.0 / 14.0)), "{row}");
}
