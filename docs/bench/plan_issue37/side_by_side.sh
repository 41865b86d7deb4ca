#!/bin/bash
# BASE: a worktree of the tree as issue 37 was filed (git worktree add --detach ../wt_base 0f9382e); MAIN: this checkout.
BASE=${BASE:-../wt_base}; MAIN=${MAIN:-$PWD}
# Side by side: the tree as issue 37 was filed ("$BASE") and main, alternating rounds, one thread each.
set -e
OUT=${1:-/tmp/bench_plan}
mkdir -p $OUT
for round in 1 2 3; do
  (cd "$BASE" && OMP_NUM_THREADS=1 PYTHONPATH="$BASE" "$MAIN"/.venv/bin/python -m nwm_core.cli bench plan --checkpoint nwm_core/weights/world_model.safetensors --modes direct --euler-steps 1 --dtype float32 --json $OUT/base_$round.json > $OUT/base_$round.txt)
  (cd "$MAIN" && OMP_NUM_THREADS=1 .venv/bin/nwm bench plan --checkpoint nwm_core/weights/world_model.safetensors --modes direct --euler-steps 1 --dtype float32 --goal-scores cosine learned --scan off on --json $OUT/new_$round.json > $OUT/new_$round.txt)
done
"$MAIN"/.venv/bin/python - $OUT <<'PY'
import json, sys, numpy as np
out = sys.argv[1]
base = [json.load(open(f"{out}/base_{r}.json"))["results"][0]["total_s"] for r in (1, 2, 3)]
new = {}
for r in (1, 2, 3):
    for row in json.load(open(f"{out}/new_{r}.json"))["results"]:
        new.setdefault((row["goal_score"], row["scan"]), []).append(row["total_s"])
print(f"as filed: median {np.median(base):.3f} s  {base}")
for k, v in new.items():
    print(f"main {k}: median {np.median(v):.3f} s, ratio to as filed {np.median(v) / np.median(base):.2f}  {v}")
PY
