"""The camera model: a history's own field of view places every warp, and without one nothing changed."""

import math
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from nwm_core.errors import RequestError
from nwm_core.flow import flow_matching_loss, sample
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.ops.warp import pose_warp_matrix, seen_fraction, yaw_warp_matrix

from .camera_golden import CONFIG, outputs, seeded_model

GOLDEN = Path(__file__).parent / "data" / "camera_default.safetensors"


def test_without_a_field_of_view_every_output_is_as_before_the_camera_model():
    """The golden outputs are bit-identical on the CPU that recorded them; another CPU's float32 kernels sum in
    another order (an AMD EPYC without AVX-512 reads 2e-6 off), so the comparison is float32 rounding
    (`assert_close`'s float32 defaults), while any change of behaviour moves them by orders of magnitude more:
    the same model with the warp's field of view at 100 degrees is checked to miss them."""
    golden, now = load_file(str(GOLDEN)), outputs()
    assert set(golden) == set(now)
    for name, value in now.items():
        torch.testing.assert_close(value, golden[name], msg=lambda m, name=name: f"{name}: {m}")
    with pytest.MonkeyPatch.context() as patch:  # another camera: the same comparison must fail
        patch.setitem(CONFIG, "fov_degrees", 100.0)
        wider = outputs()
    with pytest.raises(AssertionError):
        torch.testing.assert_close(wider["velocity"], golden["velocity"])


def test_per_row_fields_of_view_equal_the_one_camera_warps_row_by_row():
    dtheta = torch.tensor([0.5, -0.3, 0.9, 0.0])
    fovs = torch.tensor([60.0, 73.74, 100.0, 120.0])
    actions = torch.stack([torch.full((4,), 0.4), torch.full((4,), 0.1), dtheta], 1)
    for warp, args in ((yaw_warp_matrix, (dtheta,)), (pose_warp_matrix, (actions,))):
        extra = (2.0,) if warp is pose_warp_matrix else ()
        rows = warp(*args, 16, fovs, *extra)
        for i, fov in enumerate(fovs.tolist()):
            single = warp(*(a[i : i + 1] for a in args), 16, fov, *extra)
            torch.testing.assert_close(rows[i : i + 1], single, rtol=0, atol=2e-5)
    broadcast = yaw_warp_matrix(dtheta, 16, torch.tensor([100.0]))  # (1,) serves every row
    torch.testing.assert_close(broadcast, yaw_warp_matrix(dtheta, 16, 100.0), rtol=0, atol=2e-5)


def test_a_wider_camera_moves_content_by_fewer_columns():
    """A left turn of 20 degrees: new column 8 reads old column 8 - f tan(phi + 20 deg), f = 8 / tan(fov / 2):
    about 3.8 columns further left at 73.74 degrees, 1.6 at 120."""
    turn = torch.tensor([0.35])
    for fov in (73.74, 120.0):
        matrix = yaw_warp_matrix(turn, 16, torch.tensor([fov]))[0]  # (G, G)
        read = (matrix[8] * (torch.arange(16) + 0.5)).sum() / matrix[8].sum()  # the old column new column 8 reads
        focal = 8 / math.tan(math.radians(fov) / 2)
        expected = 8 - focal * math.tan(math.atan(-0.5 / focal) + 0.35)
        assert read.item() == pytest.approx(expected, abs=1e-4)
        assert 8.5 - read.item() == pytest.approx({73.74: 3.84, 120.0: 1.64}[fov], abs=0.02)
    assert seen_fraction(turn, 16, torch.tensor([120.0])).sum() > seen_fraction(turn, 16, 73.74).sum() + 0.5


@torch.no_grad()
def test_the_cache_carries_each_historys_camera_through_queries_samples_and_the_loss():
    model = seeded_model()
    g = torch.Generator().manual_seed(0)
    history = torch.randn(2, 3, 4, 16, 16, generator=g)
    x, t = torch.randn(2, 4, 16, 16, generator=g), torch.rand(2, generator=g)
    action, horizon = torch.tensor([[0.5, 0.1, 0.6], [0.3, -0.2, -0.9]]), torch.tensor([1.0, 2.0])
    fov = torch.tensor([60.0, 110.0])
    both = model.velocity(x, t, action, horizon, model.build_cache(history, fov))
    for i in range(2):
        alone = model.velocity(x[i : i + 1], t[i : i + 1], action[i : i + 1], horizon[i : i + 1],
                               model.build_cache(history[i : i + 1], fov[i : i + 1]))
        torch.testing.assert_close(both[i : i + 1], alone, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(both, model.velocity_uncached(x, t, action, horizon, history, fov_degrees=fov),
                               rtol=1e-4, atol=1e-5)
    default = model.velocity(x, t, action, horizon, model.build_cache(history))
    same_as_config = model.velocity(x, t, action, horizon, model.build_cache(history, torch.tensor([73.74])))
    torch.testing.assert_close(same_as_config, default, rtol=1e-4, atol=1e-5)
    assert (both - default).abs().max() > 1e-2  # another camera, another warp
    cache = model.build_cache(history[:1], torch.tensor([110.0]))
    assert torch.equal(cache.fork(3).fov_degrees, torch.tensor([110.0]))
    assert cache.with_fov(None).fov_degrees is None and cache.fov_degrees is not None  # a copy, not the cache
    wide = sample(model, cache, action, horizon, 1, torch.Generator().manual_seed(1), hide_unseen=True)
    narrow = sample(model, cache.with_fov(torch.tensor([60.0])), action, horizon, 1,
                    torch.Generator().manual_seed(1), hide_unseen=True)
    assert (wide - narrow).abs().max() > 1e-2
    loss = [flow_matching_loss(model, x, history, action, horizon, torch.Generator().manual_seed(4),
                               unseen_weight=0.2, fov_degrees=f) for f in (None, torch.tensor([73.74]), fov)]
    torch.testing.assert_close(loss[1], loss[0], rtol=1e-4, atol=1e-6)
    assert abs(loss[2] - loss[0]) > 1e-4


@pytest.mark.parametrize("fov, reason", [(torch.tensor([float("nan")]), "finite"), (torch.tensor([180.0]), "finite"),
                                         (torch.tensor([0.0]), "finite"), (torch.tensor([60.0, 70.0, 80.0]), "shape"),
                                         (torch.tensor([[60.0]]), "shape")])
def test_a_bad_field_of_view_is_refused_by_name(fov, reason):
    model = seeded_model()
    history = torch.zeros(2, 3, 4, 16, 16)
    with pytest.raises(RequestError, match=reason):
        model.build_cache(history, fov)


def test_a_checkpoint_records_the_cameras_it_was_trained_on_and_loading_checks_them(tmp_path):
    import json

    from nwm_core.errors import CheckpointError
    from nwm_core.representation import load_representation
    from nwm_core.trained_model import TrainedModel, load_trained_model

    representation = load_representation("pixel")
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=representation.channels))
    cameras = {"synthetic": [73.7398], "go2": [101.5]}
    path = TrainedModel(model, representation, "pixel", cameras=cameras).save(tmp_path / "m")
    assert load_trained_model(path).cameras == cameras
    sidecar = tmp_path / "m.json"
    for bad in ({"go2": [190.0]}, {"go2": []}, {"go2": ["wide"]}, ["go2"], {"go2": [float("nan")]}):
        record = json.loads(sidecar.read_text())
        record["config"]["cameras"] = bad
        sidecar.write_text(json.dumps(record))
        with pytest.raises(CheckpointError, match="cameras"):
            load_trained_model(path)
    record["config"].pop("cameras")  # a checkpoint from before the camera model: trained on the configured one
    sidecar.write_text(json.dumps(record))
    assert load_trained_model(path).cameras == {}
