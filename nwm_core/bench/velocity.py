"""`nwm bench velocity`: cached vs uncached `velocity`, side by side in one process.

    nwm bench velocity [--preset small] [--candidates 32] [--history 8 64]

Weights are random (timing does not depend on them). Cached = one `velocity` call on a
prebuilt cache (the per-Euler-step cost in planning); uncached recomputes the history in
every call. The one-off `build_cache` time is reported too. Medians of --repeats calls,
interleaved (build, cached, uncached, build, ...) so that other load on the machine hits
all three alike.
"""

from __future__ import annotations

import statistics
import time

import torch

from nwm_core.model import MIXERS, ModelConfig, WorldModel


def seconds(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def interleaved_medians(fns: dict, repeats: int) -> dict:
    """Median seconds of each fn, calls interleaved so load from other jobs hits all alike."""
    for fn in fns.values():
        fn()  # warm-up
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(seconds(fn))
    return {name: statistics.median(ts) for name, ts in times.items()}


def add_arguments(parser) -> None:
    parser.add_argument("--preset", default="small")
    parser.add_argument("--candidates", type=int, default=32)
    parser.add_argument("--history", type=int, nargs="+", default=[8, 64])
    parser.add_argument("--latent-channels", type=int, default=48)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--mixers", nargs="+", default=list(MIXERS), choices=MIXERS)


@torch.no_grad()
def run(args) -> int:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"preset {args.preset}, N={args.candidates}")
    print(f"{'mixer':15} {'H':>4} {'build ms':>9} {'cached ms':>10} {'uncached ms':>12} "
          f"{'speed-up':>9} {'cache MB':>9}")
    for mixer in args.mixers:
        torch.manual_seed(0)
        model = WorldModel(ModelConfig.preset(args.preset, mixer=mixer, latent_channels=args.latent_channels)).eval()
        n, c = args.candidates, args.latent_channels
        x, t, a, h = torch.randn(n, c, 16, 16), torch.rand(n), torch.randn(n, 3), torch.full((n,), 2.0)
        for frames in args.history:
            history = torch.randn(1, frames, c, 16, 16)
            cache = model.build_cache(history)
            ms = interleaved_medians(
                {
                    "build": lambda: model.build_cache(history),
                    "cached": lambda: model.velocity(x, t, a, h, cache),
                    "uncached": lambda: model.velocity_uncached(x, t, a, h, history),
                },
                args.repeats,
            )
            build, cached, uncached = ms["build"], ms["cached"], ms["uncached"]
            print(
                f"{mixer:15} {frames:4d} {build * 1e3:9.0f} {cached * 1e3:10.0f} {uncached * 1e3:12.0f}"
                f" {uncached / cached:8.1f}x {cache.nbytes() / 2**20:9.1f}",
                flush=True,
            )
    return 0
