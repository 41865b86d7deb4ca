"""Real view/goal pairs for the learned goal distance: odometry targets, pairs within one run, fold hold-outs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from nwm_core.cli import main
from nwm_core.data.samples import EncodedTrajectory
from nwm_core.errors import DataError
from nwm_core.sim.goal_field import YAW_METRES
from nwm_core.train.real_pairs import odometry_metres_to_go, real_pairs, real_trajectories


def test_a_goal_ahead_is_its_distance_one_behind_costs_the_turn_and_one_turned_on_the_spot_its_yaw():
    here = np.zeros((4, 3))
    goals = np.array([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2], [0.0, 0.5, 0.0]])
    metres = odometry_metres_to_go(here, goals)
    assert metres[0] == pytest.approx(2.0)
    assert metres[1] == pytest.approx(2.0 + YAW_METRES * math.pi)  # facing away: the whole turn to face it
    assert metres[2] == pytest.approx(YAW_METRES * math.pi / 2)  # on the spot: only the yaw to match
    # half a metre to the left: half the bearing's turn (90 degrees) and half the goal's yaw (none)
    assert metres[3] == pytest.approx(0.5 + YAW_METRES * 0.5 * math.pi / 2)


def _run(name: str, poses: np.ndarray) -> EncodedTrajectory:
    return EncodedTrajectory(f"gnm:/data/{name}", torch.randn(len(poses), 4, 16, 16), poses)


def test_pairs_stay_within_their_run_and_within_reach_and_each_frame_is_stored_once():
    line = np.column_stack([np.arange(12) * 1.0, np.zeros(12), np.zeros(12)])  # 11 m straight
    runs = [_run("a", line), _run("b", line[:3])]
    pairs = real_pairs(runs, max_m=4.0)
    assert pairs.trajectories == ["a", "b"] and len(pairs.frames) == 15
    same_run = (pairs.view < 12) == (pairs.goal < 12)
    assert same_run.all()
    assert (pairs.metres <= 4.0).all() and pairs.metres.max() > 3.0
    ahead = (pairs.view < 12) & (pairs.goal == pairs.view + 4)
    assert torch.allclose(pairs.metres[ahead], torch.tensor(4.0))
    assert not ((pairs.view < 12) & (pairs.goal == pairs.view + 5)).any()  # 5 m: out of reach
    itself = pairs.view == pairs.goal
    assert itself.sum() == 15 and (pairs.metres[itself] == 0).all()


def test_a_fold_hold_out_needs_every_run_and_a_fold_that_exists():
    with pytest.raises(DataError, match="--real all"):
        real_trajectories("train", None, folds=4, hold_out=1)
    with pytest.raises(DataError, match="0-3"):
        real_trajectories("all", None, folds=4, hold_out=4)
    with pytest.raises(DataError, match="choose from"):
        real_trajectories("some", None)


def test_a_selection_with_no_run_is_refused_with_the_reason_not_a_torch_error(monkeypatch):
    import nwm_core.train.real_pairs as module

    other = _run("not_a_training_run", np.zeros((3, 3)))
    with_frames = type("Recorded", (), {"frames": np.zeros((3, 8, 8, 3), np.uint8)})()
    monkeypatch.setattr(module, "load_trajectories", lambda sources: {"gnm": [with_frames]})
    monkeypatch.setattr(module, "encode_trajectory", lambda t, representation: other)  # only its name is not "train"
    with pytest.raises(DataError, match="none of the 1 real trajectories .* is a training run"):
        real_trajectories("train", None)
    assert real_trajectories("all", None) == [other]


TINY = ["--worlds", "1", "--val-worlds", "1", "--goals", "1", "--views", "8", "--steps", "20", "--minutes", "1",
        "--threads", "1", "--width", "8", "--calibration-tasks", "1"]


def test_fold_distances_leave_their_fold_out_and_route_eval_localises_each_run_with_the_one_that_never_saw_it(
        shared_data, tmp_path):
    from nwm_core.data.splits import GO2_TRAIN, GO_STANFORD_TRAIN

    for fold in (0, 1):
        assert main(["train-distance", *TINY, "--real", "all", "--folds", "2", "--hold-out-fold", str(fold),
                     "--out", str(tmp_path / f"fold{fold}" / "gd"), "--state-dir", str(tmp_path)]) == 0
    seen = [set(json.loads((tmp_path / f"fold{k}" / "gd.json").read_text())["config"]["training"]["data"]["real"]
                ["trajectories"]) for k in (0, 1)]
    every = {p.name for d in ("go_stanford", "go2") for p in (shared_data / d).iterdir() if p.is_dir()}
    assert seen[0] and seen[1] and not seen[0] & seen[1] and seen[0] | seen[1] == every  # two disjoint folds

    out = tmp_path / "route"
    assert main(["route-eval", "--datasets", "go_stanford", "--scores", "learned", "--folds", "2",
                 "--fold-goal-distance", str(tmp_path / "fold{fold}" / "gd"), "--out", str(out)]) == 0
    report = json.loads((out / "route_localisation.json").read_text())
    assert report["left_out"] == [] and report["summary"]["go_stanford"]["learned"]["global"]["trajectories"] == 4
    assert [set(d["trained_on"]) for d in report["goal_distance"]] == seen

    # one distance trained on the world model's training runs: those runs are left out of its rows
    assert main(["train-distance", *TINY, "--real", "train", "--out", str(tmp_path / "train" / "gd"),
                 "--state-dir", str(tmp_path)]) == 0
    trained = set(json.loads((tmp_path / "train" / "gd.json").read_text())["config"]["training"]["data"]["real"]
                  ["trajectories"])
    assert trained == set(GO_STANFORD_TRAIN) | set(GO2_TRAIN)
    assert main(["route-eval", "--datasets", "go_stanford", "--goal-distance", str(tmp_path / "train" / "gd"),
                 "--out", str(out)]) == 0
    report = json.loads((out / "route_localisation.json").read_text())
    assert sorted(report["left_out"]) == sorted(f"go_stanford/{n}" for n in GO_STANFORD_TRAIN)
    rows = report["summary"]["go_stanford"]
    assert rows["learned"]["global"]["trajectories"] == 4 - len(GO_STANFORD_TRAIN)
    assert rows["cosine"]["global"]["trajectories"] == 4  # the cosine trained on nothing: every run
    assert "Left out of the learned rows" in (out / "route_localisation.md").read_text()


def test_route_eval_refuses_a_fold_pattern_without_its_place_or_beside_a_single_distance(tmp_path, capsys):
    assert main(["route-eval", "--fold-goal-distance", str(tmp_path / "gd"), "--out", str(tmp_path)]) == 2
    assert "needs {fold}" in capsys.readouterr().err
    assert main(["route-eval", "--fold-goal-distance", str(tmp_path / "f{fold}"), "--goal-distance",
                 str(tmp_path / "gd"), "--out", str(tmp_path)]) == 2
    assert "not both" in capsys.readouterr().err


def test_a_node_group_is_one_view_against_goals_of_its_own_run():
    line = np.column_stack([np.arange(12) * 1.0, np.zeros(12), np.zeros(12)])
    pairs = real_pairs([_run("a", line), _run("b", line[:5])], max_m=4.0)
    groups = pairs.groups(200, 16, torch.Generator().manual_seed(0))
    assert groups.shape == (200, 16)
    views = pairs.view[groups]
    assert (views == views[:, :1]).all()  # one view per group
    assert ((pairs.goal[groups] < 12) == (views < 12)).all()  # its goals from its own run
    assert len(set(views[:, 0].tolist())) > 12  # views of both runs are drawn
    assert (pairs.metres[groups].amax(1) - pairs.metres[groups].amin(1)).mean() > 1.0  # goals near and far
