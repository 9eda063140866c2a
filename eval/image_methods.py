"""The methods of an image-set evaluation (eval.images): our runs' appearance descriptors
(run_rows) and the baselines (baseline_rows). Each is a row with its query x reference
distances and encoding time per image, or the reason it did not run; the images of the set
are decoded once where they fit in memory (Images)."""

import logging
import time
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from core.errors import DataError, EvalError
from learning import build_model
from learning.config import load_config as load_train_config
from learning.data import prepare_image
from learning.descriptors import descriptor_fn, inference_precision, load_model
from learning.inference import padded
from simworld.traversal import open_dataset

from . import baselines as baseline_registry
from . import sim_to_real
from .metrics import pairwise_distances
from .runs import run_label
from .vprbench import open_image_set

logger = logging.getLogger(__name__)

CACHE_BYTES = 2 * 1024**3  # hold the decoded images in memory below this size


class Images:
    """The query and reference images of an ImageSet, decoded once when they fit in memory."""

    def __init__(self, image_set):
        self.set = image_set
        first = image_set.query_image(0)
        total = first.nbytes * (len(image_set.query_paths) + len(image_set.ref_paths))
        self.cache = {} if total < CACHE_BYTES else None
        self.shapes = {"query": {}, "ref": {}}  # index -> shape of the images decoded so far

    def count(self, which):
        return len(self.set.query_paths if which == "query" else self.set.ref_paths)

    def get(self, which, indices):
        indices = [int(i) for i in indices]
        if self.cache is None:
            out = list(self.set.images(which, indices))
        else:
            if which not in self.cache:
                self.cache[which] = list(self.set.images(which))
            out = [self.cache[which][i] for i in indices]
        self.shapes[which].update(zip(indices, (im.shape for im in out)))
        return out

    def chunks(self, which, size):
        n = self.count(which)
        for s in range(0, n, size):
            yield self.get(which, range(s, min(n, s + size)))


def new_row(name, kind, metric, meta=None):
    """A method's row before it ran (status "ok" until it fails)."""
    return {
        "name": name,
        "kind": kind,
        "metric": metric,
        "meta": dict(meta or {}),
        "status": "ok",
        "distances": None,
        "encode_ms": None,
    }


def encode(images, config, fn, join, batch=None):
    """(query, ref, ms per image) of fn over the images in chunks, after one untimed warm-up
    call (first-call allocations and kernel builds are not encoding time)."""
    batch = batch or max(16, config.describe_batch)
    fn(images.get("query", range(1)))
    out, seconds, n = {}, 0.0, 0
    for which in ("query", "ref"):
        parts = []
        for chunk in images.chunks(which, batch):
            t0 = time.perf_counter()
            parts.append(fn(chunk))
            seconds += time.perf_counter() - t0
            n += len(chunk)
        out[which] = join(parts)
    return out["query"], out["ref"], 1000.0 * seconds / max(n, 1)


# -- our runs -------------------------------------------------------------------------------------


def appearance_model(model, ck):
    """(appearance-only PlaceNet, its checkpoint dict) of a loaded run model: the model itself
    for an appearance run, the appearance branch of a composite one (its part of the descriptor;
    a weighted fusion's w_A only scales it). None for a structure-only model."""
    if model.appearance is None:
        return None, ck
    if model.modality == "appearance":
        return model, ck
    kwargs = {**ck["model_kwargs"], "modality": "appearance", "dim_f": None}
    app = build_model(**kwargs)
    app.appearance.load_state_dict(model.appearance.state_dict())
    return app.eval(), {**ck, "model_kwargs": kwargs, "grid_shape": None}


def run_rows(runs, config, images, trust_run=False):
    """Rows of our runs: [(role, path)] -> the appearance descriptor of each, plus (for the
    sim-to-real study) each sim run's network at its initial random weights; L1 distances."""
    rows = []
    for row, model, ck in _run_models(runs, config, trust_run):
        if model is not None:
            try:
                q, r, ms, precision = _describe(model, ck, images, config)
                row["meta"]["precision"] = precision
                row["distances"], row["encode_ms"] = pairwise_distances(q, r, "l1"), ms
            except EvalError as e:
                row["status"] = f"cannot run on these images: {e}"
        rows.append(row)
    return rows


def _run_models(runs, config, trust_run):
    """(row, appearance model or None where it cannot run, its checkpoint) of each run."""
    for role, run in runs:
        run = Path(run)
        cfg = load_train_config(run / "config.toml")
        model, ck = load_model(run, trust_run=trust_run)
        label = run_label(cfg)
        meta = {
            "run": str(run),
            "role": role,
            "seed": cfg.seed,
            "modality": cfg.modality,
            "image_size": list(ck["data"]["image_size"]),
        }
        name = role or (label if cfg.modality == "appearance" else f"{label} appearance branch")
        row = new_row(name, "ours", "l1", meta)
        app, app_ck = appearance_model(model, ck)
        if app is None:
            row["status"] = "not run: a structure-only run needs voxel grids, an image set has none"
            yield row, None, None
            continue
        row["meta"]["descriptor"] = (
            "the run's model"
            if cfg.modality == "appearance"
            else "the appearance branch of the run's model"
        )
        yield row, app, app_ck
        if config.study and role == "sim":
            init = sim_to_real.random_init_model(ck["model_kwargs"], cfg.seed)
            init_app, init_ck = appearance_model(init, ck)
            what = "initial random weights of the sim run"
            init_meta = {**meta, "role": "random-init", "descriptor": what}
            yield new_row("random-init", "ours", "l1", init_meta), init_app, init_ck


def _describe(model, ck, images, config):
    """(query descriptors, ref descriptors, ms per image, precision chosen) with `model`
    (appearance only)."""
    device = "cuda" if torch.cuda.is_available() else "cpu"
    model = model.to(device)
    batch = max(1, config.describe_batch)
    precision = inference_precision(model, ck, config.precision, device, batch).as_dict()
    fn = descriptor_fn(model, device, precision["precision"])
    size = tuple(ck["data"]["image_size"])

    def encode_chunk(chunk):
        x = np.stack([prepare_image(im, 0, size) for im in chunk])
        if len(x) < batch:
            x = x[padded(np.arange(len(x)), batch)]  # one shape, one kernel build
        return fn(torch.from_numpy(x), None)[: len(chunk)].numpy()

    q, r, ms = encode(images, config, encode_chunk, np.concatenate, batch)
    if not (np.isfinite(q).all() and np.isfinite(r).all()):
        raise EvalError("the model gives non-finite descriptors on these images")
    return q, r, ms, precision


# -- the baselines --------------------------------------------------------------------------------

LABELS = {"netvlad": "NetVLAD", "densevlad": "DenseVLAD", "mpf": "Multi-Process Fusion"}


class _Fitting:
    """(images, poses or None, description) that NetVLAD and DenseVLAD are fitted on, read once:
    by default a sample of the set's own references, else config.fit (another VPR-Bench set, or
    a dataset of traversals, whose poses NetVLAD trains on)."""

    def __init__(self, config, images):
        self.config, self.images = config, images

    @cached_property
    def data(self):
        n = max(1, self.config.fit_images)
        if not self.config.fit:
            idx = _evenly(self.images.count("ref"), n)
            return (
                self.images.get("ref", idx),
                None,
                (
                    f"{len(idx)} of the set's own reference images "
                    "(unsupervised: vocabulary / k-means and PCA only, no labels)"
                ),
            )
        path = Path(self.config.fit)
        if (path / "ref").is_dir():
            other = open_image_set(path)
            idx = _evenly(len(other.ref_paths), n)
            return list(other.images("ref", idx)), None, f"{len(idx)} reference images of {path}"
        return _traversal_fitting(path, self.config, n)


def _evenly(count, n):
    """At most n indices of range(count), evenly spread."""
    return np.unique(np.linspace(0, count - 1, min(n, count)).astype(int))


def _traversal_fitting(path, config, n):
    travs = open_dataset(path, config.models or None)
    if not travs:
        raise DataError(path, "fit: neither a VPR-Bench dataset (ref/) nor a dataset of traversals")
    per = max(1, n // len(travs))
    ims, poses = [], []
    for t in travs:
        f = _evenly(len(t), per)
        ims.append([t.image(int(i)) for i in f])
        poses.append(t.poses[f])
    return (
        ims,
        poses,
        (
            f"{sum(map(len, ims))} frames of {len(travs)} traversal(s) of {path} "
            "(with poses: NetVLAD trained on their pairs)"
        ),
    )


def baseline_rows(config, images, sequence):
    """Rows of the configured baselines with their distances (or the reason they did not run);
    `sequence`: sequence_decision's dict (the sequence methods run only where it says yes)."""
    configured = baseline_registry.configured(config)
    rows, fitting = [], _Fitting(config, images)
    for name, params in configured:
        b = baseline_registry.get(name, **params)
        kind = "baseline" if name in ("netvlad", "densevlad") else "sequence"
        label = LABELS.get(name) or f"SeqSLAM (ds {params.get('ds', 10)})"
        row = new_row(label, kind, b.metric, {"params": params})
        rows.append(row)
        if kind == "sequence" and not sequence["used"]:
            row["status"] = (
                "not run: the query and reference sets are not sequences "
                f"({sequence['why']}; --sequence yes runs it)"
            )
            continue
        try:
            _run_baseline(row, name, b, config, images, fitting)
        except EvalError as e:
            row["status"] = f"cannot run on these images: {e}"
            logger.info(f"{label}: {row['status']}")
    return rows


def _run_baseline(row, name, b, config, images, fitting):
    """Fills `row` with baseline `b`'s distances, encoding time and notes."""
    t0 = time.perf_counter()
    if name in ("netvlad", "densevlad"):
        ims, poses, what = fitting.data
        row["meta"]["fitted_on"] = what
        b.fit(ims, poses)
        logger.info(f"{row['name']}: fitted on {what} in {time.perf_counter() - t0:.0f} s")
        q, r, ms = encode(images, config, b.descriptors, np.concatenate)
        row["distances"] = pairwise_distances(q, r, b.metric)
    else:
        join = _join_columns if name == "seqslam" else _join_dicts
        q, r, ms = encode(images, config, b.features, join)
        row["distances"] = b.distances_from_features(q, r)
    row["encode_ms"] = ms
    if hasattr(b, "resized_up"):
        shapes = [*images.shapes["query"].values(), *images.shapes["ref"].values()]
        n = row["meta"]["resized_up"] = sum(map(b.resized_up, shapes))
        if n:
            row["meta"]["note"] = (
                f"{n} of {len(shapes)} images below its minimum "
                f"(shorter side {b.min_side} px) resized up to it"
            )
            logger.info(f"{row['name']}: {row['meta']['note']}")
    if hasattr(b, "choice"):
        row["meta"]["precision"] = b.choice.as_dict()


def _join_columns(parts):
    """SeqSLAM's features of the chunks: one column per image."""
    return np.concatenate(parts, 1)


def _join_dicts(parts):
    """MPF's features of the chunks: a dict of arrays, one row per image."""
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
