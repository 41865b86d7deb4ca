"""`nwm bench plan` end to end, at a size that runs in seconds."""

from __future__ import annotations

import json

from nwm_core.cli import main


def test_bench_plan_prints_a_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "plan.json"
    argv = ["bench", "plan", "--candidates", "3", "--top-k", "2", "--euler-steps", "1", "--history", "2",
            "--latent-channels", "8", "--modes", "direct", "--json", str(out)]
    assert main(argv) == 0
    table = capsys.readouterr().out
    assert "| mode | goal score | scan filter | cache build (s) | sampling (s) | scoring (s) | total (s) |" in table
    assert "| direct | cosine | off |" in table and "| rollout |" not in table
    report = json.loads(out.read_text())
    (row,) = report["results"]
    assert row["mode"] == "direct"
    assert row["total_s"] >= row["cache_build_s"] + row["sampling_s"] + row["scoring_s"] > 0
    assert report["config"]["candidates"] == 3 and report["model"]["latent_channels"] == 8


def test_bench_plan_times_a_checkpoint_at_its_serving_history(checkpoint, tmp_path, capsys):
    out = tmp_path / "plan.json"
    argv = ["bench", "plan", "--checkpoint", checkpoint, "--candidates", "3", "--top-k", "2", "--euler-steps", "1",
            "--modes", "rollout", "--json", str(out)]
    assert main(argv) == 0
    assert "from " + checkpoint in capsys.readouterr().out
    report = json.loads(out.read_text())
    # the fixture's serving / pixel C
    assert report["config"]["history"] == 4 and report["model"]["latent_channels"] == 48


def test_bench_plan_times_the_learned_score_and_the_scan_filter_beside_the_cosine(tmp_path):
    out = tmp_path / "plan.json"
    argv = ["bench", "plan", "--candidates", "4", "--top-k", "2", "--euler-steps", "1", "--history", "2",
            "--latent-channels", "8", "--modes", "direct", "--goal-scores", "cosine", "learned", "--scan", "off", "on",
            "--repeats", "2", "--json", str(out)]
    assert main(argv) == 0
    rows = json.loads(out.read_text())["results"]
    assert [(r["goal_score"], r["scan"]) for r in rows] == [("cosine", "off"), ("cosine", "on"), ("learned", "off"),
                                                            ("learned", "on")]
    assert all(r["total_s"] > 0 for r in rows)
