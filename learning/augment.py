"""Photometric and geometric augmentation of the training images (TrainConfig's [augment]).

What a real camera adds and the renderer does not, drawn anew for every image at every
iteration: a small zoom, shift and roll; white balance, saturation, grey, contrast, brightness
and gamma; blur; sensor noise. Each image's draws come from its own generator, seeded by
(run seed, stage, iteration, sample), so that the result does not depend on how a batch is
split over processes, and a resumed run augments exactly as an uninterrupted one.
"""

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from core.config import ranged


@dataclass
class AugmentConfig:
    enabled: bool = False
    # added to every pixel, of the [-0.5, 0.5] range the network sees
    brightness: float = ranged(0.25, 0.0, 1.0)
    # scale about the image mean, drawn in [1 - contrast, 1 + contrast]
    contrast: float = ranged(0.4, 0.0, 1.0)
    # mix with the grey image, drawn in [1 - saturation, 1 + saturation]
    saturation: float = ranged(0.6, 0.0, 1.0)
    # a gain per colour channel in [1 - white_balance, 1 + white_balance]
    white_balance: float = ranged(0.15, 0.0, 1.0)
    # exponent in [1 / (1 + gamma), 1 + gamma]
    gamma: float = ranged(0.4, 0.0, 4.0)
    grey: float = ranged(0.2, 0.0, 1.0)  # probability of a grey image
    noise: float = ranged(0.03, 0.0, 0.5)  # sensor noise sigma, drawn in [0, noise]
    blur: float = ranged(0.3, 0.0, 1.0)  # probability of a 3x3 box blur
    zoom: float = ranged(0.15, 0.0, 1.0)  # zoom in by up to this fraction
    shift: float = ranged(0.08, 0.0, 0.5)  # translation, as a fraction of the image size
    roll_deg: float = ranged(3.0, 0.0, 45.0)  # rotation about the optical axis


def sample_seeds(seed, stage_index, iteration, samples):
    """One generator seed per sample (int64 indices into the training set)."""
    base = ((int(seed) * 8 + int(stage_index)) * 1_000_003 + int(iteration)) * 10_000_019
    return [base + int(s) for s in samples]


def augment(images, cfg, seeds):
    """images (B, 3, H, W) float32 in [-0.5, 0.5] -> an augmented copy, same shape and range;
    seeds: one int per image (sample_seeds)."""
    if not cfg.enabled or images is None:
        return images
    gens = [torch.Generator().manual_seed(int(s)) for s in seeds]
    u = torch.stack([torch.rand(_DRAWS, generator=g) for g in gens])  # (B, _DRAWS) in [0, 1)
    noise = torch.stack([torch.randn(images.shape[1:], generator=g) for g in gens])
    x = _warp(images + 0.5, cfg, u)
    x = _colour(x, cfg, u)
    x = x + noise * (cfg.noise * u[:, 13]).view(-1, 1, 1, 1)
    return x.clamp(0, 1) - 0.5


_DRAWS = 14  # uniform draws an image takes: the columns used below


def _between(u, lo, hi):
    return lo + (hi - lo) * u


def _warp(x, cfg, u):
    """Zoomed in by up to cfg.zoom, rolled and shifted (borders replicated); u columns 0-3."""
    scale = 1.0 / _between(u[:, 0], 1.0, 1.0 + cfg.zoom)
    angle = torch.deg2rad(_between(u[:, 1], -cfg.roll_deg, cfg.roll_deg))
    tx, ty = _between(u[:, 2], -cfg.shift, cfg.shift), _between(u[:, 3], -cfg.shift, cfg.shift)
    c, s = scale * torch.cos(angle), scale * torch.sin(angle)
    theta = torch.stack([torch.stack([c, -s, tx], 1), torch.stack([s, c, ty], 1)], 1)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, padding_mode="border", align_corners=False)


def _colour(x, cfg, u):
    """White balance, saturation, grey, contrast, brightness, gamma, blur; u columns 4-12."""

    def col(k, lo, hi):
        return _between(u[:, k], lo, hi).view(-1, 1, 1, 1)

    wb = cfg.white_balance
    x = x * _between(u[:, 4:7], 1 - wb, 1 + wb).view(-1, 3, 1, 1)
    grey = x.mean(1, keepdim=True)
    x = grey + (x - grey) * col(7, 1 - cfg.saturation, 1 + cfg.saturation)
    x = torch.where(col(8, 0, 1) < cfg.grey, x.mean(1, keepdim=True).expand_as(x), x)
    mean = x.mean((1, 2, 3), keepdim=True)
    x = mean + (x - mean) * col(9, 1 - cfg.contrast, 1 + cfg.contrast)
    x = (x + col(10, -cfg.brightness, cfg.brightness)).clamp(0, 1)
    x = x ** torch.exp(col(11, -1, 1) * torch.log1p(torch.tensor(cfg.gamma)))
    blurred = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), 3, 1)
    return torch.where(col(12, 0, 1) < cfg.blur, blurred, x)
