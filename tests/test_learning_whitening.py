"""Descriptor whitening (learning.whitening) and runs that reuse another run's branches."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from test_learning_files import config, write_dataset

from core.errors import DataError
from learning import checkpoint, describe, load_model, train_main
from learning.data import TraversalSamples
from learning.whitening import apply
from simworld.traversal import Traversal


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("whiten") / "data")
    (root / "split.toml").write_text("train = [0.0, 0.5]\nval = [0.5, 0.75]\ntest = [0.75, 1.0]\n")
    return root


def small(**kw):
    # 8 channels a branch: 16 dimensions, fewer than the ~150 training samples, so whitening fits
    return dataclasses.replace(config(), c_f=8, depth_s=6, precision="fp32", **kw)


def test_whitened_descriptors_are_decorrelated_and_applied_by_describe(data, tmp_path):
    train_main(small(), data, tmp_path / "run")
    ck = checkpoint.load(tmp_path / "run" / "model.pt")
    assert set(ck["whitening"]) == {"model", "appearance", "structure"}
    assert ck["whitening"]["model"]["W"].shape == (16, 16)
    model, ck = load_model(tmp_path / "run")
    trav = sorted(data.iterdir())[0]
    t = Traversal.open(trav)
    _, desc = describe(tmp_path / "run", trav, precision="fp32")
    s = TraversalSamples([t], [np.arange(len(t))], small().data)
    with torch.no_grad():
        raw = model(*s.load(np.arange(len(t)))).numpy()
    assert np.allclose(desc, apply(ck["whitening"]["model"], raw), atol=1e-4)
    assert np.allclose(np.linalg.norm(desc, axis=1), 1, atol=1e-5)
    # the training samples it was fitted on come out decorrelated, each direction's variance
    # lambda / (lambda + floor) <= 1
    split = json.loads((tmp_path / "run" / "split.json").read_text())["traversals"]
    travs = [Traversal.open(p) for p in sorted(data.iterdir()) if p.name in split]
    frames = [
        np.flatnonzero(
            np.isin(
                t.timestamps,
                [
                    ts
                    for ts, part in zip(split[t.name]["timestamps"], split[t.name]["part"])
                    if part == "train"
                ],
            )
        )
        for t in travs
    ]
    train = TraversalSamples(travs, frames, small().data)
    with torch.no_grad():
        x = model(*train.load(np.arange(len(train)))).numpy().astype(np.float64)
    w = ck["whitening"]["model"]
    assert w["samples"] == len(train)
    cov = np.cov(((x - w["mean"].numpy()) @ w["W"].numpy()).T, bias=True)
    assert np.abs(cov - np.diag(np.diag(cov))).max() < 1e-3 and np.diag(cov).max() < 1 + 1e-3
    assert np.abs(np.cov(x.T) - np.diag(np.diag(np.cov(x.T)))).max() > 1e-2  # the raw ones are not
    _, d2 = describe(tmp_path / "run", trav, stage="structure", precision="fp32")
    assert np.allclose(np.linalg.norm(d2, axis=1), 1, atol=1e-5) and d2.shape[1] == 8


def test_whiten_off_gives_the_raw_descriptors(data, tmp_path):
    train_main(small(whiten=False, modality="structure"), data, tmp_path / "run")
    model, ck = load_model(tmp_path / "run")
    assert not ck["whitening"]
    trav = sorted(data.iterdir())[1]
    t = Traversal.open(trav)
    _, desc = describe(tmp_path / "run", trav, precision="fp32")
    s = TraversalSamples([t], [np.arange(len(t))], small().data, images=False)
    with torch.no_grad():
        assert np.allclose(desc, model(None, s.load(np.arange(len(t)))[1]).numpy(), atol=1e-5)


def test_branches_from_reuses_branches_trained_alike(data, tmp_path):
    base = tmp_path / "concat"
    train_main(small(), data, base)
    train_main(small(fusion="weighted", branches_from=str(base)), data, tmp_path / "weighted")
    assert (
        not (tmp_path / "weighted" / "appearance").exists()
        and not (tmp_path / "weighted" / "structure").exists()
    )
    log = (tmp_path / "weighted" / "log.txt").read_text()  # the run's log says why
    assert "[appearance] taken from" in log and "[structure] taken from" in log
    # the same network as when the weighted run trains its own branches
    train_main(small(fusion="weighted"), data, tmp_path / "whole")
    w = checkpoint.load(tmp_path / "weighted" / "model.pt")
    whole = checkpoint.load(tmp_path / "whole" / "model.pt")
    assert all(torch.equal(w["model"][k], whole["model"][k]) for k in whole["model"])
    assert torch.equal(w["whitening"]["model"]["W"], whole["whitening"]["model"]["W"])
    # the same dataset by another path (a link) splits alike
    (tmp_path / "link").symlink_to(data, target_is_directory=True)
    train_main(small(fusion="mlp", branches_from=str(base)), tmp_path / "link", tmp_path / "mlp")
    assert (
        "[appearance] taken from" in (tmp_path / "mlp" / "log.txt").read_text()
        and not (tmp_path / "mlp" / "appearance").exists()
    )
    # another seed trains its own branches
    train_main(small(seed=5, branches_from=str(base)), data, tmp_path / "other")
    assert (tmp_path / "other" / "appearance" / "best.pt").is_file()
    assert "[appearance] trained here" in (tmp_path / "other" / "log.txt").read_text()


def test_branches_from_an_unfinished_run_is_an_error(data, tmp_path):
    base = tmp_path / "concat"
    train_main(small(modality="appearance"), data, base)
    (base / "appearance" / "last.pt").unlink()
    with pytest.raises(DataError, match="not finished"):
        train_main(
            small(fusion="weighted", branches_from=str(base)),
            data,
            tmp_path / "w",
        )
