"""`nwm nav-eval --task route`: teach a route by the oracle, repeat it through RoutePolicy, report route figures."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from nwm_core.cli import main
from nwm_core.evaluate.navigation import NavSettings
from nwm_core.evaluate.route_navigation import RoutePolicy, make_route_policy, run_route_episode
from nwm_core.serving import Predictor
from nwm_core.sim.tasks import route_task
from nwm_core.route.teach import teach_route
from nwm_core.trained_model import load_trained_model


def test_a_taught_route_has_nodes_a_metre_apart_from_start_to_goal_with_a_corner():
    world, task = route_task(940_000)
    assert 6.0 <= task.shortest_m <= 20.0 and len(task.teach_waypoints) >= 3
    assert np.linalg.norm(task.start[:2] - task.teach_start[:2]) <= 0.5
    route = teach_route(world, task, NavSettings().camera, "pixel")
    gaps = np.diff(route.along_m)
    assert route.frames.shape[1:] == (96, 128, 3) and len(route) >= 6
    assert gaps[:-1].max() < 1.5 and np.linalg.norm(route.poses[-1, :2] - task.goal[:2]) < 0.25
    np.testing.assert_allclose(route.poses[0], task.teach_start)


def test_with_true_views_the_repeat_follows_the_route_to_its_final_node():
    trained = load_trained_model(None)  # its encoder scores the true views; the model itself is not asked
    world, task = route_task(950_002)
    route = teach_route(world, task, NavSettings().camera, trained.representation_name)
    settings = NavSettings(scan=True)
    task = replace(task, goal=route.poses[-1])
    record = run_route_episode(world, task, route, RoutePolicy(Predictor(trained), route, settings, truth=True),
                               settings, "cem_truth")
    assert record["success"] and record["stop_reason"] == "arrived" and record["collisions"] == 0, record["final_m"]
    assert record["nodes_missed"] == 0 and record["localised"][-1] == len(route) - 1
    localised = np.array(record["localised"])  # the view chooses among odometry's node (never going back) and its
    assert np.all(localised >= np.maximum.accumulate(localised) - 2)  # neighbours: never two behind its best


def test_nav_eval_route_task_writes_its_report_and_refuses_goal_only_methods(tmp_path, checkpoint, capsys):
    out = tmp_path / "route"
    argv = ["nav-eval", "--task", "route", "--checkpoint", checkpoint, "--episodes", "1", "--candidates", "4",
            "--top-k", "2", "--predictions", "model", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "nav_eval.json").read_text())
    assert report["task"] == "route" and set(report["summary"]["methods"]) == {"cem", "oracle"}
    oracle = report["summary"]["methods"]["oracle"]
    assert oracle["success"]["mean"] == 1.0 and oracle["nodes_missed"]["mean"] == 0.0
    markdown = (out / "nav_eval.md").read_text()
    assert "taught routes with corners 6-20 m long" in markdown and "nodes missed |" in markdown
    cem = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert cem["nodes"] >= 6 and len(cem["localised"]) > 0 and cem["plan_calls"] > 0
    assert cem["rejoin_plans"] == 0  # no --scan: nothing holds the pose off the path, every plan follows a view
    assert (out / "episode_940000.png").stat().st_size > 0
    assert main(argv + ["--paired-with", str(out)]) == 0  # nothing left to run: the report, paired with itself
    paired = json.loads((out / "nav_eval.json").read_text())["paired_with"]["methods"]
    assert paired["cem"]["episodes"] == 1 and paired["cem"]["success"]["mean"] == 0.0
    assert f"Paired by episode with `{out}`" in (out / "nav_eval.md").read_text()
    capsys.readouterr()
    assert main(argv + ["--paired-with", str(tmp_path / "none")]) == 2
    assert "no nav-eval episodes.jsonl there" in capsys.readouterr().err
    assert main(argv[:-2] + ["--methods", "random", "--out", str(tmp_path / "x")]) == 2
    assert "--task route runs cem, cem_truth, oracle" in capsys.readouterr().err
    assert make_route_policy("oracle", task=route_task(940_000)[1], route=None, settings=NavSettings(),
                             trained=None).plan_calls == 0
