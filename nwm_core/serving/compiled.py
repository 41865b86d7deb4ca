"""The query path compiled by inductor, for the request shapes a serving process warms it on.

Eager, about half of a bfloat16 query is not matmul: LayerNorms, adaLN's multiply-adds, residual
adds and the window layouts, each a pass over 30720 tokens at 120 candidates. Inductor fuses them
into the kernels around them, and with `freezing` it treats the serving copy's weights as
constants and prepacks them for oneDNN. Compiling costs seconds per query shape, so it is paid
once, at start-up (`Predictor.compile_queries`) or on a background thread while requests are served
(`BackgroundCompile`): a query whose shapes were warmed runs the compiled code and any other runs
eagerly, and no request ever waits for a compile. Freezing copies the weights in, so only a private
serving copy, which nothing trains, is compiled.

A background compile also steps aside while a request runs (`RequestGate`): CPython hands the GIL to a
waiting thread only every `sys.getswitchinterval()` (5 ms), and an eager torch op releases it while it
runs, so a request competing with a compile thread in pure Python (dynamo's tracing, inductor's code
generation) waits up to 5 ms after each of its hundreds of ops: 19-21x slower, measured (docs/bench.md).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import torch
from torch._inductor import config as inductor_config

from nwm_core.cache import tree_tensors


def signature(*tensors) -> tuple:
    """What a compiled graph is specialised on: every input tensor's shape, strides and dtype."""
    return tuple((tuple(t.shape), t.stride(), t.dtype) for tree in tensors for t in tree_tensors(tree))


class CompiledQueries:
    """`WorldModel._forward` for cached queries: compiled for the warmed signatures, eager for the rest.

    `on_demand` compiles every new signature as it comes instead (`nwm eval --compile`): right for an
    evaluation of what the compiled path predicts, wrong for a server, whose request would wait.
    """

    def __init__(self, model, on_demand: bool = False):
        self.on_demand = on_demand
        self.eager = model._forward
        self.compiled = torch.compile(self.eager, dynamic=False)
        self.seconds: dict[tuple, float] = {}  # warmed signature -> its compile seconds
        # held while compiling: dynamo's stance is process-wide, so a query may set it only while no compile runs
        self._compiling = threading.Lock()

    def warm(self, x_t, t, action, horizon, anchor, states, fov_degrees=None) -> float:
        """Compile for these inputs' signature (once); returns the seconds it took (0 when already warm).

        A camera's field of view (`fov_degrees`, None or a (B,) tensor) is part of the signature: a stream with
        a camera of its own is warmed with it."""
        queries = _contiguous(x_t, t, action, horizon)
        key = signature(*queries, anchor, states, fov_degrees)
        return 0.0 if key in self.seconds else self._compile(key, queries, anchor, states, fov_degrees)

    def _compile(self, key: tuple, queries: list, anchor, states, fov_degrees) -> float:
        with self._compiling:
            started = time.perf_counter()
            with inductor_config.patch(freezing=True):  # options={"freezing": True} did not freeze (torch 2.13)
                self.compiled(*queries, anchor, states=states, fov_degrees=fov_degrees)
            self.seconds[key] = time.perf_counter() - started
        return self.seconds[key]

    def __call__(self, x_t, t, action, horizon, anchor, states, return_repa=False, fov_degrees=None):
        if return_repa:  # training's path: never compiled
            return self.eager(x_t, t, action, horizon, anchor, states=states, return_repa=True,
                              fov_degrees=fov_degrees)
        queries = _contiguous(x_t, t, action, horizon)
        key = signature(*queries, anchor, states, fov_degrees)
        if key not in self.seconds and self.on_demand:
            self._compile(key, queries, anchor, states, fov_degrees)
        if key not in self.seconds:
            return self.eager(x_t, t, action, horizon, anchor, states=states, fov_degrees=fov_degrees)
        if not self._compiling.acquire(blocking=False):  # another shape compiling: its stance must stay its own
            return self.compiled(*queries, anchor, states=states, fov_degrees=fov_degrees)
        try:
            with torch.compiler.set_stance("eager_on_recompile"):  # should a guard still fail: eager, no compile
                return self.compiled(*queries, anchor, states=states, fov_degrees=fov_degrees)
        finally:
            self._compiling.release()


class RequestGate:
    """The requests in flight, which a background compile waits out.

    Requests enter `with gate.request():`; the compile thread calls `pause` at each of its Python calls (a
    profile hook on that thread alone) and sleeps there while any request runs. Should a request wait on
    something the paused thread holds (a module being imported, a logging handler), the thread resumes
    after `patience_s` and does not pause again for that spell of requests: a request is never held up
    longer. The cost of that guard is that a spell longer than `patience_s` (an eager plan of 120 candidates
    takes about 1 s here, so the default is 3 s) shares the GIL with the compile for the rest of it."""

    def __init__(self, patience_s: float = 3.0):
        self.patience_s = patience_s
        self._lock, self._idle = threading.Lock(), threading.Event()
        self._idle.set()
        self._in_flight = 0
        self._busy_spell = 0  # counts the spells of requests in flight (an idle gate between two ends one)
        self._waited_out = -1  # the spell the compile thread stopped pausing for

    @contextmanager
    def request(self) -> Iterator[None]:
        with self._lock:
            if self._in_flight == 0:
                self._busy_spell += 1
                self._idle.clear()
            self._in_flight += 1
        try:
            yield
        finally:
            with self._lock:
                self._in_flight -= 1
                if self._in_flight == 0:
                    self._idle.set()

    def pause(self, *_profile_args) -> None:
        """Block while requests are in flight (at most `patience_s` per spell of them); a `sys.setprofile` hook.
        Woken, it looks again: another spell may have begun before this thread got the GIL back."""
        while not self._idle.is_set() and self._waited_out != self._busy_spell:
            spell = self._busy_spell
            if not self._idle.wait(self.patience_s):
                self._waited_out = spell


class BackgroundCompile:
    """Compiles for each candidate count in turn on a thread of its own, while requests are served.

    `warm(count)` compiles one count and returns its seconds (`Predictor.compile_queries`); `on_done(count,
    state, seconds, error)` hears of each count as it finishes, on the compile thread. The thread runs on
    idle CPU only (Linux SCHED_IDLE, inherited by the compiler processes it starts; nice 19 alone still
    took a core from an eager request's threads between their parallel regions), so a request served
    eagerly meanwhile keeps the cores, and it pauses while `gate` has requests in flight, so they
    keep the GIL too; a count whose compile fails is reported and stays eager. The pause's profile hook
    slows a compile 2.6x (docs/bench.md), so `before_serving` counts, which a server waits for before it
    takes requests, compile without it.
    """

    def __init__(self, warm: Callable[[int], float], counts: Sequence[int],
                 on_done: Callable[[int, str, float, str], None] | None = None, gate: RequestGate | None = None,
                 before_serving: Sequence[int] = ()):
        self.counts = tuple(dict.fromkeys(counts))  # in order, once each
        self.before_serving = frozenset(before_serving)
        self.states: dict[int, str] = dict.fromkeys(self.counts, "queued")  # queued, compiling, ready, failed, skipped
        self.seconds: dict[int, float] = {}
        self.errors: dict[int, str] = {}
        self._warm, self._on_done, self._cancel, self._gate = warm, on_done, threading.Event(), gate
        self._done = {count: threading.Event() for count in self.counts}
        self._thread = threading.Thread(target=self._run, name="nwm-compile", daemon=True)

    def start(self) -> BackgroundCompile:
        self._thread.start()
        return self

    def _run(self) -> None:
        try:  # this thread only, and the compiler processes it starts (Linux); elsewhere: normal priority
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_IDLE, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        for count in self.counts:
            served_meanwhile = self._gate is not None and count not in self.before_serving
            sys.setprofile(self._gate.pause if served_meanwhile else None)  # this thread only
            if self._cancel.is_set():
                self.states[count] = "skipped"
            else:
                self.states[count] = "compiling"
                try:
                    self.seconds[count] = self._warm(count)
                    self.states[count] = "ready"
                except Exception as error:  # inductor raises many kinds; any leaves that count eager
                    self.errors[count] = f"{type(error).__name__}: {error}"
                    self.states[count] = "failed"
            self._done[count].set()
            if self._on_done is not None:
                self._on_done(count, self.states[count], self.seconds.get(count, 0.0), self.errors.get(count, ""))

    def wait(self, counts: Sequence[int], timeout_s: float) -> bool:
        """Block until each of `counts` is done (ready, failed or skipped) or `timeout_s` passed; True if done."""
        deadline = time.monotonic() + timeout_s
        return all(self._done[count].wait(max(0.0, deadline - time.monotonic())) for count in counts
                   if count in self._done)

    def cancel(self) -> None:
        """Skip the counts not yet started (the running compile finishes: inductor cannot be interrupted)."""
        self._cancel.set()

    @staticmethod
    def running() -> bool:
        """Whether any background compile of this process is still running."""
        return any(thread.name == "nwm-compile" and thread.is_alive() for thread in threading.enumerate())

    @property
    def finished(self) -> bool:
        return all(event.is_set() for event in self._done.values())

    def describe(self) -> str:
        """E.g. '120 ready (11.2 s), 1 ready (3.9 s), 32 compiling, 8 queued'."""
        return ", ".join(f"{count} {state}" + (f" ({self.seconds[count]:.1f} s)" if state == "ready" else "")
                         for count, state in self.states.items())


def _contiguous(*queries: torch.Tensor) -> list[torch.Tensor]:
    """The per-query inputs are small: laid out afresh, a query matches however its caller sliced them. Strides
    are compared, not `is_contiguous()`: a (1, 3) slice of a (1, 8, 3) tensor counts as contiguous with strides
    (24, 1), which the signature, and inductor's guards, tell from (3, 1)."""
    return [q if q.stride() == _row_major(q.shape) else q.clone(memory_format=torch.contiguous_format)
            for q in queries]


def _row_major(shape: torch.Size) -> tuple[int, ...]:
    strides, step = [], 1
    for size in reversed(shape):
        strides.append(step)
        step *= size
    return tuple(reversed(strides))
