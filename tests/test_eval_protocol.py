"""The protocol end to end on small traversals written with the real traversal writer (images:
windows onto a textured strip along the road, changed per traversal), with run folders holding
descriptors as learning.describe writes them."""

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from core.config import dumps_toml
from core.errors import DataError
from core.frames import T_VEHICLE_CAMERA, build_se3
from eval.evaluate import evaluate_main
from eval.metrics import ground_truth, pairwise_distances
from eval.runs import part_frames, read_split, spaced, unique_pairs
from eval.scoring import pair_metrics
from learning.config import DataConfig, TrainConfig
from simworld.traversal import TraversalWriter, open_dataset

W, H = 64, 48


def _strip(seed, length_px):
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, (6, length_px // 8 + 8, 3), dtype=np.uint8)
    return cv2.resize(small, (small.shape[1] * 8, H), interpolation=cv2.INTER_CUBIC)


def _write(path, east_offset, gain, seed, strip, n=60, spacing=1.0, t0=1_400_000_000_000_000):
    rng = np.random.default_rng(seed)
    w = TraversalWriter(
        path,
        K=np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]),
        image_size=(W, H),
        origin=(0.0, 0.0, 0.0),
    )
    for i in range(n):
        x = i * spacing + rng.uniform(-0.2, 0.2)
        pose = build_se3([x, east_offset, 0, 0, 0, 0]) @ T_VEHICLE_CAMERA
        o = int(round(x * 8)) + 8
        img = np.clip(
            strip[:, o : o + W].astype(float) * gain + rng.normal(0, 8, (H, W, 3)), 0, 255
        )
        img = img.astype(np.uint8)
        w.append(t0 + i * 100_000, pose, img, img)
    return w.close()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalds")
    strip = _strip(0, 60 * 8 + W + 16)
    far = _strip(1, 60 * 8 + W + 16)
    _write(root / "2015-01-01-10-00-00", 0.0, 1.0, 1, strip)
    _write(root / "2015-02-01-10-00-00", 0.5, 0.7, 2, strip)
    _write(root / "2015-03-01-10-00-00", 0.0, 1.2, 3, strip)
    return root, far


def _descriptor(img):
    return (
        cv2.resize(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (16, 12), interpolation=cv2.INTER_AREA)
        .astype(np.float32)
        .ravel()
        / 255
    )


def _make_run(run, travs, modality="appearance", drop=0, noise=0.0, **train):
    cfg = dataclasses.asdict(TrainConfig(modality=modality, staged=False, **train))
    run.mkdir(parents=True)
    (run / "config.toml").write_text(dumps_toml(cfg))
    table = {}
    for t in travs:
        part = np.where(np.arange(len(t)) < len(t) // 2, "train", "test")
        table[t.name] = {"timestamps": t.timestamps.tolist(), "part": part.tolist()}
        desc = np.stack([_descriptor(t.image(i)) for i in range(len(t))])
        desc += noise * np.random.default_rng(0).standard_normal(desc.shape, np.float32)
        (run / "descriptors").mkdir(exist_ok=True)
        np.savez(
            run / "descriptors" / f"{t.name}.npz",
            timestamps=t.timestamps[drop:],
            descriptors=desc[drop:],
        )
    (run / "split.json").write_text(json.dumps({"source": "test", "traversals": table}))
    return run


def test_preset():
    from eval.config import load_config

    c = load_config("cpu-small", {"data": "d"})
    assert c.netvlad["iterations"] == 10 and c.data == "d"
    assert c.baselines == ["netvlad", "densevlad", "seqslam", "mpf"]


def test_unique_pairs_and_spacing():
    names = [f"t{i}" for i in range(10)]
    pairs = unique_pairs(names)
    assert len(pairs) == 45 == len(set(pairs))
    assert all(names.index(q) < names.index(d) for q, d in pairs)
    poses = np.tile(np.eye(4), (11, 1, 1))
    poses[:, 0, 3] = np.arange(11) * 0.2  # 0.2 m apart
    np.testing.assert_array_equal(spaced(poses, np.arange(11), 0.5), [0, 3, 6, 9])


def test_evaluate_end_to_end(dataset, tmp_path):
    root, _ = dataset
    _make_run(tmp_path / "run", open_dataset(root))
    _make_run(tmp_path / "run2", open_dataset(root), modality="composite")
    out = tmp_path / "report"
    m = evaluate_main(
        {
            "runs": [str(tmp_path)],
            "data": str(root),
            "out": str(out),  # a folder of runs
            "baselines": ["seqslam", "densevlad"],
            "seqslam_lengths": [6],
            "densevlad": {"vocabulary": 16, "pca_dim": 8, "step": 3, "halve": False},
            "train_frames": 15,
            "dims": [4, 8],
            "timing_repeats": 1,
        },
    )
    assert len(m["pairs"]) == 3
    names = list(m["methods"])
    assert names == ["concat", "appearance", "DenseVLAD", "SeqSLAM 3 m"]  # Table III's order
    assert set(m["dim_study"]["ours PCA"]) == {"4", "8"}
    assert all(p["recall@1"] > 0.3 for p in m["dim_study"]["ours PCA"].values())
    for name, r in m["methods"].items():
        assert [(p["query"], p["database"]) for p in r["pairs"]] == [tuple(p) for p in m["pairs"]]
        assert r["mean"]["pairs"] == 3
        # 30 test queries of 60 frames each, on the same road: far above chance (1 / 30 per place)
        assert r["mean"]["recall"]["1"] > 0.5, name
        assert 0 < r["mean"]["ap"] <= 1
    assert m["methods"]["appearance"]["pairs"][0]["queries"] == 30
    text = (out / "report.md").read_text()
    assert "Recall@1 [%] per pair" in text and "nan" not in text.lower()
    assert (out / "figures" / "retrieval.png").is_file() and (
        out / "figures" / "dim_study.png"
    ).is_file()
    assert len(list((out / "figures" / "pr").glob("*.png"))) == 3
    assert json.loads((out / "metrics.json").read_text())["traversals"] == m["traversals"]
    log = (out / "log.txt").read_text()  # what produced the report
    assert "3 test traversals, 3 pairs" in log and "wrote " in log


def test_no_overlap_gives_explicit_row(dataset, tmp_path):
    root, far = dataset
    data = tmp_path / "ds"
    data.mkdir()
    for t in sorted(root.iterdir()):
        (data / t.name).symlink_to(t)
    _write(data / "2015-04-01-10-00-00", 500.0, 1.0, 4, far)  # a road 500 m away
    run = _make_run(tmp_path / "run", open_dataset(data))
    m = evaluate_main(
        {
            "runs": [str(run)],
            "data": str(data),
            "out": str(tmp_path / "rep"),
            "baselines": [],
            "timing_repeats": 1,
        },
    )
    rows = m["methods"]["appearance"]["pairs"]
    far_rows = [r for r in rows if "2015-04-01-10-00-00" in (r["query"], r["database"])]
    assert len(far_rows) == 3 and all(
        r["status"] == "no true matches" and r["ap"] is None for r in far_rows
    )
    assert m["methods"]["appearance"]["mean"]["pairs"] == 3
    assert m["methods"]["appearance"]["mean"]["pairs_without_matches"] == 3
    assert "no true matches" in (tmp_path / "rep" / "report.md").read_text()


def test_report_shows_the_first_pairs_distances_with_their_ground_truth(dataset, tmp_path):
    root, _ = dataset
    run = _make_run(tmp_path / "run", open_dataset(root))
    out = tmp_path / "rep"
    evaluate_main(
        {
            "runs": [str(run)],
            "data": str(root),
            "out": str(out),
            "baselines": [],
            "timing_repeats": 1,
        },
    )
    assert "![distances](figures/distances.png)" in (out / "report.md").read_text()
    img = cv2.imread(str(out / "figures" / "distances.png"))
    assert img is not None and img.shape[0] >= 400 and img.shape[1] >= 900
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # an image, not a blank canvas
    red = (img[..., 2] > 200) & (img[..., 1] < 60) & (img[..., 0] < 60)
    assert red.sum() > 50  # the ground truth's outline


def test_missing_descriptors_is_a_clear_error(dataset, tmp_path):
    root, _ = dataset
    run = _make_run(tmp_path / "run", open_dataset(root), drop=5)
    with pytest.raises(DataError, match="no descriptor for 5 of 60 frames"):
        evaluate_main(
            {"runs": [str(run)], "data": str(root), "out": str(tmp_path / "r"), "baselines": []},
        )


def test_mismatched_dimensions_name_the_file(dataset, tmp_path):
    root, _ = dataset
    travs = open_dataset(root)
    run = _make_run(tmp_path / "run", travs)
    path = run / "descriptors" / f"{travs[1].name}.npz"
    np.savez(
        path, timestamps=travs[1].timestamps, descriptors=np.zeros((len(travs[1]), 7), np.float32)
    )
    with pytest.raises(DataError, match=f"{travs[1].name}.npz.*7 dimensions"):
        evaluate_main(
            {"runs": [str(run)], "data": str(root), "out": str(tmp_path / "r"), "baselines": []},
        )


def test_cli(dataset, tmp_path, capsys):
    from structvpr.cli import main

    root, _ = dataset
    with pytest.raises(SystemExit):
        main(["evaluate", "--help"])
    assert "--baselines" in capsys.readouterr().out
    run = _make_run(tmp_path / "run", open_dataset(root))
    assert (
        main(
            [
                "evaluate",
                "--run",
                str(run),
                "--data",
                str(root),
                "--out",
                str(tmp_path / "rep"),
                "--baselines",
                "none",
            ]
        )
        == 0
    )
    assert (tmp_path / "rep" / "report.md").is_file()
    bad = _make_run(tmp_path / "bad", open_dataset(root), drop=1)
    assert (
        main(
            [
                "evaluate",
                "--run",
                str(bad),
                "--data",
                str(root),
                "--out",
                str(tmp_path / "r2"),
                "--baselines",
                "none",
            ]
        )
        == 2
    )
    assert "no descriptor for 1 of 60 frames" in capsys.readouterr().err
    assert (
        main(
            [
                "evaluate",
                "--run",
                str(run),
                "--data",
                str(root),
                "--out",
                str(tmp_path / "r3"),
                "--baselines",
                "bow",
            ]
        )
        == 2
    )


def test_descriptors_short_of_the_frames_used_are_computed_again(dataset, tmp_path):
    """With a model in the run, a descriptor file lacking frames the protocol reads is described
    again (those frames only: the test part, and the train part for the final model)."""
    from learning.config import StageConfig
    from learning.toy import toy_samples
    from learning.train import train_samples

    root, _ = dataset
    travs = open_dataset(root)
    run = _make_run(tmp_path / "run", travs, drop=5)
    cfg = TrainConfig(
        modality="appearance", staged=False, precision="fp32", appearance=StageConfig(2, 6, 1e-3)
    )
    train_samples(cfg, toy_samples(traversals=2, length_m=40), None, tmp_path / "trained")
    shutil.copy(tmp_path / "trained" / "model.pt", run / "model.pt")
    m = evaluate_main(
        {
            "runs": [str(run)],
            "data": str(root),
            "out": str(tmp_path / "r"),
            "baselines": [],
            "precision": "fp32",
        },
    )
    assert m["methods"]["appearance"]["mean"]["pairs"] == 3
    desc = {}
    for t in travs:
        with np.load(run / "descriptors" / f"{t.name}.npz") as f:
            assert (
                np.array_equal(f["timestamps"], t.timestamps) and f["descriptors"].shape[1] == 128
            )
            desc[t.name] = f["descriptors"]
    # the scores are those of the descriptors described again, not of the files they replaced
    by_name, split = {t.name: t for t in travs}, read_split(run)
    for row in m["methods"]["appearance"]["pairs"]:
        tq, tdb = by_name[row["query"]], by_name[row["database"]]
        fq, fdb = part_frames(tq, split, "test"), part_frames(tdb, split, "test")
        want = pair_metrics(
            pairwise_distances(desc[tq.name][fq], desc[tdb.name][fdb], "l1"),
            ground_truth(tq.poses[fq], tdb.poses[fdb]),
            [1, 5, 10],
        )
        assert row["ap"] == pytest.approx(want["ap"]) and row["recall"] == pytest.approx(
            want["recall"]
        )


def _md_table(text, heading):
    """The body rows (lists of cells) of the first table after `heading` in a report."""
    lines = text.split(f"## {heading}\n", 1)[1].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2 :]:  # past the header and its |---| line
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _shows(cell, value, decimals):
    """Whether a report cell shows `value` to its printed decimals ("-" for None)."""
    return cell == "-" if value is None else abs(float(cell) - value) <= 0.51 * 10**-decimals


def test_grid_and_timing_tables_match_the_metrics(dataset, tmp_path):
    """Table II (structure-only runs by d_S and grid kind) and Table IV (timings) in report.md
    hold the numbers of metrics.json, in their rows and columns."""
    from learning.config import StageConfig
    from learning.toy import toy_samples
    from learning.train import train_samples

    root, _ = dataset
    travs = open_dataset(root)
    # noise sets the runs' scores apart, so that a number in the wrong cell shows
    _make_run(tmp_path / "runs" / "a", travs, "structure")
    _make_run(tmp_path / "runs" / "b", travs, "structure", noise=0.05, data=DataConfig(grid="so"))
    _make_run(tmp_path / "runs" / "c", travs, "structure", noise=0.1, depth_s=12)
    cfg = TrainConfig(
        modality="structure", staged=False, precision="fp32", structure=StageConfig(1, 6, 1e-3)
    )
    # the grids' shape recorded as train_main does from the grid files (the timings' inputs)
    train_samples(
        cfg,
        toy_samples(traversals=2, length_m=40),
        None,
        tmp_path / "trained",
        extra={"grid_shape": (16, 16, 8)},
    )
    shutil.copy(
        tmp_path / "trained" / "model.pt", tmp_path / "runs" / "a" / "model.pt"
    )  # one run to time
    out = tmp_path / "report"
    evaluate_main(
        {
            "runs": [str(tmp_path / "runs")],
            "data": str(root),
            "out": str(out),
            "baselines": ["densevlad"],
            "densevlad": {"vocabulary": 16, "pca_dim": 8, "step": 3, "halve": False},
            "train_frames": 15,
            "precision": "fp32",
            "timing_repeats": 1,
        },
    )
    m = json.loads((out / "metrics.json").read_text())
    text = (out / "report.md").read_text()
    means = {name: r["mean"] for name, r in m["methods"].items()}
    assert len({round(v["ap"], 3) for v in means.values()}) == len(means)

    gs = m["grid_study"]
    assert {d: {g: c["source"] for g, c in row.items()} for d, row in gs.items()} == {
        "9": {"bo": "structure (bo, d_S 9)", "so": "structure (so, d_S 9)"},
        "12": {"bo": "structure (bo, d_S 12)"},
    }
    for row in gs.values():
        for c in row.values():
            assert (c["ap"], c["recall@1"]) == (
                means[c["source"]]["ap"],
                means[c["source"]]["recall"]["1"],
            )
    table = _md_table(text, "Grid kind and depth (structure-only descriptors, Table II)")
    assert [r[0] for r in table] == ["9", "12"]  # by depth as a number, not as text
    for r in table:  # d_S | mAP bo so ptc | R@1 % bo so ptc
        for k, g in enumerate(["bo", "so", "ptc"]):
            c = gs[r[0]].get(g)
            assert _shows(r[1 + k], c and c["ap"], 3), (r, g)
            assert _shows(r[4 + k], c and 100 * c["recall@1"], 1), (r, g)

    rows = {r["descriptor"]: r for r in m["timings"]["rows"]}
    assert list(rows) == list(m["methods"])  # each descriptor, none a sequence method
    timed, dv = rows["structure (bo, d_S 9)"], rows["DenseVLAD"]
    assert (timed["precision"], timed["batch"]) == ("fp32", 8) and "batched_ms" not in dv
    assert all(
        0 < x < 60_000 for x in (timed["batch1_ms"], timed["batched_ms"], dv["batch1_ms"])
    )  # ms, not s
    assert rows["structure (so, d_S 9)"]["note"] == "no model.pt in the run"
    assert f"Milliseconds per descriptor on this machine ({m['timings']['device']})" in text
    table = _md_table(text, "Timings (Table IV)")
    assert [r[0] for r in table] == list(rows)
    for name, precision, one, batched in table:  # descriptor | precision | batch 1 | batched
        r = rows[name]
        assert precision == r.get("precision", "-")
        assert one == r["note"] if "note" in r else _shows(one, r["batch1_ms"], 1)
        if "batched_ms" in r:
            value, batch = batched.split(" (batch ")
            assert _shows(value, r["batched_ms"], 1) and batch == f"{r['batch']})"
        else:
            assert batched == "-"
