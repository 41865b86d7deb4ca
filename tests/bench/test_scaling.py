"""`nwm bench scaling` on tiny cells: records, timeouts and real per-cell peak memory."""

from __future__ import annotations

import json

from nwm_core.bench.scaling import RECORD_KEYS, VARIANTS, run_in_worker, targets
from nwm_core.cli import main
from nwm_core.model import ModelConfig

from .test_flops import counted

TINY = dict(latent_channels=4, width=32, heads=4, depth=4, context_depth=1, head_width=32, head_heads=4, head_depth=0)


def cell(queries: int, frames: int = 4, euler_steps: int = 1, mixer: str = "cached_linear") -> dict:
    return {"device": "cpu", "dtype": "float32", "seed": 0, "mixer": mixer, "queries": queries, "frames": frames,
            "euler_steps": euler_steps, "repeats": 1, "model": ModelConfig(mixer=mixer, **TINY).to_dict()}


def test_tiny_grid_writes_records_with_every_key(tmp_path):
    paths = {name: tmp_path / f"scaling.{name}" for name in ("json", "md", "png")}
    code = main(["bench", "scaling", "--preset", "tiny", "--width", "32", "--heads", "4", "--latent-channels", "4",
                 "--queries", "2", "--frames", "4", "--euler-steps", "1", "--json", str(paths["json"]),
                 "--markdown", str(paths["md"]), "--plot", str(paths["png"])])
    assert code == 0
    report = json.loads(paths["json"].read_text())
    records = report["records"]
    assert [r["mixer"] for r in records] == list(VARIANTS)
    for record in records:
        assert set(RECORD_KEYS) <= set(record)
        assert record["status"] == "ok", record.get("error")
        assert record["latency_s"] >= record["prefill_s"] >= 0 and record["query_step_s"] > 0
        assert record["gflops"] > 0 and record["peak_mem_bytes"] > 0
        assert (record["layers"], record["width"], record["heads"], record["euler_steps"]) == (4, 32, 4, 1)
    assert report["matmul_gflops"]["used"] > 0
    assert "| 2 / 4 |" in paths["md"].read_text()
    assert paths["png"].read_bytes()[:4] == b"\x89PNG"


def test_a_cell_past_its_timeout_is_reported_not_raised():
    result = run_in_worker("cell", cell(queries=64, euler_steps=8), timeout=0.01)
    assert result["status"] == "timeout"


def test_a_cell_past_its_memory_limit_is_reported_as_oom():
    # 4096 queries x 256 tokens x a 128-wide MLP hidden layer: 0.5 GiB for one float32 activation
    result = run_in_worker("cell", cell(queries=4096), timeout=120, memory_gib=0.3)
    assert result["status"] == "oom", result


def test_the_recompute_baseline_pays_the_history_once_per_query(monkeypatch):
    """Chunked or not, every query recomputes its own history: FLOPs match the per-query count."""
    import torch

    from nwm_core.bench import scaling
    from nwm_core.bench.flops import velocity_call_flops
    from nwm_core.model import WorldModel

    cfg = ModelConfig(mixer="global_softmax", **TINY)
    model, n, frames = WorldModel(cfg).eval(), 5, 3
    history = torch.randn(1, frames, cfg.latent_channels, cfg.grid, cfg.grid)
    x, t, a, h = (torch.randn(n, cfg.latent_channels, cfg.grid, cfg.grid), torch.rand(n), torch.randn(n, 3),
                  torch.ones(n))
    monkeypatch.setattr(scaling, "RECOMPUTE_CHUNK", 2)
    recompute, frames_cache = scaling._Recompute(model), scaling._Frames(history)
    assert (counted(lambda: recompute.velocity(x, t, a, h, frames_cache))
            == velocity_call_flops(cfg, frames, n, recompute=True))
    with torch.no_grad():
        torch.testing.assert_close(recompute.velocity(x, t, a, h, frames_cache),
                                   model.velocity(x, t, a, h, model.build_cache(history)), rtol=1e-4, atol=1e-5)


def test_peak_memory_is_real_and_grows_with_the_cell():
    small, big = (run_in_worker("cell", cell(queries), timeout=120) for queries in (1, 256))
    assert small["status"] == big["status"] == "ok"
    assert 0 < small["peak_mem_bytes"] < big["peak_mem_bytes"]
    # 256 queries hold at least one (256 x 256 tokens x 128) float32 MLP activation beyond one query's
    assert big["peak_mem_bytes"] - small["peak_mem_bytes"] > 256 * 256 * 128 * 4


def test_a_baseline_past_its_timeout_still_bounds_the_speedup_from_below():
    def record(mixer, frames, status="ok", latency=None, **extra):
        return {"mixer": mixer, "queries": 120, "frames": frames, "status": status, "latency_s": latency,
                "peak_mem_bytes": 1, "matmul_fraction": None, **extra}

    records = [record("cached_linear", 8, latency=30.0), record("cached_linear", 64, latency=31.0),
               record("global_softmax_recompute", 64, "timeout", latency_at_least_s=248.0)]
    row = next(t for t in targets(records) if t["target"].startswith("global_softmax_recompute"))
    assert row["lower_bound"] and row["value"] == 8.0 and row["met"]
    records[-1]["latency_at_least_s"] = 124.0
    row = next(t for t in targets(records) if t["target"].startswith("global_softmax_recompute"))
    assert row["value"] == 4.0 and row["met"] is None  # a bound below the target decides nothing
