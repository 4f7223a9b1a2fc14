#!/usr/bin/env bash
# Data-parallel throughput of the Stage-1 teacher (issue 20), in one run: one process with all
# ENVS environments on 1 thread and on 2 threads, then `mpirun -np 2` with ENVS/2 per rank
# (1 thread each), the
# same config, ITERS iterations each; reports env steps/s (median over iterations 2..ITERS) and
# the all-reduce's share of an iteration, as JSON on stdout.
# Usage: scripts/bench_mpi_scaling.sh [ENVS] [ITERS] [CONFIG]
# Needs a build with MPI: cargo build --release --features mpi (and Open MPI's mpirun).
set -euo pipefail
cd "$(dirname "$0")/.."
ENVS=${1:-1024}
ITERS=${2:-6}
CONFIG=${3:-experiments/stage1/walk2/Uqh.toml}
BIN=target/release/ceer
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
args=(train stage1 --phase teacher --config "$CONFIG" --num-envs "$ENVS" --iterations "$ITERS"
      --seed 0 --set teacher.runner.save_interval=1000)
"$BIN" "${args[@]}" --threads 1 --out "$TMP/n1" > "$TMP/n1.log" 2>&1
"$BIN" "${args[@]}" --threads 2 --out "$TMP/n1t2" > "$TMP/n1t2.log" 2>&1
mpirun --oversubscribe --allow-run-as-root -np 2 "$BIN" "${args[@]}" --threads 1 --out "$TMP/n2" \
    > "$TMP/n2.log" 2>&1
python3 - "$TMP" "$ENVS" "$ITERS" "$CONFIG" <<'PY'
import csv, json, statistics, sys, os
tmp, envs, iters, config = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
out = {"envs": envs, "iterations": iters, "config": config, "cores": os.cpu_count()}
for n in ("n1", "n1t2", "n2"):
    rows = list(csv.DictReader(open(f"{tmp}/{n}/teacher_metrics.csv")))[1:]
    f = lambda k: statistics.median(float(r[k]) for r in rows)
    out[n] = {"env_steps_per_s": f("steps_per_s"), "iteration_s": f("iteration_s"),
              "env_s": f("env_s"), "update_s": f("update_s"),
              "collective_s": f("collective_s"),
              "collective_share": f("collective_s") / f("iteration_s")}
out["speedup_2_ranks_vs_1_thread"] = out["n2"]["env_steps_per_s"] / out["n1"]["env_steps_per_s"]
out["speedup_2_ranks_vs_2_threads"] = out["n2"]["env_steps_per_s"] / out["n1t2"]["env_steps_per_s"]
print(json.dumps(out))
PY
