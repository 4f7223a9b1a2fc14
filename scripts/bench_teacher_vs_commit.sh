#!/usr/bin/env bash
# The Stage-1 teacher's training rate of two builds, back to back in one run (issue 18).
#
#   scripts/bench_teacher_vs_commit.sh OLD_CEER NEW_CEER [ITERATIONS] [REPEATS] [THREADS]
#
# OLD_CEER and NEW_CEER are `ceer` binaries (for example one built in a `git worktree` of the
# old commit, `cargo build --release -p ceer`). Each runs `train stage1 --phase teacher` on its
# own built-in defaults, once at its default number of environments and once at 1024, REPEATS
# times, alternating old and new so that a drift of the machine hits both. Prints one JSON line
# per run: the binary, the environments, and the env steps/s of every iteration after the first
# two (warm-up), read from the run's metrics CSV, with their median. Pause anything else on the
# machine first (`kill -STOP`): a rate taken while another process runs is not a rate of the
# build.
set -euo pipefail
old=${1:?usage: $0 OLD_CEER NEW_CEER [ITERATIONS] [REPEATS] [THREADS]}
new=${2:?usage: $0 OLD_CEER NEW_CEER [ITERATIONS] [REPEATS] [THREADS]}
iterations=${3:-12}
repeats=${4:-2}
threads=${5:-2}
old=$(realpath "$old")
new=$(realpath "$new")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# Each build runs on its own built-in defaults: older builds read
# `experiments/stage1/default.toml` from the working directory when it exists, so the runs
# start in an empty one.
cd "$work"

summarise() {
    python3 -c '
import csv, json, statistics, sys
label, binary, envs, rep, metrics = sys.argv[1:]
rows = list(csv.DictReader(open(metrics)))
rates = [round(float(r["steps_per_s"])) for r in rows if int(r["iteration"]) > 2]
per_iteration = int(rows[-1]["env_steps"]) // int(rows[-1]["iteration"])
print(json.dumps({"build": label, "binary": binary, "num_envs": envs,
                  "env_steps_per_iteration": per_iteration, "repeat": int(rep),
                  "steps_per_s": rates,
                  "median_steps_per_s": statistics.median(rates) if rates else None}))
' "$@"
}

run_one() {
    local label=$1 bin=$2 envs=$3 rep=$4
    local out="$work/$label-$envs-$rep"
    local envs_arg=()
    [ "$envs" != default ] && envs_arg=(--num-envs "$envs")
    "$bin" train stage1 --phase teacher --threads "$threads" --iterations "$iterations" \
        "${envs_arg[@]}" --out "$out" > "$out.log" 2>&1
    summarise "$label" "$bin" "$envs" "$rep" "$out/teacher_metrics.csv"
}

for rep in $(seq 1 "$repeats"); do
    for envs in default 1024; do
        run_one old "$old" "$envs" "$rep"
        run_one new "$new" "$envs" "$rep"
    done
done
