"""A MultiThreadedExecutor that hands each ready callback to its thread pool once.

rclpy 7.1.6 (Jazzy, the version pinned here) keeps every handler in its task list until it
finishes, and re-yields a handler that waits in the pool queue but has not started yet. The
spin thread then re-submits it in a tight loop that holds the GIL, the pool threads starve,
and a subscription gets about 30-50 callbacks/s instead of hundreds (ros2/rclpy#1452, fixed
upstream by #1547 after this release). The node lost most camera frames to it: a best-effort
queue of 5 overflows long before the executor comes back.

`ServingExecutor` submits a handler once and, when it is yielded again while still queued,
waits for a pool thread to start it instead. Its `shutdown` also waits for the callbacks still
running in the pool, as rclpy documents but 7.1.6 skips (its wait sits behind the flag it has just
set): destroying a node under a running callback aborted the process at exit. Everything else is
rclpy's own executor.
"""

from __future__ import annotations

import concurrent.futures
import threading
from typing import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    MultiThreadedExecutor,
    ShutdownException,
    TimeoutException,
)

from nwm_core.serving.memory import retain_freed_memory

QUEUED_WAIT_S = 0.05  # how long the spin thread waits for a queued handler to start before looking again
SHUTDOWN_WAIT_S = 10.0  # how long Ctrl-C waits for running callbacks, once `interrupt` has told them to end


class ServingExecutor(MultiThreadedExecutor):
    def __init__(self, num_threads: int = 4, *, context=None):
        super().__init__(num_threads=num_threads, context=context)
        self._queued: set = set()  # handlers submitted to the pool that no pool thread has started
        self._queued_changed = threading.Condition()
        self._running: set[concurrent.futures.Future] = set()  # pool work not yet finished

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop taking callbacks, then wait up to `timeout_sec` (None: forever) for the running ones."""
        stopped = super().shutdown(timeout_sec)
        pending = [f for f in list(self._running) if not f.done()]
        timeout = None if timeout_sec is None or timeout_sec < 0 else timeout_sec
        return stopped and not concurrent.futures.wait(pending, timeout=timeout).not_done

    def _start(self, handler) -> None:
        with self._queued_changed:
            self._queued.discard(handler)
            self._queued_changed.notify_all()
        handler()

    def _spin_once_impl(self, timeout_sec=None, wait_condition=lambda: False) -> None:
        try:
            handler, _, _ = self.wait_for_ready_callbacks(timeout_sec, None, wait_condition)
        except (ExternalShutdownException, ShutdownException, TimeoutException, ConditionReachedException):
            return
        except RCLError:
            if self.context.ok():
                raise
            return  # Ctrl-C shut the context down between spin's check of it and this wait: spin now ends
        with self._queued_changed:
            if handler in self._queued:
                self._queued_changed.wait_for(lambda: handler not in self._queued, timeout=QUEUED_WAIT_S)
                return
            self._queued.add(handler)
        work = self._executor.submit(self._start, handler)
        self._running.add(work)
        work.add_done_callback(self._running.discard)
        self._futures.append(handler)
        for future in self._futures[:]:
            if future.done():
                self._futures.remove(future)
                future.result()  # raise what a callback raised, as rclpy does


def run_node(make_node: Callable[[], object], args: list[str] | None = None,
             start: Callable[[object], bool] = lambda node: True,
             interrupt: Callable[[object], None] = lambda node: None) -> int:
    """The one `main` of every nwm node: init, spin on a ServingExecutor until Ctrl-C, tear down in order.

    `start` runs before spinning (the lifecycle bring-up); False ends with exit code 1. On Ctrl-C,
    `interrupt` tells long callbacks to end, and the node is destroyed only once they have. The process keeps
    freed memory for reuse (`serving.memory`): requests then stop page-faulting their temporaries in.
    """
    retain_freed_memory()
    rclpy.init(args=args)
    executor, node = ServingExecutor(), None
    try:
        node = make_node()
        executor.add_node(node)
        if not start(node):
            return 1
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:  # however spinning ended: rclpy's own SIGINT handler may end it with no exception
            interrupt(node)
        executor.shutdown(timeout_sec=SHUTDOWN_WAIT_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
