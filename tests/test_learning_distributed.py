"""`structvpr train` under torchrun: two CPU processes (gloo) train the same weights as one
process on the same global batch, write the run from rank 0 only, and resume an interrupted run
as one process would."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from learning import build_model, checkpoint
from learning.config import StageConfig, TrainConfig
from learning.mining import MiningConfig
from learning.toy import toy_samples
from learning.train import train_samples

HERE = Path(__file__).resolve().parent


def config():
    # SGD: Adam's first steps are lr * sign(gradient), so rounding-level differences between the
    # two ways of summing a near-zero gradient would flip whole steps; 6 layers: SGD moves them.
    # At 0.1 the He-initialised network's steps are large enough to amplify rounding (chaotic).
    return TrainConfig(
        modality="structure",
        depth_s=6,
        optimizer="sgd",
        precision="fp32",
        threads=1,
        log_every=3,
        val_every=6,
        checkpoint_every=4,
        mining=MiningConfig(k_start=12, k_max=24, n_start=4),
        structure=StageConfig(12, 12, 0.01),
    )


def data():
    return toy_samples(traversals=2, length_m=30, seed=0), toy_samples(
        traversals=2, length_m=20, seed=1
    )


def torchrun(out, *args):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            str(HERE / "_ddp_toy_train.py"),
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )


def _last(run):
    return checkpoint.load(run / "structure" / "last.pt")


def _assert_same_training(a, b):
    for k in a["model"]:
        torch.testing.assert_close(
            b["model"][k], a["model"][k], rtol=1e-3, atol=1e-4, msg=lambda m: f"{k}: {m}"
        )
    assert a["state"]["it"] == b["state"]["it"] == config().structure.iterations
    assert np.array_equal(a["miner"]["pool"], b["miner"]["pool"])  # mined the same pairs
    va = [h["val_recall1"] for h in a["state"]["history"] if "val_recall1" in h]
    vb = [h["val_recall1"] for h in b["state"]["history"] if "val_recall1" in h]
    assert len(va) == 2 and va == vb
    la = [h["loss"] for h in a["state"]["history"] if "loss" in h]
    lb = [h["loss"] for h in b["state"]["history"] if "loss" in h]
    np.testing.assert_allclose(lb, la, rtol=1e-4)


def test_two_processes_train_as_one_and_resume(tmp_path):
    torch.set_num_threads(1)
    one = tmp_path / "one"
    train_samples(config(), *data(), one)
    a = _last(one)
    torch.manual_seed(config().seed)
    init = build_model("structure", depth_s=6).state_dict()
    assert (
        max((init[k] - a["model"][k]).abs().max() for k in init) > 1e-2
    )  # it trained, well above the tolerance

    two = tmp_path / "two"
    r = torchrun(two)
    assert r.returncode == 0, r.stderr[-4000:]
    _assert_same_training(a, _last(two))
    assert (two / "model.pt").is_file() and len(
        list((two / "tb").rglob("events.*"))
    ) == 1  # rank 0 alone

    cut = tmp_path / "cut"
    r = torchrun(cut, "9")  # rank 0 dies at iteration 9: the last checkpoint is 8
    assert r.returncode != 0 and _last(cut)["state"]["it"] == 8
    r = torchrun(cut)
    assert r.returncode == 0, r.stderr[-4000:]
    _assert_same_training(a, _last(cut))
