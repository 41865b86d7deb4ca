"""WorldModel and HistoryCache: cached equals uncached, append equals rebuild, the cache's size, and the public API."""

import dataclasses
import inspect
import json

import pytest
import torch

import nwm_core.model.mixers as mixers
from nwm_core.cache import tree_tensors
from nwm_core.errors import NwmError, RequestError
from nwm_core.flow import flow_matching_loss, rollout, sample
from nwm_core.model import MIXERS, ModelConfig, WorldModel
from nwm_core.ops.warp import pose_warp_matrix, yaw_warp, yaw_warp_matrix

from .conftest import C, latents, make_model, queries

TIGHT = dict(rtol=1e-4, atol=1e-5)


@torch.no_grad()
def test_cached_equals_uncached_broadcast_and_batched(model):
    x, t, a, h = queries(5)
    history = latents(1, 3)
    cached = model.velocity(x, t, a, h, model.build_cache(history))
    torch.testing.assert_close(cached, model.velocity_uncached(x, t, a, h, history), **TIGHT)
    assert cached.abs().mean() > 1e-2  # a perturbed model does not output zeros
    per_query = latents(5, 3, seed=7)
    torch.testing.assert_close(
        model.velocity(x, t, a, h, model.build_cache(per_query)), model.velocity_uncached(x, t, a, h, per_query),
        **TIGHT
    )


@torch.no_grad()
def test_history_action_horizon_and_time_each_matter(model):
    x, t, a, h = queries(2)
    history = latents(1, 3)
    cache = model.build_cache(history)
    base = model.velocity(x, t, a, h, cache)
    older = history.clone()
    older[:, 0] += 1.0  # not the anchor frame: the mixer itself must read it
    variants = {
        "older history frame": model.velocity(x, t, a, h, model.build_cache(older)),
        "action": model.velocity(x, t, a + 0.5, h, cache),
        "horizon": model.velocity(x, t, a, h + 1.0, cache),
        "flow time": model.velocity(x, (t + 0.3) % 1, a, h, cache),
    }
    for name, out in variants.items():
        assert (out - base).abs().max() > 1e-3, f"{name} does not change the velocity"


def test_build_cache_takes_only_history():
    """The history and the camera that took it; never an action, a horizon or a flow time."""
    assert list(inspect.signature(WorldModel.build_cache).parameters) == ["self", "history", "fov_degrees"]


@torch.no_grad()
def test_cached_linear_bytes_do_not_grow_with_history():
    model = make_model("cached_linear")
    short, long = model.build_cache(latents(1, 8)), model.build_cache(latents(1, 128))
    assert short.nbytes() == long.nbytes() > 0
    assert long.window_nbytes() > short.window_nbytes()  # only the slide bookkeeping grows
    gdn = make_model("balanced_gdn")
    assert gdn.build_cache(latents(1, 8)).nbytes() < gdn.build_cache(latents(1, 16)).nbytes()  # its SWA K/V grows


@torch.no_grad()
def test_cached_linear_query_cost_does_not_grow_with_history():
    from torch.utils.flop_counter import FlopCounterMode

    model = make_model("cached_linear")
    x, t, a, h = queries(2)

    def flops(call) -> int:
        with FlopCounterMode(display=False) as counter:
            call()
        return counter.get_total_flops()

    short, long = latents(1, 2), latents(1, 16)
    cache_short, cache_long = model.build_cache(short), model.build_cache(long)
    assert (flops(lambda: model.velocity(x, t, a, h, cache_short))
            == flops(lambda: model.velocity(x, t, a, h, cache_long)) > 0)
    # the counter does see history work: recomputing it costs more with a longer history
    assert (flops(lambda: model.velocity_uncached(x, t, a, h, short))
            < flops(lambda: model.velocity_uncached(x, t, a, h, long)))


@torch.no_grad()
def test_candidates_read_the_shared_cache_in_place(model, monkeypatch):
    cache = model.build_cache(latents(1, 3))
    state_storages = {t.untyped_storage().data_ptr() for t in tree_tensors(cache.states)}
    seen = set()

    def recording(fn):
        def wrapper(*args, **kwargs):
            for arg in [*args, *kwargs.values()]:
                for t in tree_tensors(arg):
                    seen.add(t.untyped_storage().data_ptr())
            return fn(*args, **kwargs)

        return wrapper

    for name in ("attention_lse", "sdpa", "linear_read", "gdn_scan"):
        monkeypatch.setattr(mixers, name, recording(getattr(mixers, name)))
    model.velocity(*queries(6), cache)
    assert state_storages and state_storages <= seen  # every state reached a kernel as the cache's own storage


@torch.no_grad()
def test_append_equals_rebuild(model):
    window = latents(1, 5)
    x, t, a, h = queries(3)
    cache = model.build_cache(window[:, :4]).append(window[:, 4])
    rebuilt = model.build_cache(window[:, 1:])
    assert cache.length == rebuilt.length == 4
    for got, want in zip(tree_tensors(cache.states), tree_tensors(rebuilt.states)):
        torch.testing.assert_close(got, want, **TIGHT)
    torch.testing.assert_close(model.velocity(x, t, a, h, cache), model.velocity(x, t, a, h, rebuilt), **TIGHT)


@torch.no_grad()
def test_append_runs_the_context_stream_on_the_new_frame_only(monkeypatch):
    model = make_model("balanced_gdn")
    cache = model.build_cache(latents(1, 6))
    frames_seen = []
    context = model.context
    monkeypatch.setattr(model, "context", lambda frames: frames_seen.append(frames.shape[1]) or context(frames))
    cache.append(latents(1, seed=3))
    assert frames_seen == [1]


def test_bad_shapes_are_request_errors():
    model = make_model("cached_linear")
    cache = model.build_cache(latents(2, 2))
    x, t, a, h = queries(3)
    with pytest.raises(RequestError, match="batch 2"):
        model.velocity(x, t, a, h, cache)
    with pytest.raises(RequestError, match="action"):
        model.velocity(x[:2], t[:2], a[:2, :2], h[:2], cache)
    with pytest.raises(RequestError, match="history"):
        model.build_cache(latents(2))
    with pytest.raises(RequestError, match="latents for a cache of batch 2"):
        cache.append(latents(3))


@torch.no_grad()
def test_fork_shares_storage_then_each_candidate_appends_its_own(model):
    window = latents(1, 3)
    cache = model.build_cache(window)
    forks = cache.fork(3)
    assert forks.batch == 3
    for parent, child in zip(tree_tensors([cache.anchor, cache.states]), tree_tensors([forks.anchor, forks.states])):
        assert child.data_ptr() == parent.data_ptr() and child.stride(0) == 0
    assert forks.nbytes() == cache.nbytes()
    predicted = latents(3, seed=9)
    forks.append(predicted)
    x, t, a, h = queries(3)
    for i in range(3):
        own = torch.cat([window[:, 1:], predicted[i : i + 1, None]], 1)
        torch.testing.assert_close(
            model.velocity(x, t, a, h, forks)[i],
            model.velocity_uncached(x[i : i + 1], t[i : i + 1], a[i : i + 1], h[i : i + 1], own)[0], **TIGHT
        )
    torch.testing.assert_close(model.velocity(x, t, a, h, cache), model.velocity(x, t, a, h, model.build_cache(window)))


@torch.no_grad()
def test_a_fresh_fork_reads_the_shared_history_like_the_reference(model):
    """Stride-0 forked states take the shared-history path of the mixers (e.g. candidates folded into the queries)."""
    history, (x, t, a, h) = latents(1, 3), queries(3)
    forks = model.build_cache(history).fork(3)
    torch.testing.assert_close(model.velocity(x, t, a, h, forks), model.velocity_uncached(x, t, a, h, history), **TIGHT)


@torch.no_grad()
def test_sample_is_deterministic_and_builds_nothing(model):
    cache = model.build_cache(latents(1, 2))
    _, _, a, h = queries(4)
    builds = model.cache_builds
    first = sample(model, cache, a, h, steps=3, generator=torch.Generator().manual_seed(3))
    again = sample(model, cache, a, h, steps=3, generator=torch.Generator().manual_seed(3))
    other = sample(model, cache, a, h, steps=3, generator=torch.Generator().manual_seed(4))
    assert model.cache_builds == builds
    assert first.shape == (4, C, 16, 16)
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    assert not torch.equal(first, other)


@torch.no_grad()
def test_rollout_on_a_shared_or_a_per_row_history_agrees_and_leaves_the_cache_as_it_was(model):
    """Planning rolls forks of one history; evaluation rolls a batch of histories: one function, same numbers."""
    history, steps = latents(1, 3), 0.2 * torch.randn(3, 4, 3)
    shared, per_row = model.build_cache(history), model.build_cache(history.expand(3, -1, -1, -1, -1))
    before = [t.clone() for t in tree_tensors(per_row.states)]
    forked = rollout(model, shared, steps, 0.25, 2, torch.Generator().manual_seed(5))
    batched = rollout(model, per_row, steps, 0.25, 2, torch.Generator().manual_seed(5))
    torch.testing.assert_close(forked, batched, **TIGHT)
    assert shared.batch == 1 and per_row.batch == 3
    for old, new in zip(before, tree_tensors(per_row.states)):
        torch.testing.assert_close(old, new, rtol=0, atol=0)


@pytest.mark.parametrize("mixer", MIXERS)
@torch.no_grad()
def test_long_history_and_horizon_stay_finite(mixer):
    model = make_model(mixer)
    x, t, a, _ = queries(2)
    history = 3 * latents(1, 128, seed=4)
    out = model.velocity(x, t, a * 4, torch.tensor([8.0, 16.0]), model.build_cache(history))
    assert torch.isfinite(out).all() and out.abs().max() < 1e3


@pytest.mark.parametrize("mixer", MIXERS)
def test_gradients_reach_every_parameter(mixer):
    """Perturbed weights (zero-init gates would hide everything behind them); iREPA on."""
    model = make_model(mixer, repa_dim=6).train()
    history, z0 = latents(2, 2), latents(2, seed=5)
    action, horizon = torch.randn(2, 3), torch.tensor([0.5, 2.0])
    target = torch.nn.functional.normalize(torch.randn(2, 6, 16, 16), dim=1)
    loss = flow_matching_loss(model, z0, history, action, horizon, torch.Generator().manual_seed(0), repa_target=target)
    loss.backward()
    silent = [name for name, p in model.named_parameters() if p.grad is None or p.grad.abs().max() == 0]
    assert torch.isfinite(loss) and not silent, f"no gradient reaches {silent}"


def test_config_round_trips_through_json_and_rejects_unknown_keys():
    cfg = ModelConfig.preset("small", mixer="balanced_gdn", latent_channels=768, repa_dim=32)
    assert ModelConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(NwmError, match="unknown ModelConfig keys.*'widht'"):
        ModelConfig.from_dict({**cfg.to_dict(), "widht": 3})
    with pytest.raises(NwmError, match="groups of 4"):
        ModelConfig.preset("tiny", mixer="balanced_gdn", depth=6)


def test_balanced_gdn_schedule_is_the_design_schedule():
    schedule = ModelConfig.preset("paper", mixer="balanced_gdn").schedule()
    def group(a):
        return list(zip(("GDN", "W", "W", a), ("L", "L", "L", "SWA")))
    assert schedule == group("SWA") + group("SWA") + group("full")
    assert ModelConfig.preset("paper", mixer="cached_linear").schedule()[:2] == [("W", "L"), ("SWA", "L")]


@pytest.mark.parametrize("mixer", MIXERS)
def test_paper_preset_is_about_364m_parameters(mixer):
    with torch.device("meta"):
        model = WorldModel(ModelConfig.preset("paper", mixer=mixer, latent_channels=768))
    count = sum(p.numel() for p in model.parameters())
    assert abs(count - 364e6) <= 0.1 * 364e6, f"{mixer}: {count / 1e6:.1f}M"


def test_irepa_branch_is_off_by_default_and_dropped_at_inference():
    assert make_model("cached_linear").repa is None
    model = make_model("cached_linear", repa_dim=6)
    x, t, a, h = queries(2)
    cache = model.build_cache(latents(1, 2))
    v, projection = model.velocity(x, t, a, h, cache, return_repa=True)
    assert projection.shape == (2, 6, 16, 16)
    torch.testing.assert_close(model.velocity(x, t, a, h, cache), v)


@torch.no_grad()
def test_yaw_warp_anchor_turns_with_the_action_and_is_the_last_frame_without_a_turn():
    model = make_model("cached_linear", anchor="yaw_warp")
    cache = model.build_cache(latents(1, 2))
    straight = torch.tensor([[0.5, 0.0, 0.0]])
    torch.testing.assert_close(model.query_anchor(cache.anchor, straight), cache.anchor)
    left, right = (model.query_anchor(cache.anchor, torch.tensor([[0.5, 0.0, s * 0.6]])) for s in (1, -1))
    assert (left - right).abs().mean() > 0.1 * cache.anchor.abs().mean()
    unseen = left.unflatten(1, (16, 16))[0, :, 0]  # the left edge after a left turn is new: every row reads `unseen`
    torch.testing.assert_close(unseen, model.unseen.expand_as(unseen))


@torch.no_grad()
def test_range_anchors_add_the_last_frame_warped_by_the_whole_action_at_each_range():
    ranged = make_model("cached_linear", anchor="yaw_warp", anchor_ranges=[1.5, 4.0])
    turned_only = WorldModel(dataclasses.replace(ranged.cfg, anchor_ranges=())).eval()
    turned_only.load_state_dict(ranged.state_dict(), strict=False)
    anchor, actions = ranged.build_cache(latents(1, 2)).anchor, torch.tensor([[1.2, 0.6, 0.9], [0.8, -0.2, -0.3]])
    expected = turned_only.query_anchor(anchor, actions)
    for range_m, project in zip((1.5, 4.0), ranged.range_anchors):
        expected = expected + project(yaw_warp(anchor, pose_warp_matrix(actions, 16, ranged.cfg.fov_degrees, range_m),
                                               16))
    torch.testing.assert_close(ranged.query_anchor(anchor, actions), expected)
    assert ranged.cfg.anchor_ranges == (1.5, 4.0)  # JSON's list becomes the frozen config's tuple
    with pytest.raises(NwmError, match="anchor_ranges"):
        ModelConfig(anchor="yaw_warp", anchor_ranges=(0.0,))
    with pytest.raises(NwmError, match="anchor_ranges"):
        ModelConfig(anchor="last", anchor_ranges=(2.0,))


def test_range_anchors_start_at_zero_so_a_fresh_model_is_the_one_without_them():
    torch.manual_seed(3)
    ranged = WorldModel(ModelConfig.preset("tiny", latent_channels=C, anchor="yaw_warp", anchor_ranges=[2.0]))
    assert all((p == 0).all() for p in ranged.range_anchors.parameters())


def test_old_checkpoint_configs_keep_the_plain_anchor():
    cfg = ModelConfig.from_dict({k: v for k, v in ModelConfig().to_dict().items()
                                 if k not in ("anchor", "fov_degrees")})
    assert cfg.anchor == "last" and WorldModel(cfg).unseen is None
    with pytest.raises(NwmError, match="anchor"):
        ModelConfig(anchor="sideways")


def _as_prediction(model: WorldModel, prediction: str) -> WorldModel:
    """The same weights under another `prediction`: what the flow generates is the only difference."""
    twin = WorldModel(dataclasses.replace(model.cfg, prediction=prediction)).eval()
    twin.load_state_dict(model.state_dict())
    return twin


@torch.no_grad()
def test_a_warp_residual_model_samples_its_network_output_plus_the_turned_last_frame():
    residual = make_model("cached_linear", anchor="yaw_warp", prediction="warp_residual")
    latent = _as_prediction(residual, "latent")
    history = latents(1, 2)
    _, _, a, h = queries(4)
    cache = residual.build_cache(history)
    origin = residual.origin(history[:, -1], a)  # (4, C, G, G)
    assert origin.shape == (4, C, 16, 16) and not torch.allclose(origin[0], origin[1])
    turn = yaw_warp_matrix(a[:, 2], 16, residual.cfg.fov_degrees)
    torch.testing.assert_close(origin, torch.einsum("nkc,frc->nfrk", turn, history[0, -1]))
    draw = [sample(m, m.build_cache(history), a, h, steps=2, generator=torch.Generator().manual_seed(6))
            for m in (residual, latent)]
    torch.testing.assert_close(draw[0], draw[1] + origin, **TIGHT)
    assert cache.last.shape == (1, C, 16, 16)
    torch.testing.assert_close(latent.origin(history[:, -1], a), torch.zeros(()))


def test_a_warp_residual_model_learns_the_target_less_the_turned_last_frame():
    residual = make_model("cached_linear", anchor="yaw_warp", prediction="warp_residual")
    latent = _as_prediction(residual, "latent")
    history, (_, _, a, h) = latents(4, 2), queries(4)
    origin = residual.origin(history[:, -1], a)
    z0 = latents(4, seed=9)
    losses = [flow_matching_loss(m, target, history, a, h, torch.Generator().manual_seed(0))
              for m, target in ((residual, z0 + origin), (latent, z0), (residual, z0))]
    torch.testing.assert_close(losses[0], losses[1])
    assert not torch.isclose(losses[2], losses[1])


def hand_weighted_error(model, target, action, unseen_weight):
    """The reference for a velocity of zeros: (squared error x column weight, column weight), both (B, C, G, G)."""
    noise = torch.randn(target.shape, generator=torch.Generator().manual_seed(0))  # the loss's first draw
    seen = yaw_warp_matrix(action[:, 2], 16, model.cfg.fov_degrees).sum(-1)  # (B, G)
    weight = (seen + unseen_weight * (1 - seen))[:, None, None, :].expand_as(target)
    return (noise - target).square() * weight, weight


def test_unseen_weight_discounts_only_the_columns_a_turn_brings_into_view(monkeypatch):
    model = make_model("cached_linear", anchor="yaw_warp")
    history, (_, _, _, h) = latents(2, 2), queries(2)
    a = torch.tensor([[1.0, 0.3, 1.1], [1.0, -0.3, -1.1]])  # +-63 degrees: most columns new
    new = yaw_warp_matrix(a[:, 2], 16, model.cfg.fov_degrees).sum(-1) == 0  # (2, G) columns never seen
    z0 = latents(2, seed=9)
    changed = z0 + 5 * new[:, None, None, :]  # a different target, in the new columns only

    def loss(target, weight, action=a):
        return flow_matching_loss(model, target, history, action, h, torch.Generator().manual_seed(0),
                                  unseen_weight=weight)

    with torch.no_grad():
        torch.testing.assert_close(loss(z0, 1.0), flow_matching_loss(model, z0, history, a, h,
                                                                     torch.Generator().manual_seed(0)))
        assert loss(changed, 1.0) > loss(z0, 1.0) + 1
        still = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # nothing turns: every weight 1
        torch.testing.assert_close(loss(z0, 0.2, still), loss(z0, 1.0, still))
        # with a velocity that ignores its input, only the weighting separates the targets
        monkeypatch.setattr(model, "velocity", lambda x_t, *args, **kwargs: torch.zeros_like(x_t))
        torch.testing.assert_close(loss(z0, 0.0), loss(changed, 0.0))  # the new columns carry no weight
        error, weight = hand_weighted_error(model, changed, a, 0.2)
        torch.testing.assert_close(loss(changed, 0.2), error.sum() / weight.sum())


def test_balance_turns_gives_every_sample_the_same_weight(monkeypatch):
    model = make_model("cached_linear", anchor="yaw_warp")
    history, (_, _, _, h) = latents(2, 2), queries(2)
    a = torch.tensor([[1.0, 0.3, 1.1], [1.0, 0.0, 0.0]])  # a 63-degree turn (few columns seen) and a straight move
    z0 = latents(2, seed=9)

    def loss(weight, balance):
        return flow_matching_loss(model, z0, history, a, h, torch.Generator().manual_seed(0),
                                  unseen_weight=weight, balance_turns=balance)

    with torch.no_grad():
        monkeypatch.setattr(model, "velocity", lambda x_t, *args, **kwargs: torch.zeros_like(x_t))
        error, weight = hand_weighted_error(model, z0, a, 0.2)
        per_sample = error.sum(dim=(1, 2, 3)) / weight.sum(dim=(1, 2, 3))
        torch.testing.assert_close(loss(0.2, True), per_sample.mean())
        assert not torch.isclose(loss(0.2, True), loss(0.2, False))  # the batch's normalisation weighs the turn less
        torch.testing.assert_close(loss(0.2, False), error.sum() / weight.sum())
        torch.testing.assert_close(loss(1.0, True), loss(1.0, False))  # uniform weights: nothing to balance


@torch.no_grad()
def test_t1_share_one_trains_the_latent_that_one_euler_step_serves():
    model = make_model("cached_linear", anchor="yaw_warp", prediction="warp_residual")
    history, (_, _, a, h) = latents(3, 2), queries(3)
    z0 = latents(3, seed=9)
    loss = flow_matching_loss(model, z0, history, a, h, torch.Generator().manual_seed(0), t1_share=1.0)
    served = sample(model, model.build_cache(history), a, h, steps=1, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(loss, (served - z0).square().mean(), **TIGHT)  # the loss's noise is the sample's
    unchanged = flow_matching_loss(model, z0, history, a, h, torch.Generator().manual_seed(0), t1_share=0.0)
    assert torch.equal(unchanged, flow_matching_loss(model, z0, history, a, h, torch.Generator().manual_seed(0)))
    assert not torch.isclose(unchanged, loss)


def test_t1_share_takes_that_share_of_samples_at_t_1_and_the_rest_uniform(monkeypatch):
    model = make_model("cached_linear")
    times = []
    monkeypatch.setattr(model, "velocity", lambda x_t, t, *args, **kwargs: times.append(t) or torch.zeros_like(x_t))
    n = 2000
    history, a, h = torch.zeros(n, 1, C, 16, 16), torch.zeros(n, 3), torch.ones(n)
    with torch.no_grad():
        for share in (0.0, 0.5):
            flow_matching_loss(model, torch.zeros(n, C, 16, 16), history, a, h, torch.Generator().manual_seed(3),
                               t1_share=share)
    uniform, mixed = times
    assert (uniform == 1).sum() == 0
    at_one = (mixed == 1).float().mean()
    assert 0.45 < at_one < 0.55  # 2000 draws: the share's standard error is 0.011
    rest = mixed[mixed < 1]
    assert 0.45 < rest.mean() < 0.55 and rest.min() < 0.05 and rest.max() > 0.95  # still uniform on [0, 1)


@torch.no_grad()
def test_hide_unseen_sets_the_columns_a_turn_brings_into_view_to_the_mean_and_keeps_the_rest():
    model = make_model("cached_linear")
    predicted = latents(3, seed=4)
    turn = torch.tensor([0.0, 0.8, -0.8])  # none, left, right (radians)
    hidden = model.hide_unseen(predicted, turn)
    torch.testing.assert_close(hidden[0], predicted[0])  # no turn: every column was seen
    seen = yaw_warp_matrix(turn, 16, model.cfg.fov_degrees).sum(-1)  # (3, G)
    for row, new_side, kept_side in ((1, slice(0, 4), slice(12, 16)), (2, slice(12, 16), slice(0, 4))):
        assert (hidden[row][..., new_side] == 0).all()  # a left turn brings the left columns into view
        torch.testing.assert_close(hidden[row][..., kept_side], predicted[row][..., kept_side])
        torch.testing.assert_close(hidden[row], predicted[row] * seen[row])


@torch.no_grad()
def test_hidden_samples_and_rollouts_are_the_plain_ones_hidden_over_the_whole_turn():
    model = make_model("cached_linear", anchor="yaw_warp")
    history, (_, _, a, h) = latents(1, 2), queries(4)
    cache = model.build_cache(history)
    plain, hidden = (sample(model, cache, a, h, 2, torch.Generator().manual_seed(3), hide_unseen=hide)
                     for hide in (False, True))
    torch.testing.assert_close(hidden, model.hide_unseen(plain, a[:, 2]))
    assert not torch.equal(hidden, plain)
    steps = torch.randn(4, 3, 3, generator=torch.Generator().manual_seed(5)) * 0.3
    plain, hidden = (rollout(model, cache, steps, 0.25, 1, torch.Generator().manual_seed(3), hide_unseen=hide)
                     for hide in (False, True))
    torch.testing.assert_close(hidden, model.hide_unseen(plain, steps[..., 2].sum(1)))
