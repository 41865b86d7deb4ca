"""`nwm bench scaling`: the paper's repeated-query table (Ablation II), measured on this machine.

A cell is (mixer, queries, frames): one planning-style call = build the history cache once,
then Euler-integrate every query against it. Mixers:

    global_softmax_recompute  the paper's Global-Softmax: `velocity_uncached` with the history
                              given to every query, so each query recomputes the context stream
                              and per-layer K/V in every velocity call
    global_softmax            the same model with history K/V cached and read in place
    cached_linear             W/SWA self-mixing, cached linear cross-attention
    balanced_gdn              GDN / W / SWA / Full self-mixers, L / SWA cross-mixers

Each cell runs in a fresh worker process, forked from a forkserver that has only imported
torch and the model code (never run an op), so its memory is its own: CPU peak memory is
the worker's peak RSS (VmHWM) over the timed calls, after the high-water mark is reset
following imports, model build and a warm-up; it therefore includes the interpreter, torch and
the weights (reported as `baseline_mem_bytes`). CUDA peak memory is max_memory_allocated. A
CPU worker also gets an address-space limit (`--cell-memory-gib`) so a cell that would not fit
fails as OOM inside itself instead of pushing a shared machine into swap or the OOM killer;
a worker killed by a signal is reported as OOM too. The cell timeout counts from the end of
the warm-up. Weights are random: cost does not depend on training.

GFLOP/s is the analytic count of `nwm_core.bench.flops` over the sampling time (the query
path; for the recompute mixer that path includes the history work it redoes). The same run
times a dense matmul before and after the grid, in a fresh worker too, and every cell's query
path is reported as a fraction of the faster of the two.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import platform
import resource
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path

from nwm_core.errors import NwmError

VARIANTS = ("global_softmax_recompute", "global_softmax", "cached_linear", "balanced_gdn")
RECORD_KEYS = ("mixer", "queries", "frames", "euler_steps", "layers", "width", "heads", "device", "dtype",
               "latency_s", "prefill_s", "query_step_s", "peak_mem_bytes", "gflops", "status")

# The paper's per-layer shape (width 768, 12 heads, 16 x 16 = 256 target tokens) at a depth and
# Euler count a 2-core CPU runs the whole grid with in minutes. Depth 4 is one balanced_gdn group.
# Euler-2 weighs the cache build 25x more against the queries than the paper's Euler-50, so the
# prefill-only context blocks go (context_depth 0) and the DDT head, identical for every mixer,
# keeps only its projections (head_depth 0): the per-layer ratios between mixers are what carry over.
CPU_PRESET = dict(depth=4, context_depth=0, head_width=768, head_heads=12, head_depth=0)
PRESETS = ("cpu", "paper", "small", "tiny")
DTYPES = ("float32", "bfloat16")
RECOMPUTE_CHUNK = 8  # queries per recompute pass (see _Recompute)
GIB = 2**30


def _ints(text: str) -> list[int]:
    return [int(word) for word in text.split(",") if word]


def _names(text: str) -> list[str]:
    names = [word for word in text.split(",") if word]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        raise NwmError(f"unknown mixers {unknown}; choose from {list(VARIANTS)}")
    return names


def add_arguments(parser) -> None:
    parser.add_argument("--mixers", type=_names, default=list(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}")
    parser.add_argument("--queries", type=_ints, default=[1, 120], help="comma list of query counts")
    parser.add_argument("--frames", type=_ints, default=[8, 16, 32, 64, 128], help="comma list of history lengths")
    parser.add_argument("--preset", default="cpu", choices=PRESETS,
                        help="model sizes; cpu = paper's per-layer shape at depth 4 (see CPU_PRESET)")
    parser.add_argument("--width", type=int, help="override the preset's width")
    parser.add_argument("--heads", type=int, help="override the preset's heads")
    parser.add_argument("--layers", type=int, help="override the preset's target depth")
    parser.add_argument("--latent-channels", type=int, default=48)
    parser.add_argument("--euler-steps", type=int, default=2, help="the paper uses 50")
    parser.add_argument("--dtype", default="float32", choices=DTYPES)
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    parser.add_argument("--repeats", type=int, default=1, help="timed calls per cell; the median is reported")
    parser.add_argument("--cell-timeout", type=float, default=240.0, help="seconds per cell after its warm-up")
    parser.add_argument("--cell-memory-gib", type=float,
                        help="CPU address-space limit per worker (default: 85%% of MemAvailable at the cell's start)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="write config, machine, matmul rate and records here")
    parser.add_argument("--markdown", type=Path, help="write the tables here")
    parser.add_argument("--plot", type=Path, help="write a PNG of latency and memory against frames here")


def model_config(args, mixer: str):
    """The ModelConfig of a variant; the recompute baseline is the global_softmax model."""
    from nwm_core.model import ModelConfig

    base, overrides = ("paper", CPU_PRESET) if args.preset == "cpu" else (args.preset, {})
    sizes = {k: v for k, v in (("width", args.width), ("heads", args.heads), ("depth", args.layers)) if v is not None}
    model_mixer = "global_softmax" if mixer == "global_softmax_recompute" else mixer
    return ModelConfig.preset(base, mixer=model_mixer, latent_channels=args.latent_channels, **{**overrides, **sizes})


# -- worker side ---------------------------------------------------------------------------------


class _Recompute:
    """Stands in for the model in `flow.sample`: every query recomputes the history from the raw
    frames passed as the 'cache', in every velocity call (the paper's Global-Softmax).

    Queries go through in chunks of RECOMPUTE_CHUNK: the same FLOPs as one batch, but per-query
    history tokens for 120 queries x 64 frames (6 GiB per tensor at width 768) would not fit this
    machine's memory, and an OOM cell measures no latency.
    """

    def __init__(self, model):
        self.model, self.cfg = model, model.cfg

    def origin(self, last, action, fov_degrees=None):
        return self.model.origin(last, action, fov_degrees)

    def velocity(self, x_t, t, action, horizon, frames: "_Frames"):
        import torch

        history, out = frames.history, []
        for rows in torch.arange(len(x_t)).split(RECOMPUTE_CHUNK):
            per_query = history.expand(len(rows), *history.shape[1:])  # (n, H, C, 16, 16), one history per query
            out.append(self.model.velocity_uncached(x_t[rows], t[rows], action[rows], horizon[rows], per_query))
        return torch.cat(out)


class _Frames:
    """The 'cache' `_Recompute` reads: the raw history (1, H, C, G, G), and its last frame for `origin`; the
    benchmark's histories have no camera of their own (`HistoryCache.fov_degrees`)."""

    def __init__(self, history):
        self.history, self.last, self.fov_degrees = history, history[:, -1], None


def _rss_peak_reset() -> bool:
    """Reset this process's peak RSS to its current RSS (Linux clear_refs 5); False where refused."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise NwmError(f"/proc/self/status has no {field}")


def _is_oom(error: BaseException) -> bool:
    text = str(error).lower()
    return isinstance(error, MemoryError) or type(error).__name__ == "OutOfMemoryError" or (
        isinstance(error, RuntimeError) and ("allocate" in text or "out of memory" in text))


def _cell(spec: dict, ready) -> dict:
    """Measure one cell in this (fresh) process; `ready()` is called when the timed part starts."""
    import torch

    from nwm_core.flow import sample
    from nwm_core.model import ModelConfig, WorldModel
    from nwm_core.model.precision import inference_copy

    device, dtype = torch.device(spec["device"]), getattr(torch, spec["dtype"])
    cuda = device.type == "cuda"
    torch.manual_seed(spec["seed"])
    cfg = ModelConfig.from_dict(spec["model"])
    model = inference_copy(WorldModel(cfg).to(device).eval(), dtype)  # bfloat16: the serving copy, as Predictor
    recompute = spec["mixer"] == "global_softmax_recompute"
    runner = _Recompute(model) if recompute else model
    n, frames, steps = spec["queries"], spec["frames"], spec["euler_steps"]
    history = torch.randn(1, frames, cfg.latent_channels, cfg.grid, cfg.grid, device=device)
    action, horizon = torch.randn(n, 3, device=device), torch.full((n,), 2.0, device=device)

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    @torch.inference_mode()
    def call(queries: int, euler_steps: int) -> tuple[float, float]:
        sync()
        start = time.perf_counter()
        cache = _Frames(history) if recompute else model.build_cache(history)
        sync()
        built = time.perf_counter()
        generator = torch.Generator(device).manual_seed(0)
        sample(runner, cache, action[:queries], horizon[:queries], euler_steps, generator)
        sync()
        return built - start, time.perf_counter() - built

    call(1, 1)  # warm-up: kernels, allocator, lazily built masks
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
        baseline = torch.cuda.memory_allocated(device)
    else:
        reset = _rss_peak_reset()
        baseline = _status_kib("VmRSS") * 1024
    ready()
    runs = sorted((call(n, steps) for _ in range(spec["repeats"])), key=sum)
    prefill, sampling = runs[len(runs) // 2]
    if cuda:
        peak = torch.cuda.max_memory_allocated(device)
    elif reset:
        peak = _status_kib("VmHWM") * 1024
    else:  # no reset possible: the whole process's peak, imports included
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"prefill_s": prefill, "sampling_s": sampling, "peak_mem_bytes": peak, "baseline_mem_bytes": baseline,
            "threads": torch.get_num_threads()}


def _matmul(spec: dict, ready) -> dict:
    """Dense (8192 x D) @ (D x 4D), the backbone MLP's shape (32 queries' tokens): best of several products."""
    import torch

    device, dtype, width = torch.device(spec["device"]), getattr(torch, spec["dtype"]), spec["width"]
    a = torch.randn(8192, width, device=device, dtype=dtype)
    b = torch.randn(width, 4 * width, device=device, dtype=dtype)
    best = math.inf
    ready()
    for _ in range(8):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        a @ b
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        best = min(best, time.perf_counter() - start)
    return {"gflops": 2 * a.shape[0] * a.shape[1] * b.shape[1] / best / 1e9}


def _worker(task: str, spec: dict, conn, memory_bytes: int | None) -> None:
    """Entry point of a worker: limit memory, run the task, send its result or its failure."""
    if memory_bytes:
        vm = _status_kib("VmSize") * 1024
        resource.setrlimit(resource.RLIMIT_AS, (vm + memory_bytes, resource.RLIM_INFINITY))
    try:
        result = {"cell": _cell, "matmul": _matmul}[task](spec, lambda: conn.send("ready"))
        conn.send({"status": "ok", **result})
    except BaseException as error:  # every failure becomes the cell's status
        conn.send({"status": "oom" if _is_oom(error) else "error", "error": f"{type(error).__name__}: {error}"[:500]})


def _mem_available() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    raise NwmError("/proc/meminfo has no MemAvailable")


# Workers fork from a server that imported these once, instead of paying the imports per cell.
_CONTEXT = multiprocessing.get_context("forkserver")
_CONTEXT.set_forkserver_preload(["torch", "nwm_core.model", "nwm_core.flow", "nwm_core.bench.flops", __name__])


def run_in_worker(task: str, spec: dict, timeout: float, memory_gib: float | None = None,
                  start_timeout: float = 600.0) -> dict:
    """Run `task` in a fresh worker process; a timeout, a crash or a kill becomes a status."""
    memory = None
    if not spec["device"].startswith("cuda"):
        memory = int(memory_gib * GIB) if memory_gib else int(0.85 * _mem_available())
    parent, child = _CONTEXT.Pipe(duplex=False)
    process = _CONTEXT.Process(target=_worker, args=(task, spec, child, memory), daemon=True)
    process.start()
    child.close()
    try:
        message = parent.recv() if parent.poll(start_timeout) else None
        if message == "ready":
            message = parent.recv() if parent.poll(timeout) else {"status": "timeout", "error": f"over {timeout:g} s",
                                                                  "timed_s": timeout}
        elif message is None:
            message = {"status": "timeout", "error": f"no start within {start_timeout:g} s"}
    except EOFError:
        process.join(5)
        signal = -process.exitcode if process.exitcode and process.exitcode < 0 else None
        message = {"status": "oom" if signal == 9 else "error", "error": f"worker died (exit code {process.exitcode})"}
    finally:
        if process.is_alive():
            process.kill()
        process.join()
        parent.close()
    return {**message, "memory_limit_bytes": memory}


# -- parent side ---------------------------------------------------------------------------------


def _record(spec: dict, cfg, result: dict) -> dict:
    from nwm_core.bench.flops import cache_flops, velocity_call_flops

    ok = result["status"] == "ok"
    recompute = spec["mixer"] == "global_softmax_recompute"
    steps = spec["euler_steps"]
    flops = steps * velocity_call_flops(cfg, spec["frames"], spec["queries"], recompute=recompute)
    record = {
        "mixer": spec["mixer"], "queries": spec["queries"], "frames": spec["frames"], "euler_steps": steps,
        "layers": cfg.depth, "width": cfg.width, "heads": cfg.heads, "device": spec["device"], "dtype": spec["dtype"],
        "latency_s": result["prefill_s"] + result["sampling_s"] if ok else None,
        "prefill_s": result["prefill_s"] if ok else None,
        "query_step_s": result["sampling_s"] / steps if ok else None,
        "peak_mem_bytes": result.get("peak_mem_bytes"),
        "gflops": flops / result["sampling_s"] / 1e9 if ok else None,
        "status": result["status"],
        "query_gflop": flops / 1e9,
        "prefill_gflop": 0.0 if recompute else cache_flops(cfg, spec["frames"]) / 1e9,
        "baseline_mem_bytes": result.get("baseline_mem_bytes"),
        "memory_limit_bytes": result.get("memory_limit_bytes"),
    }
    if "error" in result:
        record["error"] = result["error"]
    if "timed_s" in result:  # the timed calls ran past the timeout: each took at least its share of it
        record["latency_at_least_s"] = result["timed_s"] / spec["repeats"]
    return record


def run_grid(args, log=print, partial=None) -> dict:
    """Every (frames, queries, mixer) cell, mixers innermost so that load drift hits them alike;
    `partial(records)` after each cell lets a long run leave its cells so far behind."""
    base = {"device": args.device, "dtype": args.dtype, "seed": args.seed}
    matmul_spec = {**base, "width": model_config(args, args.mixers[0]).width}
    matmul_before = run_in_worker("matmul", matmul_spec, 300, args.cell_memory_gib)
    log(f"dense {args.dtype} matmul: {matmul_before.get('gflops', float('nan')):.1f} GFLOP/s")
    records, configs = [], {}
    started = time.perf_counter()
    for frames in args.frames:
        for queries in args.queries:
            for mixer in args.mixers:
                cfg = configs.setdefault(mixer, model_config(args, mixer))
                spec = {**base, "mixer": mixer, "queries": queries, "frames": frames, "euler_steps": args.euler_steps,
                        "repeats": args.repeats, "model": cfg.to_dict()}
                load = os.getloadavg()[0]  # the machine may be shared: keep what else ran beside each cell
                result = run_in_worker("cell", spec, args.cell_timeout, args.cell_memory_gib)
                records.append({**_record(spec, cfg, result), "load_1m_at_start": load})
                log(_progress(records[-1]))
                if partial:
                    partial(records)
    grid_s = time.perf_counter() - started
    matmul_after = run_in_worker("matmul", matmul_spec, 300, args.cell_memory_gib)
    rates = [r["gflops"] for r in (matmul_before, matmul_after) if r["status"] == "ok"]
    matmul = max(rates) if rates else None
    for record in records:
        record["matmul_fraction"] = record["gflops"] / matmul if matmul and record["gflops"] else None
    return {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if not k.startswith("_")},
        "models": {mixer: asdict(cfg) for mixer, cfg in configs.items()},
        "machine": _machine(),
        "matmul_gflops": {"before": matmul_before.get("gflops"), "after": matmul_after.get("gflops"), "used": matmul},
        "grid_wall_s": grid_s,
        "records": records,
        "targets": targets(records),
    }


def _machine() -> dict:
    import torch

    return {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
            "platform": platform.platform(), "python": sys.version.split()[0],
            "loadavg_at_end": os.getloadavg(),
            "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None}


def _progress(r: dict) -> str:
    head = f"{r['mixer']:>24} q={r['queries']:<4} F={r['frames']:<4}"
    if r["status"] != "ok":
        return f"{head} {r['status']}: {r.get('error', '')}"
    return (f"{head} latency {r['latency_s']:8.3f} s  prefill {r['prefill_s']:7.3f} s  "
            f"step {r['query_step_s']:7.3f} s  peak {r['peak_mem_bytes'] / GIB:6.2f} GiB  {r['gflops']:6.1f} GFLOP/s")


# -- summaries -----------------------------------------------------------------------------------


def _find(records, mixer, queries, frames):
    return next((r for r in records if (r["mixer"], r["queries"], r["frames"]) == (mixer, queries, frames)), None)


def _ratio(a, b, key="latency_s"):
    return a[key] / b[key] if a and b and a["status"] == b["status"] == "ok" else None


def _ratio_at_least(a, b) -> tuple[float | None, bool]:
    """(a / b latency, is_lower_bound): a cell past its timeout took longer than the timeout."""
    if a and b and a["status"] == "timeout" and b["status"] == "ok" and a.get("latency_at_least_s"):
        return a["latency_at_least_s"] / b["latency_s"], True
    return _ratio(a, b), False


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def targets(records: list[dict]) -> list[dict]:
    """The scaling targets, from the records of one run: (name, value, bound, met, lower_bound).

    Cached-Linear flat in frames (latency and memory within 10%), recompute >= 7.2x cached at 64
    frames, Balanced GDN within 25% from the fewest to the most frames, one query no slower than
    Global-Softmax's, and the query path at >= 50% of the dense float32 matmul rate (>= 40% of
    the bfloat16 one, whose peak is 4-6x higher on AMX).

    A `>=` target whose slower cell timed out is judged on the lower bound timeout / other latency:
    met when that bound already clears it, undecided otherwise.
    """
    many = max(r["queries"] for r in records)
    frames = sorted({r["frames"] for r in records})
    lo, hi = frames[0], frames[-1]
    fraction_bound = 0.40 if records[0].get("dtype") == "bfloat16" else 0.50

    def at(mixer, f, q=many):
        return _find(records, mixer, q, f)

    rows = [
        (f"cached_linear latency {hi}/{lo} frames",
         _ratio(at("cached_linear", hi), at("cached_linear", lo)), "<=", 1.10),
        (f"cached_linear peak memory {hi}/{lo} frames",
         _ratio(at("cached_linear", hi), at("cached_linear", lo), "peak_mem_bytes"), "<=", 1.10),
        ("global_softmax_recompute / cached_linear latency at 64 frames",
         _ratio_at_least(at("global_softmax_recompute", 64), at("cached_linear", 64)), ">=", 7.2),
        ("global_softmax / cached_linear latency at 64 frames",
         _ratio(at("global_softmax", 64), at("cached_linear", 64)), "report", None),
        (f"balanced_gdn latency {hi}/{lo} frames", _ratio(at("balanced_gdn", hi), at("balanced_gdn", lo)), "<=", 1.25),
        (f"1 query, {lo} frames: cached_linear / global_softmax latency",
         _ratio(at("cached_linear", lo, 1), at("global_softmax", lo, 1)), "<=", 1.10),
        (f"cached_linear query path / dense matmul at {many} queries (median cell)", _median(
            [r["matmul_fraction"] for r in records
             if r["mixer"] == "cached_linear" and r["queries"] == many and r.get("matmul_fraction")]), ">=",
         fraction_bound),
    ]
    out = []
    for name, value, op, bound in rows:
        value, lower_bound = value if isinstance(value, tuple) else (value, False)
        met = None if value is None or bound is None else (value <= bound if op == "<=" else value >= bound)
        if lower_bound and not met:
            met = None  # a lower bound under the target decides nothing
        out.append({"target": name, "value": value, "op": op, "bound": bound, "met": met, "lower_bound": lower_bound})
    return out


def _cell_text(r) -> str:
    if r is None:
        return "-"
    if r["status"] == "ok":
        return f"{r['latency_s']:.2f} / {r['peak_mem_bytes'] / GIB:.2f}"
    if r["status"] == "oom" and r.get("memory_limit_bytes"):
        return f"OOM / >{r['memory_limit_bytes'] / GIB:.1f}"
    return {"timeout": "timeout", "oom": "OOM"}.get(r["status"], r["status"])


def markdown(report: dict) -> str:
    records, cfg = report["records"], report["config"]
    mixers = list(dict.fromkeys(r["mixer"] for r in records))
    keys = list(dict.fromkeys((r["queries"], r["frames"])
                              for r in sorted(records, key=lambda r: (r["queries"], r["frames"]))))
    first = records[0]
    lines = [
        f"Latency s / peak GiB: {first['layers']} layers, width {first['width']}, {first['heads']} heads, "
        f"Euler-{first['euler_steps']}, {first['dtype']} on {first['device']}, "
        f"cell timeout {cfg['cell_timeout']:g} s.",
        "",
        "| queries / frames | " + " | ".join(mixers) + " |",
        "|---|" + "---|" * len(mixers),
    ]
    lines += [f"| {q} / {f} | " + " | ".join(_cell_text(_find(records, m, q, f)) for m in mixers) + " |"
              for q, f in keys]
    mm = report["matmul_gflops"]
    lines += ["", f"Dense matmul: {mm['before'] or float('nan'):.1f} GFLOP/s before the grid, "
              f"{mm['after'] or float('nan'):.1f} after; fractions use {mm['used'] or float('nan'):.1f}.", "",
              "| mixer | queries | frames | prefill s | query step s | query GFLOP | GFLOP/s | of matmul | load "
              "| status |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    def fmt(v, spec):
        return "-" if v is None else format(v, spec)
    for r in records:
        lines.append(f"| {r['mixer']} | {r['queries']} | {r['frames']} | {fmt(r['prefill_s'], '.3f')} | "
                     f"{fmt(r['query_step_s'], '.3f')} | {r['query_gflop']:.0f} | {fmt(r['gflops'], '.1f')} | "
                     f"{fmt(r['matmul_fraction'], '.0%')} | {fmt(r.get('load_1m_at_start'), '.1f')} | {r['status']} |")
    lines += ["", "| target | value | bound | met |", "|---|---:|---|---|"]
    for t in report["targets"]:
        bound = "report" if t["bound"] is None else f"{t['op']} {t['bound']:g}"
        met = {True: "yes", False: "no", None: "-"}[t["met"]]
        value = ("> " if t.get("lower_bound") else "") + fmt(t["value"], ".3f")
        lines.append(f"| {t['target']} | {value} | {bound} | {met} |")
    return "\n".join(lines) + "\n"


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = report["records"]
    many = max(r["queries"] for r in records)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for mixer in dict.fromkeys(r["mixer"] for r in records):
        rows = sorted((r for r in records if r["mixer"] == mixer and r["queries"] == many), key=lambda r: r["frames"])
        ok = [r for r in rows if r["status"] == "ok"]
        failed = ", ".join(f"{r['status']} at {r['frames']}" for r in rows if r["status"] != "ok")
        label = mixer + (f" ({failed})" if failed else "")
        for ax, key, scale in ((axes[0], "latency_s", 1), (axes[1], "peak_mem_bytes", GIB)):
            ax.plot([r["frames"] for r in ok], [r[key] / scale for r in ok], marker="o", label=label)
    for ax, title in zip(axes, ("latency (s)", "peak memory (GiB)")):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("history frames")
        ax.set_title(f"{title}, {many} queries")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args) -> int:
    if args.repeats < 1 or args.euler_steps < 1:
        raise NwmError("--repeats and --euler-steps must be at least 1")
    for mixer in args.mixers:
        model_config(args, mixer)  # refuse a bad size before any worker starts
    def partial(records):
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"partial": True, "records": records}, indent=2) + "\n")

    report = run_grid(args, log=lambda line: print(line, flush=True), partial=partial)
    text = markdown(report)
    print("\n" + text)
    for path, write in ((args.json, lambda p: p.write_text(json.dumps(report, indent=2) + "\n")),
                        (args.markdown, lambda p: p.write_text(text)), (args.plot, lambda p: plot(report, p))):
        if path:
            path.parent.mkdir(parents=True, exist_ok=True)
            write(path)
            print(f"wrote {path}")
    return 0
