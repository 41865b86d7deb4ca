"""The query path compiled by inductor, for the request shapes a serving process warms it on.

Eager, about half of a bfloat16 query is not matmul: LayerNorms, adaLN's multiply-adds, residual
adds and the window layouts, each a pass over 30720 tokens at 120 candidates. Inductor fuses them
into the kernels around them, and with `freezing` it treats the serving copy's weights as
constants and prepacks them for oneDNN. Compiling costs seconds per query shape, so it is paid
once, at start-up (`Predictor.compile_queries`): afterwards a query whose shapes were warmed runs
the compiled code and any other runs eagerly, and no request ever waits for a compile. Freezing
copies the weights in, so only a private serving copy, which nothing trains, is compiled.
"""

from __future__ import annotations

import time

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

    def warm(self, x_t, t, action, horizon, anchor, states, fov_degrees=None) -> float:
        """Compile for these inputs' signature (once); returns the seconds it took (0 when already warm).

        A camera's field of view (`fov_degrees`, None or a (B,) tensor) is part of the signature: a stream with
        a camera of its own is warmed with it."""
        queries = _contiguous(x_t, t, action, horizon)
        key = signature(*queries, anchor, states, fov_degrees)
        return 0.0 if key in self.seconds else self._compile(key, queries, anchor, states, fov_degrees)

    def _compile(self, key: tuple, queries: list, anchor, states, fov_degrees) -> float:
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
        with torch.compiler.set_stance("eager_on_recompile"):  # should a guard still fail: eager, no compile
            return self.compiled(*queries, anchor, states=states, fov_degrees=fov_degrees)


def _contiguous(*queries: torch.Tensor) -> list[torch.Tensor]:
    """The per-query inputs are small: made contiguous, a query matches however its caller sliced them."""
    return [q.contiguous() for q in queries]
