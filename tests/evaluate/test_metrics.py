import numpy as np
import pytest
import torch

from nwm_core.evaluate.bootstrap import block_bootstrap_mean, bootstrap_mean, interval
from nwm_core.evaluate.metrics import SSIM_K1, SSIM_K2, _gaussian_window, latent_distance, psnr, ssim


def test_psnr_of_a_uniform_error_of_one_grey_level_and_of_identical_images():
    a = np.full((2, 8, 8, 3), 100, np.uint8)
    assert psnr(a, a + 1) == pytest.approx([10 * np.log10(255.0**2)] * 2)
    assert psnr(a, a)[0] == pytest.approx(100.0)
    b = a.copy()
    b[0, :4] = 110  # half the pixels off by 10: MSE 50
    assert psnr(b, a)[0] == pytest.approx(10 * np.log10(255.0**2 / 50))


def test_ssim_of_constant_images_is_the_luminance_term():
    """Constant x = a, y = b: variances and covariance vanish, SSIM = (2ab + C1) / (a^2 + b^2 + C1)."""
    a, b = 100.0, 140.0
    c1 = (SSIM_K1 * 255) ** 2
    x, y = np.full((1, 16, 16, 3), a, np.uint8), np.full((1, 16, 16, 3), b, np.uint8)
    assert ssim(x, y)[0] == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1))
    assert ssim(x, x)[0] == pytest.approx(1.0)


def test_ssim_matches_a_naive_loop_over_windows():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (1, 14, 13, 3), dtype=np.uint8)
    y = np.clip(x.astype(int) + rng.integers(-40, 40, x.shape), 0, 255).astype(np.uint8)
    w = np.outer(_gaussian_window().numpy(), _gaussian_window().numpy())
    c1, c2, values = (SSIM_K1 * 255) ** 2, (SSIM_K2 * 255) ** 2, []
    for c in range(3):
        for i in range(14 - 10):
            for j in range(13 - 10):
                px, py = x[0, i : i + 11, j : j + 11, c].astype(float), y[0, i : i + 11, j : j + 11, c].astype(float)
                mx, my = (w * px).sum(), (w * py).sum()
                vx, vy, cov = (w * px * px).sum() - mx**2, (w * py * py).sum() - my**2, (w * px * py).sum() - mx * my
                values.append((2 * mx * my + c1) * (2 * cov + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    assert ssim(x, y)[0] == pytest.approx(np.mean(values), rel=1e-9)
    assert ssim(x, y)[0] < 0.99


def test_latent_distance_is_zero_for_a_match_and_one_for_orthogonal_tokens():
    z = torch.randn(3, 4, 16, 16)
    assert np.allclose(latent_distance(z, z), 0, atol=1e-6)
    e0, e1 = torch.zeros(1, 4, 16, 16), torch.zeros(1, 4, 16, 16)
    e0[:, 0], e1[:, 1] = 1, 1
    assert latent_distance(e0, e1)[0] == pytest.approx(1.0)
    assert latent_distance(e0, -e0)[0] == pytest.approx(2.0)


def test_episode_bootstrap_interval_covers_the_true_mean_about_95_percent_of_the_time():
    """Episodes with their own offsets (correlated samples): the interval must still cover the truth."""
    rng, truth, covered = np.random.default_rng(1), 0.3, 0
    trials = 200
    for trial in range(trials):
        episodes = np.repeat(np.arange(30), 6)
        values = truth + rng.normal(0, 0.2, 30)[episodes] + rng.normal(0, 0.05, len(episodes))
        mean, low, high = bootstrap_mean(values, episodes, draws=400, seed=trial)
        assert low <= mean <= high
        covered += low <= truth <= high
    assert 0.88 <= covered / trials <= 0.99, covered


def test_episode_bootstrap_is_wider_than_a_sample_bootstrap_for_correlated_samples():
    rng = np.random.default_rng(2)
    episodes = np.repeat(np.arange(10), 20)
    values = rng.normal(0, 1, 10)[episodes]
    _, low, high = bootstrap_mean(values, episodes)
    _, low_iid, high_iid = bootstrap_mean(values, np.arange(len(values)))
    assert high - low > 2 * (high_iid - low_iid)


def test_block_bootstrap_keeps_runs_together_and_is_wider_for_autocorrelated_samples():
    rng = np.random.default_rng(3)
    runs = np.repeat(rng.normal(0, 1, 12), 8)  # 96 samples in runs of 8 equal values: strongly autocorrelated
    mean, low, high = block_bootstrap_mean(runs, 8, seed=0)
    _, low_iid, high_iid = block_bootstrap_mean(runs, 1, seed=0)
    assert low <= mean <= high and high - low > 2 * (high_iid - low_iid)
    assert block_bootstrap_mean(runs, 8, seed=0) == (mean, low, high)  # seeded
    assert block_bootstrap_mean(np.full(20, 0.5), 4)[1:] == (0.5, 0.5)
    with pytest.raises(ValueError, match="block must be in"):
        block_bootstrap_mean(runs[:5], 8)


def test_interval_uses_blocks_only_for_a_single_episode_with_enough_samples():
    values = np.linspace(0.0, 1.0, 40)
    one = interval(values, np.zeros(40), block=4)
    assert one["method"] == "blocks of 4 starts, one episode" and one["low"] < one["mean"] < one["high"]
    assert interval(values, np.zeros(40)) == {"mean": one["mean"], "low": one["mean"], "high": one["mean"]}
    assert "method" not in interval(values, np.arange(40) % 2, block=4)  # two episodes: the episode bootstrap
    assert "method" not in interval(values[:7], np.zeros(7), block=4)  # too few for two blocks
