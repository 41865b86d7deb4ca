"""`nwm bench <name>`: each benchmark module exposes `add_arguments(parser)` and `run(args) -> int`."""

from __future__ import annotations

import importlib
from collections.abc import Mapping

# name -> (module, one-line help). nwm_ros.bench_cli adds the ROS benchmarks in a table of its own.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "plan": ("nwm_core.bench.plan", "time one CEM planning call per mode: cache build, sampling, scoring"),
    "serving": ("nwm_core.bench.serving", "the node's predict and plan requests, float32 vs bfloat16 side by side"),
    "velocity": ("nwm_core.bench.velocity",
        "cached vs uncached velocity per mixer x history: build, call, speed-up, cache MB"),
    "scaling": ("nwm_core.bench.scaling",
        "the paper's repeated-query table: latency, memory, GFLOP/s per mixer x frames"),
}


def add_arguments(parser, benchmarks: Mapping[str, tuple[str, str]] = BENCHMARKS) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, (module_name, help_text) in benchmarks.items():
        module = importlib.import_module(module_name)
        bench = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(bench)
        bench.set_defaults(_bench=module.run)


def run(args) -> int:
    return args._bench(args)
