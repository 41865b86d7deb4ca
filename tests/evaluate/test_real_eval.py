"""`nwm real-eval`: episode-disjoint folds over every real trajectory, rows only on episodes a model never saw."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from nwm_core.cli import main
from nwm_core.errors import DataError
from nwm_core.data.splits import assign_folds
from nwm_core.evaluate.real_eval import Pool, _filter, summarise_pool, trained_episodes
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel

SMALL = ["--starts-per-trajectory", "1", "--candidates", "4", "--mirror-limit", "6", "--direct-samples", "6"]


def test_folds_are_whole_episodes_balanced_by_steps_and_deterministic():
    lengths = {f"e{i}": n for i, n in enumerate([120, 100, 90, 60, 30, 10, 8])}
    fold_of = assign_folds(lengths, 3)
    assert set(fold_of) == set(lengths) and set(fold_of.values()) == {0, 1, 2}
    steps = [sum(n for e, n in lengths.items() if fold_of[e] == k) for k in range(3)]
    assert max(steps) - min(steps) <= 30
    assert assign_folds(dict(reversed(list(lengths.items()))), 3) == fold_of  # a function of the episodes alone
    for bad in (1, 8):
        with pytest.raises(DataError, match="--folds"):
            assign_folds(lengths, bad)


def test_the_training_record_names_what_a_model_saw():
    record = {"data": {"go2": {"trajectories": ["a", "b", "a~mirror"]}, "synthetic": {"trajectories": 400},
                       "counterfactual": {"worlds": 2}}}
    assert trained_episodes(record) == {"a", "b"}
    assert trained_episodes({}) == set()


def test_pooled_rows_bootstrap_the_starts_of_every_fold_together():
    def pool(names, wins):
        p = Pool(episodes=set(names))
        p.mirror[2.0] = {"psnr_gain": list(wins), "latent_gain": list(wins), "true_wins": list(wins),
                         "episodes": list(names), "turning_starts": len(names), "min_turn_degrees": 15.0, "steps": 8}
        return p

    pooled = Pool()
    pooled.add(pool(["a", "a", "b"], [1.0, 1.0, 0.0]))
    pooled.add(pool(["c", "c"], [1.0, 0.0]))
    row = summarise_pool(pooled)["mirror"]["2s"]
    assert row["n"] == 5 and row["episodes"] == 3 and row["turning_starts"] == 5
    assert row["true_wins"]["mean"] == pytest.approx(3 / 5)
    assert summarise_pool(_filter(pooled, {"c"}))["mirror"]["2s"]["true_wins"]["mean"] == pytest.approx(0.5)


def _checkpoint(tmp_path, training: dict) -> str:
    torch.manual_seed(0)
    representation = load_representation("pixel")
    cfg = ModelConfig.preset("tiny", latent_channels=representation.channels, anchor="yaw_warp",
                             prediction="warp_residual")
    serving = {"history_frames": 4, "euler_steps": 1, "action_prior": "go_stanford"}
    return str(TrainedModel(WorldModel(cfg), representation, "pixel", serving, training).save(tmp_path / "m"))


def test_real_eval_on_the_shared_data_tests_every_episode_once_and_never_one_the_model_saw(shared_data, tmp_path):
    seen = ["no1vc_7_0", "go2_20250717_175049"]
    checkpoint = _checkpoint(tmp_path, {"data": {"go_stanford": {"trajectories": [seen[0], f"{seen[0]}~mirror"]},
                                                 "go2": {"trajectories": [seen[1]]}}})
    out = tmp_path / "out"
    assert main(["real-eval", "--folds", "3", "--checkpoint", checkpoint, *SMALL, "--out", str(out)]) == 0
    report = json.loads((out / "real_eval.json").read_text())
    tested = [e for fold in report["folds"].values() for e in fold["episodes"]]
    every = sorted(p.name for d in ("go_stanford", "go2") for p in (shared_data / d).iterdir() if p.is_dir())
    assert len(every) == 17 and len(tested) == len(set(tested)) == 15  # disjoint, all but the two trained on
    assert set(tested) | set(seen) == set(every) and not set(tested) & set(seen)
    assert report["trained_on"] == sorted(seen)
    assert sorted(e for f in report["folds"].values() for e in f["trained_on"]) == sorted(seen)
    rows = report["rows"]
    assert rows["pooled"]["episodes"] == sorted(tested)
    for h in ("1s", "2s"):
        folds = [rows[f"fold {k}"]["mirror"][h]["n"] for k in range(3)]
        assert rows["pooled"]["mirror"][h]["n"] == sum(folds) > 0
        assert (rows["pooled go_stanford"]["mirror"][h]["n"] + rows["pooled go2"]["mirror"][h]["n"]
                == rows["pooled"]["mirror"][h]["n"])
        direct = rows["pooled"]["direct"][h]
        assert direct["n"] > 0 and np.isfinite(direct["psnr_gain"]["mean"])
        assert direct["model_psnr"]["mean"] - direct["copy_last_psnr"]["mean"] == pytest.approx(
            direct["psnr_gain"]["mean"])
    plan = rows["pooled"]["plan"]
    assert plan["starts"] == sum(rows[f"fold {k}"]["plan"]["starts"] for k in range(3)) >= 13
    assert set(report["settings"]["data"][0].split(":")[0].split(",")[1:]) == {"fov=123.9"}  # go_stanford's camera
    text = (out / "real_eval.md").read_text()
    assert "| pooled | 15 |" in text and "nwm real-eval --folds 3" in text


def test_real_eval_refuses_conflicting_or_malformed_checkpoints(tmp_path):
    with pytest.raises(SystemExit):
        main(["real-eval", "--camera", "fisheye"])
    assert main(["real-eval", "--checkpoint", "a", "--fold-checkpoint", "b{fold}"]) == 2
    assert main(["real-eval", "--fold-checkpoint", "no_placeholder"]) == 2
