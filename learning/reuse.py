"""Weights a stage takes from elsewhere: branch stages another run trained alike
(config.branches_from: only the rest is trained), the weights a fine-tuning run starts from
(config.init_run), and the compound network's branches from their own stages' best.pt."""

import dataclasses
import json
import logging
from pathlib import Path

from core.errors import ConfigError, DataError

from . import checkpoint
from .config import load_config, model_kwargs, requested_precision, stages_of

logger = logging.getLogger(__name__)


def reused_branches(config, run_dir):
    """stage -> best.pt of config.branches_from for each branch stage trained there alike (the
    same signature, the same frames in the same parts of split.json, finished); the others are
    trained here."""
    if not config.branches_from:
        return {}
    src, other = _branches_run(config, run_dir)
    mine = _partition(Path(run_dir) / "split.json")
    same_split = mine is not None and mine == _partition(src / "split.json")
    out = {}
    for stage in ("appearance", "structure"):
        if stage not in stages_of(other) or _branch_signature(other, stage) != _branch_signature(
            config, stage
        ):
            logger.info(f"[{stage}] trained here: {src} trained it otherwise")
            continue
        last, best = src / stage / "last.pt", src / stage / "best.pt"
        if not same_split:
            logger.info(f"[{stage}] trained here: {src} has another split")
        elif (
            not (last.is_file() and best.is_file())
            or checkpoint.load(last, keys=("state",))["state"]["it"]
            < getattr(config, stage).iterations
        ):
            raise DataError(
                src / stage, f"branches_from: the {stage} stage is not finished; train {src} first"
            )
        else:
            logger.info(f"[{stage}] taken from {best}")
            out[stage] = best
    return out


def _branches_run(config, run_dir):
    """(folder, config) of config.branches_from, which must be another staged run's."""
    src = Path(config.branches_from)
    if not (config.modality == "composite" and config.staged):
        raise ConfigError(
            "branches_from needs a staged composite run (modality composite, staged true)"
        )
    if Path(src).resolve() == Path(run_dir).resolve():
        raise ConfigError(f"branches_from {src} is this run's own folder")
    if not (src / "config.toml").is_file():
        raise DataError(src, "branches_from: not a run folder (no config.toml)")
    return src, load_config(src / "config.toml")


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


def load_pretrained(model, stage, config):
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


def branch_init(best):
    """branch -> its state dict, from the best.pt of each branch stage trained (`best`: stage ->
    path), for the compound network to start from."""
    return {b: _branch_state(checkpoint.load(best[b], keys=("model",))["model"], b) for b in best}


def _branch_state(state, branch):
    return {k.removeprefix(branch + "."): v for k, v in state.items() if k.startswith(branch + ".")}
