"""The learned goal distance: checkpoint checks, the goal score it gives CEM, and a few seconds of training."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nwm_core.cli import main
from nwm_core.data.splits import NAV_TUNING_SEED
from nwm_core.errors import CheckpointError, RequestError
from nwm_core.planning.cem import PlanConfig, goal_scorer
from nwm_core.planning.learned_distance import DistanceConfig, GoalDistance, load_goal_distance


def test_a_saved_goal_distance_loads_back_and_refuses_what_it_does_not_fit(tmp_path):
    torch.manual_seed(0)
    model = GoalDistance(DistanceConfig(width=8, arrival_m=0.3))
    model.save(tmp_path / "d", {"note": "test"})
    loaded = load_goal_distance(tmp_path / "d", representation="ae")
    z, g = torch.randn(5, 12, 16, 16), torch.randn(12, 16, 16)
    assert torch.equal(loaded(z, g), model.eval()(z, g)) and (loaded(z, g) >= 0).all()
    assert loaded.cfg.arrival_m == 0.3
    with pytest.raises(CheckpointError, match="representation 'ae'"):
        load_goal_distance(tmp_path / "d", representation="dinov2")
    sidecar = json.loads((tmp_path / "d.json").read_text())
    (tmp_path / "w.json").write_text(json.dumps({**sidecar, "config": {**sidecar["config"], "kind": "other"}}))
    (tmp_path / "w.safetensors").write_bytes((tmp_path / "d.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="not a goal-distance checkpoint"):
        load_goal_distance(tmp_path / "w")
    with pytest.raises(RequestError, match="views and goals"):
        loaded(torch.randn(2, 8, 16, 16), g)


def test_goal_scorer_needs_a_distance_for_learned_and_reads_it():
    with pytest.raises(RequestError, match="goal distance"):
        goal_scorer(PlanConfig(goal_score="learned"))
    score = goal_scorer(PlanConfig(goal_score="learned"), lambda z, g: (z - g).abs().mean((1, 2, 3)))
    z = torch.zeros(3, 12, 16, 16)
    z[1] += 1.0
    assert score(z, torch.zeros(12, 16, 16)).tolist() == [0.0, 1.0, 0.0]
    with pytest.raises(RequestError, match="goal_score"):
        PlanConfig(goal_score="euclid")


def test_train_distance_writes_a_checkpoint_that_ranks_held_out_pairs(tmp_path):
    out = tmp_path / "gd"
    argv = ["train-distance", "--worlds", "3", "--val-worlds", "1", "--goals", "2", "--views", "16", "--steps", "60",
            "--minutes", "1", "--threads", "1", "--width", "16", "--calibration-tasks", "2", "--out", str(out),
            "--state-dir", str(tmp_path)]
    assert main(argv) == 0
    model = load_goal_distance(out, representation="ae")
    training = json.loads((tmp_path / "gd.json").read_text())["config"]["training"]
    assert training["train_pairs"] == 3 * 2 * 16 and training["validation"]["pairs"] == 2 * 16
    assert np.isfinite(training["validation"]["mae_m"])
    from nwm_core.model.precision import native_bfloat16

    assert training["bfloat16_autocast"] == native_bfloat16()  # --precision auto: bfloat16 only where it is native
    arrival = training["arrival"]  # calibrated on the navigation tuning split, stored as the config's threshold
    assert arrival["first_seed"] == NAV_TUNING_SEED and model.cfg.arrival_m == pytest.approx(arrival["arrival_m"])
    assert main(argv) == 0  # the second run reads the cached pairs (same data arguments)
    assert load_goal_distance(out).cfg.width == model.cfg.width == 16


def test_pair_caches_grow_by_the_new_worlds_only_and_training_keeps_its_best_validation(tmp_path):
    from nwm_core.representation import load_representation
    from nwm_core.train.distance import cached_pairs, encode_pairs

    representation = load_representation("ae")
    cached_pairs(tmp_path / "train_1.safetensors", representation, 0, 1, 1, 8, "one")
    grown = cached_pairs(tmp_path / "train_2.safetensors", representation, 0, 2, 1, 8, "two", workers=2)
    direct = encode_pairs(representation, 0, 2, 1, 8, "direct")
    assert grown.keys() == direct.keys()
    for key in direct:  # the prefix and the new world, offsets and all, as if rendered in one go
        assert torch.equal(grown[key], direct[key]), key
    assert grown["goal_index"].tolist() == [0] * 8 + [1] * 8 and grown["world"].tolist() == [0] * 8 + [1] * 8

    out = tmp_path / "gd"
    argv = ["train-distance", "--worlds", "2", "--val-worlds", "1", "--goals", "1", "--views", "8", "--steps", "500",
            "--minutes", "1", "--threads", "1", "--width", "8", "--calibration-tasks", "1", "--out", str(out),
            "--state-dir", str(tmp_path), "--lr", "0.05"]
    assert main(argv) == 0
    training = json.loads((tmp_path / "gd.json").read_text())["config"]["training"]
    log = [json.loads(line) for line in (tmp_path / "gd.train.jsonl").read_text().splitlines()]
    best = max(log, key=lambda r: r["spearman"])
    assert training["best_step"] == best["step"] and training["validation"]["spearman"] == pytest.approx(
        best["spearman"])


def test_candidate_groups_rank_as_cem_ranks_and_their_loss_prefers_the_true_order(tmp_path):
    from nwm_core.train.distance import GROUP_SIZE, group_members, ranking_loss, world_pairs

    goal_frames, view_frames, owners, metres, group = world_pairs(3, 2, 4, groups=2)
    assert len(goal_frames) == 2 and len(view_frames) == len(metres) == len(group) == 2 * (4 + 2 * GROUP_SIZE)
    assert (group == -1).sum() == 8 and sorted(set(group) - {-1}) == [0, 1, 2, 3]
    members = group_members(torch.from_numpy(group))
    assert members.shape == (4, GROUP_SIZE) and all(len(set(owners[m.numpy()])) == 1 for m in members)
    assert np.ptp(metres[members[0].numpy()]) > 0.1  # a group's candidates are not all equally far

    truth = torch.tensor([[0.5, 1.0, 2.0, 4.0]])
    right, reversed_ = torch.log1p(truth), torch.log1p(truth).flip(-1)
    assert ranking_loss(right, truth) < 0.05 < 5.0 < ranking_loss(reversed_, truth)
    assert ranking_loss(torch.zeros(1, 4), torch.ones(1, 4)) == 0  # no pair far enough apart: nothing to rank

    out = tmp_path / "gd"
    argv = ["train-distance", "--worlds", "2", "--val-worlds", "1", "--goals", "1", "--views", "4", "--groups", "2",
            "--batch-size", "48", "--steps", "20", "--minutes", "1", "--threads", "1", "--width", "8",
            "--calibration-tasks", "1", "--out", str(out), "--state-dir", str(tmp_path)]
    assert main(argv) == 0
    validation = json.loads((tmp_path / "gd.json").read_text())["config"]["training"]["validation"]
    assert -1 <= validation["group_spearman"] <= 1 and validation["group_regret_m"] >= 0
