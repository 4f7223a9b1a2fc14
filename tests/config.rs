//! One source of defaults (issue 19), through the built binary: the committed Stage-1 default is
//! the built-in one, the same command writes the same `config.toml` from any directory (equal to
//! what `config show` prints), and bad `--set` / `--config` input or a bad `--resume` fails with
//! exit code 1, a message naming the key or the numbers, and nothing written.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// `ceer args` run in `cwd`.
fn ceer_in(cwd: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceer"))
        .current_dir(cwd)
        .args(args)
        .output()
        .expect("ceer runs")
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `ceer args` from the repository root; must succeed.
fn ceer_ok(cwd: &Path, args: &[&str]) -> Output {
    let out = ceer_in(cwd, args);
    assert!(
        out.status.success(),
        "ceer {args:?} failed:\n{}",
        stderr(&out)
    );
    out
}

/// A fresh, not yet existing folder under the system temp dir.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ceer-config-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn parse(text: &str) -> toml::Value {
    toml::from_str(text).unwrap_or_else(|e| panic!("not TOML ({e}):\n{text}"))
}

/// Asserts that `args` fails with exit code 1 and a message containing every one of `needles`.
fn assert_fails(cwd: &Path, args: &[&str], needles: &[&str]) -> Output {
    let out = ceer_in(cwd, args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "ceer {args:?}: {err}");
    for needle in needles {
        assert!(
            err.contains(needle),
            "ceer {args:?}: `{needle}` not in: {err}"
        );
    }
    out
}

#[test]
fn the_committed_default_is_the_built_in_default() {
    let root = Path::new(ROOT);
    let committed = std::fs::read_to_string(root.join("experiments/stage1/default.toml")).unwrap();
    // From `/`: the file is not reachable by a relative path there, so this is the compiled-in
    // text; every key of the effective config is in the file with the same value.
    let shown = stdout(&ceer_ok(Path::new("/"), &["config", "show", "stage1"]));
    assert_eq!(parse(&shown), parse(&committed));
    let again = ceer_ok(
        root,
        &[
            "config",
            "show",
            "stage1",
            "--config",
            "experiments/stage1/default.toml",
        ],
    );
    assert_eq!(stdout(&again), shown, "merging the default over itself");
}

#[test]
fn config_files_and_set_merge_over_the_default() {
    let dir = scratch("merge");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("small.toml");
    std::fs::write(
        &file,
        "[env]\nnum_envs = 32\n[teacher.ppo]\nlearning_rate = 3e-4\n",
    )
    .unwrap();
    let out = ceer_ok(
        Path::new("/"),
        &[
            "config",
            "show",
            "stage1",
            "--config",
            file.to_str().unwrap(),
            "--set",
            "teacher.ppo.learning_rate=1",
            "--set",
            "env.commands.interface=5kp",
            "--set",
            "student.actor_hidden=[64, 32]",
        ],
    );
    let v = parse(&stdout(&out));
    assert_eq!(v["env"]["num_envs"].as_integer(), Some(32));
    // Copied keys follow their source.
    assert_eq!(v["teacher"]["runner"]["num_envs"].as_integer(), Some(32));
    assert_eq!(v["finetune"]["runner"]["num_envs"].as_integer(), Some(32));
    let hidden = toml::Value::Array(vec![64.into(), 32.into()]);
    assert_eq!(v["finetune"]["policy"]["actor_hidden"], hidden);
    // --set wins over the file; an integer is accepted for a float.
    assert_eq!(v["teacher"]["ppo"]["learning_rate"].as_float(), Some(1.0));
    assert_eq!(v["env"]["commands"]["interface"].as_str(), Some("5kp"));
    // Untouched keys keep the default.
    assert_eq!(v["iterations"]["teacher"].as_integer(), Some(1500));
    let protocol = ceer_ok(
        Path::new("/"),
        &[
            "config",
            "show",
            "protocol",
            "--set",
            "perturbation.magnitudes_n=[10.0]",
        ],
    );
    let p = parse(&stdout(&protocol));
    let ten = toml::Value::Array(vec![10.0.into()]);
    assert_eq!(p["perturbation"]["magnitudes_n"], ten);
    let _ = std::fs::remove_dir_all(dir);
}

/// The tiny teacher run of the directory test, without `--out`.
const TINY: [&str; 14] = [
    "train",
    "stage1",
    "--phase",
    "teacher",
    "--num-envs",
    "8",
    "--iterations",
    "1",
    "--threads",
    "1",
    "--set",
    "teacher.ppo.num_steps_per_env=4",
    "--set",
    "teacher.ppo.num_mini_batches=2",
];

#[test]
fn a_run_writes_the_same_config_from_any_directory() {
    let (a, b) = (scratch("from-slash"), scratch("from-root"));
    let tiny = &TINY[..];
    ceer_ok(
        Path::new("/"),
        &[tiny, &["--out", a.to_str().unwrap()]].concat(),
    );
    ceer_ok(
        Path::new(ROOT),
        &[tiny, &["--out", b.to_str().unwrap()]].concat(),
    );
    let config_a = std::fs::read(a.join("config.toml")).unwrap();
    let config_b = std::fs::read(b.join("config.toml")).unwrap();
    assert_eq!(
        config_a, config_b,
        "config.toml from / and from the root differ"
    );
    // The shorthand flags are `--set` overrides: `config show` with the same settings prints
    // the recorded file byte for byte.
    let shown = ceer_ok(
        Path::new("/"),
        &[
            "config",
            "show",
            "stage1",
            "--set",
            "env.num_envs=8",
            "--set",
            "iterations.teacher=1",
            "--set",
            "iterations.student=1",
            "--set",
            "iterations.finetune=1",
            "--set",
            "teacher.ppo.num_steps_per_env=4",
            "--set",
            "teacher.ppo.num_mini_batches=2",
        ],
    );
    assert_eq!(shown.stdout, config_a);
    assert!(a.join("teacher.ckpt").exists());

    // --resume with another environment count: an error naming both, nothing rewritten.
    let resume = [
        &tiny[..4],
        &["--num-envs", "16", "--resume", "--out", a.to_str().unwrap()],
    ]
    .concat();
    assert_fails(Path::new("/"), &resume, &["8 environments", "16"]);
    assert_eq!(std::fs::read(a.join("config.toml")).unwrap(), config_a);
    // The same count resumes.
    ceer_ok(
        Path::new("/"),
        &[tiny, &["--resume", "--out", a.to_str().unwrap()]].concat(),
    );
    for dir in [a, b] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn resume_without_a_checkpoint_is_an_error() {
    let dir = scratch("no-checkpoint");
    let args = [&TINY[..4], &["--resume", "--out", dir.to_str().unwrap()]].concat();
    assert_fails(Path::new("/"), &args, &["--resume", "teacher.ckpt"]);
    assert!(!dir.exists(), "a failed resume created {}", dir.display());
}

#[test]
fn bad_overrides_name_the_key_and_write_nothing() {
    let dir = scratch("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run");
    let out_arg = out.to_str().unwrap().to_string();
    let sets: [(&str, &str); 10] = [
        ("env.num_env=8", "env.num_env"),
        ("env.num_envs=0", "env.num_envs"),
        ("env.num_envs=-3", "env.num_envs"),
        ("env.num_envs=many", "env.num_envs"),
        (
            "teacher.ppo.learning_rate=-1e-4",
            "teacher.ppo.learning_rate",
        ),
        ("env.commands.interface=7kp", "env.commands.interface"),
        (
            "env.randomize.friction=[1.2, 0.4]",
            "env.randomize.friction",
        ),
        ("env.physics.dt=0", "env.physics.dt"),
        ("teacher.runner.num_envs=8", "teacher.runner.num_envs"),
        (
            "env.rewards.foot_height_ref_sigma=0",
            "env.rewards.foot_height_ref_sigma",
        ),
    ];
    for (set, key) in sets {
        let show = assert_fails(
            Path::new("/"),
            &["config", "show", "stage1", "--set", set],
            &[key],
        );
        assert!(show.stdout.is_empty(), "--set {set} printed a config");
        let train = ["train", "stage1", "--set", set, "--out", &out_arg];
        assert_fails(Path::new("/"), &train, &[key]);
        assert!(!out.exists(), "--set {set} wrote {}", out.display());
    }
    let files = [
        ("[env]\nbogus = 1\n", "env.bogus"),
        (
            "[teacher.ppo]\nnum_mini_batches = 0\n",
            "teacher.ppo.num_mini_batches",
        ),
        ("[env.physics]\ndt = \"fast\"\n", "env.physics.dt"),
        (
            "[distill]\nnum_mini_batches = 100000\n",
            "distill.num_mini_batches",
        ),
        ("iterations = 3\n", "iterations"),
    ];
    for (i, (text, key)) in files.iter().enumerate() {
        let file = dir.join(format!("bad{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let file = file.to_str().unwrap();
        assert_fails(
            Path::new("/"),
            &["config", "show", "stage1", "--config", file],
            &[key],
        );
        let train = ["train", "stage1", "--config", file, "--out", &out_arg];
        assert_fails(Path::new("/"), &train, &[key]);
        assert!(!out.exists(), "{text} wrote {}", out.display());
    }
    let broken = dir.join("broken.toml");
    std::fs::write(&broken, "[env\n").unwrap();
    assert_fails(
        Path::new("/"),
        &[
            "config",
            "show",
            "stage1",
            "--config",
            broken.to_str().unwrap(),
        ],
        &["broken.toml"],
    );
    // Evaluation commands validate the same way before running anything.
    let eval = [
        "eval",
        "stiffness",
        "--set",
        "perturbation.magnitudes_n=[]",
        "--out",
        &out_arg,
    ];
    assert_fails(Path::new("/"), &eval, &["perturbation.magnitudes_n"]);
    // So do the PPO benchmark tasks.
    let pendulum = [
        "train",
        "pendulum",
        "--set",
        "ppo.gamma=2",
        "--out",
        &out_arg,
    ];
    assert_fails(Path::new("/"), &pendulum, &["ppo.gamma"]);
    let cartpole = [
        "train",
        "cartpole",
        "--set",
        "ppo.bogus=1",
        "--out",
        &out_arg,
    ];
    assert_fails(Path::new("/"), &cartpole, &["ppo.bogus"]);
    // `eval backbone` finds the committed student from `/` and checks its overrides.
    let backbone = [
        "eval",
        "backbone",
        "--set",
        "env.bogus=1",
        "--out",
        &out_arg,
    ];
    assert_fails(Path::new("/"), &backbone, &["env.bogus"]);
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn version_names_the_commit() {
    let out = ceer_ok(Path::new("/"), &["--version"]);
    let text = stdout(&out);
    let expected = Command::new("git")
        .current_dir(ROOT)
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    assert_eq!(
        text.trim(),
        format!("ceer {} ({expected})", env!("CARGO_PKG_VERSION"))
    );
}

/// A run never silently writes over an earlier run's outputs: a second fresh run into the same
/// folder is refused (naming the file and both flags) with nothing touched, `--overwrite`
/// replaces, and `--resume` with a changed config keeps the old config beside the new one. The
/// newest `keep_checkpoints` numbered checkpoints are kept and `teacher.ckpt` is the newest.
#[test]
fn runs_refuse_to_overwrite_and_keep_numbered_checkpoints() {
    let dir = scratch("overwrite");
    let out = dir.to_str().unwrap();
    let tiny = &TINY[..];
    ceer_ok(Path::new("/"), &[tiny, &["--out", out]].concat());
    let ckpt = std::fs::read(dir.join("teacher.ckpt")).unwrap();
    let config = std::fs::read(dir.join("config.toml")).unwrap();
    assert_fails(
        Path::new("/"),
        &[tiny, &["--out", out]].concat(),
        &["teacher.ckpt", "--resume", "--overwrite"],
    );
    assert_eq!(std::fs::read(dir.join("teacher.ckpt")).unwrap(), ckpt);
    ceer_ok(
        Path::new("/"),
        &[tiny, &["--out", out, "--overwrite"]].concat(),
    );

    // Resume to 4 iterations, a checkpoint every iteration, two numbered copies kept.
    let more = [
        "--set",
        "iterations.teacher=4",
        "--set",
        "teacher.runner.save_interval=1",
        "--set",
        "keep_checkpoints=2",
        "--resume",
        "--out",
        out,
    ];
    ceer_ok(
        Path::new("/"),
        &[&tiny[..4], &tiny[4..6], &tiny[8..], &more].concat(),
    );
    assert_eq!(
        std::fs::read(dir.join("config.before-1.toml")).unwrap(),
        config,
        "the old config is kept"
    );
    assert_ne!(std::fs::read(dir.join("config.toml")).unwrap(), config);
    let numbered: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("teacher-"))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    assert_eq!(numbered, ["teacher-000003.ckpt", "teacher-000004.ckpt"]);
    assert_eq!(
        std::fs::read(dir.join("teacher.ckpt")).unwrap(),
        std::fs::read(dir.join("teacher-000004.ckpt")).unwrap()
    );
    let _ = std::fs::remove_dir_all(dir);
}
