"""bfloat16 serving: the fused dense layers, the bfloat16 model copy and its agreement with float32.

The bound: a bfloat16 velocity of the tiny models (every weight perturbed) is within 2% of the
float32 one in relative L2 norm. bfloat16 keeps 8 mantissa bits (relative rounding 2^-9 = 0.2%
per value); layers of rounded activations compound (measured: 1.1-1.3% on every mixer at 3 and
32 frames), so 2% leaves room for the data but not for a wrong path, which errs by 100%.
"""

import pytest
import torch
import torch.nn.functional as F

from nwm_core.errors import NwmError
from nwm_core.model.embed import FourierEmbed
from nwm_core.model.layers import MLP, Linear
from nwm_core.model.precision import inference_copy, native_bfloat16, resolve_dtype
from nwm_core.ops.fused import linear

from .conftest import latents, make_model, queries

BOUND = 0.02


def relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a.float() - b.float()).norm() / b.float().norm()).item()


@pytest.mark.parametrize("activation", ["none", "gelu"])
def test_fused_linear_matches_the_float32_math_of_its_bfloat16_inputs(activation):
    g = torch.Generator().manual_seed(0)
    x, w, b = torch.randn(3, 50, 64, generator=g), torch.randn(96, 64, generator=g) / 8, torch.randn(96, generator=g)
    x, w, b = x.bfloat16(), w.bfloat16(), b.bfloat16()
    reference = F.linear(x.float(), w.float(), b.float())
    reference = F.gelu(reference, approximate="tanh") if activation == "gelu" else reference
    with torch.inference_mode():
        fused = linear(x, w, b, activation)
    assert fused.dtype == torch.bfloat16 and fused.shape == (3, 50, 96)
    assert relative_error(fused, reference) < 2**-8  # one bfloat16 rounding of the output


def test_the_erf_gelu_of_the_fused_path_is_the_tanh_gelu_to_an_eighth_of_a_bfloat16_rounding():
    x = torch.linspace(-12, 12, 200_001, dtype=torch.float64)
    gap = (F.gelu(x) - F.gelu(x, approximate="tanh")).abs().max().item()
    assert 4e-4 < gap < 2**-8 / 8  # the bound ops.fused states


def test_float32_dense_layers_are_bitwise_nn_linear_and_the_tanh_gelu_mlp():
    torch.manual_seed(0)
    layer, mlp, x = Linear(16, 32), MLP(16, 4.0), torch.randn(5, 7, 16)
    assert torch.equal(layer(x), F.linear(x, layer.weight, layer.bias))
    expected = mlp[2](F.gelu(mlp[0](x), approximate="tanh"))
    assert torch.equal(mlp(x), expected)
    assert list(mlp.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias"]  # checkpoints keep their names


def test_an_unknown_activation_is_refused():
    with pytest.raises(ValueError, match="activation"):
        linear(torch.zeros(2, 4), torch.zeros(3, 4), None, "relu")


def test_the_bfloat16_copy_leaves_the_float32_model_alone_and_keeps_fourier_frequencies_float32():
    model = make_model("cached_linear")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    cast = inference_copy(model, torch.bfloat16)
    assert inference_copy(model, torch.float32) is model
    assert model.dtype == torch.float32 and cast.dtype == torch.bfloat16
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    freqs = [m.freqs for m in cast.modules() if isinstance(m, FourierEmbed)]
    assert freqs and all(f.dtype == torch.float32 for f in freqs)


def test_bfloat16_velocity_agrees_with_float32_within_the_bound(model):
    history, (x_t, t, action, horizon) = latents(1, 3), queries(6)
    cast = inference_copy(model, torch.bfloat16)
    with torch.inference_mode():
        expected = model.velocity(x_t, t, action, horizon, model.build_cache(history))
        cache = cast.build_cache(history)
        got = cast.velocity(x_t, t, action, horizon, cache)
    assert got.dtype == torch.float32  # the sampler integrates in float32
    assert cache.anchor.dtype == torch.bfloat16
    error = relative_error(got, expected)
    assert error < BOUND, error
    assert relative_error(torch.zeros_like(got), expected) == 1.0  # what a wrong (empty) path would score


def test_folding_the_unit_scale_into_the_bias_keeps_the_function(model):
    """The serving copy's 1 + scale lives in the adaLN bias; done in float32 it must give the same velocity."""
    import copy

    from nwm_core.model.blocks import Modulated

    folded = copy.deepcopy(model)
    modulated = [m for m in folded.modules() if isinstance(m, Modulated)]
    assert len(modulated) == len(model.blocks) + len(model.head.blocks) + 1  # every block and the head's output
    for module in modulated:
        module.fold_unit_scale()
        module.fold_unit_scale()  # idempotent: a second fold adds nothing
    history, query = latents(1, 3), queries(6)
    with torch.inference_mode():
        expected = model.velocity(*query, model.build_cache(history))
        got = folded.velocity(*query, folded.build_cache(history))
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert all(m.unit_in_bias for m in inference_copy(model, torch.bfloat16).modules() if isinstance(m, Modulated))
    assert not any(m.unit_in_bias for m in model.modules() if isinstance(m, Modulated))


def test_bfloat16_cache_append_equals_a_rebuild(model):
    """The cache invariant holds in bfloat16 too: sliding the window equals building the new window."""
    cast = inference_copy(model, torch.bfloat16)
    frames, (x_t, t, action, horizon) = latents(1, 4), queries(3)
    with torch.inference_mode():
        slid = cast.build_cache(frames[:, :3]).append(frames[:, 3])
        rebuilt = cast.build_cache(frames[:, 1:])
        query = (x_t, t, action, horizon)
        assert torch.equal(cast.velocity(*query, slid), cast.velocity(*query, rebuilt))


def test_dtype_names_resolve_and_auto_follows_the_hardware():
    assert resolve_dtype("float32") == torch.float32 and resolve_dtype("bfloat16") == torch.bfloat16
    assert resolve_dtype("auto") == (torch.bfloat16 if native_bfloat16("cpu") else torch.float32)
    with pytest.raises(NwmError, match="auto"):
        resolve_dtype("float16")
