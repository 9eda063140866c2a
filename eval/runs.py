"""The runs an evaluation compares and the frames it reads. Run folders (with their
sim-to-real roles) and their labels; the split table of a run (RUN/split.json, learning.split)
and the one split that all runs evaluated side by side share; each traversal's frames of a
split part, the training frames that fit the baselines, the frames a sequence method sees
(spaced) and the traversal pairs."""

import itertools
import json
from pathlib import Path

import numpy as np

from core.errors import DataError
from learning.config import SplitConfig
from learning.split import dataset_parts

from . import sim_to_real


def find_runs(paths):
    """Run folders (holding model.pt or config.toml + split.json) among `paths` and their
    immediate subfolders, in order."""
    runs = []
    for p in map(Path, paths):
        if (p / "split.json").is_file():
            runs.append(p)
        elif p.is_dir():
            runs += sorted(q for q in p.iterdir() if (q / "split.json").is_file())
        else:
            raise DataError(p, "run folder not found")
    if paths and not runs:
        raise DataError(paths[0], "no run folder (with split.json) here")
    return runs


def runs_with_roles(config):
    """[(role or None, run folder)] from config.runs (`RUN` or `ROLE=RUN`; a folder of runs
    expands to its runs, each with the folder's role); the roles are checked against
    config.study."""
    runs = []
    for role, path in sim_to_real.parse_runs(config.runs):
        runs += [(role, r) for r in find_runs([path])]
    sim_to_real.check(config.study, [role for role, _ in runs])
    return runs


def run_label(cfg, stage=None):
    """The name of a run's descriptor in the tables, from its TrainConfig: its modality, the
    grid and depth of a structure one, the fusion (and dim_f) of a composite one; `stage`: a
    staged run's single-modality branch."""
    modality = stage or cfg.modality
    if modality == "appearance":
        return "appearance"
    if modality == "structure":
        return f"structure ({cfg.data.grid}, d_S {cfg.depth_s})"
    names = {"concat": "concat", "weighted": "weighted concat", "linear": "linear", "mlp": "MLP"}
    label = names.get(cfg.fusion, cfg.fusion)
    return f"{label} {cfg.dim_f}" if cfg.dim_f else label


def distinct_names(names, runs):
    """`names` with the run folder's name appended to each name that repeats and has a run
    (runs[i]: a path, or None for a baseline)."""
    count = {}
    for n in names:
        count[n] = count.get(n, 0) + 1
    return [
        f"{n} [{Path(run).name}]" if count[n] > 1 and run is not None else n
        for n, run in zip(names, runs)
    ]


def read_split(run):
    """{traversal name: (timestamps, part of each)} of RUN/split.json."""
    path = Path(run) / "split.json"
    try:
        table = json.loads(path.read_text())["traversals"]
        split = {
            name: (np.asarray(v["timestamps"], np.int64), np.asarray(v["part"], str))
            for name, v in table.items()
        }
    except (
        OSError,
        ValueError,
        KeyError,
        TypeError,
        AttributeError,
        OverflowError,
    ) as e:  # a damaged table
        raise DataError(path, f"not a split table: {type(e).__name__}: {e}") from None
    for name, (ts, part) in split.items():
        if ts.ndim != 1 or ts.shape != part.shape:
            raise DataError(path, f"{name}: timestamps and parts are not two lists of one length")
    return split


def shared_split(runs, traversals, config):
    """(split table, where it came from) of the evaluation: that of the runs trained on this
    dataset, which must agree on config.part; runs trained elsewhere (a sim-trained run
    evaluated on real traversals) take the test frames from those runs or, when none was, from
    the dataset's own split."""
    local = [r for r in runs if any(t.name in read_split(r) for t in traversals)]
    if not local:
        labels, split_path = dataset_parts(config.data, traversals, SplitConfig())
        return {t.name: (t.timestamps, part) for t, part in zip(traversals, labels)}, split_path
    split, split_path = read_split(local[0]), local[0] / "split.json"
    for r in local[1:]:
        other = read_split(r)
        if any(
            t.name in split
            and t.name in other
            and not np.array_equal(split[t.name][1] == config.part, other[t.name][1] == config.part)
            for t in traversals
        ):
            raise DataError(
                r / "split.json",
                f"its {config.part} frames differ from {split_path}; "
                "runs compared side by side must share one split",
            )
    return split, split_path


def part_frames(traversal, split, part, path="split.json"):
    """Indices of the frames of `traversal` in `part` according to a split table."""
    if traversal.name not in split:
        return np.zeros(0, np.int64)
    ts, labels = split[traversal.name]
    chosen = set(ts[labels == part].tolist())
    idx = np.flatnonzero(np.isin(traversal.timestamps, list(chosen)))
    if len(idx) != len(chosen):
        raise DataError(
            path,
            f"{traversal.name}: {len(chosen) - len(idx)} {part} frame(s) of the split "
            "are not in the traversal (was the dataset regenerated?)",
        )
    return idx


def fitting_frames(config, train):
    """The training frames that fit the baselines and the dimension study's PCA: at most
    config.train_frames a traversal, drawn at random (seed 0)."""
    rng = np.random.default_rng(0)
    return [
        np.sort(rng.choice(f, config.train_frames, replace=False))
        if len(f) > config.train_frames
        else f
        for f in train
    ]


def spaced(poses, frames, spacing_m):
    """Subset of `frames` spaced by >= spacing_m of travelled distance (paper: 0.5 m)."""
    if len(frames) == 0:
        return frames
    keep, travelled = [frames[0]], 0.0
    pos = poses[frames, :3, 3]
    for k in range(1, len(frames)):
        travelled += float(np.linalg.norm(pos[k] - pos[k - 1]))
        if travelled >= spacing_m:
            keep.append(frames[k])
            travelled = 0.0
    return np.asarray(keep)


def unique_pairs(names):
    """Every unique pair (query, database) of traversals, query before database in `names`."""
    return list(itertools.combinations(names, 2))
