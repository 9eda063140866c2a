"""export-set read back as each tool reads it: VPR-Bench by eval.vprbench, VPR-methods-evaluation by
its file-name pattern and radius search, hloc's lists and pairs by its parsers' rules and the model
by pycolmap, PointNetVLAD's submaps and CSVs by numpy; every ground truth against the one of the
poses (horizontal distance within the radius)."""

import csv
import pickle

import numpy as np
import pycolmap
import pytest
from sklearn.neighbors import NearestNeighbors

from core.errors import ConfigError
from core.frames import invert_se3, quaternion_to_so3
from eval.export_pointclouds import downsample, normalise, remove_ground
from eval.export_set import ExportSetConfig, main
from eval.vprbench import open_image_set
from learning.config import SplitConfig
from learning.split import dataset_parts
from simworld.traversal import open_dataset
from structvpr.cli import main as cli


def _export(tiny_dataset, out, **kw):
    kw = {"query": "night", "database": "summer-sun", **kw}
    return main(ExportSetConfig(data=str(tiny_dataset), out=str(out), quiet=True, **kw))


def _by_condition(tiny_dataset):
    return {t.sim_meta["condition"]["name"]: t for t in open_dataset(tiny_dataset)}


def _truth(q, fq, db, fdb, radius=25.0):
    """Positives from the poses: horizontal (north, east) distance within the radius."""
    a, b = q.poses[fq, :2, 3], db.poses[fdb, :2, 3]
    return np.linalg.norm(a[:, None] - b[None], axis=2) <= radius


def test_vprbench_round_trip(tiny_dataset, tmp_path):
    (folder,) = _export(tiny_dataset, tmp_path / "set")
    s = open_image_set(folder)
    trs = _by_condition(tiny_dataset)
    labels, _ = dataset_parts(tiny_dataset, open_dataset(tiny_dataset), SplitConfig())
    names = [t.name for t in open_dataset(tiny_dataset)]
    fq = np.flatnonzero(labels[names.index(trs["night"].name)] == "test")
    fdb = np.flatnonzero(labels[names.index(trs["summer-sun"].name)] == "test")
    assert len(s.query_paths) == len(fq) > 0 and len(s.ref_paths) == len(fdb) > 0
    assert np.array_equal(s.positives, _truth(trs["night"], fq, trs["summer-sun"], fdb))
    # full-size demosaiced RGB, lossless
    assert np.array_equal(s.query_image(0), trs["night"].image(int(fq[0])))
    assert s.sequence == {"query": True, "ref": True}
    # the same settings again: the same bytes
    (again,) = _export(tiny_dataset, tmp_path / "again")
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            assert p.read_bytes() == (again / p.relative_to(folder)).read_bytes(), p


def test_vpr_methods_names_give_the_same_positives(tiny_dataset, tmp_path):
    (folder,) = _export(
        tiny_dataset, tmp_path / "vm", format="vpr-methods", part="all", size=(80, 50), crop="40"
    )
    trs = _by_condition(tiny_dataset)
    # as VPR-methods-evaluation's test_dataset.py: sorted glob, UTM from path.split("@")[1:3]
    paths = {
        sub: sorted(str(p) for p in (folder / sub).rglob("*.jpg"))
        for sub in ("database", "queries")
    }
    utms = {
        sub: np.array([(p.split("@")[1], p.split("@")[2]) for p in ps]).astype(float)
        for sub, ps in paths.items()
    }
    knn = NearestNeighbors(n_jobs=1).fit(utms["database"])
    found = knn.radius_neighbors(utms["queries"], radius=25, return_distance=False)
    q, db = trs["night"], trs["summer-sun"]
    frame_of = lambda t, p: int(np.flatnonzero(t.timestamps == int(p.split("@")[4]))[0])
    fq = [frame_of(q, p) for p in paths["queries"]]
    fdb = [frame_of(db, p) for p in paths["database"]]
    assert sorted(fq) == list(range(len(q))) and sorted(fdb) == list(range(len(db)))
    truth = _truth(q, fq, db, fdb)
    assert [sorted(f.tolist()) for f in found] == [np.flatnonzero(r).tolist() for r in truth]
    # east and north are the UTM of the frame: the origin plus its local position
    east, north = utms["queries"][0]
    assert (north, east) == tuple(q.origin[:2] + q.poses[fq[0], :2, 3])
    from eval.vprbench import read_image

    assert read_image(paths["queries"][0]).shape == (50, 80, 3)
    with pytest.raises(ConfigError, match="@"):
        _export(tiny_dataset, tmp_path / "a@b", format="vpr-methods")


def test_hloc_lists_pairs_and_reference_model(tiny_dataset, tmp_path):
    (folder,) = _export(tiny_dataset, tmp_path / "hloc", format="hloc", size=(160, 100), crop="20")
    trs = _by_condition(tiny_dataset)
    q, db = trs["night"], trs["summer-sun"]
    ts_q = {f"query/{ts}.png": i for i, ts in enumerate(q.timestamps)}
    ts_db = {f"db/{ts}.png": i for i, ts in enumerate(db.timestamps)}
    K = q.intrinsics("left") * [[160 / 320], [100 / 220], [1]]
    queries = []
    for line in (
        (folder / "queries_with_intrinsics.txt").read_text().splitlines()
    ):  # as hloc's parser
        name, model, w, h, *params = line.split()
        cam = pycolmap.Camera(
            model=model, width=int(w), height=int(h), params=np.array(params, float)
        )
        assert (cam.width, cam.height) == (160, 100) and np.allclose(
            cam.params, K[[0, 1, 0, 1], [0, 1, 2, 2]]
        )
        assert (folder / "images" / name).is_file()
        queries.append(ts_q[name])
    dbs = [ts_db[n] for n in (folder / "db_list.txt").read_text().split()]
    pairs = {
        tuple(line.split()) for line in (folder / "pairs-query-gt.txt").read_text().splitlines()
    }
    truth = _truth(q, queries, db, dbs)
    names_q = [f"query/{q.timestamps[i]}.png" for i in queries]
    names_db = [f"db/{db.timestamps[i]}.png" for i in dbs]
    assert pairs == {(names_q[a], names_db[b]) for a, b in zip(*np.nonzero(truth))} and pairs
    model = pycolmap.Reconstruction(folder / "sfm_reference")
    assert model.num_images() == len(dbs) and model.num_points3D() == 0
    (cam,) = model.cameras.values()
    K = db.intrinsics("left") * [[160 / 320], [100 / 220], [1]]
    assert np.allclose(cam.params, K[[0, 1, 0, 1], [0, 1, 2, 2]])
    for im in model.images.values():
        pose = invert_se3(np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]))
        assert np.allclose(pose, db.poses[ts_db[im.name]], atol=1e-9)
    for line in (folder / "query_poses.txt").read_text().splitlines():
        name, *v = line.split()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quaternion_to_so3(np.array(v[:4], float)), np.array(v[4:], float)
        assert np.allclose(invert_se3(T), q.poses[ts_q[name]], atol=1e-9)


def test_pointnetvlad_submaps_csvs_and_sets(tiny_dataset, tmp_path):
    (folder,) = _export(
        tiny_dataset,
        tmp_path / "pnv",
        format="pointnetvlad",
        part="all",
        source="gt",
        spacing_m=5.0,
    )
    trs = _by_condition(tiny_dataset)
    sets = pickle.loads((folder / "evaluation_query.pickle").read_bytes())
    database = pickle.loads((folder / "evaluation_database.pickle").read_bytes())
    runs = [trs["summer-sun"], trs["night"]]  # the database first, then the query
    located = []
    for t, entries in zip(runs, database):
        with open(folder / t.name / "pointcloud_locations_5m.csv", newline="") as f:
            rows = list(csv.reader(f))
        assert (
            rows[0] == ["timestamp", "northing", "easting"] and len(rows) - 1 == len(entries) >= 5
        )
        frames = [int(np.flatnonzero(t.timestamps == int(r[0]))[0]) for r in rows[1:]]
        for (ts, north, east), i, e in zip(rows[1:], frames, entries.values()):
            assert (float(north), float(east)) == tuple(t.origin[:2] + t.poses[i, :2, 3])
            assert e["query"] == f"{t.name}/pointcloud_5m/{ts}.bin"
            cloud = np.fromfile(folder / e["query"], dtype=np.float64)
            assert cloud.size == 4096 * 3
            cloud = cloud.reshape(-1, 3)
            assert np.allclose(cloud.mean(0), 0, atol=1e-12) and np.isclose(
                np.abs(cloud).max(), 1.0
            )
        travel = np.linalg.norm(np.diff(t.poses[frames, :3, 3], axis=0), axis=1)
        assert travel.min() >= 5.0
        located.append(frames)
    for n, run in enumerate(sets):  # query_sets[n][i][m]: positives of query i of run n in run m
        for m, other in enumerate(runs):
            truth = _truth(runs[n], located[n], other, located[m])
            assert [run[i][m] for i in range(len(run))] == [
                np.flatnonzero(r).tolist() for r in truth
            ]
    with pytest.raises(ConfigError, match="point clouds"):
        _export(tiny_dataset, tmp_path / "x", format="pointnetvlad", size=(64, 48))


def test_ground_removal_downsampling_and_normalisation():
    rng = np.random.default_rng(0)
    ground = np.c_[
        rng.uniform(-20, 20, (5000, 2)), 1.6 + rng.normal(0, 0.02, 5000)
    ]  # 1.6 m below, z down
    wall = np.c_[np.full(3000, 8.0), rng.uniform(-20, 20, 3000), rng.uniform(-6, 1.5, 3000)]
    kept = remove_ground(np.concatenate([ground, wall]), 0.25, np.random.default_rng(1))
    assert len(kept) > 0.95 * len(wall) and np.all(kept[:, 0] == 8.0)
    for n in (100, 4096, 9000):
        cloud = normalise(downsample(rng.normal(size=(n, 3)), 4096, np.random.default_rng(2)))
        assert (
            cloud.shape == (4096, 3)
            and np.allclose(cloud.mean(0), 0)
            and np.isclose(np.abs(cloud).max(), 1)
        )
    assert len(np.unique(downsample(rng.normal(size=(9000, 3)), 4096, rng), axis=0)) == 4096


def test_all_pairs_resume_and_errors(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "all"
    folders = _export(tiny_dataset, out, query="all", database="all")
    names = sorted(t.name for t in open_dataset(tiny_dataset))
    assert [f.name for f in folders] == [
        f"{a}__{b}" for a, b in [(names[0], names[1]), (names[0], names[2]), (names[1], names[2])]
    ]
    stamp = (folders[0] / "ground_truth_new.npy").stat().st_mtime_ns
    _export(tiny_dataset, out, query="all", database="all")  # up to date: kept
    assert (folders[0] / "ground_truth_new.npy").stat().st_mtime_ns == stamp
    with pytest.raises(ConfigError, match="no traversal or condition"):
        _export(tiny_dataset, tmp_path / "x", query="fog")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not an export"):
        _export(tiny_dataset, tmp_path / "mine")
    assert (
        cli(
            [
                "export-set",
                str(tiny_dataset),
                "--query",
                "fog",
                "--database",
                "night",
                "--out",
                str(tmp_path / "y"),
            ]
        )
        == 2
    )
    assert "fog" in capsys.readouterr().err
