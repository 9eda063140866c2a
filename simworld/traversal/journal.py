"""The journal of a traversal being written: `JOURNAL` in its folder, a line per frame (its
timestamp and pose) written after the frame's files, so that an interrupted writer resumes at
the first frame it had not finished. Its presence marks the traversal incomplete."""

import os
from pathlib import Path

import numpy as np

from core.errors import WriteError

from .sdk import num

JOURNAL = ".journal.csv"  # present while a traversal is being written


def journal_line(ts, pose):
    return f"{ts} " + " ".join(map(num, np.asarray(pose).ravel())) + "\n"


def read_journal(folder):
    """[(timestamp, pose)] of the whole lines of the journal of a traversal being written in
    `folder` (empty where it has none), up to a line cut short by an interruption."""
    path = Path(folder) / JOURNAL
    out = []
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        values = line.split()
        if len(values) != 17:  # a line cut short by the interruption
            break
        out.append((int(values[0]), np.array([float(v) for v in values[1:]]).reshape(4, 4)))
    return out


def append_journal(folder, ts, pose):
    """The frame's line, on disk (fsync) before this returns."""
    path = Path(folder) / JOURNAL
    try:
        with open(path, "a") as f:
            f.write(journal_line(ts, pose))
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:  # a line cut short is dropped on resume (read_journal)
        raise WriteError(path, e.strerror or str(e)) from None
