"""Training on in-memory toy places: a tiny model overfits, resume continues identically, a NaN
loss stops training and keeps the last good checkpoint, bad splits are refused."""

import contextlib
import logging

import numpy as np
import pytest
import torch

from core.errors import DataError, StructVPRError
from learning import build_model, checkpoint, load_model
from learning.config import StageConfig, TrainConfig
from learning.data import MemorySamples
from learning.inference import describe_samples
from learning.loop import TrainingDiverged
from learning.losses import pair_loss, triplet_loss
from learning.mining import MiningConfig
from learning.pairs import PairIndex
from learning.toy import toy_samples
from learning.train import train_samples


def small_config(**kw):
    base = dict(
        optimizer="adam",
        log_every=5,
        val_every=10,
        checkpoint_every=10,
        mining=MiningConfig(k_start=16, k_max=32, n_start=16),
        appearance=StageConfig(20, 12, 2e-3),
        structure=StageConfig(20, 12, 2e-3),
        composite=StageConfig(20, 12, 1e-3),
    )
    base.update(kw)
    return TrainConfig(**base)


class Interrupt(Exception):
    pass


class _Messages(logging.Handler):
    def __init__(self, stop, error):
        super().__init__(logging.INFO)
        self.messages, self.stop, self.error = [], stop, error

    def emit(self, record):
        self.messages.append(record.getMessage())
        if self.stop is not None and self.stop in self.messages[-1]:
            raise self.error(self.messages[-1])


@contextlib.contextmanager
def logged(stop=None, error=Interrupt):
    """The messages the learning package logs in the block (a list, on its own handler: the
    command line's configure stops them propagating to pytest's); with `stop`, `error` is
    raised at the first message containing it, as if the process were killed there."""
    handler = _Messages(stop, error)
    logger = logging.getLogger("learning")
    level = logger.level
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def all_pairs_loss(model, samples, kind="margin"):
    """Mean loss `kind` over every labelled pair (every triplet of an anchor, a positive and a
    negative for "triplet"), and mean positive / negative distances."""
    desc = describe_samples(model, samples, np.arange(len(samples)), torch.device("cpu"))
    n = np.arange(len(samples))
    labels = PairIndex(samples.poses, samples.groups).labels(n[:, None], n[None])
    d = torch.cdist(desc, desc, p=1)
    if kind == "triplet":
        a, p, q = np.nonzero((labels == 1)[:, :, None] & (labels == -1)[:, None, :])
        loss = triplet_loss(d[a, p], d[a, q], 1.0).mean().item()
    else:
        i, j = np.nonzero(np.triu(labels != 0))
        loss = (
            pair_loss(kind, d[i, j], torch.from_numpy(labels[i, j]).float(), 0.3, 1.0).mean().item()
        )
    return loss, d[labels == 1].mean().item(), d[labels == -1].mean().item()


def test_tiny_model_overfits_tiny_set(tmp_path):
    train = toy_samples(traversals=2, length_m=40, seed=0)
    cfg = small_config(staged=False, composite=StageConfig(40, 12, 1e-3))
    torch.manual_seed(cfg.seed)  # the initial weights train_samples starts from
    before, _, _ = all_pairs_loss(build_model("composite"), train)
    path = train_samples(cfg, train, None, tmp_path / "run")
    model, _ = load_model(tmp_path / "run")
    after, d_pos, d_neg = all_pairs_loss(model, train)
    assert after < 0.5 * before
    assert d_pos < 0.5 * d_neg
    assert (
        path.name == "model.pt"
        and (tmp_path / "run" / "composite" / "curves.png").stat().st_size > 0
    )
    assert any((tmp_path / "run" / "tb").rglob("events.*"))
    assert "[composite] done: 40 iterations" in (tmp_path / "run" / "log.txt").read_text()


def test_resume_continues_identically(tmp_path):
    train = toy_samples(traversals=2, length_m=40, seed=0)
    val = toy_samples(traversals=2, length_m=25, seed=1)
    cfg = small_config(
        modality="structure",
        structure=StageConfig(30, 12, 2e-3),
        val_every=10,
        mining=MiningConfig(k_start=12, k_max=40, n_start=7, k_growth=1.3),
    )
    train_samples(cfg, train, val, tmp_path / "a")
    with pytest.raises(Interrupt), logged(stop="it 25/"):
        train_samples(cfg, train, val, tmp_path / "b")
    assert checkpoint.load(tmp_path / "b" / "structure" / "last.pt")["state"]["it"] == 20
    with pytest.raises(StructVPRError, match="resume"):  # nothing overwritten without --resume
        train_samples(cfg, train, val, tmp_path / "b")
    train_samples(cfg, train, val, tmp_path / "b", resume=True)
    a = checkpoint.load(tmp_path / "a" / "structure" / "last.pt")
    b = checkpoint.load(tmp_path / "b" / "structure" / "last.pt")
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert a["miner"]["k"] == b["miner"]["k"] and a["miner"]["n"] == b["miner"]["n"]
    assert np.array_equal(a["miner"]["pool"], b["miner"]["pool"])
    strip = lambda h: [{k: v for k, v in e.items() if k != "mining_share"} for e in h]  # noqa: E731
    assert strip(a["state"]["history"]) == strip(b["state"]["history"])


class NaNAfter(MemorySamples):
    """Samples whose images turn NaN after `calls` loads: the loss becomes NaN mid-training."""

    def __init__(self, base, calls):
        super().__init__(base.poses, base.groups, base.images, base.grids)
        self.calls = calls

    def load(self, indices):
        self.calls -= 1
        images, grids = super().load(indices)
        return (images * float("nan") if self.calls < 0 else images), grids


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    base = toy_samples(traversals=2, length_m=40, seed=0)
    cfg = small_config(
        modality="appearance",
        mining=MiningConfig(enabled=False),
        appearance=StageConfig(50, 12, 1e-3),
    )
    with pytest.raises(TrainingDiverged, match=r"iteration 15;.*last.pt \(iteration 10\)"):
        train_samples(cfg, NaNAfter(base, 14), None, tmp_path / "run")
    ck = checkpoint.load(tmp_path / "run" / "appearance" / "last.pt")
    assert ck["state"]["it"] == 10
    assert all(torch.isfinite(v).all() for v in ck["model"].values())


def test_a_split_without_positive_pairs_is_refused(tmp_path):
    far = toy_samples(traversals=1, length_m=60, spacing_m=6.0, seed=0)  # frames 6 m apart
    with pytest.raises(DataError, match="no positive pairs"):
        train_samples(small_config(modality="appearance"), far, None, tmp_path / "run")


@pytest.mark.parametrize("loss", ["contrastive", "triplet"])
def test_other_losses_train(tmp_path, loss):
    train = toy_samples(traversals=2, length_m=40, seed=0)
    cfg = small_config(modality="structure", loss=loss, structure=StageConfig(12, 9, 2e-3))
    torch.manual_seed(cfg.seed)  # the initial weights train_samples starts from
    before, _, _ = all_pairs_loss(build_model("structure"), train, loss)
    train_samples(cfg, train, None, tmp_path / "run")
    hist = checkpoint.load(tmp_path / "run" / "structure" / "last.pt")["state"]["history"]
    assert hist[-1]["it"] == 12 and all(np.isfinite(h["loss"]) for h in hist)
    assert hist[-1]["k"] is not None  # mined with this loss
    model, _ = load_model(tmp_path / "run")
    after, d_pos, d_neg = all_pairs_loss(model, train, loss)
    assert (
        after < 0.5 * before and d_pos < 0.5 * d_neg
    )  # overfits the tiny set, as the margin loss does


def test_fine_tuning_starts_from_the_other_runs_weights(tmp_path):
    cfg = small_config(modality="structure", structure=StageConfig(10, 12, 2e-3))
    train_samples(cfg, toy_samples(traversals=2, length_m=40, seed=0), None, tmp_path / "pre")
    pre = checkpoint.load(tmp_path / "pre" / "structure" / "best.pt")["model"]
    other = toy_samples(traversals=2, length_m=40, seed=5)  # the "real" data
    zero = small_config(
        modality="structure", init_run=str(tmp_path / "pre"), structure=StageConfig(0, 12, 2e-3)
    )
    train_samples(zero, other, None, tmp_path / "zero")
    assert all(
        torch.equal(pre[k], v)
        for k, v in checkpoint.load(tmp_path / "zero" / "model.pt")["model"].items()
    )
    tuned = small_config(
        modality="structure", init_run=str(tmp_path / "pre"), structure=StageConfig(4, 12, 2e-3)
    )
    train_samples(tuned, other, None, tmp_path / "tuned")
    scratch = small_config(modality="structure", structure=StageConfig(4, 12, 2e-3))
    train_samples(scratch, other, None, tmp_path / "scratch")
    w = {
        r: checkpoint.load(tmp_path / r / "model.pt")["model"]["structure.convs.0.weight"]
        for r in ("tuned", "scratch")
    }
    # trained on from the pre-trained weights: neither those nor what the same steps give from
    # scratch
    assert not torch.equal(w["tuned"], pre["structure.convs.0.weight"])
    assert not torch.equal(w["tuned"], w["scratch"])
    with pytest.raises(DataError, match="appearance/best.pt: no appearance checkpoint"):
        train_samples(
            small_config(modality="appearance", init_run=str(tmp_path / "pre")),
            other,
            None,
            tmp_path / "bad",
        )
    with pytest.raises(DataError, match="structure/best.pt: a .* network; this run builds"):
        train_samples(
            small_config(modality="structure", depth_s=6, init_run=str(tmp_path / "pre")),
            other,
            None,
            tmp_path / "bad2",
        )
