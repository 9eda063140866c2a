"""Checkpoints: written atomically (a crash never leaves a half-written file), read back whole.

Run files (model.pt, <stage>/best.pt, <stage>/last.pt) hold tensors and plain data only
(numbers, strings, lists, dicts: the numpy RNG state is a dict of ints, the miner's pool and the
whitening are tensors), so load() reads them with torch.load(weights_only=True), which refuses
anything else: a run folder from elsewhere cannot run code when it is read. Runs written by an
older structvpr hold pickled numpy arrays; those, like any file that names other Python
objects, are read only on an explicit opt-in (trust=True, `with trusting():`, the commands'
--trust-run, the functions' trust_run=True), which unpickles them whole and so runs whatever
code they name: for runs whose source you trust. What a stage's last.pt and best.pt hold is
written and restored here too (save_training, resume_training, save_best).
"""

import contextlib
import contextvars
import io
import pickle
import re
from pathlib import Path

from core.errors import DataError
from core.files import write_bytes

# per thread and task; worker processes get the choice in their jobs (trusted())
_trusted = contextvars.ContextVar("trusted_runs", default=False)


@contextlib.contextmanager
def trusting(trust=True):
    """Within it, load() also reads run files that hold pickled Python objects (trust=False
    leaves an outer opt-in in force)."""
    token = _trusted.set(_trusted.get() or bool(trust))
    try:
        yield
    finally:
        _trusted.reset(token)


def trusted():
    """Whether an enclosing trusting() is in force."""
    return _trusted.get()


def save(path, state):
    import torch  # here, not on top: commands enter trusting() that may never need torch

    # through a buffer: torch.save names the archive inside after the file it writes, and the
    # atomic writer's temporary name is random, so the same state would give other bytes
    buf = io.BytesIO()
    torch.save(state, buf)
    write_bytes(path, buf.getvalue())


def load(path, map_location="cpu", trust=None, keys=()):
    """The state saved at `path`: tensors and plain data; trust=True (None: as an enclosing
    trusting() says, else no) also a file holding pickled objects, running what they name.
    A DataError unless it is a table holding `keys` (a checkpoint's "model", a last.pt's
    "state")."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "checkpoint not found")
    import torch

    trust = _trusted.get() if trust is None else trust
    try:
        state = torch.load(path, map_location=map_location, weights_only=not trust)
    except pickle.UnpicklingError as e:  # what torch's weights-only reader raises
        found = re.search(r"GLOBAL (\S+)", str(e))
        if found:
            raise DataError(
                path,
                f"holds pickled Python objects ({found.group(1)}), which reading "
                f"it would run as code (a run written by an older structvpr, or a "
                f"file made elsewhere); --trust-run (trust_run=True) reads it if "
                f"you trust its source",
            ) from None
        raise DataError(path, f"unreadable checkpoint: {_reason(e)}") from None
    except Exception as e:  # torch raises many kinds for a damaged file
        raise DataError(path, f"unreadable checkpoint: {e}") from None
    missing = [k for k in keys if not isinstance(state, dict) or k not in state]
    if missing:
        raise DataError(path, f"not a structvpr checkpoint: no {', '.join(missing)} in it")
    return state


def save_training(path, model, optimizer, rng, miner, state, model_kwargs):
    """A stage's last.pt: all that a resume continues from (the weights, the optimizer, the
    numpy and torch RNG states, the miner and the training loop's `state`)."""
    import torch

    save(
        path,
        {
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "miner": miner.state_dict() if miner else None,
            "state": state,
            "model_kwargs": model_kwargs,
        },
    )


def resume_training(path, model, optimizer, rng, miner):
    """What save_training wrote, restored into these objects; returns the loop's state."""
    import torch

    ck = load(path, keys=("model", "state"))
    model.load_state_dict(ck["model"])
    optimizer.load_state_dict(ck["optimizer"])
    rng.bit_generator.state = ck["rng"]
    torch.set_rng_state(ck["torch_rng"])
    if miner is not None:
        miner.load_state_dict(ck["miner"])
    return ck["state"]


def save_best(path, model, val, it, model_kwargs):
    """A stage's best.pt: the weights at iteration `it`, with their validation (None without)."""
    save(path, {"model": model.state_dict(), "val": val, "it": it, "model_kwargs": model_kwargs})


def _reason(error):
    """The weights-only reader's own line of its (long, advice-laden) message."""
    lines = [line.strip() for line in str(error).splitlines() if "WeightsUnpickler error" in line]
    return lines[0] if lines else str(error)
