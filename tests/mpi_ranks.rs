//! Data-parallel Stage-1 training over MPI (issue 20), through the built binary under
//! `mpirun -np 2 --oversubscribe` (needs Open MPI: `cargo test --release --workspace --features
//! mpi --test mpi_ranks`; `.ci/run` installs it):
//! - two ranks of 4 environments train the teacher's weights of one process with all 8, to
//!   reduction-order rounding, after 5 iterations;
//! - a rank that hangs makes the job stop within the collective timeout, naming that rank;
//! - a 2-rank run resumes in one process (and the checkpoint records the global batch);
//! - the same for the Stage-2 teacher (`train stage2 --phase teacher`, expert z100 on the
//!   committed backbone): two ranks of 4 hierarchy environments train the weights of one
//!   process with all 8.
#![cfg(feature = "mpi")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

use burn::tensor::Device;
use ceer_learn::checkpoint::{model_from_checkpoint, read_sections, summarize};
use ceer_learn::device::train_device;
use ceer_learn::fused::host_from_burn;

const ITERATIONS: &str = "5";

/// The small teacher run both sides train (8 global environments, 8 steps each).
fn train_args(out: &Path, iterations: &str) -> Vec<String> {
    [
        "train",
        "stage1",
        "--phase",
        "teacher",
        "--num-envs",
        "8",
        "--iterations",
        iterations,
        "--seed",
        "3",
        "--threads",
        "1",
        "--set",
        "teacher.ppo.num_steps_per_env=8",
        "--set",
        "teacher.ppo.num_mini_batches=2",
        "--set",
        "teacher.runner.save_interval=1",
        "--set",
        "keep_checkpoints=10",
        "--mpi-timeout-s",
        "8",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn ceer(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceer"))
        .args(args)
        .output()
        .expect("ceer runs")
}

/// `mpirun -np n ceer args` (oversubscribed: more ranks than cores is fine here; as root in CI
/// containers).
fn mpirun(n: usize, args: &[String], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new("mpirun");
    c.args([
        "--oversubscribe",
        "--allow-run-as-root",
        "-np",
        &n.to_string(),
    ])
    .arg(env!("CARGO_BIN_EXE_ceer"))
    .args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output()
        .expect("mpirun runs (apt-get install openmpi-bin)")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ceer-mpi-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

fn weights(ckpt: &Path) -> Vec<f32> {
    let device: Device = train_device("ndarray").unwrap();
    let sections = read_sections(ckpt).unwrap();
    let model = model_from_checkpoint(&sections, ckpt, &device).unwrap();
    host_from_burn(&model)
        .tensors()
        .iter()
        .flat_map(|t| t.iter().copied())
        .collect()
}

#[test]
fn two_ranks_train_the_weights_of_one_process() {
    let (a, b) = (tmp("single"), tmp("two"));
    let single = ceer(&train_args(&a, ITERATIONS));
    assert!(single.status.success(), "{}", text(&single));
    let two = mpirun(2, &train_args(&b, ITERATIONS), &[]);
    assert!(two.status.success(), "{}", text(&two));
    assert!(
        text(&two).contains("data-parallel over 2 ranks"),
        "{}",
        text(&two)
    );
    let (wa, wb) = (
        weights(&a.join("teacher.ckpt")),
        weights(&b.join("teacher.ckpt")),
    );
    let initial = {
        // The weights moved far more than the ranks' rounding.
        let first = a.join("teacher-000001.ckpt");
        weights(&first)
    };
    let moved = wa
        .iter()
        .zip(&initial)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    let diff = wa
        .iter()
        .zip(&wb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    eprintln!("one process vs 2 ranks: max |Δw| {diff:.3e} (iterations 1 → 5 moved {moved:.3e})");
    assert_eq!(wa.len(), wb.len());
    assert!(diff <= 1e-4, "max |Δw| = {diff}");
    assert!(moved > 100.0 * diff.max(1e-7), "moved {moved}");
    let s = summarize(&b.join("teacher.ckpt")).unwrap();
    assert_eq!((s.iteration, s.num_envs), (5, 8));
    assert!(!s.has_environment_state);
    // The 2-rank run resumes in one process.
    let resumed = ceer(&[train_args(&b, "6"), vec!["--resume".into()]].concat());
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert_eq!(summarize(&b.join("teacher.ckpt")).unwrap().iteration, 6);
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}

#[test]
fn a_hung_rank_stops_the_job_and_is_named() {
    let out = tmp("hang");
    let start = Instant::now();
    let run = mpirun(
        2,
        &train_args(&out, ITERATIONS),
        &[("CEER_FAULT_HANG", "1:3")],
    );
    let took = start.elapsed();
    let t = text(&run);
    assert!(!run.status.success(), "{t}");
    assert!(t.contains("rank(s) [1] did not reach"), "{t}");
    // 8 s timeout + 3 s check-in grace + start-up (printed, not asserted: a wall-clock figure).
    eprintln!("the hung job stopped after {:.1} s", took.as_secs_f64());
    std::fs::remove_dir_all(&out).ok();
}

/// The small Stage-2 teacher run both sides train (expert z100 on the committed backbone, 8
/// global hierarchy environments, 8 steps each).
fn stage2_args(out: &Path, iterations: &str) -> Vec<String> {
    [
        "train",
        "stage2",
        "--expert",
        "z100",
        "--phase",
        "teacher",
        "--num-envs",
        "8",
        "--iterations",
        iterations,
        "--seed",
        "5",
        "--threads",
        "1",
        "--set",
        "teacher.ppo.num_steps_per_env=8",
        "--set",
        "teacher.ppo.num_mini_batches=2",
        "--set",
        "teacher.runner.save_interval=1",
        "--mpi-timeout-s",
        "8",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

#[test]
fn two_ranks_train_the_stage2_teacher_of_one_process() {
    let (a, b) = (tmp("s2-single"), tmp("s2-two"));
    let single = ceer(&stage2_args(&a, "1"));
    assert!(single.status.success(), "{}", text(&single));
    // The weights after one iteration, to show that five moved them far more than rounding.
    let initial = weights(&a.join("teacher.ckpt"));
    let c = tmp("s2-fresh");
    let fresh = ceer(&stage2_args(&c, ITERATIONS));
    assert!(fresh.status.success(), "{}", text(&fresh));
    let two = mpirun(2, &stage2_args(&b, ITERATIONS), &[]);
    assert!(two.status.success(), "{}", text(&two));
    assert!(
        text(&two).contains("stage2 teacher: data-parallel over 2 ranks"),
        "{}",
        text(&two)
    );
    let (wa, wb) = (
        weights(&c.join("teacher.ckpt")),
        weights(&b.join("teacher.ckpt")),
    );
    let moved = wa
        .iter()
        .zip(&initial)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    let diff = wa
        .iter()
        .zip(&wb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    eprintln!(
        "stage 2, one process vs 2 ranks: max |Δw| {diff:.3e} (iterations 1 → 5 moved {moved:.3e})"
    );
    assert_eq!(wa.len(), wb.len());
    assert!(diff <= 1e-4, "max |Δw| = {diff}");
    assert!(moved > 100.0 * diff.max(1e-7), "moved {moved}");
    let s = summarize(&b.join("teacher.ckpt")).unwrap();
    assert_eq!((s.iteration, s.num_envs), (5, 8));
    // The 2-rank run resumes in one process.
    let resumed = ceer(&[stage2_args(&b, "6"), vec!["--resume".into()]].concat());
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert_eq!(summarize(&b.join("teacher.ckpt")).unwrap().iteration, 6);
    for d in [a, b, c] {
        std::fs::remove_dir_all(&d).ok();
    }
}
