"""Two CPU processes under torchrun (gloo) train a couple of steps and write one checkpoint."""

import json
import os
import subprocess
import sys

from nwm_core.trained_model import load_trained_model

from tests.train.conftest import TINY_FLAGS


def test_ddp_two_processes_on_cpu(tmp_path):
    out = tmp_path / "ddp" / "model"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "nwm_core.cli", "train", "--data", "synth:2@0@24", "--representation", "pixel", "--history", "2",
               "--max-horizon", "4", "--batch-size", "4", "--steps", "2", "--log-every", "1", "--threads", "1",
               "--out", str(out), *TINY_FLAGS]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    trained = load_trained_model(out)
    assert trained.training["world_size"] == 2 and trained.training["step"] == 2
    log = [json.loads(line) for line in out.with_name("model.train.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2]  # one log: only rank 0 writes
