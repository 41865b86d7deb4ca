#!/usr/bin/env bash
# Equal-compute ablations for issue 13: 500 steps x batch 16, 1 thread each, two at a time; then the table.
# Run from the repository root: bash docs/results/ablations/run.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
mkdir -p out/ablations
GS=../shared/data/go_stanford
COMMON="--preset tiny --mixer cached_linear --representation ae --history 2 --batch-size 16 --steps 500 --lr 2e-3 --final-lr 2e-5 --ema-decay 0.99 --threads 1 --bf16 --checkpoint-every 250 --log-every 25 --data synth:100@0@64 --data gnm?:$GS:no1vc_10_1,no1vc_7_0"
run() { name=$1; shift; OMP_NUM_THREADS=1 .venv/bin/nwm train $COMMON --out out/ablations/$name "$@" > out/ablations/$name.log 2>&1; }
run A_baseline --no-mirror &
run D_warp_cf --set anchor=yaw_warp --mirror --focus-horizon 8 --counterfactual-worlds 150 &
wait
run B_cf --mirror --focus-horizon 8 --counterfactual-worlds 150 &
run C_warp --set anchor=yaw_warp --mirror --focus-horizon 8 &
wait
CF="--mirror --focus-horizon 8 --counterfactual-worlds 150"
run E_warp_cf_residual --set anchor=yaw_warp --set prediction=warp_residual $CF
run F_warp_cf2_wide --set anchor=yaw_warp $CF --counterfactual-weight 2 --counterfactual-max-yaw-rate 0.9 &
run G_warp_cf2_wide_residual --set anchor=yaw_warp --set prediction=warp_residual $CF \
    --counterfactual-weight 2 --counterfactual-max-yaw-rate 0.9 &
wait
OMP_NUM_THREADS=1 .venv/bin/nwm action-eval --split tuning --worlds 24 --euler-steps 1 --history 2 \
    --checkpoint out/ablations/A_baseline --checkpoint out/ablations/B_cf --checkpoint out/ablations/C_warp \
    --checkpoint out/ablations/D_warp_cf --checkpoint out/ablations/E_warp_cf_residual \
    --checkpoint out/ablations/F_warp_cf2_wide --checkpoint out/ablations/G_warp_cf2_wide_residual \
    --json docs/results/ablations/ablations.json --markdown docs/results/ablations/ablations.md
OMP_NUM_THREADS=1 .venv/bin/python docs/results/ablations/decompose.py out/ablations/{C_warp,D_warp_cf,E_warp_cf_residual} \
    out/ablations/{F_warp_cf2_wide,G_warp_cf2_wide_residual} > docs/results/ablations/decompose.md
