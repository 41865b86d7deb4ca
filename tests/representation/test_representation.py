import json

import numpy as np
import pytest
import torch

from nwm_core.checkpoint import save_checkpoint
from nwm_core.data.gnm import read_gnm_trajectory
from nwm_core.data.synth.generate import synthetic_trajectory
from nwm_core.errors import CheckpointError, RequestError
from nwm_core.representation import load_representation
from nwm_core.representation.autoencoder import BUILTIN_WEIGHTS, ConvAutoencoder
from nwm_core.representation.base import centre_square
from nwm_core.train.ae import reconstruction_psnr


def test_pixel_is_exactly_invertible_space_to_depth():
    pixel = load_representation("pixel")
    frames = np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8)
    latents = pixel.encode(frames)
    assert latents.shape == (3, 48, 16, 16) and pixel.channels == 48
    np.testing.assert_array_equal(pixel.decode(latents), frames)
    # token (i, j) holds exactly the 4 x 4 block at rows 4i.., columns 4j.., scaled to [-1, 1]
    block = frames[0, 8:12, 20:24].astype(np.float32) / 255 * 2 - 1
    assert sorted(latents[0, :, 2, 5].tolist()) == pytest.approx(sorted(block.ravel().tolist()), abs=1e-6)


def test_frames_of_any_size_are_centre_cropped_then_resized():
    frames = np.zeros((1, 120, 160, 3), np.uint8)
    frames[:, :, 20:140] = 255  # the central 120 x 120 square is white, the side bands black
    np.testing.assert_array_equal(centre_square(frames, 64), np.full((1, 64, 64, 3), 255, np.uint8))
    tall = np.zeros((1, 100, 50, 3), np.uint8)
    tall[:, 25:75] = 200
    np.testing.assert_array_equal(centre_square(tall, 25), np.full((1, 25, 25, 3), 200, np.uint8))
    with pytest.raises(RequestError, match="images must be uint8"):
        centre_square(frames.astype(np.float32), 64)


def test_builtin_ae_loads_committed_weights_with_small_latents():
    ae = load_representation("ae")
    assert (ae.channels, ae.image_size) == (12, 64)
    assert BUILTIN_WEIGHTS.with_suffix(".safetensors").stat().st_size < 5_000_000
    latents = ae.encode(synthetic_trajectory(77, 8).frames)
    assert latents.shape == (8, 12, 16, 16)
    assert ae.decode(latents).shape == (8, 64, 64, 3)


def test_ae_latents_are_normalised_per_channel(shared_data):
    ae = load_representation("ae")
    real = read_gnm_trajectory(shared_data / "go_stanford" / "no1vc_10_1").frames
    latents = torch.cat([ae.encode(real), ae.encode(synthetic_trajectory(0, 100).frames)])
    assert latents.mean(dim=(0, 2, 3)).abs().max() < 0.5
    assert ((latents.std(dim=(0, 2, 3)) - 1).abs() < 0.5).all()


def test_ae_reconstructs_held_out_real_and_synthetic_frames(shared_data):
    ae = load_representation("ae")
    recorded = json.loads(BUILTIN_WEIGHTS.with_suffix(".json").read_text())["config"]["training"]["metrics"]
    held_out = np.concatenate([read_gnm_trajectory(shared_data / "go_stanford" / name).frames
                               for name in ("no1vc_9_1", "no1vc_10_0")])
    real = reconstruction_psnr(ae, held_out)
    assert real == pytest.approx(recorded["psnr_real_heldout"], abs=0.05)  # the committed figure is reproducible
    assert real > 22.0
    assert reconstruction_psnr(ae, synthetic_trajectory(900_123, 40).frames) > 20.0


def test_ae_checkpoint_path_and_wrong_architecture(tmp_path):
    model = ConvAutoencoder(channels=4, width=16)
    config = {"channels": 4, "width": 16, "latent_mean": [0.0] * 4, "latent_std": [1.0] * 4}
    save_checkpoint(tmp_path / "tiny", model, config)
    tiny = load_representation(tmp_path / "tiny.safetensors")
    assert tiny.encode(np.zeros((2, 30, 40, 3), np.uint8)).shape == (2, 4, 16, 16)
    save_checkpoint(tmp_path / "liar", model, dict(config, width=32))
    with pytest.raises(CheckpointError, match=r"liar.safetensors: does not fit ConvAutoencoder: .* has shape"):
        load_representation(tmp_path / "liar")


def test_unknown_representation_and_bad_latents_are_clear(tmp_path):
    with pytest.raises(CheckpointError, match="unknown representation 'clip': use pixel, ae"):
        load_representation("clip")
    with pytest.raises(RequestError, match=r"pixel: latents must have shape \(N, 48, 16, 16\), got \(1, 12, 16, 16\)"):
        load_representation("pixel").decode(torch.zeros(1, 12, 16, 16))


def test_the_serving_copy_decodes_in_bfloat16_within_the_bound_and_leaves_the_trained_decoder_alone():
    ae = load_representation("ae")
    frames = synthetic_trajectory(3, 4).frames
    latents = ae.encode(frames)
    before = ae.decode(latents)
    serving = ae.serving_copy(torch.bfloat16)
    assert serving.decoder[0].weight.dtype == torch.bfloat16 and ae.decoder is ae.model.decoder
    assert serving.model.encoder is ae.model.encoder  # encoding, and so every latent, stays float32
    torch.testing.assert_close(serving.encode(frames), latents, rtol=0, atol=0)
    half = serving.decode(latents).astype(np.float32)
    full = ae.decode(latents).astype(np.float32)
    np.testing.assert_array_equal(full, before)  # the trained decoder is untouched
    # the relative-L2 bound the model's bfloat16 path meets (tests/model/test_precision.py)
    assert np.linalg.norm(half - full) / np.linalg.norm(full) < 0.02
    assert ae.serving_copy(torch.float32).decoder is not ae.decoder  # channels-last, float32
    pixel = load_representation("pixel")
    assert pixel.serving_copy(torch.bfloat16) is pixel  # nothing to cast
