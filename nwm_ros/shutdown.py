"""SIGINT and SIGTERM for nwm's node processes: stop while the ROS context is still up.

rclpy's own handlers shut every context down the moment a signal arrives: a plan or a prediction in flight
can then no longer publish feedback or send its answer ("publisher is invalid", "Goal state not set,
assuming aborted"), and a follower can no longer publish the zero `cmd_vel` that stops its robot.
`run_node` therefore starts rclpy without them (`SignalHandlerOptions.NO`) and uses `stop_signals`: the
first SIGINT or SIGTERM raises KeyboardInterrupt in the main thread (which only waits for the spinning
thread), the node answers what is in flight, and only then does the context go down. Further signals are
ignored while that runs; it is bounded by `executor.SHUTDOWN_WAIT_S`.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def end_process(code: int) -> int:
    """`code`, for a process's main to return; while a background compile still runs
    (`nwm_core.serving.compiled.BackgroundCompile`) the process ends here at once with it instead: inductor
    cannot be interrupted, and ending the interpreter under it aborts the process ("terminate called without
    an active exception", exit 134). Call it last, when everything is answered and torn down, and only from a
    process's entry point (a console script, `__main__`), never from code that goes on."""
    from nwm_core.serving.compiled import BackgroundCompile

    if BackgroundCompile.running():
        print("nwm: a background compile is still running; the process ends without waiting for it", file=sys.stderr)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def ignore_stop_signals() -> None:
    """From here on a SIGINT or SIGTERM does nothing (the shutdown already under way finishes)."""
    for number in SIGNALS:
        signal.signal(number, signal.SIG_IGN)


def _interrupt(number: int, frame) -> None:
    ignore_stop_signals()
    raise KeyboardInterrupt(signal.Signals(number).name)


@contextmanager
def stop_signals() -> Iterator[None]:
    """Within the block, the first SIGINT or SIGTERM raises KeyboardInterrupt in the main thread."""
    previous = {number: signal.signal(number, _interrupt) for number in SIGNALS}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
