"""Per-sample image and latent metrics: PSNR, SSIM (Gaussian window, vectorised) and latent cosine distance.

Images are uint8 (N, H, W, 3) in [0, 255]; every function returns one float64 value per sample
so the bootstrap can resample them by episode.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from nwm_core.planning.scoring import goal_distance

SSIM_WINDOW, SSIM_SIGMA, SSIM_K1, SSIM_K2, PEAK = 11, 1.5, 0.01, 0.03, 255.0


def psnr(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """10 log10(255^2 / MSE) per image; identical images give 100 dB (MSE floored at 255^2 * 1e-10)."""
    error = (predicted.astype(np.float64) - truth.astype(np.float64)) ** 2
    return 10 * np.log10(PEAK**2 / np.maximum(error.mean(axis=(1, 2, 3)), PEAK**2 * 1e-10))


def _gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def ssim(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Mean SSIM (Wang et al. 2004) per image: 11 x 11 Gaussian window (sigma 1.5), valid region, per channel.

        SSIM = (2 mu_x mu_y + C1)(2 s_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(s_x^2 + s_y^2 + C2))
    """
    x = torch.from_numpy(predicted.astype(np.float64)).permute(0, 3, 1, 2)
    y = torch.from_numpy(truth.astype(np.float64)).permute(0, 3, 1, 2)
    channels = x.shape[1]
    g = _gaussian_window()
    rows, cols = g.view(1, 1, -1, 1).repeat(channels, 1, 1, 1), g.view(1, 1, 1, -1).repeat(channels, 1, 1, 1)
    def blur(t):
        return F.conv2d(F.conv2d(t, rows, groups=channels), cols, groups=channels)

    mu_x, mu_y = blur(x), blur(y)
    var_x, var_y, cov = blur(x * x) - mu_x**2, blur(y * y) - mu_y**2, blur(x * y) - mu_x * mu_y
    c1, c2 = (SSIM_K1 * PEAK) ** 2, (SSIM_K2 * PEAK) ** 2
    value = ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2))
    return value.mean(dim=(1, 2, 3)).numpy()


def latent_distance(predicted: torch.Tensor, truth: torch.Tensor) -> np.ndarray:
    """The planner's score per pair: mean over tokens of 1 - cos(predicted token, true token)."""
    return torch.stack([goal_distance(p[None], t)[0]
                        for p, t in zip(predicted.float(), truth.float())]).double().numpy()


def gradient_energy(images: np.ndarray) -> np.ndarray:
    """Mean squared horizontal plus vertical pixel difference per image: how much detail (edges) it holds."""
    x = images.astype(np.float64)
    return (np.diff(x, axis=1) ** 2).mean(axis=(1, 2, 3)) + (np.diff(x, axis=2) ** 2).mean(axis=(1, 2, 3))


def sharpness(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Gradient energy of each prediction over its truth's: 1 is as sharp as the world, a blurred mean is far below.

    Latent distance alone rewards blur (the mean of possible futures is nearest on average), so
    serving choices are read beside this.
    """
    return gradient_energy(predicted) / np.maximum(gradient_energy(truth), 1e-9)


def all_metrics(predicted_latents: torch.Tensor, true_latents: torch.Tensor, predicted_images: np.ndarray,
                true_images: np.ndarray) -> dict[str, np.ndarray]:
    return {"latent_cos": latent_distance(predicted_latents, true_latents),
            "psnr": psnr(predicted_images, true_images), "ssim": ssim(predicted_images, true_images)}


# lower is better for the latent distance, higher for PSNR and SSIM
HIGHER_IS_BETTER = {"latent_cos": False, "psnr": True, "ssim": True}
