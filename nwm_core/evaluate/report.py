"""Summaries of a ModelRun: JSON (everything), a markdown table set, and PNG prediction grids.

Gains are signed so that positive means the model is better than the baseline (lower latent
distance, higher PSNR/SSIM); diagnostics report the error increase a corruption causes
(positive means the model uses that input). Intervals are episode-paired bootstrap 95%.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nwm_core.evaluate.bootstrap import interval
from nwm_core.evaluate.metrics import HIGHER_IS_BETTER
from nwm_core.evaluate.run import CORRUPTIONS, METHODS, ModelRun

METRICS = tuple(HIGHER_IS_BETTER)


def _gain(model: np.ndarray, baseline: np.ndarray, metric: str) -> np.ndarray:
    return model - baseline if HIGHER_IS_BETTER[metric] else baseline - model


def label(mode: str, seconds: float) -> str:
    return f"{mode}@{seconds:g}s"


def summarise(run: ModelRun, avg4_horizons: tuple[float, float]) -> dict:
    datasets: dict[str, dict] = {}
    for (name, mode, h), cell in run.cells.items():
        entry = datasets.setdefault(name, {"cells": {},
                                           "skipped": {f"{s:g}s": v for s, v in run.skipped[name].items()}})
        m = cell.metrics
        entry["cells"][label(mode, h)] = {
            "n": len(cell.episodes), "episodes": len(set(cell.episodes)),
            **{method: {k: interval(m[method][k], cell.episodes) for k in METRICS} for method in METHODS},
            **{f"gain_vs_{b}": {k: interval(_gain(m["model"][k], m[b][k], k), cell.episodes) for k in METRICS}
               for b in ("copy_last", "zero_action")},
        }
    for name, entry in datasets.items():
        entry["diagnostics"] = _diagnostics(run, name)
    labels = sorted({lab for e in datasets.values() for lab in e["cells"]},
                    key=lambda s: (s.split("@")[0], float(s.split("@")[1][:-1])))
    macro = {lab: {method: {k: float(np.mean([e["cells"][lab][method][k]["mean"] for e in datasets.values()
                                              if lab in e["cells"]]))
                            for k in METRICS} for method in METHODS}
                  | {"datasets": sum(lab in e["cells"] for e in datasets.values())}
             for lab in labels}
    avg4_labels = [label(mode, h) for mode in ("direct", "rollout") for h in avg4_horizons]
    avg4 = {name: _avg4(e["cells"], avg4_labels) for name, e in datasets.items()}
    avg4["macro"] = _avg4(macro, avg4_labels, nested=False)
    return {"datasets": datasets, "macro": macro, "avg4": {"cells": avg4_labels, **avg4}}


def _avg4(cells: dict, labels: list[str], nested: bool = True) -> dict | None:
    if not all(lab in cells for lab in labels):
        return None
    def value(lab, method, k):
        return cells[lab][method][k]["mean"] if nested else cells[lab][method][k]

    return {method: {k: float(np.mean([value(lab, method, k) for lab in labels])) for k in METRICS}
            for method in METHODS}


def _diagnostics(run: ModelRun, name: str) -> dict:
    """Per corruption: mean error increase over all Direct samples of the dataset (all horizons pooled)."""
    cells = [c for (n, mode, _), c in run.cells.items() if n == name and mode == "direct"]
    if not cells:
        return {}
    episodes = np.concatenate([c.episodes for c in cells])
    def increase(corruption, k):  # model better than corrupted = error increase
        return np.concatenate([_gain(c.metrics["model"][k], c.metrics[corruption][k], k) for c in cells])

    return {corruption: {k: interval(increase(corruption, k), episodes) for k in METRICS} for corruption in CORRUPTIONS}


def _fmt(d: dict, digits: int = 3, ci: bool = False) -> str:
    text = f"{d['mean']:.{digits}f}"
    return text + (f" [{d['low']:.{digits}f}, {d['high']:.{digits}f}]" if ci else "")


def markdown(summary: dict, title: str) -> str:
    lines = [f"## {title}", "", "Gain = model better than baseline by (latent cos: baseline - model; PSNR dB / SSIM: "
             "model - baseline), episode-paired bootstrap 95% interval.", ""]
    for name, entry in summary["datasets"].items():
        skipped = {h: len(v) for h, v in entry["skipped"].items() if v}
        lines += [f"### {name}", "", f"Trajectories too short, skipped per horizon: {skipped or 'none'}", "",
                  "| cell | n (episodes) | latent cos: model | copy-last | zero-action | gain vs copy-last | "
                  "PSNR: model | copy-last | zero-action | gain vs copy-last | SSIM: model | copy-last |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for lab, c in entry["cells"].items():
            lines.append(f"| {lab} | {c['n']} ({c['episodes']}) | {_fmt(c['model']['latent_cos'])} | "
                         f"{_fmt(c['copy_last']['latent_cos'])} | {_fmt(c['zero_action']['latent_cos'])} | "
                         f"{_fmt(c['gain_vs_copy_last']['latent_cos'], ci=True)} | "
                         f"{_fmt(c['model']['psnr'], 2)} | {_fmt(c['copy_last']['psnr'], 2)} | "
                         f"{_fmt(c['zero_action']['psnr'], 2)} | {_fmt(c['gain_vs_copy_last']['psnr'], 2, ci=True)} | "
                         f"{_fmt(c['model']['ssim'])} | {_fmt(c['copy_last']['ssim'])} |")
        lines.append("")
    lines += ["### Macro average (each dataset equal weight)", "",
              "| cell | datasets | latent cos: model | copy-last | zero-action | "
              "PSNR: model | copy-last | zero-action | SSIM: model | copy-last | zero-action |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for lab, c in summary["macro"].items():
        lines.append(f"| {lab} | {c['datasets']} | " + " | ".join(
            f"{c[method][k]:.{2 if k == 'psnr' else 3}f}" for k in METRICS for method in METHODS) + " |")
    lines += ["", f"### Avg-4 over {', '.join(summary['avg4']['cells'])}", "",
              "| dataset | latent cos: model | copy-last | "
              "zero-action | PSNR: model | copy-last | zero-action | SSIM: model | copy-last | zero-action |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, v in summary["avg4"].items():
        if name != "cells":
            lines.append(f"| {name} | " + (" | ".join(f"{v[method][k]:.{2 if k == 'psnr' else 3}f}"
                                                     for k in METRICS for method in METHODS)
                                           if v else "n/a (a cell is missing)") + " |")
    lines += ["", "### Conditioning diagnostics (Direct, all horizons pooled): "
              "error increase when the input is corrupted", "",
              "| dataset | corruption | latent cos increase | PSNR drop (dB) | SSIM drop |", "|---|---|---|---|---|"]
    for name, entry in summary["datasets"].items():
        for corruption, d in entry["diagnostics"].items():
            lines.append(f"| {name} | {corruption} | {_fmt(d['latent_cos'], 4, True)} | "
                         f"{_fmt(d['psnr'], 2, True)} | {_fmt(d['ssim'], 4, True)} |")
    return "\n".join(lines) + "\n"


def framed(image: np.ndarray) -> np.ndarray:
    """An (H, W, 3) picture with a 2-pixel white border, to tile into grids."""
    return np.pad(image, ((2, 2), (2, 2), (0, 0)), constant_values=255)


def save_grids(run: ModelRun, folder: Path, scale: int = 2) -> list[Path]:
    """One PNG per dataset: rows of history frames | prediction | truth, separated by a white gap."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rows in run.grids.items():
        lines = [np.concatenate([framed(f) for f in history] + [np.full((history.shape[1] + 4, 8, 3), 255, np.uint8),
                                 framed(predicted), framed(truth)], axis=1) for history, predicted, truth in rows]
        image = np.concatenate(lines, axis=0).repeat(scale, 0).repeat(scale, 1)
        header = np.full((24, image.shape[1], 3), 255, np.uint8)
        cv2.putText(header, f"{name}: history | prediction | truth", (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (0, 0, 0), 1)
        path = folder / f"grid_{name}.png"
        cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([header, image]), cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths
