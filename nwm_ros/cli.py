"""The `nwm` command: the core library's subcommands plus the ROS-side ones (bag tools, demo,
the simulator, navigation, and the ROS benchmarks under `nwm bench`).

`nwm_core.cli` stays free of ROS; this module passes it a larger command table (its own tables
are left as they are) and is what the `nwm` console script runs.
"""

from __future__ import annotations

import sys

from nwm_core.cli import COMMANDS as CORE_COMMANDS
from nwm_core.cli import main as core_main
from nwm_ros.shutdown import end_process

COMMANDS: dict[str, tuple[str, str]] = {
    **CORE_COMMANDS,
    "bench": ("nwm_ros.bench_cli", CORE_COMMANDS["bench"][1]),
    "bag": ("nwm_ros.bag_cli", "convert, replay, or run the model over recordings"),
    "demo": ("nwm_ros.demo", "replay the sample bag into nwm_node, predict candidates, plan; write pictures"),
    "sim": ("nwm_ros.sim", "nwm_sim: a robot in a synthetic world (camera, odom, cmd_vel, ~/path, goal image)"),
    "route": ("nwm_ros.route_cli", "teach a route: record one live (nwm_route_recorder) or from a bag"),
    "navigate": ("nwm_ros.navigate", "nwm_node + nwm_sim + nwm_follower in one process: drive to a goal image"),
}


def run(argv: list[str] | None = None) -> int:
    """The `nwm` command in this process (tests, scripts): its exit code."""
    return core_main(argv, COMMANDS)


def main(argv: list[str] | None = None) -> int:
    """The `nwm` console script: `run`, then `end_process`, since the demo's or a bench's node may still be
    compiling. The process may end inside it: call `run` from code that goes on."""
    return end_process(run(argv))


if __name__ == "__main__":
    sys.exit(main())
