import json

import numpy as np

from nwm_core.cli import main
from nwm_core.representation import load_representation


def test_train_ae_writes_a_loadable_checkpoint_log_and_metrics(tmp_path, shared_data):
    out = tmp_path / "ae_small"
    args = ["train-ae", "--out", str(out), "--real", str(shared_data / "go_stanford"), "--synthetic", "1",
            "--steps", "4", "--batch-size", "4", "--width", "16", "--channels", "4", "--seed", "3"]
    assert main(args) == 0
    config = json.loads(out.with_suffix(".json").read_text())["config"]
    assert config["training"]["steps_done"] == 4
    assert set(config["training"]["metrics"]) == {"psnr_synthetic_heldout", "psnr_real_heldout"}
    log = [json.loads(line) for line in (tmp_path / "ae_small.train.jsonl").read_text().splitlines()]
    assert [record["step"] for record in log] == [1, 4] and all(np.isfinite(r["mse"]) for r in log)
    representation = load_representation(out)
    assert representation.encode(np.zeros((1, 64, 64, 3), np.uint8)).shape == (1, 4, 16, 16)
