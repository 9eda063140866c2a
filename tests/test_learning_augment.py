"""learning.augment: off means untouched, each draw stays within its range, an image's result
depends only on its seed, and training with it resumes exactly."""

import dataclasses

import numpy as np
import pytest
import torch
from test_learning_train import Interrupt, logged, small_config

from learning import checkpoint
from learning.augment import AugmentConfig, augment, sample_seeds
from learning.config import StageConfig
from learning.toy import toy_samples
from learning.train import train_samples

NONE = AugmentConfig(
    enabled=True,
    brightness=0.0,
    contrast=0.0,
    saturation=0.0,
    white_balance=0.0,
    gamma=0.0,
    grey=0.0,
    noise=0.0,
    blur=0.0,
    zoom=0.0,
    shift=0.0,
    roll_deg=0.0,
)


def images(n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand((n, 3, 12, 16), generator=g) * 0.8 - 0.4


def test_disabled_returns_the_batch_untouched():
    x = images()
    assert augment(x, AugmentConfig(), sample_seeds(0, 0, 0, range(4))) is x
    assert augment(None, dataclasses.replace(NONE, brightness=0.3), [1]) is None


def test_every_strength_at_zero_is_the_identity():
    x = images()
    y = augment(x, NONE, sample_seeds(0, 0, 5, range(4)))
    assert torch.allclose(x, y, atol=1e-5)


def test_brightness_alone_shifts_every_pixel_of_an_image_alike_within_its_range():
    x = torch.zeros((64, 3, 8, 8))  # mid-grey: no clamping at +-0.3
    y = augment(x, dataclasses.replace(NONE, brightness=0.3), sample_seeds(1, 0, 0, range(64)))
    shift = y.flatten(1)
    assert torch.allclose(shift, shift[:, :1].expand_as(shift), atol=1e-6)
    assert shift.abs().max() <= 0.3 + 1e-6
    assert shift[:, 0].std() > 0.1  # drawn per image, spread over the range


def test_grey_with_probability_one_removes_colour_and_range_is_kept():
    y = augment(images(), dataclasses.replace(NONE, grey=1.0), sample_seeds(0, 0, 0, range(4)))
    assert torch.allclose(y[:, 0], y[:, 1]) and torch.allclose(y[:, 1], y[:, 2])
    z = augment(images(8), AugmentConfig(enabled=True), sample_seeds(0, 0, 0, range(8)))
    assert z.shape == (8, 3, 12, 16) and z.min() >= -0.5 and z.max() <= 0.5


def test_an_images_result_depends_on_its_seed_only():
    x, cfg = images(), AugmentConfig(enabled=True)
    seeds = sample_seeds(3, 1, 7, [10, 11, 12, 13])
    both = augment(x, cfg, seeds)
    assert torch.equal(both, augment(x.clone(), cfg, seeds))
    assert torch.equal(both[2:], augment(x[2:], cfg, seeds[2:]))  # batch-split independent
    other = augment(x, cfg, sample_seeds(3, 1, 8, [10, 11, 12, 13]))  # the next iteration
    assert (both - other).abs().mean() > 0.02
    assert len(set(sample_seeds(0, 0, 0, range(100)) + sample_seeds(0, 0, 1, range(100)))) == 200


@pytest.mark.slow
def test_training_with_augmentation_resumes_identically_and_changes_the_weights(tmp_path):
    train = toy_samples(traversals=2, length_m=40, seed=0)
    cfg = small_config(
        modality="appearance",
        appearance=StageConfig(30, 12, 2e-3),
        augment=AugmentConfig(enabled=True),
    )
    train_samples(cfg, train, None, tmp_path / "a")
    with pytest.raises(Interrupt), logged(stop="it 25/"):
        train_samples(cfg, train, None, tmp_path / "b")
    train_samples(cfg, train, None, tmp_path / "b", resume=True)
    plain = dataclasses.replace(cfg, augment=AugmentConfig())
    train_samples(plain, train, None, tmp_path / "c")
    a, b, c = (checkpoint.load(tmp_path / r / "appearance" / "last.pt")["model"] for r in "abc")
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], c[k]) for k in a)
    assert np.isfinite([v.float().sum().item() for v in a.values()]).all()
