"""The point-cloud format of export-set (eval.export_set): PointNetVLAD's benchmark layout, its
submaps cut from a reconstruction as recon's voxel grids are, the ground removed, downsampled
and normalised as PointNetVLAD's (see eval.export_set for the layout)."""

import math
import pickle

import numpy as np

from core.errors import DataError
from core.files import write_bytes, write_text
from core.voxels import to_box_frame
from recon.grids import submap_windows
from recon.submaps import load_source

from .export_positions import utm
from .runs import spaced


def write_pointnetvlad(folder, config, runs):
    """The submaps of each (traversal, frames) of `runs` with their CSVs and the evaluation sets;
    returns {traversal: {"submaps": written, "padded": those with fewer points, repeated}}."""
    tag = f"{config.spacing_m:g}m"
    sets, written = [], {}
    for t, f in runs:
        rows, entries, padded = [], {}, 0
        for i, cloud, found in submaps(t, spaced(t.poses, f, config.spacing_m), config):
            padded += found < config.points
            name = f"{t.name}/pointcloud_{tag}/{int(t.timestamps[i])}.bin"
            write_bytes(folder / name, np.ascontiguousarray(cloud, "<f8").tobytes())
            north, east, _ = utm(t, [i])[0]
            rows.append(f"{int(t.timestamps[i])},{float(north)!r},{float(east)!r}\n")
            entries[len(entries)] = {
                "query": name,
                "northing": float(north),
                "easting": float(east),
            }
        if not entries:
            raise DataError(
                t.path, f"no submap of {config.source} with points in the {config.part} part"
            )
        write_text(
            folder / t.name / f"pointcloud_locations_{tag}.csv",
            "timestamp,northing,easting\n" + "".join(rows),
        )
        sets.append(entries)
        written[t.name] = {"submaps": len(entries), "padded": padded}
    queries = [
        {
            k: {**e, **{m: _within(e, other, config.positive_m) for m, other in enumerate(sets)}}
            for k, e in s.items()
        }
        for s in sets
    ]
    write_bytes(folder / "evaluation_database.pickle", pickle.dumps(sets, protocol=4))
    write_bytes(folder / "evaluation_query.pickle", pickle.dumps(queries, protocol=4))
    return written


def _within(entry, database, radius):
    """Indices of the entries of `database` within `radius` of `entry` (northing, easting)."""
    return [
        k
        for k, e in database.items()
        if math.hypot(e["northing"] - entry["northing"], e["easting"] - entry["easting"]) <= radius
    ]


def submaps(t, frames, config):
    """(frame, (points, 3) normalised cloud, points found) of each of `frames` whose submap has
    points."""
    rec = load_source(t, config.source)
    windows = submap_windows(rec.keyframes, len(rec.timestamps), config.keyframes)
    half = np.asarray(config.box) / 2
    for i in frames:
        i = int(i)
        if i >= len(rec.timestamps) or windows[i] is None or not rec.valid[i]:
            continue
        local = to_box_frame(rec.points_between(*windows[i]), rec.poses[i])
        local = local[np.all((local >= -half) & (local < half), axis=1)]  # as core.voxels bins
        rng = np.random.default_rng([config.seed, i])
        local = remove_ground(local, config.ground_m, rng)
        if len(local):
            yield i, normalise(downsample(local, config.points, rng)), len(local)


def remove_ground(xyz, threshold, rng, iterations=200, max_tilt_deg=15.0):
    """The points more than `threshold` above the ground: the plane through the most points below
    the camera (z down) within `threshold`, tilted at most `max_tilt_deg`, found by RANSAC."""
    below = np.flatnonzero(xyz[:, 2] > 0)
    if len(below) < 3:
        return xyz
    low = xyz[below]
    best, most = None, 0
    for _ in range(iterations):
        a, b, c = low[rng.choice(len(low), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal)
        if length < 1e-9 or abs(normal[2]) < length * math.cos(math.radians(max_tilt_deg)):
            continue
        normal = normal / length * np.sign(normal[2])  # pointing down
        count = int((np.abs((low - a) @ normal) < threshold).sum())
        if count > most:
            best, most = (a, normal), count
    if best is None:
        return xyz
    a, normal = best
    return xyz[(xyz - a) @ normal < -threshold]  # above the plane (z down): negative height


def downsample(xyz, count, rng):
    """Exactly `count` points: the centroids of a voxel grid at the coarsest voxel size that leaves
    at least `count` voxels, `count` of them drawn; fewer points are padded with drawn repeats."""
    if len(xyz) <= count:
        return np.concatenate([xyz, xyz[np.sort(rng.choice(len(xyz), count - len(xyz)))]])
    hi = float(np.ptp(xyz, axis=0).max()) + 1.0
    lo = hi * 1e-6  # at most 1e6 voxels an axis: the keys fit in int64
    cells = xyz  # (nearly) repeated points: fewer distinct voxels than `count` at any size
    if len(np.unique(_voxel_keys(xyz, lo))) >= count:
        for _ in range(30):  # bisection of the voxel size
            mid = (lo + hi) / 2
            if len(np.unique(_voxel_keys(xyz, mid))) >= count:
                lo = mid
            else:
                hi = mid
        _, inverse, n = np.unique(_voxel_keys(xyz, lo), return_inverse=True, return_counts=True)
        cells = np.zeros((len(n), 3))
        np.add.at(cells, inverse, xyz)
        cells /= n[:, None]
    return cells[np.sort(rng.choice(len(cells), count, replace=False))]


def _voxel_keys(xyz, size):
    cell = np.floor((xyz - xyz.min(0)) / size).astype(np.int64)
    dims = cell.max(0) + 1
    return (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]


def normalise(xyz):
    """Centred on its mean and scaled so that the largest coordinate magnitude is 1 (PointNetVLAD's
    zero mean, inside [-1, 1])."""
    centred = xyz - xyz.mean(0)
    scale = np.abs(centred).max()
    return centred / scale if scale > 0 else centred
