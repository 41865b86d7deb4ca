"""The precision table: two `nwm eval` reports side by side, each difference beside the reference's interval width.

    python docs/results/precision/compare.py out/eval_fp32/eval.json out/eval_bf16/eval.json > accuracy.md

A difference smaller than the reference's 95% interval is one the evaluation cannot tell from
resampling the same held-out data: the done-when of issue 15.
"""

from __future__ import annotations

import json
import sys


def rows(report: dict):
    """(cell, metric, {"mean", "low", "high"}) for Direct cells, the counterfactual fan and the real mirror test."""
    for name, dataset in report["datasets"].items():
        for cell, values in dataset["cells"].items():
            for metric, value in values["model"].items():
                yield f"{name} {cell}", metric, value
    counterfactual = report["counterfactual"]
    for horizon, fan in counterfactual["fan"].items():
        for metric in ("fan_accuracy", "pair_accuracy"):
            yield f"counterfactual @{horizon}", metric, fan["model"][metric]
    for name, cells in counterfactual["mirror"].items():
        for horizon, cell in cells.items():
            if cell["n"]:
                yield f"{name} mirror @{horizon}", "psnr_gain", cell["psnr_gain"]


def table(reference_path: str, other_path: str) -> str:
    reference, other = (json.load(open(path)) for path in (reference_path, other_path))
    labels = [f"{r['settings']['dtype']}{' compiled' if r['settings'].get('compile') else ''} ({path})"
              for r, path in ((reference, reference_path), (other, other_path))]
    lines = [f"| cell | metric | {labels[0]} | {labels[1]} | difference | reference interval width | inside |",
             "|---|---|---|---|---:|---:|---|"]
    theirs = {(cell, metric): value for cell, metric, value in rows(other)}
    for cell, metric, ours in rows(reference):
        value = theirs[cell, metric]
        width, difference = ours["high"] - ours["low"], value["mean"] - ours["mean"]
        inside = ("yes" if abs(difference) < width else "equal" if difference == 0
                  else "no interval (one episode)" if width == 0 else "NO")
        lines.append(f"| {cell} | {metric} | {_fmt(ours)} | {_fmt(value)} | {difference:+.4f} | {width:.4f} | "
                     f"{inside} |")
    return "\n".join(lines) + "\n"


def _fmt(value: dict) -> str:
    return f"{value['mean']:.4f} [{value['low']:.4f}, {value['high']:.4f}]"


if __name__ == "__main__":
    sys.stdout.write(table(*sys.argv[1:3]))
