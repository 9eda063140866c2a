"""Files that can come from elsewhere are read without running code they carry: a VPR-Bench
ground truth is unpickled with numpy's array types only; run files (model.pt, best.pt, last.pt)
with torch.load(weights_only=True), an older run's pickled objects only with --trust-run."""

import builtins
import dataclasses
import os
import pickle
import shutil

import numpy as np
import pytest
import torch
from test_learning_files import config, write_dataset
from test_learning_train import Interrupt, logged

from core.config import dumps_toml
from core.errors import DataError
from eval.vprbench import GROUND_TRUTH, open_image_set, write_image_set
from learning import checkpoint, train_main
from learning.config import StageConfig
from learning.mining import MiningConfig
from structvpr.cli import main as cli


class Payload:
    """Unpickled, it calls `fn(*args)`: what a hostile file carries."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def payloads(marker):
    """Objects that, unpickled, create `marker`."""
    return {
        "os.system": Payload(os.system, f"touch {marker}"),
        "builtins.exec": Payload(builtins.exec, f"open({str(marker)!r}, 'w').close()"),
    }


def image_set(root, queries=3, refs=4):
    rng = np.random.default_rng(0)
    images = lambda n: [rng.integers(0, 256, (24, 32, 3), np.uint8) for _ in range(n)]  # noqa: E731
    write_image_set(root, images(queries), images(refs), [[q] for q in range(queries)])
    return root


def save_ground_truth(root, rows):
    gt = np.empty((len(rows), 2), dtype=object)
    for k, (q, refs) in enumerate(rows):
        gt[k, 0], gt[k, 1] = q, refs
    np.save(root / GROUND_TRUTH, gt, allow_pickle=True)


@pytest.mark.parametrize("call", ["os.system", "builtins.exec"])
def test_a_ground_truth_that_would_run_code_is_refused(tmp_path, capsys, call):
    root = image_set(tmp_path / "set")
    marker = tmp_path / "marker"
    save_ground_truth(root, [(payloads(marker)[call], [0]), (1, [1]), (2, [2])])
    assert (
        cli(
            [
                "evaluate",
                "--images",
                str(root),
                "--out",
                str(tmp_path / "rep"),
                "--baselines",
                "none",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert f"{root / GROUND_TRUTH}: holds a pickled" in err and "refused" in err
    assert not marker.exists()


def test_ground_truths_as_vprbench_writes_them_are_read(tmp_path):
    root = image_set(tmp_path / "set", queries=4, refs=5)
    want = np.zeros((4, 5), bool)
    want[0, [1, 2]] = want[1, [3, 4]] = want[3, 0] = True  # query 2: no true match
    # np.int64 queries and lists; python ints and numpy int arrays; [-1] for "no match"
    save_ground_truth(
        root,
        [(np.int64(0), [1, 2]), (np.int64(1), [3, 4]), (np.int64(2), [-1]), (np.int64(3), [0])],
    )
    assert np.array_equal(open_image_set(root).positives, want)
    rows = [
        (0, np.array([1, 2], np.int32)),
        (1, np.array([3, 4])),
        (2, np.array([], np.int64)),
        (3, np.array([0])),
    ]
    save_ground_truth(root, rows)
    assert np.array_equal(open_image_set(root).positives, want)
    # numpy 1 wrote protocol 3 naming numpy.core.multiarray; protocol 2 pickles bytes as
    # _codecs.encode
    gt = np.load(root / GROUND_TRUTH, allow_pickle=True)
    for protocol in (2, 3):
        with open(root / GROUND_TRUTH, "wb") as f:
            np.lib.format.write_array_header_1_0(
                f, {"descr": "|O", "fortran_order": False, "shape": gt.shape}
            )
            f.write(pickle.dumps(gt, protocol=protocol).replace(b"numpy._core.", b"numpy.core."))
        assert np.array_equal(open_image_set(root).positives, want), protocol
    np.save(
        root / GROUND_TRUTH, np.array([[0, 1], [1, 3], [3, 0]])
    )  # no objects: a plain int array
    plain = np.zeros((4, 5), bool)
    plain[0, 1] = plain[1, 3] = plain[3, 0] = True
    assert np.array_equal(open_image_set(root).positives, plain)


def small(**kw):
    # appearance only, 8 channels: whitening fits (more training samples than dimensions)
    base = dataclasses.replace(
        config(),
        modality="appearance",
        staged=False,
        c_f=8,
        precision="fp32",
        log_every=2,
        checkpoint_every=4,
        appearance=StageConfig(8, 12, 2e-3),
        mining=MiningConfig(k_start=12, k_max=24, n_start=6),
    )
    return dataclasses.replace(base, **kw)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("elsewhere") / "data")
    (root / "split.toml").write_text("train = [0.0, 0.5]\nval = [0.5, 0.75]\ntest = [0.75, 1.0]\n")
    return root


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("elsewhere-run") / "run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the tests (conftest), which resume runs to the same bytes
    try:
        train_main(small(), data, out)
    finally:
        torch.set_num_threads(threads)
    return out


def test_a_run_that_would_run_code_is_refused_without_trust_run(run, data, tmp_path, capsys):
    shared = tmp_path / "shared"
    shutil.copytree(run, shared)
    marker = tmp_path / "marker"
    ck = checkpoint.load(shared / "model.pt")
    torch.save({**ck, "note": payloads(marker)["os.system"]}, shared / "model.pt")
    images = image_set(tmp_path / "set")
    trav = str(sorted(data.iterdir())[0])
    evaluate = [
        "evaluate",
        "--images",
        str(images),
        "--run",
        str(shared),
        "--baselines",
        "none",
        "--precision",
        "fp32",
        "--out",
        str(tmp_path / "rep"),
    ]
    for argv in (evaluate, ["describe", "--run", str(shared), trav, "--precision", "fp32"]):
        assert cli(argv) == 2
        err = capsys.readouterr().err
        assert f"{shared / 'model.pt'}: holds pickled Python objects (posix.system)" in err
        assert "--trust-run" in err and not marker.exists()
    with pytest.raises(DataError, match="pickled Python objects"):
        checkpoint.load(shared / "model.pt")
    # the documented opt-in reads it whole, and so runs what it carries
    assert cli(["describe", "--run", str(shared), trav, "--precision", "fp32", "--trust-run"]) == 0
    assert marker.exists()
    marker.unlink()
    assert cli([*evaluate, "--trust-run"]) == 0 and marker.exists()


def test_an_old_format_checkpoint_is_read_only_with_trust(tmp_path):
    path = tmp_path / "last.pt"
    torch.save(
        {"rng": np.random.default_rng(3).bit_generator, "pool": np.zeros((2, 3), np.int64)}, path
    )
    with pytest.raises(
        DataError, match=r"last.pt: holds pickled Python objects \(numpy.*--trust-run"
    ):
        checkpoint.load(path)
    assert (
        checkpoint.load(path, trust=True)["rng"].state
        == np.random.default_rng(3).bit_generator.state
    )
    with checkpoint.trusting():
        assert checkpoint.load(path)["pool"].shape == (2, 3)
    with pytest.raises(DataError, match="pickled Python objects"):
        checkpoint.load(path)  # the opt-in ended with the block


def test_killed_runs_resume_to_the_same_bytes_an_old_one_with_trust_run(
    run, data, tmp_path, capsys
):
    # every run file loads with weights_only: RNG and miner state are plain data and tensors
    for p in sorted(run.rglob("*.pt")):
        torch.load(p, weights_only=True)
    (tmp_path / "cfg.toml").write_text(dumps_toml(dataclasses.asdict(small())))
    resume = ["train", "--data", str(data), "--config", str(tmp_path / "cfg.toml"), "--resume"]
    for name, old in (("new", False), ("old", True)):
        cut = tmp_path / name
        with pytest.raises(Interrupt), logged(stop="it 6/"):
            train_main(small(), data, cut)
        last = cut / "appearance" / "last.pt"
        ck = checkpoint.load(last)
        assert ck["state"]["it"] == 4 and len(ck["miner"]["pool"])
        if old:  # as an older structvpr wrote it: the miner's arrays pickled as numpy arrays
            ck["miner"] = {
                **ck["miner"],
                "pool": ck["miner"]["pool"].numpy(),
                "order": ck["miner"]["order"].numpy(),
            }
            checkpoint.save(last, ck)
            assert cli([*resume, "--out", str(cut)]) == 2
            assert f"{last}: holds pickled Python objects" in capsys.readouterr().err
        assert cli([*resume, "--out", str(cut)] + (["--trust-run"] if old else [])) == 0
        assert (cut / "model.pt").read_bytes() == (run / "model.pt").read_bytes(), name
        assert (cut / "appearance" / "best.pt").read_bytes() == (
            run / "appearance" / "best.pt"
        ).read_bytes()


def test_a_checkpoint_without_its_keys_is_an_error_naming_it(tmp_path):
    path = tmp_path / "last.pt"
    checkpoint.save(path, {"model": {}})  # loads, but holds no training state
    with pytest.raises(DataError, match=r"last.pt: not a structvpr checkpoint: no state in it"):
        checkpoint.load(path, keys=("model", "state"))
    checkpoint.save(path, [1, 2])
    with pytest.raises(DataError, match="no model in it"):
        checkpoint.load(path, keys=("model",))
    assert checkpoint.load(path) == [1, 2]  # no keys asked: any tensors and plain data
