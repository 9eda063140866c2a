"""Geographically disjoint train / val / test parts of a route (the paper splits each RobotCar
traversal into non-overlapping segments). Works when all traversals drive the same route, as the
synthetic ones do: a sample's place on the route is the arc length of the nearest point of the
reference (first) traversal."""

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from core.config import from_dict
from core.errors import ConfigError, DataError

from .config import SplitConfig

PARTS = ("train", "val", "test")


def dataset_split_config(data_dir, default):
    """The split a dataset carries (split.toml, else [split] in world.toml), else `default`;
    with where it came from."""
    for name, table in (("split.toml", None), ("world.toml", "split")):
        path = Path(data_dir) / name
        if not path.is_file():
            continue
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as e:
            raise DataError(path, f"not valid TOML: {e}") from None
        data = data.get("split", data) if table is None else data.get(table)
        if data is not None:
            try:
                return from_dict(SplitConfig, data, str(path)), str(path)
            except ConfigError as e:
                raise DataError(path, str(e)) from None
    return default, "config"


def dataset_parts(data_dir, traversals, default):
    """The part of every frame of a dataset's traversals by the split it carries (else `default`;
    dataset_split_config), and where the split came from."""
    config, source = dataset_split_config(data_dir, default)
    return assign([t.poses[:, :3, 3] for t in traversals], config), source


def assign(positions, config: SplitConfig):
    """Part of every sample: a list (one per traversal) of arrays of 'train' | 'val' | 'test' |
    'gap'. `positions` is a list of (N_t, 3) arrays; the first traversal is the reference."""
    ref = positions[0]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    if arc[-1] <= 0:
        raise DataError("split", "the reference traversal does not move; cannot split its route")
    tree = cKDTree(ref)
    allpos = np.concatenate(positions)
    frac = arc[tree.query(allpos)[1]] / arc[-1]
    label = np.full(len(allpos), "gap", dtype="<U5")
    for part in PARTS:
        lo, hi = getattr(config, part)
        label[(frac >= lo) & ((frac < hi) | ((hi >= 1.0) & (frac <= hi)))] = part
    # Drop samples near another part so that no pair straddles two parts (loops, crossings).
    for weak, strong in (("train", ("val", "test")), ("val", ("test",))):
        others = np.isin(label, strong)
        if others.any() and (label == weak).any():
            near = cKDTree(allpos[others]).query(
                allpos[label == weak], distance_upper_bound=config.gap_m + 1e-6
            )[0]
            idx = np.flatnonzero(label == weak)
            label[idx[np.isfinite(near)]] = "gap"
    return np.split(label, np.cumsum([len(p) for p in positions])[:-1])


def split_table(names, timestamps, labels, source, config):
    """What RUN/split.json records, so that evaluation uses the same parts."""
    return {
        "source": source,
        "config": dataclasses.asdict(config),
        "traversals": {
            n: {"timestamps": np.asarray(t).tolist(), "part": list(map(str, parts))}
            for n, t, parts in zip(names, timestamps, labels)
        },
    }
