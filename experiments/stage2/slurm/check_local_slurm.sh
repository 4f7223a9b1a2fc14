#!/bin/bash
# Checks train_array.sbatch on a throw-away single-node Slurm (Debian's slurm-wlm + munge) in a
# temporary folder: two array tasks with a tiny run, their outputs and exit codes, a plain rerun
# that resumes, and the time-limit path (SIGUSR1 to the batch shell -> SIGTERM to ceer ->
# checkpoint -> scontrol requeue -> --resume). Tears the daemons down at the end.
#
#   bash experiments/stage2/slurm/check_local_slurm.sh        # from the repository root, as root
#
# Environment (optional):
#   CHECK_DIR      scratch folder (default /tmp/ceer-slurm-check; wiped and recreated)
#   CHECK_ARRAY    the two array ids to run (default 7,11 = z100, resist: an EE expert and a root policy)
#   CHECK_ARGS     ceer arguments of the tiny run (default "--iterations 1 --num-envs 8")
#   CHECK_NICE     nice level of the ceer runs (default 19)
#   CHECK_TIMELIMIT=0  skip step 4 (a real 2-minute time limit, requeue, then scancel; ~4 min)
#   CHECK_KEEP=1   leave the daemons running at the end (stop them by rerunning with CHECK_STOP=1)
#   CHECK_STOP=1   only stop the daemons of a previous run and exit
#   CEER_BIN       binary to test (default target/release/ceer; copied into CHECK_DIR first so a
#                  concurrent rebuild cannot change it mid-check)

set -u

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../../.." && pwd)
sbatch_script=$here/train_array.sbatch
D=${CHECK_DIR:-/tmp/ceer-slurm-check}
ARRAY=${CHECK_ARRAY:-7,11}
TINY=${CHECK_ARGS:---iterations 1 --num-envs 8}
NICE=${CHECK_NICE:-19}
POLICIES=(iso600 x100 x200 x400 y100 y200 y400 z100 z200 z400 fixed200 resist b60 b200)
IFS=, read -r -a ids <<< "$ARRAY"

t0=$(date +%s)
results=()
nfail=0
say() { echo "[check $(($(date +%s) - t0))s] $*"; }
pass() { results+=("PASS  $*"); say "PASS: $*"; }
fail() { results+=("FAIL  $*"); say "FAIL: $*"; nfail=$((nfail + 1)); }
check() { local what=$1; shift; if "$@"; then pass "$what"; else fail "$what"; fi; }

stop_daemons() {
    local name pid
    for name in slurmd slurmctld munged; do
        [[ -f $D/run/$name.pid ]] || continue
        pid=$(cat "$D/run/$name.pid" 2>/dev/null)
        if [[ -n "$pid" ]] && kill -0 "$pid" 2>/dev/null; then
            kill -TERM "$pid"
            for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
            kill -0 "$pid" 2>/dev/null && kill -KILL "$pid"
            say "stopped $name (pid $pid)"
        fi
        rm -f "$D/run/$name.pid"
    done
}

if [[ "${CHECK_STOP:-0}" == 1 ]]; then stop_daemons; exit 0; fi
[[ $(id -u) == 0 ]] || { echo "run as root (the daemons run as root in this check)"; exit 2; }

# --- Slurm and munge ------------------------------------------------------------------------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge (apt-get)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y slurm-wlm munge >/dev/null \
        || { apt-get update >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y slurm-wlm munge >/dev/null; } \
        || { echo "FAIL: cannot install slurm-wlm munge"; exit 1; }
fi
say "$(slurmctld -V), $(munged --version | head -1)"

# --- a fresh scratch folder (idempotent: stop what a previous run left, then wipe) -------------
stop_daemons
rm -rf "$D"
mkdir -p "$D"/{etc,munge,run,log,state,spool,logs,runs,bin}
chmod 700 "$D" "$D/munge"
host=$(hostname -s)
trap '[[ "${CHECK_KEEP:-0}" == 1 ]] || stop_daemons' EXIT

bin_src=${CEER_BIN:-$repo/target/release/ceer}
[[ -x "$bin_src" ]] || { echo "FAIL: no ceer binary at $bin_src"; exit 1; }
cp "$bin_src" "$D/bin/ceer"

# munge: own key, own socket (nothing else on the machine is touched)
dd if=/dev/urandom of="$D/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$D/munge/munge.key"
munged --force --key-file="$D/munge/munge.key" --socket="$D/munge/munge.socket" \
    --pid-file="$D/run/munged.pid" --log-file="$D/log/munged.log" --seed-file="$D/munge/munged.seed" \
    || { echo "FAIL: munged did not start (see $D/log/munged.log)"; exit 1; }
for _ in $(seq 50); do [[ -S $D/munge/munge.socket ]] && break; sleep 0.1; done

# slurm.conf: the node line is slurmd -C's (CPUs, sockets, cores, threads, RealMemory)
node_line=$(slurmd -C | head -1)
cat > "$D/etc/slurm.conf" <<EOF
ClusterName=ceercheck
SlurmctldHost=$host
SlurmctldPort=16817
SlurmdPort=16818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$D/munge/munge.socket
StateSaveLocation=$D/state
SlurmdSpoolDir=$D/spool/slurmd
SlurmctldPidFile=$D/run/slurmctld.pid
SlurmdPidFile=$D/run/slurmd.pid
SlurmctldLogFile=$D/log/slurmctld.log
SlurmdLogFile=$D/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$D/log/jobcomp.txt
MpiDefault=none
SchedulerType=sched/backfill
ReturnToService=2
MinJobAge=3600
KillWait=30
InactiveLimit=0
SlurmdTimeout=300
$node_line State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$D/etc/slurm.conf

slurmctld -i || { echo "FAIL: slurmctld did not start (see $D/log/slurmctld.log)"; exit 1; }
slurmd || { echo "FAIL: slurmd did not start (see $D/log/slurmd.log)"; exit 1; }
up=0
for _ in $(seq 60); do
    state=$(sinfo -h -n "$host" -o %t 2>/dev/null)
    [[ "$state" == idle ]] && { up=1; break; }
    sleep 1
done
if (( up == 0 )); then
    echo "FAIL: node $host not idle (state '${state:-?}'); logs in $D/log"; tail -5 "$D"/log/slurm*.log; exit 1
fi
say "Slurm up in $D: $(sinfo -h -o '%P %D %c cpus %m MB %t')"
t_setup=$(($(date +%s) - t0))

# --- helpers -------------------------------------------------------------------------------------
export CEER_REPO=$repo CEER_BIN=$D/bin/ceer CEER_OUT_ROOT=$D/runs CEER_NICE=$NICE
unset CEER_EXPERTS CEER_PHASE CEER_THREADS
submit() { # submit ARRAY [sbatch options...] -- [ceer args...]
    local array=$1; shift
    local opts=()
    while (( $# )) && [[ $1 != -- ]]; do opts+=("$1"); shift; done
    shift
    sbatch --parsable --array="$array" --cpus-per-task=1 --time=30 \
        --output="$D/logs/%x_%A_%a.out" "${opts[@]}" "$sbatch_script" "$@"
}
wait_job() { # wait_job JOBID TIMEOUT_S: until nothing of JOBID is pending or running
    local end=$(($(date +%s) + $2))
    while (( $(date +%s) < end )); do
        [[ -z "$(squeue -h -j "$1" -o %i 2>/dev/null)" ]] && return 0
        sleep 2
    done
    return 1
}
field() { # field JOBID_TASK KEY: one field of scontrol show job
    scontrol show job -o "$1" 2>/dev/null | tr ' ' '\n' | sed -n "s/^$2=//p" | head -1
}
logof() { echo "$D/logs/ceer-stage2_$1_$2.out"; }
rows() { [[ -f $1 ]] && echo $(($(wc -l < "$1") - 1)) || echo 0; }

# --- 1. two array tasks, tiny runs -------------------------------------------------------------
# shellcheck disable=SC2086
t1=$(date +%s)
job=$(submit "$ARRAY" -- $TINY) || { echo "FAIL: sbatch"; exit 1; }
say "submitted array job $job (tasks $ARRAY: ${POLICIES[${ids[0]}]}, ${POLICIES[${ids[1]}]}), ceer args: $TINY"
check "array job $job finished within 600 s" wait_job "$job" 600
t_array=$(($(date +%s) - t1))
for id in "${ids[@]}"; do
    p=${POLICIES[$id]}
    o=$D/runs/$p
    l=$(logof "$job" "$id")
    st=$(field "${job}_$id" JobState); ec=$(field "${job}_$id" ExitCode)
    say "task $id ($p): JobState=$st ExitCode=$ec, files: $(ls "$o" 2>/dev/null | tr '\n' ' ')"
    check "task $id ($p): JobState=COMPLETED ExitCode=0:0" test "$st:$ec" == "COMPLETED:0:0"
    check "task $id ($p): teacher.ckpt, student.policy, force_head.bpk written" \
        test -s "$o/teacher.ckpt" -a -s "$o/student.policy" -a -s "$o/force_head.bpk"
    check "task $id ($p): teacher_metrics.csv has 1 iteration" test "$(rows "$o/teacher_metrics.csv")" -eq 1
    check "task $id ($p): log shows a fresh start (no --resume) and status 0" \
        bash -c "grep -q 'policy $p (fresh start)' '$l' && ! grep -q -- '--resume' '$l' && grep -q '0 iterations done, 1 to go' '$l' && grep -q 'ceer exited with status 0' '$l'"
done

# --- 2. the same task submitted again: it must resume from its checkpoint ----------------------
id=${ids[0]}; p=${POLICIES[$id]}
t2=$(date +%s)
job2=$(submit "$id" -- --iterations 2 --num-envs 8) || { echo "FAIL: sbatch"; exit 1; }
say "resubmitted task $id ($p) as job $job2 with --iterations 2 (one more teacher iteration)"
check "rerun job $job2 finished within 600 s" wait_job "$job2" 600
t_rerun=$(($(date +%s) - t2))
l=$(logof "$job2" "$id")
st=$(field "${job2}_$id" JobState); ec=$(field "${job2}_$id" ExitCode)
say "rerun: JobState=$st ExitCode=$ec; $(grep -E 'command:|iterations done' "$l" | sed 's/^.*\] //' | tr '\n' '|')"
check "rerun ($p): JobState=COMPLETED ExitCode=0:0" test "$st:$ec" == "COMPLETED:0:0"
check "rerun ($p): passed --resume and continued from iteration 1" \
    bash -c "grep -q 'command: .* --resume' '$l' && grep -q '$p teacher: 1 iterations done, 1 to go' '$l'"
check "rerun ($p): teacher_metrics.csv now has 2 iterations" test "$(rows "$D/runs/$p/teacher_metrics.csv")" -eq 2

# --- 3. the time-limit path: SIGUSR1 to the batch shell (what --signal=B:USR1@300 sends) -------
id=${ids[1]}; p=${POLICIES[$id]}
total=12
t3=$(date +%s)
job3=$(CEER_PHASE=teacher submit "$id" -- --iterations $total --num-envs 8) || { echo "FAIL: sbatch"; exit 1; }
l=$(logof "$job3" "$id")
say "submitted task $id ($p) as job $job3 with --iterations $total --phase teacher; waiting for iteration 2"
for _ in $(seq 300); do
    grep -q 'stage2 teacher it 2:' "$l" 2>/dev/null && break
    [[ -z "$(squeue -h -j "$job3" -o %i 2>/dev/null)" ]] && break
    sleep 1
done
scancel --batch --signal=USR1 "${job3}_$id"
say "sent SIGUSR1 to the batch shell of ${job3}_$id (scancel --batch --signal=USR1)"
# The requeued task restarts (Restarts=1) and runs to the end.
check "requeued job $job3 finished within 600 s" wait_job "$job3" 600
t_requeue=$(($(date +%s) - t3))
st=$(field "${job3}_$id" JobState); ec=$(field "${job3}_$id" ExitCode); rs=$(field "${job3}_$id" Restarts)
stop_it=$(sed -n 's/.*stage2 teacher stopped at iteration \([0-9]*\).*/\1/p' "$l" | head -1)
say "requeue: JobState=$st ExitCode=$ec Restarts=$rs, stopped at iteration ${stop_it:-?}; log:"
grep -E '\] |interrupt|iterations done' "$l" | sed 's/^/    /'
check "requeue ($p): ceer checkpointed on the forwarded SIGTERM" \
    bash -c "grep -q 'SIGUSR1 (time limit near)' '$l' && grep -q 'interrupted: stage2 teacher stopped at iteration' '$l'"
check "requeue ($p): scontrol requeue issued and the task restarted (Restarts=$rs)" \
    bash -c "grep -q 'scontrol requeue ${job3}_$id' '$l' && [[ '${rs:-0}' -ge 1 ]] && grep -q 'restart count 1' '$l'"
check "requeue ($p): the restart passed --resume and continued from iteration ${stop_it:-?}" \
    bash -c "[[ -n '$stop_it' ]] && grep -q 'resume from' '$l' && grep -q '$p teacher: $stop_it iterations done, $((total - ${stop_it:-0})) to go' '$l'"
check "requeue ($p): JobState=COMPLETED ExitCode=0:0 after the restart" test "$st:$ec" == "COMPLETED:0:0"
check "requeue ($p): teacher_metrics.csv has $total iterations" test "$(rows "$D/runs/$p/teacher_metrics.csv")" -eq $total

# --- 4. a real time limit, then scancel ------------------------------------------------------------
# --time=2 --signal=B:USR1@100: Slurm itself sends the warning (its timer runs every ~30 s), the task
# checkpoints and requeues; once the restart has resumed and done an iteration, `scancel` (Slurm's
# SIGTERM to every process of the job) must leave a checkpoint too.
t_limit=0
if [[ "${CHECK_TIMELIMIT:-1}" == 1 ]]; then
    id=${ids[0]}; p=${POLICIES[$id]}
    t4=$(date +%s)
    job4=$(CEER_PHASE=teacher submit "$id" --time=2 --signal=B:USR1@100 -- --iterations 1000 --num-envs 8) \
        || { echo "FAIL: sbatch"; exit 1; }
    l=$(logof "$job4" "$id")
    say "submitted task $id ($p) as job $job4 with --time=2 --signal=B:USR1@100, --iterations 1000 --phase teacher"
    resumed=0
    for _ in $(seq 400); do
        if grep -q 'restart count 1' "$l" 2>/dev/null \
            && sed -n '/restart count 1/,$p' "$l" | grep -q 'stage2 teacher it '; then resumed=1; break; fi
        [[ -z "$(squeue -h -j "$job4" -o %i 2>/dev/null)" ]] && break
        sleep 1
    done
    scancel "${job4}_$id"
    say "restart seen ($resumed); scancel ${job4}_$id"
    check "time-limit job $job4 ended within 120 s of scancel" wait_job "$job4" 120
    t_limit=$(($(date +%s) - t4))
    st=$(field "${job4}_$id" JobState); rs=$(field "${job4}_$id" Restarts)
    mapfile -t stops < <(sed -n 's/.*stage2 teacher stopped at iteration \([0-9]*\).*/\1/p' "$l")
    say "time limit: JobState=$st Restarts=$rs, stopped at iterations ${stops[*]:-?}; log:"
    grep -E '\] |interrupt|iterations done' "$l" | sed 's/^/    /'
    check "time limit ($p): Slurm's SIGUSR1 came before the limit, ceer checkpointed, task requeued" \
        bash -c "grep -q 'SIGUSR1 (time limit near)' '$l' && grep -q 'scontrol requeue ${job4}_$id' '$l' && [[ '${rs:-0}' -ge 1 ]] && [[ -n '${stops[0]:-}' ]]"
    check "time limit ($p): the restart resumed from iteration ${stops[0]:-?}" \
        grep -q "$p teacher: ${stops[0]:-x} iterations done" "$l"
    check "scancel ($p): ceer checkpointed on Slurm's SIGTERM (stopped at ${stops[1]:-?}), JobState=CANCELLED" \
        bash -c "grep -q 'SIGTERM from Slurm' '$l' && [[ -n '${stops[1]:-}' ]] && [[ '$st' == CANCELLED ]]"
    check "scancel ($p): teacher_metrics.csv has ${stops[1]:-?} iterations" \
        test "$(rows "$D/runs/$p/teacher_metrics.csv")" -eq "${stops[1]:-0}"
    check "time limit ($p): no run ended in TIMEOUT" bash -c "! grep -q 'JobState=TIMEOUT' '$D/log/jobcomp.txt'"
fi

# --- Slurm's completion log (sacct needs slurmdbd; jobcomp/filetxt records the same exit codes) ---
if [[ -f $D/log/jobcomp.txt ]]; then
    say "jobcomp records:"
    sed -E 's/^JobId=([0-9]+) .*JobState=([A-Z]+) .*StartTime=([^ ]+) EndTime=([^ ]+) .*ArrayJobId=([0-9]+) ArrayTaskId=([0-9]+) .* ExitCode=([^ ]+).*/    \5_\6 (id \1) \2 exit \7 \3 .. \4/' "$D/log/jobcomp.txt"
    check "jobcomp: array, rerun and requeued tasks COMPLETED with ExitCode=0:0" \
        bash -c "grep -E 'ArrayJobId=($job|$job2|$job3) ' '$D/log/jobcomp.txt' | grep -v 'JobState=PENDING' | grep -v -q 'JobState=COMPLETED .*ExitCode=0:0' && exit 1; [[ \$(grep -E 'ArrayJobId=($job|$job2|$job3) ' '$D/log/jobcomp.txt' | grep -c 'JobState=COMPLETED .*ExitCode=0:0') -eq 4 ]]"
fi

# --- summary -------------------------------------------------------------------------------------
echo
echo "==== check_local_slurm summary ($(slurmctld -V), node $host, $D) ===="
printf '  %s\n' "${results[@]}"
echo "  timings: setup ${t_setup}s, 2-task array ${t_array}s, resume rerun ${t_rerun}s, requeue path ${t_requeue}s, time limit + scancel ${t_limit}s, total $(($(date +%s) - t0))s"
if (( nfail == 0 )); then echo "PASS (${#results[@]} checks)"; else echo "FAIL ($nfail of ${#results[@]} checks failed; logs in $D/logs, $D/log)"; fi
(( nfail == 0 ))
