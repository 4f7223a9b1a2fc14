#!/usr/bin/env bash
# Forward dynamics, side by side in one run: Pinocchio's ABA (Python bindings, one thread) and
# `ceer sim bench --stage forward-dynamics` (4096 envs, one thread, then two), on the same G1.
# Usage: scripts/bench_fd_vs_pinocchio.sh [PYTHON] [CEER_BINARY]   (writes JSON lines to stdout)
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-python3}"
CEER="${2:-target/release/ceer}"
echo "# $(date -u +%FT%TZ) $(uname -m) load: $(cut -d' ' -f1-3 /proc/loadavg)"
"$PY" scripts/bench_pinocchio_aba.py --calls 20000 --repeats 5
"$CEER" sim bench --stage forward-dynamics --envs 4096 --threads 1 --seconds 5 --json
"$CEER" sim bench --stage forward-dynamics --envs 4096 --threads 2 --seconds 5 --json
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
