//! An interrupted training run loses nothing: SIGTERM (as Ctrl-C's SIGINT) makes `ceer train
//! stage1` finish its iteration, write the checkpoint and metrics, exit non-zero with a message
//! that says how to continue, and `--resume` continues from the iteration it reached.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

const ARGS: [&str; 10] = [
    "train",
    "stage1",
    "--phase",
    "teacher",
    "--num-envs",
    "8",
    "--threads",
    "1",
    "--set",
    "teacher.ppo.num_steps_per_env=4",
];

#[test]
fn sigterm_checkpoints_the_iteration_reached_and_resume_continues() {
    let dir = std::env::temp_dir().join(format!("ceer-interrupt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(ARGS)
        .args(["--set", "iterations.teacher=100000", "--out", out])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    // The plain log line of iteration 10: the run is in its loop.
    for line in lines.by_ref() {
        if line.unwrap().contains("stage1 teacher it 10:") {
            break;
        }
    }
    // SAFETY: a plain signal to the child we spawned and still own.
    let killed = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(killed, 0, "kill(SIGTERM)");
    let rest: Vec<String> = lines.map(|l| l.unwrap()).collect();
    let status = child.wait().unwrap();
    assert!(!status.success(), "an interrupted run exits non-zero");
    let message = rest
        .iter()
        .find(|l| l.contains("interrupted"))
        .unwrap_or_else(|| panic!("no interrupt message in {rest:?}"));
    assert!(message.contains("--resume"), "{message}");
    let reached: usize = message
        .split("iteration ")
        .nth(1)
        .and_then(|s| s.split(';').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no iteration in {message}"));
    assert!(reached >= 10, "{message}");
    let metrics = std::fs::read_to_string(dir.join("teacher_metrics.csv")).unwrap();
    assert_eq!(
        metrics.lines().count(),
        reached + 1,
        "one metrics row per iteration reached (plus the header)"
    );
    assert!(dir.join("teacher.ckpt").exists());
    // Resume to two iterations beyond the interrupt.
    let target = format!("iterations.teacher={}", reached + 2);
    let resumed = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(ARGS)
        .args(["--set", &target, "--out", out, "--resume"])
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{log}");
    assert!(
        log.contains(&format!("{reached} iterations done, 2 to go")),
        "{log}"
    );
    let metrics = std::fs::read_to_string(dir.join("teacher_metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), reached + 3);
    let _ = std::fs::remove_dir_all(&dir);
}
