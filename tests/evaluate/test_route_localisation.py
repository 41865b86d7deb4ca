"""`nwm route-eval`: a route taught from a trajectory and the frames between its nodes localised among them."""

from __future__ import annotations

import json
import math

import numpy as np
import torch

from nwm_core.cli import main
from nwm_core.evaluate.route_localisation import (METHODS, distance_trained_on, localise_trajectory, nearest_node,
                                                  summarise)
from nwm_core.planning.learned_distance import DEFAULT_GOAL_DISTANCE
from nwm_core.planning.cem import PlanConfig, goal_scorer

COSINE = {"cosine": goal_scorer(PlanConfig(goal_score="cosine"))}


def drive_and_turn() -> np.ndarray:
    """(T, 3) poses at 4 Hz: 4.5 m straight along x in 0.15 m steps, then a 90-degree turn on the spot in 10s."""
    straight = np.column_stack([np.arange(31) * 0.15, np.zeros(31), np.zeros(31)])
    turn = np.column_stack([np.full(9, 4.5), np.zeros(9), np.radians(np.arange(1, 10) * 10.0)])
    return np.concatenate([straight, turn])


def test_the_nearest_node_weighs_a_turn_like_a_metre_and_a_tie_goes_ahead():
    nodes = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, math.radians(30)]])
    views = np.array([[0.5, 0.0, 0.0],  # midway between nodes 0 and 1: the node ahead
                      [0.3, 0.0, 0.0],
                      [1.0, 0.0, math.radians(20)],  # on the spot of nodes 1 and 2, facing nearer node 2
                      [1.0, 0.0, math.radians(10)]])
    assert nearest_node(views, nodes).tolist() == [1, 0, 2, 1]
    assert nearest_node(views, nodes, spacing_deg=None).tolist() == [2, 0, 2, 2]  # position alone: ties ahead


def test_views_that_are_copies_of_their_nodes_localise_exactly_and_shuffled_ones_do_not():
    poses = drive_and_turn()
    torch.manual_seed(0)
    latents = torch.randn(len(poses), 4, 16, 16)
    first = localise_trajectory(latents, poses, COSINE)
    nodes, views, truth = np.array(first["nodes"]), np.array(first["views"]), np.array(first["truth"])
    assert nodes[0] == 0 and nodes[-1] == len(poses) - 1 and len(nodes) >= 6 and len(views) == len(poses) - len(nodes)
    assert not set(views) & set(nodes)
    copies = latents.clone()
    copies[views] = latents[nodes[truth]]  # each view sees exactly what its odometry-nearest node saw
    perfect = localise_trajectory(copies, poses, COSINE)
    for method in METHODS:
        assert perfect["localised"]["cosine"][method]["error"] == [0] * len(views), method
        summary = summarise({"copies": perfect}, "cosine", method)
        assert summary["exact"]["mean"] == summary["within_one"]["mean"] == 1.0 and summary["views"] == len(views)
    assert not any(perfect["localised"]["cosine"]["tracker"]["lost"])
    shuffled = copies.clone()
    shuffled[views] = copies[views[np.random.default_rng(0).permutation(len(views))]]
    wrong = localise_trajectory(shuffled, poses, COSINE)
    summary = summarise({"shuffled": wrong}, "cosine", "global")
    assert summary["within_one"]["mean"] < 0.7 and summary["abs_error"]["mean"] > 1.0
    for method in ("tracker", "tracker_no_lost"):  # odometry keeps the tracker beside the truth whatever it sees
        summary = summarise({"shuffled": wrong}, "cosine", method)
        assert summary["within_one"]["mean"] > 0.9 and summary["exact"]["mean"] < 0.7, method


def test_a_trajectory_of_nodes_only_has_nothing_to_localise():
    poses = np.column_stack([np.arange(3) * 1.5, np.zeros(3), np.zeros(3)])  # every frame a node
    assert localise_trajectory(torch.randn(3, 4, 16, 16), poses, COSINE) is None


def test_route_eval_on_the_shared_data_localises_every_go_stanford_trajectory(shared_data, tmp_path, capsys):
    out = tmp_path / "route"
    assert main(["route-eval", "--datasets", "go_stanford,scand_odom", "--out", str(out)]) == 0
    assert "skipping scand_odom" in capsys.readouterr().out  # odometry only: no frames to localise
    report = json.loads((out / "route_localisation.json").read_text())
    every = sorted(p.name for p in (shared_data / "go_stanford").iterdir() if p.is_dir())
    assert sorted(report["trajectories"]["go_stanford"]) == every
    trained = distance_trained_on(DEFAULT_GOAL_DISTANCE)  # the embedded distance's real runs: not measured on
    assert report["left_out"] == [f"go_stanford/{n}" for n in every if n in trained]
    records = report["trajectories"]["go_stanford"]
    assert all(("learned" in records[n]["localised"]) == (n not in trained) for n in every)
    for score in ("cosine", "learned"):
        runs = every if score == "cosine" else [n for n in every if n not in trained]
        for method in METHODS:
            row = report["summary"]["go_stanford"][score][method]
            assert row["trajectories"] == len(runs) and row["views"] == sum(len(records[n]["views"]) for n in runs)
            assert 0 <= row["within_one"]["low"] <= row["within_one"]["mean"] <= row["within_one"]["high"] <= 1
            assert row["exact"]["mean"] <= row["within_one"]["mean"]
    assert report["summary"]["go_stanford"]["cosine"]["global"]["views"] > 100
    page = (out / "route_localisation.md").read_text()
    assert "| go_stanford | learned | tracker |" in page and "within one node in >= 0.90 of the views" in page
    assert (out / "route_localisation.png").stat().st_size > 10_000
