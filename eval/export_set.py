"""A query x database pair of a dataset's traversals written as the test set of another
place-recognition tool, with the ground truth of the traversals' poses.

    structvpr export-set DATA --format F --query T1 --database T2 --out DIR

T1 and T2 are traversal or condition names, or "all" for every pair, each in its own subfolder
DIR/<query>__<database>/. The image formats are written by eval.export_images, the point clouds
by eval.export_pointclouds.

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
import logging
import time
from pathlib import Path

import numpy as np

from core.config import SEED_MAX, choice, ranged, validate, within
from core.errors import ConfigError, DataError
from core.files import write_json
from core.voxels import BOX_RANGE, DEFAULT_BOX, KEYFRAMES_RANGE
from learning.config import SplitConfig
from learning.config import load_config as load_train_config
from learning.split import dataset_parts
from recon.export_formats import replace_dir
from simworld.traversal import open_dataset

from .export_images import ExportImages, write_hloc, write_vpr_methods, write_vprbench
from .export_pointclouds import write_pointnetvlad
from .export_positions import positives, utm
from .runs import unique_pairs

logger = logging.getLogger(__name__)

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
    _check(config)
    say = logger.debug if config.quiet else logger.info
    traversals = open_dataset(config.data, config.models or None)
    frames, split = part_frames(config, traversals)
    pairs = _pairs(config, traversals, frames)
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
            say(f"export-set {q.name} x {db.name}: {folder} is up to date")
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
        say(
            f"export-set {q.name} x {db.name}: {len(fq)} queries, {len(fdb)} database frames, "
            f"{info['queries_with_positives']} with a positive within {config.positive_m:g} m "
            f"-> {folder} ({time.perf_counter() - start:.1f} s)"
        )
    return folders


def _pairs(config, traversals, frames):
    """The (query, database) traversals asked for: every unique pair where both are "all"."""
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
    return pairs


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
    path = Path(crop)
    return load_train_config(path / "config.toml" if path.is_dir() else crop).data.crop_bottom


def part_frames(config, traversals):
    """{traversal name: frame indices} of the part exported, and where the split came from."""
    if config.part == "all":
        return {t.name: np.arange(len(t)) for t in traversals}, "all frames"
    labels, source = dataset_parts(config.data, traversals, SplitConfig())
    return {
        t.name: np.flatnonzero(part == config.part) for t, part in zip(traversals, labels)
    }, source


def condition(t):
    return t.sim_meta.get("condition", {}).get("name", "") if t.has_sim else ""


def _chosen(config, traversals, frames, which):
    """The traversals that `config.query` or `config.database` names, each with frames in the
    part."""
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
    """What an export in a folder must have been made with to be kept: the config and the
    frames."""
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


def _write(folder, config, crop, q, fq, db, fdb, info):
    gt = positives(utm(q, fq), utm(db, fdb), config.positive_m)
    info["queries_with_positives"] = int(gt.any(1).sum())
    if config.format == "pointnetvlad":
        info["submaps"] = write_pointnetvlad(folder, config, [(db, fdb), (q, fq)])
    else:
        images = ExportImages(crop, config.size)
        {"vprbench": write_vprbench, "vpr-methods": write_vpr_methods, "hloc": write_hloc}[
            config.format
        ](folder, images, q, fq, db, fdb, gt)
        info["image_size"] = images.sizes
        info["crop_bottom"] = crop
    write_json(folder / INFO, info)  # last: a folder with it is a finished export
