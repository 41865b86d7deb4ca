"""The `nwm` command: one entry point, one module per subcommand.

Each subcommand module exposes `add_arguments(parser)` and `run(args) -> int`, so the code a
command drives and its flags live side by side; this file only lists them and imports just
the one being run. An `NwmError`
becomes one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Mapping

from nwm_core.errors import NwmError

# name -> (module, one-line help). nwm_ros.cli passes a larger table of its own; this one stays ROS-free.
COMMANDS: dict[str, tuple[str, str]] = {
    "data": ("nwm_core.train.data_cli", "dataset tools: synthesise trajectories"),
    "train-ae": ("nwm_core.train.ae", "train the built-in `ae` autoencoder representation"),
    "train": ("nwm_core.train.cli", "train a world model (flow matching; recipes, resume, DDP under torchrun)"),
    "train-distance": ("nwm_core.train.distance",
        "train the learned goal distance (CEM's goal_score 'learned', arrival) on synthetic view/goal pairs"),
    "eval": ("nwm_core.evaluate.cli", "evaluate a world model: Direct/Rollout@h, baselines, diagnostics"),
    "action-eval": ("nwm_core.evaluate.action_eval",
        "counterfactual action accuracy of checkpoints side by side (ablations)"),
    "real-eval": ("nwm_core.evaluate.real_eval",
        "every real episode in episode-disjoint folds: mirror test, Direct vs copy-last, CEM vs constant velocity"),
    "plan-eval": ("nwm_core.evaluate.plan",
        "CEM toward real goal frames 2 s ahead: ATE/RPE vs random and constant-velocity baselines"),
    "nav-eval": ("nwm_core.evaluate.navigation",
        "closed-loop navigation to goal images in held-out worlds: success, SPL vs baselines"),
    "score-eval": ("nwm_core.evaluate.goal_score",
        "does a goal score fall with the distance to go? cosine vs learned, held-out worlds and real episodes"),
    "tune-serving": ("nwm_core.evaluate.serving",
        "choose a checkpoint's serving settings (Euler steps, history, unseen columns) on tuning worlds"),
    "route-eval": ("nwm_core.evaluate.route_localisation",
        "teach each real trajectory as a route, localise its frames between nodes: learned / cosine, global / tracker"),
    "probe": ("nwm_core.evaluate.probe", "frozen linear SE(2) motion probe: R² of (dx, dy, dtheta) from latent pairs"),
    "bench": ("nwm_core.bench.cli", "cost benchmarks: `nwm bench plan` times a CEM planning call per mode"),
}


def build_parser(argv: list[str], commands: Mapping[str, tuple[str, str]] = COMMANDS) -> argparse.ArgumentParser:
    """Every command is listed, but only the one being run is imported (keeps `nwm --help` instant)."""
    parser = argparse.ArgumentParser(prog="nwm", description="nwm: a navigation world model")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((word for word in argv if not word.startswith("-")), None)
    for name, (module_name, help_text) in commands.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(command)
            command.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None, commands: Mapping[str, tuple[str, str]] = COMMANDS) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv, commands)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args._run(args) or 0)
    except NwmError as error:
        print(f"nwm {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"nwm {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
