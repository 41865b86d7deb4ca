"""`nwm bench <name>`: each benchmark module exposes `add_arguments(parser)` and `run(args) -> int`."""

from __future__ import annotations

import importlib

# name -> (module, one-line help). Later benchmarks add their line here.
BENCHMARKS: dict[str, tuple[str, str]] = {
    "plan": ("nwm_core.bench.plan", "time one CEM planning call per mode: cache build, sampling, scoring"),
    "scaling": ("nwm_core.bench.scaling", "the paper's repeated-query table: latency, memory, GFLOP/s per mixer x frames"),
}


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, (module_name, help_text) in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        bench = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(bench)
        bench.set_defaults(_bench=module.run)


def run(args) -> int:
    return args._bench(args)
