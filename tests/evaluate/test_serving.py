"""Serving tuning: the rule picks what its own measurements say, on worlds of its own."""

import torch

import nwm_core.evaluate.serving as serving
from nwm_core.cli import main
from nwm_core.data.splits import SERVING_SEED
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel


def tiny_trained(train_history: int) -> TrainedModel:
    torch.manual_seed(0)
    pixel = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=pixel.channels, width=32, heads=2, head_width=32,
                                          head_heads=2, anchor="yaw_warp")).eval()
    return TrainedModel(model, pixel, "pixel", training={"arguments": {"history": train_history}})


def test_tune_serving_picks_the_cheapest_euler_count_shortest_history_and_unseen_columns_by_pair_accuracy(monkeypatch):
    monkeypatch.setattr(serving, "TUNING_WORLDS", 2)
    monkeypatch.setattr(serving, "EULER_CHOICES", (1, 2))
    monkeypatch.setattr(serving, "HISTORY_CHOICES", (1, 2))
    trained = tiny_trained(train_history=2)
    chosen, measured = serving.tune_serving(trained, tolerance=0.02, limit=4)
    assert measured["data"]["fan_worlds"] == [SERVING_SEED, SERVING_SEED + 1]
    euler = measured["euler_steps"]
    best = max(v["pair_accuracy"] for v in euler.values())
    assert chosen["euler_steps"] == min(e for e, v in euler.items() if v["pair_accuracy"] >= best - 0.02)
    history = measured["history_frames_at_chosen_steps"]
    best_h = max(v["pair_accuracy"] for v in history.values())
    assert chosen["history_frames"] == min(h for h, v in history.items() if v["pair_accuracy"] >= best_h - 0.02)
    unseen = measured["unseen_columns"]
    chosen_steps = {k: v for k, v in euler[chosen["euler_steps"]].items() if k != "query_ms_32_candidates"}
    assert unseen["predicted"] == chosen_steps  # at the chosen Euler count and the training history
    assert chosen["hide_unseen"] == (unseen["hidden"]["pair_accuracy"] > unseen["predicted"]["pair_accuracy"] + 0.02)
    assert unseen["hidden"]["latent_cos"] != unseen["predicted"]["latent_cos"]  # the hidden run really hid
    # histories are measured as served: with hiding chosen, the training history's entry is the hidden one
    assert history[2] == (unseen["hidden"] if chosen["hide_unseen"] else unseen["predicted"])
    for v in [*euler.values(), *history.values(), *unseen.values()]:
        assert 0 <= v["pair_accuracy"] <= 1 and v["sharpness"] > 0 and v["latent_cos"] > 0


def test_a_history_fixed_by_the_caller_is_served_and_the_euler_count_is_tuned_at_it(monkeypatch):
    monkeypatch.setattr(serving, "TUNING_WORLDS", 2)
    monkeypatch.setattr(serving, "EULER_CHOICES", (1, 2))
    measured_at = []
    real_measure = serving.counterfactual_accuracy
    monkeypatch.setattr(serving, "counterfactual_accuracy",
                        lambda *a, **k: measured_at.append(k["history"]) or real_measure(*a, **k))
    chosen, measured = serving.tune_serving(tiny_trained(train_history=2), tolerance=0.02, limit=4, history=3)
    assert chosen["history_frames"] == 3 and set(measured["history_frames_at_chosen_steps"]) == {3}
    assert set(measured_at) == {3} and len(measured_at) == 3  # Euler 1 and 2, then the unseen columns hidden
    assert "history 3, fixed by the caller" in measured["rule"] and measured["train_history"] == 2


def test_tune_serving_refuses_a_history_under_one_frame(checkpoint, capsys):
    assert main(["tune-serving", "--checkpoint", checkpoint, "--history", "0"]) == 2
    assert "--history must be at least 1 frame, got 0" in capsys.readouterr().err
