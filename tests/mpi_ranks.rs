//! Data-parallel Stage-1 training over MPI (issue 20), through the built binary under
//! `mpirun -np 2 --oversubscribe` (needs Open MPI: `cargo test --release --workspace --features
//! mpi --test mpi_ranks`; `.ci/run` installs it):
//! - two ranks of 4 environments train the teacher's weights of one process with all 8, to
//!   reduction-order rounding, after 5 iterations;
//! - a rank that hangs makes the job stop within the collective timeout, naming that rank;
//! - a 2-rank run resumes in one process (and the checkpoint records the global batch);
//! - the same for the Stage-2 teacher (`train stage2 --phase teacher`, expert z100 on the
//!   committed backbone): two ranks of 4 hierarchy environments train the weights of one
//!   process with all 8;
//! - the Stage-1 student (DAgger distillation, `--phase student`): two ranks distil the student
//!   of one process from the same teacher, its actions equal to rounding;
//! - the Stage-2 student phase (the force head, then the student): two ranks give the deployed
//!   expert of one process (force estimate and actions equal to rounding).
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

/// The largest element-wise difference of two equally long vectors.
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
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
    let moved = max_abs_diff(&wa, &initial);
    let diff = max_abs_diff(&wa, &wb);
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
fn a_dead_rank_stops_the_job_and_is_named() {
    let out = tmp("exit");
    let run = mpirun(
        2,
        &train_args(&out, ITERATIONS),
        &[("CEER_FAULT_EXIT", "1:3")],
    );
    let t = text(&run);
    assert!(!run.status.success(), "{t}");
    // The rank's own message, then the launcher's report of the rank that exited.
    assert!(t.contains("rank 1: CEER_FAULT_EXIT"), "{t}");
    // Open MPI: "The first process to do so was: Process name: [[job,1],1] Exit code: 3".
    assert!(t.contains("],1]") && t.contains("Exit code:    3"), "{t}");
    // The checkpoints written before the fault remain, and the job resumes from them.
    let s = summarize(&out.join("teacher.ckpt")).unwrap();
    assert_eq!(s.iteration, 2);
    let resumed = ceer(&[train_args(&out, "3"), vec!["--resume".into()]].concat());
    assert!(resumed.status.success(), "{}", text(&resumed));
    std::fs::remove_dir_all(&out).ok();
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
    let moved = max_abs_diff(&wa, &initial);
    let diff = max_abs_diff(&wa, &wb);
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

/// The Stage-1 run folder's student (`student.policy`) acting on `obs` (deterministic mean).
fn student_actions(out: &Path, obs: &[f32]) -> Vec<f32> {
    let cfg = ceer_stages::stage1::load_stage1_config(&out.join("config.toml"), &[]).unwrap();
    let mut policy = ceer_stages::stage1::load_student(&out.join("student.policy"), &cfg).unwrap();
    policy.act(obs).unwrap()
}

#[test]
fn two_ranks_distil_the_student_of_one_process() {
    let (a, b) = (tmp("student-single"), tmp("student-two"));
    // One teacher (2 iterations), copied, so that both students learn from the same one.
    let teacher = ceer(&train_args(&a, "2"));
    assert!(teacher.status.success(), "{}", text(&teacher));
    std::fs::create_dir_all(&b).unwrap();
    for f in ["teacher.ckpt", "config.toml"] {
        std::fs::copy(a.join(f), b.join(f)).unwrap();
    }
    let student = |out: &Path, iterations: &str, resume: bool| -> Vec<String> {
        let mut args = train_args(out, "2");
        let phase = args.iter().position(|x| x == "teacher").unwrap();
        args[phase] = "student".into();
        if resume {
            args.push("--resume".into());
        }
        args.extend(
            [
                "--set",
                &format!("iterations.student={iterations}"),
                "--set",
                "distill.num_steps_per_env=8",
                "--set",
                "distill.num_mini_batches=2",
                "--set",
                "distill.teacher_action_share=0.5",
            ]
            .map(String::from),
        );
        args
    };
    let first = ceer(&student(&a, "1", false));
    assert!(first.status.success(), "{}", text(&first));
    let obs_dim = {
        let cfg = ceer_stages::stage1::load_stage1_config(&a.join("config.toml"), &[]).unwrap();
        ceer_stages::stage1::student_env(&cfg)
            .unwrap()
            .env
            .obs_dim()
    };
    // Observations around the normal range of the student's inputs.
    let mut rng = ceer_sim::rng::SplitMix64::new(3);
    let obs: Vec<f32> = (0..16 * obs_dim)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let after_one = student_actions(&a, &obs);
    // The single-process run resumes exactly (its checkpoint holds the whole state).
    let single = ceer(&student(&a, "4", true));
    assert!(single.status.success(), "{}", text(&single));
    let two = mpirun(2, &student(&b, "4", false), &[]);
    assert!(two.status.success(), "{}", text(&two));
    assert!(
        text(&two).contains("stage1 student: data-parallel over 2 ranks"),
        "{}",
        text(&two)
    );
    let (xa, xb) = (student_actions(&a, &obs), student_actions(&b, &obs));
    let diff = max_abs_diff(&xa, &xb);
    let moved = max_abs_diff(&xa, &after_one);
    eprintln!(
        "student, one process vs 2 ranks: max |Δa| {diff:.3e} (iterations 1 → 4 moved {moved:.3e})"
    );
    assert!(diff <= 1e-4, "max |Δa| = {diff}");
    assert!(moved > 100.0 * diff.max(1e-7), "moved {moved}");
    // Fine-tuning (PPO from the student) from the same student: 3 iterations in one process and
    // over 2 ranks train the same weights.
    std::fs::copy(a.join("student.policy"), b.join("student.policy")).unwrap();
    let finetune = |out: &Path| -> Vec<String> {
        let mut args = train_args(out, "2");
        let phase = args.iter().position(|x| x == "teacher").unwrap();
        args[phase] = "finetune".into();
        args.extend(
            [
                "--set",
                "iterations.finetune=3",
                "--set",
                "finetune.ppo.num_steps_per_env=8",
                "--set",
                "finetune.ppo.num_mini_batches=2",
                "--set",
                "critic_warmup_iterations=1",
            ]
            .map(String::from),
        );
        args
    };
    let single = ceer(&finetune(&a));
    assert!(single.status.success(), "{}", text(&single));
    let two = mpirun(2, &finetune(&b), &[]);
    assert!(two.status.success(), "{}", text(&two));
    assert!(text(&two).contains("stage1 finetune: data-parallel over 2 ranks"));
    let (wa, wb) = (
        weights(&a.join("finetune.ckpt")),
        weights(&b.join("finetune.ckpt")),
    );
    let diff = max_abs_diff(&wa, &wb);
    eprintln!("finetune, one process vs 2 ranks: max |Δw| {diff:.3e}");
    assert!(diff <= 1e-4, "max |Δw| = {diff}");
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}

/// The deployed Stage-2 expert of run folder `dir` on random inputs: (force estimates, actions).
fn expert_outputs(dir: &Path) -> (Vec<f32>, Vec<f32>) {
    let cfg: ceer_stages::stage2::Stage2Config =
        ceer_stages::config::load(Some(&dir.join("config.toml")), &[]).unwrap();
    let backbone = ceer_stages::stage2::load_backbone(
        &ceer_stages::stage2::backbone_path(None, &cfg.backbone).unwrap(),
    )
    .unwrap();
    let hier = ceer_stages::stage2::build_hier(&backbone, &cfg.hier, 1, 0, cfg.backend).unwrap();
    let (obs_dim, critic) = (
        hier.obs_dim(),
        hier.obs_dim() + hier.privileged_dim() + ceer_env::hier::FORCE_OBS_DIM,
    );
    let mut e = ceer_stages::controller::load_deployed(dir, obs_dim, critic).unwrap();
    let mut rng = ceer_sim::rng::SplitMix64::new(7);
    let obs: Vec<f32> = (0..16 * obs_dim)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let force = e.force_head.act(&obs).unwrap();
    let fd = force.len() / 16;
    let mut actor_obs = Vec::new();
    for k in 0..16 {
        actor_obs.extend_from_slice(&obs[k * obs_dim..(k + 1) * obs_dim]);
        actor_obs.extend_from_slice(&force[k * fd..(k + 1) * fd]);
    }
    let actions = e.actor.act(&actor_obs).unwrap();
    (force, actions)
}

#[test]
fn two_ranks_distil_the_stage2_expert_of_one_process() {
    let (a, b, c) = (tmp("s2s-single"), tmp("s2s-two"), tmp("s2s-one"));
    let teacher = ceer(&stage2_args(&a, "1"));
    assert!(teacher.status.success(), "{}", text(&teacher));
    for d in [&b, &c] {
        std::fs::create_dir_all(d).unwrap();
        std::fs::copy(a.join("teacher.ckpt"), d.join("teacher.ckpt")).unwrap();
    }
    let student = |out: &Path, iterations: &str| -> Vec<String> {
        let mut args = stage2_args(out, "1");
        let phase = args.iter().position(|x| x == "teacher").unwrap();
        args[phase] = "student".into();
        args.extend(
            [
                "--set",
                &format!("iterations.force_head={iterations}"),
                "--set",
                &format!("iterations.student={iterations}"),
                "--set",
                "force_head.num_steps_per_env=8",
                "--set",
                "force_head.num_mini_batches=2",
                "--set",
                "distill.num_steps_per_env=8",
                "--set",
                "distill.num_mini_batches=2",
            ]
            .map(String::from),
        );
        args
    };
    for (dir, iterations) in [(&a, "3"), (&c, "1")] {
        let r = ceer(&student(dir, iterations));
        assert!(r.status.success(), "{}", text(&r));
    }
    let two = mpirun(2, &student(&b, "3"), &[]);
    assert!(two.status.success(), "{}", text(&two));
    assert!(
        text(&two).contains("stage2 student: data-parallel over 2 ranks"),
        "{}",
        text(&two)
    );
    let ((fa, aa), (fb, ab), (fc, ac)) =
        (expert_outputs(&a), expert_outputs(&b), expert_outputs(&c));
    let (df, da) = (max_abs_diff(&fa, &fb), max_abs_diff(&aa, &ab));
    let (mf, ma) = (max_abs_diff(&fa, &fc), max_abs_diff(&aa, &ac));
    eprintln!(
        "stage-2 expert, one process vs 2 ranks: force head max |Δ| {df:.3e} (1 → 3 iterations moved {mf:.3e}), actor {da:.3e} (moved {ma:.3e})"
    );
    assert!(df <= 1e-4 && da <= 1e-4, "{df} {da}");
    assert!(
        mf > 100.0 * df.max(1e-7) && ma > 100.0 * da.max(1e-7),
        "{mf} {ma}"
    );
    for d in [a, b, c] {
        std::fs::remove_dir_all(&d).ok();
    }
}
