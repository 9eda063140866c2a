"""Evaluation on an image set in the VPR-Bench layout (eval.vprbench): queries against
references, beside the traversal protocol (eval.protocol) and written in the same report format.

    eval.evaluate_main({"images": DATASET, "runs": [RUN, ...], "out": REPORT})   # or:
    eval.images.evaluate_images(config)      config: an EvalConfig with `images` set

Methods: the appearance descriptor of each run (an appearance run's model, the appearance branch
of a composite run's model; images resized to the run's data.image_size, no hood crop; grey
images repeated to three channels; L1 distances) and the image baselines: NetVLAD, DenseVLAD
(fitted on `fit`: by default a sample of the set's own reference images, unsupervised, or the
images of another VPR-Bench set or traversal dataset), and the sequence methods SeqSLAM and
Multi-Process Fusion, only where the query and reference sets are sequences (sequence_decision:
the `sequence` setting, else the set's sequence.json, else the table of known VPR-Bench sets,
else a test of the images' order; never the ground truth alone, whose query i <-> reference i
holds for unrelated places too). A baseline that cannot handle the images reports why in its
row; the others still run.

Metrics (VPR-Bench): Recall@N over the queries with a true match; AP = the area under the
precision-recall curve of each query's best match (label: the match is true; score: its
distance), by the trapezoid, as VPR-Bench's `auc(recall, precision)`; the encoding time per
image (descriptor or features, not reading the file).
"""

import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from core.config import from_dict, validate
from core.errors import ConfigError, DataError

from . import baselines as baseline_registry
from . import study as study_mod
from .baselines.images import gray
from .metrics import (
    EvalError,
    NoTrueMatches,
    best_match_ap,
    best_match_pr,
    pairwise_distances,
    recall_at_n,
)
from .vprbench import SEQUENCE_FILE, known_set, open_image_set

CACHE_BYTES = 2 * 1024**3  # hold the decoded images in memory below this size
# Content test: sequences where the median distance between consecutive images is below this
# share of the median between random ones. Measured: drives 0.32-0.49 (Corridor, GardensPoint),
# unrelated places 0.88 (ESSEX3IN1); Nordland's every 100th frame, 0.89, is too sparse to show
# its order, and the table of known sets names it.
ORDER_RATIO = 0.6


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


# -- rows -----------------------------------------------------------------------------------------


def _row(name, kind, metric, meta=None):
    return {
        "name": name,
        "kind": kind,
        "metric": metric,
        "meta": dict(meta or {}),
        "status": "ok",
        "distances": None,
        "encode_ms": None,
    }


def order_ratio(images, which, pairs=200, seed=0):
    """Median distance between consecutive images of "query" or "ref" over the median between
    random pairs of them (two or more apart), on 16x12 grey thumbnails normalised to zero mean
    and unit variance (mean absolute difference); up to `pairs` consecutive pairs evenly spread.
    Low for a drive (neighbours overlap), about 1 for unrelated places; None below 10 images."""
    n = images.count(which)
    if n < 10:
        return None
    starts = np.unique(np.linspace(0, n - 2, min(pairs, n - 1)).astype(int))
    idx = np.unique(np.concatenate([starts, starts + 1]))
    t = np.stack(
        [
            cv2.resize(gray(im), (16, 12), interpolation=cv2.INTER_AREA).ravel()
            for im in images.get(which, idx)
        ]
    ).astype(np.float64)
    t = (t - t.mean(1, keepdims=True)) / np.maximum(t.std(1, keepdims=True), 1e-6)
    at = {int(i): k for k, i in enumerate(idx)}
    consecutive = [np.abs(t[at[i]] - t[at[i + 1]]).mean() for i in starts]
    a, b = np.random.default_rng(seed).choice(len(idx), (2, 4 * len(starts)))
    apart = np.abs(idx[a] - idx[b]) > 1
    others = np.median(np.abs(t[a[apart]] - t[b[apart]]).mean(1)) if apart.any() else 0.0
    return float(np.median(consecutive) / others) if others > 0 else None


def sequence_decision(config, image_set, images):
    """Whether the query and reference sets are sequences (SeqSLAM and Multi-Process Fusion
    run only then) and the rule that decided: {"used", "rule", "why", "setting"}, and the
    content test's "order_ratio" {query, ref} where it decided."""
    out = {"setting": config.sequence}
    yes_no = {True: "yes", False: "no"}
    if config.sequence != "auto":
        return {
            **out,
            "used": config.sequence == "yes",
            "rule": "setting",
            "why": f"sequence = {config.sequence}",
        }
    if image_set.sequence is not None:
        m = image_set.sequence
        return {
            **out,
            "used": m["query"] and m["ref"],
            "rule": "metadata",
            "why": f"{SEQUENCE_FILE}: query {yes_no[m['query']]}, ref {yes_no[m['ref']]}",
        }
    known = known_set(image_set.name)
    if known:
        return {**out, "used": known[1], "rule": "known set", "why": f"known set {known[0]}"}
    ratio = {w: order_ratio(images, w) for w in ("query", "ref")}
    used = all(r is not None and r < ORDER_RATIO for r in ratio.values())
    shown = ", ".join(
        f"{w} {'too few images' if r is None else f'{r:.2f}'}" for w, r in ratio.items()
    )
    return {
        **out,
        "used": used,
        "rule": "content test",
        "order_ratio": ratio,
        "why": f"content test: consecutive / random image distance {shown}, "
        f"{'both' if used else 'not both'} below {ORDER_RATIO}",
    }


def _device():
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def appearance_model(model, ck):
    """(appearance-only PlaceNet, its checkpoint dict) of a loaded run model: the model itself
    for an appearance run, the appearance branch of a composite one (its part of the descriptor;
    a weighted fusion's w_A only scales it). None for a structure-only model."""
    from learning import build_model

    if model.appearance is None:
        return None, ck
    if model.modality == "appearance":
        return model, ck
    kwargs = {**ck["model_kwargs"], "modality": "appearance", "dim_f": None}
    app = build_model(**kwargs)
    app.appearance.load_state_dict(model.appearance.state_dict())
    return app.eval(), {**ck, "model_kwargs": kwargs, "grid_shape": None}


def _describe(model, ck, images, config, precision_meta):
    """(query descriptors, ref descriptors, ms per image) with `model` (appearance only)."""
    import torch

    from learning.data import prepare_image
    from learning.descriptors import descriptor_fn, inference_precision
    from learning.train import padded

    device = _device()
    model = model.to(device)
    batch = max(1, config.describe_batch)
    if "precision" not in precision_meta:
        precision_meta["precision"] = inference_precision(
            model, ck, config.precision, device, batch
        ).as_dict()
    fn = descriptor_fn(model, device, precision_meta["precision"]["precision"])
    size = tuple(ck["data"]["image_size"])

    def encode(chunk):
        x = np.stack([prepare_image(im, 0, size) for im in chunk])
        x = (
            x[padded(np.arange(len(x)), batch)] if len(x) < batch else x
        )  # one shape, one kernel build
        return fn(torch.from_numpy(x), None)[: len(chunk)].numpy()

    q, r, ms = _encode(images, config, encode, np.concatenate, batch)
    if not (np.isfinite(q).all() and np.isfinite(r).all()):
        raise EvalError("the model gives non-finite descriptors on these images")
    return q, r, ms


def run_rows(runs, config, log=print, trust_run=False):
    """Rows of our runs: [(role, path)] -> the appearance descriptor of each, plus (for the
    sim-to-real study) each sim run's network at its initial random weights."""
    from learning import load_model
    from learning.config import load_config as load_train_config

    from .protocol import _run_label

    rows = []
    for role, run in runs:
        run = Path(run)
        cfg = load_train_config(run / "config.toml")
        model, ck = load_model(run, trust_run=trust_run)
        label = _run_label(cfg, None)
        meta = {
            "run": str(run),
            "role": role,
            "seed": cfg.seed,
            "modality": cfg.modality,
            "image_size": list(ck["data"]["image_size"]),
        }
        name = role or (label if cfg.modality == "appearance" else f"{label} appearance branch")
        row = _row(name, "ours", "l1", meta)
        app, app_ck = appearance_model(model, ck)
        if app is None:
            row["status"] = "not run: a structure-only run needs voxel grids, an image set has none"
            rows.append(row)
            continue
        row["meta"]["descriptor"] = (
            "the run's model"
            if cfg.modality == "appearance"
            else "the appearance branch of the run's model"
        )
        rows.append((row, app, app_ck))
        if config.study and role == "sim":
            init = study_mod.random_init_model(ck["model_kwargs"], cfg.seed)
            init_app, init_ck = appearance_model(init, ck)
            r = _row(
                "random-init",
                "ours",
                "l1",
                {
                    **meta,
                    "role": "random-init",
                    "descriptor": "initial random weights of the sim run",
                },
            )
            rows.append((r, init_app, init_ck))
    return rows


def _fit_images(config, images, log):
    """(images, poses or None, description) that NetVLAD and DenseVLAD are fitted on."""
    n = max(1, config.fit_images)
    if not config.fit:
        count = images.count("ref")
        idx = np.unique(np.linspace(0, count - 1, min(n, count)).astype(int))
        return (
            images.get("ref", idx),
            None,
            (
                f"{len(idx)} of the set's own reference images "
                "(unsupervised: vocabulary / k-means and PCA only, no labels)"
            ),
        )
    path = Path(config.fit)
    if (path / "ref").is_dir():
        other = open_image_set(path)
        count = len(other.ref_paths)
        idx = np.unique(np.linspace(0, count - 1, min(n, count)).astype(int))
        return list(other.images("ref", idx)), None, f"{len(idx)} reference images of {path}"
    from simworld.traversal import open_dataset

    travs = open_dataset(path, config.models or None)
    if not travs:
        raise DataError(path, "fit: neither a VPR-Bench dataset (ref/) nor a dataset of traversals")
    per = max(1, n // len(travs))
    ims, poses = [], []
    for t in travs:
        f = np.unique(np.linspace(0, len(t) - 1, min(per, len(t))).astype(int))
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


def baseline_rows(config, images, sequence, log=print):
    """Rows of the configured baselines with their distances (or the reason they did not run);
    `sequence`: sequence_decision's dict (the sequence methods run only where it says yes)."""
    unknown = [n for n in config.baselines if n not in baseline_registry.names()]
    if unknown:
        raise ConfigError(
            f"unknown baseline(s) {', '.join(unknown)}; "
            f"known: {', '.join(baseline_registry.names())}"
        )
    rows, fit = [], []
    labels = {"netvlad": "NetVLAD", "densevlad": "DenseVLAD", "mpf": "Multi-Process Fusion"}
    for name in config.baselines:
        params = dict(getattr(config, name, {}) or {})
        if name in ("netvlad", "mpf"):
            params.setdefault("precision", config.precision)
        label = labels.get(name) or f"SeqSLAM (ds {params.get('ds', 10)})"
        b = baseline_registry.get(name, **params)
        row = _row(
            label,
            "baseline" if name in ("netvlad", "densevlad") else "sequence",
            b.metric,
            {"params": params},
        )
        rows.append(row)
        if row["kind"] == "sequence" and not sequence["used"]:
            row["status"] = (
                "not run: the query and reference sets are not sequences "
                f"({sequence['why']}; --sequence yes runs it)"
            )
            continue
        t0 = time.perf_counter()
        try:
            if name in ("netvlad", "densevlad"):
                if not fit:
                    fit.append(_fit_images(config, images, log))
                ims, poses, what = fit[0]
                row["meta"]["fitted_on"] = what
                b.fit(ims, poses)
                log(f"{label}: fitted on {what} in {time.perf_counter() - t0:.0f} s")
                q, r, ms = _encode(images, config, b.descriptors, np.concatenate)
                row["distances"] = pairwise_distances(q, r, b.metric)
            else:
                join = (
                    (lambda parts: np.concatenate(parts, 1))
                    if name == "seqslam"
                    else (
                        lambda parts: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
                    )
                )
                q, r, ms = _encode(images, config, b.features, join)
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
                    log(f"{label}: {row['meta']['note']}")
            if hasattr(b, "choice"):
                row["meta"]["precision"] = b.choice.as_dict()
        except EvalError as e:
            row["status"] = f"cannot run on these images: {e}"
            log(f"{label}: {row['status']}")
    return rows


def _encode(images, config, fn, join, batch=None):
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


# -- metrics --------------------------------------------------------------------------------------


def set_metrics(distances, positives, ns=(1, 5, 10)):
    """{recall@N..., ap, queries_with_match, best_match_correct} of a (Q x R) distance matrix
    against the ground truth; AP is 0 when no query's best match is right."""
    out = {f"recall@{n}": r for n, r in recall_at_n(distances, positives, ns).items()}
    try:
        out["ap"] = best_match_ap(distances, positives)
    except NoTrueMatches:
        out["ap"] = 0.0
    d = np.asarray(distances)
    best = d.argmin(1)
    out["best_match_correct"] = int(
        (positives[np.arange(len(d)), best] & np.isfinite(d.min(1))).sum()
    )
    return out


def evaluate_images(config, log=print, trust_run=False):
    """Evaluates the runs and baselines of `config` (an EvalConfig, or a dict of its keys) on
    the image set config.images; writes REPORT/report.md, metrics.json and figures/ and returns
    the metrics dict. trust_run=True also reads runs whose files hold pickled objects (an older
    structvpr's; learning.checkpoint)."""
    from . import report
    from .protocol import EvalConfig

    if isinstance(config, dict):
        config = from_dict(EvalConfig, config, "evaluate")
    else:
        validate(config, "evaluate")  # built in code: checked as loading checks one
    if not config.images or not config.out:
        raise ConfigError("evaluate: images and out are required")
    config.recall_ns = sorted(set(config.recall_ns) | {1, 5, 10})
    t_start = time.perf_counter()
    image_set = open_image_set(config.images)
    if not image_set.has_match.any():
        raise DataError(image_set.root / "ground_truth_new.npy", "no query has a true match")
    runs = parse_and_find_runs(config)
    images = Images(image_set)
    sequence = sequence_decision(config, image_set, images)
    log(
        f"{image_set.name}: {len(image_set.query_paths)} queries ({int(image_set.has_match.sum())} "
        f"with a true match), {len(image_set.ref_paths)} references; sequences: "
        f"{'yes' if sequence['used'] else 'no'} ({sequence['why']})"
    )

    rows = []
    for item in run_rows(runs, config, log, trust_run):
        if isinstance(item, dict):
            rows.append(item)
            continue
        row, model, ck = item
        try:
            precision = {}
            q, r, ms = _describe(model, ck, images, config, precision)
            row["meta"].update(precision)
            row["distances"], row["encode_ms"] = pairwise_distances(q, r, "l1"), ms
        except EvalError as e:
            row["status"] = f"cannot run on these images: {e}"
        rows.append(row)
    rows += baseline_rows(config, images, sequence, log)
    if not rows:
        raise ConfigError("evaluate: nothing to evaluate (no run and no baseline)")
    _dedupe(rows)

    methods, curves, units = {}, {}, {}
    for row in rows:
        entry = {
            "kind": row["kind"],
            "metric": row["metric"],
            "status": row["status"],
            "meta": row["meta"],
            "encode_ms": row["encode_ms"],
        }
        if row["distances"] is not None:
            d = row["distances"]
            entry.update(set_metrics(d, image_set.positives, config.recall_ns))
            try:
                p, rc, _ = best_match_pr(d, image_set.positives)
                curves[(row["name"], "query", "ref")] = (p[::-1], rc[::-1])
            except NoTrueMatches:
                pass
            curves[("top1", row["name"])] = d.argmin(1)
            units[row["name"]] = query_units(d, image_set.positives)
            log(
                f"{row['name']}: Recall@1 {100 * entry['recall@1']:.1f} %, AP {entry['ap']:.3f}, "
                f"{row['encode_ms']:.1f} ms per image"
            )
        methods[row["name"]] = entry

    metrics = {
        "config": asdict(config),
        "images": str(image_set.root),
        "dataset": image_set.name,
        "queries": len(image_set.query_paths),
        "references": len(image_set.ref_paths),
        "queries_with_match": int(image_set.has_match.sum()),
        "ground_truth_rows": image_set.rows,
        "sequence": sequence,
        "methods": methods,
    }
    if config.study:
        metrics["study"] = study_mod.summarise(study_rows(methods, units))
    metrics["seconds"] = time.perf_counter() - t_start
    report.write_images(config, metrics, curves, image_set, log)
    return metrics


def query_units(distances, positives):
    """The study's units of one method on an image set: each query's Recall@1 (queries with a
    true match) and its best match's distance and correctness (for the set-level AP)."""
    d = np.asarray(distances)
    best = d.argmin(1)
    correct = positives[np.arange(len(d)), best] & np.isfinite(d.min(1))
    has = positives.any(1)
    return {
        "r1": {int(i): float(correct[i]) for i in np.flatnonzero(has)},
        "best": (d[np.arange(len(d)), best], correct),
    }


def study_rows(methods, units):
    """The rows summarise() takes, from the methods of an evaluation (ours by their role,
    every baseline that ran as a deterministic role of its own) and their query_units."""
    out = []
    for name, m in methods.items():
        if m.get("recall@1") is None:
            continue
        role = m["meta"].get("role")
        if m["kind"] == "ours" and role:
            out.append(
                {
                    "role": role,
                    "name": name,
                    "seed": m["meta"].get("seed"),
                    "recall@1": m["recall@1"],
                    "ap": m["ap"],
                    "units": units[name],
                }
            )
        elif m["kind"] != "ours":
            out.append(
                {
                    "role": name,
                    "name": name,
                    "recall@1": m["recall@1"],
                    "ap": m["ap"],
                    "deterministic": True,
                    "units": units[name],
                }
            )
    return out


def parse_and_find_runs(config):
    """[(role, run folder)] from config.runs (`RUN` or `ROLE=RUN`; a folder of runs expands to
    its runs, each with the folder's role); the study's roles are checked."""
    from .protocol import find_runs

    runs = []
    for role, path in study_mod.parse_runs(config.runs):
        runs += [(role, r) for r in find_runs([path])]
    study_mod.check(config.study, [r for r, _ in runs])
    return runs


def _dedupe(rows):
    count = {}
    for r in rows:
        count[r["name"]] = count.get(r["name"], 0) + 1
    for r in rows:
        if count[r["name"]] > 1 and "run" in r["meta"]:
            r["name"] = f"{r['name']} [{Path(r['meta']['run']).name}]"
