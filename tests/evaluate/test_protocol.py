import numpy as np
import pytest
import torch

from nwm_core.data.samples import encode_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.evaluate.metrics import latent_distance
from nwm_core.evaluate.protocol import EvalSet, choose_anchors, make_batch
from nwm_core.evaluate.report import markdown, summarise
from nwm_core.evaluate.run import evaluate_model
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.planning.poses import compose_steps
from nwm_core.representation import load_representation
from nwm_core.representation.base import centre_square
from nwm_core.trained_model import TrainedModel

from tests.train.conftest import TINY


@pytest.fixture(scope="module")
def eval_set():
    pixel = load_representation("pixel")
    trajectories = [synthetic_trajectory(seed, steps) for seed, steps in ((900, 30), (901, 9), (902, 14))]
    return EvalSet("synthetic", [encode_trajectory(t, pixel) for t in trajectories],
                   [centre_square(t.frames, 64) for t in trajectories])


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=48, **TINY)).eval()
    for p in model.parameters():  # not zero-initialised: the action must change the output
        p.data.normal_(0, 0.05)
    return TrainedModel(model, load_representation("pixel"), "pixel")


def test_anchors_skip_and_count_trajectories_too_short_for_a_horizon(eval_set):
    anchors = choose_anchors(eval_set, history=4, horizons=[4, 8, 16], limit=50)
    assert anchors.skipped == {4: [], 8: ["synth_00901"], 16: ["synth_00901", "synth_00902"]}
    for steps, chosen in anchors.chosen.items():
        lengths = [len(t) for t in eval_set.trajectories]
        assert chosen and all(now >= 3 and now + steps < lengths[k] for k, now in chosen)
    assert {k for k, _ in anchors.chosen[16]} == {0}
    assert len(choose_anchors(eval_set, 4, [4], limit=5).chosen[4]) == 5


def test_step_actions_compose_to_the_direct_endpoint(eval_set):
    anchors = choose_anchors(eval_set, 4, [8], 6).chosen[8]
    batch = make_batch(eval_set, anchors, history=4, steps=8)
    composed = compose_steps(batch.step_actions.double().numpy())[:, -1]
    np.testing.assert_allclose(composed, batch.endpoint.double().numpy(), atol=1e-5)
    k, now = anchors[0]
    torch.testing.assert_close(batch.last[0], eval_set.trajectories[k].latents[now])
    torch.testing.assert_close(batch.truth[0], eval_set.trajectories[k].latents[now + 8])


def test_evaluation_computes_baselines_diagnostics_and_counts_skips(eval_set, trained):
    run = evaluate_model(trained, [eval_set], horizons=[1, 2], samples=4, euler_steps=1, history=4)
    assert run.skipped["synthetic"] == {1: [], 2: ["synth_00901"]}
    direct = run.cells[("synthetic", "direct", 1)]
    batch = make_batch(eval_set, choose_anchors(eval_set, 4, [4, 8], 4).chosen[4], 4, 4)
    np.testing.assert_allclose(direct.metrics["copy_last"]["latent_cos"], latent_distance(batch.last, batch.truth))
    assert set(direct.metrics) == {"model", "copy_last", "zero_action", "zero", "shuffle", "sign_flip", "wrong_horizon"}
    assert not np.array_equal(direct.metrics["model"]["latent_cos"], direct.metrics["sign_flip"]["latent_cos"])
    np.testing.assert_array_equal(direct.metrics["zero"]["psnr"], direct.metrics["zero_action"]["psnr"])
    again = evaluate_model(trained, [eval_set], horizons=[1], samples=4, euler_steps=1, history=4, modes=("direct",))
    np.testing.assert_array_equal(again.cells[("synthetic", "direct", 1)].metrics["model"]["psnr"],
                                  direct.metrics["model"]["psnr"])
    summary = summarise(run, (1, 2))
    cell = summary["datasets"]["synthetic"]["cells"]["rollout@2s"]
    assert cell["n"] == 4 and cell["episodes"] == len({k for k, _ in choose_anchors(eval_set, 4, [4, 8], 4).chosen[8]})
    assert summary["avg4"]["synthetic"]["copy_last"]["psnr"] == pytest.approx(np.mean(
        [summary["datasets"]["synthetic"]["cells"][c]["copy_last"]["psnr"]["mean"] for c in summary["avg4"]["cells"]]))
    assert "| synthetic | shuffle |" in markdown(summary, "test")
    assert len(run.grids["synthetic"]) == 4 and run.grids["synthetic"][0][0].shape == (4, 64, 64, 3)
