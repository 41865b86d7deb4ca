import json
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

transformers = pytest.importorskip("transformers", reason="the pretrained adapters are an optional extra")

from nwm_core.errors import CheckpointError, RequestError
from nwm_core.representation import load_representation
from nwm_core.representation.base import centre_square, to_unit_tensor
from nwm_core.representation.pretrained import IMAGENET_MEAN, IMAGENET_STD, STATS_FILE

TINY = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2)


@pytest.fixture(scope="module")
def dinov2_folder(tmp_path_factory):
    torch.manual_seed(0)
    config = transformers.Dinov2WithRegistersConfig(**TINY, intermediate_size=64, patch_size=14, image_size=224,
                                                    num_register_tokens=4)
    folder = tmp_path_factory.mktemp("dinov2")
    model = transformers.Dinov2WithRegistersModel(config)
    with torch.no_grad():  # a trained-looking affine final norm, so using it would show
        model.layernorm.weight.uniform_(0.5, 2.0)
        model.layernorm.bias.normal_()
    model.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def vjepa2_folder(tmp_path_factory):
    torch.manual_seed(0)
    config = transformers.VJEPA2Config(**TINY, crop_size=256, patch_size=16, tubelet_size=2, frames_per_clip=2,
                                       pred_hidden_size=32, pred_num_hidden_layers=1, pred_num_attention_heads=2)
    folder = tmp_path_factory.mktemp("vjepa2")
    transformers.VJEPA2Model(config).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def frames():
    return np.random.default_rng(0).integers(0, 256, (2, 120, 160, 3), dtype=np.uint8)


def _normalised(frames, size):
    return (to_unit_tensor(centre_square(frames, size)) - IMAGENET_MEAN) / IMAGENET_STD


def test_dinov2_drops_cls_and_registers_and_uses_a_non_affine_norm(dinov2_folder, frames):
    encoder = load_representation(dinov2_folder)
    latents = encoder.encode(frames)
    assert latents.shape == (2, 32, 16, 16) and encoder.image_size == 224
    model = transformers.Dinov2WithRegistersModel.from_pretrained(dinov2_folder, local_files_only=True).eval()
    with torch.no_grad():
        output = model(pixel_values=_normalised(frames, 224), output_hidden_states=True)
    def as_grid(tokens):
        return tokens.transpose(1, 2).reshape(2, 32, 16, 16)

    torch.testing.assert_close(latents, as_grid(F.layer_norm(output.hidden_states[-1][:, 5:], (32,),
                                                             eps=model.config.layer_norm_eps)), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(latents, as_grid(output.last_hidden_state[:, 5:]), atol=1e-2)  # not the affine norm
    tokens = latents.flatten(2)
    torch.testing.assert_close(tokens.mean(1), torch.zeros(2, 256), atol=1e-5, rtol=0)  # per-token zero mean


def test_vjepa2_encodes_one_tubelet_per_frame(vjepa2_folder, frames):
    encoder = load_representation(vjepa2_folder)
    latents = encoder.encode(frames)
    assert latents.shape == (2, 32, 16, 16) and encoder.image_size == 256
    model = transformers.VJEPA2Model.from_pretrained(vjepa2_folder, local_files_only=True).eval()
    clip = _normalised(frames, 256).unsqueeze(1).expand(-1, 2, -1, -1, -1)
    with torch.no_grad():
        tokens = model(pixel_values_videos=clip, skip_predictor=True).last_hidden_state
    torch.testing.assert_close(latents, tokens.transpose(1, 2).reshape(2, 32, 16, 16), atol=1e-5, rtol=1e-5)


def test_stored_statistics_normalise_and_decode_is_refused(tmp_path, dinov2_folder, frames):
    raw = load_representation(dinov2_folder).encode(frames)
    folder = tmp_path / "with_stats"
    folder.mkdir()
    for file in dinov2_folder.iterdir():
        (folder / file.name).write_bytes(file.read_bytes())
    (folder / STATS_FILE).write_text(json.dumps({"mean": [1.0] * 32, "std": [2.0] * 32}))
    encoder = load_representation(folder)
    torch.testing.assert_close(encoder.encode(frames), (raw - 1) / 2)
    with pytest.raises(RequestError, match="dinov2_with_registers: this encoder has no pixel decoder"):
        encoder.decode(torch.zeros(1, 32, 16, 16))


def test_missing_transformers_and_foreign_folders_are_clear(tmp_path, monkeypatch, dinov2_folder):
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(CheckpointError, match="model type 'bert' is not supported"):
        load_representation(tmp_path)
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(CheckpointError, match=r"need the optional package transformers==5.23.0"):
        load_representation(dinov2_folder)
