//! A G1 training run resumes exactly (issue 11, point 4): on the CPU backend, 3 iterations and
//! then `--resume` to 6 give the same metrics (every column but the wall-clock ones) and the same
//! weights, optimiser, normaliser and environment state as 6 iterations in one go (and the same
//! for distillation); and a run killed with SIGKILL while it writes a checkpoint every
//! iteration resumes from a valid one.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use ceer_learn::checkpoint::Sections;

const BASE: [&str; 8] = [
    "train",
    "stage1",
    "--num-envs",
    "64",
    "--threads",
    "1",
    "--set",
    "teacher.ppo.num_steps_per_env=16",
];

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ceer-exact-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// `ceer train stage1` (teacher phase unless `extra` names another) to `iterations` teacher
/// iterations into `out`.
fn train(out: &Path, iterations: usize, extra: &[&str]) {
    let it = format!("iterations.teacher={iterations}");
    let phase: &[&str] = if extra.contains(&"--phase") {
        &[]
    } else {
        &["--phase", "teacher"]
    };
    let result = Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(BASE)
        .args(phase)
        .args(["--set", &it, "--out", out.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        result.status.success(),
        "training {extra:?} failed:\n{}",
        String::from_utf8_lossy(&result.stderr)
    );
}

/// The metrics CSV without its wall-clock columns (names ending in `_s`, or containing `time`
/// or `per_s`), one row per iteration.
fn metrics_without_clock(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("teacher_metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<bool> = header
        .iter()
        .map(|h| !(h.ends_with("_s") || h.contains("time") || h.contains("per_s")))
        .collect();
    assert!(keep.iter().filter(|k| !**k).count() >= 2, "{header:?}");
    lines
        .map(|l| {
            l.split(',')
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(v, _)| v.to_string())
                .collect()
        })
        .collect()
}

fn sections(dir: &Path) -> Sections {
    let path = dir.join("teacher.ckpt");
    Sections::decode(&std::fs::read(&path).unwrap(), &path).unwrap()
}

#[test]
fn three_then_resume_to_six_equals_six() {
    let (whole, split) = (scratch("whole"), scratch("split"));
    train(&whole, 6, &[]);
    train(&split, 3, &[]);
    train(&split, 6, &["--resume"]);
    let (a, b) = (metrics_without_clock(&whole), metrics_without_clock(&split));
    assert_eq!(a.len(), 6);
    // Episodes end (falls) in both halves, so the env's counters and resets are covered.
    let ended = |rows: &[Vec<String>]| rows.iter().filter(|r| r[4] != "0").count();
    assert!(ended(&a[..3]) > 0 && ended(&a[3..]) > 0, "{a:?}");
    assert_eq!(a, b, "metrics differ");
    let (a, b) = (sections(&whole), sections(&split));
    // The weights, read back (burn's record bytes carry per-run parameter ids, so they differ).
    let weights = |dir: &Path, s: &Sections| {
        let device = ceer_learn::device::train_device("ndarray").unwrap();
        let m =
            ceer_learn::checkpoint::model_from_checkpoint(s, &dir.join("teacher.ckpt"), &device)
                .unwrap();
        ceer_learn::fused::host_from_burn(&m)
            .tensors()
            .iter()
            .map(|t| t.to_vec())
            .collect::<Vec<Vec<f32>>>()
    };
    assert_eq!(weights(&whole, &a), weights(&split, &b), "weights differ");
    let differ: Vec<&str> = ["optim", "fused_adam", "obs", "critic_obs", "env"]
        .into_iter()
        .filter(|name| {
            assert!(a.get(name).is_some(), "no section {name}");
            a.get(name) != b.get(name)
        })
        .collect();
    assert!(differ.is_empty(), "sections differ: {differ:?}");
    assert!(a.get("model").is_some());
    for dir in [whole, split] {
        let _ = std::fs::remove_dir_all(dir);
    }
}

#[test]
fn sigkill_while_checkpointing_leaves_a_checkpoint_that_resumes() {
    let dir = scratch("sigkill");
    let out = dir.to_str().unwrap();
    // A checkpoint every iteration, so a kill lands in or near a write. Each kill waits for a
    // checkpoint newer than the last one first, so a loaded machine delays it instead of killing
    // the run before it wrote anything.
    let ckpt = dir.join("teacher.ckpt");
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    for delay_ms in [300u64, 700] {
        let before = modified(&ckpt);
        let mut child = Command::new(env!("CARGO_BIN_EXE_ceer"))
            .args(BASE)
            .args(["--phase", "teacher"])
            .args([
                "--set",
                "iterations.teacher=100000",
                "--set",
                "teacher.runner.save_interval=1",
                "--out",
                out,
            ])
            .args(if dir.join("teacher.ckpt").exists() {
                &["--resume"][..]
            } else {
                &[][..]
            })
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        while modified(&ckpt) == before {
            assert!(
                child.try_wait().unwrap().is_none(),
                "training exited before its first checkpoint"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
    }
    let reached = {
        let s = sections(&dir);
        assert!(s.get("model").is_some() && s.get("env").is_some());
        let path = dir.join("teacher.ckpt");
        ceer_learn::checkpoint::read_header(&s, &path)
            .unwrap()
            .iteration
    };
    assert!(reached >= 1, "no iteration was checkpointed");
    train(&dir, reached + 2, &["--resume"]);
    let rows = metrics_without_clock(&dir);
    assert_eq!(rows.len(), reached + 2);
    let _ = std::fs::remove_dir_all(dir);
}

/// Distillation resumes exactly too: 2 iterations and then `--resume` to 4 give the same
/// student metrics (every column but the wall-clock ones; the action loss of every minibatch
/// depends on every weight and on the optimiser's moments) and the same aggregation window,
/// observations and environment state as 4 in one go.
#[test]
fn distillation_two_then_resume_to_four_equals_four() {
    let (whole, split) = (scratch("distill-whole"), scratch("distill-split"));
    let student = |out: &Path, iterations: usize, resume: bool| {
        let it = format!("iterations.student={iterations}");
        let mut args = vec![
            "--set",
            "distill.num_steps_per_env=8",
            "--set",
            &it,
            "--phase",
            "student",
        ];
        if resume {
            args.push("--resume");
        }
        train(out, 1, &args);
    };
    for dir in [&whole, &split] {
        train(dir, 1, &[]);
    }
    student(&whole, 4, false);
    student(&split, 2, false);
    student(&split, 4, true);
    let read = |dir: &Path| {
        let text = std::fs::read_to_string(dir.join("student_metrics.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        lines
            .map(|l| {
                l.split(',')
                    .zip(&header)
                    .filter(|(_, h)| !(h.ends_with("_s") || h.contains("per_s")))
                    .map(|(v, _)| v.to_string())
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
    };
    let (a, b) = (read(&whole), read(&split));
    assert_eq!(a.len(), 4);
    assert_eq!(a, b, "student metrics differ");
    let ckpt = |dir: &Path| {
        let path = dir.join("student.ckpt");
        Sections::decode(&std::fs::read(&path).unwrap(), &path).unwrap()
    };
    let (a, b) = (ckpt(&whole), ckpt(&split));
    // burn's optimiser and module records key their tensors by per-process parameter ids, so
    // their bytes differ between processes; the metrics above depend on both.
    for name in ["obs", "critic_obs", "env", "window0_obs", "window3_labels"] {
        assert!(a.get(name).is_some(), "no section {name}");
        assert!(a.get(name) == b.get(name), "section {name} differs");
    }
    for dir in [whole, split] {
        let _ = std::fs::remove_dir_all(dir);
    }
}
