import pytest
import torch

from nwm_core.train.schedule import EMA, linear_lr


def test_linear_lr_endpoints_midpoint_and_clamp():
    assert linear_lr(0.0, 2e-4, 2e-6) == pytest.approx(2e-4)
    assert linear_lr(1.0, 2e-4, 2e-6) == pytest.approx(2e-6)
    assert linear_lr(0.5, 2e-4, 2e-6) == pytest.approx((2e-4 + 2e-6) / 2)
    assert linear_lr(1.7, 2e-4, 2e-6) == pytest.approx(2e-6)
    assert linear_lr(-1.0, 2e-4, 2e-6) == pytest.approx(2e-4)


def test_ema_follows_the_warmed_up_decay_exactly():
    module = torch.nn.Linear(2, 1, bias=False)
    with torch.no_grad():
        module.weight.fill_(0.0)
    ema = EMA(module, decay=0.9)
    expected = 0.0
    for n, value in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        with torch.no_grad():
            module.weight.fill_(value)
        decay = min(0.9, (1 + n) / (10 + n))
        assert ema.current_decay() == pytest.approx(decay)
        ema.update(module)
        expected = decay * expected + (1 - decay) * value
        assert ema.shadow["weight"][0, 0].item() == pytest.approx(expected, rel=1e-6)
    copy = ema.copy_to(torch.nn.Linear(2, 1, bias=False))
    assert copy.weight[0, 0].item() == pytest.approx(expected, rel=1e-6)


def test_ema_rejects_a_decay_of_one():
    with pytest.raises(ValueError):
        EMA(torch.nn.Linear(1, 1), decay=1.0)
