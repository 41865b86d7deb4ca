#!/bin/bash
# `nwm bench node` side by side: the tree as issue 40 was filed (BASE: git worktree add --detach ../wt_base40 0f9382e,
# then `make setup` there) and this checkout (MAIN), alternating runs, each tree in its own process with its own
# node defaults (as filed: eager; main: compiled in the background, activation waiting for the planner's counts).
set -e
BASE=${BASE:-../wt_base40}; MAIN=${MAIN:-$PWD}
OUT=${1:-/tmp/bench_node}
mkdir -p "$OUT"
for round in 1 2; do
  (cd "$BASE" && PYTHONPATH="$BASE" .venv/bin/python "$MAIN"/nwm_ros/bench_node.py --label "as filed" \
     --json "$OUT"/base_$round.json > "$OUT"/base_$round.txt 2>&1)
  (cd "$MAIN" && .venv/bin/nwm bench node --label main $([ $round = 1 ] && echo --during-compile) \
     --json "$OUT"/main_$round.json > "$OUT"/main_$round.txt 2>&1)
done
"$MAIN"/.venv/bin/python - "$OUT" <<'PY'
import json, sys
import numpy as np
out = sys.argv[1]
runs = {tree: [json.load(open(f"{out}/{tree}_{r}.json")) for r in (1, 2)] for tree in ("base", "main")}
print("| request | as filed, median ms | main, median ms | speed-up |\n|---|---|---|---|")
for name in runs["main"][0]["steady"]:
    base = np.median([r["steady"][name]["round_trip"]["median"] for r in runs["base"]])
    main = np.median([r["steady"][name]["round_trip"]["median"] for r in runs["main"]])
    print(f"| {name} | {base:.0f} | {main:.0f} | {base / main:.2f}x |")
for tree, label in (("base", "as filed"), ("main", "main")):
    firsts = [f"{name} {r['first_over_steady'][name]:.2f}x" for r in runs[tree] for name in r["first_over_steady"]]
    print(f"first after activation over steady, {label}: {', '.join(firsts)}")
during = runs["main"][0].get("during_compile")
if during:
    print(f"predict 8 + frames during the background compile: {during['ratio_of_medians']:.2f}x its eager time "
          f"({len(during['during_compile_ms'])} calls)")
PY
