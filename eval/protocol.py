"""The paper's evaluation protocol (Sec. IV-B, V): every unique pair of test traversals, the
first as queries and the second as database; exhaustive pairwise matching (AP) and Recall@N
for our descriptors (every run and stage found) and the baselines; the grid-kind study, the
dimension study and the timings; then the report.

    eval.evaluate_main(config)     config: an EvalConfig, a TOML path, or a dict of overrides

The test frames are the run's own split (RUN/split.json, learning.split), so evaluation never
sees a frame that training used. The sequence baselines see the test frames subsampled every
`spacing_m` of travelled distance (paper: 0.5 m).
"""

import itertools
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from core.config import COUNT_MAX, WORKERS_MAX, choice, from_dict, load, ranged, validate
from core.errors import ConfigError, DataError
from learning.precision import PRECISIONS
from learning.split import PARTS

from . import baselines as baseline_registry
from .metrics import (
    NoTrueMatches,
    average_precision,
    ground_truth,
    pairwise_distances,
    pr_curve,
    recall_at_n,
)
from .pca import PCA
from .study import STUDIES


@dataclass
class EvalConfig:
    runs: list[str] = field(default_factory=list)  # run folders, or folders holding runs
    data: str = ""  # dataset folder
    models: str = ""  # real RobotCar: the SDK's models/ folder
    out: str = ""  # report folder
    part: str = choice("test", *PARTS)  # split part evaluated
    baselines: list[str] = choice(
        ["netvlad", "densevlad", "seqslam", "mpf"], *baseline_registry.names()
    )
    netvlad: dict = field(default_factory=dict)  # parameters of each baseline (its Config)
    densevlad: dict = field(default_factory=dict)
    seqslam: dict = field(default_factory=dict)
    mpf: dict = field(default_factory=dict)
    seqslam_lengths: list[int] = ranged([40, 80], 1, 10**4)  # frames at spacing_m
    spacing_m: float = ranged(0.5, 0.0, 1000.0)  # 0: every frame
    train_frames: int = ranged(
        300, 1, COUNT_MAX
    )  # training frames per traversal fitting the baselines and PCA
    dims: list[int] = ranged([64, 128, 256, 512], 1, 65536)
    recall_ns: list[int] = ranged([1, 5, 10], 1, COUNT_MAX)
    max_pairs: int = ranged(0, 0, COUNT_MAX)  # 0: all unique pairs
    figure_queries: int = ranged(6, 0, 1000)
    timing_batch: int = ranged(8, 1, 4096)
    timing_repeats: int = ranged(3, 1, 1000)
    describe_batch: int = ranged(16, 1, 4096)
    workers: int = ranged(
        1, 0, WORKERS_MAX
    )  # traversals described at once (core.parallel; 0: one per core)
    ray: str = ""  # or as tasks on this Ray cluster ("auto": a local one of `workers` CPUs)
    precision: str = choice("auto", *PRECISIONS)  # for our networks and the CNN baselines
    # an image set in the VPR-Bench layout instead of `data` (eval.images, eval.vprbench)
    images: str = ""  # DATASET with query/, ref/, ground_truth_new.npy
    fit: str = ""  # NetVLAD / DenseVLAD fitting images: "" = the set's own
    #                                    reference images; or a VPR-Bench set or traversal dataset
    fit_images: int = ranged(300, 1, COUNT_MAX)  # at most this many fitting images
    sequence: str = choice(
        "auto", "auto", "yes", "no"
    )  # are query and ref sets sequences (SeqSLAM, MPF)?
    study: str = choice("", "", *STUDIES)  # eval.study; runs given as ROLE=RUN


PRESETS = Path(__file__).parent / "presets"


def load_config(path=None, overrides=None):
    """EvalConfig from a TOML file (a path, or a preset name such as "cpu-small" from
    eval/presets/) and overrides (a dict; None values skipped)."""
    if path is not None and not Path(path).exists() and (PRESETS / f"{path}.toml").exists():
        path = PRESETS / f"{path}.toml"
    config = load(EvalConfig, path, overrides)
    from .baselines import check_params, names

    for name in names():
        check_params(name, getattr(config, name), f"{path or 'evaluate'}: {name}")
    return config


# -- inputs -------------------------------------------------------------------------------------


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


def read_split(run):
    import json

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


# -- descriptor sources ---------------------------------------------------------------------------


@dataclass
class Source:
    """One descriptor (or baseline) evaluated on every pair."""

    name: str
    kind: str  # "ours" | "baseline" | "sequence"
    metric: str  # l1 | l2 | the sequence baseline's own
    meta: dict = field(default_factory=dict)
    descriptors: dict = field(default_factory=dict)  # traversal name -> (N_frames x D), all frames
    frames: dict = field(default_factory=dict)  # traversal name -> frames it has, for sequence ones


def _run_label(cfg, stage):
    modality = stage or cfg.modality
    if modality == "appearance":
        return "appearance"
    if modality == "structure":
        return f"structure ({cfg.data.grid}, d_S {cfg.depth_s})"
    names = {"concat": "concat", "weighted": "weighted concat", "linear": "linear", "mlp": "MLP"}
    label = names.get(cfg.fusion, cfg.fusion)
    return f"{label} {cfg.dim_f}" if cfg.dim_f else label


def _run_precision(run, stage, config):
    import torch

    from learning import load_model
    from learning.descriptors import inference_precision

    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, ck = load_model(run, stage, device)
    return inference_precision(model, ck, config.precision, device, config.describe_batch)


def run_sources(runs, traversals, config, test, train, log=print):
    """Descriptor sources of the runs: each one's final model, plus the appearance- and
    structure-only branches of a staged composite run, on the frames the protocol reads (test:
    name -> frames; the final model also on `train`, for the dimension study's PCA). Descriptors
    from RUN/descriptors/ (learning.describe writes them), computed where missing or short of
    those frames, in config.precision (meta["precision"]: the choice and its reason, made also
    where every file was there already, so that an evaluation resumed after a stop reports as
    an uninterrupted one; absent for a run without model.pt), all in one round of jobs (the
    workers start once, not once a run). Frames not described are NaN."""
    from learning import checkpoint, read_descriptors
    from learning.config import load_config as load_train_config

    planned, jobs, labels = [], [], []
    for run in map(Path, runs):
        cfg = load_train_config(run / "config.toml")
        stages = [None]
        if cfg.modality == "composite" and cfg.staged:
            stages += [s for s in ("appearance", "structure") if (run / s / "best.pt").is_file()]
        for stage in stages:
            modality = stage or cfg.modality
            meta = {
                "run": str(run),
                "stage": stage,
                "modality": modality,
                "fusion": cfg.fusion if modality == "composite" else None,
                "dim_f": cfg.dim_f,
                "grid": cfg.data.grid if modality != "appearance" else None,
                "depth_s": cfg.depth_s if modality != "appearance" else None,
            }
            src = Source(_run_label(cfg, stage), "ours", "l1", meta)
            suffix = f".{stage}" if stage else ""
            paths = {t.name: run / "descriptors" / f"{t.name}{suffix}.npz" for t in traversals}
            needed = {
                t.name: np.union1d(test[t.name], train[t.name]) if stage is None else test[t.name]
                for t in traversals
            }
            has_model = (run / "model.pt").is_file()  # else only the files are there to read
            missing = [
                t
                for t in traversals
                if len(needed[t.name])
                and has_model
                and not (
                    paths[t.name].is_file() and _covers(paths[t.name], t.timestamps[needed[t.name]])
                )
            ]
            if has_model and any(len(f) for f in needed.values()):
                meta["precision"] = _run_precision(run, stage, config).as_dict()
            if missing:
                jobs += [
                    (
                        str(run),
                        str(t.path),
                        stage,
                        str(paths[t.name]),
                        config.describe_batch,
                        meta["precision"]["precision"],
                        config.models or None,
                        needed[t.name].tolist(),
                        checkpoint.trusted(),
                    )
                    for t in missing
                ]
                labels += [f"{run.name}{suffix} {t.name}" for t in missing]
            planned.append((src, paths, needed))
    if jobs:
        from core.parallel import run_jobs

        run_jobs(
            _describe_job,
            jobs,
            workers=config.workers,
            labels=labels,
            ray=config.ray or None,
        )
    for src, paths, needed in planned:
        for t in traversals:
            if not len(needed[t.name]):
                continue
            path = paths[t.name]
            ts, desc = read_descriptors(path)
            src.descriptors[t.name] = _align(path, ts, desc, t, needed[t.name])
            first = next(iter(src.descriptors.values()))
            if src.descriptors[t.name].shape[1] != first.shape[1]:
                raise DataError(
                    path,
                    f"descriptors of {src.descriptors[t.name].shape[1]} dimensions, but "
                    f"{first.shape[1]} for {traversals[0].name} of the same run",
                )
    return [src for src, _, _ in planned]


def _describe_job(job):
    """RUN/descriptors/<traversal>.npz of one traversal (a core.parallel job)."""
    import sys

    from learning import describe

    run, traversal, stage, out, batch, precision, models, frames, trust_run = job
    describe(
        run,
        traversal,
        stage=stage,
        out=out,
        batch=batch,
        precision=precision,
        models=models,
        frames=frames,
        log=lambda msg: print(msg, file=sys.stderr),  # stderr: labelled by run_jobs
        trust_run=trust_run,
    )


def _covers(path, timestamps):
    """Whether the descriptor file holds every one of `timestamps` (else it is computed again)."""
    from learning import read_descriptors

    return np.isin(timestamps, read_descriptors(path)[0]).all()


def _align(path, ts, desc, traversal, frames):
    """(len(traversal), D) descriptors in frame order: those of `frames` from the file (each must
    be there), NaN for the others."""
    ts, desc = np.asarray(ts, np.int64), np.asarray(desc)
    if desc.ndim != 2 or len(desc) != len(ts):
        raise DataError(path, f"{len(ts)} timestamps but descriptors of shape {desc.shape}")
    where = {int(t): i for i, t in enumerate(ts)}
    wanted = traversal.timestamps[frames]
    missing = [int(t) for t in wanted if int(t) not in where]
    if missing:
        raise DataError(
            path,
            f"no descriptor for {len(missing)} of {len(wanted)} frames of "
            f"{traversal.name} (first missing timestamp {missing[0]}); delete the "
            "file to recompute it",
        )
    d = np.full((len(traversal), desc.shape[1]), np.nan, np.float32)
    d[frames] = desc[[where[int(t)] for t in wanted]]
    if not np.isfinite(d[frames]).all():
        raise DataError(path, "descriptors contain NaN or inf")
    return d


def _images(traversal, frames):
    return [traversal.image(int(i)) for i in frames]


def baseline_sources(config, traversals, train_frames, test_frames, log=print):
    """Fit the configured baselines on the training frames and describe the test frames (for
    the sequence baselines: keep the 0.5 m-spaced test images; they score per pair)."""
    unknown = [n for n in config.baselines if n not in baseline_registry.names()]
    if unknown:
        raise ConfigError(
            f"unknown baseline(s) {', '.join(unknown)}; "
            f"known: {', '.join(baseline_registry.names())}"
        )
    out, cached = [], []
    train = [(t, f) for t, f in zip(traversals, train_frames) if len(f)]

    def train_set():  # the same training frames for every baseline, loaded once
        if not cached:
            ims, poses = [], []
            for t, f in train:
                ims.append(_images(t, f))
                poses.append(t.poses[f])
            cached.append((ims, poses))
        return cached[0]

    for name in config.baselines:
        params = dict(getattr(config, name, {}) or {})
        if name in ("netvlad", "mpf"):
            params.setdefault("precision", config.precision)
        if name in ("netvlad", "densevlad"):
            if not train:
                raise DataError(config.data, f"{name}: no training frames to fit it on")
            t0 = time.perf_counter()
            b = baseline_registry.get(name, **params)
            ims, poses = train_set()
            b.fit(ims, poses)
            log(
                f"{name}: fitted on {sum(map(len, ims))} training images in {time.perf_counter() - t0:.0f} s"
            )
            meta = {
                "params": params,
                "pretrained": getattr(b, "pretrained", False),
                "baseline": b,
                "raw": {},
                "train_raw": getattr(b, "train_raw", None),
            }
            src = Source(
                {"netvlad": "NetVLAD", "densevlad": "DenseVLAD"}[name], "baseline", b.metric, meta
            )
            described = [(t, f) for t, f in zip(traversals, test_frames) if len(f)]
            for (t, f), d in zip(described, _describe_baseline(config, name, b, described, log)):
                raw = d if name == "netvlad" else None  # NetVLAD's jobs give the raw vectors
                final = d if raw is None or b.pca is None else b.pca.transform(raw)
                src.descriptors[t.name] = np.full((len(t), final.shape[1]), np.nan, np.float32)
                src.descriptors[t.name][f] = final  # only test frames are ever read
                if raw is not None:
                    src.meta["raw"][t.name] = raw
            out.append(src)
        else:  # the sequence methods: seqslam, mpf
            lengths = config.seqslam_lengths if name == "seqslam" else [None]
            for ds in lengths:
                p = {**params, **({"ds": ds} if ds else {})}
                label = f"SeqSLAM {ds * config.spacing_m:g} m" if ds else "Multi-Process Fusion"
                src = Source(label, "sequence", name, {"params": p})
                src.meta["baseline"] = baseline_registry.get(name, **p)
                out.append(src)
    for src in out:
        if src.kind == "sequence":
            for t, f in zip(traversals, test_frames):
                src.frames[t.name] = spaced(t.poses, f, config.spacing_m)
            if src.metric == "mpf" and _distributed(config):  # else described per pair, as needed
                described = [(t, src.frames[t.name]) for t in traversals if len(src.frames[t.name])]
                feats = _describe_baseline(config, "mpf", src.meta["baseline"], described, log)
                src.meta["features"] = {t.name: x for (t, _), x in zip(described, feats)}
    return out


def _distributed(config):
    """Whether jobs go to other processes (worker processes or Ray tasks)."""
    return bool(config.ray) or config.workers != 1


def _describe_baseline(config, name, b, described, log):
    """What a fitted baseline computes on the frames of each traversal of `described` [(traversal,
    frames)] (_baseline_job), one job per traversal, through core.parallel.run_jobs in
    config.workers processes or on config.ray: the baseline sent once to each worker, without
    what only fitting used (NetVLAD's training vectors), its precision decided here first so
    that every job runs the same one."""
    import copy

    from core.parallel import run_jobs

    if not described:
        return []
    if _distributed(config):
        if hasattr(b, "choice"):
            b.choice  # noqa: B018 (decided once, here, and shipped)
        if getattr(b, "train_raw", None) is not None:
            b = copy.copy(b)
            b.train_raw = None
    return run_jobs(
        _baseline_job,
        [(name, t, f) for t, f in described],
        workers=config.workers,
        labels=[f"{name} {t.name}" for t, _ in described],
        ray=config.ray or None,
        shared=b,
    )


def _baseline_job(b, job):
    """(core.parallel job) a fitted baseline on the frames of one traversal: NetVLAD's raw
    vectors (the protocol keeps them for the dimension study), DenseVLAD's final descriptors, MPF's
    features of its four processes."""
    name, t, frames = job
    images = _images(t, frames)
    if name == "mpf":
        return b.features(images)
    raw = b.raw_descriptors(images)
    return raw if name == "netvlad" or b.pca is None else b.pca.transform(raw)


# -- evaluation ---------------------------------------------------------------------------------


def pair_metrics(distances, gt, ns):
    """{ap, recall: {N: r}, queries, queries_with_match, status} of one traversal pair; status
    'no true matches' (and no numbers) when no query has a true match."""
    row = {
        "queries": int(distances.shape[0]),
        "database_frames": int(distances.shape[1]),
        "queries_with_match": int(gt.positives.any(1).sum()),
        "status": "ok",
        "ap": None,
        "recall": None,
    }
    try:
        row["recall"] = {str(n): r for n, r in recall_at_n(distances, gt.positives, ns).items()}
    except NoTrueMatches:
        row["status"] = "no true matches"
        return row
    try:
        row["ap"] = average_precision(distances, gt.should_match, gt.should_not_match)
    except NoTrueMatches:
        row["status"] = "no should-match pair"
    return row


def _source_distances(src, tq, tdb, fq, fdb, image_cache):
    if src.kind == "sequence":
        fq, fdb = src.frames[tq.name], src.frames[tdb.name]
        b, feats = src.meta["baseline"], src.meta.setdefault("features", {})
        for t, f in ((tq, fq), (tdb, fdb)):
            if t.name not in feats:
                feats[t.name] = b.features(image_cache(t, f))
        return b.distances_from_features(feats[tq.name], feats[tdb.name]), fq, fdb
    return (
        pairwise_distances(
            src.descriptors[tq.name][fq], src.descriptors[tdb.name][fdb], src.metric
        ),
        fq,
        fdb,
    )


def average(rows):
    ok = [r for r in rows if r["status"] == "ok"]
    out = {"pairs": len(ok), "pairs_without_matches": len(rows) - len(ok)}
    if ok:
        out["ap"] = float(np.mean([r["ap"] for r in ok]))
        out["recall"] = {n: float(np.mean([r["recall"][n] for r in ok])) for n in ok[0]["recall"]}
    return out


def evaluate_main(config, log=print, trust_run=False):
    """Runs the protocol and writes REPORT/report.md, metrics.json and figures; returns the
    metrics dict. trust_run=True also reads runs whose files hold pickled objects (an older
    structvpr's; learning.checkpoint)."""
    from learning import checkpoint

    with checkpoint.trusting(trust_run):
        return _evaluate_main(config, log)


def _evaluate_main(config, log):
    from simworld.traversal import open_dataset

    from . import report, timing

    if isinstance(config, EvalConfig):
        validate(config, "evaluate")  # built in code: checked as loading checks one
    elif isinstance(config, dict):
        config = from_dict(EvalConfig, config, "evaluate")
    else:
        config = load_config(config)
    if config.images:
        if config.data:
            raise ConfigError(
                "evaluate: give data (traversals) or images (a VPR-Bench set), not both"
            )
        from .images import evaluate_images

        return evaluate_images(config, log)
    if not config.data or not config.out:
        raise ConfigError("evaluate: data (or images) and out are required")
    config.recall_ns = sorted(set(config.recall_ns) | {1})  # Recall@1 is the paper's headline
    t_start = time.perf_counter()
    from . import study as study_mod

    roles = {}
    runs = []
    for role, path in study_mod.parse_runs(config.runs):  # RUN or ROLE=RUN
        for r in find_runs([path]):
            runs.append(r)
            roles[r] = role
    study_mod.check(config.study, list(roles.values()))
    traversals = open_dataset(config.data, config.models or None)
    if not traversals:
        raise DataError(config.data, "no traversals in the dataset")
    if config.study:
        runs += study_random_init_runs(runs, roles, Path(config.out) / "random-init", log)
    # The split of the runs that were trained on this dataset; runs trained elsewhere (a
    # sim-trained run evaluated on real traversals) take the test frames from those runs or,
    # when none was, from the dataset's own split.
    local = [r for r in runs if any(t.name in read_split(r) for t in traversals)]
    if local:
        split, split_path = read_split(local[0]), local[0] / "split.json"
        for r in local[1:]:
            other = read_split(r)
            if any(
                t.name in split
                and t.name in other
                and not np.array_equal(
                    split[t.name][1] == config.part, other[t.name][1] == config.part
                )
                for t in traversals
            ):
                raise DataError(
                    r / "split.json",
                    f"its {config.part} frames differ from {split_path}; "
                    "runs compared side by side must share one split",
                )
    else:
        from learning.config import SplitConfig
        from learning.split import dataset_parts

        labels, split_path = dataset_parts(config.data, traversals, SplitConfig())
        split = {t.name: (t.timestamps, l) for t, l in zip(traversals, labels)}
    test = [part_frames(t, split, config.part, split_path) for t in traversals]
    train = fitting_frames(config, [part_frames(t, split, "train", split_path) for t in traversals])
    names = [t.name for t, f in zip(traversals, test) if len(f)]
    if len(names) < 2:
        raise DataError(
            config.data, f"{len(names)} traversal(s) with {config.part} frames; a pair needs two"
        )
    pairs = unique_pairs(names)
    if config.max_pairs:
        pairs = pairs[: config.max_pairs]
    by_name = {t.name: t for t in traversals}
    frames_of = {t.name: f for t, f in zip(traversals, test)}
    log(f"{len(names)} {config.part} traversals, {len(pairs)} pairs")

    sources = run_sources(
        runs, traversals, config, frames_of, {t.name: f for t, f in zip(traversals, train)}, log
    )
    for src in sources:
        role = roles.get(Path(src.meta["run"]))
        if role and src.meta["stage"] is None:  # the study's row of this run
            src.meta["role"], src.name = role, role
    sources += baseline_sources(config, traversals, train, test, log)
    if not sources:
        raise ConfigError("evaluate: nothing to evaluate (no run and no baseline)")
    sources.sort(key=_table_order)
    _dedupe_names(sources)

    cache = {}

    def image_cache(t, f):
        key = (t.name, tuple(int(i) for i in f))
        if key not in cache:
            cache[key] = _images(t, f)
        return cache[key]

    results, curves = {}, {}
    for src in sources:
        rows = []
        t0 = time.perf_counter()
        for q, db in pairs:
            tq, tdb = by_name[q], by_name[db]
            d, fq, fdb = _source_distances(src, tq, tdb, frames_of[q], frames_of[db], image_cache)
            gt = ground_truth(tq.poses[fq], tdb.poses[fdb])
            row = {"query": q, "database": db, **pair_metrics(d, gt, config.recall_ns)}
            rows.append(row)
            if row["status"] == "ok":
                p, r, _ = pr_curve(d, gt.should_match, gt.should_not_match)
                curves[(src.name, q, db)] = (p, r)
                if src.kind != "sequence" and (q, db) == pairs[0]:  # for the retrieval figure
                    curves[("top1", src.name, q, db)] = (fq, fdb, d.argmin(1), gt.positives)
                if (q, db) == pairs[0] and "distances" not in curves:  # the first method's matrix
                    curves["distances"] = (src.name, q, db, d, gt.positives)
        if hasattr(src.meta.get("baseline"), "choice"):  # the CNN baselines' precision
            src.meta["precision"] = src.meta["baseline"].choice.as_dict()
        results[src.name] = {
            "kind": src.kind,
            "metric": src.metric,
            "meta": _jsonable_meta(src.meta),
            "pairs": rows,
            "mean": average(rows),
        }
        log(
            f"{src.name}: {_fmt_mean(results[src.name]['mean'])} ({time.perf_counter() - t0:.1f} s)"
        )

    metrics = {
        "config": asdict(config),
        "traversals": names,
        "pairs": [list(p) for p in pairs],
        "frames": {n: int(len(frames_of[n])) for n in names},
        "methods": results,
    }
    metrics["grid_study"] = grid_study(results)
    metrics["dim_study"] = dim_study(
        config, sources, traversals, train, pairs, by_name, frames_of, log
    )
    metrics["timings"] = timing.timings(config, runs, sources, traversals, frames_of, log)
    if config.study:
        metrics["study"] = study_mod.summarise(_study_rows(results, runs))
    metrics["seconds"] = time.perf_counter() - t_start
    report.write(config, metrics, curves, by_name, log)
    return metrics


def study_random_init_runs(runs, roles, folder, log=print):
    """For the sim-to-real study: a run folder per `sim` run holding that network at the
    weights its training started from (eval.study.random_init_model from the final model's
    model_kwargs and the run's seed; config.toml unstaged, split.json copied), role
    random-init. Descriptors are computed into it like for any run."""
    import dataclasses
    import shutil

    from core.config import dumps_toml
    from core.files import write_text
    from learning import checkpoint
    from learning.config import load_config as load_train_config

    from . import study as study_mod

    out = []
    for r in [r for r in runs if roles.get(r) == "sim"]:
        cfg = load_train_config(r / "config.toml")
        ck = checkpoint.load(r / "model.pt", keys=("model", "model_kwargs"))
        target = folder / r.name
        init = study_mod.random_init_model(ck["model_kwargs"], cfg.seed)
        state = {
            **{
                k: v
                for k, v in ck.items()
                if k not in ("optimizer", "rng", "torch_rng", "state", "whitening")
            },
            "model": init.state_dict(),
            "random_init_of": str(r),
        }
        old = (target / "model.pt").read_bytes() if (target / "model.pt").is_file() else None
        checkpoint.save(target / "model.pt", state)  # same state, same bytes
        if old != (target / "model.pt").read_bytes():
            shutil.rmtree(target / "descriptors", ignore_errors=True)  # of another network
        write_text(
            target / "config.toml",
            dumps_toml(dataclasses.asdict(dataclasses.replace(cfg, staged=False))),
        )
        shutil.copyfile(r / "split.json", target / "split.json")
        roles[target] = "random-init"
        log(f"random-init: {target} (the initial weights of {r}, seed {cfg.seed})")
        out.append(target)
    return out


def _study_rows(results, runs):
    from learning.config import load_config as load_train_config

    seeds = {str(r): load_train_config(r / "config.toml").seed for r in runs}
    rows = []
    for name, res in results.items():
        m = res["mean"]
        r1, ap = m.get("recall", {}).get("1"), m.get("ap")
        role = res["meta"].get("role")
        ok = [p for p in res["pairs"] if p["status"] == "ok"]
        units = {
            "r1": {(p["query"], p["database"]): p["recall"]["1"] for p in ok},
            "ap": {(p["query"], p["database"]): p["ap"] for p in ok},
        }  # the study's units: pairs
        if res["kind"] == "ours" and role:
            rows.append(
                {
                    "role": role,
                    "name": name,
                    "seed": seeds.get(res["meta"]["run"]),
                    "recall@1": r1,
                    "ap": ap,
                    "units": units,
                }
            )
        elif res["kind"] != "ours":
            rows.append(
                {
                    "role": name,
                    "name": name,
                    "recall@1": r1,
                    "ap": ap,
                    "deterministic": True,
                    "units": units,
                }
            )
    return rows


_ORDER = [
    "concat",
    "weighted",
    "linear",
    "mlp",
    "appearance",
    "structure",
    "NetVLAD",
    "Multi-Process Fusion",
    "DenseVLAD",
    "SeqSLAM",
]


def _table_order(src):
    """Columns as the paper's Table III: our fusions, single modalities, then the baselines."""
    key = (
        src.meta.get("fusion")
        if src.meta.get("modality") == "composite"
        else src.meta.get("modality")
    )
    key = (
        key
        if src.kind == "ours"
        else src.name.split(" ")[0]
        if src.name.startswith("SeqSLAM")
        else src.name
    )
    return _ORDER.index(key) if key in _ORDER else len(_ORDER)


def _dedupe_names(sources):
    seen = {}
    for s in sources:
        seen[s.name] = seen.get(s.name, 0) + 1
    for s in sources:
        if seen[s.name] > 1 and "run" in s.meta:
            s.name = f"{s.name} [{Path(s.meta['run']).name}]"


def _jsonable_meta(meta):
    return {k: v for k, v in meta.items() if k not in ("baseline", "raw", "train_raw", "features")}


def _fmt_mean(m):
    if not m["pairs"]:
        return "no pair with true matches"
    return f"mAP {m['ap']:.3f}, Recall@1 {100 * m['recall']['1']:.1f} % over {m['pairs']} pairs"


# -- studies ------------------------------------------------------------------------------------


def grid_study(results):
    """Table II: structure-only descriptors by depth d_S and grid kind (mAP, Recall@1)."""
    table = {}
    for name, r in results.items():
        m = r["meta"]
        if r["kind"] == "ours" and m.get("modality") == "structure" and r["mean"]["pairs"]:
            key = f"{m['depth_s']}"
            table.setdefault(key, {}).setdefault(
                m["grid"],
                {"ap": r["mean"]["ap"], "recall@1": r["mean"]["recall"]["1"], "source": name},
            )
    return table


def dim_study(config, sources, traversals, train, pairs, by_name, frames_of, log=print):
    """Fig. 4: mAP and Recall@1 against dim_f for our linear projections (runs with dim_f), our
    concatenated descriptor reduced by PCA, and NetVLAD reduced by PCA. PCA is fitted on the
    training frames; a dimension the training set cannot support is reported as such."""
    study = {"ours linear": {}, "ours PCA": {}, "NetVLAD PCA": {}}

    def evaluate(desc_of, metric):
        rows = []
        for q, db in pairs:
            fq, fdb = frames_of[q], frames_of[db]
            gt = ground_truth(by_name[q].poses[fq], by_name[db].poses[fdb])
            rows.append(
                pair_metrics(pairwise_distances(desc_of(q, fq), desc_of(db, fdb), metric), gt, [1])
            )
        m = average(rows)
        return {"ap": m.get("ap"), "recall@1": m.get("recall", {}).get("1"), "pairs": m["pairs"]}

    for s in sources:
        if (
            s.kind == "ours"
            and s.meta.get("modality") == "composite"
            and s.meta.get("fusion") == "linear"
            and s.meta.get("dim_f")
        ):
            study["ours linear"][str(s.meta["dim_f"])] = evaluate(
                lambda n, f, s=s: s.descriptors[n][f], "l1"
            )
    concat = next(
        (
            s
            for s in sources
            if s.kind == "ours" and s.meta.get("fusion") == "concat" and s.meta.get("stage") is None
        ),
        None,
    )
    if concat is not None:
        tr = np.concatenate(
            [concat.descriptors[t.name][f] for t, f in zip(traversals, train) if len(f)]
        )
        for dim in config.dims:
            study["ours PCA"][str(dim)] = _pca_point(
                dim, tr, lambda n, f: concat.descriptors[n][f], "l1", evaluate
            )
    netvlad = next((s for s in sources if s.name == "NetVLAD"), None)
    if netvlad is not None:
        raw = netvlad.meta["raw"]  # of the test frames, which are all that `evaluate` asks for
        for dim in config.dims:
            study["NetVLAD PCA"][str(dim)] = _pca_point(
                dim, netvlad.meta["train_raw"], lambda n, f: raw[n], "l2", evaluate
            )
    return study


def _pca_point(dim, train_desc, desc_of, metric, evaluate):
    if dim >= train_desc.shape[1]:
        return {"skipped": f"descriptor has only {train_desc.shape[1]} dimensions"}
    if dim + 1 > len(train_desc):
        return {"skipped": f"PCA to {dim} needs more than {len(train_desc)} training descriptors"}
    pca = PCA(dim, whiten=True).fit(train_desc)
    return evaluate(lambda n, f: pca.transform(desc_of(n, f)), metric)
