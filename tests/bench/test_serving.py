"""`nwm bench serving` end to end on the tiny test checkpoint: both dtypes, both requests, one run."""

from __future__ import annotations

import json

from nwm_core.cli import main


def test_bench_serving_times_both_dtypes_side_by_side_and_writes_json_and_a_profile(checkpoint, tmp_path, capsys):
    out, profile = tmp_path / "serving.json", tmp_path / "profile.md"
    argv = ["bench", "serving", "--checkpoint", checkpoint, "--candidates", "4", "--steps", "2", "--repeats", "2",
            "--json", str(out), "--profile", str(profile)]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "| request | variant | median (s) |" in table and "| plan | bfloat16 |" in table
    report = json.loads(out.read_text())
    cells = {(r["request"], r["dtype"]): r for r in report["rows"]}
    assert set(cells) == {(q, d) for q in ("predict", "plan") for d in ("float32", "bfloat16")}
    assert all(r["min_s"] <= r["median_s"] and r["repeats"] == 2 for r in cells.values())
    assert cells["predict", "float32"]["speedup_vs_float32"] == 1.0
    difference = report["relative_difference_vs_float32"]
    assert difference["float32"] == 0.0 and 0.0 <= difference["bfloat16"] < 0.05
    assert "## predict, bfloat16" in profile.read_text() and "Self CPU" in profile.read_text()


def test_bench_serving_compiled_times_the_compiled_path_beside_the_eager_one(checkpoint, tmp_path, capsys):
    out = tmp_path / "serving.json"
    argv = ["bench", "serving", "--checkpoint", checkpoint, "--candidates", "4", "--steps", "2", "--repeats", "2",
            "--dtypes", "bfloat16", "--compile", "--json", str(out)]
    assert main(argv) == 0
    assert "| predict | bfloat16 compiled |" in capsys.readouterr().out
    report = json.loads(out.read_text())
    assert {(r["variant"], r["compiled"]) for r in report["rows"]} == {("bfloat16", False), ("bfloat16 compiled", True)}
    assert report["compile_seconds"]["bfloat16 compiled"] > 0
    assert 0.0 <= report["relative_difference_vs_bfloat16"]["bfloat16 compiled"] < 0.05
