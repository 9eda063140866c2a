"""Checkpoints: written atomically (a crash never leaves a half-written file), read back whole."""
from pathlib import Path

import torch

from structvpr.errors import DataError
from structvpr.files import atomic_path


def save(path, state):
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load(path, map_location="cpu"):
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "checkpoint not found")
    try:
        # Our own files: they hold numpy RNG and miner state besides tensors.
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # torch raises many kinds for a damaged file
        raise DataError(path, f"unreadable checkpoint: {e}") from None
