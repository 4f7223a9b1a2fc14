#!/usr/bin/env bash
# Stepping throughput side by side in one run: MuJoCo's mj_step (one env, one thread, the G1 swing
# scenario; scripts/bench_mujoco_step.py) and `ceer sim bench --stage step` (4096 envs, 1 and 2
# threads, stand and swing).  Usage: scripts/bench_step_vs_mujoco.sh [PYTHON] [CEER_BINARY]
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-python3}"
CEER="${2:-target/release/ceer}"
echo "# $(date -u +%FT%TZ) load: $(cut -d' ' -f1-3 /proc/loadavg)"
"$PY" scripts/bench_mujoco_step.py --seconds 5 --repeats 3 --only swing swing_standing --out /tmp/mujoco_bench_side_by_side.json | tail -n 3
for scenario in swing stand; do
  for threads in 1 2; do
    "$CEER" sim bench --stage step --scenario "$scenario" --envs 4096 --threads "$threads" --seconds 5 --json
  done
done
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
