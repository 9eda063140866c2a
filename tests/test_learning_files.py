"""Training from traversals on disk (RobotCar layout + recon grid files) and `structvpr
describe`."""

import dataclasses
import json
import os

import cv2
import numpy as np
import pytest
import torch

from core.config import dumps_toml
from core.errors import DataError
from core.voxels import GridSpec
from learning import describe, load_model, read_descriptors, train_main
from learning.config import DataConfig, StageConfig, TrainConfig
from learning.data import TraversalSamples
from learning.mining import MiningConfig
from learning.toy import toy_samples
from recon.grids import grid_path, save_grids
from simworld.traversal import Traversal, TraversalWriter
from structvpr.cli import main as cli

SPEC = GridSpec(kind="bo", box=(40.0, 40.0, 20.0), shape=(16, 16, 8), keyframes=10, source="toy")


def write_dataset(root, traversals=3, length_m=200, drop_grid_of=None):
    s = toy_samples(
        traversals=traversals, length_m=length_m, spacing_m=2.0, image_size=(32, 24), seed=3
    )
    K = np.array([[30.0, 0, 16], [0, 30.0, 12], [0, 0, 1]])
    for g in range(traversals):
        sel = np.flatnonzero(s.groups == g)
        w = TraversalWriter(
            root / f"2020-0{g + 1}-01-12-00-00",
            K=K,
            image_size=(32, 24),
            baseline=0.24,
            tags=["toy"],
            sim_meta={"toy": True},
            bayer=False,
        )
        for k, i in enumerate(sel):
            rgb = np.round((s.images[i].numpy().transpose(1, 2, 0) + 0.5) * 255).astype(np.uint8)
            w.append(1_600_000_000_000_000 + g * 10**9 + k * 100_000, s.poses[i], rgb, rgb)
        t = w.close()
        dense = s.grids[sel].numpy().reshape(len(sel), -1)
        keep = np.arange(len(sel)) if drop_grid_of != g else np.arange(1, len(sel))
        index = [np.flatnonzero(dense[i]).astype(np.int32) for i in keep]
        offsets = np.concatenate([[0], np.cumsum([len(x) for x in index])]).astype(np.int64)
        save_grids(
            grid_path(t.path, SPEC),
            SPEC,
            t.timestamps[keep],
            offsets,
            np.concatenate(index),
            np.ones(offsets[-1], np.float32),
            np.array([len(x) == 0 for x in index]),
        )
    return root


def config():
    return TrainConfig(
        optimizer="adam",
        log_every=10,
        val_every=10,
        checkpoint_every=10,
        mining=MiningConfig(k_start=12, k_max=24, n_start=8),
        appearance=StageConfig(10, 12, 2e-3),
        structure=StageConfig(10, 12, 2e-3),
        composite=StageConfig(10, 12, 1e-3),
        data=DataConfig(image_size=(32, 24), grid="bo_b40x40x20_s16x16x8"),
    )


def test_train_from_disk_then_describe(tmp_path):
    data = write_dataset(tmp_path / "data")
    (data / "split.toml").write_text("train = [0.0, 0.5]\nval = [0.5, 0.75]\ntest = [0.75, 1.0]\n")
    run = tmp_path / "run"
    (tmp_path / "cfg.toml").write_text(dumps_toml(dataclasses.asdict(config())))
    assert (
        cli(
            [
                "train",
                "--data",
                str(data),
                "--out",
                str(run),
                "--config",
                str(tmp_path / "cfg.toml"),
            ]
        )
        == 0
    )
    split = json.loads((run / "split.json").read_text())
    parts = {p for t in split["traversals"].values() for p in t["part"]}
    assert {"train", "val", "test"} <= parts and split["source"].endswith("split.toml")
    assert split["config"]["train"] == [0.0, 0.5]
    for stage in ("appearance", "structure", "composite"):
        assert (run / stage / "best.pt").is_file() and (run / stage / "curves.png").is_file()
    trav = sorted(p for p in data.iterdir())[0]
    assert cli(["describe", "--run", str(run), str(trav), "--precision", "fp32"]) == 0
    ts, desc = read_descriptors(run / "descriptors" / f"{trav.name}.npz")
    t = Traversal.open(trav)
    assert (
        np.array_equal(ts, t.timestamps)
        and desc.shape == (len(t), 256)
        and desc.dtype == np.float32
    )
    # The same numbers as the model on the same inputs; a branch alone gives its own size.
    model, ck = load_model(run)
    s = TraversalSamples([t], [np.arange(len(t))], config().data)
    with torch.no_grad():
        ref = model(*s.load(np.arange(len(t)))).numpy()
    assert np.allclose(desc, ref, atol=1e-5)
    _, sp = describe(run, trav, sparse=True, precision="fp32", out=run / "sparse.npz")
    assert np.allclose(sp, desc, atol=1e-5)
    some = [0, len(t) // 2, len(t) - 1]  # a few: bf16 is emulated, and slow, on CPUs without it
    _, fast = describe(run, trav, frames=some, precision="bf16", out=run / "fast.npz")
    rel = np.abs(fast - desc[some]).sum(1) / np.abs(desc[some]).sum(1)
    assert rel.max() < 0.05  # bfloat16 inference stays close to fp32
    ts3, d3 = describe(run, trav, frames=[7, 2, 5], precision="fp32", out=run / "some.npz")
    assert np.array_equal(ts3, t.timestamps[[2, 5, 7]]) and np.allclose(
        d3, desc[[2, 5, 7]], atol=1e-5
    )
    ts2, d2 = describe(run, trav, stage="structure")
    assert (
        d2.shape == (len(t), 128) and (run / "descriptors" / f"{trav.name}.structure.npz").is_file()
    )


def test_missing_grid_and_wrong_shape_are_errors(tmp_path):
    data = write_dataset(tmp_path / "data", traversals=2, length_m=100, drop_grid_of=1)
    with pytest.raises(
        DataError, match=r"grids/bo_b40x40x20_s16x16x8_n10_toy.npz: 1 frame\(s\) .* no grid"
    ):
        train_main(config(), data, tmp_path / "run")
    t = Traversal.open(sorted(data.iterdir())[0])
    with pytest.raises(DataError, match="the model was trained on"):
        TraversalSamples([t], [np.arange(len(t))], config().data, grid_shape=(32, 32, 16))


def test_images_read_again_come_from_memory_until_the_file_changes(tmp_path):
    data = write_dataset(tmp_path / "data", traversals=1, length_m=60)
    t = Traversal.open(sorted(data.iterdir())[0])
    frames = [np.arange(len(t))]
    cfg = dataclasses.replace(config().data, preload=False)
    first = TraversalSamples([t], frames, cfg).load([0, 3])[0]
    # frame 0's bytes are garbled but its size and time kept: it is not decoded again
    kept = t.image_path(0)
    st = kept.stat()
    kept.write_bytes(b"x" * st.st_size)
    os.utime(kept, ns=(st.st_atime_ns, st.st_mtime_ns))
    # frame 3's file is rewritten: later samples (in this process) see the new image, not the
    # kept one
    path = t.image_path(3)
    before = path.stat().st_mtime_ns
    cv2.imwrite(str(path), np.zeros((24, 32, 3), np.uint8))
    os.utime(path, ns=(before + 10**9, before + 10**9))
    again = TraversalSamples([t], frames, cfg).load([0, 3])[0]
    assert torch.equal(again[0], first[0])
    assert not torch.equal(again[1], first[1]) and bool((again[1] == -0.5).all())


def test_missing_image_is_an_error_naming_it(tmp_path):
    data = write_dataset(tmp_path / "data", traversals=2, length_m=100)
    t = Traversal.open(sorted(data.iterdir())[1])
    t.image_path(0).unlink()
    with pytest.raises(
        DataError, match=rf"stereo/left: 1 image.* missing, first {t.image_path(0).name}"
    ):
        train_main(config(), data, tmp_path / "run")


def test_simulated_traversals_train_and_describe(tiny_dataset, tmp_path):
    """The shared tiny simulated dataset (3 conditions, 40 m): GT-structure grids, a short
    training with a split whose gaps fit 40 m of road, descriptors of every frame."""
    import shutil

    from learning.config import SplitConfig
    from recon.submaps import VoxelizeConfig
    from recon.submaps import main as voxelize

    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    for t in sorted(p for p in data.iterdir() if p.is_dir()):
        voxelize(
            VoxelizeConfig(
                traversal=str(t),
                kind="bo",
                shape=(16, 16, 8),
                source="gt",
                quiet=True,
                preview=False,
            )
        )
    cfg = config()
    cfg.data = DataConfig(image_size=(32, 24), grid="bo_b40x40x20_s16x16x8")
    cfg.split = SplitConfig(train=(0.0, 0.6), val=(0.6, 0.8), test=(0.8, 1.0), gap_m=2.0)
    train_main(cfg, data, tmp_path / "run")
    t = sorted(p for p in data.iterdir() if p.is_dir())[0]
    ts, desc = describe(tmp_path / "run", t)
    assert len(ts) == len(Traversal.open(t)) and np.isfinite(desc).all() and desc.shape[1] == 256


def test_resume_refuses_a_changed_split(tmp_path):
    data = write_dataset(tmp_path / "data", traversals=2, length_m=200)
    cfg = config()
    cfg.composite.iterations = cfg.appearance.iterations = cfg.structure.iterations = 2
    train_main(cfg, data, tmp_path / "run")
    train_main(cfg, data, tmp_path / "run", resume=True)  # same split: fine
    (data / "split.toml").write_text("train = [0.0, 0.5]\nval = [0.5, 0.75]\ntest = [0.75, 1.0]\n")
    with pytest.raises(DataError, match="splits differently"):
        train_main(cfg, data, tmp_path / "run", resume=True)
