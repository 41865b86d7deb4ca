import json

import numpy as np
import pytest
import torch

from nwm_core.cli import main
from nwm_core.data.samples import EncodedTrajectory
from nwm_core.errors import DataError
from nwm_core.data.splits import episode_folds
from nwm_core.evaluate.probe import motion_probe, ridge_probe


def _pairs(seed: int = 0, episodes: int = 8, per_episode: int = 40, dims: int = 200):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(episodes * per_episode, dims))
    episode = np.repeat(np.arange(episodes), per_episode)
    return features, episode, rng


def test_features_that_linearly_determine_the_target_give_r2_near_one():
    features, episodes, rng = _pairs()
    targets = features @ rng.normal(size=(features.shape[1], 3)) + np.array([0.1, -2.0, 0.5])
    result = ridge_probe(features, targets, episodes)
    assert result["r2"].min() > 0.99


def test_shuffled_targets_give_no_r2():
    features, episodes, rng = _pairs(1)
    targets = rng.permutation(features @ rng.normal(size=(features.shape[1], 3)))
    assert ridge_probe(features, targets, episodes)["r2"].max() <= 0.05


def test_folds_are_episode_disjoint_and_balanced():
    episodes = np.repeat(np.array(["a", "b", "c", "d", "e", "f", "g"]), [50, 10, 30, 30, 20, 5, 40])
    folds = episode_folds(episodes, 3)
    assert all(len(set(folds[episodes == e])) == 1 for e in np.unique(episodes))
    assert sorted(np.bincount(folds)) == [60, 60, 65]
    features, _, rng = _pairs(2, episodes=1, per_episode=len(episodes), dims=20)
    result = ridge_probe(features, rng.normal(size=(len(episodes), 3)), episodes, folds=3)
    assert all(len(set(result["folds"][episodes == e])) == 1 for e in np.unique(episodes))


def test_too_few_episodes_is_a_clear_error_and_a_skip():
    features, episodes, rng = _pairs(3, episodes=2)
    with pytest.raises(DataError, match="2 episode"):
        ridge_probe(features, rng.normal(size=(len(features), 3)), episodes)
    short = [EncodedTrajectory(f"t{k}", torch.zeros(3, 1, 2, 2), np.zeros((3, 3))) for k in range(4)]
    report = motion_probe({"tiny": short}, gap_steps=(4,))
    assert "skipped" in report["tiny"]["4"] and report["tiny"]["4"]["pairs"] == 0


def test_latents_that_encode_the_pose_recover_the_motion():
    """Latents holding the pose (plus noise channels): the pair's latent difference holds dtheta linearly."""
    trajectories = []
    rng = np.random.default_rng(4)
    for k in range(6):
        yaw = np.cumsum(np.full(30, rng.uniform(-0.2, 0.2)))
        poses = np.column_stack([np.cumsum(0.1 * np.cos(yaw)), np.cumsum(0.1 * np.sin(yaw)), yaw])
        latents = torch.tensor(np.column_stack([poses, rng.normal(size=(30, 5))]), dtype=torch.float32)
        trajectories.append(EncodedTrajectory(f"run{k}", latents.reshape(30, 8, 1, 1), poses))
    entry = motion_probe({"arcs": trajectories}, gap_steps=(1,))["arcs"]["1"]
    assert (entry["episodes"], entry["pairs"], entry["folds"]) == (6, 174, 5)
    assert entry["r2"]["dtheta"] > 0.9


def test_probe_command_writes_json_and_markdown(tmp_path, capsys):
    json_path, md_path = tmp_path / "p.json", tmp_path / "p.md"
    code = main(["probe", "--representation", "pixel", "--data", "synth:4@930000@12", "--gaps", "1", "--folds", "3",
                 "--inner-folds", "2", "--json", str(json_path), "--markdown", str(md_path)])
    assert code == 0
    report = json.loads(json_path.read_text())
    assert report["datasets"]["synthetic"]["1"]["pairs"] == 44 and set(report["datasets"]["synthetic"]["1"]["r2"]) == {
        "dx", "dy", "dtheta"}
    assert "| synthetic | 1 (0.25 s) | 4 | 44 |" in md_path.read_text() and "R² mean" in capsys.readouterr().out


def test_probe_command_rejects_bad_settings(capsys):
    assert main(["probe", "--representation", "pixel", "--data", "synth:3@930000@8", "--gaps", "0"]) == 2
    assert "gaps must be at least one step" in capsys.readouterr().err
