"""`nwm eval`: evaluate one or more world-model checkpoints and write JSON, markdown and PNG grids.

    nwm eval                                    # the embedded default on held-out synthetic + go_stanford + Go2
    nwm eval --checkpoint a --checkpoint b --out docs/results/mixers   # side by side, with serving cost
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from nwm_core.data.splits import eval_sources
from nwm_core.evaluate.cost import serving_cost
from nwm_core.evaluate.counterfactual import TEST_START_HISTORY, TEST_WORLDS, counterfactual, counterfactual_markdown
from nwm_core.evaluate.protocol import load_eval_sets
from nwm_core.evaluate.report import label, markdown, save_grids, summarise
from nwm_core.evaluate.run import evaluate_model
from nwm_core.model.precision import CHOICES
from nwm_core.serving.compiled import CompiledQueries
from nwm_core.trained_model import describe, load_trained_model

DEFAULT_DATA = eval_sources()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", action="append",
                        help="world-model checkpoint, repeatable (default: the embedded one)")
    parser.add_argument("--data", action="append",
                        help=f"data source spec as for `nwm train`, repeatable (default: {' '.join(DEFAULT_DATA)})")
    parser.add_argument("--horizons", type=float, nargs="+", default=[1, 2, 4, 8, 16], help="seconds")
    parser.add_argument("--avg4", type=float, nargs=2, default=[1, 4], help="the two horizons of Avg-4")
    parser.add_argument("--modes", nargs="+", choices=("direct", "rollout"), default=["direct", "rollout"])
    parser.add_argument("--samples", type=int, default=64, help="anchors per dataset and horizon")
    parser.add_argument("--euler-steps", type=int, help="default: the checkpoint's serving value")
    parser.add_argument("--history", type=int, help="history frames (default: the checkpoint's serving value)")
    parser.add_argument("--hide-unseen", action=argparse.BooleanOptionalAction, default=None,
                        help="newly seen columns at the latents' mean (default: the checkpoint's serving value)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--dtype", default="auto", choices=CHOICES,
                        help="model precision: auto = bfloat16 where the hardware runs it natively (as nwm_node)")
    parser.add_argument("--compile", action="store_true",
                        help="run the cached queries through the compiled path (`serving.compiled`, as the node's "
                        "compile_candidates does), compiling each query shape when it first comes")
    parser.add_argument("--grid-rows", type=int, default=4)
    parser.add_argument("--counterfactual-worlds", type=int, default=TEST_WORLDS,
                        help="held-out synthetic worlds for the action fan, starts drawn for "
                        f"{TEST_START_HISTORY} history frames whatever the model serves; "
                        "the real mirror test runs beside it (0: neither)")
    parser.add_argument("--out", type=Path, default=Path("docs/results/default"), help="output folder")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    results, sets, representation_name = {}, None, None
    for checkpoint in args.checkpoint or [None]:
        trained = load_trained_model(checkpoint).in_dtype(args.dtype)
        if args.compile:
            trained.model.compiled_queries = CompiledQueries(trained.model, on_demand=True)
        if sets is None or trained.representation_name != representation_name:
            sets, representation_name = (load_eval_sets(list(args.data or DEFAULT_DATA), trained.representation),
                                         trained.representation_name)
        euler = args.euler_steps or trained.serving["euler_steps"]
        history = args.history or trained.serving["history_frames"]
        hide = trained.serving["hide_unseen"] if args.hide_unseen is None else args.hide_unseen
        name = trained.model.cfg.mixer
        shown = f"{euler} Euler steps, history {history}" + (", unseen columns hidden" if hide else "")
        compiled = ", compiled" if args.compile else ""
        print(f"evaluating {describe(trained)}: {shown}, {trained.model.dtype}{compiled}", flush=True)
        model_run = evaluate_model(trained, sets, args.horizons, args.samples, euler, history, tuple(args.modes),
                                   args.seed, args.grid_rows, hide)
        summary = summarise(model_run, tuple(args.avg4))
        summary["model"] = {"checkpoint": trained.source, "describe": describe(trained), "serving": trained.serving,
                            "euler_steps": euler, "history": history, "hide_unseen": hide,
                            "cost": serving_cost(trained.model, euler_steps=euler),
                            "training": {k: trained.training.get(k)
                                         for k in ("recipe", "step", "wall_seconds", "final_loss")}}
        summary["settings"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                               if not k.startswith("_") and k != "command"}
        folder = args.out / name if len(args.checkpoint or []) > 1 else args.out
        folder.mkdir(parents=True, exist_ok=True)
        text = markdown(summary, f"{describe(trained)}; {shown}")
        if args.counterfactual_worlds:
            real = [s for s in sets if s.name != "synthetic"]
            summary["counterfactual"] = counterfactual(trained, real, args.counterfactual_worlds, euler, history,
                                                       args.seed, args.samples, folder, hide_unseen=hide)
            text += "\n" + counterfactual_markdown(summary["counterfactual"])
        if args.compile:  # how many query shapes ran compiled, and what compiling them cost
            seconds = trained.model.compiled_queries.seconds.values()
            summary["model"]["compiled"] = {"shapes": len(seconds), "compile_seconds": round(sum(seconds), 1)}
            text += (f"\nCompiled query path: {len(seconds)} query shapes, compiled as they came "
                     f"in {sum(seconds):.0f} s in all.\n")
        (folder / "eval.json").write_text(json.dumps(summary, indent=1) + "\n")
        (folder / "eval.md").write_text(text)
        save_grids(model_run, folder)
        results[name] = summary
        print((folder / "eval.md").read_text())
    if len(results) > 1:
        (args.out / "comparison.md").write_text(comparison(results, args))
        print((args.out / "comparison.md").read_text())
    return 0


def comparison(results: dict, args) -> str:
    """The mixers side by side: macro quality at each cell, Avg-4, and serving cost."""
    cells = [label(mode, h) for mode in args.modes for h in args.horizons]
    lines = ["| mixer | params | train steps | " + " | ".join(f"{c} cos / PSNR" for c in cells)
             + " | Avg-4 cos / PSNR | query ms H=8 | query ms H=32 | cache KiB H=8 / H=32 |",
             "|---" * (len(cells) + 7) + "|"]
    for name, s in results.items():
        cost, avg4 = s["model"]["cost"], s["avg4"]["macro"]
        quality = [f"{s['macro'][c]['model']['latent_cos']:.3f} / {s['macro'][c]['model']['psnr']:.2f}"
                   if c in s["macro"] else "n/a" for c in cells]
        avg = f"{avg4['model']['latent_cos']:.3f} / {avg4['model']['psnr']:.2f}" if avg4 else "n/a"
        lines.append(f"| {name} | {cost['params'] / 1e6:.2f}M | {s['model']['training']['step']} | "
                     + " | ".join(quality)
                     + f" | {avg} | "
                     f"{cost['H8']['query_ms_32_candidates']} | {cost['H32']['query_ms_32_candidates']} | "
                     f"{cost['H8']['cache_kib']} / {cost['H32']['cache_kib']} |")
    settings = (f"Euler steps {args.euler_steps or 'from each serving default'}, "
                f"history {args.history or 'from each serving default'}")
    return (f"Macro average over datasets (model); {settings}; {args.samples} anchors per dataset and cell. Query: 32 "
            f"candidates x 1 step over a built cache.\n\n" + "\n".join(lines) + "\n")
