"""Evaluation on image sets in the VPR-Bench layout (eval.vprbench, eval.images,
eval.sim_to_real): a small set written from the rendered tiny dataset (queries autumn-sun,
references summer-sun, ground truth from the poses), bad inputs, the metrics against a hand
computation, tiny trained runs, the baselines, when the sequence methods run, and the
sim-to-real study."""

import json

import cv2
import numpy as np
import pytest
import torch

from core.errors import ConfigError, DataError
from core.frames import position_distances
from eval.config import EvalConfig
from eval.image_methods import Images
from eval.image_sequences import ORDER_RATIO, order_ratio, sequence_decision
from eval.images import evaluate_images, set_metrics
from eval.metrics import best_match_ap, best_match_pr, recall_at_n
from eval.sim_to_real import parse_runs, random_init_model, summarise
from eval.vprbench import known_set, open_image_set, write_image_set
from learning import load_model, train_main
from learning.config import DataConfig, SplitConfig, StageConfig, TrainConfig
from learning.mining import MiningConfig
from simworld.traversal import open_dataset
from structvpr.cli import main as cli

BASELINES = {
    "netvlad": dict(image_size=(60, 80), num_clusters=16, pca_dim=16, iterations=0),
    "densevlad": dict(vocabulary=32, pca_dim=16, step=6),
    "seqslam": dict(ds=10),
    "mpf": dict(cnn_size=(60, 80), hog_size=(120, 160), hog_cell=16, r_window=3),
}


@pytest.fixture(scope="module")
def image_set(tiny_dataset, tmp_path_factory):
    """40 autumn-sun queries (every 5th one grey, jpg) against the first 30 summer-sun frames
    (png), 160x120; true matches < 3 m apart, so the last queries have none (rows [-1] / [])."""
    autumn, _, summer = open_dataset(tiny_dataset)
    half = lambda im: cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA)  # noqa: E731
    queries = [half(autumn.image(i)) for i in range(len(autumn))]
    queries = [
        cv2.cvtColor(q, cv2.COLOR_RGB2GRAY) if i % 5 == 0 else q for i, q in enumerate(queries)
    ]
    refs = [half(summer.image(i)) for i in range(30)]
    near = position_distances(autumn.poses, summer.poses[:30]) < 3.0
    gt = [list(np.flatnonzero(row)) for row in near]
    root = tmp_path_factory.mktemp("vprbench") / "tinyset"
    (root / "query").mkdir(parents=True)
    for i, q in enumerate(queries):
        cv2.imwrite(str(root / "query" / f"image{i:05d}.jpg"), q if q.ndim == 2 else q[..., ::-1])
    write_image_set(root, [], refs, gt)
    raw = np.load(root / "ground_truth_new.npy", allow_pickle=True)
    last = [k for k, row in enumerate(raw) if not row[1]]
    raw[last[0], 1] = [-1]  # VPR-Bench's other "no match"
    np.save(root / "ground_truth_new.npy", raw, allow_pickle=True)
    return root


def _train(data, run, seed, traversals, iterations=6):
    cfg = TrainConfig(
        modality="appearance",
        staged=False,
        seed=seed,
        optimizer="adam",
        log_every=100,
        val_every=100,
        checkpoint_every=100,
        mining=MiningConfig(enabled=False),
        appearance=StageConfig(iterations, 12, 2e-3),
        data=DataConfig(image_size=(32, 24), traversals=traversals),
        split=SplitConfig(train=(0.0, 0.7), val=(0.7, 0.85), test=(0.85, 1.0), gap_m=1.0),
    )
    train_main(cfg, data, run)
    return run


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory):
    """Two seeds trained on autumn + summer, one on autumn + night (another condition mix)."""
    root = tmp_path_factory.mktemp("runs")
    names = [t.name for t in open_dataset(tiny_dataset)]  # autumn, night, summer
    sim = [_train(tiny_dataset, root / f"sim-s{s}", s, [names[0], names[2]]) for s in (0, 1)]
    other = _train(tiny_dataset, root / "other-mix", 0, [names[0], names[1]])
    return sim, other


def test_reader(image_set):
    s = open_image_set(image_set)
    assert len(s.query_paths) == 40 and len(s.ref_paths) == 30
    assert [p.suffix for p in s.query_paths[:2]] == [".jpg", ".jpg"] and s.ref_paths[
        0
    ].suffix == ".png"
    grey = s.query_image(0)
    assert grey.shape == (120, 160, 3) and grey.dtype == np.uint8
    assert (grey[..., 0] == grey[..., 1]).all() and (grey[..., 1] == grey[..., 2]).all()
    assert s.positives.shape == (40, 30) and s.has_match[:20].all() and not s.has_match[-5:].any()
    assert s.rows == 40 and s.sequence is None
    assert (
        order_ratio(Images(s), "query") < ORDER_RATIO
        and order_ratio(Images(s), "ref") < ORDER_RATIO
    )


def test_bad_inputs(image_set, tmp_path):
    import shutil

    with pytest.raises(DataError, match="query.*missing folder"):
        (tmp_path / "a" / "ref").mkdir(parents=True)
        open_image_set(tmp_path / "a")
    with pytest.raises(DataError, match="image set folder not found"):
        open_image_set(tmp_path / "nothing")
    bad = tmp_path / "bad"
    shutil.copytree(image_set, bad)
    raw = np.load(bad / "ground_truth_new.npy", allow_pickle=True)
    raw[3, 1] = [2, 30]
    np.save(bad / "ground_truth_new.npy", raw, allow_pickle=True)
    with pytest.raises(
        DataError,
        match=r"ground_truth_new.npy: row 3 \(query 3\) names reference 30, "
        r"but ref/ has 30 images",
    ):
        open_image_set(bad)
    raw[3, 1], raw[4, 0] = [2], 40
    np.save(bad / "ground_truth_new.npy", raw, allow_pickle=True)
    with pytest.raises(DataError, match="row 4 names query 40, but query/ has 40 images"):
        open_image_set(bad)
    (bad / "ground_truth_new.npy").unlink()
    with pytest.raises(DataError, match="missing ground truth"):
        open_image_set(bad)
    shutil.copy(image_set / "ground_truth_new.npy", bad)
    (bad / "ref" / "image00007.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="image00007.png: unreadable image"):
        open_image_set(bad).ref_image(7)
    # on the command line: exit 2, the file named
    out = tmp_path / "rep"
    assert cli(["evaluate", "--images", str(bad), "--out", str(out), "--baselines", "seqslam"]) == 2
    assert not (out / "metrics.json").exists()
    assert (
        cli(["evaluate", "--images", str(tmp_path / "a"), "--out", str(out), "--baselines", "none"])
        == 2
    )


def test_metrics_hand_computed():
    # 4 queries x 5 references; query 3 has no true match
    d = np.array(
        [
            [0.1, 0.5, 0.9, 0.7, 0.8],  # best 0: true
            [0.6, 0.2, 0.3, 0.9, 0.9],  # best 1: false (true: 2, second)
            [0.9, 0.8, 0.7, 0.4, 0.3],  # best 4: true
            [0.5, 0.6, 0.7, 0.8, 0.35],
        ]
    )  # best 4: no true match, false
    pos = np.zeros((4, 5), bool)
    pos[0, 0] = pos[1, 2] = pos[2, 4] = pos[2, 3] = True
    m = set_metrics(d, pos)
    # Recall@1: queries 0 and 2 of the three with a match; Recall@5: all three
    assert m["recall@1"] == pytest.approx(2 / 3) and m["recall@5"] == 1.0
    assert recall_at_n(d, pos, [2]) == {2: 1.0}
    # Best matches by distance: 0.1 true, 0.2 false, 0.3 true, 0.35 false; two are true.
    # Thresholds loosest first -> (P, R): 0.35 (2/4, 1), 0.3 (2/3, 1), 0.2 (1/2, 1/2),
    # 0.1 (1, 1/2), then (1, 0)
    p, r, t = best_match_pr(d, pos)
    np.testing.assert_allclose(p, [0.5, 2 / 3, 0.5, 1, 1])
    np.testing.assert_allclose(r, [1, 1, 0.5, 0.5, 0])
    np.testing.assert_allclose(t, [0.35, 0.3, 0.2, 0.1])
    # trapezoid over recall: 0.5 * (1 + 1) / 2 + 0.5 * (0.5 + 2/3) / 2 (+ 0 where recall stays)
    hand = 0.5 + 0.5 * (0.5 + 2 / 3) / 2
    assert m["ap"] == pytest.approx(hand) == pytest.approx(best_match_ap(d, pos))
    from sklearn.metrics import auc, precision_recall_curve  # VPR-Bench's own calls

    best = d.argmin(1)
    sp, sr, _ = precision_recall_curve(pos[np.arange(4), best], -d[np.arange(4), best])
    assert auc(sr, sp) == pytest.approx(hand)
    # nothing right at top 1: AP 0; a query never matched (+inf row) is no sample at all
    wrong = np.zeros((4, 5), bool)
    wrong[0, 1] = wrong[1, 0] = wrong[2, 0] = True
    assert set_metrics(d, wrong)["ap"] == 0.0
    d2 = np.vstack([d, np.full(5, np.inf)])
    assert best_match_ap(d2, np.vstack([pos, np.ones(5, bool)])) == pytest.approx(hand)


def test_random_init_is_where_training_starts(tiny_dataset, tmp_path):
    names = [t.name for t in open_dataset(tiny_dataset)]
    run = _train(tiny_dataset, tmp_path / "run0", 7, [names[0], names[2]], iterations=0)
    model, ck = load_model(run)
    init = random_init_model(ck["model_kwargs"], 7)
    state = torch.get_rng_state()
    assert all(
        torch.equal(a, b) for a, b in zip(model.state_dict().values(), init.state_dict().values())
    )
    random_init_model(ck["model_kwargs"], 7)
    assert torch.equal(state, torch.get_rng_state())  # global RNG untouched


def test_the_studys_query_units_give_the_sets_recall_and_ap():
    from eval.images import query_units
    from eval.statistics import weighted_best_match_ap

    rng = np.random.default_rng(4)
    d = rng.integers(0, 6, (30, 20)).astype(float)  # ties, as integer distances have
    d[3] = np.inf  # a query never matched
    pos = rng.uniform(0, 1, (30, 20)) < 0.15
    pos[5] = False  # a query without a true match
    u, m = query_units(d, pos), set_metrics(d, pos)
    assert 5 not in u["r1"] and len(u["r1"]) == int(pos.any(1).sum())
    assert np.mean(list(u["r1"].values())) == pytest.approx(m["recall@1"])
    assert weighted_best_match_ap(*u["best"], np.ones((1, 30)))[0] == pytest.approx(m["ap"])


def test_study_summary():
    rng = np.random.default_rng(0)
    q = 60
    dist = rng.uniform(0, 1, q)

    def row(role, name, seed, right, deterministic=False):
        """A run that gets the queries in `right` right (its best match's distance: dist)."""
        correct = np.zeros(q, bool)
        correct[right] = True
        r = {
            "role": role,
            "name": name,
            "seed": seed,
            "recall@1": correct.mean(),
            "ap": 0.5,
            "units": {"r1": dict(enumerate(correct.astype(float))), "best": (dist, correct)},
        }
        return {**r, "deterministic": True} if deterministic else r

    good = [np.r_[0:45, 50 + k] for k in range(3)]  # 46 of 60 right, a different extra one a seed
    rows = [row("sim", f"s{k}", k, good[k]) for k in range(3)]
    rows += [row("random-init", f"r{k}", k, np.r_[0:15, 50 + k]) for k in range(3)]
    rows += [
        row("other-mix", "o", 0, np.r_[0:46]),
        row("NetVLAD", "NetVLAD", None, np.r_[2:47], deterministic=True),
    ]
    s = summarise(rows)
    assert list(s["roles"]) == ["sim", "random-init", "other-mix", "NetVLAD"]
    assert s["roles"]["sim"]["recall@1"]["mean"] == pytest.approx(46 / 60)
    assert s["roles"]["sim"]["recall@1"]["spread"] == pytest.approx(0.0)
    vs = {c["role"]: c for c in s["against_sim"]}
    assert vs["random-init"]["recall@1"]["difference"] == pytest.approx(
        30 / 60
    )  # sim minus the role
    assert vs["random-init"]["recall@1"]["verdict"] == "holds"
    assert (
        vs["random-init"]["ap"]["verdict"] == "holds"
        and vs["random-init"]["ap"]["difference"] > 0.3
    )
    assert vs["other-mix"]["recall@1"]["verdict"] == "not shown (1 seed)"
    # one query more than NetVLAD: not beyond the interval of 60 queries
    assert vs["NetVLAD"]["recall@1"]["difference"] == pytest.approx(1 / 60)
    assert vs["NetVLAD"]["recall@1"]["verdict"] == "not shown"
    assert vs["NetVLAD"]["recall@1"]["low"] < 0 < vs["NetVLAD"]["recall@1"]["high"]
    assert summarise(rows) == s  # seeded
    assert parse_runs(["sim=x/y", "plain"]) == [("sim", "x/y"), (None, "plain")]
    with pytest.raises(ConfigError):
        parse_runs(["random-init=x"])


def test_evaluate_images_runs_baselines_and_study(image_set, runs, tmp_path):
    sim, other = runs
    out = tmp_path / "report"
    config = {
        "images": str(image_set),
        "out": str(out),
        "study": "sim-to-real",
        "runs": [f"sim={sim[0]}", f"sim={sim[1]}", f"other-mix={other}"],
        "baselines": ["netvlad", "densevlad", "seqslam", "mpf"],
        **BASELINES,
        "precision": "fp32",
        "figure_queries": 3,
    }
    config["densevlad"] = {**BASELINES["densevlad"]}
    m = evaluate_images(config)
    names = list(m["methods"])
    assert names[:5] == [
        "sim [sim-s0]",
        "random-init [sim-s0]",
        "sim [sim-s1]",
        "random-init [sim-s1]",
        "other-mix",
    ], names
    assert names[5:] == ["NetVLAD", "DenseVLAD", "SeqSLAM (ds 10)", "Multi-Process Fusion"]
    saved = json.loads((out / "metrics.json").read_text())
    for name, r in saved["methods"].items():
        assert r["status"] == "ok", (name, r["status"])
        assert {"recall@1", "recall@5", "recall@10", "ap"} <= set(r) and r["encode_ms"] > 0
        assert 0 <= r["recall@1"] <= r["recall@5"] <= r["recall@10"] <= 1 and 0 <= r["ap"] <= 1
    # 35 queries with a match among 30 references: every image baseline far above chance (~1/6)
    for name in ("NetVLAD", "DenseVLAD", "Multi-Process Fusion"):
        assert m["methods"][name]["recall@5"] > 0.5, name
    assert m["methods"]["NetVLAD"]["meta"]["fitted_on"].startswith(
        "30 of the set's own reference images"
    )
    assert m["queries_with_match"] == saved["queries_with_match"] < 40 and m["sequence"]["used"]
    st = m["study"]
    assert list(st["roles"])[:3] == ["sim", "random-init", "other-mix"]
    assert st["roles"]["sim"]["n"] == 2 and st["roles"]["sim"]["seeds"] == [0, 1]
    assert {c["role"] for c in st["against_sim"]} >= {"random-init", "other-mix", "NetVLAD"}
    # two sim runs (one other-mix run): no verdict, whatever the interval; the units are the queries
    verdicts = {c["role"]: c["recall@1"]["verdict"] for c in st["against_sim"]}
    assert verdicts.pop("other-mix") == "not shown (1 seed)"
    assert set(verdicts.values()) == {"not shown (2 seeds)"}
    assert {c["recall@1"]["units"] for c in st["against_sim"]} == {m["queries_with_match"]}
    text = (out / "report.md").read_text()
    assert (
        "Sim-to-real study" in text and "sim beats it (R@1)" in text and "nan" not in text.lower()
    )
    assert "fitted on 30 of the set's own reference images" in text
    assert (out / "figures" / "pr" / "query__ref.png").is_file() and (
        out / "figures" / "retrieval.png"
    ).is_file()
    # the same seeds, the same numbers (our rows, without timings)
    again = evaluate_images({**config, "out": str(tmp_path / "again"), "baselines": []})
    for name in names[:5]:
        assert {
            k: v for k, v in again["methods"][name].items() if k.startswith(("recall", "ap"))
        } == {k: v for k, v in m["methods"][name].items() if k.startswith(("recall", "ap"))}


def test_cli_baselines_only_and_a_baseline_that_cannot_run(image_set, tmp_path, capsys):
    cfg = tmp_path / "eval.toml"
    cfg.write_text(
        # fewer training descriptors than words
        "[densevlad]\nkmeans_descriptors = 100\npca_dim = 8\n[seqslam]\nds = 6\n"
    )
    out = tmp_path / "rep"
    assert (
        cli(
            [
                "evaluate",
                "--images",
                str(image_set),
                "--out",
                str(out),
                "--config",
                str(cfg),
                "--baselines",
                "densevlad,seqslam",
                "--sequence",
                "no",
            ]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert m["DenseVLAD"]["status"].startswith("cannot run on these images: densevlad: ")
    assert m["DenseVLAD"]["status"].endswith("training descriptors for 128 words")
    assert m["SeqSLAM (ds 6)"]["status"].startswith(
        "not run: the query and reference sets are not sequences (sequence = no;"
    )
    assert "cannot run on these images" in (out / "report.md").read_text()
    assert (
        cli(
            [
                "evaluate",
                "--images",
                str(image_set),
                "--out",
                str(out),
                "--config",
                str(cfg),
                "--baselines",
                "seqslam",
            ]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert m["SeqSLAM (ds 6)"]["status"] == "ok" and m["SeqSLAM (ds 6)"]["recall@10"] > 0.3
    # a study without a sim run, and --data with --images, are refused
    assert (
        cli(
            [
                "evaluate",
                "--images",
                str(image_set),
                "--out",
                str(out),
                "--study",
                "sim-to-real",
                "--baselines",
                "none",
            ]
        )
        == 2
    )
    assert "sim=RUN" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["evaluate", "--images", str(image_set), "--data", "x", "--out", str(out)])


def test_study_on_traversals(tiny_dataset, runs, tmp_path):
    """The same study through the traversal protocol (the path real RobotCar traversals take
    with --models): random-init run folders beside the report, roles in the averages table."""
    from eval.evaluate import evaluate_main

    sim, other = runs
    out = tmp_path / "rep"
    m = evaluate_main(
        {
            "data": str(tiny_dataset),
            "out": str(out),
            "study": "sim-to-real",
            "runs": [f"sim={sim[0]}", f"sim={sim[1]}", f"other-mix={other}"],
            "baselines": [],
            "precision": "fp32",
            "timing_repeats": 1,
            "dims": [8],
        },
    )
    assert set(m["methods"]) == {
        "sim [sim-s0]",
        "sim [sim-s1]",
        "random-init [sim-s0]",
        "random-init [sim-s1]",
        "other-mix",
    }
    assert (out / "random-init" / "sim-s0" / "model.pt").is_file()
    st = m["study"]
    assert st["roles"]["sim"]["n"] == st["roles"]["random-init"]["n"] == 2
    assert st["roles"]["random-init"]["seeds"] == [0, 1]
    assert [c["role"] for c in st["against_sim"]] == ["random-init", "other-mix"]
    assert "Sim-to-real study" in (out / "report.md").read_text()
    with pytest.raises(ConfigError, match="give every run a role"):
        evaluate_main(
            {
                "data": str(tiny_dataset),
                "out": str(out),
                "study": "sim-to-real",
                "runs": [f"sim={sim[0]}", str(other)],
                "baselines": [],
            },
        )


def test_name_order_and_grey_png(tmp_path):
    """Numbers in file names compare as numbers; a grey png is read as three equal channels."""
    root = tmp_path / "set"
    for sub in ("query", "ref"):
        (root / sub).mkdir(parents=True)
        for i in (10, 2, 1):
            cv2.imwrite(str(root / sub / f"{i}.png"), np.full((8, 8), 10 * i, np.uint8))
    np.save(
        root / "ground_truth_new.npy",
        np.array([[0, [0]], [1, []], [2, [2, 1]]], dtype=object),
        allow_pickle=True,
    )
    s = open_image_set(root)
    assert [p.name for p in s.query_paths] == ["1.png", "2.png", "10.png"]
    assert s.query_image(2).shape == (8, 8, 3) and (s.query_image(2) == 100).all()
    assert s.positives.tolist() == [
        [True, False, False],
        [False, False, False],
        [False, True, True],
    ]


def test_fit_on_another_set_or_on_traversals(image_set, tiny_dataset, tmp_path):
    base = {
        "images": str(image_set),
        "baselines": ["densevlad", "netvlad"],
        **BASELINES,
        "precision": "fp32",
        "figure_queries": 0,
        "fit_images": 21,
    }
    base["netvlad"] = {**BASELINES["netvlad"], "iterations": 1, "batch_size": 2, "num_negatives": 2}
    m = evaluate_images({**base, "out": str(tmp_path / "a"), "fit": str(image_set)})
    assert m["methods"]["DenseVLAD"]["meta"]["fitted_on"] == f"21 reference images of {image_set}"
    m = evaluate_images({**base, "out": str(tmp_path / "b"), "fit": str(tiny_dataset)})
    assert m["methods"]["NetVLAD"]["meta"]["fitted_on"].startswith("21 frames of 3 traversal(s)")
    assert m["methods"]["NetVLAD"]["status"] == "ok" and m["methods"]["DenseVLAD"]["recall@5"] > 0.5
    assert "fitted on 21 frames of 3 traversal(s)" in (tmp_path / "b" / "report.md").read_text()


def test_appearance_branch_of_composite_and_structure_runs():
    from eval.image_methods import appearance_model
    from learning import build_model

    kwargs = dict(modality="composite", fusion="linear", dim_f=32, c_f=16, depth_s=6)
    model = random_init_model(kwargs, 3)
    app, ck = appearance_model(model, {"model_kwargs": kwargs, "data": {"image_size": [32, 24]}})
    x = torch.rand(2, 3, 24, 32) - 0.5
    with torch.no_grad():
        assert torch.equal(app(x, None), model.appearance(x)) and app.dim == 16
    assert ck["model_kwargs"]["modality"] == "appearance" and ck["grid_shape"] is None
    # the composite network's appearance branch starts where an appearance-only one does
    alone = random_init_model(dict(modality="appearance", c_f=16), 3)
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            alone.appearance.state_dict().values(), model.appearance.state_dict().values()
        )
    )
    assert appearance_model(build_model("structure", c_f=16, depth_s=6), {})[0] is None


def _texture(rng, h, w):
    """A smooth random RGB texture (uint8)."""
    t = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 3)
    return (255 * (t - t.min()) / (t.max() - t.min())).astype(np.uint8)


def _identity_set(root, route, n=16, size=(48, 64), sequence=None):
    """n references and their queries (darker, noisy), ground truth query i <-> reference i:
    with `route` crops 2 px apart along one strip (a drive), else unrelated textures."""
    rng = np.random.default_rng(0)
    h, w = size
    strip = _texture(rng, h, w + 2 * n)
    refs = [strip[:, 2 * i : 2 * i + w] if route else _texture(rng, h, w) for i in range(n)]
    queries = [np.clip(0.8 * r + rng.normal(0, 8, r.shape), 0, 255).astype(np.uint8) for r in refs]
    return write_image_set(root, queries, refs, [[i] for i in range(n)], sequence=sequence)


def test_sequence_decision_rules(tmp_path):
    """--sequence > sequence.json > the table of known sets > the content test; the ground truth
    (query i <-> reference i in every set here) never decides."""

    def decide(s, setting="auto"):
        return sequence_decision(EvalConfig(images=str(s.root), sequence=setting), s, Images(s))

    route = _identity_set(tmp_path / "route", True)
    places = _identity_set(tmp_path / "places", False)
    assert (route.positives == places.positives).all() and route.sequence is None
    d = decide(route)
    assert (
        d["used"] and d["rule"] == "content test" and max(d["order_ratio"].values()) < ORDER_RATIO
    )
    d = decide(places)
    assert not d["used"] and d["rule"] == "content test" and min(d["order_ratio"].values()) > 0.8
    assert d["why"].startswith("content test: consecutive / random image distance query 0.")
    assert decide(places, "yes") == {
        "setting": "yes",
        "used": True,
        "rule": "setting",
        "why": "sequence = yes",
    }
    assert not decide(route, "no")["used"] and decide(route, "no")["rule"] == "setting"
    # a known VPR-Bench set by its folder name, whatever its images look like
    essex = _identity_set(tmp_path / "ESSEX3IN1_dataset", True)
    assert decide(essex) == {
        "setting": "auto",
        "used": False,
        "rule": "known set",
        "why": "known set ESSEX3IN1",
    }
    assert known_set("nordland_spring_winter_64x32") == ("Nordland", True)
    assert known_set("Living_room")[1] and known_set("SPEDTEST") == ("SPEDTest", False)
    assert known_set("places") is None and known_set("my_nordland") is None
    # sequence.json before the table; both sets must be sequences
    essex = _identity_set(tmp_path / "ESSEX3IN1_dataset", False, sequence=True)
    assert essex.sequence == {"query": True, "ref": True}
    assert decide(essex) == {
        "setting": "auto",
        "used": True,
        "rule": "metadata",
        "why": "sequence.json: query yes, ref yes",
    }
    d = decide(_identity_set(tmp_path / "route", True, sequence={"query": True, "ref": False}))
    assert not d["used"] and d["rule"] == "metadata"
    # too few images to tell: not sequences
    few = _identity_set(tmp_path / "few", True, n=6)
    d = decide(few)
    assert few.positives.shape == (6, 6) and not d["used"] and "query too few images" in d["why"]


def test_bad_sequence_file(tmp_path):
    s = _identity_set(tmp_path / "set", True, n=3)
    for text in ("{not json", '{"query": true}', '{"query": "yes", "ref": true}', "[true, true]"):
        (s.root / "sequence.json").write_text(text)
        with pytest.raises(DataError, match=r"set/sequence.json: (unreadable|expected)"):
            open_image_set(s.root)


def test_sequence_methods_follow_the_decision(tmp_path):
    """Unrelated places with the identity ground truth: neither SeqSLAM nor MPF runs, and the
    report names the rule; with sequence.json saying yes both run."""
    root = tmp_path / "webcams"
    _identity_set(root, False)
    config = {
        "images": str(root),
        "out": str(tmp_path / "a"),
        "baselines": ["seqslam", "mpf"],
        "seqslam": {"ds": 4},
        "mpf": BASELINES["mpf"],
        "precision": "fp32",
        "figure_queries": 0,
    }
    m = evaluate_images(config)
    assert m["sequence"]["rule"] == "content test" and not m["sequence"]["used"]
    for name in ("SeqSLAM (ds 4)", "Multi-Process Fusion"):
        assert m["methods"][name]["status"].startswith(
            "not run: the query and reference sets are not sequences (content test: "
        ), name
    assert "run only on them): no (content test: " in (tmp_path / "a" / "report.md").read_text()
    _identity_set(root, False, sequence=True)
    m = evaluate_images({**config, "out": str(tmp_path / "b")})
    saved = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert saved["sequence"]["why"] == "sequence.json: query yes, ref yes"
    assert all(
        saved["methods"][n]["status"] == "ok" for n in ("SeqSLAM (ds 4)", "Multi-Process Fusion")
    )


def test_densevlad_resizes_small_images_up(tmp_path):
    """One 99x12 thumbnail among ordinary images: DenseVLAD resizes it up to its minimum (the
    largest bin's window inside the halved image) and says so, instead of refusing the set."""
    from eval.baselines.densevlad import DenseVLAD

    b = DenseVLAD()
    assert b.min_side == 82 and b.resized_up((12, 99, 3)) and not b.resized_up((96, 128, 3))
    assert b.resized_up((100, 2000)) and not b.resized_up((82, 82))  # 100x2000 is capped to 32x640
    assert b.local_descriptors(np.zeros((12, 99, 3), np.uint8)).shape[1] == 128
    root = tmp_path / "thumbs"
    _identity_set(root, False, n=10, size=(96, 128))
    cv2.imwrite(str(root / "ref" / "image00003.png"), _texture(np.random.default_rng(1), 12, 99))
    m = evaluate_images(
        {
            "images": str(root),
            "out": str(tmp_path / "rep"),
            "baselines": ["densevlad"],
            "densevlad": dict(vocabulary=16, pca_dim=8, step=6),
            "figure_queries": 0,
        },
    )
    d = m["methods"]["DenseVLAD"]
    assert d["status"] == "ok" and d["meta"]["resized_up"] == 1 and d["recall@5"] > 0.5
    note = "1 of 20 images below its minimum (shorter side 82 px) resized up to it"
    assert d["meta"]["note"] == note and note in (tmp_path / "rep" / "report.md").read_text()
