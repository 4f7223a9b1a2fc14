#!/usr/bin/env bash
# Thread scaling of the batched simulator against independent processes (issue 18).
#
# For each stage (forward dynamics, step, env) it measures, in one run:
#   1. one process, 1 thread;
#   2. one process, N threads (N = 2 and, with MORE=1, 4 and 8: more threads than cores);
#   3. two 1-thread processes at once, pinned to cores 0 and 1 with taskset, started together
#      and timed over the same window (the machine's aggregate for two independent workers).
# and prints threads_N / aggregate. Needs the cores otherwise idle.
#
# Usage: scripts/bench_thread_scaling.sh [SECONDS] [ENVS]   (built binary: target/release/ceer)
set -euo pipefail
seconds=${1:-5}
envs=${2:-4096}
bin=${CEER_BIN:-target/release/ceer}
[ -x "$bin" ] || { echo "no $bin: run cargo build --release --locked first" >&2; exit 1; }
command -v taskset >/dev/null || { echo "taskset (util-linux) is required" >&2; exit 1; }
threads_list="2"
[ "${MORE:-0}" = 1 ] && threads_list="2 4 8"

rate() { # stage threads [taskset cpu] -> env evals or steps per second
  local stage=$1 threads=$2 cpu=${3:-}
  local cmd=("$bin" sim bench --stage "$stage" --envs "$envs" --threads "$threads" --seconds "$seconds" --json)
  if [ -n "$cpu" ]; then cmd=(taskset -c "$cpu" "${cmd[@]}"); fi
  "${cmd[@]}" | python3 -c 'import json,sys; d=json.load(sys.stdin); print(d.get("per_env_per_s") or d.get("policy_steps_per_s") or d["env_steps_per_s"])'
}

for stage in ${STAGES:-forward-dynamics step env}; do
  one=$(rate "$stage" 1)
  a=$(mktemp) b=$(mktemp)
  rate "$stage" 1 0 >"$a" & pa=$!
  rate "$stage" 1 1 >"$b" & pb=$!
  wait $pa $pb
  agg=$(python3 -c "print(float(open('$a').read())+float(open('$b').read()))")
  line="$stage: 1 thread $(printf %.0f "$one")/s; two 1-thread processes $(printf %.0f "$(cat "$a")") + $(printf %.0f "$(cat "$b")") = $(printf %.0f "$agg")/s"
  for t in $threads_list; do
    r=$(rate "$stage" "$t")
    line="$line; $t threads $(printf %.0f "$r")/s ($(python3 -c "print(f'{$r/$agg:.2f}')") of the aggregate, $(python3 -c "print(f'{$r/$one:.2f}')")x one thread)"
  done
  echo "$line"
  rm -f "$a" "$b"
done
