"""`nwm action-eval`: one table for several checkpoints, on the split asked for."""

import json

from nwm_core.cli import main
from nwm_core.data.splits import SERVING_SEED


def test_action_eval_writes_one_row_per_checkpoint_on_the_tuning_worlds(checkpoint, tmp_path, capsys):
    out = tmp_path / "table.md"
    code = main(["action-eval", "--checkpoint", checkpoint, "--checkpoint", checkpoint, "--worlds", "1",
                 "--euler-steps", "1", "--history", "1", "--json", str(tmp_path / "r.json"), "--markdown", str(out)])
    assert code == 0
    text = out.read_text()
    assert f"seeds {SERVING_SEED}+" in text and text.count("| tiny |") == 1 and f"| {checkpoint} |" in text
    result = json.loads((tmp_path / "r.json").read_text())["tiny"]
    assert result["first_world_seed"] == SERVING_SEED and 0 <= result["2s"]["pair_accuracy"]["mean"] <= 1
    assert main(["action-eval", "--checkpoint", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
