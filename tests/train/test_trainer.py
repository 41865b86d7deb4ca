import json

import numpy as np
import pytest
import torch

from nwm_core.checkpoint import checkpoint_paths, read_checkpoint
from nwm_core.errors import CheckpointError, NwmError
from nwm_core.model import WorldModel
from nwm_core.representation import load_representation
from nwm_core.trained_model import load_trained_model
import nwm_core.train.trainer as trainer
from nwm_core.train.trainer import FlowLoss, World, batch_at, build_datasets, noise_generator, train


def _fixed_loss(cfg, model: WorldModel) -> float:
    """The loss on the same 3 batches and the same noise, whatever the weights."""
    samples, _ = build_datasets(cfg, load_representation(cfg.representation))
    world, loss = World(), FlowLoss(model, cfg.repa_weight)
    with torch.no_grad():
        return sum(loss(batch_at(samples, 1000 + i, cfg, world), noise_generator(cfg, 1000 + i, world)).item()
                   for i in range(3)) / 3


def test_a_few_steps_reduce_the_loss(tiny_config):
    cfg = tiny_config(steps=30, lr=3e-3, final_lr=3e-3, ema_decay=0.0, batch_size=8)
    trained = train(cfg)
    untrained = WorldModel(trained.model.cfg)
    before, after = _fixed_loss(cfg, untrained), _fixed_loss(cfg, trained.model)
    assert after < 0.8 * before, (before, after)
    log = [json.loads(line) for line in cfg.state_base.with_name("model.train.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == list(range(1, 31)) and log[0]["lr"] == pytest.approx(3e-3)


def test_resume_continues_from_the_saved_step_and_matches_an_uninterrupted_run(tiny_config, tmp_path):
    straight = train(tiny_config(out=tmp_path / "a" / "model", steps=4))
    interrupted = train(tiny_config(out=tmp_path / "b" / "model", steps=4, stop_at=2))
    assert interrupted.training["step"] == 2
    resumed = train(tiny_config(out=tmp_path / "b" / "model", steps=4, resume=True))
    assert resumed.training["step"] == 4 and resumed.training["ema"]["updates"] == 4
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6, msg=name)
    steps = [json.loads(line)["step"] for line in (tmp_path / "b" / "model.train.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]
    with pytest.raises(NwmError, match="already finished"):
        train(tiny_config(out=tmp_path / "b" / "model", steps=4, resume=True))


def test_resume_without_a_state_is_a_clear_error(tiny_config):
    with pytest.raises(NwmError, match="no training state"):
        train(tiny_config(resume=True))


def test_checkpoint_round_trips_through_load_trained_model_and_is_validated(tiny_config):
    cfg = tiny_config(steps=2)
    trained = train(cfg)
    loaded = load_trained_model(cfg.out)
    assert loaded.representation_name == "pixel" and loaded.training["step"] == 2
    assert loaded.training["data"]["synthetic"]["trajectories"] == 2
    assert loaded.training["arguments"]["data"] == ["synth:2@0@24"]
    for (name, a), b in zip(trained.model.state_dict().items(), loaded.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    sidecar_path = checkpoint_paths(cfg.out)[1]
    sidecar = json.loads(sidecar_path.read_text())
    sidecar["config"]["model"]["width"] = 64  # config no longer matches the tensors
    sidecar_path.write_text(json.dumps(sidecar))
    with pytest.raises(CheckpointError, match="shape"):
        load_trained_model(cfg.out)


def test_the_ema_weights_are_what_the_checkpoint_holds(tiny_config):
    cfg = tiny_config(steps=3, ema_decay=0.5)
    trained = train(cfg)
    tensors, _ = read_checkpoint(cfg.state_base.with_name("model.resume"))
    name = next(k for k in trained.model.state_dict() if k.endswith("weight"))
    torch.testing.assert_close(trained.model.state_dict()[name], tensors[f"ema.{name}"])
    assert not torch.equal(tensors[f"ema.{name}"], tensors[f"model.{name}"])


def test_recipe_flags_override_the_recipe(tmp_path):
    from nwm_core.cli import build_parser
    from nwm_core.train.cli import resolve

    argv = ["train", "--recipe", "default", "--minutes", "1", "--set", "width=64", "--out", str(tmp_path / "m")]
    cfg, tune = resolve(build_parser(argv).parse_args(argv))
    assert (cfg.minutes == 1 and cfg.overrides == {"anchor": "yaw_warp", "width": 64} and cfg.recipe == "default"
            and tune)
    again = argv + ["--set", "anchor=last"]  # a flag wins over the recipe field by field
    assert resolve(build_parser(again).parse_args(again))[0].overrides == {"anchor": "last", "width": 64}
    assert cfg.lr == 2e-3 and cfg.mixer == "cached_linear" and cfg.out == tmp_path / "m"
    with pytest.raises(NwmError, match="FIELD"):
        resolve(build_parser(argv).parse_args(argv + ["--set", "nonsense=1"]))
    balanced = argv + ["--unseen-weight", "0.2", "--balance-turns"]
    assert resolve(build_parser(balanced).parse_args(balanced))[0].balance_turns
    assert not cfg.balance_turns


def test_balance_turns_without_an_unseen_discount_is_refused(tiny_config):
    with pytest.raises(NwmError, match="needs --unseen-weight below 1"):
        train(tiny_config(steps=1, balance_turns=True))
    trained = train(tiny_config(steps=1, unseen_weight=0.2, balance_turns=True,
                                overrides={**tiny_config().overrides, "anchor": "yaw_warp"}))
    assert trained.training["arguments"]["balance_turns"]


def test_a_t1_share_outside_0_1_is_refused_and_a_valid_one_is_recorded(tiny_config):
    with pytest.raises(NwmError, match="t1-share is a probability"):
        train(tiny_config(steps=1, t1_share=1.5))
    assert train(tiny_config(steps=1, t1_share=0.5)).training["arguments"]["t1_share"] == 0.5


def test_the_irepa_variant_trains_and_its_checkpoint_loads(tiny_config):
    cfg = tiny_config(steps=2, repa=True)
    trained = train(cfg)
    assert trained.model.cfg.repa_dim == 48 and trained.model.repa is not None
    assert load_trained_model(cfg.out).model.cfg.repa_dim == 48


def test_counterfactual_worlds_and_mirrors_join_as_datasets_and_train_in_bf16_where_native(tiny_config):
    cfg = tiny_config(counterfactual_worlds=2, counterfactual_steps=12, mirror=True, focus_horizon=2, bf16=True,
                      overrides={**tiny_config().overrides, "anchor": "yaw_warp"})
    samples, summary = build_datasets(cfg, load_representation(cfg.representation))
    assert summary["counterfactual"]["runs"] == 4  # two worlds, each also mirrored
    assert summary["synthetic"]["trajectories"] == 4  # two trajectories and their mirror images
    assert summary["counterfactual"]["samples"] == 4 * 11 * 2  # anchors 1..11, two targets each
    trained = train(cfg)
    assert trained.model.cfg.anchor == "yaw_warp" and trained.training["arguments"]["bf16"]
    assert trained.training["bfloat16_autocast"] is trainer.native_bfloat16("cpu")
    assert load_trained_model(cfg.out).model.unseen is not None


def test_the_counterfactual_worlds_can_weigh_more_and_turn_wider(tiny_config):
    """Weight 2 makes two of every three batch items counterfactual; a wider prior draws sharper turns."""
    representation = load_representation("pixel")
    narrow, _ = build_datasets(tiny_config(counterfactual_worlds=2, counterfactual_steps=12), representation)
    wide, summary = build_datasets(tiny_config(counterfactual_worlds=2, counterfactual_steps=12,
                                               counterfactual_weight=2, counterfactual_max_yaw_rate=1.5),
                                   representation)
    assert len(narrow.datasets) == 2 and len(wide.datasets) == 3
    assert wide.datasets[1] is wide.datasets[2] and summary["counterfactual"]["weight"] == 2
    rate = [abs(d.runs[0].actions[:, 2] / (d.runs[0].horizons * 0.25)).max() for d in (narrow.datasets[1],
                                                                                        wide.datasets[1])]
    assert rate[0] <= 0.6 + 1e-9 < rate[1] <= 1.5 + 1e-9
    with pytest.raises(NwmError, match="counterfactual weight"):
        build_datasets(tiny_config(counterfactual_worlds=1, counterfactual_weight=0), representation)


def test_the_sharp_share_reaches_the_counterfactual_prior_and_is_checked(tiny_config):
    representation = load_representation("pixel")
    broad, _ = build_datasets(tiny_config(counterfactual_worlds=2, counterfactual_steps=12), representation)
    sharp, summary = build_datasets(tiny_config(counterfactual_worlds=2, counterfactual_steps=12,
                                                counterfactual_sharp=1.0), representation)
    assert summary["counterfactual"]["sharp"] == 1.0
    stops = [(np.abs(d.runs[0].actions).sum(1) == 0).mean() for d in (broad.datasets[1], sharp.datasets[1])]
    assert stops[1] < stops[0]  # only collisions stop a hard arc; the broad prior also stops by choice
    with pytest.raises(NwmError, match="sharp share"):
        build_datasets(tiny_config(counterfactual_worlds=1, counterfactual_sharp=1.5), representation)


def test_init_may_grow_a_zero_initialised_pathway_but_not_take_one_away(tiny_config, tmp_path):
    turned = dict(tiny_config().overrides, anchor="yaw_warp")
    first = train(tiny_config(out=tmp_path / "first" / "model", steps=2, lr=3e-3, final_lr=3e-3, overrides=turned))
    grown = train(tiny_config(out=tmp_path / "grown" / "model", steps=1, lr=0.0, final_lr=0.0,
                              overrides={**turned, "anchor_ranges": [2.0]},
                              init=tmp_path / "first" / "model.safetensors"))
    for name, a in first.model.state_dict().items():
        torch.testing.assert_close(grown.model.state_dict()[name], a, rtol=0, atol=0, msg=name)
    assert all((p == 0).all() for p in grown.model.range_anchors.parameters())
    with pytest.raises(NwmError, match=r"differs from this run's in \['anchor_ranges'\]"):
        train(tiny_config(out=tmp_path / "shrunk" / "model", overrides=turned,
                          init=tmp_path / "grown" / "model.safetensors"))


def test_init_may_append_target_blocks_that_start_as_the_identity(tiny_config, tmp_path):
    first = train(tiny_config(out=tmp_path / "first" / "model", steps=2, lr=3e-3, final_lr=3e-3))
    deeper = dict(tiny_config().overrides, depth=4)
    grown = train(tiny_config(out=tmp_path / "grown" / "model", steps=1, lr=0.0, final_lr=0.0, overrides=deeper,
                              init=tmp_path / "first" / "model.safetensors"))
    for name, a in first.model.state_dict().items():
        torch.testing.assert_close(grown.model.state_dict()[name], a, rtol=0, atol=0, msg=name)
    appended = grown.model.blocks[first.model.cfg.depth:]
    assert len(appended) == 2 and all((p == 0).all() for block in appended for p in block.ada.parameters())
    g, c = first.model.cfg.grid, first.model.cfg.latent_channels
    torch.manual_seed(0)
    history, x_t = torch.randn(1, 2, c, g, g), torch.randn(3, c, g, g)
    query = (torch.rand(3), torch.randn(3, 3), torch.full((3,), 2.0))
    with torch.no_grad():
        before, after = (m.eval().velocity(x_t, *query, m.build_cache(history)) for m in (first.model, grown.model))
    torch.testing.assert_close(after, before, rtol=0, atol=0)  # the new blocks add nothing until trained
    with pytest.raises(NwmError, match=r"differs from this run's in \['depth'\]"):
        train(tiny_config(out=tmp_path / "shallower" / "model", init=tmp_path / "grown" / "model.safetensors"))


def test_init_refuses_depth_that_changes_the_start_blocks_kinds(tiny_config, tmp_path):
    gdn = dict(tiny_config().overrides, depth=4)  # balanced_gdn's last group of 4 ends in full attention
    train(tiny_config(out=tmp_path / "first" / "model", steps=1, mixer="balanced_gdn", overrides=gdn))
    with pytest.raises(NwmError, match=r"differs from this run's in \['depth'\]"):
        train(tiny_config(out=tmp_path / "deeper" / "model", mixer="balanced_gdn", overrides=dict(gdn, depth=8),
                          init=tmp_path / "first" / "model.safetensors"))


def test_init_starts_from_a_checkpoint_and_refuses_one_of_another_shape(tiny_config, tmp_path):
    first = train(tiny_config(out=tmp_path / "first" / "model", steps=3, lr=3e-3, final_lr=3e-3))
    # zero learning rate: the run cannot move the weights, so the EMA checkpoint is the starting one, bitwise
    still = train(tiny_config(out=tmp_path / "still" / "model", steps=2, lr=0.0, final_lr=0.0,
                              init=tmp_path / "first" / "model.safetensors"))
    for (name, a), b in zip(first.model.state_dict().items(), still.model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    lineage = still.training["init"]
    assert lineage["step"] == 3 and lineage["samples_seen"] == 12 and lineage["sha256"]
    assert still.training["step"] == 2  # its own schedule and steps, from zero
    wider = dict(tiny_config().overrides, width=64)
    with pytest.raises(NwmError, match=r"differs from this run's in \['width'\]"):
        train(tiny_config(out=tmp_path / "wide" / "model", overrides=wider,
                          init=tmp_path / "first" / "model.safetensors"))


@pytest.mark.parametrize("native", [True, False])
def test_bfloat16_autocast_only_where_the_hardware_has_it(native, monkeypatch, capsys):
    """Emulated bfloat16 made a step 15x slower than float32 on a CPU without AMX: an asking run stays float32."""
    monkeypatch.setattr(trainer, "native_bfloat16", lambda device: native)
    cpu = World()
    assert trainer.bfloat16_autocast(True, cpu) is native
    assert "emulated" in capsys.readouterr().out or native
    assert trainer.bfloat16_autocast(False, cpu) is False
    assert trainer.bfloat16_autocast(False, World(device=torch.device("cuda"))) is native
