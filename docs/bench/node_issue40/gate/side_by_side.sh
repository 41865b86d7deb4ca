#!/bin/bash
# A predict of 8 during the node's background compile, side by side: the tree before the request gate (BEFORE:
# git worktree add --detach ../wt_pregate 0e39076; it runs on this checkout's .venv) and this checkout (MAIN),
# alternating, each in its own process. Writes OUT/{pre,gate}_{1,2}.json.
set -e
BEFORE=${BEFORE:-../wt_pregate}; MAIN=${MAIN:-$PWD}
OUT=${1:-/tmp/bench_gate}
mkdir -p "$OUT"
for round in 1 2; do
  (cd "$BEFORE" && PYTHONPATH="$BEFORE" "$MAIN"/.venv/bin/python "$MAIN"/nwm_ros/bench_node.py --label "before the gate" \
     --during-compile --counts 8 --rounds 7 --json "$OUT"/pre_$round.json > "$OUT"/pre_$round.txt 2>&1)
  (cd "$MAIN" && .venv/bin/nwm bench node --label gate --during-compile --counts 8 --rounds 7 \
     --json "$OUT"/gate_$round.json > "$OUT"/gate_$round.txt 2>&1)
done
for f in "$OUT"/{pre,gate}_{1,2}.json; do
  "$MAIN"/.venv/bin/python -c "import json, sys; d = json.load(open(sys.argv[1]))['during_compile']; \
print(sys.argv[1], f\"during the compile {d['ratio_of_medians']:.2f}x eager\")" "$f"
done
