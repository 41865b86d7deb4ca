"""Each op against its plain loop (`nwm_core.ops.naive`), in float32 with tight tolerances."""

import itertools

import numpy as np

import pytest
import torch
import torch.nn.functional as F

from nwm_core.ops import (
    attention_lse,
    cell_attention,
    gdn_scan,
    gdn_state,
    linear_read,
    linear_summary,
    merge_attention,
    phi,
    window_attention,
    window_cells,
    window_mask,
)
from nwm_core.ops import naive

G, W = 16, 8


@pytest.mark.parametrize("shift, frames, kv_batch", [(0, 1, 2), (4, 1, 2), (4, 3, 1), (0, 2, 1)])
def test_window_attention_matches_naive(shift, frames, kv_batch):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(2, 2, G * G, 8, generator=g)
    k, v = (torch.randn(kv_batch, 2, frames * G * G, 8, generator=g) for _ in range(2))
    expected = naive.window_attention(q, k.expand(2, -1, -1, -1), v.expand(2, -1, -1, -1), G, W, shift)
    torch.testing.assert_close(window_attention(q, k, v, (G, G), W, shift), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shift", [0, 4])
def test_cell_attention_equals_masked_tiles(shift):
    g = torch.Generator().manual_seed(3)
    qkv = torch.randn(3, G * G, 3 * 2 * 8, generator=g)
    q, k, v = qkv.unflatten(-1, (3, 2, 8)).movedim(-3, 1).transpose(2, 3).unbind(1)  # (3, heads, P, d)
    expected = window_attention(q, k, v, (G, G), W, shift).transpose(1, 2).flatten(2)
    order, inverse, groups = window_cells((G, G), W, shift)
    by_cell = cell_attention(qkv.index_select(1, order), 2, groups)
    torch.testing.assert_close(by_cell.index_select(1, inverse), expected, rtol=1e-5, atol=1e-6)
    assert sorted(order.tolist()) == list(range(G * G)) and (order[inverse] == torch.arange(G * G)).all()
    assert groups == (((4, 64),) if shift == 0 else ((1, 64), (4, 32), (4, 16)))


def test_shift_mask_separates_wrapped_tokens():
    mask = window_mask((G, G), W, W // 2)
    assert mask.shape == (4, 64, 64)
    assert mask[0].all()  # the interior tile holds one contiguous region
    # the corner tile mixes 4 regions of 16 tokens; each token sees exactly its own 16
    assert (mask[3].sum(-1) == 16).all()
    assert mask[1].sum(-1).unique().tolist() == [32]
    assert window_mask((G, G), W, 0) is None


def test_shift_without_mask_would_leak():
    """A key moved to the far border changes the unshifted-window output only through the wrap."""
    g = torch.Generator().manual_seed(1)
    q, k, v = (torch.randn(1, 1, G * G, 4, generator=g) for _ in range(3))
    v2 = v.clone()
    v2[0, 0, 0] += 100.0  # token (0, 0); after the roll it sits in the corner tile with (12..15, 12..15)
    out, out2 = window_attention(q, k, v, shift=4), window_attention(q, k, v2, shift=4)
    changed = (out - out2).abs().amax(-1)[0, 0].reshape(G, G) > 1e-4
    assert changed[:4, :4].all() and changed.sum() == 16  # only its own pre-roll region (the 4x4 corner)


def test_linear_matches_naive_and_summaries_add():
    g = torch.Generator().manual_seed(2)
    q, k = torch.randn(2, 3, 7, 5, generator=g), torch.randn(2, 3, 11, 5, generator=g)
    v = torch.randn(2, 3, 11, 6, generator=g)
    M, u = linear_summary(k, v)
    expected = naive.linear_attention(q, k, v)
    torch.testing.assert_close(linear_read(phi(q), M, u), expected, rtol=1e-5, atol=1e-6)
    Ma, ua = linear_summary(k[:, :, :4], v[:, :, :4])
    Mb, ub = linear_summary(k[:, :, 4:], v[:, :, 4:])
    torch.testing.assert_close(Ma + Mb, M, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ua + ub, u, rtol=1e-5, atol=1e-5)


def gdn_inputs(seed, batch=2, heads=2, frames=5, tokens=6, dk=4, dv=3):
    g = torch.Generator().manual_seed(seed)
    def rand(*s):
        return torch.randn(*s, generator=g)
    q, k, q_rot, k_rot = (rand(batch, heads, frames, tokens, dk) for _ in range(4))
    k, k_rot = F.normalize(k, dim=-1) / tokens**0.5, F.normalize(k_rot, dim=-1) / tokens**0.5
    v = rand(batch, heads, frames, tokens, dv)
    beta = torch.sigmoid(rand(batch, heads, frames, tokens))
    alpha = torch.sigmoid(rand(batch, heads, frames) + 2)
    return dict(q=q, k=k, v=v, q_rot=q_rot, k_rot=k_rot, beta=beta, alpha=alpha)


def test_gdn_scan_matches_naive_column_recurrence():
    x = gdn_inputs(3)
    y, (S, r) = gdn_scan(**x)
    y_naive, (S_naive, r_naive) = naive.gdn_scan(**x)
    torch.testing.assert_close(y, y_naive, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(S, S_naive, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(r, r_naive, rtol=1e-5, atol=1e-6)


def test_gdn_scan_all_at_once_equals_frame_by_frame_and_its_state_alone():
    x = gdn_inputs(4)
    y, (S, r) = gdn_scan(**x)
    state, ys = None, []
    for t in range(x["k"].shape[2]):
        yt, state = gdn_scan(**{n: v[:, :, t : t + 1] for n, v in x.items()}, state=state)
        ys.append(yt)
    torch.testing.assert_close(torch.cat(ys, 2), y, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(state[0], S, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(state[1], r, rtol=1e-6, atol=1e-6)
    S_only, r_only = gdn_state(**{n: v for n, v in x.items() if n not in ("q", "q_rot")})  # no outputs read
    torch.testing.assert_close(S_only, S, rtol=0, atol=0)
    torch.testing.assert_close(r_only, r, rtol=0, atol=0)


def test_lse_merge_equals_one_softmax_over_the_union():
    g = torch.Generator().manual_seed(5)
    q = torch.randn(3, 2, 10, 8, generator=g)
    k1, v1 = torch.randn(3, 2, 7, 8, generator=g), torch.randn(3, 2, 7, 8, generator=g)
    k2, v2 = torch.randn(1, 2, 13, 8, generator=g), torch.randn(1, 2, 13, 8, generator=g)
    k2e, v2e = k2.expand(3, -1, -1, -1), v2.expand(3, -1, -1, -1)
    expected = torch.zeros_like(q)
    for b, h, i in itertools.product(range(3), range(2), range(10)):
        keys, values = torch.cat([k1[b, h], k2[0, h]]), torch.cat([v1[b, h], v2[0, h]])
        expected[b, h, i] = torch.softmax(keys @ q[b, h, i] / 8**0.5, 0) @ values
    out = merge_attention([attention_lse(q, k1, v1), attention_lse(q, k2e, v2e)])
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)


def test_geometry_built_while_serving_still_trains():
    """The cached window geometry, first built in inference mode, must not poison autograd."""
    from nwm_core.ops.window import cell_attention, window_cells, window_mask

    window_cells.cache_clear()
    window_mask.cache_clear()
    qkv = torch.randn(1, 256, 3 * 16)
    with torch.inference_mode():
        order, inverse, groups = window_cells((16, 16), 8, 4)
        window_mask((16, 16), 8, 4)
    trainable = qkv.clone().requires_grad_(True)
    cell_attention(trainable.index_select(1, order), 2, groups).index_select(1, inverse).sum().backward()
    assert trainable.grad is not None and torch.isfinite(trainable.grad).all()


@pytest.mark.parametrize("degrees", [0.0, 7.0, -23.0, 64.0, -100.0])
def test_yaw_warp_matches_a_loop(degrees):
    from nwm_core.ops.warp import yaw_warp, yaw_warp_matrix

    tokens = torch.randn(1, G * G, 5, generator=torch.Generator().manual_seed(3))
    dtheta = torch.tensor([torch.pi * degrees / 180])
    warped = yaw_warp(tokens, yaw_warp_matrix(dtheta, G, 73.74), G)[0]
    torch.testing.assert_close(warped, naive.yaw_warp(tokens, float(dtheta), G, 73.74), rtol=1e-4, atol=1e-5)


def test_yaw_warp_latent_is_yaw_warp_on_the_channel_first_grid():
    from nwm_core.ops.warp import yaw_warp, yaw_warp_latent, yaw_warp_matrix

    latent = torch.randn(1, 5, G, G, generator=torch.Generator().manual_seed(4))
    matrix = yaw_warp_matrix(torch.tensor([0.0, 0.3, -0.7]), G, 73.74)
    warped = yaw_warp_latent(latent, matrix)  # (3, 5, G, G)
    tokens = latent.flatten(-2).transpose(1, 2)  # (1, G*G, 5) row-major
    expected = yaw_warp(tokens, matrix, G).transpose(1, 2).unflatten(-1, (G, G))
    torch.testing.assert_close(warped, expected)
    torch.testing.assert_close(warped[0], latent[0])
    assert not torch.allclose(warped[1], warped[2])


def test_yaw_warp_is_the_identity_without_a_turn_and_sees_less_the_more_it_turns():
    from nwm_core.ops.warp import yaw_warp_matrix

    matrix = yaw_warp_matrix(torch.tensor([0.0, 0.2, 0.6, -0.6, 2.0]), G, 73.74)
    torch.testing.assert_close(matrix[0], torch.eye(G))
    seen = matrix.sum(-1).sum(-1)  # columns of the old view still in sight
    assert seen[0] == G and G > seen[1] > seen[2] > 0 and seen[4] == 0
    torch.testing.assert_close(seen[2], seen[3])  # left and right lose the same amount
    # a left turn keeps the old view's left part and moves it right; the new left side is all new
    assert (matrix[2, : G // 2 - 1].sum() == 0 and matrix[2, :, -4:].sum() == 0
            and matrix[2, -1, : G // 2 + 1].sum() > 0.99)


@pytest.mark.parametrize("action", [(1.2, 0.75, 1.117), (1.2, -0.75, -1.117), (0.5, 0.0, 0.0), (0.0, 0.3, -0.4)])
@pytest.mark.parametrize("range_m", [1.5, 4.0])
def test_pose_warp_matches_a_loop(action, range_m):
    from nwm_core.ops.warp import pose_warp_matrix, yaw_warp

    tokens = torch.randn(1, G * G, 5, generator=torch.Generator().manual_seed(5))
    warped = yaw_warp(tokens, pose_warp_matrix(torch.tensor([action]), G, 73.74, range_m), G)[0]
    torch.testing.assert_close(warped, naive.pose_warp(tokens, action, G, 73.74, range_m), rtol=1e-4, atol=1e-4)


def test_pose_warp_is_the_yaw_warp_without_a_move_or_far_away_and_keeps_more_in_sight_on_an_arc():
    from nwm_core.ops.warp import pose_warp_matrix, yaw_warp_matrix

    arcs = torch.tensor([[1.2, 0.75, 1.117], [1.2, -0.75, -1.117], [0.6, 0.1, 0.35]])
    yaw = yaw_warp_matrix(arcs[:, 2], G, 73.74)
    turns_only = arcs * torch.tensor([0.0, 0.0, 1.0])
    torch.testing.assert_close(pose_warp_matrix(turns_only, G, 73.74, 2.0), yaw, atol=1e-5, rtol=0)
    torch.testing.assert_close(pose_warp_matrix(arcs, G, 73.74, 1e6), yaw, atol=1e-4, rtol=0)
    # an arc drives toward the side it turns to: near content stays in sight longer than the turn alone says
    near, far = (pose_warp_matrix(arcs, G, 73.74, r).sum((-1, -2)) for r in (1.5, 6.0))
    assert (near > far).all() and (far > yaw.sum((-1, -2)) + 0.1).all()


def test_yaw_warp_of_a_rendered_view_predicts_the_turned_view():
    """Pixel latents (space-to-depth, exact) of a synthetic camera: the warp by +dtheta matches the
    view rendered after turning +dtheta on the columns still in sight, far better than the mirror turn."""
    from nwm_core.data.synth.generate import synthetic_run
    from nwm_core.data.synth.render import Renderer
    from nwm_core.ops.warp import yaw_warp, yaw_warp_matrix
    from nwm_core.representation import load_representation

    pixel = load_representation("pixel")
    world, poses = synthetic_run(920_001, 12)
    for degrees in (10.0, -25.0):
        turn = np.radians(degrees)
        views = pixel.encode(Renderer(world).render(np.stack([poses[6], poses[6] + [0, 0, turn],
                                                              poses[6] - [0, 0, turn]])))
        tokens = views.flatten(-2).transpose(-1, -2)  # (3, P, C)
        matrix = yaw_warp_matrix(torch.tensor([turn]), G, 73.74)
        seen = matrix.sum(-1)[0] > 0.999
        warped = yaw_warp(tokens[:1], matrix, G)[0].unflatten(0, (G, G))[:, seen]
        def error(k):
            return float((warped - tokens[k].unflatten(0, (G, G))[:, seen]).pow(2).mean())
        assert error(1) < 0.5 * error(2), degrees


@pytest.mark.parametrize("tokens", [16, 32, 64])
def test_small_attention_is_softmax_attention_to_bfloat16_rounding_and_sdpa_takes_it_for_bfloat16_cells(tokens):
    from nwm_core.ops.attention import SMALL_CELL, sdpa, small_attention

    g = torch.Generator().manual_seed(tokens)
    q, k, v = (torch.randn(6, 4, tokens, 32, generator=g).bfloat16() for _ in range(3))
    reference = torch.softmax(q.double() @ k.double().mT / 32**0.5, -1) @ v.double()
    out = small_attention(q, k, v)
    assert out.dtype == torch.bfloat16
    assert ((out.double() - reference).norm() / reference.norm()).item() < 2**-7  # measured 0.36-0.41 %
    assert tokens <= SMALL_CELL and torch.equal(sdpa(q, k, v), out)
    full = [t.float() for t in (q, k, v)]  # float32 stays SDPA, bit for bit
    assert torch.equal(sdpa(*full), torch.nn.functional.scaled_dot_product_attention(*full))
