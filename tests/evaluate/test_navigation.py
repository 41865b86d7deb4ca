"""`nwm nav-eval`: episodes, metrics, the report, pictures, and resuming."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nwm_core.cli import main
from nwm_core.evaluate.navigation import ConstantVelocity, NavSettings, Oracle, run_episode, summarise
from nwm_core.sim.robot import Limits
from nwm_core.sim.tasks import navigation_task


def test_oracle_and_constant_velocity_episodes_score_as_defined():
    world, task = navigation_task(940_001)
    settings = NavSettings(time_limit_s=10.0)
    oracle = run_episode(world, task, Oracle(task, Limits()), settings, "oracle")
    assert oracle["success"] and oracle["reached"] and oracle["arrived"] and oracle["collisions"] == 0
    assert oracle["spl"] == pytest.approx(task.shortest_m / max(oracle["path_m"], task.shortest_m))
    assert 0 < oracle["time_to_goal_s"] <= oracle["duration_s"] < settings.time_limit_s
    np.testing.assert_allclose(oracle["poses"][0], task.start, atol=1e-4)

    constant = run_episode(world, task, ConstantVelocity(), settings, "constant_velocity")
    assert not constant["success"] and constant["spl"] == 0.0 and not constant["arrived"]
    assert constant["duration_s"] == pytest.approx(settings.time_limit_s)
    assert constant["path_m"] > 0  # it starts moving at START_SPEED


def test_summary_pairs_cem_with_each_baseline_by_episode():
    records = [{"method": m, "seed": s, "success": ok, "reached": ok, "spl": 0.5 * ok,
                "time_to_goal_s": 3.0 if ok else None, "collisions": 0, "final_m": 1.0, "plan_calls": 1, "plan_s": 0.1}
               for s in range(4) for m, ok in (("cem", s < 3), ("random", s < 1))]
    summary = summarise(records, ["cem", "random"])
    assert summary["methods"]["cem"]["success"]["mean"] == 0.75
    assert summary["methods"]["random"]["time_to_goal_s"]["n"] == 1  # over reached episodes only
    assert summary["paired"]["cem_minus_random"]["success"]["mean"] == pytest.approx(0.5)


def test_nav_eval_writes_report_and_pictures_and_resumes(tmp_path, checkpoint, capsys):
    out = tmp_path / "nav"
    argv = ["nav-eval", "--checkpoint", checkpoint, "--episodes", "1", "--time-limit", "8", "--candidates", "4",
            "--top-k", "2", "--stop-margin", "2", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "nav_eval.json").read_text())
    assert set(report["summary"]["methods"]) == {"cem", "random", "constant_velocity", "oracle"}
    assert report["summary"]["methods"]["oracle"]["success"]["mean"] == 1.0
    assert report["tasks"][0]["seed"] == 940_000 and "| oracle | 1 |" in (out / "nav_eval.md").read_text()
    assert (out / "episode_940000.png").stat().st_size > 0 and (out / "episode_940000_cem.gif").stat().st_size > 0
    cem = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert cem["method"] == "cem" and cem["plan_calls"] == 8 and not cem["arrived"]  # a plan a second, no stop

    capsys.readouterr()
    assert main(argv) == 0  # resumed: nothing left to run
    assert "0 to run (4 already" in capsys.readouterr().out
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 4

    assert main(argv[:-2] + ["--replan-period", "2", "--out", str(out)]) == 2
    assert "other settings (settings)" in capsys.readouterr().err
