#!/usr/bin/env bash
# PPO update throughput, ceer (fused engine; optionally burn) and rsl_rl side by side in one run.
#
#   scripts/bench_update_vs_rslrl.sh OUT_DIR [PYTHON] [CEER]
#
# PYTHON: an interpreter with torch and rsl-rl-lib (default /work/venv-torch/bin/python; make one
# with `python3 -m venv venv-torch && venv-torch/bin/pip install torch rsl-rl-lib`).
# CEER: the release binary (default target/release/ceer). BURN=1 also times the burn engine.
# Each measurement runs under /usr/bin/time so the CPU share it got is recorded beside it (the
# machine may be shared). Writes OUT_DIR/{ceer-fused,ceer-burn,rsl_rl}_t{1,2}.{json,time} and
# prints a table.
set -euo pipefail
out=${1:?usage: $0 OUT_DIR [PYTHON] [CEER]}
py=${2:-/work/venv-torch/bin/python}
ceer=${3:-target/release/ceer}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
shape=(--obs 96 --actions 29 --envs 4096 --steps 24)
run() { # name threads cmd...
  local name=$1 t=$2; shift 2
  /usr/bin/time -f '{"wall_s": %e, "user_s": %U, "sys_s": %S, "cpu_percent": "%P"}' \
    -o "$out/${name}_t$t.time" "$@" > "$out/${name}_t$t.json"
}
for t in 1 2; do
  uptime > "$out/load_t$t.txt"
  run ceer-fused "$t" "$ceer" train bench-update --hidden 512,256,128 "${shape[@]}" \
    --threads "$t" --repeats 3 --engine fused --json
  if [[ "${BURN:-0}" == 1 ]]; then
    run ceer-burn "$t" "$ceer" train bench-update --hidden 512,256,128 "${shape[@]}" \
      --threads "$t" --repeats 2 --engine burn --json
  fi
  run rsl_rl "$t" "$py" "$here/bench_update_rslrl.py" --hidden 512 256 128 "${shape[@]}" \
    --threads "$t" --repeats 3 --json
done
python3 - "$out" <<'PY'
import json, pathlib, sys
out = pathlib.Path(sys.argv[1])
rows = {}
for f in sorted(out.glob("*_t[12].json")):
    name, t = f.stem.rsplit("_t", 1)
    r = json.loads(f.read_text().strip().splitlines()[-1])
    tm = json.loads(f.with_suffix(".time").read_text().strip().splitlines()[-1])
    rows[(name, int(t))] = (r["samples_per_s"], r["median_update_s"], tm["cpu_percent"])
print("| impl | threads | median update (s) | samples/s | CPU share | vs rsl_rl |")
print("|---|---|---|---|---|---|")
for (name, t), (sps, med, cpu) in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
    ref = rows.get(("rsl_rl", t))
    ratio = f"{sps / ref[0]:.2f}x" if ref else "-"
    print(f"| {name} | {t} | {med:.3f} | {sps:,.0f} | {cpu} | {ratio} |")
PY
