"""Loss curves of the float32 and bfloat16-autocast runs of run.sh, and their speed: plot.png + summary.md.

    python docs/results/bf16_training/plot.py docs/results/bf16_training
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

RUNS = ("float32", "bfloat16")


def read(path: Path) -> dict[str, np.ndarray]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "loss" in r]
    return {k: np.array([r[k] for r in rows], dtype=float) for k in ("step", "loss", "seconds")}


def main(folder: Path) -> None:
    logs = {name: read(folder / f"{name}.train.jsonl") for name in RUNS}
    fig, (curves, gap) = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, log in logs.items():
        curves.plot(log["step"], log["loss"], label=name, lw=1.2)
    curves.set(xlabel="step", ylabel="flow-matching loss (logged every 10 steps)",
               title="equal steps, same batches and noise")
    curves.legend()
    steps = np.intersect1d(logs["float32"]["step"], logs["bfloat16"]["step"])
    loss = {name: log["loss"][np.isin(log["step"], steps)] for name, log in logs.items()}
    gap.plot(steps, loss["bfloat16"] - loss["float32"], color="k", lw=1)
    gap.axhline(0, color="grey", lw=0.5)
    gap.set(xlabel="step", ylabel="loss: bfloat16 - float32", title="difference")
    fig.tight_layout()
    fig.savefig(folder / "plot.png", dpi=110)
    last = steps[-1]
    seconds = {name: float(log["seconds"][log["step"] == last][0]) for name, log in logs.items()}
    tail = steps >= steps[-1] * 0.75
    lines = [f"Equal-step runs of `run.sh` ({int(last)} steps each, both at once on one thread each).", "",
             "| run | mean loss, last quarter | wall s to step %d | s / step |" % last, "|---|---:|---:|---:|"]
    for name in RUNS:
        lines.append(f"| {name} | {loss[name][tail].mean():.4f} | {seconds[name]:.0f} | {seconds[name] / last:.2f} |")
    diff = loss["bfloat16"] - loss["float32"]
    lines += ["", f"Loss difference bfloat16 - float32 over the last quarter: mean {diff[tail].mean():+.4f}, "
              f"max |.| {np.abs(diff[tail]).max():.4f}; speed-up {seconds['float32'] / seconds['bfloat16']:.2f}x."]
    (folder / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
