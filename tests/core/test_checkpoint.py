import hashlib
import json
import pickle
from pathlib import Path

import pytest
import torch
from torch import nn

from nwm_core.checkpoint import checkpoint_paths, load_into, read_checkpoint, save_checkpoint
from nwm_core.errors import CheckpointError


def _module(width: int = 4) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, width), nn.ReLU(), nn.Linear(width, 2))


def test_round_trip_restores_weights_and_config(tmp_path):
    source = _module()
    path = save_checkpoint(tmp_path / "net", source, {"width": 4, "note": "hi"})
    assert path == tmp_path / "net.safetensors" and (tmp_path / "net.json").is_file()
    target = nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2))
    assert load_into(target, tmp_path / "net.json") == {"width": 4, "note": "hi"}
    for name, tensor in source.state_dict().items():
        torch.testing.assert_close(target.state_dict()[name], tensor)
    state, config = read_checkpoint(tmp_path / "net")
    assert set(state) == {"0.weight", "0.bias", "2.weight", "2.bias"} and config["width"] == 4


def test_sidecar_records_sha256_and_shapes(tmp_path):
    save_checkpoint(tmp_path / "net", _module(), {})
    sidecar = json.loads((tmp_path / "net.json").read_text())
    assert len(sidecar["sha256"]) == 64
    assert sidecar["tensors"]["0.weight"] == [4, 3]


@pytest.mark.parametrize("dies_in", ["tensors", "sidecar"])
def test_a_save_that_dies_midway_keeps_the_previous_checkpoint(tmp_path, monkeypatch, dies_in):
    """A training run killed while it saves its resume state must be able to --resume from the last one."""
    import nwm_core.checkpoint as checkpoint

    save_checkpoint(tmp_path / "net", _module(4), {"step": 100})
    real_save_file, real_write_text = checkpoint.save_file, Path.write_text

    def half_then_die(state, filename):
        real_save_file(state, filename)
        Path(filename).write_bytes(Path(filename).read_bytes()[: 40])  # what a kill leaves on disk
        raise KeyboardInterrupt

    def sidecar_dies(self, text, *args, **kwargs):
        real_write_text(self, text[: len(text) // 2])
        raise KeyboardInterrupt

    if dies_in == "tensors":
        monkeypatch.setattr(checkpoint, "save_file", half_then_die)
    else:
        monkeypatch.setattr(Path, "write_text", sidecar_dies)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "net", _module(8), {"step": 200})
    monkeypatch.undo()
    state, config = read_checkpoint(tmp_path / "net")
    assert config == {"step": 100} and state["0.weight"].shape == (4, 3)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["net.json", "net.safetensors"]


def test_changed_tensor_file_fails_the_sha256_check(tmp_path):
    path = save_checkpoint(tmp_path / "net", _module(), {})
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"net.safetensors: sha256 .* does not match net.json"):
        read_checkpoint(path)


def test_pickle_renamed_to_safetensors_is_refused_even_with_a_matching_sidecar(tmp_path):
    path = save_checkpoint(tmp_path / "net", _module(), {})
    path.write_bytes(pickle.dumps(_module().state_dict()))
    sidecar = json.loads((tmp_path / "net.json").read_text())
    sidecar["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()  # an attacker can recompute it
    (tmp_path / "net.json").write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError,
                       match=r"net.safetensors: not a safetensors file .* never loads pickled weights"):
        read_checkpoint(path)


def test_shape_and_name_mismatches_are_all_named(tmp_path):
    save_checkpoint(tmp_path / "net", _module(width=4), {})
    wider = nn.Sequential(nn.Linear(3, 8), nn.ReLU(), nn.Linear(8, 2))
    with pytest.raises(CheckpointError, match=r"0.weight has shape \(4, 3\), module expects \(8, 3\)"):
        load_into(wider, tmp_path / "net")
    deeper = nn.Sequential(nn.Linear(3, 4), nn.ReLU(), nn.Linear(4, 2), nn.Linear(2, 2))
    with pytest.raises(CheckpointError,
                       match=r"does not fit Sequential: missing 3.weight \(2, 2\); missing 3.bias \(2,\)"):
        load_into(deeper, tmp_path / "net")
    shallower = nn.Sequential(nn.Linear(3, 4))
    with pytest.raises(CheckpointError, match=r"unexpected 2.weight \(2, 4\)"):
        load_into(shallower, tmp_path / "net")


def test_missing_files_and_foreign_sidecar_are_clear(tmp_path):
    with pytest.raises(CheckpointError, match=r"absent.safetensors: checkpoint file not found"):
        read_checkpoint(tmp_path / "absent")
    save_checkpoint(tmp_path / "net", _module(), {})
    (tmp_path / "net.json").write_text('{"hello": 1}')
    with pytest.raises(CheckpointError, match=r"net.json: not an nwm checkpoint sidecar"):
        read_checkpoint(tmp_path / "net")


def test_paths_accept_any_of_the_three_spellings(tmp_path):
    expected = (tmp_path / "a.b.safetensors", tmp_path / "a.b.json")  # dots inside a name are kept
    assert checkpoint_paths(tmp_path / "a.b") == expected
    assert checkpoint_paths(tmp_path / "a.b.safetensors") == expected
    assert checkpoint_paths(tmp_path / "a.b.json") == expected
