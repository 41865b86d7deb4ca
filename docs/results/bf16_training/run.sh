#!/usr/bin/env bash
# bfloat16 autocast vs float32 training at equal steps (issue 15): the same seed, data, batches and noise,
# 400 steps x batch 16 of the default recipe's tiny model, both runs at once on one thread each so they
# share the machine's load; then the loss curves. Run from the repository root:
#   bash docs/results/bf16_training/run.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
mkdir -p out/bf16_training
COMMON="--preset tiny --mixer cached_linear --representation ae --set anchor=yaw_warp --history 2 --mirror
        --focus-horizon 8 --batch-size 16 --steps 400 --lr 2e-3 --final-lr 2e-5 --ema-decay 0.99 --threads 1
        --checkpoint-every 400 --log-every 10 --data synth:100@0@64"
run() { name=$1; shift; OMP_NUM_THREADS=1 .venv/bin/nwm train $COMMON --out out/bf16_training/$name "$@" \
        > out/bf16_training/$name.log 2>&1; }
run float32 --no-bf16 &
run bfloat16 --bf16 &
wait
cp out/bf16_training/float32.train.jsonl out/bf16_training/bfloat16.train.jsonl docs/results/bf16_training/
.venv/bin/python docs/results/bf16_training/plot.py docs/results/bf16_training
