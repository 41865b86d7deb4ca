"""`nwm bench <name>` with the ROS benchmarks beside the core ones (`nwm_core.bench.cli`)."""

from __future__ import annotations

from nwm_core.bench.cli import BENCHMARKS as CORE_BENCHMARKS
from nwm_core.bench.cli import add_arguments as add_core_arguments
from nwm_core.bench.cli import run

BENCHMARKS: dict[str, tuple[str, str]] = {
    **CORE_BENCHMARKS,
    "executor": ("nwm_ros.bench_executor",
        "messages an executor delivers at a fixed rate: stock rclpy vs ServingExecutor"),
    "score-paths": ("nwm_ros.bench_score_paths", "latency of nwm_node's ~/score_paths per candidate path"),
    "node": ("nwm_ros.bench_node", "round trips a ROS client sees (predict, score_paths, plan), split into parts"),
}

__all__ = ["BENCHMARKS", "add_arguments", "run"]


def add_arguments(parser) -> None:
    add_core_arguments(parser, BENCHMARKS)
