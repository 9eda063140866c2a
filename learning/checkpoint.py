"""Checkpoints: written atomically (a crash never leaves a half-written file), read back whole."""
import io
from pathlib import Path

import torch

from structvpr.errors import DataError
from structvpr.files import write_bytes


def save(path, state):
    # through a buffer: torch.save names the archive inside after the file it writes, and the
    # atomic writer's temporary name is random, so the same state would give other bytes
    buf = io.BytesIO()
    torch.save(state, buf)
    write_bytes(path, buf.getvalue())


def load(path, map_location="cpu"):
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "checkpoint not found")
    try:
        # Our own files: they hold numpy RNG and miner state besides tensors.
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # torch raises many kinds for a damaged file
        raise DataError(path, f"unreadable checkpoint: {e}") from None
