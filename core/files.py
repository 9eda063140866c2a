"""Atomic file writing: nothing is left half-written (write to a temporary name, then rename); a
write the file system refuses (disk full, a file-size limit) is a WriteError naming the file. And
read_npz, which reads an .npz whole or says which file is damaged."""

import contextlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

from .errors import DataError, WriteError

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path):
    """Yields a temporary path beside `path`; on success it is renamed onto `path`, on error
    removed. For writers that want a file name (cv2.imwrite, np.save, torch.save)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=".tmp" + "".join(path.suffixes[-1:]), dir=path.parent
        )
        os.close(fd)
    except OSError as e:
        raise WriteError(path, _reason(e)) from None
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):  # the writer's own error names the temporary file, or none
            raise WriteError(path, _reason(e, tmp)) from None
        raise


def _reason(error, tmp=None):
    """What the system said, naming the file it was about where that is another one."""
    other = error.filename if error.filename not in (None, tmp) else None
    return f"{error.strerror or error}" + (f" ({other})" if other else "")


def remove_temporaries(folder):
    """Deletes the temporary files of atomic_path that writers killed mid-write (SIGKILL, a lost
    machine) left in `folder` and below; for a writer that resumes in a folder it alone writes."""
    for p in Path(folder).rglob(".*.tmp*"):
        if p.is_file():
            p.unlink(missing_ok=True)


def write_bytes(path, data: bytes):
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path, text: str):
    write_bytes(path, text.encode("utf-8"))


def write_json(path, obj):
    write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_npz(path, compressed=True, **arrays):
    """np.savez(_compressed) of `arrays`, atomically and with fixed member dates: numpy stamps each
    member with the current time, so the same arrays gave different bytes from run to run."""
    import numpy as np

    with atomic_path(path) as tmp:
        method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
        with zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as zf:
            for name, value in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = method
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)


def read_npz(path, what="file", **expected):
    """{name: array} of every member of the .npz at `path`, read whole now (numpy reads members
    lazily, so damage would surface later, as any of a dozen exceptions); a missing, truncated or
    damaged file, one holding pickled objects, or one without an `expected` array of its kind is a
    DataError naming it. expected: name=(dtype kinds, shape), e.g. xyz=("f", (None, 3)): float,
    N x 3 (kinds as numpy's dtype.kind: b bool, i / u integer, f float, U text)."""
    import numpy as np

    try:
        with np.load(path) as f:
            arrays = {name: f[name] for name in f.files}
    except FileNotFoundError:
        raise DataError(path, f"{what} missing") from None
    except Exception as e:  # zipfile, zlib and numpy each raise their own kinds
        raise DataError(path, f"unreadable {what}: {type(e).__name__}: {e}") from None
    for name, (kinds, shape) in expected.items():
        a = arrays.get(name)
        if a is None:
            raise DataError(path, f"not a {what}: no {name!r} array")
        if (
            a.dtype.kind not in kinds
            or a.ndim != len(shape)
            or any(d is not None and d != n for d, n in zip(shape, a.shape))
        ):
            want = "(" + ", ".join("N" if d is None else str(d) for d in shape) + ")"
            raise DataError(
                path,
                f"{name!r} is {a.dtype} of shape {a.shape}; a {what} holds "
                f"{'/'.join(_KINDS[k] for k in kinds)} of shape {want}",
            )
    return arrays


_KINDS = {"b": "bool", "i": "int", "u": "uint", "f": "float", "U": "text"}
