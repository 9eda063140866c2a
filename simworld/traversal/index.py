"""The index files of a traversal folder: stereo.timestamps (with the images it lists),
tags.yaml and sim/meta.json, each read with checks that name the file and the line."""

import json
import math
import os

import numpy as np
import yaml

from core.errors import DataError
from core.files import write_text

from .sdk import CAMERAS, int64, read_text


def read_timestamps(folder):
    """The int64 image times of stereo.timestamps, after checking that every one of them has
    its left and right image."""
    path = folder / "stereo.timestamps"
    if not path.is_file():
        raise DataError(path, "file missing (not a traversal folder?)")
    ts = []
    for n, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        tok = line.split()
        try:
            if len(tok) != 2:
                raise ValueError(f"expected '<unix_us> <chunk>', got {line!r}")
            ts.append(int64(tok[0]))
            int(tok[1])
        except ValueError as e:
            raise DataError(path, f"malformed line: {e}", line=n) from None
        if len(ts) > 1 and ts[-1] <= ts[-2]:
            raise DataError(path, "timestamps not strictly increasing", line=n)
    if not ts:
        raise DataError(path, "no frames")
    ts = np.array(ts, dtype=np.int64)
    _check_images(folder, path, ts)
    return ts


def _check_images(folder, path, ts):
    for camera in CAMERAS:
        images = folder / "stereo" / camera
        if not images.is_dir():
            raise DataError(images, "image folder missing")
        present = {
            int(f[:-4]) for f in os.listdir(images) if f.endswith(".png") and f[:-4].isdigit()
        }
        missing = [t for t in ts if t not in present]
        if missing:
            raise DataError(
                images,
                f"{len(missing)} image(s) listed in {path.name} are missing, "
                f"first {missing[0]}.png (an extracted chunk missing?)",
            )


def write_timestamps(folder, ts):
    """stereo.timestamps: a line '<unix_us> 1' per frame (one chunk)."""
    write_text(folder / "stereo.timestamps", "".join(f"{t} 1\n" for t in ts))


def read_tags(folder):
    path = folder / "tags.yaml"
    if not path.is_file():
        return []
    try:
        tags = yaml.safe_load(read_text(path)) or []
    except yaml.YAMLError as e:
        raise DataError(path, f"not valid YAML: {e}") from None
    if not isinstance(tags, list):
        raise DataError(path, "expected a YAML list of tags")
    return [str(t) for t in tags]


def read_sim_meta(folder):
    """sim/meta.json ({} where there is none: a real traversal), its image_size and origin
    checked."""
    path = folder / "sim" / "meta.json"
    if not path.is_file():
        return {}
    try:
        meta = json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise DataError(path, f"not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise DataError(path, f"expected a JSON object, got {type(meta).__name__}")
    size, origin = meta.get("image_size"), meta.get("origin")
    if size is not None and not (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(v, int) and v > 0 for v in size)
    ):
        raise DataError(path, f"image_size: expected [width, height], got {size!r:.60}")
    if origin is not None and not (
        isinstance(origin, list)
        and len(origin) == 3
        and all(isinstance(v, (int, float)) and math.isfinite(v) for v in origin)
    ):
        raise DataError(path, f"origin: expected three finite numbers, got {origin!r:.60}")
    return meta
