"""Training (Section III-B): margin loss on L1 distances, randomized hard mining, balanced
batches, staged (each branch alone, then the compound network initialised from them).

Run folder:
  config.toml               the resolved configuration
  split.json                which frames are train / val / test / gap (eval reuses it)
  <stage>/last.pt           every checkpoint_every iterations and at the end (atomic)
  <stage>/best.pt           the best on validation so far (recall@1, then val loss)
  <stage>/curves.png        loss, validation, k, n, zero-loss fraction
  tb/                       TensorBoard scalars
  model.pt                  the final descriptor: the best of the last stage
Stages: appearance, structure, composite for a staged composite model; otherwise the one modality.
Under torchrun the ranks train one model together (learning.distributed); rank 0 writes the run.
"""

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from core import frames
from core.config import dumps_toml, validate
from core.errors import ConfigError, DataError, StructVPRError
from core.files import write_json, write_text

from . import checkpoint, curves, precision
from .config import TrainConfig, load_config, requested_precision
from .distributed import Ranks, is_main_process, ranks
from .losses import item_losses, pair_loss
from .mining import HardMiner, compose_batch
from .networks import build_model
from .pairs import PairIndex


class TrainingDiverged(StructVPRError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


def device_of(config):
    if config.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(config.device)


def stages_of(config):
    if config.modality == "composite" and config.staged:
        return ["appearance", "structure", "composite"]
    return [config.modality]


def model_kwargs(config, stage):
    return {
        "modality": stage,
        "fusion": config.fusion,
        "dim_f": (config.dim_f or None) if stage == "composite" else None,
        "c_f": config.c_f,
        "depth_s": config.depth_s,
    }


def describe_samples(model, samples, indices, device, batch=32, amp=None, ranks=Ranks()):
    """Descriptors (len(indices), D) float32 on the CPU, without gradients; the chunks of
    `batch` shared out among `ranks` and gathered (each chunk the same shape as in one process,
    so the same numbers)."""

    def chunk(s):
        part = indices[s : s + batch]
        images, grids = samples.load(padded(part, batch if len(indices) > batch else len(part)))
        with torch.no_grad(), amp or torch.autocast(device.type, enabled=False):
            return (
                model(_to(images, device, model.uses_images), _to(grids, device, model.uses_grids))[
                    : len(part)
                ]
                .float()
                .cpu()
            )

    out = ranks.map_gathered(chunk, list(range(0, len(indices), batch)))
    return torch.cat(out) if out else torch.zeros(0, model.dim)


def padded(indices, size):
    """`indices` repeated at the end up to `size`: every forward pass then has the same shape,
    and oneDNN builds its kernels once instead of for every new batch size (seconds each)."""
    indices = np.asarray(indices)
    return (
        np.concatenate([indices, np.full(size - len(indices), indices[0])])
        if len(indices) < size
        else indices
    )


def _to(x, device, used):
    return x.to(device, non_blocking=True) if (used and x is not None) else None


def _check_config(config):
    validate(config, "train")  # a config built in code, as loading checks one
    for stage in stages_of(config):
        b = getattr(config, stage).batch_size
        if b % 3:
            raise ConfigError(f"{stage}.batch_size must be a positive multiple of 3, got {b}")


class Validator:
    """Recall@1 across traversals (a query's nearest neighbour among the other traversals'
    samples is correct within positive_m) and the mean loss of fixed random pairs."""

    def __init__(self, samples, config, choice="fp32"):
        n = len(samples)
        self.samples, self.config, self.choice = samples, config, choice
        self.idx = np.unique(np.linspace(0, n - 1, min(n, config.val_max_samples)).astype(np.int64))
        self.pairs = PairIndex(samples.poses[self.idx], samples.groups[self.idx], config.pairs)
        rng = np.random.default_rng(12345)
        self.items = None
        if len(self.pairs.anchors):
            m = min(256, 4 * len(self.idx))
            pos = np.c_[self.pairs.random_positives(rng, m), np.ones(m, np.int64)]
            try:
                neg = np.c_[self.pairs.random_negatives(rng, m), -np.ones(m, np.int64)]
            except ValueError:  # a short validation segment: positives only
                neg = np.zeros((0, 3), np.int64)
            self.items = np.concatenate([pos, neg])
        P = samples.poses[self.idx]
        G = samples.groups[self.idx]
        self.geo = frames.position_distances(P, P)
        self.other = G[:, None] != G[None, :]
        self.has_match = (self.other & (self.geo < config.pairs.positive_m)).any(1)

    def __call__(self, model, device, ranks=Ranks()):
        desc = describe_samples(
            model,
            self.samples,
            self.idx,
            device,
            amp=precision.autocast(self.choice, device),
            ranks=ranks,
        )
        out = {"val_recall1": None, "val_loss": None}
        if self.has_match.any():
            d = torch.cdist(desc, desc, p=1).numpy()
            d[~self.other] = np.inf
            nn = d.argmin(1)
            hit = self.geo[np.arange(len(nn)), nn] < self.config.pairs.positive_m
            out["val_recall1"] = float(hit[self.has_match].mean())
        if self.items is not None and self.config.loss != "triplet":
            dd = (desc[self.items[:, 0]] - desc[self.items[:, 1]]).abs().sum(1)
            out["val_loss"] = float(
                pair_loss(
                    self.config.loss,
                    dd,
                    torch.from_numpy(self.items[:, 2]).float(),
                    self.config.alpha,
                    self.config.m,
                ).mean()
            )
        return out

    @staticmethod
    def score(v):
        """Larger is better: recall first, then low loss."""
        return (
            v["val_recall1"] if v["val_recall1"] is not None else -1.0,
            -v["val_loss"] if v["val_loss"] is not None else 0.0,
        )


def _optimizer(config, stage_cfg, params):
    if config.optimizer == "adam":
        return torch.optim.Adam(params, lr=stage_cfg.lr, weight_decay=config.weight_decay)
    return torch.optim.SGD(params, lr=stage_cfg.lr, momentum=0.9, weight_decay=config.weight_decay)


def train_stage(
    stage, config, train, val, run_dir, device, resume=False, init=None, log=print, ranks=Ranks()
):
    """Trains one stage to its iteration count (resuming from <stage>/last.pt when asked) and
    returns the path of its best checkpoint. `init` (stage -> state dict) seeds the branches.
    The stage runs in config.resolved_precision[stage] (fp32 when not resolved); with several
    `ranks`, each trains on its share of every batch and rank 0 writes the files."""
    scfg = getattr(config, stage)
    choice = config.resolved_precision.get(stage, {}).get("precision", "fp32")
    sdir = Path(run_dir) / stage
    last_path, best_path = sdir / "last.pt", sdir / "best.pt"
    pairs = PairIndex(train.poses, train.groups, config.pairs)
    if pairs.num_positive_pairs == 0:
        raise DataError(
            run_dir,
            f"the training split has no positive pairs (< {config.pairs.positive_m} m "
            f"and < {config.pairs.positive_deg} deg apart, from different "
            f"traversals): need two or more traversals of the same route",
        )
    try:
        pairs.random_negatives(np.random.default_rng(0), 1)
    except ValueError as e:
        raise DataError(run_dir, f"the training split: {e}") from None
    validator = Validator(val, config, choice) if val is not None and len(val) else None
    torch.manual_seed(config.seed)
    model = build_model(**model_kwargs(config, stage))
    for name, state in (init or {}).items():
        getattr(model, name).load_state_dict(state)
    if config.init_run:
        _load_pretrained(model, stage, config)
    model.to(device)
    trained = ranks.wrap(model, device)  # averages the gradients over the ranks
    opt = _optimizer(config, scfg, model.parameters())
    rng = np.random.default_rng(
        [config.seed, ["appearance", "structure", "composite"].index(stage)]
    )
    miner = HardMiner(config.mining) if config.mining.enabled else None
    st = {
        "it": 0,
        "best": None,
        "best_it": None,
        "history": [],
        "mining_s": 0.0,
        "train_s": 0.0,
        "window": [],
        "saved_it": None,
    }
    if resume and last_path.is_file():
        ck = checkpoint.load(last_path, keys=("model", "state"))
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        if miner is not None:
            miner.load_state_dict(ck["miner"])
        st = ck["state"]
        log(f"[{stage}] resumed at iteration {st['it']} from {last_path}")
        if st["it"] >= scfg.iterations:
            ranks.barrier()
            return best_path if best_path.is_file() else last_path
    from torch.utils.tensorboard import SummaryWriter

    tb = (
        SummaryWriter(str(Path(run_dir) / "tb" / stage), purge_step=st["it"])
        if ranks.main
        else _NoWriter()
    )

    def save_last():
        st["saved_it"] = st["it"]
        if not ranks.main:
            return
        checkpoint.save(
            last_path,
            {
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "miner": miner.state_dict() if miner else None,
                "state": st,
                "model_kwargs": model_kwargs(config, stage),
            },
        )
        curves.plot(sdir / "curves.png", st["history"], f"{stage} ({run_dir})")

    def embed(indices):
        return describe_samples(
            model, train, indices, device, amp=precision.autocast(choice, device), ranks=ranks
        )

    ncols = 3 if config.loss == "triplet" else 2
    window = st["window"]  # losses since the last log line (kept across a resume)
    try:
        while st["it"] < scfg.iterations:
            t0 = time.perf_counter()
            if miner is not None and miner.due():
                stats = miner.mine(rng, pairs, embed, config.loss, config.alpha, config.m)
                for key, v in stats.items():
                    tb.add_scalar(f"mining/{key}", v, st["it"])
                st["mining_s"] += time.perf_counter() - t0
            if miner is not None:
                miner.tick()
            batch = compose_batch(
                rng, pairs, miner, scfg.batch_size, config.loss
            )  # the same on every rank
            items = ranks.share(batch)
            unique, inv = np.unique(items[:, :ncols], return_inverse=True)
            local = items.copy()
            local[:, :ncols] = inv.reshape(len(items), ncols)
            images, grids = train.load(padded(unique, ncols * len(items)))
            with precision.autocast(choice, device):
                desc = trained(
                    _to(images, device, model.uses_images), _to(grids, device, model.uses_grids)
                )
            # this share's mean, weighted so that the ranks' average is the whole batch's mean
            loss = item_losses(
                config.loss,
                desc[: len(unique)].float(),
                torch.from_numpy(local).to(device),
                config.alpha,
                config.m,
            ).mean() * (len(items) * ranks.world / len(batch))
            batch_loss = ranks.average(loss.item())
            if not math.isfinite(batch_loss):  # on every rank alike: they stop together
                good = (
                    f"{last_path} (iteration {st['saved_it']})"
                    if st["saved_it"] is not None
                    else "none written yet"
                )
                raise TrainingDiverged(
                    f"[{stage}] the loss became {batch_loss} at iteration "
                    f"{st['it'] + 1}; training stopped, last good checkpoint: {good}"
                )
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            st["it"] += 1
            st["train_s"] += time.perf_counter() - t0
            window.append(batch_loss)
            it = st["it"]
            tb.add_scalar("train/loss", window[-1], it)
            entry = None
            if it % config.log_every == 0 or it == scfg.iterations:
                m = miner.last if miner else {}
                entry = {
                    "it": it,
                    "loss": float(np.mean(window)),
                    "k": m.get("k"),
                    "n": m.get("n"),
                    "zero_fraction": m.get("zero_fraction"),
                    "mining_share": st["mining_s"] / max(st["train_s"], 1e-9),
                }
                window.clear()
                log(
                    f"[{stage}] it {it}/{scfg.iterations} loss {entry['loss']:.4f} k {entry['k']} "
                    f"n {entry['n']} zero-loss {_fmt(entry['zero_fraction'])} "
                    f"mining {100 * entry['mining_share']:.0f}% "
                    f"{st['train_s'] / it:.2f} s/it"
                )
            if validator is not None and (it % config.val_every == 0 or it == scfg.iterations):
                v = validator(model, device, ranks)
                entry = {**(entry or {"it": it}), **v}
                for key, x in v.items():
                    if x is not None:
                        tb.add_scalar(f"val/{key.removeprefix('val_')}", x, it)
                log(
                    f"[{stage}] it {it} validation recall@1 {v['val_recall1']} loss {v['val_loss']}"
                )
                if st["best"] is None or Validator.score(v) > tuple(st["best"]):
                    st["best"], st["best_it"] = list(Validator.score(v)), it
                    if ranks.main:
                        checkpoint.save(
                            best_path,
                            {
                                "model": model.state_dict(),
                                "val": v,
                                "it": it,
                                "model_kwargs": model_kwargs(config, stage),
                            },
                        )
            if entry is not None:
                st["history"].append(entry)
            if it % config.checkpoint_every == 0 or it == scfg.iterations:
                save_last()
    finally:
        tb.close()
    if ranks.main and not best_path.is_file():  # no validation split: the last model is the one
        checkpoint.save(
            best_path,
            {
                "model": model.state_dict(),
                "val": None,
                "it": st["it"],
                "model_kwargs": model_kwargs(config, stage),
            },
        )
    ranks.barrier()  # the others read best.pt next (the composite stage, model.pt)
    log(
        f"[{stage}] done: {st['it']} iterations in {st['train_s']:.0f} s "
        f"(mining {100 * st['mining_s'] / max(st['train_s'], 1e-9):.0f}%), best at iteration "
        f"{st['best_it']}: {best_path}"
    )
    return best_path


def train_samples(
    config, train, val, run_dir, resume=False, log=print, extra=None, trust_run=False
):
    """All stages on sample sets already built (in memory or from disk); writes RUN/model.pt and
    returns its path. `extra` goes into model.pt (how describe prepares inputs). trust_run=True
    also reads checkpoints holding pickled objects (an older structvpr's: resume, init_run,
    branches_from; learning.checkpoint)."""
    with checkpoint.trusting(trust_run):
        return _train_samples(config, train, val, run_dir, resume, log, extra)


def _train_samples(config, train, val, run_dir, resume, log, extra):
    config = config if isinstance(config, TrainConfig) else load_config(config)
    _check_config(config)
    run_dir = Path(run_dir)
    _refuse_existing(config, run_dir, resume)
    run_dir.mkdir(parents=True, exist_ok=True)
    rk = ranks(device_of(config))
    try:
        device = rk.device(device_of(config))
        for stage in stages_of(config):
            if getattr(config, stage).batch_size < rk.world:
                raise ConfigError(
                    f"{stage}.batch_size {getattr(config, stage).batch_size} is smaller than "
                    f"the {rk.world} processes it is shared out among"
                )
        log = log if rk.main else (lambda *a: None)
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        reused = reused_branches(config, run_dir, log)
        if rk.main:  # timed on one rank: every rank must train in the same precision
            resolve_precision(config, train, run_dir, device, resume, log, reused)
            write_text(run_dir / "config.toml", dumps_toml(dataclasses.asdict(config)))
        config.resolved_precision = rk.broadcast(config.resolved_precision)
        log(
            f"training on {device} ({torch.get_num_threads()} CPU threads"
            + (f", {rk.world} processes" if rk.world > 1 else "")
            + f"): {len(train)} train "
            f"samples, {0 if val is None else len(val)} val"
        )
        best = {}
        for stage in stages_of(config):
            init = None
            if stage == "composite" and best:
                init = {
                    b: _branch_state(checkpoint.load(best[b], keys=("model",))["model"], b)
                    for b in best
                }
            if stage in reused:
                best[stage] = reused[stage]
                continue
            best[stage] = train_stage(
                stage, config, train, val, run_dir, device, resume, init, log, rk
            )
        out = run_dir / "model.pt"
        whitening = fit_whitening(config, best, train, device, log, rk, reused)
        if rk.main:
            final = checkpoint.load(best[stages_of(config)[-1]], keys=("model",))
            checkpoint.save(
                out,
                {
                    **final,
                    "data": dataclasses.asdict(config.data),
                    **(extra or {}),
                    "whitening": whitening,
                },
            )
            log(f"wrote {out}")
        rk.barrier()
        return out
    finally:
        rk.close()


def fit_whitening(config, best, train, device, log=print, ranks=Ranks(), reused=()):
    """stage -> learning.whitening of each trained stage's best model ("model": the final one,
    which describe uses without a stage), or {} when config.whiten is off."""
    from . import whitening

    if not config.whiten:
        return {}
    out = {}
    for stage, path in best.items():
        if stage in reused:  # its descriptors are read from that run
            continue
        ck = checkpoint.load(path, keys=("model", "model_kwargs"))
        model = build_model(**ck["model_kwargs"])
        model.load_state_dict(ck["model"])
        model.to(device)
        choice = config.resolved_precision.get(stage, {}).get("precision", "fp32")
        w = whitening.fit(model, train, device, config, choice, log, ranks)
        out["model" if stage == stages_of(config)[-1] else stage] = w
    log(
        "whitening: fitted on "
        + ", ".join(f"{k} ({w['samples']} samples)" for k, w in out.items() if w)
        if any(out.values())
        else "whitening: none"
    )
    return out


def resolve_precision(config, train, run_dir, device, resume=False, log=print, reused=None):
    """Fills config.resolved_precision: per stage, the precision asked for (`precision`, or the
    older `bf16` key) and what it resolved to on this device and why (auto: the stage's network
    timed forward + backward on the samples' shapes). A resumed run keeps its earlier choice, so
    that it continues in the precision it started in; a reused branch stage keeps its run's."""
    requested = requested_precision(config)
    earlier = {}
    if resume and (run_dir / "config.toml").is_file():
        earlier = load_config(run_dir / "config.toml").resolved_precision
    if reused:
        earlier.update(load_config(Path(config.branches_from) / "config.toml").resolved_precision)
    shapes = train.shapes()
    for stage in stages_of(config):
        old = earlier.get(stage)
        if old and old.get("requested") == requested:
            config.resolved_precision[stage] = old
            continue
        model = build_model(**model_kwargs(config, stage))
        batch = min(8, 3 * getattr(config, stage).batch_size)
        choice = precision.choose(
            requested,
            device,
            key=("train", stage, shapes, batch),
            probe=precision.training_probe(model, *shapes, device, batch),
        )
        config.resolved_precision[stage] = {"requested": requested, **choice.as_dict()}
    for stage, c in config.resolved_precision.items():
        log(f"[{stage}] precision {c['precision']} ({c['requested']}: {c['reason']})")


def _branch_signature(config, stage):
    """What training branch `stage` alone depends on (its network, data, split and schedule)."""
    c = dataclasses.asdict(config)
    keys = [
        "seed",
        "c_f",
        "loss",
        "alpha",
        "m",
        "optimizer",
        "weight_decay",
        "val_every",
        "val_max_samples",
        "pairs",
        "mining",
        "split",
        stage,
    ] + (["depth_s"] if stage == "structure" else [])
    inputs = ("image_size", "crop_bottom") if stage == "appearance" else ("grid",)
    return {
        **{k: c[k] for k in keys},
        "precision": requested_precision(config),
        "data": {k: c["data"][k] for k in inputs + ("traversals", "models")},
    }


def _partition(path):
    """A split.json's frames and parts, without the path it was read from (a dataset reached by
    another path, a link say, splits alike); None where there is none."""
    if not path.is_file():
        return None
    split = json.loads(path.read_text())
    return {k: v for k, v in split.items() if k != "source"}


def reused_branches(config, run_dir, log=print):
    """stage -> best.pt of config.branches_from for each branch stage trained there alike (the
    same signature, the same frames in the same parts of split.json, finished); the others are
    trained here."""
    if not config.branches_from:
        return {}
    src = Path(config.branches_from)
    if not (config.modality == "composite" and config.staged):
        raise ConfigError(
            "branches_from needs a staged composite run (modality composite, staged true)"
        )
    if Path(src).resolve() == Path(run_dir).resolve():
        raise ConfigError(f"branches_from {src} is this run's own folder")
    if not (src / "config.toml").is_file():
        raise DataError(src, "branches_from: not a run folder (no config.toml)")
    other = load_config(src / "config.toml")
    mine = _partition(Path(run_dir) / "split.json")
    same_split = mine is not None and mine == _partition(src / "split.json")
    out = {}
    for stage in ("appearance", "structure"):
        if stage not in stages_of(other) or _branch_signature(other, stage) != _branch_signature(
            config, stage
        ):
            log(f"[{stage}] trained here: {src} trained it otherwise")
            continue
        last, best = src / stage / "last.pt", src / stage / "best.pt"
        if not same_split:
            log(f"[{stage}] trained here: {src} has another split")
        elif (
            not (last.is_file() and best.is_file())
            or checkpoint.load(last, keys=("state",))["state"]["it"]
            < getattr(config, stage).iterations
        ):
            raise DataError(
                src / stage, f"branches_from: the {stage} stage is not finished; train {src} first"
            )
        else:
            log(f"[{stage}] taken from {best}")
            out[stage] = best
    return out


def _refuse_existing(config, run_dir, resume):
    if not resume and any((run_dir / s / "last.pt").exists() for s in stages_of(config)):
        raise StructVPRError(
            f"{run_dir} already holds a training run; pass --resume (resume=True) "
            f"to continue it or choose another --out"
        )


def _load_pretrained(model, stage, config):
    """The weights of config.init_run's `stage` into `model` (fine-tuning); the two networks must
    be built alike."""
    path = Path(config.init_run) / stage / "best.pt"
    if not path.is_file():
        raise DataError(path, f"no {stage} checkpoint to start from (init_run {config.init_run})")
    ck = checkpoint.load(path, keys=("model", "model_kwargs"))
    if ck["model_kwargs"] != model_kwargs(config, stage):
        raise DataError(
            path, f"a {ck['model_kwargs']} network; this run builds {model_kwargs(config, stage)}"
        )
    model.load_state_dict(ck["model"])


def _branch_state(state, branch):
    return {k.removeprefix(branch + "."): v for k, v in state.items() if k.startswith(branch + ".")}


def train_main(config, data_dir, run_dir, resume=False, log=print, trust_run=False):
    """`structvpr train`: the dataset's traversals, split geographically, then train_samples."""
    from simworld.traversal import open_dataset

    from .data import TraversalSamples
    from .split import assign, dataset_split_config, split_table

    config = config if isinstance(config, TrainConfig) else load_config(config)
    _check_config(config)
    log = log if is_main_process() else (lambda *a: None)
    travs = open_dataset(data_dir, config.data.models or None)
    if config.data.traversals:
        names = {t.name for t in travs}
        unknown = sorted(set(config.data.traversals) - names)
        if unknown:
            raise DataError(data_dir, f"no traversal(s) {', '.join(unknown)} in the dataset")
        travs = [t for t in travs if t.name in config.data.traversals]
    if not travs:
        raise DataError(data_dir, "no traversals in the dataset")
    split_cfg, source = dataset_split_config(data_dir, config.split)
    labels = assign([t.poses[:, :3, 3] for t in travs], split_cfg)
    run_dir = Path(run_dir)
    _refuse_existing(config, run_dir, resume)  # before split.json is touched
    run_dir.mkdir(parents=True, exist_ok=True)
    table = split_table(
        [t.name for t in travs], [t.timestamps for t in travs], labels, source, split_cfg
    )
    old = run_dir / "split.json"
    if resume and old.is_file() and json.loads(old.read_text()) != json.loads(json.dumps(table)):
        raise DataError(
            old,
            "the dataset now splits differently from this run; resuming would mix "
            "two splits (train into a new --out)",
        )
    if is_main_process():  # one writer under torchrun
        write_json(old, table)
    uses = stages_of(config)
    need_images = any(s in ("appearance", "composite") for s in uses)
    need_grids = any(s in ("structure", "composite") for s in uses)
    sets = {}
    for part in ("train", "val"):
        frames_ = [np.flatnonzero(l == part) for l in labels]
        keep = [i for i, f in enumerate(frames_) if len(f)]
        sets[part] = (
            TraversalSamples(
                [travs[i] for i in keep],
                [frames_[i] for i in keep],
                config.data,
                need_images,
                need_grids,
            )
            if keep
            else None
        )
        log(f"{part}: {sum(len(f) for f in frames_)} samples from {len(keep)} traversal(s)")
    if sets["train"] is None:
        raise DataError(data_dir, f"the split ({source}) leaves no training samples")
    return train_samples(
        config,
        sets["train"],
        sets["val"],
        run_dir,
        resume,
        log,
        extra={
            "grid_shape": sets["train"].grid_shape,
            "grid_spec": sets["train"].grid_sets[0].spec.name if sets["train"].grid_sets else None,
        },
        trust_run=trust_run,
    )


class _NoWriter:
    """TensorBoard on the ranks other than 0: nothing written."""

    def add_scalar(self, *a):
        pass

    def close(self):
        pass


def _fmt(x):
    return "-" if x is None else f"{x:.2f}"
