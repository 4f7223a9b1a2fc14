//! TOML configs: defaults, round trip, and errors that name the bad key.

use std::path::Path;

use ceer_learn::{LearnError, LrSchedule, TrainConfig};

fn parse(text: &str) -> Result<TrainConfig, LearnError> {
    TrainConfig::from_toml_str(text, Path::new("test.toml"))
}

#[test]
fn empty_file_gives_rsl_rl_defaults() {
    let c = parse("").unwrap();
    assert_eq!(c.ppo.num_steps_per_env, 24);
    assert_eq!(c.ppo.learning_rate, 1e-3);
    assert_eq!(c.ppo.schedule, LrSchedule::Adaptive);
    assert_eq!((c.ppo.num_learning_epochs, c.ppo.num_mini_batches), (5, 4));
    assert_eq!(
        (c.ppo.gamma, c.ppo.lam, c.ppo.clip_param),
        (0.99, 0.95, 0.2)
    );
    assert_eq!(
        (
            c.ppo.max_grad_norm,
            c.ppo.value_loss_coef,
            c.ppo.entropy_coef
        ),
        (1.0, 1.0, 0.01)
    );
}

#[test]
fn partial_file_overrides_only_what_it_names_and_round_trips() {
    let c = parse("[ppo]\ngamma = 0.98\nschedule = \"fixed\"\n[policy]\nactor_hidden = [64, 64]\n")
        .unwrap();
    assert_eq!(c.ppo.gamma, 0.98);
    assert_eq!(c.ppo.schedule, LrSchedule::Fixed);
    assert_eq!(c.policy.actor_hidden, vec![64, 64]);
    assert_eq!(c.ppo.lam, 0.95);
    assert_eq!(parse(&c.to_toml_string()).unwrap(), c);
}

#[test]
fn the_committed_pendulum_config_equals_the_anchor_setup() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../experiments/pendulum/ppo.toml"
    );
    let c = TrainConfig::from_toml_file(Path::new(path)).unwrap();
    assert_eq!(c, ceer_learn::tasks::pendulum::anchor_config(0));
}

fn message(text: &str) -> String {
    parse(text).unwrap_err().to_string()
}

#[test]
fn unknown_key_is_named() {
    let m = message("[ppo]\nlearning_rat = 1e-3\n");
    assert!(m.contains("learning_rat") && m.contains("test.toml"), "{m}");
}

#[test]
fn wrong_type_names_the_key() {
    let m = message("[ppo]\ngamma = \"high\"\n");
    assert!(m.contains("gamma"), "{m}");
}

#[test]
fn unknown_table_and_bad_enum_are_named() {
    assert!(message("[ppoo]\ngamma = 0.9\n").contains("ppoo"));
    let m = message("[ppo]\nschedule = \"cosine\"\n");
    assert!(m.contains("cosine") && m.contains("schedule"), "{m}");
}

#[test]
fn invalid_values_are_rejected() {
    let m = message("[ppo]\nnum_mini_batches = 5\n[runner]\nnum_envs = 3\n");
    assert!(m.contains("num_mini_batches"), "{m}");
}

#[test]
fn every_range_names_its_key() {
    for (text, key) in [
        ("[ppo]\ngamma = 1.5\n", "ppo.gamma"),
        ("[ppo]\nlearning_rate = 0.0\n", "ppo.learning_rate"),
        ("[ppo]\nlr_min = 0.1\nlr_max = 0.01\n", "ppo.lr_min"),
        (
            "[ppo]\nnum_learning_epochs = 0\n",
            "ppo.num_learning_epochs",
        ),
        ("[ppo]\nclip_param = -0.2\n", "ppo.clip_param"),
        ("[policy]\ninit_noise_std = 0.0\n", "policy.init_noise_std"),
        ("[policy]\nactor_hidden = [64, 0]\n", "policy.actor_hidden"),
        ("[runner]\nnum_envs = 0\n", "runner.num_envs"),
        (
            "[runner]\nnum_envs = 1\n[ppo]\nnum_steps_per_env = 2\n",
            "ppo.num_mini_batches",
        ),
    ] {
        let m = message(text);
        assert!(m.contains(key), "{text:?}: {m}");
    }
    let distill = ceer_learn::distill::DistillConfig {
        num_mini_batches: 0,
        ..Default::default()
    };
    assert_eq!(distill.check().unwrap_err().key, "num_mini_batches");
}
