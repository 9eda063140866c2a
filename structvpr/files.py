"""Atomic file writing: nothing is left half-written (write to a temporary name, then rename)."""
import contextlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)


@contextlib.contextmanager
def atomic_path(path):
    """Yields a temporary path beside `path`; on success it is renamed onto `path`, on error
    removed. For writers that want a file name (cv2.imwrite, np.save, torch.save)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + "".join(path.suffixes[-1:]),
                               dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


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
