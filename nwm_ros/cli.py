"""The `nwm` command: the core library's subcommands plus the ROS-side ones (bag tools, demo,
the executor benchmark).

`nwm_core.cli` stays free of ROS; this module adds the commands that need nwm_ros, and is
what the `nwm` console script runs.
"""

from __future__ import annotations

import sys

from nwm_core.bench.cli import BENCHMARKS
from nwm_core.cli import COMMANDS, main as core_main

COMMANDS.update({
    "bag": ("nwm_ros.bag_cli", "convert, replay, or run the model over recordings"),
    "demo": ("nwm_ros.demo", "replay the sample bag into nwm_node, predict candidates, plan; write pictures"),
    "sim": ("nwm_ros.sim", "nwm_sim: a robot in a synthetic world (camera, odom, cmd_vel, ~/path, goal image)"),
    "navigate": ("nwm_ros.navigate", "nwm_node + nwm_sim + nwm_follower in one process: drive to a goal image"),
})
BENCHMARKS["executor"] = ("nwm_ros.bench_executor", "messages an executor delivers at a fixed rate: stock rclpy vs ServingExecutor")
BENCHMARKS["score-paths"] = ("nwm_ros.bench_score_paths", "latency of nwm_node's ~/score_paths per candidate path")


def main(argv: list[str] | None = None) -> int:
    return core_main(argv)


if __name__ == "__main__":
    sys.exit(main())
