"""`nwm action-eval`: one table for several checkpoints, on the split asked for."""

import json

import pytest

from nwm_core.cli import main
from nwm_core.data.splits import ADOPTION_ROUND_WORLDS, ADOPTION_SEED, COUNTERFACTUAL_SEED, SERVING_SEED
from nwm_core.evaluate.action_eval import world_count
from nwm_core.evaluate.counterfactual import TEST_START_HISTORY, TEST_WORLDS
from nwm_core.model import ModelConfig, WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import TrainedModel, load_trained_model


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


def test_action_eval_pairs_checkpoints_of_different_histories_on_one_set_of_starts(checkpoint, tmp_path):
    short = load_trained_model(checkpoint)
    short.serving["history_frames"] = 1
    short_path = str(short.save(tmp_path / "short"))
    code = main(["action-eval", "--checkpoint", checkpoint, "--checkpoint", short_path, "--checkpoint", checkpoint,
                 "--worlds", "2", "--euler-steps", "1", "--split", "adoption", "--json", str(tmp_path / "r.json"),
                 "--markdown", str(tmp_path / "t.md")])
    assert code == 0
    result = json.loads((tmp_path / "r.json").read_text())
    first, second, again = result["tiny"], result["short"], result[checkpoint]
    assert first["first_world_seed"] == ADOPTION_SEED and (first["history"], second["history"]) == (4, 1)
    assert first["start_history"] == second["start_history"] == 4
    assert first["starts"] == second["starts"] > 0 and "gain_over_first" not in first
    # the same model on the same starts and noise gains exactly nothing, in every resampling
    assert all(again["gain_over_first"][h][k] == {"mean": 0.0, "low": 0.0, "high": 0.0}
               for h in ("1s", "2s") for k in ("pair_accuracy", "fan_accuracy"))
    gain = second["gain_over_first"]["2s"]["pair_accuracy"]["mean"]
    assert gain == pytest.approx(second["2s"]["pair_accuracy"]["mean"] - first["2s"]["pair_accuracy"]["mean"])
    text = (tmp_path / "t.md").read_text()
    assert "| gain over tiny |" in text and "| short |" in text


def test_action_eval_refuses_checkpoints_on_different_representations(checkpoint, tmp_path, capsys):
    ae = load_representation("ae")  # the embedded autoencoder: other latents than the pixel one's
    model = WorldModel(ModelConfig.preset("tiny", latent_channels=ae.channels))
    other_path = str(TrainedModel(model, ae, "ae").save(tmp_path / "other"))
    assert main(["action-eval", "--checkpoint", checkpoint, "--checkpoint", other_path]) == 2
    assert "one representation; these use ae, pixel" in capsys.readouterr().err


def test_each_adoption_round_reads_its_own_worlds_and_the_test_worlds_fixed_starts(checkpoint, tmp_path, capsys):
    common = ["action-eval", "--checkpoint", checkpoint, "--worlds", "1", "--euler-steps", "1", "--history", "1"]
    assert main(common + ["--split", "adoption", "--round", "1", "--json", str(tmp_path / "a.json")]) == 0
    adoption = json.loads((tmp_path / "a.json").read_text())["tiny"]
    assert adoption["first_world_seed"] == ADOPTION_SEED + ADOPTION_ROUND_WORLDS and adoption["start_history"] == 1
    # the test worlds' starts are drawn for TEST_START_HISTORY frames, as `nwm eval` draws them
    assert main(common + ["--split", "test", "--json", str(tmp_path / "t.json")]) == 0
    test = json.loads((tmp_path / "t.json").read_text())["tiny"]
    assert test["first_world_seed"] == COUNTERFACTUAL_SEED
    assert (test["start_history"], test["history"]) == (TEST_START_HISTORY, 1)
    capsys.readouterr()
    assert main(common + ["--split", "tuning", "--round", "1"]) == 2
    assert "--round picks adoption worlds; the tuning worlds have no rounds" in capsys.readouterr().err


def test_held_out_splits_default_to_the_protocols_worlds_and_a_count_below_one_is_refused(capsys):
    assert [world_count(split, None) for split in ("tuning", "test", "adoption")] == [24, TEST_WORLDS, TEST_WORLDS]
    assert world_count("test", 3) == 3
    assert main(["action-eval", "--worlds", "0"]) == 2
    assert "--worlds must be at least 1, got 0" in capsys.readouterr().err
