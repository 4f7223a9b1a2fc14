#!/usr/bin/env bash
# One data-parallel Stage-1 phase over several nodes (issue 20): one MPI rank per task, one
# thread each; rank 0 writes $OUT. Requeue-safe: a rerun (or `scontrol requeue`) resumes from
# $OUT/$PHASE's checkpoint, under any number of tasks (the environments restart from a reset).
# Run PHASE=teacher, then PHASE=student, then PHASE=finetune into the same $OUT.
#
#   sbatch --nodes=4 --ntasks-per-node=16 experiments/cluster/train_stage1_dp.sbatch [ceer args…]
#
# Environment (optional): CEER (binary, built with `--features mpi`; default
# target/release/ceer), OUT (default runs/stage1-dp), ENVS (global env.num_envs, default
# 16384, the paper's), CONFIG (default experiments/stage1/walk2/W.toml), TIMEOUT_S (a rank's
# collective deadline, default 300 on a cluster), PHASE (teacher | student | finetune, default
# teacher).
#SBATCH --job-name=ceer-stage1-dp
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=16
#SBATCH --cpus-per-task=1
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --signal=B:USR1@300
#SBATCH --output=%x-%j.out
set -euo pipefail

CEER=${CEER:-target/release/ceer}
OUT=${OUT:-runs/stage1-dp}
ENVS=${ENVS:-16384}
CONFIG=${CONFIG:-experiments/stage1/walk2/W.toml}
TIMEOUT_S=${TIMEOUT_S:-300}
PHASE=${PHASE:-teacher}
NTASKS=${SLURM_NTASKS:?run under sbatch (or set SLURM_NTASKS for a local smoke test)}

resume=()
[[ -f "$OUT/$PHASE.ckpt" ]] && resume=(--resume)

# Open MPI's mpirun reads the Slurm allocation (nodes, tasks) itself and starts the ranks
# through Slurm; a direct `srun --mpi=pmix "$CEER" …` works too (ceer reads SLURM_STEP_NUM_TASKS;
# Debian's Open MPI 4.1 has no PMI2 support, so `--mpi=pmi2` fails in MPI_Init).
mpirun -np "$NTASKS" "$CEER" train stage1 --phase "$PHASE" --config "$CONFIG" \
    --num-envs "$ENVS" --threads 1 --mpi-timeout-s "$TIMEOUT_S" --out "$OUT" \
    "${resume[@]}" "$@" &
pid=$!
# At the time limit Slurm signals this shell (USR1, 300 s early): SIGUSR1 to mpirun, which
# forwards it to every rank (on SIGTERM it would kill them 1 s later); they stop after the same
# iteration (the interrupt flag is all-reduced) and rank 0 writes the checkpoint; then requeue,
# and the next start resumes.
trap 'kill -USR1 "$pid" 2>/dev/null; wait "$pid" || true; scontrol requeue "$SLURM_JOB_ID"' USR1
wait "$pid"
