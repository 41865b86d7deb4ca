import dataclasses
import json

import numpy as np
import pytest
import torch

from nwm_core.data.samples import encode_trajectory
from nwm_core.data.synth.generate import synthetic_run, synthetic_trajectory
from nwm_core.data.synth.render import Renderer
from nwm_core.data.trajectory import compose_pose, mirror_action
from nwm_core.evaluate import counterfactual as counterfactual_module
from nwm_core.evaluate.counterfactual import (FAN, LATENT_FOV_DEGREES, PAIRS, TEST_START_HISTORY, copy_last,
                                              counterfactual, accuracy_scores, counterfactual_markdown, fan_actions,
                                              fan_starts, mirror_test, model_predictor, paired_gain, score_fan,
                                              summarise_fan)
from nwm_core.ops.warp import seen_columns
from nwm_core.evaluate.protocol import EvalSet
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.representation.base import centre_square
from nwm_core.trained_model import TrainedModel

from tests.train.conftest import TINY

HISTORY = 2


@pytest.fixture(scope="module")
def pixel():
    return load_representation("pixel")


@pytest.fixture(scope="module")
def starts(pixel):
    return fan_starts(pixel, worlds=3, history=HISTORY)


def rendering_oracle(pixel, places: dict, transform=lambda a: a):
    """A predictor that renders the view after `transform(action)` from the start its history came from.

    `places` maps a history's bytes to (world, pose); rendering again, independently of the truths under test.
    """
    def predict(history, actions, seconds):
        world, pose = places[history.numpy().tobytes()]
        return pixel.encode(Renderer(world).render(compose_pose(pose, transform(actions.double().numpy()))))
    return predict


def fan_summary(starts, pixel, predict, seconds=2.0):
    return summarise_fan(starts, {"p": score_fan(starts, predict, pixel, seconds)}, seconds)["p"]


def test_fan_is_ten_named_actions_with_four_mirrored_pairs(starts):
    assert len({a.name for a in FAN}) == len(FAN) == 10
    assert set(PAIRS) == {"left_10/right_10", "left_20/right_20", "left_32/right_32", "spin_left/spin_right"}
    assert len(starts) >= 4 and len({s.episode for s in starts}) == 3
    assert all(s.history.shape == (HISTORY, 48, 16, 16) and s.truth[1.0].shape == (10, 48, 16, 16) for s in starts)
    stop = [a.name for a in FAN].index("stop")
    for s in starts:  # stopping sees the current view, which is the last history frame
        torch.testing.assert_close(s.truth[2.0][stop], s.history[-1])
        np.testing.assert_array_equal(s.truth_images[1.0][stop], s.image)


def test_an_oracle_that_renders_the_truth_discriminates_every_action(starts, pixel):
    places = {s.history[None].numpy().tobytes(): (s.world, s.pose) for s in starts}
    summary = fan_summary(starts, pixel, rendering_oracle(pixel, places))
    assert summary["fan_accuracy"]["mean"] == 1.0 and summary["pair_accuracy"]["mean"] == 1.0
    assert all(a["psnr"]["mean"] == 100.0 for a in summary["actions"].values())


def test_copy_last_is_at_chance(starts, pixel):
    summary = fan_summary(starts, pixel, copy_last)
    assert summary["fan_accuracy"]["mean"] <= 1 / len(FAN) + 1e-9
    assert summary["pair_accuracy"]["mean"] == 0.5  # identical predictions: one check of each pair is right
    assert all(p["accuracy"]["mean"] == 0.5 and p["prediction_distance"] == pytest.approx(0, abs=1e-6)
               for p in summary["pairs"].values())


def test_a_model_that_swaps_left_and_right_scores_zero_on_pairs(starts, pixel):
    places = {s.history[None].numpy().tobytes(): (s.world, s.pose) for s in starts}
    summary = fan_summary(starts, pixel, rendering_oracle(pixel, places, mirror_action))
    assert summary["pair_accuracy"]["mean"] == 0.0
    assert summary["fan_accuracy"]["mean"] == pytest.approx(2 / len(FAN))  # straight and stop are their own mirrors


def test_a_paired_gain_is_the_per_start_difference_on_the_same_starts(starts, pixel):
    places = {s.history[None].numpy().tobytes(): (s.world, s.pose) for s in starts}
    scored = {name: {2.0: score_fan(starts, predict, pixel, 2.0, image_metrics=False)} for name, predict in
              (("oracle", rendering_oracle(pixel, places)), ("copy_last", copy_last),
               ("swapped", rendering_oracle(pixel, places, mirror_action)))}
    over_copy = paired_gain(scored["oracle"], scored["copy_last"])["2s"]
    # every start: the oracle gets both checks of each pair, copy-last one, so the gain is 0.5 in every draw
    assert over_copy["pair_accuracy"] == {"mean": 0.5, "low": 0.5, "high": 0.5}
    assert all(p == {"mean": 0.5, "low": 0.5, "high": 0.5} for p in over_copy["pairs"].values())
    swapped = paired_gain(scored["swapped"], scored["oracle"])["2s"]
    assert swapped["pair_accuracy"]["mean"] == -1.0
    assert swapped["fan_accuracy"]["mean"] == pytest.approx(2 / len(FAN) - 1)
    with pytest.raises(ValueError, match="same starts"):
        paired_gain({2.0: score_fan(starts[1:], copy_last, pixel, 2.0, image_metrics=False)}, scored["oracle"])


def test_starts_drawn_for_a_longer_history_are_read_by_their_last_frames(starts, pixel):
    torch.manual_seed(0)
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=pixel.channels, width=32, heads=2, head_width=32,
                                          head_heads=2)).eval()
    trained = TrainedModel(model, pixel, "pixel", {"history_frames": 1, "euler_steps": 1})
    _, read, scores = accuracy_scores(trained, horizons=(1.0,), starts=starts)
    assert all(r.history.shape[0] == 1 and torch.equal(r.history[0], s.history[-1]) for r, s in zip(read, starts))
    last_only = [dataclasses.replace(s, history=s.history[-1:]) for s in starts]
    np.testing.assert_array_equal(accuracy_scores(trained, horizons=(1.0,), starts=last_only)[2][1.0].cross,
                                  scores[1.0].cross)
    with pytest.raises(ValueError, match=f"hold {HISTORY} history frames, 3 asked"):
        accuracy_scores(trained, horizons=(1.0,), starts=starts, history=3)


def test_seen_columns_are_what_the_last_frame_still_shows_after_each_turn():
    assert LATENT_FOV_DEGREES == pytest.approx(73.74, abs=0.01)  # the 96-px square of the 128-px, 90-degree camera
    seen = seen_columns(fan_actions(2.0)[:, 2], 16, LATENT_FOV_DEGREES)
    names = [a.name for a in FAN]
    assert seen[names.index("straight")].all() and seen[names.index("stop")].all()
    left, right = seen[names.index("left_32")], seen[names.index("right_32")]
    assert 0 < left.sum() <= 3 and left.sum() == right.sum()  # 64 of 74 degrees turned away
    assert left[-1] and not left[0] and right[0] and not right[-1]  # a left turn shows the old left edge on the right


def test_the_seen_reading_is_blind_to_a_familiar_fill_that_fools_the_whole_view(starts, pixel):
    """A predictor right where the history reaches and, in the new columns, showing what the mirrored turn would
    see (content the history showed): perfect on the seen columns, fooled on the whole view at +-64 degrees."""
    places = {s.history[None].numpy().tobytes(): (s.world, s.pose) for s in starts}
    truth, mirrored = rendering_oracle(pixel, places), rendering_oracle(pixel, places, mirror_action)

    def familiar_fill(history, actions, seconds):
        seen = seen_columns(actions[:, 2], 16, LATENT_FOV_DEGREES)[:, None, None, :]  # (K, 1, 1, G)
        return torch.where(seen, truth(history, actions, seconds), mirrored(history, actions, seconds))

    summary = fan_summary(starts, pixel, familiar_fill)
    assert summary["pair_accuracy_seen"]["mean"] == 1.0
    assert summary["pairs"]["left_32/right_32"]["accuracy"]["mean"] < 0.5
    assert summary["pair_accuracy"]["mean"] < 1.0


@pytest.fixture(scope="module")
def real_set(pixel):
    """Synthetic trajectories posing as a real dataset: one future each, and a world to render the oracle in."""
    seeds = (900, 901, 902)
    trajectories = [synthetic_trajectory(seed, 40) for seed in seeds]
    places = {}
    for seed, t in zip(seeds, trajectories):
        world = synthetic_run(seed, 40)[0]
        latents = encode_trajectory(t, pixel).latents
        places |= {latents[now - HISTORY + 1 : now + 1][None].numpy().tobytes(): (world, t.poses[now])
                   for now in range(HISTORY - 1, len(t))}
    return EvalSet("tiny_real", [encode_trajectory(t, pixel) for t in trajectories],
                   [centre_square(t.frames, 64) for t in trajectories]), places


def test_real_mirror_test_favours_a_predictor_that_knows_the_true_future(real_set, pixel):
    eval_set, places = real_set
    result = mirror_test(eval_set, rendering_oracle(pixel, places), pixel, HISTORY, 2.0, limit=12)
    assert result["n"] == 12 and result["episodes"] >= 2 and result["turning_starts"] >= 12
    assert result["psnr_gain"]["low"] > 0 and result["latent_gain"]["low"] > 0 and result["true_wins"]["mean"] == 1.0
    blind = mirror_test(eval_set, copy_last, pixel, HISTORY, 2.0, limit=12)
    assert blind["psnr_gain"]["mean"] == 0 and blind["true_wins"]["mean"] == 0  # a tie is not a win


def test_the_eval_section_is_json_markdown_and_pictures_on_starts_drawn_for_a_fixed_history(real_set, tmp_path,
                                                                                            monkeypatch):
    torch.manual_seed(0)
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=48, **TINY)).eval()
    trained = TrainedModel(model, load_representation("pixel"), "pixel")
    drawn, read = [], []

    def spy_draw(*args, **kwargs):
        starts = fan_starts(*args, **kwargs)
        drawn.append(len(starts[0].history))
        return starts

    def spy_predictor(*args):
        predict = model_predictor(*args)

        def counted(history, actions, seconds):
            read.append(history.shape[1])
            return predict(history, actions, seconds)
        return counted

    monkeypatch.setattr(counterfactual_module, "fan_starts", spy_draw)
    monkeypatch.setattr(counterfactual_module, "model_predictor", spy_predictor)
    section = counterfactual(trained, [real_set[0]], worlds=2, euler_steps=1, history=HISTORY, limit=4, out=tmp_path)
    json.dumps(section)
    # every model is scored on starts drawn for TEST_START_HISTORY frames, reading its own last HISTORY of them
    assert drawn == [TEST_START_HISTORY] and set(read) == {HISTORY} and TEST_START_HISTORY > HISTORY
    assert section["settings"]["start_history"] == TEST_START_HISTORY
    fan = section["fan"]["1s"]
    assert fan["copy_last"]["pair_accuracy"]["mean"] == 0.5 and set(fan["model"]["actions"]) == {a.name for a in FAN}
    assert section["mirror"]["tiny_real"]["2s"]["n"] == 4
    text = counterfactual_markdown(section)
    assert "### Fan @2s" in text and "| spin_left/spin_right |" in text and "| tiny_real | 1s | 4 (" in text
    assert f"starts drawn for {TEST_START_HISTORY} history frames, the model reading the last {HISTORY}" in text
    assert (tmp_path / "counterfactual_1s.png").is_file() and (tmp_path / "counterfactual_2s.png").is_file()
