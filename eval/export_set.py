"""`structvpr export-set DATA --format F --query T1 --database T2 --out DIR`: a query x database pair
of a dataset's traversals (traversal or condition names; "all" for every pair, each in its own
subfolder DIR/<query>__<database>/) written as the test set of another place-recognition tool, with
the ground truth of the traversals' poses.

- vprbench: VPR-Bench's layout (eval.vprbench.write_image_set): query/, ref/, ground_truth_new.npy
  (rows [query index, [reference indices]]) and sequence.json.
- vpr-methods: gmberton's VPR-methods-evaluation: queries/ and database/ of JPEGs named
  `@<UTM easting>@<UTM northing>@<traversal>@<timestamp>@.jpg`; the tool parses
  `path.split("@")[1:3]` and takes as positives the database images within its
  --positive_dist_threshold (25 m) by a radius search on them.
- hloc: images/query/ and images/db/ (<timestamp>.png), queries_with_intrinsics.txt (`name PINHOLE
  w h fx fy cx cy`), db_list.txt, pairs-query-gt.txt (`query db` per positive, as
  pairs-query-netvlad.txt), query_poses.txt (`name qw qx qy qz tx ty tz` world-to-camera, hloc's
  results format) and sfm_reference/, a COLMAP model of the database images at their poses (no
  points: hloc.triangulation builds them).
- pointnetvlad: PointNetVLAD's benchmark layout (MinkLoc3D reads it too): per traversal
  pointcloud_<spacing>m/<timestamp>.bin (float64 x y z, `points` rows) and
  pointcloud_locations_<spacing>m.csv (timestamp,northing,easting), and evaluation_database.pickle
  / evaluation_query.pickle (the database and query sets of their evaluate.py: both traversals in
  both, query_sets[n][i][m] the positives of query i of traversal n in traversal m). A submap is
  recon's (as the voxel grids have it): the points of a frame's last `keyframes` keyframes of the
  reconstruction `source` in the box at its camera, in that box's gravity-aligned frame (x along
  the heading, y right, z down); as PointNetVLAD's, the ground plane (RANSAC) removed, downsampled
  to `points` (voxel-grid centroids, padded by repeats when fewer), centred and scaled into
  [-1, 1]. Submaps are `spacing_m` of travel apart.

Positives are database frames whose horizontal UTM position (northing, easting: the traversal's
origin plus its local north-east-down positions) lies within `positive_m` of the query's, as
VPR-methods-evaluation and PointNetVLAD count them. Frames: the split part (the dataset's
split.toml, else the default split, as `evaluate` without runs) or all of them. Images: the left
camera's, demosaiced RGB, hood rows cut (`crop`) and resized (`size`). Same settings, same bytes.
"""

import dataclasses
import hashlib
import json
import math
import pickle
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from core.config import SEED_MAX, choice, ranged, validate, within
from core.errors import ConfigError, DataError
from core.files import write_bytes, write_json, write_text
from core.frames import invert_se3, so3_to_quaternion, world_to_utm
from recon.voxelize import BOX_RANGE, DEFAULT_BOX, KEYFRAMES_RANGE
from simworld.traversal import open_dataset

FORMATS = ("vprbench", "vpr-methods", "hloc", "pointnetvlad")
PARTS = ("train", "val", "test", "all")
INFO = "export.json"


@dataclasses.dataclass
class ExportSetConfig:
    data: str = ""  # dataset folder of traversals
    models: str = ""  # real RobotCar: the SDK's models/ folder
    format: str = choice("vprbench", *FORMATS)
    query: str = ""  # traversal or condition name, or "all"
    database: str = ""  # traversal or condition name, or "all"
    part: str = choice("test", *PARTS)  # all: every frame
    positive_m: float = ranged(
        25.0, 0.0, 1e4, open_lo=True
    )  # positives: database frames within this horizontal distance
    size: tuple[int, int] = ranged(
        (0, 0), 0, 8192
    )  # images: (W, H) after the crop; (0, 0): as recorded
    crop: str = "none"  # images: hood rows cut off the bottom: none, a number, or a
    #                                 training preset, TOML or run folder (its data.crop_bottom)
    source: str = "stereo-dso"  # pointnetvlad: the reconstruction cut into submaps, or "gt"
    spacing_m: float = ranged(
        20.0, 0.0, 1e4, open_lo=True
    )  # pointnetvlad: travel between submaps (its test sets: 20 m)
    keyframes: int = within(
        10, KEYFRAMES_RANGE
    )  # pointnetvlad: a submap's keyframes, as recon's grids
    box: tuple[float, float, float] = within(
        DEFAULT_BOX, BOX_RANGE
    )  # pointnetvlad: the box at the camera (m)
    points: int = ranged(4096, 1, 10**6)  # pointnetvlad: points per submap
    ground_m: float = ranged(
        0.25, 0.0, 100.0, open_lo=True
    )  # pointnetvlad: points this close to the ground plane are removed
    seed: int = ranged(0, 0, SEED_MAX)  # pointnetvlad: RANSAC and downsampling draws
    out: str = ""
    quiet: bool = False


def main(config):
    """Writes the export of every pair asked for; returns their folders."""
    from recon.export import replace_dir

    from .protocol import unique_pairs

    _check(config)
    log = (lambda m: None) if config.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    traversals = open_dataset(config.data, config.models or None)
    frames, split = part_frames(config, traversals)
    queries, databases = (
        _chosen(config, traversals, frames, which) for which in ("query", "database")
    )
    if config.query == config.database == "all":
        pairs = unique_pairs(queries)
    else:
        pairs = [(q, d) for q in queries for d in databases if q is not d]
    if not pairs:
        raise ConfigError(
            f"export-set: no pair of different traversals in {config.query} x {config.database}"
        )
    out = Path(config.out)
    if "@" in str(out.resolve()) and config.format == "vpr-methods":
        raise ConfigError(
            f"export-set: {out.resolve()} holds an '@': VPR-methods-evaluation reads the "
            "UTM coordinates from the whole path split at '@'; choose another folder"
        )
    crop = hood_rows(config.crop)
    folders = []
    for q, db in pairs:
        folder = out if len(pairs) == 1 else out / f"{q.name}__{db.name}"
        folders.append(folder)
        fq, fdb = frames[q.name], frames[db.name]
        settings = _settings(config, crop, q, fq, db, fdb)
        if _done(folder, settings):
            log(f"export-set {q.name} x {db.name}: {folder} is up to date")
            continue
        start = time.perf_counter()
        info = {
            "format": config.format,
            "dataset": str(config.data),
            "part": config.part,
            "split": split,
            "positive_m": config.positive_m,
            "query": _describe(q, fq),
            "database": _describe(db, fdb),
            "settings": settings,
        }
        replace_dir(folder, lambda tmp: _write(Path(tmp), config, crop, q, fq, db, fdb, info))
        log(
            f"export-set {q.name} x {db.name}: {len(fq)} queries, {len(fdb)} database frames, "
            f"{info['queries_with_positives']} with a positive within {config.positive_m:g} m -> {folder} "
            f"({time.perf_counter() - start:.1f} s)"
        )
    return folders


def _check(config):
    if not config.data or not config.out:
        raise ConfigError("export-set: data (a dataset folder) and out are required")
    if not config.query or not config.database:
        raise ConfigError(
            "export-set: give the query and the database (traversal or condition names, or all)"
        )
    validate(config, "export-set")
    if 0 in config.size and any(config.size):
        raise ConfigError(
            f"export-set: size must be two positive numbers W H (or 0 0: as recorded), "
            f"got {config.size}"
        )
    if config.format == "pointnetvlad" and (any(config.size) or hood_rows(config.crop)):
        raise ConfigError(
            "export-set: size and crop are for the image formats; pointnetvlad writes point clouds"
        )


def hood_rows(crop):
    """Rows cut off the bottom of each image: `crop` "none", a number, or a training config (a
    preset name, a TOML file, or a run folder) whose data.crop_bottom is taken."""
    if crop in ("", "none"):
        return 0
    if crop.isdigit():
        return int(crop)
    from learning.config import load_config

    path = Path(crop)
    return load_config(path / "config.toml" if path.is_dir() else crop).data.crop_bottom


def part_frames(config, traversals):
    """{traversal name: frame indices} of the part exported, and where the split came from."""
    if config.part == "all":
        return {t.name: np.arange(len(t)) for t in traversals}, "all frames"
    from learning.config import SplitConfig
    from learning.split import dataset_parts

    labels, source = dataset_parts(config.data, traversals, SplitConfig())
    return {t.name: np.flatnonzero(l == config.part) for t, l in zip(traversals, labels)}, source


def condition(t):
    return t.sim_meta.get("condition", {}).get("name", "") if t.has_sim else ""


def _chosen(config, traversals, frames, which):
    """The traversals that `config.query` or `config.database` names, each with frames in the part."""
    name = getattr(config, which)
    if name == "all":
        chosen = [t for t in traversals if len(frames[t.name])]
    else:
        chosen = [t for t in traversals if t.name == name] or [
            t for t in traversals if condition(t) == name
        ]
        if not chosen:
            known = ", ".join(f"{t.name} ({condition(t) or 'no condition'})" for t in traversals)
            raise ConfigError(
                f"export-set: {which} {name!r} is no traversal or condition of {config.data}; "
                f"there are {known}"
            )
        if len(chosen) > 1:
            raise ConfigError(
                f"export-set: {len(chosen)} traversals have condition {name!r} "
                f"({', '.join(t.name for t in chosen)}); give the {which} by traversal name"
            )
        if not len(frames[chosen[0].name]):
            raise DataError(chosen[0].path, f"no frames in the {config.part} part of the split")
    return chosen


def _settings(config, crop, q, fq, db, fdb):
    """What an export in a folder must have been made with to be kept: the config and the frames."""
    keep = {
        k: v
        for k, v in dataclasses.asdict(config).items()
        if k not in ("out", "quiet", "query", "database")
    }
    digest = hashlib.sha256()
    for t, f in ((q, fq), (db, fdb)):
        digest.update(t.name.encode() + t.timestamps[f].tobytes())
    return json.loads(
        json.dumps(
            {
                **keep,
                "crop_bottom": crop,
                "query": q.name,
                "database": db.name,
                "frames_sha256": digest.hexdigest(),
            }
        )
    )


def _done(folder, settings):
    info = folder / INFO
    if not folder.exists() or not any(folder.iterdir()):
        return False
    if not info.is_file():
        raise ConfigError(
            f"export-set: {folder} exists and holds no {INFO}: not an export of this "
            "command; give a new or empty folder"
        )
    try:
        return json.loads(info.read_text()).get("settings") == settings
    except (OSError, json.JSONDecodeError):
        return False


def _describe(t, f):
    return {"traversal": t.name, "condition": condition(t), "frames": int(len(f))}


def utm(t, frames):
    """(N, 3) UTM northing, easting, down of the left camera at `frames`."""
    if t.origin is None:
        raise DataError(t.path, "no world origin: the UTM positions of its frames are unknown")
    return world_to_utm(t.poses[frames, :3, 3], t.origin)


def positives(utm_query, utm_database, radius):
    """(Q x D) bool: database positions within `radius` metres of each query's, horizontally."""
    from scipy.spatial.distance import cdist

    return cdist(utm_query[:, :2], utm_database[:, :2]) <= radius


def _write(folder, config, crop, q, fq, db, fdb, info):
    gt = positives(utm(q, fq), utm(db, fdb), config.positive_m)
    info["queries_with_positives"] = int(gt.any(1).sum())
    if config.format == "pointnetvlad":
        info["submaps"] = write_pointnetvlad(folder, config, [(db, fdb), (q, fq)])
    else:
        images = _Images(crop, config.size)
        {"vprbench": write_vprbench, "vpr-methods": write_vpr_methods, "hloc": write_hloc}[
            config.format
        ](folder, images, q, fq, db, fdb, gt)
        info["image_size"] = images.sizes
        info["crop_bottom"] = crop
    write_json(folder / INFO, info)  # last: a folder with it is a finished export


class _Images:
    """The left images of frames, hood rows cut and resized; K scaled alike."""

    def __init__(self, crop, size):
        self.crop, self.size, self.sizes = crop, tuple(size), {}

    def out_size(self, t):
        w, h = t.image_size
        if self.crop >= h:
            raise ConfigError(
                f"export-set: crop {self.crop} cuts all {h} rows of the images of {t.path}"
            )
        size = self.size if any(self.size) else (w, h - self.crop)
        self.sizes[t.name] = list(size)
        return size

    def __call__(self, t, frames):
        from learning.data import crop_and_resize

        size = self.out_size(t)
        for i in frames:
            yield crop_and_resize(t.image(int(i), "left"), self.crop, size)

    def intrinsics(self, t):
        """K of the written images: the crop keeps the top-left origin, the resize scales it (in
        COLMAP's convention, pixel centres at +0.5, scaling is exact)."""
        w, h = t.image_size
        size = self.out_size(t)
        K = t.intrinsics("left").copy()
        K[0] *= size[0] / w
        K[1] *= size[1] / (h - self.crop)
        return K, size


def _encode(path, rgb, ext):
    ok, buf = cv2.imencode(
        ext,
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == ".jpg" else [],
    )
    if not ok:
        raise DataError(path, "could not encode the image")
    write_bytes(path, buf.tobytes())


def write_vprbench(folder, images, q, fq, db, fdb, gt):
    from .vprbench import write_image_set

    write_image_set(
        folder, images(q, fq), images(db, fdb), [np.flatnonzero(row) for row in gt], sequence=True
    )


def vpr_methods_name(t, i, position):
    """`@<UTM easting>@<UTM northing>@<traversal>@<timestamp>@.jpg` of frame i at UTM `position`."""
    return f"@{float(position[1])!r}@{float(position[0])!r}@{t.name}@{int(t.timestamps[i])}@.jpg"  # exact floats


def write_vpr_methods(folder, images, q, fq, db, fdb, gt):
    for sub, t, f in (("queries", q, fq), ("database", db, fdb)):
        for i, position, rgb in zip(f, utm(t, f), images(t, f)):
            _encode(folder / sub / vpr_methods_name(t, i, position), rgb, ".jpg")


def write_hloc(folder, images, q, fq, db, fdb, gt):
    from recon.export import add_colmap_image, colmap_model

    names = {}
    for sub, t, f in (("query", q, fq), ("db", db, fdb)):
        names[sub] = [f"{sub}/{int(t.timestamps[i])}.png" for i in f]
        for name, rgb in zip(names[sub], images(t, f)):
            _encode(folder / "images" / name, rgb, ".png")
    K, (w, h) = images.intrinsics(q)
    write_text(
        folder / "queries_with_intrinsics.txt",
        "".join(
            f"{n} PINHOLE {w} {h} {' '.join(repr(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))}\n"
            for n in names["query"]
        ),
    )
    write_text(folder / "db_list.txt", "".join(n + "\n" for n in names["db"]))
    write_text(
        folder / "pairs-query-gt.txt",
        "".join(f"{names['query'][a]} {names['db'][b]}\n" for a, b in zip(*np.nonzero(gt))),
    )
    lines = []
    for name, pose in zip(names["query"], q.poses[fq]):
        T = invert_se3(pose)  # hloc's results: world-to-camera, quaternion w first
        values = (*so3_to_quaternion(T[:3, :3]), *T[:3, 3])
        lines.append(" ".join([name, *(repr(float(v)) for v in values)]) + "\n")
    write_text(folder / "query_poses.txt", "".join(lines))
    K, size = images.intrinsics(db)
    model = colmap_model(K, size)
    for image_id, (name, pose) in enumerate(zip(names["db"], db.poses[fdb]), 1):
        add_colmap_image(model, image_id, name, pose)
    (folder / "sfm_reference").mkdir()
    model.write_binary(str(folder / "sfm_reference"))


# -- point clouds ---------------------------------------------------------------------------------


def write_pointnetvlad(folder, config, runs):
    """The submaps of each (traversal, frames) of `runs` with their CSVs and the evaluation sets;
    returns {traversal: {"submaps": written, "padded": those with fewer points, repeated}}."""
    from .protocol import spaced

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
    """(frame, (points, 3) normalised cloud, points found) of each of `frames` whose submap has points."""
    from recon.grids import submap_windows
    from recon.submaps import load_source
    from recon.voxelize import to_box_frame

    rec = load_source(t, config.source)
    windows = submap_windows(rec.keyframes, len(rec.timestamps), config.keyframes)
    half = np.asarray(config.box) / 2
    for i in frames:
        i = int(i)
        if i >= len(rec.timestamps) or windows[i] is None or not rec.valid[i]:
            continue
        local = to_box_frame(rec.points_between(*windows[i]), rec.poses[i])
        local = local[np.all((local >= -half) & (local < half), axis=1)]  # as recon.voxelize bins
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
