#!/bin/bash
# Stage 2 as a Slurm job array: one policy per array task (issue 16, "Scale-out").
#
#   mkdir -p runs/stage2/slurm
#   sbatch [--partition=P --account=A --time=T ...] experiments/stage2/slurm/train_array.sbatch [CEER ARGS...]
#
# Task id -> policy (the order of `ceer train stage2 --expert all`):
#    0 iso600   1 x100   2 x200   3 x400   4 y100   5 y200   6 y400
#    7 z100     8 z200   9 z400  10 fixed200  11 resist  12 b60  13 b200
# A subset: `--array=7,11` (ids above), or CEER_EXPERTS="z100 resist" with `--array=0-1`
# (the id then indexes that list). Extra arguments after the script go to `ceer train stage2`
# unchanged (e.g. `--iterations 200 --set teacher.ppo.learning_rate=3e-4`); they must not contain
# --expert, --phase, --out, --resume or --threads, which this script sets (clap rejects a flag
# given twice): choose the phase with CEER_PHASE.
#
# Requeue safety: every task writes to its own folder ($CEER_OUT_ROOT/<policy>) and passes
# `--resume` exactly when `teacher.ckpt` is already there, so a task that is requeued (node
# failure, preemption, the time-limit warning below, `scontrol requeue`) or simply submitted
# again continues where it stopped; a finished policy is a no-op rerun.
#   * `--signal=B:USR1@300`: 300 s (±60 s, Slurm's resolution) before the time limit the batch
#     shell gets SIGUSR1; it sends ONE SIGTERM to ceer (which finishes its iteration, writes its
#     checkpoint and exits), then requeues this task with `scontrol requeue`.
#   * Preemption / scancel / the time limit itself: Slurm sends SIGTERM to every process of the
#     job, ceer included, and SIGKILL KillWait (default 30 s) later. ceer checkpoints after the
#     running iteration; the shell does NOT forward that SIGTERM (ceer exits without a
#     checkpoint on a second signal). `--requeue` lets Slurm requeue a preempted task or one whose
#     node failed.
#
# Environment (all optional; `sbatch` exports the submitting shell's environment by default):
#   CEER_REPO      repository root (default: $SLURM_SUBMIT_DIR, i.e. submit from the repo root)
#   CEER_BIN       the ceer binary (default: $CEER_REPO/target/release/ceer)
#   CEER_OUT_ROOT  output root (default: $CEER_REPO/runs/stage2); task folder = $CEER_OUT_ROOT/<policy>
#   CEER_EXPERTS   space-separated policy list the task id indexes (default: the fourteen above)
#   CEER_PHASE     teacher|student|all (default: all)
#   CEER_THREADS   ceer --threads (default: $SLURM_CPUS_PER_TASK, else 1; never 0 on a shared node)
#   CEER_NICE      if set, run ceer under `nice -n $CEER_NICE`
#
#SBATCH --job-name=ceer-stage2
#SBATCH --array=0-13
#SBATCH --cpus-per-task=8
#SBATCH --ntasks=1
#SBATCH --nodes=1
#SBATCH --mem=4G
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --signal=B:USR1@300
#SBATCH --open-mode=append
#SBATCH --output=runs/stage2/slurm/%x_%A_%a.out

set -u

ALL_POLICIES="iso600 x100 x200 x400 y100 y200 y400 z100 z200 z400 fixed200 resist b60 b200"

log() { echo "[$(date '+%F %T')] [${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-?}}_${SLURM_ARRAY_TASK_ID:-?} job ${SLURM_JOB_ID:-?}] $*"; }

repo=${CEER_REPO:-${SLURM_SUBMIT_DIR:-$PWD}}
bin=${CEER_BIN:-$repo/target/release/ceer}
out_root=${CEER_OUT_ROOT:-$repo/runs/stage2}
phase=${CEER_PHASE:-all}
threads=${CEER_THREADS:-${SLURM_CPUS_PER_TASK:-1}}
read -r -a policies <<< "${CEER_EXPERTS:-$ALL_POLICIES}"

task=${SLURM_ARRAY_TASK_ID:-${1:-}}
if [[ -z "${SLURM_ARRAY_TASK_ID:-}" ]]; then
    # Outside an array (e.g. a plain `sbatch` or `bash` for a test): the first argument is the id.
    shift || true
fi
if ! [[ "$task" =~ ^[0-9]+$ ]] || (( task >= ${#policies[@]} )); then
    log "ERROR: task id '$task' does not index the ${#policies[@]} policies (${policies[*]})"
    exit 2
fi
policy=${policies[$task]}
for a in "$@"; do
    case $a in
        --expert|--expert=*|--phase|--phase=*|--out|--out=*|--resume|--threads|--threads=*)
            log "ERROR: '$a' is set by this script (use CEER_PHASE / CEER_OUT_ROOT / CEER_THREADS)"
            exit 2 ;;
    esac
done
out=$out_root/$policy

cd "$repo" || { log "ERROR: cannot cd to $repo"; exit 2; }
[[ -x "$bin" ]] || { log "ERROR: no executable ceer at $bin"; exit 2; }
mkdir -p "$out"

args=(train stage2 --expert "$policy" --phase "$phase" --out "$out" --threads "$threads")
if [[ -f "$out/teacher.ckpt" ]]; then
    args+=(--resume)
    mode="resume from $out/teacher.ckpt"
else
    mode="fresh start"
fi
args+=("$@")

log "policy $policy ($mode), restart count ${SLURM_RESTART_COUNT:-0}, host $(hostname -s), cpus ${SLURM_CPUS_PER_TASK:-?}"
log "command: $bin ${args[*]}"

warned=0     # SIGUSR1 (the time-limit warning) received and forwarded
terminated=0 # SIGTERM from Slurm (preemption, scancel, time limit): ceer got it directly
child=

on_usr1() {
    if (( warned == 0 )); then
        warned=1
        if [[ -n "$child" ]]; then
            log "SIGUSR1 (time limit near): sending SIGTERM to ceer (pid $child), will requeue after its checkpoint"
            kill -TERM "$child" 2>/dev/null
        fi
    fi
}
on_term() {
    terminated=1
    log "SIGTERM from Slurm: ceer got it as well and is checkpointing (not forwarded twice)"
}
trap on_usr1 USR1
trap on_term TERM

if [[ -n "${CEER_NICE:-}" ]]; then
    nice -n "$CEER_NICE" "$bin" "${args[@]}" &
else
    "$bin" "${args[@]}" &
fi
child=$!
if (( warned == 1 )); then  # the warning came before ceer started
    log "SIGUSR1 arrived before ceer started: sending SIGTERM to ceer (pid $child)"
    kill -TERM "$child" 2>/dev/null
fi

# `wait` returns early (status > 128) when a trapped signal arrives; keep waiting for ceer itself.
while :; do
    wait "$child"
    rc=$?
    kill -0 "$child" 2>/dev/null || break
done
log "ceer exited with status $rc"

if (( rc == 0 )); then
    log "policy $policy: phase $phase complete in $out"
    exit 0
fi
if (( warned == 1 )); then
    # ceer stopped on the forwarded SIGTERM (checkpoint written; without one the rerun starts afresh)
    jobref=${SLURM_ARRAY_JOB_ID:+${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}}
    jobref=${jobref:-${SLURM_JOB_ID:-}}
    log "stopped after the time-limit warning: scontrol requeue $jobref"
    if scontrol requeue "$jobref"; then
        exit 0
    fi
    log "ERROR: scontrol requeue $jobref failed; resubmit this task (it resumes from $out)"
    exit "$rc"
fi
if (( terminated == 1 )); then
    log "stopped by Slurm's SIGTERM; a requeued or resubmitted task resumes from $out"
fi
exit "$rc"
