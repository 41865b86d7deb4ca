"""One predict request timed in this process, for a side-by-side run of two code trees (issue 15's done-when).

    git worktree add /tmp/filed 4bb2409            # the code as issue 15 was filed: float32 only
    bash docs/bench/against_filing.sh              # alternates the two trees, rounds of repeats each

The request is `nwm bench serving`'s predict: the embedded default as served (history 1, Euler 1),
a full history, 120 candidates x 8 steps, direct, no frames decoded, the same noise every call.
It uses only the `Predictor` calls both trees have, and prints one JSON line.
"""

from __future__ import annotations

import argparse
import inspect
import json
import time

import numpy as np
import torch

from nwm_core.serving import Predictor
from nwm_core.trained_model import load_trained_model


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--variant", choices=("float32", "bfloat16", "bfloat16 compiled"), default="float32")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:  # the tree as filed had no retain_freed_memory; every later nwm process calls it
        from nwm_core.serving.memory import retain_freed_memory
        retain_freed_memory()
    except ImportError:
        pass
    trained = load_trained_model(None)
    dtype = args.variant.split()[0]
    kwargs = {"dtype": dtype} if "dtype" in inspect.signature(Predictor).parameters else {}
    if dtype != "float32" and not kwargs:
        raise SystemExit("this tree serves float32 only")
    predictor = Predictor(trained, seed=0, **kwargs)
    compile_seconds = predictor.compile_queries(120) if args.variant.endswith("compiled") else 0.0
    rng = np.random.default_rng(0)
    size = trained.representation.image_size
    frames = rng.integers(0, 256, (trained.serving["history_frames"], size, size, 3), dtype=np.uint8)
    for i, frame in enumerate(frames):
        predictor.add_frame(frame, i * 250_000_000, np.zeros(3))
    actions = (rng.normal(size=(120, 8, 3)) * [0.15, 0.05, 0.1]).astype(np.float32)
    predictor.predict(actions, "direct", return_frames=False, shared_noise=True)  # warm-up
    seconds = []
    for _ in range(args.repeats):
        started = time.perf_counter()
        predictor.predict(actions, "direct", return_frames=False, shared_noise=True)
        seconds.append(time.perf_counter() - started)
    print(json.dumps({"variant": args.variant, "seconds": seconds, "median_s": float(np.median(seconds)),
                      "min_s": float(np.min(seconds)), "compile_s": round(compile_seconds, 1)}))


if __name__ == "__main__":
    main()
