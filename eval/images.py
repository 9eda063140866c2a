"""Evaluation on an image set in the VPR-Bench layout (eval.vprbench): queries against
references, beside the traversal protocol (eval.protocol) and written in the same report format.

    eval.evaluate_main({"images": DATASET, "runs": [RUN, ...], "out": REPORT})   # or:
    eval.images.evaluate_images(config)      config: an EvalConfig with `images` set

Methods: the appearance descriptor of each run (an appearance run's model, the appearance branch
of a composite run's model; images resized to the run's data.image_size, no hood crop; grey
images repeated to three channels; L1 distances) and the image baselines: NetVLAD, DenseVLAD
(fitted on `fit`: by default a sample of the set's own reference images, unsupervised, or the
images of another VPR-Bench set or traversal dataset), SeqSLAM (only where the sets are
sequences: `sequence`), Multi-Process Fusion. A baseline that cannot handle the images reports
why in its row; the others still run.

Metrics (VPR-Bench): Recall@N over the queries with a true match; AP = the area under the
precision-recall curve of each query's best match (label: the match is true; score: its
distance), by the trapezoid, as VPR-Bench's `auc(recall, precision)`; the encoding time per
image (descriptor or features, not reading the file).
"""
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from structvpr.config import from_dict
from structvpr.errors import ConfigError, DataError

from . import baselines as baseline_registry
from . import study as study_mod
from .metrics import EvalError, NoTrueMatches, best_match_ap, best_match_pr, pairwise_distances, recall_at_n
from .vprbench import open_image_set

CACHE_BYTES = 2 * 1024 ** 3      # hold the decoded images in memory below this size


class Images:
    """The query and reference images of an ImageSet, decoded once when they fit in memory."""

    def __init__(self, image_set):
        self.set = image_set
        first = image_set.query_image(0)
        total = first.nbytes * (len(image_set.query_paths) + len(image_set.ref_paths))
        self.cache = {} if total < CACHE_BYTES else None

    def count(self, which):
        return len(self.set.query_paths if which == "query" else self.set.ref_paths)

    def get(self, which, indices):
        if self.cache is None:
            return list(self.set.images(which, indices))
        if which not in self.cache:
            self.cache[which] = list(self.set.images(which))
        return [self.cache[which][int(i)] for i in indices]

    def chunks(self, which, size):
        n = self.count(which)
        for s in range(0, n, size):
            yield self.get(which, range(s, min(n, s + size)))


# -- rows -----------------------------------------------------------------------------------------

def _row(name, kind, metric, meta=None):
    return {"name": name, "kind": kind, "metric": metric, "meta": dict(meta or {}), "status": "ok",
            "distances": None, "encode_ms": None}


def is_sequence(positives, tolerance=5, share=0.8):
    """Whether the queries and references look like two drives along one route (consecutive
    queries' first true references advance by 0..tolerance for at least `share` of them), as in
    Nordland or GardensPoint; Pittsburgh or Tokyo 24/7 are not."""
    first = np.where(positives.any(1), positives.argmax(1), -1)
    a, b = first[:-1], first[1:]
    both = (a >= 0) & (b >= 0)
    if both.sum() < 3:
        return False
    step = (b - a)[both]
    return bool(np.mean((step >= 0) & (step <= tolerance)) >= share)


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
        precision_meta["precision"] = inference_precision(model, ck, config.precision, device,
                                                          batch).as_dict()
    fn = descriptor_fn(model, device, precision_meta["precision"]["precision"])
    size = tuple(ck["data"]["image_size"])

    def encode(chunk):
        x = np.stack([prepare_image(im, 0, size) for im in chunk])
        x = x[padded(np.arange(len(x)), batch)] if len(x) < batch else x    # one shape, one kernel build
        return fn(torch.from_numpy(x), None)[:len(chunk)].numpy()
    q, r, ms = _encode(images, config, encode, np.concatenate, batch)
    if not (np.isfinite(q).all() and np.isfinite(r).all()):
        raise EvalError("the model gives non-finite descriptors on these images")
    return q, r, ms


def run_rows(runs, config, log=print):
    """Rows of our runs: [(role, path)] -> the appearance descriptor of each, plus (for the
    sim-to-real study) each sim run's network at its initial random weights."""
    from learning import load_model
    from learning.config import load_config as load_train_config

    from .protocol import _run_label
    rows = []
    for role, run in runs:
        run = Path(run)
        cfg = load_train_config(run / "config.toml")
        model, ck = load_model(run)
        label = _run_label(cfg, None)
        meta = {"run": str(run), "role": role, "seed": cfg.seed, "modality": cfg.modality,
                "image_size": list(ck["data"]["image_size"])}
        name = role or (label if cfg.modality == "appearance" else f"{label} appearance branch")
        row = _row(name, "ours", "l1", meta)
        app, app_ck = appearance_model(model, ck)
        if app is None:
            row["status"] = "not run: a structure-only run needs voxel grids, an image set has none"
            rows.append(row)
            continue
        row["meta"]["descriptor"] = ("the run's model" if cfg.modality == "appearance"
                                     else "the appearance branch of the run's model")
        rows.append((row, app, app_ck))
        if config.study and role == "sim":
            init = study_mod.random_init_model(ck["model_kwargs"], cfg.seed)
            init_app, init_ck = appearance_model(init, ck)
            r = _row("random-init", "ours", "l1", {**meta, "role": "random-init",
                                                   "descriptor": "initial random weights of the sim run"})
            rows.append((r, init_app, init_ck))
    return rows


def _fit_images(config, images, log):
    """(images, poses or None, description) that NetVLAD and DenseVLAD are fitted on."""
    n = max(1, config.fit_images)
    if not config.fit:
        count = images.count("ref")
        idx = np.unique(np.linspace(0, count - 1, min(n, count)).astype(int))
        return images.get("ref", idx), None, (f"{len(idx)} of the set's own reference images "
                                              "(unsupervised: vocabulary / k-means and PCA only, no labels)")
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
    return ims, poses, (f"{sum(map(len, ims))} frames of {len(travs)} traversal(s) of {path} "
                        "(with poses: NetVLAD trained on their pairs)")


def baseline_rows(config, images, sequence, log=print):
    """Rows of the configured baselines with their distances (or the reason they did not run)."""
    unknown = [n for n in config.baselines if n not in baseline_registry.names()]
    if unknown:
        raise ConfigError(f"unknown baseline(s) {', '.join(unknown)}; "
                          f"known: {', '.join(baseline_registry.names())}")
    rows, fit = [], []
    labels = {"netvlad": "NetVLAD", "densevlad": "DenseVLAD", "mpf": "Multi-Process Fusion"}
    for name in config.baselines:
        params = dict(getattr(config, name, {}) or {})
        if name in ("netvlad", "mpf"):
            params.setdefault("precision", config.precision)
        label = labels.get(name) or f"SeqSLAM (ds {params.get('ds', 10)})"
        b = baseline_registry.get(name, **params)
        row = _row(label, "baseline" if name in ("netvlad", "densevlad") else "sequence", b.metric,
                   {"params": params})
        rows.append(row)
        if name == "seqslam" and not sequence:
            row["status"] = "not run: the query and reference sets are not sequences (sequence = " \
                            f"{config.sequence})"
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
                join = ((lambda parts: np.concatenate(parts, 1)) if name == "seqslam" else
                        (lambda parts: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}))
                q, r, ms = _encode(images, config, b.features, join)
                row["distances"] = b.distances_from_features(q, r)
            row["encode_ms"] = ms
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
    out["best_match_correct"] = int((positives[np.arange(len(d)), best] & np.isfinite(d.min(1))).sum())
    return out


def evaluate_images(config, log=print):
    """Evaluates the runs and baselines of `config` (an EvalConfig, or a dict of its keys) on
    the image set config.images; writes REPORT/report.md, metrics.json and figures/ and returns
    the metrics dict."""
    from . import report
    from .protocol import EvalConfig
    if isinstance(config, dict):
        config = from_dict(EvalConfig, config, "evaluate")
    if not config.images or not config.out:
        raise ConfigError("evaluate: images and out are required")
    if config.sequence not in ("auto", "yes", "no"):
        raise ConfigError(f"sequence must be auto, yes or no, got {config.sequence!r}")
    config.recall_ns = sorted(set(config.recall_ns) | {1, 5, 10})
    t_start = time.perf_counter()
    image_set = open_image_set(config.images)
    if not image_set.has_match.any():
        raise DataError(image_set.root / "ground_truth_new.npy", "no query has a true match")
    runs = parse_and_find_runs(config)
    images = Images(image_set)
    auto = is_sequence(image_set.positives)
    sequence = auto if config.sequence == "auto" else config.sequence == "yes"
    log(f"{image_set.name}: {len(image_set.query_paths)} queries ({int(image_set.has_match.sum())} "
        f"with a true match), {len(image_set.ref_paths)} references; sequences: {sequence}")

    rows = []
    for item in run_rows(runs, config, log):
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

    methods, curves = {}, {}
    for row in rows:
        entry = {"kind": row["kind"], "metric": row["metric"], "status": row["status"],
                 "meta": row["meta"], "encode_ms": row["encode_ms"]}
        if row["distances"] is not None:
            d = row["distances"]
            entry.update(set_metrics(d, image_set.positives, config.recall_ns))
            try:
                p, rc, _ = best_match_pr(d, image_set.positives)
                curves[(row["name"], "query", "ref")] = (p[::-1], rc[::-1])
            except NoTrueMatches:
                pass
            curves[("top1", row["name"])] = d.argmin(1)
            log(f"{row['name']}: Recall@1 {100 * entry['recall@1']:.1f} %, AP {entry['ap']:.3f}, "
                f"{row['encode_ms']:.1f} ms per image")
        methods[row["name"]] = entry

    metrics = {"config": asdict(config), "images": str(image_set.root), "dataset": image_set.name,
               "queries": len(image_set.query_paths), "references": len(image_set.ref_paths),
               "queries_with_match": int(image_set.has_match.sum()),
               "ground_truth_rows": image_set.rows, "sequence": {"used": sequence, "detected": auto,
                                                                 "setting": config.sequence},
               "methods": methods}
    if config.study:
        metrics["study"] = study_mod.summarise(study_rows(methods))
    metrics["seconds"] = time.perf_counter() - t_start
    report.write_images(config, metrics, curves, image_set, log)
    return metrics


def study_rows(methods):
    """The rows summarise() takes, from the methods of an evaluation (ours by their role,
    every baseline that ran as a deterministic role of its own)."""
    out = []
    for name, m in methods.items():
        if m.get("recall@1") is None:
            continue
        role = m["meta"].get("role")
        if m["kind"] == "ours" and role:
            out.append({"role": role, "name": name, "seed": m["meta"].get("seed"),
                        "recall@1": m["recall@1"], "ap": m["ap"]})
        elif m["kind"] != "ours":
            out.append({"role": name, "name": name, "recall@1": m["recall@1"], "ap": m["ap"],
                        "deterministic": True})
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
