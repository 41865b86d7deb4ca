#!/usr/bin/env bash
# Issue 15's "5x the float32 path of the code as filed", side by side: the tree at 4bb2409 (float32, the only
# dtype it had) and this one (bfloat16 eager and compiled), alternating, ROUNDS rounds of 15 repeats each.
#   git worktree add /tmp/filed 4bb2409 && bash docs/bench/against_filing.sh > docs/bench/against_filing.jsonl
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
filed=${FILED:-/tmp/filed}
python=${PYTHON:-$here/.venv/bin/python}
for round in $(seq "${ROUNDS:-3}"); do
  (cd "$filed" && PYTHONPATH="$filed" "$python" "$here/docs/bench/against_filing.py" --variant float32)
  for variant in bfloat16 "bfloat16 compiled"; do
    (cd "$here" && PYTHONPATH="$here" "$python" docs/bench/against_filing.py --variant "$variant")
  done
done
