"""Descriptors of a sample set without gradients (hard mining, validation, whitening), in
batches of one fixed shape."""

import numpy as np
import torch

from .distributed import ONE_PROCESS


def describe_samples(model, samples, indices, device, batch=32, amp=None, ranks=ONE_PROCESS):
    """Descriptors (len(indices), D) float32 on the CPU, without gradients; the chunks of
    `batch` shared out among `ranks` and gathered (each chunk the same shape as in one process,
    so the same numbers)."""

    def chunk(s):
        part = indices[s : s + batch]
        images, grids = samples.load(padded(part, batch if len(indices) > batch else len(part)))
        with torch.no_grad(), amp or torch.autocast(device.type, enabled=False):
            return (
                model(
                    to_device(images, device, model.uses_images),
                    to_device(grids, device, model.uses_grids),
                )[: len(part)]
                .float()
                .cpu()
            )

    out = ranks.map_gathered(chunk, list(range(0, len(indices), batch)))
    return torch.cat(out) if out else torch.zeros(0, model.dim)


def padded(indices, size):
    """`indices` repeated at the end up to `size`: every forward pass then has the same shape,
    and oneDNN builds its kernels once instead of for every new batch size (seconds each)."""
    indices = np.asarray(indices)
    return (
        np.concatenate([indices, np.full(size - len(indices), indices[0])])
        if len(indices) < size
        else indices
    )


def to_device(x, device, used):
    """A batch's images or grids on `device`; None where the network does not use them."""
    return x.to(device, non_blocking=True) if (used and x is not None) else None
