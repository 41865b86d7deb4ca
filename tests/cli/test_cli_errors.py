"""Every user mistake at the command line ends in exit code 2 and one line naming it, no traceback."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from nwm_core.checkpoint import checkpoint_paths


@pytest.fixture(scope="module")
def files(tmp_path_factory, checkpoint):
    root = tmp_path_factory.mktemp("cli")
    corrupt_bag = root / "corrupt_bag"
    corrupt_bag.mkdir()
    (corrupt_bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    (corrupt_bag / "corrupt_bag.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    _, sidecar = checkpoint_paths(checkpoint)
    evil = root / "evil.safetensors"
    evil.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    (root / "evil.json").write_text(sidecar.read_text())
    sample = Path(__file__).resolve().parents[2] / "bags" / "sample_synthetic"
    return {"root": root, "corrupt_bag": corrupt_bag, "evil": evil, "sample": sample}


CASES = {
    "convert: missing source": (["bag", "convert", "{root}/missing", "{root}/out"], "not found"),
    "convert: not a recording": (["bag", "convert", "{root}", "{root}/out2"], "not a GNM folder"),
    "convert: corrupt bag": (["bag", "convert", "{corrupt_bag}", "{root}/out3"], "corrupt_bag"),
    "replay: bad remap": (["bag", "replay", "{corrupt_bag}", "--remap", "image"], "bad remap"),
    "replay: negative rate": (["bag", "replay", "{corrupt_bag}", "--rate", "-1"], "rate must be >= 0"),
    "predict: zero horizon": (["bag", "predict", "{corrupt_bag}", "--horizon", "0"], "--horizon"),
    "predict: pickle renamed to .safetensors": (["bag", "predict", "{sample}", "--checkpoint", "{evil}"], "evil"),
    "demo: missing checkpoint": (["demo", "--checkpoint", "{root}/none.safetensors"], "none"),
    "synth: zero trajectories": (["data", "synth", "--out", "{root}/s", "--trajectories", "0"], "at least 1"),
    "nav-eval: unknown method": (["nav-eval", "--methods", "cem,teleport", "--out", "{root}/nav"], "unknown teleport"),
    "tune-serving: pickle renamed to .safetensors": (["tune-serving", "--checkpoint", "{evil}"], "evil"),
    "navigate: missing checkpoint": (["navigate", "--checkpoint", "{root}/none.safetensors"], "none"),
    "sim: start pose of two numbers": (["sim", "--", "--ros-args", "-p", "start_pose:=[1.0, 2.0]"],
                                       "start_pose must be"),
}


@pytest.mark.parametrize("case", CASES)
def test_cli_mistake_is_one_line_and_exit_code_2(files, case):
    argv, expected = CASES[case]
    argv = [word.format(**files) for word in argv]
    result = subprocess.run([sys.executable, "-m", "nwm_ros.cli", *argv], capture_output=True, text=True, timeout=300)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith("nwm ") and expected in lines[0], result.stderr
    assert "Traceback" not in result.stderr
