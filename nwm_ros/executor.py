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
import time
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
from rclpy.signals import SignalHandlerOptions

from nwm_core.serving.memory import retain_freed_memory
from nwm_ros.shutdown import ignore_stop_signals, stop_signals

DRAIN_POLL_S = 0.02  # how often `drain` looks at the tasks while the spinning thread works through them
QUEUED_WAIT_S = 0.05  # how long the spin thread waits for a queued handler to start before looking again
SHUTDOWN_WAIT_S = 10.0  # how long SIGINT / SIGTERM waits for running callbacks, once `interrupt` has told them to end


class ServingExecutor(MultiThreadedExecutor):
    def __init__(self, num_threads: int = 4, *, context=None):
        super().__init__(num_threads=num_threads, context=context)
        self._queued: set = set()  # handlers submitted to the pool that no pool thread has started
        self._queued_changed = threading.Condition()
        self._running: set[concurrent.futures.Future] = set()  # pool work not yet finished

    def drain(self, timeout_sec: float) -> bool:
        """Keep spinning (on another thread) until no callback runs and no task waits, at most `timeout_sec`.

        What a callback leaves behind runs as a task of its own: a plan's result reaches its client from a
        task that the plan's end creates. So at SIGINT the executor drains before it shuts down."""
        deadline = time.monotonic() + timeout_sec
        while time.monotonic() < deadline:
            with self._tasks_lock:
                waiting = any(not task.done() for task, _, _ in self._tasks)
            running = [f for f in list(self._running) if not f.done()]
            if not waiting and not running:
                return True
            concurrent.futures.wait(running or [concurrent.futures.Future()], timeout=DRAIN_POLL_S)
        return False

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop taking callbacks, wait up to `timeout_sec` (None: forever) for the running ones, then clean up.

        The wait comes before rclpy's clean-up: a callback that finishes (a plan answering at SIGINT) creates
        tasks through the executor's guard condition, which the clean-up destroys."""
        with self._shutdown_lock:  # what rclpy's shutdown does first: spin() ends at its next look
            if not self._is_shutdown:
                self._is_shutdown = True
                self._guard.trigger()
        pending = [f for f in list(self._running) if not f.done()]
        timeout = None if timeout_sec is None or timeout_sec < 0 else timeout_sec
        finished = not concurrent.futures.wait(pending, timeout=timeout).not_done
        return super().shutdown(timeout_sec) and finished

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
    """The one `main` of every nwm node: init, spin on a ServingExecutor until SIGINT or SIGTERM, tear down in order.

    `start` runs before spinning (the lifecycle bring-up); False ends with exit code 1. The executor spins on a
    thread of its own while the main thread waits for a signal (`nwm_ros.shutdown`). Then, with the context still
    up, `interrupt` tells long callbacks to end and answer, the executor drains (their answers go out), shuts
    down, and the node and the context go down in that order. The process keeps freed memory for reuse
    (`serving.memory`): requests then stop page-faulting their temporaries in.
    """
    retain_freed_memory()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    executor, node, spinner, failures, spun = ServingExecutor(), None, None, [], threading.Event()

    def spin() -> None:
        try:
            executor.spin()
        except BaseException as error:  # raised again in the main thread, after the teardown
            failures.append(error)
        finally:
            spun.set()

    with stop_signals():
        try:
            node = make_node()
            executor.add_node(node)
            if not start(node):
                return 1
            spinner = threading.Thread(target=spin, name="nwm-spin", daemon=True)
            spinner.start()
            # until a signal raises KeyboardInterrupt here, or spinning ends by itself (not join(): Python 3.11
            # marks a thread stopped when a signal interrupts joining it)
            spun.wait()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            ignore_stop_signals()
            if node is not None:
                interrupt(node)
            if spinner is not None and spinner.is_alive():
                executor.drain(SHUTDOWN_WAIT_S)  # the answers to what was in flight go out
            executor.shutdown(timeout_sec=SHUTDOWN_WAIT_S)
            if spinner is not None:
                spinner.join(SHUTDOWN_WAIT_S)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    if failures:
        raise failures[0]
    return 0
